"""The LANDING_TARGET stream as the autopilot decodes it, on a simulated clock.

The gateway (`GatewayLink` over a real `MavlinkLink`, udpout on loopback) drives a pymavlink peer
that plays the autopilot: it sends HEARTBEAT and telemetry, and decodes everything the gateway
sends. The clock is simulated (10 ms steps), so rates, stamps and expiry are checked by counting
and by exact values, not by timing the machine.

* a pipeline at 5 Hz with about 0.5 s of latency keeps the stream at 10 Hz without flapping
  (the lifetime counts from production; issue "The operator's ground station", item 6);
* every repeat is stamped with the time of the telemetry it was re-projected from, so an
  autopilot that skips a measurement stamped like the previous one (ArduPilot) takes each one;
* a proposal without a distance is completed from telemetry, or reported, never sent as a silent
  zero.
"""

from __future__ import annotations

import math

import pytest
from nsl_gateway.core import GatewayConfig, GatewayCore, rotation_body_to_ned
from nsl_gateway.link import GatewayLink, MavlinkLink
from nsl_schemas.messages import Attitude, GatewayStatus, Proposal
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .conftest import Peer, make_proposal, wait_until

pytestmark = pytest.mark.timeout(120)

MS = 1_000_000
S = 1_000_000_000
STEP = 10 * MS
STAGES = ("camera", "segmenter", "pssg", "reasoner", "ranker")


class SimGateway:
    """A gateway on a simulated clock sending to an autopilot peer; `step(now)` is one loop turn."""

    def __init__(self, **cfg: object) -> None:
        self.ap = Peer(None, sysid=1, compid=1)  # listens; learns the gateway's address from its first datagram
        self.link = MavlinkLink(f"udpout:127.0.0.1:{self.ap.port}")
        self.core = GatewayCore(GatewayConfig(**cfg))  # type: ignore[arg-type]
        self.statuses: list[GatewayStatus] = []
        self.gl = GatewayLink(self.core, self.link, request_streams=False, on_status=self.statuses.append)
        self.sent_at: list[int] = []  # simulated time of every LANDING_TARGET sent
        for s in STAGES:
            self.core.on_liveliness(s, True)

    def step(self, now: int) -> None:
        n = self.gl.targets_sent
        self.gl.step(now)
        if self.gl.targets_sent > n:
            self.sent_at.append(now)
        self.ap.drain()

    def ingest(self, now: int, *msgs: object) -> None:
        """The peer sends `msgs` (pymavlink messages) in one datagram; the gateway reads them at simulated time `now`.

        One datagram, so that no LANDING_TARGET goes out between two halves of a sample.
        """
        before = self.core.telemetry.updates
        self.ap.raw(b"".join(bytes(m.pack(self.ap.mav)) for m in msgs))  # type: ignore[attr-defined]
        wait_until(lambda: (self.step(now), self.core.telemetry.updates >= before + len(msgs))[1], 10,
                   "the gateway to read the telemetry", step_s=0.001)

    def connect(self, now: int) -> None:
        """First contact: the peer learns the gateway's address and announces an ArduPilot."""
        wait_until(lambda: (self.step(now), self.ap.dest is not None)[1], 10, "the gateway's first datagram")
        self.ap.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA)
        wait_until(lambda: (self.step(now), self.gl.autopilot_id is not None)[1], 10, "autopilot detection")

    def decoded(self, mtype: str) -> list:
        """Everything of `mtype` the peer decoded, after waiting for all LANDING_TARGETs sent to arrive."""
        wait_until(lambda: (self.ap.drain(), len(self.ap.of_type("LANDING_TARGET")) >= self.gl.targets_sent)[1], 10,
                   "every LANDING_TARGET sent to be decoded")
        return self.ap.of_type(mtype)

    def close(self) -> None:
        self.link.close()
        self.ap.close()


