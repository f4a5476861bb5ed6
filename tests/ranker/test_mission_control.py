"""Mission control (docs/DESIGN.md#ranking): a target picked on the image is fixed on the ground and
tracked as the camera moves; hold / abort reach the gateway; every change is acknowledged.

The ground-point tests use the simulator's true camera poses (the target's world point projected
into each frame) and, over real Zenoh with the real ranker stage, a real assessment fed again with
a shifted camera (the whole scene moved by known pixels: a translation of a level camera). The
gateway is the real GatewayCore, fed the real ranker's proposals.
"""

from __future__ import annotations

import dataclasses
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh
from nsl_gateway.core import GatewayConfig, GatewayCore
from nsl_ranker import Ranker
from nsl_ranker.mission import MissionRejected
from nsl_ranker.service import UPSTREAM, ranker_stage
from nsl_runtime import ZenohOptions, run_stage, zenoh_config
from nsl_runtime.ranker_client import RankerClientError, change_state, mission_status, set_mission
from nsl_schemas import Keys, Proposal, decode, encode
from nsl_schemas.messages import Assessment, Attitude, Mission, Region

KEYS = Keys("uav0")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout: float = 10.0) -> bool:
    """Hang guard, not a timing assert."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _sil_assessments(index: int, frames: int) -> tuple[list, list[Assessment]]:
    from nsl_pipeline import Pipeline
    from nsl_sim import render_scenario

    sc = render_scenario("sil", index, 0, frames=frames, size=(240, 320))
    pipe = Pipeline(perception="gt")
    out = []
    for i, f in enumerate(sc.frames):
        r = pipe.process(f.rgb, labels=f.labels, intrinsics=f.intrinsics, altitude_m=f.altitude_m,
                         attitude=Attitude(roll=f.roll, pitch=f.pitch, yaw=f.yaw), frame_id=i, stamp_ns=f.stamp_ns)
        out.append(r.assessment)
    return sc.frames, out


@pytest.fixture(scope="module")
def sil0():
    return _sil_assessments(0, 3)


# -- the core: a picked pixel stays on its ground point ------------------------------------------


@pytest.mark.parametrize("index", [0, 1, 3, 7])
def test_a_picked_target_follows_its_ground_point_as_the_simulated_camera_moves(index):
    from nsl_sim.camera import Pose, project, rotation_world_from_camera

    frames, assessments = _sil_assessments(index, 6)
    f0, (tx, ty) = frames[0], (170.0, 100.0)
    # The true world point under that pixel in frame 0 (the surface height there).
    k = f0.intrinsics
    d = rotation_world_from_camera(f0.roll, f0.pitch, f0.yaw) @ np.array([(tx - k.cx) / k.fx, (ty - k.cy) / k.fy, 1.0])
    world = np.array(f0.position) + (float(f0.height[int(ty), int(tx)]) - f0.position[2]) / d[2] * d
    ranker = Ranker()
    errors, naive = [], []
    for i, (f, a) in enumerate(zip(frames, assessments, strict=True)):
        p = ranker.update(a)
        if i == 0:
            ranker.set_mission(Mission(mode="rescue", target_px=(tx, ty), frame_id=0))
            ground = ranker.mission.target_ground_m
            assert ground is not None and ranker.target_now() == pytest.approx((tx, ty), abs=1e-6)
            continue
        true_px = project(f.intrinsics, Pose(*f.position, f.roll, f.pitch, f.yaw), world[None])[0]
        assert p.target_px is not None and p.mission_seq == ranker.mission.seq
        errors.append(float(np.hypot(*(np.asarray(p.target_px) - true_px))))
        naive.append(float(np.hypot(*(np.array([tx, ty]) - true_px))))
        assert ranker.mission.target_ground_m == ground  # fixed on the ground: only its pixel moves
    # The camera's motion moves the point by 4-40 px per frame; tracked, it stays within a few px.
    assert max(naive) > 15.0, naive
    assert max(errors) < 8.0, (errors, naive)
    assert sum(errors) < 0.35 * sum(naive), (errors, naive)


def test_a_target_given_on_the_ground_and_one_waiting_for_its_frame(sil0):
    _, (a0, a1, a2) = sil0
    r = Ranker()
    r.update(a0)
    px = r.target_now()
    assert px is None
    r.set_mission(Mission(mode="emergency", target_ground_m=(2.0, -3.0)))
    p = r.update(a1)
    assert p.target_px is not None and r.mission.target_ground_m == (2.0, -3.0)
    # A target in a frame the ranker has not seen yet waits for it.
    r.set_mission(Mission(mode="rescue", target_px=(100.0, 80.0), frame_id=2))
    assert r.mission.target_ground_m is None and r.mission.seq == 3
    r.update(a2)
    assert r.mission.target_ground_m is not None and r.target_now() == pytest.approx((100.0, 80.0), abs=1e-6)
    # After a reset the old ground frame is gone: the target is lost, and said so.
    r.reset()
    p = r.update(a0)
    assert p.target_px is None and any("target lost" in s for s in p.reasons), p.reasons
    with pytest.raises(MissionRejected, match="not newer"):
        r.set_mission(Mission(mode="safe", seq=2))
    with pytest.raises(MissionRejected, match="not a finite"):
        r.set_mission(Mission(mode="rescue", target_ground_m=(float("nan"), 1.0)))
    assert r.mission.mode == "rescue" and r.mission.seq == 3  # the refused ones changed nothing


def test_hold_and_abort_proposals_reach_the_real_gateway_as_no_target(sil0):
    _, (a0, a1, a2) = sil0
    gw = GatewayCore(GatewayConfig())
    for s in gw.config.required_stages:
        gw.on_liveliness(s, True)
    r = Ranker()
    now = time.time_ns()

    def through_gateway(p: Proposal):
        p = dataclasses.replace(p, stamp_ns=now - 10_000_000, produced_ns=now, valid_until_ns=0)
        assert gw.on_proposal(p, now)
        d = gw.decide(now)
        return d, gw.landing_target(d, now)

    p = r.update(a0)
    assert p.status == "ok"
    d, lt = through_gateway(p)
    assert d.forwarding and lt is not None
    r.set_mission(dataclasses.replace(r.mission, state="hold", seq=0))
    p = r.update(a1)
    assert p.status == "hold" and p.region_id is not None and p.angle_x is None
    assert p.reasons[0].startswith("mission safe (seq 2) hold by the operator")
    d, lt = through_gateway(p)
    assert d.code == "mission_hold" and not d.forwarding and lt is None
    r.set_mission(dataclasses.replace(r.mission, state="aborted", seq=0))
    p = r.update(a2)
    assert (p.status, p.region_id, p.candidates) == ("aborted", None, [])
    d, lt = through_gateway(p)
    assert d.code == "mission_aborted" and lt is None
    assert decode(encode(p)).status == "aborted"


# -- over real Zenoh: the ranker stage, the client the CLI and the console use -------------------


def _shifted(a: Assessment, dx: int, dy: int, frame: int) -> Assessment:
    """`a` seen from a level camera moved so that the scene shifts by (dx, dy) image px (multiples of
    the region map's cell), as frame `frame`: a pure translation over flat ground."""
    g = a.graph
    h, w = g.region_map.shape
    s = w / g.intrinsics.width
    mx, my = int(round(dx * s)), int(round(dy * s))
    assert (mx / s, my / s) == (dx, dy)
    rmap = np.zeros_like(g.region_map)
    rmap[max(0, my):h + min(0, my), max(0, mx):w + min(0, mx)] = \
        g.region_map[max(0, -my):h - max(0, my), max(0, -mx):w - max(0, mx)]
    W, H = g.intrinsics.width, g.intrinsics.height

    def moved(r: Region) -> Region:
        x0, y0, x1, y1 = r.bbox_px
        box = (min(max(x0 + dx, 0), W), min(max(y0 + dy, 0), H), min(max(x1 + dx, 0), W), min(max(y1 + dy, 0), H))
        return dataclasses.replace(r, centroid_px=(r.centroid_px[0] + dx, r.centroid_px[1] + dy), bbox_px=box)

    stamp = a.stamp_ns + frame * 200_000_000
    graph = dataclasses.replace(g, frame_id=frame, stamp_ns=stamp, region_map=rmap, regions=[moved(r) for r in g.regions],
                                attitude=None, relief=None)
    return dataclasses.replace(a, frame_id=frame, stamp_ns=stamp, graph=graph)


@pytest.fixture
def ranker_bus():
    """A real ranker stage on a loopback endpoint, a client session with the upstream liveliness
    tokens, and the proposals it publishes."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=run_stage, args=(ranker_stage("uav0"), "uav0", ZenohOptions(listen=[endpoint]), stop,
                                                     ready), daemon=True)
    thread.start()
    assert ready.wait(10)
    proposals: list[Proposal] = []
    with zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint]))) as s, \
            s.declare_subscriber(KEYS.proposal, lambda smp: proposals.append(decode(smp.payload.to_bytes()))):
        tokens = [s.liveliness().declare_token(KEYS.alive(st)) for st in UPSTREAM]
        pub = s.declare_publisher(KEYS.assessment)
        assert _wait(lambda: mission_status(s, "uav0", 1.0) is not None)

        def rank(a: Assessment) -> Proposal:
            """Puts `a` until its proposal arrives (the stage keeps only the newest input)."""
            def ranked(p: Proposal) -> bool:  # not refused while an upstream token was not yet seen
                return p.frame_id == a.frame_id and not any(r.endswith("is not alive: not proposing") for r in p.reasons)

            def answered() -> bool:
                if not any(ranked(p) for p in proposals):
                    pub.put(encode(a))
                    return False
                return True

            assert _wait(answered)
            return next(p for p in proposals if ranked(p))

        yield endpoint, s, rank
        for t in tokens:
            t.undeclare()
    stop.set()
    thread.join(10)


def test_rescue_target_set_over_zenoh_stays_on_its_ground_point_as_the_camera_moves(sil0, ranker_bus):
    _, s, rank = ranker_bus
    _, (a0, _, _) = sil0
    base = _shifted(a0, 0, 0, 0)  # level camera, so a scene shift is exactly a ground translation
    assert rank(base).mission_seq == 1
    target = (150.0, 110.0)
    ack = set_mission(s, "uav0", "rescue", target_px=target)
    assert ack.accepted and ack.mission.mode == "rescue" and ack.mission.seq == 2 and ack.request_seq == 2
    assert ack.mission.target_ground_m is not None and ack.target_px == pytest.approx(target, abs=1e-6)
    step = (8, 12)  # image px per frame: the camera moves back and to the left
    for k in range(1, 5):
        p = rank(_shifted(a0, step[0] * k, step[1] * k, k))
        assert p.mission == "rescue" and p.mission_seq == 2
        assert p.target_px == pytest.approx((target[0] + step[0] * k, target[1] + step[1] * k), abs=0.05)
    st = mission_status(s, "uav0")
    assert st.mission.target_ground_m == ack.mission.target_ground_m  # the point did not move on the ground
    gsd = a0.graph.gsd_m
    # The vehicle moved forward (north, the scene went down the image) and left (west).
    assert st.vehicle_ground_m == pytest.approx((4 * step[1] * gsd, -4 * step[0] * gsd), rel=1e-3)
    # Hold, resume, abort: each acknowledged with the next seq and visible in the proposals.
    for k, (state, status) in enumerate((("hold", "hold"), ("active", "ok"), ("aborted", "aborted")), start=5):
        ack = change_state(s, "uav0", state)
        assert (ack.mission.state, ack.mission.seq) == (state, k - 2)
        assert ack.mission.target_ground_m == st.mission.target_ground_m
        p = rank(_shifted(a0, 32, 48, k))
        assert (p.status, p.mission_seq) == (status, k - 2), p.reasons[:2]


def test_a_refused_mission_is_acknowledged_as_refused_and_the_old_one_runs(sil0, ranker_bus):
    _, s, rank = ranker_bus
    rank(sil0[1][0])
    with pytest.raises(RankerClientError, match="outside the 320x240 px image") as exc:
        set_mission(s, "uav0", "rescue", target_px=(900.0, 10.0))
    assert exc.value.kind == "refused" and "still running safe active, seq 1" in str(exc.value)
    assert mission_status(s, "uav0").mission.mode == "safe"


def _nsl(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nsl_cli.main", *args], capture_output=True, text=True, timeout=timeout)


def test_cli_mission_set_is_acknowledged_and_unacknowledged_exits_non_zero(sil0, ranker_bus):
    endpoint, _, rank = ranker_bus
    rank(sil0[1][0])
    res = _nsl("mission", "set", "emergency", "--target-px", "160,120", "--connect", endpoint, "--json", "-")
    assert res.returncode == 0, res.stderr
    import json

    doc = json.loads(res.stdout)
    assert doc["schema"] == "nsl.ranker.mission" and doc["accepted"] and doc["mission"]["mode"] == "emergency"
    assert "mission emergency active (seq 2)" in res.stderr and "target on the ground" in res.stderr
    res = _nsl("mission", "set", "rescue", "--target-px", "999,10", "--connect", endpoint)
    assert res.returncode == 1 and "refused" in res.stderr and "Traceback" not in res.stderr
    res = _nsl("mission", "abort", "--connect", endpoint)
    assert res.returncode == 0 and "mission emergency aborted (seq 3)" in res.stdout, res.stderr
    res = _nsl("mission", "show", "--connect", endpoint)
    assert res.returncode == 0 and "mission emergency aborted (seq 3), latest frame 0" in res.stdout
    assert "target on the ground: N " in res.stdout and "vehicle's nadir: N " in res.stdout
    # A bus without a ranker: a Zenoh peer listening, nobody answering.
    lonely = f"tcp/127.0.0.1:{_free_port()}"
    with zenoh.open(zenoh_config(ZenohOptions(listen=[lonely]))):
        res = _nsl("mission", "hold", "--connect", lonely, "--timeout", "1")
    assert res.returncode == 2, res.stderr
    assert res.stderr.startswith("error: no ranker answered on nsl/uav0/ranker/mission within 1 s")
    res = _nsl("mission", "set", "rescue", "--target-px", "1,2,3")
    assert res.returncode == 2 and "--target-px must be X,Y" in res.stderr
