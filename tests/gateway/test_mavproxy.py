"""The gateway's stream as an independent ground station (MAVProxy 1.8) receives and logs it.

MAVProxy listens on udpin:127.0.0.1:PORT, the gateway sends with udpout:, and MAVProxy's tlog,
decoded by mavlogdump.py, is what the assertions read. The scenario test drives the gateway on a
simulated clock (10 ms steps), so rates and the one-TTL cut-off are checked by counting messages,
not by timing the machine; the real-time test only reports the rates MAVProxy saw.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from pathlib import Path

import pytest
from nsl_gateway.core import GatewayConfig, GatewayCore, los_body_from_angles
from nsl_gateway.link import GatewayLink, MavlinkLink

from .conftest import MavProxy, Peer, make_proposal, wait_until

pytestmark = pytest.mark.timeout(90)

MS = 1_000_000
S = 1_000_000_000
GW = (1, 191)
STAGES = ("camera", "segmenter", "pssg", "reasoner", "ranker")


def connect(mp: MavProxy, link: MavlinkLink) -> None:
    """Heartbeat until MAVProxy's own GCS heartbeat comes back: it is then connected and logging."""
    seen: list = []

    def turn() -> bool:
        link.heartbeat(1)  # MAV_STATE_BOOT: the gateway itself never sends it, so these are easy to drop
        seen.extend(m for m in link.poll() if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 255)
        if not mp.alive():
            raise AssertionError(f"MAVProxy exited:\n{mp.output()}")
        return bool(seen)

    try:
        wait_until(turn, 30, "MAVProxy to connect", step_s=0.2)
    except AssertionError as e:
        raise AssertionError(f"{e}; MAVProxy said:\n{mp.output()}") from None


def _probe(row: dict) -> bool:
    return row["type"] == "HEARTBEAT" and row["data"]["system_status"] == 1


def angles_for(frame_id: int) -> tuple[float, float]:
    return (0.01 * (frame_id % 7) - 0.03, -0.02 + 0.005 * (frame_id % 5))