@pytest.fixture
def sim() -> SimGateway:  # type: ignore[misc]
    made: list[SimGateway] = []

    def make(**cfg: object) -> SimGateway:
        made.append(SimGateway(**cfg))
        return made[-1]

    yield make  # type: ignore[misc]
    for g in made:
        g.close()


# -- a steady stream from a pipeline with latency ---------------------------------------------------

# 5 Hz camera, one frame in four dropped on the way (drop-oldest queues), 0.45-0.65 s from capture
# to proposal: the ranker's valid_until (capture + 1 s) then often ends before the next proposal
# arrives, which made the stream flap between "expired" and "fwd"
_LATENCY_S = (0.45, 0.5, 0.55, 0.65, 0.6)


def test_a_pipeline_with_half_a_second_of_latency_keeps_the_stream_steady(sim) -> None:  # noqa: ANN001
    g: SimGateway = sim(autopilot="ardupilot", ttl_s=1.0, target_rate_hz=10.0)
    t0 = 1000 * S
    g.connect(t0)
    arrivals: list[tuple[int, Proposal]] = []
    for k in range(100):  # 20 s of frames
        if k % 4 == 3:
            continue
        capture = t0 + S + k * 200 * MS
        produced = capture + int(_LATENCY_S[k % len(_LATENCY_S)] * S)
        p = make_proposal(k, produced, stamp_ns=capture, valid_until_ns=capture + S, angle_x=0.02, angle_y=-0.01)
        arrivals.append((produced + 2 * MS, p))
    end = arrivals[-1][0] + 2 * S
    i, now = 0, t0
    while now <= end:
        while i < len(arrivals) and arrivals[i][0] <= now:
            assert g.core.on_proposal(arrivals[i][1], now), g.core.counters.last_rejected
            i += 1
        g.step(now)
        now += STEP
    texts = [(m.severity, m.text) for m in g.decoded("STATUSTEXT")]
    lts = g.decoded("LANDING_TARGET")
    first, last = arrivals[0], arrivals[-1]
    # one change to forwarding, one to expired at the very end: no flapping in between
    assert [t[:18] for _, t in texts] == ["NSL hold: no propo", "NSL fwd: region 7 ", "NSL hold: proposal"], texts
    # 10 Hz from the first arrival until one TTL after the last proposal was produced
    span_ns = last[1].produced_ns + S - first[0]
    assert abs(len(lts) - span_ns / (100 * MS)) <= 1, (len(lts), span_ns)
    assert len(lts) == len(g.sent_at)
    gaps = {b - a for a, b in zip(g.sent_at, g.sent_at[1:], strict=False)}
    assert gaps == {100 * MS}, sorted(gaps)
    assert g.sent_at[-1] < last[1].produced_ns + S <= g.sent_at[-1] + 100 * MS
    # the status text says the age the rule compared: since production, at the step it expired
    expired_at = math.ceil((last[1].produced_ns + S - t0) / STEP) * STEP + t0
    age = (expired_at - last[1].produced_ns) / S
    assert texts[-1] == (mavlink2.MAV_SEVERITY_NOTICE, f"NSL hold: proposal expired, {age:.2f} s old (max 1.00)")
    st = next(s for s in g.statuses if s.reason.startswith("expired"))
    assert f"expired: {age:.2f} s since it was produced, lifetime 1.00 s" in st.reason, st.reason


# -- repeats stamped with the telemetry they were re-projected from -----------------------------------

G_NED = (6.0, 1.5, 0.0)  # the touchdown point on flat ground, local NED (m)


def _pose(t_s: float) -> tuple[Attitude, tuple[float, float, float]]:
    """The vehicle t_s after the start: 10 m up, flying north at 1 m/s, turning right at 0.1 rad/s."""
    return Attitude(roll=0.0, pitch=0.0, yaw=0.1 * t_s), (1.0 * t_s, 0.0, -10.0)


