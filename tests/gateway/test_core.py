"""The pure core: decisions, TTL, LANDING_TARGET mapping per autopilot, telemetry, schedules."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from nsl_gateway import core
from nsl_gateway.core import (
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_NED,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    GatewayConfig,
    GatewayCore,
    TelemetryTracker,
    Ticker,
    landing_target_from,
    los_body_from_angles,
    rotation_body_to_ned,
    statustext_for,
)
from nsl_schemas.messages import Attitude
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .conftest import make_proposal

S = 1_000_000_000
ALL = ("camera", "segmenter", "pssg", "reasoner", "ranker")


def alive_core(**cfg: object) -> GatewayCore:
    c = GatewayCore(GatewayConfig(**cfg))  # type: ignore[arg-type]
    for s in ALL:
        c.on_liveliness(s, True)
    return c


@pytest.mark.parametrize("name", [n for n in core.__all__ if n.isupper() and n.startswith(("MAV_", "LANDING_"))])
def test_enum_values_match_pymavlink(name: str) -> None:
    # the core declares MAVLink numbers itself so it needs no pymavlink; they must be the dialect's
    assert getattr(core, name) == getattr(mavlink2, name)


# -- decisions ------------------------------------------------------------------------------------

@pytest.mark.parametrize(
    ("events", "now_s", "code", "mav_state"),
    [
        # nothing alive yet: waiting, not an emergency
        ([], 0.0, "waiting_upstream", MAV_STATE_STANDBY),
        # all alive, nothing proposed
        ([("alive", s) for s in ALL], 0.0, "no_proposal", MAV_STATE_STANDBY),
        # a fresh proposal: forward
        ([("alive", s) for s in ALL] + [("ok", 0.0)], 0.5, "forwarding", MAV_STATE_ACTIVE),
        # one TTL after it was produced: expired, even though it was received later
        ([("alive", s) for s in ALL] + [("ok", 0.0)], 1.0, "expired", MAV_STATE_STANDBY),
        # the ranker found nothing safe
        ([("alive", s) for s in ALL] + [("none", 0.0)], 0.1, "no_safe_site", MAV_STATE_STANDBY),
        # an upstream stage lost liveliness: critical, whatever the proposal says
        ([("alive", s) for s in ALL] + [("ok", 0.0), ("dead", "pssg")], 0.1, "upstream_lost", MAV_STATE_CRITICAL),
        # lost beats waiting: pssg died, ranker never came
        ([("alive", s) for s in ALL[:4]] + [("dead", "pssg")], 0.1, "upstream_lost", MAV_STATE_CRITICAL),
        # a stage that comes back restores forwarding
        ([("alive", s) for s in ALL] + [("ok", 0.0), ("dead", "pssg"), ("alive", "pssg")], 0.1, "forwarding", MAV_STATE_ACTIVE),
        # an ok proposal without a bearing cannot be sent
        ([("alive", s) for s in ALL] + [("nobearing", 0.0)], 0.1, "unusable", MAV_STATE_STANDBY),
    ],
)
def test_decision_table(events: list, now_s: float, code: str, mav_state: int) -> None:
    c = GatewayCore(GatewayConfig())
    for kind, arg in events:
        if kind in ("alive", "dead"):
            c.on_liveliness(arg, kind == "alive")
        elif kind == "ok":
            c.on_proposal(make_proposal(1, int(arg * S)), received_ns=int(arg * S))
        elif kind == "none":
            c.on_proposal(make_proposal(1, int(arg * S), status="no_safe_site"), received_ns=int(arg * S))
        elif kind == "nobearing":
            c.on_proposal(make_proposal(1, int(arg * S), angle_x=None, angle_y=None), received_ns=int(arg * S))
    d = c.decide(int(now_s * S))
    assert (d.code, d.mav_state) == (code, mav_state), d.reason
    assert d.forwarding == (code == "forwarding")
    assert d.state == ("forwarding" if code == "forwarding" else "holding")


@pytest.mark.parametrize(
    ("stamp_s", "produced_s", "received_s", "valid_until_s", "now_s", "forwarding"),
    [
        (1.0, 1.5, 1.5, None, 2.49, True),
        (1.0, 1.5, 1.5, None, 2.5, False),  # TTL from produced_ns, not from capture
        # the ranker's window (capture + 1 s) counts from production: 0.5 s of latency does not eat it
        (1.0, 1.5, 1.5, 2.0, 2.2, True),
        (1.0, 1.5, 1.5, 2.0, 2.5, False),
        (1.0, 1.5, 1.5, 1.3, 1.79, True),  # a shorter window wins ...
        (1.0, 1.5, 1.5, 1.3, 1.8, False),
        (1.0, 1.5, 1.5, 6.0, 2.5, False),  # ... a longer one never stretches the TTL
        (1.0, 1.5, 1.5, 1.0, 1.5, False),  # a window that is already over
        (1.0, 1.0, 1.8, None, 2.0, False),  # late delivery does not extend life past produced + TTL
        (1.35, 1.4, 1.0, None, 2.39, True),  # sender clock 0.4 s ahead (within the skew) ...
        (1.35, 1.4, 1.0, None, 2.4, False),  # ... is bounded by arrival + skew + TTL
    ],
)
def test_lifetime_counts_from_production(stamp_s: float, produced_s: float, received_s: float,
                                         valid_until_s: float | None, now_s: float, forwarding: bool) -> None:
    c = alive_core()
    vu = 0 if valid_until_s is None else int(valid_until_s * S)
    p = make_proposal(1, int(produced_s * S), stamp_ns=int(stamp_s * S), valid_until_ns=vu)
    assert c.on_proposal(p, received_ns=int(received_s * S))
    d = c.decide(int(now_s * S))
    assert d.forwarding is forwarding, d.reason
    if not forwarding:  # the age the status reports is the one the rule compared
        assert d.age_s == pytest.approx(now_s - produced_s) and d.age_s >= d.lifetime_s  # type: ignore[operator]


@pytest.mark.parametrize(("ahead_s", "accepted"), [(0.0, True), (0.49, True), (0.51, False), (3600.0, False)])
def test_clock_skew_bound(ahead_s: float, accepted: bool) -> None:
    c = alive_core(max_clock_skew_s=0.5)
    now = 10 * S
    assert c.on_proposal(make_proposal(1, now + int(ahead_s * S)), received_ns=now) is accepted
    assert c.counters.rejected_future == (0 if accepted else 1)


def test_a_proposal_from_the_future_never_displaces_a_valid_one_nor_locks_the_gateway() -> None:
    # "one proposal stamped an hour ahead locks the gateway": it must be refused, counted, reported
    c = alive_core()
    t = 100 * S
    assert c.on_proposal(make_proposal(1, t), received_ns=t)
    hour_ahead = make_proposal(99, t + 3600 * S)
    assert not c.on_proposal(hour_ahead, received_ns=t + S // 10)
    d = c.decide(t + S // 5)
    assert d.forwarding and d.proposal is not None and d.proposal.frame_id == 1
    # the real proposals that follow are all taken
    for k in range(2, 12):
        now = t + k * S // 5
        assert c.on_proposal(make_proposal(k, now), received_ns=now), c.counters.last_rejected
        assert c.decide(now).proposal.frame_id == k  # type: ignore[union-attr]
    assert (c.counters.rejected_future, c.counters.rejected_stale, c.counters.proposals) == (1, 0, 11)
    st = c.status(c.decide(t + 2 * S), t + 2 * S)
    assert st.rejected == {"vehicle": 0, "invalid": 0, "future": 1, "stale": 0}
    assert st.last_rejected.startswith("future: frame 99: produced_ns is 3599.900 s ahead of the gateway's clock")
    # a capture stamp from the future is refused too, even with a sane production time
    assert not c.on_proposal(make_proposal(50, t + 3 * S, stamp_ns=t + 3 * S + 10 * S), received_ns=t + 3 * S)
    assert c.counters.rejected_invalid == 1 and "after it was produced" in c.counters.last_rejected


_INSANE = [
    ("angle_x", float("nan")), ("angle_x", float("inf")), ("angle_y", float("-inf")), ("angle_x", 1.6),
    ("angle_y", -math.pi / 2), ("touchdown_px", (float("nan"), 1.0)), ("offset_m", (float("inf"), 0.0)),
    ("distance_m", float("nan")), ("distance_m", float("inf")), ("distance_m", -3.0), ("distance_m", 0.0),
    ("size_rad", (float("nan"), 0.1)), ("size_rad", (-0.1, 0.1)), ("clearance_m", float("nan")),
    ("clearance_m", -1.0), ("score", float("nan")), ("stamp_ns", -1), ("produced_ns", 2**63),
    ("valid_until_ns", -5), ("region_id", -1),
]


@pytest.mark.parametrize(("field_", "value"), _INSANE, ids=[f"{f}={v}" for f, v in _INSANE])
def test_a_proposal_with_an_insane_number_is_refused_and_the_held_one_kept(field_: str, value: object) -> None:
    import dataclasses

    c = alive_core(autopilot="ardupilot")
    # full telemetry, so an infinite bearing would reach the geometry if it got through
    c.telemetry.attitude(0.0, 0.0, 0.0, S)
    c.telemetry.local_position(0.0, 0.0, -10.0, S)
    c.telemetry.distance_sensor(10.0, 0.2, 40.0, 25, S)
    assert c.on_proposal(make_proposal(1, S), received_ns=S)
    bad = dataclasses.replace(make_proposal(2, S + S // 10), **{field_: value})
    assert not c.on_proposal(bad, received_ns=S + S // 10)
    assert c.counters.rejected_invalid == 1 and field_ in c.counters.last_rejected
    assert c.counters.last_rejected.startswith("invalid: frame 2: ")
    now = S + S // 5
    d = c.decide(now)
    assert d.forwarding and d.proposal.frame_id == 1  # type: ignore[union-attr]
    lt = c.landing_target(d, now)
    assert lt is not None and all(math.isfinite(v) for v in (lt.angle_x, lt.angle_y, lt.distance, lt.x, lt.y, lt.z))


_any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)
_maybe_pair = st.none() | st.tuples(_any_float, _any_float)


@settings(max_examples=300, deadline=None)
@given(
    ax=st.none() | _any_float, ay=st.none() | _any_float, dist=st.none() | _any_float, size=_maybe_pair,
    td=st.tuples(_any_float, _any_float), off=_maybe_pair, clearance=st.none() | _any_float, score=_any_float,
    d_produced=st.integers(-10 * S, 10 * S) | st.sampled_from([3600 * S, -3600 * S]),
    d_stamp=st.integers(-2 * S, 2 * S), valid_until=st.integers(-(2**40), 2**63 - 1),
)
def test_no_proposal_breaks_the_gateway_or_puts_a_bad_number_on_the_wire(
        ax, ay, dist, size, td, off, clearance, score, d_produced: int, d_stamp: int, valid_until: int) -> None:  # noqa: ANN001
    import dataclasses

    now = 1000 * S
    c = alive_core(autopilot="ardupilot")
    c.telemetry.attitude(0.05, -0.1, 0.3, now)
    c.telemetry.local_position(1.0, 2.0, -12.0, now)
    c.telemetry.distance_sensor(12.0, 0.2, 40.0, 25, now)
    assert c.on_proposal(make_proposal(1, now), received_ns=now)
    produced = now + d_produced
    p = dataclasses.replace(make_proposal(2, max(produced, 1)), angle_x=ax, angle_y=ay, distance_m=dist, size_rad=size,
                            touchdown_px=td, offset_m=off, clearance_m=clearance, score=score,
                            stamp_ns=max(0, produced + d_stamp), produced_ns=produced, valid_until_ns=valid_until)
    accepted = c.on_proposal(p, received_ns=now)
    held = c.proposal
    assert held is not None
    if accepted:
        assert held is p and p.produced_ns <= now + c.skew_ns and p.stamp_ns <= now + c.skew_ns
    else:
        assert held.frame_id == 1 and sum(c.counters.rejected().values()) == 1
    for dt in (0, S // 10, S // 2):
        d = c.decide(now + dt)
        lt = c.landing_target(d, now + dt)
        if lt is not None:
            vals = (lt.angle_x, lt.angle_y, lt.distance, lt.size_x, lt.size_y, lt.x, lt.y, lt.z)
            assert all(math.isfinite(v) for v in vals), vals
            assert abs(lt.angle_x) < math.pi / 2 and abs(lt.angle_y) < math.pi / 2 and lt.distance > 0
        statustext_for(d)
        c.status(d, now + dt)


def test_geometry_refuses_a_bearing_that_is_not_one_with_a_clear_error() -> None:
    # an infinite bearing used to raise "math domain error" from deep inside the projection
    for ax in (float("inf"), float("nan"), math.pi / 2):
        with pytest.raises(ValueError, match="angle_x = .* is not a bearing"):
            landing_target_from(make_proposal(7, S, angle_x=ax), "ardupilot", altitude_m=10.0, attitude=Attitude())


def test_ttl_is_configurable() -> None:
    c = alive_core(ttl_s=0.25)
    c.on_proposal(make_proposal(1, 0), received_ns=0)
    assert c.decide(int(0.24 * S)).forwarding
    assert not c.decide(int(0.25 * S)).forwarding


def test_older_and_foreign_proposals_are_rejected_and_counted() -> None:
    c = alive_core()
    assert c.on_proposal(make_proposal(5, 2 * S), received_ns=2 * S)
    assert not c.on_proposal(make_proposal(4, 1 * S), received_ns=2 * S)  # arrived late, out of order
    assert not c.on_proposal(make_proposal(6, 3 * S, vehicle="uav9"), received_ns=3 * S)
    assert c.proposal is not None and c.proposal.frame_id == 5
    assert (c.counters.proposals, c.counters.rejected_stale, c.counters.rejected_vehicle) == (1, 1, 1)
    assert c.counters.last_rejected == "vehicle: frame 6 is for vehicle 'uav9', not 'uav0'"


def test_no_safe_site_replaces_a_forwarded_proposal_at_once() -> None:
    c = alive_core()
    c.on_proposal(make_proposal(1, 0), received_ns=0)
    assert c.decide(int(0.1 * S)).forwarding
    c.on_proposal(make_proposal(2, int(0.2 * S), status="no_safe_site"), received_ns=int(0.2 * S))
    assert c.decide(int(0.2 * S)).code == "no_safe_site"


def test_change_detection_ignores_growing_ages_but_not_new_lost_stages() -> None:
    c = alive_core()
    c.on_proposal(make_proposal(1, 0), received_ns=0)
    assert c.changed(c.decide(0))  # first decision is a change
    assert not c.changed(c.decide(int(0.5 * S)))
    assert c.changed(c.decide(int(1.5 * S)))  # expired
    assert not c.changed(c.decide(int(2.5 * S)))  # still expired, older
    c.on_liveliness("pssg", False)
    assert c.changed(c.decide(3 * S))
    c.on_liveliness("camera", False)
    assert c.changed(c.decide(3 * S))  # a second stage lost is news
    assert c.counters.state_changes == 4


def test_required_stages_can_be_empty_and_unknown_ones_refused() -> None:
    c = GatewayCore(GatewayConfig(required_stages=()))
    assert c.decide(0).code == "no_proposal"
    with pytest.raises(ValueError, match="unknown required stages"):
        GatewayConfig(required_stages=("camera", "lidar"))


@pytest.mark.parametrize("field_, value", [("ttl_s", 0.0), ("target_rate_hz", -1.0), ("heartbeat_rate_hz", 0.0),
                                           ("telemetry_max_age_s", 0.0), ("autopilot", "inav"),
                                           ("max_clock_skew_s", -0.1), ("max_clock_skew_s", float("nan"))])
def test_config_validation_names_the_field(field_: str, value: object) -> None:
    with pytest.raises(ValueError, match=field_):
        GatewayConfig(**{field_: value})  # type: ignore[arg-type]


def test_autopilot_config_overrides_heartbeat() -> None:
    c = GatewayCore(GatewayConfig(autopilot="px4"))
    c.on_autopilot("ardupilot")
    assert c.autopilot == "px4"
    c2 = GatewayCore(GatewayConfig())
    assert c2.autopilot == "unknown"
    c2.on_autopilot("ardupilot")
    assert c2.autopilot == "ardupilot"


@pytest.mark.parametrize(("ap", "expected"), [(3, "ardupilot"), (12, "px4"), (8, None), (0, "unknown")])
def test_autopilot_from_heartbeat(ap: int, expected: str | None) -> None:
    assert core.autopilot_from_heartbeat(ap) == expected


def test_status_message_reports_decision() -> None:
    c = alive_core()
    c.on_proposal(make_proposal(42, 0), received_ns=0)
    st = c.status(c.decide(int(0.1 * S)), int(0.1 * S), link="udpout:x:1", targets_sent=3)
    assert (st.state, st.forwarding, st.last_proposal_frame, st.targets_sent, st.frame_id) == ("forwarding", True, 42, 3, 42)
    assert st.reason.startswith("forwarding: region 7")
    st2 = c.status(c.decide(2 * S), 2 * S)
    assert (st2.state, st2.forwarding) == ("holding", False) and st2.reason.startswith("expired: ")


@pytest.mark.parametrize(
    ("setup", "severity", "prefix"),
    [
        (lambda c: c.on_proposal(make_proposal(1, 0), received_ns=0), 6, "NSL fwd: region 7"),
        (lambda c: c.on_liveliness("reasoner", False), 2, "NSL hold: upstream lost: reasoner"),
        (lambda c: None, 5, "NSL hold: no proposal received"),
    ],
)
def test_statustext_is_short_and_graded(setup, severity: int, prefix: str) -> None:  # noqa: ANN001
    c = alive_core()
    setup(c)
    sev, text = statustext_for(c.decide(int(0.1 * S)))
    assert sev == severity and text.startswith(prefix) and len(text) <= 50


def test_statustext_truncates_long_reasons() -> None:
    c = GatewayCore(GatewayConfig())
    for s in ALL:
        c.on_liveliness(s, True)
        c.on_liveliness(s, False)
    _, text = statustext_for(c.decide(0))
    assert len(text) == 50 and text.startswith("NSL hold: upstream lost: camera,")


# -- geometry ---------------------------------------------------------------------------------------

def test_line_of_sight_matches_ardupilot_convention() -> None:
    # ArduPilot AC_PrecLand_MAVLink: (-tan(angle_y), tan(angle_x), 1) normalised
    u = los_body_from_angles(0.2, -0.1)
    n = math.sqrt(math.tan(0.1) ** 2 + math.tan(0.2) ** 2 + 1)
    assert u == pytest.approx((math.tan(0.1) / n, math.tan(0.2) / n, 1 / n))


@pytest.mark.parametrize(("att", "v", "expected"), [
    (Attitude(), (1, 0, 0), (1, 0, 0)),
    (Attitude(yaw=math.pi / 2), (1, 0, 0), (0, 1, 0)),  # nose east
    (Attitude(pitch=math.pi / 2), (1, 0, 0), (0, 0, -1)),  # nose up
    (Attitude(roll=math.pi / 2), (0, 1, 0), (0, 0, 1)),  # right wing down
])
def test_rotation_body_to_ned(att: Attitude, v: tuple, expected: tuple) -> None:
    r = rotation_body_to_ned(att)
    out = tuple(sum(r[i][j] * v[j] for j in range(3)) for i in range(3))
    assert out == pytest.approx(expected, abs=1e-12)


def test_ardupilot_level_nadir_target_is_straight_below() -> None:
    p = make_proposal(1, S, angle_x=0.0, angle_y=0.0, size_rad=(0.1, 0.2))
    t = landing_target_from(p, "ardupilot", altitude_m=20.0, attitude=Attitude())
    assert (t.frame, t.position_valid) == (MAV_FRAME_BODY_FRD, 1)
    assert (t.x, t.y, t.z, t.distance) == pytest.approx((0.0, 0.0, 20.0, 20.0))
    assert (t.size_x, t.size_y, t.type, t.q) == (0.1, 0.2, 3, (1.0, 0.0, 0.0, 0.0))
    assert t.time_usec == p.stamp_ns // 1000


def test_ardupilot_position_is_camera_to_target_in_body_frd() -> None:
    # level, target right of and above the image centre: ahead and to the right of the vehicle
    p = make_proposal(1, S, angle_x=math.atan(0.5), angle_y=-math.atan(0.25))
    t = landing_target_from(p, "ardupilot", altitude_m=10.0, attitude=Attitude(yaw=1.0))
    assert (t.x, t.y, t.z) == pytest.approx((2.5, 5.0, 10.0))
    assert t.distance == pytest.approx(math.sqrt(2.5**2 + 5**2 + 10**2))
    # ArduPilot recovers the line of sight as (x, y, z) / distance: it must be the bearing's
    u = los_body_from_angles(p.angle_x, p.angle_y)  # type: ignore[arg-type]
    assert (t.x / t.distance, t.y / t.distance, t.z / t.distance) == pytest.approx(u)


def test_ardupilot_pitched_vehicle_sees_ground_point_along_tilted_ray() -> None:
    # nose down 0.3 rad, target on the optical axis: the ray meets the ground ahead at alt*tan(0.3)
    p = make_proposal(1, S, angle_x=0.0, angle_y=0.0)
    t = landing_target_from(p, "ardupilot", altitude_m=10.0, attitude=Attitude(pitch=-0.3))
    rng = 10.0 / math.cos(0.3)
    assert (t.x, t.y, t.z, t.distance) == pytest.approx((0.0, 0.0, rng, rng))


def test_px4_position_is_target_in_local_ned() -> None:
    p = make_proposal(1, S, angle_x=math.atan(0.5), angle_y=-math.atan(0.25))
    t = landing_target_from(p, "px4", altitude_m=10.0, attitude=Attitude(yaw=math.pi / 2),
                            local_ned_m=(100.0, -50.0, -10.0))
    assert (t.frame, t.position_valid) == (MAV_FRAME_LOCAL_NED, 1)
    # nose east: body forward 2.5 m -> east +2.5, body right 5 m -> south (north -5)
    assert (t.x, t.y, t.z) == pytest.approx((95.0, -47.5, 0.0))


@pytest.mark.parametrize(
    ("ap", "kw", "frame"),
    [
        ("px4", dict(altitude_m=10.0, attitude=Attitude()), MAV_FRAME_LOCAL_NED),  # no local position
        ("ardupilot", dict(altitude_m=None, attitude=Attitude()), MAV_FRAME_BODY_FRD),  # no altitude
        ("ardupilot", dict(altitude_m=10.0, attitude=None), MAV_FRAME_BODY_FRD),  # no attitude
        ("ardupilot", dict(altitude_m=10.0, attitude=Attitude(roll=math.pi)), MAV_FRAME_BODY_FRD),  # camera faces the sky
        ("unknown", dict(altitude_m=10.0, attitude=Attitude(), local_ned_m=(0.0, 0.0, 0.0)), MAV_FRAME_BODY_FRD),
    ],
)
def test_angles_only_when_position_cannot_be_known(ap: str, kw: dict, frame: int) -> None:
    p = make_proposal(1, S, angle_x=0.1, angle_y=0.2, distance_m=12.0)
    t = landing_target_from(p, ap, **kw)  # type: ignore[arg-type]
    assert (t.frame, t.position_valid, t.x, t.y, t.z) == (frame, 0, 0.0, 0.0, 0.0)
    assert (t.angle_x, t.angle_y, t.distance) == pytest.approx((0.1, 0.2, 12.0))


@pytest.mark.parametrize(
    ("ap", "feed", "att", "expected"),
    [
        # rangefinder and attitude: the ray to the ground plane (ArduPilot also gets the position)
        ("ardupilot", lambda t: (t.attitude(0.0, 0.0, 0.0, 0), t.distance_sensor(10.0, 0.2, 40.0, 25, 0)), Attitude(),
         10.0 * math.sqrt(1.25)),
        # nose down 0.3 rad, bearing on the optical axis: slant range alt / cos(0.3) along the tilted ray
        ("px4", lambda t: (t.attitude(0.0, -0.3, 0.0, 0), t.global_position(47.0, 8.0, 500.0, 10.0, 0)), None,
         10.0 / math.cos(0.3)),
        ("unknown", lambda t: (t.attitude(0.0, 0.0, 0.0, 0), t.distance_sensor(10.0, 0.2, 40.0, 25, 0)), Attitude(),
         10.0 * math.sqrt(1.25)),
        # altitude without attitude: altitude / cos(off-nadir angle), as if level
        ("ardupilot", lambda t: t.global_position(47.0, 8.0, 500.0, 10.0, 0), None, 10.0 * math.sqrt(1.25)),
    ],
)
def test_a_proposal_without_distance_is_completed_from_telemetry(ap: str, feed, att, expected: float) -> None:  # noqa: ANN001
    c = alive_core(autopilot="auto" if ap == "unknown" else ap)
    feed(c.telemetry)
    ax = 0.0 if ap == "px4" else math.atan(0.5)
    c.on_proposal(make_proposal(1, 0, angle_x=ax, angle_y=0.0, distance_m=None), received_ns=0)
    d = c.decide(int(0.1 * S))
    assert d.forwarding and d.warning == "" and "no distance" not in d.reason
    t = c.landing_target(d, int(0.1 * S))
    assert t is not None and t.distance == pytest.approx(expected)
    if ap == "ardupilot" and att is not None:
        assert t.position_valid == 1 and (t.x, t.y, t.z) == pytest.approx((0.0, 5.0, 10.0))
    assert c.counters.targets_without_distance == 0


def test_no_distance_and_no_telemetry_is_reported_not_sent_silently() -> None:
    c = alive_core(autopilot="ardupilot")
    c.on_proposal(make_proposal(4, 0, distance_m=None), received_ns=0)
    d = c.decide(int(0.1 * S))
    assert d.forwarding and d.warning == core.NO_DISTANCE and c.changed(d)
    assert statustext_for(d) == (core.MAV_SEVERITY_WARNING, "NSL fwd, no distance: region 7 frame 4")
    st = c.status(d, int(0.1 * S))
    assert st.forwarding and "angles only, no distance" in st.reason and "range the target itself" in st.reason
    t = c.landing_target(d, int(0.1 * S))
    assert t is not None and (t.distance, t.position_valid) == (0.0, 0)
    assert c.counters.targets_without_distance == 1
    # telemetry arrives: completed, and that is a change worth announcing
    c.telemetry.distance_sensor(8.0, 0.2, 40.0, 25, int(0.2 * S))
    d2 = c.decide(int(0.2 * S))
    assert d2.warning == "" and c.changed(d2) and statustext_for(d2)[0] == core.MAV_SEVERITY_INFO
    assert c.landing_target(d2, int(0.2 * S)).distance > 0  # type: ignore[union-attr]


def test_unknown_distance_is_zero_and_missing_bearing_raises() -> None:
    t = landing_target_from(make_proposal(1, S, distance_m=None, size_rad=None), "ardupilot")
    assert (t.distance, t.size_x, t.size_y) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="no bearing"):
        landing_target_from(make_proposal(3, S, angle_x=None), "px4")


def test_core_landing_target_uses_fresh_telemetry_only() -> None:
    c = alive_core(autopilot="ardupilot", telemetry_max_age_s=0.5)
    c.telemetry.attitude(0.0, 0.0, 0.0, 0)
    c.telemetry.distance_sensor(15.0, 0.2, 40.0, 25, 0)
    c.on_proposal(make_proposal(1, 0, angle_x=0.0, angle_y=0.0), received_ns=0)
    t = c.landing_target(c.decide(int(0.4 * S)), int(0.4 * S))
    assert t is not None and t.position_valid == 1 and t.z == pytest.approx(15.0)
    t2 = c.landing_target(c.decide(int(0.6 * S)), int(0.6 * S))  # telemetry now stale
    assert t2 is not None and t2.position_valid == 0
    assert c.landing_target(c.decide(2 * S), 2 * S) is None  # holding


# -- telemetry --------------------------------------------------------------------------------------

@pytest.mark.parametrize(
    ("reading", "used"),
    [
        ((12.0, 0.2, 40.0, 25, 0), True),
        ((12.0, 0.2, 40.0, 0, 0), False),  # forward-facing
        ((45.0, 0.2, 40.0, 25, 0), False),  # beyond max range
        ((0.1, 0.2, 40.0, 25, 0), False),  # below min range
        ((12.0, 0.2, 40.0, 25, 1), False),  # signal quality 1 = invalid
        ((float("nan"), 0.2, 40.0, 25, 0), False),
    ],
)
def test_distance_sensor_acceptance(reading: tuple, used: bool) -> None:
    t = TelemetryTracker()
    cur, lo, hi, orient, q = reading
    assert t.distance_sensor(cur, lo, hi, orient, 0, signal_quality=q) is used
    assert (t.altitude_now(0) is not None) is used


def test_altitude_prefers_tilt_corrected_rangefinder_then_relative_altitude() -> None:
    t = TelemetryTracker(max_age_s=1.0)
    t.global_position(47.0, 8.0, 500.0, 30.0, 0)
    assert t.altitude_now(0) == 30.0
    t.distance_sensor(20.0, 0.2, 40.0, 25, 0)
    assert t.altitude_now(0) == 20.0
    t.attitude(0.1, 0.2, 0.0, 0)
    assert t.altitude_now(0) == pytest.approx(20.0 * math.cos(0.1) * math.cos(0.2))
    assert t.altitude_now(int(1.5 * S)) is None  # everything stale


def test_telemetry_message_holds_fresh_values_only() -> None:
    t = TelemetryTracker(max_age_s=1.0)
    t.attitude(0.01, -0.02, 1.5, 0)
    t.global_position(47.5, 8.5, 420.0, 25.0, int(0.5 * S))
    t.local_position(1.0, 2.0, -25.0, int(0.5 * S))
    t.attitude(float("nan"), 0.0, 0.0, int(0.6 * S))  # ignored
    m = t.message("uav0", int(0.9 * S))
    assert m.attitude == Attitude(roll=0.01, pitch=-0.02, yaw=1.5)
    assert (m.lat_deg, m.lon_deg, m.alt_msl_m, m.relative_alt_m, m.altitude_m) == (47.5, 8.5, 420.0, 25.0, 25.0)
    assert m.local_ned_m == (1.0, 2.0, -25.0) and m.rangefinder_m is None and m.stamp_ns == int(0.5 * S)
    m2 = t.message("uav0", int(1.2 * S))
    assert m2.attitude is None and m2.lat_deg == 47.5
    t.global_position(None, None, 420.0, 25.0, int(1.3 * S))  # no fix: position not replaced
    assert t.message("uav0", int(1.3 * S)).lat_deg == 47.5


# -- schedule ---------------------------------------------------------------------------------------

@pytest.mark.parametrize(("rate", "step_ms", "dur_s", "expected"), [(10.0, 10, 3.0, 30), (1.0, 10, 5.0, 5),
                                                                     (10.0, 7, 2.0, 20), (50.0, 1, 1.0, 50)])
def test_ticker_rate(rate: float, step_ms: int, dur_s: float, expected: int) -> None:
    tk = Ticker(rate)
    n = sum(tk.due(t * 1_000_000) for t in range(0, int(dur_s * 1000), step_ms))
    assert n == expected


def test_ticker_does_not_burst_after_a_stall_and_reset_fires_now() -> None:
    tk = Ticker(10.0)
    assert tk.due(0)
    assert tk.due(5 * S)  # five seconds late: one firing, not fifty
    assert not tk.due(5 * S + 50_000_000)
    tk.reset(5 * S + 60_000_000)
    assert tk.due(5 * S + 60_000_000)
    with pytest.raises(ValueError):
        Ticker(0.0)


# -- repeats re-projected from a point fixed at capture time ------------------------------------------

def _anchored_core(ap: str) -> GatewayCore:
    c = alive_core(autopilot=ap, telemetry_max_age_s=0.5)
    # at capture (t = 0): level, nose north, 10 m up at the origin
    c.telemetry.attitude(0.0, 0.0, 0.0, 0)
    c.telemetry.local_position(0.0, 0.0, -10.0, 0)
    c.telemetry.distance_sensor(10.0, 0.2, 40.0, 25, 0)
    # the touchdown point 5 m ahead: angle_y = -atan(0.5)
    c.on_proposal(make_proposal(1, int(0.05 * S), angle_x=0.0, angle_y=-math.atan(0.5)), received_ns=int(0.3 * S))
    return c


@pytest.mark.parametrize("ap", ["ardupilot", "px4"])
def test_unchanged_state_gives_the_proposals_own_target(ap: str) -> None:
    c = _anchored_core(ap)
    now = int(0.3 * S)
    for t in (int(0.25 * S), now):
        c.telemetry.attitude(0.0, 0.0, 0.0, t)
        c.telemetry.local_position(0.0, 0.0, -10.0, t)
    got = c.landing_target(c.decide(now), now)
    direct = landing_target_from(c.proposal, ap, altitude_m=10.0, attitude=Attitude(), local_ned_m=(0.0, 0.0, -10.0))  # type: ignore[arg-type]
    assert got is not None
    for f in ("frame", "angle_x", "angle_y", "distance", "x", "y", "z", "position_valid"):
        assert getattr(got, f) == pytest.approx(getattr(direct, f), abs=1e-9), f


@pytest.mark.parametrize(
    ("now_att", "now_pos", "ardupilot_xyz", "angles"),
    [
        # turned to face east: the point (5 m north) is now 5 m to the left
        (Attitude(yaw=math.pi / 2), (0.0, 0.0, -10.0), (0.0, -5.0, 10.0), (-math.atan(0.5), 0.0)),
        # flew 2 m north: the point is 3 m ahead
        (Attitude(), (2.0, 0.0, -10.0), (3.0, 0.0, 10.0), (0.0, -math.atan(0.3))),
        # descended to 5 m: same point, steeper
        (Attitude(), (0.0, 0.0, -5.0), (5.0, 0.0, 5.0), (0.0, -math.atan(1.0))),
    ],
)
def test_repeats_follow_the_vehicle(now_att: Attitude, now_pos: tuple, ardupilot_xyz: tuple, angles: tuple) -> None:
    for ap in ("ardupilot", "px4"):
        c = _anchored_core(ap)
        now = int(0.3 * S)
        c.telemetry.attitude(now_att.roll, now_att.pitch, now_att.yaw, now)
        c.telemetry.local_position(*now_pos, now)
        t = c.landing_target(c.decide(now), now)
        assert t is not None and t.position_valid == 1
        assert (t.angle_x, t.angle_y) == pytest.approx(angles, abs=1e-9)
        assert t.distance == pytest.approx(math.dist(ardupilot_xyz, (0, 0, 0)))
        if ap == "ardupilot":
            assert (t.x, t.y, t.z) == pytest.approx(ardupilot_xyz, abs=1e-9)
        else:  # PX4 gets the fixed point itself, on the ground 5 m north of the origin
            assert (t.x, t.y, t.z) == pytest.approx((5.0, 0.0, 0.0), abs=1e-9)


def test_anchor_uses_the_state_at_capture_not_at_arrival() -> None:
    c = alive_core(autopilot="ardupilot", telemetry_max_age_s=0.5)
    for t_s, yaw in ((0.0, 0.0), (0.3, math.pi / 2)):  # captured facing north, facing east on arrival
        c.telemetry.attitude(0.0, 0.0, yaw, int(t_s * S))
        c.telemetry.local_position(0.0, 0.0, -10.0, int(t_s * S))
        c.telemetry.distance_sensor(10.0, 0.2, 40.0, 25, int(t_s * S))
    c.on_proposal(make_proposal(1, int(0.25 * S), stamp_ns=int(0.02 * S), angle_x=0.0, angle_y=-math.atan(0.5)), int(0.3 * S))
    t = c.landing_target(c.decide(int(0.3 * S)), int(0.3 * S))
    # seen ahead at capture (north); facing east now, so it is on the left
    assert t is not None and (t.x, t.y, t.z) == pytest.approx((0.0, -5.0, 10.0), abs=1e-9)


def test_unknown_autopilot_gets_reprojected_angles_only() -> None:
    c = _anchored_core("ardupilot")
    c2 = GatewayCore(GatewayConfig(telemetry_max_age_s=0.5))
    c2.telemetry, c2._alive, c2._seen = c.telemetry, c._alive, c._seen  # same state, autopilot unknown
    c2.on_proposal(c.proposal, received_ns=int(0.3 * S))  # type: ignore[arg-type]
    now = int(0.3 * S)
    c2.telemetry.attitude(0.0, 0.0, math.pi / 2, now)
    c2.telemetry.local_position(0.0, 0.0, -10.0, now)
    t = c2.landing_target(c2.decide(now), now)
    assert t is not None and (t.position_valid, t.frame) == (0, MAV_FRAME_BODY_FRD)
    assert (t.angle_x, t.angle_y) == pytest.approx((-math.atan(0.5), 0.0))


# -- the touchdown point held while each proposal proves it clear ------------------------------------

def _north(c: GatewayCore, frame: int, t_s: float, metres: float, clearance_m: float | None) -> float:
    """Offer a proposal whose point is `metres` north of a level vehicle 10 m up at the origin; the
    PX4 target's north coordinate sent for it."""
    t = int(t_s * S)
    c.telemetry.attitude(0.0, 0.0, 0.0, t)
    c.telemetry.local_position(0.0, 0.0, -10.0, t)
    c.telemetry.distance_sensor(10.0, 0.2, 40.0, 25, t)
    p = dataclasses.replace(make_proposal(frame, t + int(0.05 * S), stamp_ns=t, angle_x=0.0,
                                          angle_y=-math.atan(metres / 10.0)), clearance_m=clearance_m)
    assert c.on_proposal(p, received_ns=t + int(0.06 * S))
    now = t + int(0.07 * S)
    target = c.landing_target(c.decide(now), now)
    assert target is not None
    return target.x