def test_mavproxy_logs_the_stream_with_fields_rates_and_cutoffs(mavproxy, tmp_path: Path) -> None:  # noqa: ANN001
    mp: MavProxy = mavproxy()
    link = MavlinkLink(f"udpout:127.0.0.1:{mp.port}")
    try:
        connect(mp, link)
        cfg = GatewayConfig(autopilot="ardupilot", ttl_s=1.0, target_rate_hz=10.0)
        core = GatewayCore(cfg)
        gl = GatewayLink(core, link, request_streams=False)
        t0 = time.time_ns()
        wall_start = time.time()
        for s in STAGES:
            core.on_liveliness(s, True)
        # phases (simulated seconds): A no proposal, B proposals at 5 Hz, C none (expire),
        # D proposals again, E pssg dies while proposals keep coming
        b0, b1, d0, d1, e1 = 2.0, 5.0, 7.5, 9.5, 11.5
        proposals: dict[int, tuple[int, tuple[float, float]]] = {}  # time_usec -> (frame, angles)
        fid, last_b_ns = 0, 0
        step, n_steps = 10 * MS, int(e1 * 100)
        for i in range(n_steps + 1):
            now = t0 + i * step
            ts = i * step / S
            # level at 25 m: the position fields can be filled
            core.telemetry.attitude(0.0, 0.0, 0.3, now)
            core.telemetry.distance_sensor(25.0, 0.2, 40.0, 25, now)
            if i % 20 == 0 and (b0 <= ts < b1 or d0 <= ts < e1):
                fid += 1
                ax, ay = angles_for(fid)
                p = make_proposal(fid, now, angle_x=ax, angle_y=ay, size_rad=(0.12, 0.09))
                core.on_proposal(p, now)
                proposals[p.stamp_ns // 1000] = (fid, (ax, ay))
                if ts < b1:
                    last_b_ns = now
            if abs(ts - d1) < 1e-9:
                core.on_liveliness("pssg", False)
            gl.step(now)
            time.sleep(0.0005)  # let MAVProxy keep up; the clock is simulated
        sim_end_ns = t0 + n_steps * step
        time.sleep(0.5)
    finally:
        link.close()
        mp.stop()

    rows = [r for r in mp.decode() if r["src"] == GW and r["t"] >= wall_start and not _probe(r)]
    (tmp_path / "gateway_rows.json").write_text(json.dumps(rows))
    hbs = [r["data"] for r in rows if r["type"] == "HEARTBEAT"]
    lts = [r["data"] for r in rows if r["type"] == "LANDING_TARGET"]
    texts = [r["data"] for r in rows if r["type"] == "STATUSTEXT"]

    # HEARTBEAT: companion identity, 1 Hz on the simulated clock, MAV_STATE following health
    assert all((h["type"], h["autopilot"]) == (18, 8) for h in hbs)
    assert abs(len(hbs) - (e1 + 1)) <= 1, len(hbs)
    states = [h["system_status"] for h in hbs]
    dedup = [s for k, s in enumerate(states) if k == 0 or s != states[k - 1]]
    assert dedup == [3, 4, 3, 4, 5], states  # STANDBY, ACTIVE, STANDBY (expired), ACTIVE, CRITICAL

    # STATUSTEXT: one per state change, graded
    got = [(t["severity"], t["text"].split(":")[0] + ":" + t["text"].split(":")[1][:9]) for t in texts]
    assert got == [(5, "NSL hold: no propo"), (6, "NSL fwd: region 7"), (5, "NSL hold: proposal"),
                   (6, "NSL fwd: region 7"), (2, "NSL hold: upstream")], texts
    assert texts[-1]["text"] == "NSL hold: upstream lost: pssg"

    # LANDING_TARGET fields: ArduPilot body FRD, angles from the proposal, position on flat ground
    assert lts
    for lt in lts:
        fid_, (ax, ay) = proposals[lt["time_usec"]]
        assert (lt["frame"], lt["position_valid"], lt["type"], lt["q"]) == (12, 1, 3, [1.0, 0.0, 0.0, 0.0])
        assert (lt["angle_x"], lt["angle_y"]) == pytest.approx((ax, ay), abs=1e-6)
        assert (lt["size_x"], lt["size_y"]) == pytest.approx((0.12, 0.09), abs=1e-6)
        u = los_body_from_angles(ax, ay)
        rng = 25.0 / u[2]
        assert (lt["x"], lt["y"], lt["z"]) == pytest.approx(tuple(rng * c for c in u), abs=1e-3)
        assert lt["distance"] == pytest.approx(math.sqrt(lt["x"] ** 2 + lt["y"] ** 2 + lt["z"] ** 2), rel=1e-5)

    # no target between a hold announcement and the next forwarding one (tlog order)
    seq = [r["type"] if r["type"] != "STATUSTEXT" else r["data"]["text"][:8] for r in rows]
    holding = False
    for kind in seq:
        if kind.startswith("NSL "):
            holding = kind.startswith("NSL hold")
        elif kind == "LANDING_TARGET":
            assert not holding, "a LANDING_TARGET was sent while holding"

    # rates and cut-offs, on the simulated clock (each target carries its proposal's capture time)
    period_us = 100_000
    in_b = [lt for lt in lts if lt["time_usec"] < (last_b_ns + S // 2) // 1000]
    in_d = [lt for lt in lts if lt["time_usec"] >= (t0 + int(d0 * S) - 50 * MS) // 1000]
    assert len(in_b) + len(in_d) == len(lts)
    # phase B: from the first proposal to one TTL after the last one, 10 Hz
    expected_b = math.ceil(((last_b_ns + S) - (t0 + int(b0 * S))) / (period_us * 1000))
    assert abs(len(in_b) - expected_b) <= 1, (len(in_b), expected_b)
    # the last proposal of B is sent for one TTL at most, then the stream stops
    last_b_stamp = (last_b_ns - 50 * MS) // 1000
    assert 1 <= sum(lt["time_usec"] == last_b_stamp for lt in lts) <= 11
    # phase D: 10 Hz until pssg dies; nothing of what came after
    expected_d = math.ceil((d1 - d0) * 10)
    assert abs(len(in_d) - expected_d) <= 1, (len(in_d), expected_d)
    death_us = (t0 + int(d1 * S)) // 1000
    assert all(lt["time_usec"] < death_us for lt in lts)
    assert sim_end_ns > t0


def test_mavproxy_real_time_rates(mavproxy, capsys) -> None:  # noqa: ANN001
    """Real clock: fresh proposals at 5 Hz for 2 s, then none. Reports what MAVProxy measured."""
    mp: MavProxy = mavproxy()
    link = MavlinkLink(f"udpout:127.0.0.1:{mp.port}")
    try:
        connect(mp, link)
        core = GatewayCore(GatewayConfig(required_stages=(), autopilot="ardupilot"))
        gl = GatewayLink(core, link, request_streams=False)
        start = time.time()
        fid = 0
        next_p = time.time_ns()
        stop_p = start + 2.0
        last_proposal = start
        while time.time() < stop_p + 1.5:
            now = time.time_ns()
            if now >= next_p and time.time() < stop_p:
                fid += 1
                core.on_proposal(make_proposal(fid, now), now)
                next_p = now + 200 * MS
                last_proposal = now / S
            gl.step(now)
            link.wait(0.005)
        time.sleep(0.3)
    finally:
        link.close()
        mp.stop()
    rows = [r for r in mp.decode() if r["src"] == GW and r["t"] >= start and not _probe(r)]
    lt_t = [r["t"] for r in rows if r["type"] == "LANDING_TARGET"]
    hb_t = [r["t"] for r in rows if r["type"] == "HEARTBEAT"]
    assert len(lt_t) >= 2 and len(hb_t) >= 2
    gaps = [b - a for a, b in zip(lt_t, lt_t[1:], strict=False)]
    report = {
        "landing_target_hz": (len(lt_t) - 1) / (lt_t[-1] - lt_t[0]),
        "landing_target_gap_ms_median": statistics.median(gaps) * 1e3,
        "landing_target_gap_ms_max": max(gaps) * 1e3,
        "heartbeat_hz": (len(hb_t) - 1) / (hb_t[-1] - hb_t[0]),
        "last_target_after_last_proposal_s": lt_t[-1] - last_proposal,
        "targets": len(lt_t),
    }
    with capsys.disabled():
        print("\nMAVProxy tlog (real clock):", json.dumps({k: round(v, 3) for k, v in report.items()}))


def test_mavproxy_signed_link(mavproxy, tmp_path: Path) -> None:  # noqa: ANN001
    """MAVProxy with the same passphrase and unsigned refused: it logs our signed stream; we accept
    its signed heartbeats and refuse an unsigned peer. An unsigned sender to MAVProxy is not logged."""
    from nsl_gateway.link import read_signing_key

    keyfile = tmp_path / "mavlink.key"
    keyfile.write_text("correct-horse-battery\n")
    mp: MavProxy = mavproxy(signing_passphrase="correct-horse-battery")
    link = MavlinkLink(f"udpout:127.0.0.1:{mp.port}", signing_key=read_signing_key(keyfile))
    rogue_to_mavproxy = Peer(("127.0.0.1", mp.port), sysid=1, compid=192)
    try:
        connect(mp, link)  # only MAVProxy's signed heartbeats can have come through
        assert link.mav.signing.goodsig_count >= 1
        core = GatewayCore(GatewayConfig(required_stages=(), autopilot="px4"))
        gl = GatewayLink(core, link, request_streams=False)
        addr = link.local_address()
        assert addr is not None
        rogue_to_us = Peer(("127.0.0.1", addr[1]), sysid=1, compid=1)
        start = time.time()
        fid = 0
        end = time.time() + 2.0
        while time.time() < end:
            now = time.time_ns()
            fid += 1
            core.on_proposal(make_proposal(fid, now), now)
            rogue_to_us.heartbeat(autopilot=12)
            rogue_to_mavproxy.heartbeat(autopilot=8, mav_type=18)
            rogue_to_mavproxy.mav.landing_target_send(int(time.time() * 1e6), 5, 12, 0.5, 0.5, 1.0, 0.0, 0.0)
            for _ in range(10):
                gl.step(time.time_ns())
                link.wait(0.01)
        time.sleep(0.3)
        gl.step(time.time_ns())
        rogue_to_us.close()
    finally:
        link.close()
        rogue_to_mavproxy.close()
        mp.stop()
    assert link.counters.rejected_unsigned >= 10 and gl.autopilot_id is None
    rows = [r for r in mp.decode() if r["t"] >= start and not _probe(r)]
    ours = [r for r in rows if r["src"] == GW]
    assert {r["type"] for r in ours} >= {"HEARTBEAT", "LANDING_TARGET"}
    assert all(r["data"]["frame"] == 1 for r in ours if r["type"] == "LANDING_TARGET")  # PX4: local NED
    assert not [r for r in rows if r["src"] == (1, 192)], "MAVProxy logged unsigned traffic"


def test_mavproxy_sees_every_repeat_stamped_with_its_telemetry(mavproxy) -> None:  # noqa: ANN001
    """Re-projected repeats as an independent ground station logs them: each carries the arrival time
    of the telemetry it was re-projected from, strictly increasing, so none is a duplicate."""
    from .test_stream import _body_vector, _pose

    mp: MavProxy = mavproxy()
    link = MavlinkLink(f"udpout:127.0.0.1:{mp.port}")
    try:
        connect(mp, link)
        core = GatewayCore(GatewayConfig(required_stages=(), autopilot="ardupilot", telemetry_max_age_s=0.5))
        gl = GatewayLink(core, link, request_streams=False)
        t0 = time.time_ns() // (50 * MS) * (50 * MS)
        wall_start = time.time()
        samples: set[int] = set()
        captures = {t0 + int((0.5 + 0.2 * k) * S): k for k in range(8)}
        pending: list = []
        for i in range(301):  # 3 s of simulated time in 10 ms steps
            now = t0 + i * 10 * MS
            t_s = (now - t0) / S
            if i % 5 == 0:  # 20 Hz pose
                att, pos = _pose(t_s)
                core.telemetry.attitude(att.roll, att.pitch, att.yaw, now)
                core.telemetry.local_position(*pos, now)
                core.telemetry.distance_sensor(10.0, 0.2, 40.0, 25, now)
                samples.add(now)
            if now in captures:
                vb = _body_vector(t_s)
                pending.append(make_proposal(captures[now], now + 300 * MS, stamp_ns=now, distance_m=None,
                                             angle_x=math.atan2(vb[1], vb[2]), angle_y=math.atan2(-vb[0], vb[2])))
            for p in [p for p in pending if p.produced_ns <= now]:
                assert core.on_proposal(p, now)
                pending.remove(p)
            gl.step(now)
            time.sleep(0.0005)
        sent = gl.targets_sent
        time.sleep(0.5)
    finally:
        link.close()
        mp.stop()
    lts = [r["data"] for r in mp.decode() if r["src"] == GW and r["t"] >= wall_start and r["type"] == "LANDING_TARGET"]
    assert len(lts) == sent >= 20
    stamps = [lt["time_usec"] for lt in lts]
    assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False)), stamps
    for lt in lts:
        assert lt["time_usec"] * 1000 in samples
        vb = _body_vector((lt["time_usec"] * 1000 - t0) / S)
        assert (lt["x"], lt["y"], lt["z"]) == pytest.approx(vb, abs=1e-4)