def _body_vector(t_s: float) -> tuple[float, ...]:
    att, pos = _pose(t_s)
    r = rotation_body_to_ned(att)
    v = tuple(gg - p for gg, p in zip(G_NED, pos, strict=True))
    return tuple(sum(r[i][j] * v[i] for i in range(3)) for j in range(3))  # R^T v: NED -> body


def test_every_repeat_carries_the_time_of_the_telemetry_it_was_reprojected_from(sim) -> None:  # noqa: ANN001
    g: SimGateway = sim(autopilot="ardupilot", telemetry_max_age_s=0.5)
    t0 = 2000 * S
    g.connect(t0)
    m = g.ap.mav
    samples: list[int] = []  # simulated arrival time of each pose sample
    proposals = {t0 + int((0.5 + 0.2 * k) * S): k for k in range(8)}  # capture times, on the 50 ms sample grid
    pending: list[tuple[int, Proposal]] = []
    end = t0 + 3 * S
    now = t0
    while now <= end:
        t_s = (now - t0) / S
        if (now - t0) % (50 * MS) == 0:  # the autopilot's pose stream, 20 Hz
            att, pos = _pose(t_s)
            ms = int(t_s * 1000)
            g.ingest(now, m.attitude_encode(ms, att.roll, att.pitch, att.yaw, 0.0, 0.0, 0.0),
                     m.local_position_ned_encode(ms, *pos, 1.0, 0.0, 0.0),
                     m.distance_sensor_encode(ms, 20, 4000, 1000, 0, 0, mavlink2.MAV_SENSOR_ROTATION_PITCH_270, 0))
            samples.append(now)
        if now in proposals:  # what the camera saw at this capture, produced 0.3 s later
            vb = _body_vector(t_s)
            p = make_proposal(proposals[now], now + 300 * MS, stamp_ns=now, distance_m=None,
                              angle_x=math.atan2(vb[1], vb[2]), angle_y=math.atan2(-vb[0], vb[2]))
            pending.append((now + 300 * MS, p))
        for due, p in [x for x in pending if x[0] <= now]:
            assert g.core.on_proposal(p, due), g.core.counters.last_rejected
            pending.remove((due, p))
        g.step(now)
        now += STEP
    lts = g.decoded("LANDING_TARGET")
    assert len(lts) == len(g.sent_at) >= 20
    stamps = [lt.time_usec for lt in lts]
    # strictly increasing: ArduPilot de-duplicates on time_usec, so it takes every one of them
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False)), stamps
    for lt, sent in zip(lts, g.sent_at, strict=True):
        used = max(s for s in samples if s <= sent)  # the newest pose sample when it was sent
        assert lt.time_usec == used // 1000
        # and the message is the re-projection from exactly that sample: camera -> G in body FRD
        vb = _body_vector((used - t0) / S)
        assert (lt.frame, lt.position_valid) == (mavlink2.MAV_FRAME_BODY_FRD, 1)
        assert (lt.x, lt.y, lt.z) == pytest.approx(vb, abs=1e-4)
        assert lt.distance == pytest.approx(math.dist(vb, (0, 0, 0)), abs=1e-4)
        assert (lt.angle_x, lt.angle_y) == pytest.approx((math.atan2(vb[1], vb[2]), math.atan2(-vb[0], vb[2])), abs=1e-5)


# -- no distance: completed from telemetry, or reported ------------------------------------------------