def test_held_point_stays_while_each_proposal_proves_it_clear() -> None:
    c = alive_core(autopilot="px4", telemetry_max_age_s=0.5, hold_clearance_m=2.0)
    assert _north(c, 1, 0.0, 5.0, clearance_m=4.0) == pytest.approx(5.0)
    # 1 m further, 4 m clear around it: the held point is >= 3 m clear, more than the 2 m asked for
    assert _north(c, 2, 0.2, 6.0, clearance_m=4.0) == pytest.approx(5.0)
    d = c.decide(int(0.27 * S))
    assert "touchdown of frame 1 held, 1.0 m off, 3.0 m clear" in d.reason
    assert c.held_target_ned() == pytest.approx((5.0, 0.0, 0.0))
    # 3 m from the held point with 4 m clear: only 1 m is proven there, so the new point is taken
    assert _north(c, 3, 0.4, 8.0, clearance_m=4.0) == pytest.approx(8.0)
    assert (c.counters.held, c.counters.hold_released) == (1, 1)
    assert "held" not in c.decide(int(0.47 * S)).reason
    # without a clearance in the proposal nothing is proven: followed
    assert _north(c, 4, 0.6, 8.5, clearance_m=None) == pytest.approx(8.5)


def test_no_hold_follows_every_proposal_and_abort_forgets_the_point() -> None:
    c = alive_core(autopilot="px4", telemetry_max_age_s=0.5)  # the default: no hold
    _north(c, 1, 0.0, 5.0, clearance_m=4.0)
    assert _north(c, 2, 0.2, 6.0, clearance_m=4.0) == pytest.approx(6.0)
    assert c.held_target_ned() == pytest.approx((6.0, 0.0, 0.0)) and c.counters.held == 0
    c = alive_core(autopilot="px4", telemetry_max_age_s=0.5, hold_clearance_m=2.0)
    _north(c, 1, 0.0, 5.0, clearance_m=4.0)
    aborted = dataclasses.replace(make_proposal(2, int(0.25 * S), status="no_safe_site"), status="aborted")
    assert c.on_proposal(aborted, received_ns=int(0.26 * S)) and c.held_target_ned() is None
    assert _north(c, 3, 0.4, 6.0, clearance_m=4.0) == pytest.approx(6.0)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_hold_clearance_is_checked(bad: float) -> None:
    with pytest.raises(ValueError, match="hold_clearance_m must be zero or positive"):
        GatewayConfig(hold_clearance_m=bad)