def test_a_proposal_without_distance_is_reported_then_completed_from_telemetry(sim) -> None:  # noqa: ANN001
    g: SimGateway = sim(autopilot="ardupilot")
    t0 = 3000 * S
    g.connect(t0)
    ax, ay = math.atan(0.5), -math.atan(0.25)
    now = t0
    for k in range(30):  # 3 s of proposals at 5 Hz; telemetry starts after 1.5 s
        if k % 2 == 0:
            assert g.core.on_proposal(make_proposal(k, now, distance_m=None, angle_x=ax, angle_y=ay), now)
        if k >= 15:  # level, 12 m above the ground by the rangefinder
            m = g.ap.mav
            g.ingest(now, m.attitude_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                     m.distance_sensor_encode(0, 20, 4000, 1200, 0, 0, mavlink2.MAV_SENSOR_ROTATION_PITCH_270, 0))
        for _ in range(10):
            g.step(now)
            now += STEP
    texts = [(m.severity, m.text) for m in g.decoded("STATUSTEXT")]
    lts = g.decoded("LANDING_TARGET")
    # without telemetry: reported to the autopilot (WARNING) and in the status, not silent
    assert texts[1] == (mavlink2.MAV_SEVERITY_WARNING, "NSL fwd, no distance: region 7 frame 0"), texts
    assert texts[2][0] == mavlink2.MAV_SEVERITY_INFO and texts[2][1].startswith("NSL fwd: region 7"), texts
    assert len(texts) == 3
    warned = [s for s in g.statuses if s.forwarding and "no distance" in s.reason]
    assert warned and "the autopilot must range the target itself" in warned[0].reason
    n_zero = sum(lt.distance == 0 for lt in lts)
    assert n_zero == g.core.counters.targets_without_distance and 10 <= n_zero <= 16
    # with a rangefinder and attitude: the ray to the ground, 12 m below the camera
    u = (0.25, 0.5, 1.0)
    rng = 12.0 * math.dist(u, (0, 0, 0))
    completed = lts[n_zero:]
    assert completed and all(lt.distance > 0 for lt in completed)
    for lt in completed:
        assert (lt.position_valid, lt.distance) == (1, pytest.approx(rng, rel=1e-6))
        assert (lt.x, lt.y, lt.z) == pytest.approx(tuple(12.0 * c for c in u), abs=1e-4)


# -- insane proposals never reach the wire --------------------------------------------------------------

def test_nan_and_infinite_proposals_never_reach_the_autopilot(sim) -> None:  # noqa: ANN001
    import dataclasses

    g: SimGateway = sim(autopilot="ardupilot")
    t0 = 4000 * S
    g.connect(t0)
    m = g.ap.mav
    bad = [("angle_x", float("nan")), ("angle_y", float("inf")), ("distance_m", float("nan")),
           ("size_rad", (float("inf"), 0.1)), ("produced_ns", t0 + 3600 * S)]
    now = t0
    for k in range(20):
        g.ingest(now, m.attitude_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
                 m.local_position_ned_encode(0, 0.0, 0.0, -10.0, 0.0, 0.0, 0.0),
                 m.distance_sensor_encode(0, 20, 4000, 1000, 0, 0, mavlink2.MAV_SENSOR_ROTATION_PITCH_270, 0))
        p = make_proposal(k, now)
        if k % 2:
            p = dataclasses.replace(p, **dict([bad[(k // 2) % len(bad)]]))
        assert g.core.on_proposal(p, now) is (k % 2 == 0)
        for _ in range(10):
            g.step(now)
            now += STEP
    lts = g.decoded("LANDING_TARGET")
    assert len(lts) >= 19
    for lt in lts:
        vals = (lt.angle_x, lt.angle_y, lt.distance, lt.size_x, lt.size_y, lt.x, lt.y, lt.z)
        assert all(math.isfinite(v) for v in vals), vals
        assert (lt.position_valid, lt.z) == (1, pytest.approx(10.0, abs=1e-4))
    assert g.core.counters.rejected() == {"vehicle": 0, "invalid": 8, "future": 2, "stale": 0}
    published = [s for s in g.statuses if s.rejected["invalid"] > 0]  # the 1 Hz status carries the counts
    assert published and published[-1].forwarding and published[-1].last_rejected.startswith(("invalid: ", "future: "))
    texts = [t.text for t in g.decoded("STATUSTEXT")]
    assert [t[:8] for t in texts] == ["NSL hold", "NSL fwd:"], texts
