"""The closed loop's pieces that need no SITL binary: frames, the camera following a pose, the
safe-zone check of a ground point, the parameter file, the log check, the table."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from nsl_eval.sitl.geometry import WorldFrame, ground_xy, locate, touchdown_safe
from nsl_eval.sitl.params import PRECLAND, sitl_params, write_param_file
from nsl_eval.sitl.report import precland_log, summarize, table
from nsl_sim import Pose
from nsl_sim.scenario import open_scene

from .dflog import write_log

SIZE = (120, 160)


@pytest.fixture(scope="module")
def view():
    return open_scene("sil", 7, 0, frames=3, size=SIZE)


def test_world_and_ned_round_trip_and_axes() -> None:
    w = WorldFrame(3.0, -2.0, 0.5)
    assert w.ned_from_world(3.0, -2.0, 0.0) == (0.0, 0.0, -0.0)
    assert w.ned_from_world(4.0, -2.0, 10.0) == (0.0, 1.0, -10.0)  # 1 m east is NED east
    assert w.ned_from_world(3.0, 0.0, 0.0)[0] == 2.0  # 2 m north
    for p in [(1.5, -7.25, 22.0), (-30.0, 12.0, 0.3)]:
        assert np.allclose(w.world_from_ned(*w.ned_from_world(*p)), p)
    pose = w.camera_pose((2.0, 1.0, -20.0), 0.01, -0.02, -0.3)
    assert (pose.x, pose.y, pose.z) == (4.0, 0.0, 20.0)
    assert math.isclose(pose.yaw, 2 * math.pi - 0.3)
    lat, lon, alt, hdg = (float(v) for v in w.home_arg().split(","))
    assert -90 < lat < 90 and -180 < lon < 180 and math.isclose(hdg, math.degrees(0.5), abs_tol=0.05)


def test_scene_view_renders_the_approach_frame_again(view) -> None:
    f = view.scenario.frames[-1]
    again = view.frame(Pose(*f.position, f.roll, f.pitch, f.yaw), 1.0)
    assert (again.labels == f.labels).mean() > 0.99  # same world and pose; only the sensor noise differs
    assert again.position == pytest.approx(f.position)
    moved = view.frame(Pose(f.position[0] + 6.0, f.position[1], f.position[2], f.roll, f.pitch, f.yaw), 1.0)
    assert (moved.labels != f.labels).mean() > 0.02  # a pose 6 m east sees another part of the world


def test_camera_pose_from_telemetry_sees_what_the_world_pose_sees(view) -> None:
    f = view.scenario.frames[-1]
    w = WorldFrame(float(f.position[0]) - 4.0, float(f.position[1]) + 3.0, 0.0)
    ned = w.ned_from_world(*f.position)
    assert ned[:2] == pytest.approx((-3.0, 4.0))
    g = view.frame(w.camera_pose(ned, f.roll, f.pitch, f.yaw), 1.0)
    assert (g.labels == f.labels).mean() > 0.99


def test_ground_point_of_a_pixel_is_found_again(view) -> None:
    f = view.scenario.frames[-1]
    for px in [(80.0, 60.0), (20.0, 100.0), (150.0, 5.0)]:
        xy = ground_xy(f, px)
        (u, v), miss = locate(f, xy)
        assert abs(u - px[0]) <= 1 and abs(v - px[1]) <= 1 and miss < 0.5
    centre = ground_xy(f, (f.intrinsics.cx, f.intrinsics.cy))
    # a near-nadir camera sees the image centre close below it
    assert math.dist(centre, f.position[:2]) < 0.2 * f.altitude_m


def test_ground_point_of_a_pixel_off_the_image_continues_the_ground_plane(view) -> None:
    # A held point proposed out of view has an image px off the image: its ground point is where
    # the pixel's ray meets the ground, continuing the image's flat ground (not the edge pixel's).
    f = view.scenario.frames[-1]
    h, w = f.labels.shape
    rows = [v for v in range(h) if abs(float(f.height[v, 0])) < 1e-3]
    assert rows, "no flat ground at the left edge"
    v = float(rows[len(rows) // 2])
    inside, just_out, far = ground_xy(f, (0.0, v)), ground_xy(f, (-1.0, v)), ground_xy(f, (-40.0, v))
    step = math.dist(ground_xy(f, (0.0, v)), ground_xy(f, (1.0, v)))  # one pixel's ground spacing
    assert math.dist(inside, just_out) == pytest.approx(step, rel=0.2)
    assert math.dist(inside, far) == pytest.approx(40 * step, rel=0.2)


def test_touchdown_safe_uses_the_final_frames_safe_zone(view) -> None:
    sc = view.scenario
    f = sc.frames[-1]
    safe = np.asarray(sc.safe_mask, bool)
    vs, us = np.nonzero(safe)
    assert len(us) > 0
    i = len(us) // 2
    yes = touchdown_safe(sc, ground_xy(f, (float(us[i]), float(vs[i]))))
    assert yes["safe"] and yes["pixel"] is not None
    vn, un = np.nonzero(~safe[2:-2, 2:-2])
    no = touchdown_safe(sc, ground_xy(f, (float(un[0] + 2), float(vn[0] + 2))))
    assert not no["safe"] and no["pixel"] is not None
    far = touchdown_safe(sc, (f.position[0] + 500.0, f.position[1]))
    assert far == {"safe": False, "pixel": None, "miss_m": far["miss_m"], "judged_on": "none"} and far["miss_m"] > 100
    assert yes["judged_on"] == no["judged_on"] == "final frame"


def test_touchdown_outside_the_final_view_is_judged_on_a_nadir_view_above_it(view) -> None:
    import cv2

    sc = view.scenario
    f = sc.frames[-1]
    safe = np.asarray(sc.safe_mask, bool)
    # The nadir view's safe zone is the final frame's definition: away from the zone's edges they agree.
    deep = [cv2.distanceTransform(m.astype(np.uint8), cv2.DIST_L2, 3) > 6 for m in (safe, ~safe)]
    for m, want in zip(deep, (True, False), strict=True):
        vs, us = np.nonzero(m[8:-8, 8:-8])
        assert len(us) > 0, want
        for j in np.linspace(0, len(us) - 1, 4).astype(int):
            xy = ground_xy(f, (float(us[j] + 8), float(vs[j] + 8)))
            nadir, mask = view.safe_view(Pose(xy[0], xy[1], float(f.position[2]), 0.0, 0.0, float(f.yaw)), view.final_time_s)
            (u, v), miss = locate(nadir, xy)
            assert miss < 0.5 and bool(mask[v, u]) == want, (want, xy)
    # A point the first (higher) frame shows and the final one does not.
    first = sc.frames[0]
    h, w = safe.shape
    outside = [xy for px in ((2.0, 2.0), (w - 3.0, 2.0), (2.0, h - 3.0), (w - 3.0, h - 3.0))
               if locate(f, xy := ground_xy(first, px))[1] > 1.0]
    assert outside
    judged = touchdown_safe(sc, outside[0], view)
    assert judged["judged_on"] == "nadir view" and judged["pixel"] is None and judged["miss_m"] > 1.0
    blind = touchdown_safe(sc, outside[0])
    assert blind["judged_on"] == "none" and not blind["safe"]


def test_touchdown_safe_at_its_own_time_sees_where_people_are_then() -> None:
    from nsl_eval.sitl.geometry import touchdown_safe_at
    from nsl_sim.scenario import agent_positions

    view = open_scene("sil", 10, 0, frames=3, size=SIZE)  # a park: people walking
    scene, t = view._scene, 20.0
    pt, p0 = agent_positions(scene, t), agent_positions(scene, 0.0)
    walkers = np.argsort(-np.hypot(*(pt - p0).T))[:12]
    # Where a walker is at t: safe at 0 s for some (nobody there yet), never safe at t (it is there).
    spots = [scene.path.to_true_xy(*pt[w]) for w in walkers]
    at_t = [touchdown_safe_at(view, xy, t) for xy in spots]
    assert all(v == {"safe": False, "t_s": t} for v in at_t), at_t
    assert any(touchdown_safe_at(view, xy, 0.0)["safe"] for xy in spots)


def test_param_file_has_the_documented_precision_landing_settings(tmp_path: Path) -> None:
    p = sitl_params(lag_s=0.04, extra={"LAND_SPEED": 40})
    for k in ("PLND_ENABLED", "PLND_TYPE", "PLND_EST_TYPE", "RNGFND1_TYPE", "RNGFND1_ORIENT"):
        assert p[k] == PRECLAND[k]
    assert (p["PLND_ENABLED"], p["PLND_TYPE"], p["PLND_EST_TYPE"], p["RNGFND1_TYPE"], p["RNGFND1_ORIENT"]) == (1, 1, 1, 100, 25)
    assert p["PLND_LAG"] == 0.04 and p["LAND_SPEED"] == 40
    path = write_param_file(tmp_path / "x.parm", p)
    back = {k: float(v) for k, v in (ln.split() for ln in path.read_text().splitlines())}
    assert back == pytest.approx(p)
    with pytest.raises(ValueError, match="PLND_LAG"):
        sitl_params(lag_s=0.5)
    with pytest.raises(ValueError, match="not an ArduPilot parameter name"):
        sitl_params(extra={"bad name": 1})


def _pl_rows(t0: float, t1: float, step_ms: int) -> list[tuple[float, int, int]]:
    rows = []
    t = t0
    while t < t1:
        rows.append((t, 1, int(t * 1000) // step_ms * step_ms))
        t += 0.04  # PL is logged at 25 Hz
    return rows


def test_log_check_tells_the_gateway_rate_from_the_proposal_rate(tmp_path: Path) -> None:
    every_repeat = precland_log(write_log(tmp_path / "a.BIN", _pl_rows(10, 30, 100), [(5, 4), (20, 9)]))
    assert every_repeat["interval_ms"]["median"] == pytest.approx(100, abs=1)
    assert every_repeat["measurement_rate_hz"] == pytest.approx(10, abs=0.2)
    assert every_repeat["land_at_s"] == 20 and every_repeat["acquired_fraction_in_land"] == 1.0
    assert every_repeat["measurements_in_land"] == pytest.approx(100, abs=2)
    # repeats with one time_usec: only the proposal rate (here 5 Hz) reaches the estimator
    deduped = precland_log(write_log(tmp_path / "b.BIN", _pl_rows(10, 30, 200), [(20, 9)]))
    assert deduped["interval_ms"]["median"] == pytest.approx(200, abs=1)
    assert deduped["measurements"] == pytest.approx(every_repeat["measurements"] / 2, abs=2)


def _flight(i: int, safe: bool, err: float | None, land: float, open_safe: bool) -> dict:
    return {"suite": "sil", "scenario": i, "run": 0, "family": "f", "safe": safe, "open_loop_safe": open_safe,
            "error_to_proposal_m": err, "time_to_land_s": land, "gateway": {"targets_sent": 300},
            "log": {"measurements": 290, "interval_ms": {"median": 100.0}}}


def test_summary_and_table() -> None:
    flights = [_flight(0, True, 0.1, 30.0, True), _flight(1, False, 0.3, 40.0, True), _flight(2, True, 0.2, 35.0, False),
               {"suite": "sil", "scenario": 3, "run": 0, "error": "timed out waiting for arming"}]
    doc = summarize(flights)
    s = doc["summary"]
    assert (s["flights"], s["flown"], s["safe"], s["open_loop_safe"]) == (4, 3, 2, 2)
    assert s["violations"] == [1]
    assert s["error_to_proposal_m"]["median"] == pytest.approx(0.2)
    assert s["error_to_proposal_m"]["p95"] == pytest.approx(0.29)
    assert s["time_to_land_s"]["median"] == pytest.approx(35.0)
    assert s["failed"] == [{"scenario": 3, "error": "timed out waiting for arming"}]
    text = table(doc)
    assert "failed: timed out waiting for arming" in text and "safe 2/3 flown" in text and "[1]" in text
    assert s["judged_on_nadir_view"] == [] and "nadir view" not in text
    flights[2]["safe_judged_on"] = "nadir view"
    doc = summarize(flights)
    assert doc["summary"]["judged_on_nadir_view"] == [2]
    text = table(doc)
    assert "  yes* " in text.splitlines()[3] and "judged on a nadir view" in text
    assert doc["summary"]["safe_at_touchdown"] == 0 and doc["summary"]["violations_at_touchdown"] == []
    flights[0]["safe_at_touchdown"], flights[1]["safe_at_touchdown"] = False, True  # someone walked in / out
    s = summarize(flights)["summary"]
    assert s["safe_at_touchdown"] == 1 and s["violations_at_touchdown"] == [0] and s["violations"] == [1]
    assert "(then): safe 1, outside where open loop was safe: [0]" in table(summarize(flights))


def test_private_namespace_has_only_a_loopback_that_comes_up() -> None:
    import subprocess
    import sys

    from nsl_eval.sitl.process import SitlError, isolated_command

    code = ("import socket\n"
            "from nsl_eval.sitl.process import bring_loopback_up\n"
            "bring_loopback_up()\n"
            "srv = socket.socket(); srv.bind(('0.0.0.0', 5760)); srv.listen()\n"
            "c = socket.create_connection(('127.0.0.1', 5760), timeout=5)\n"
            "print(sorted(n for _, n in socket.if_nameindex()))\n")
    try:
        argv = isolated_command([sys.executable, "-c", code])
    except SitlError as exc:
        pytest.skip(str(exc))
    r = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "['lo']"  # a port bound to 0.0.0.0 in there is reachable on loopback only


def test_track_plot_draws_a_flight_over_the_scene(view, tmp_path: Path) -> None:
    from nsl_eval.sitl.report import plot_flight

    f0, f = view.scenario.frames[0], view.scenario.frames[-1]
    w = WorldFrame(float(f0.position[0]), float(f0.position[1]), float(f.yaw))
    target = ground_xy(f, (100.0, 50.0))
    n1, e1, _ = w.ned_from_world(*f.position)
    nt, et, _ = w.ned_from_world(target[0], target[1], 0.0)
    track = [(0.1 * i, n1 + (nt - n1) * i / 99, e1 + (et - e1) * i / 99, -f.position[2] * (1 - i / 99)) for i in range(100)]
    result = {"suite": "sil", "scenario": 7, "family": view.scenario.family, "safe": True,
              "approach_world_m": list(f.position), "touchdown_world_m": list(target),
              "last_proposal": {"point_world_m": list(target)}, "error_to_proposal_m": 0.0, "time_to_land_s": 9.9,
              "times_s": {"land_s": 2.0}}
    out = tmp_path / "track.png"
    plot_flight(result, view, w, track, [{"point_world_m": list(target)}], out)
    import cv2

    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 300 and img.shape[1] > 600


def test_open_loop_verdict_from_a_sil_document(tmp_path: Path) -> None:
    import json

    from nsl_eval.sitl.flight import FlightConfig, _open_loop_safe
    from nsl_eval.sitl.process import SitlError

    doc = {"suite": "sil", "perception": "model", "size": [480, 640],
           "per_scenario": [{"index": 7, "runs": {"neurosymland": [{"run": 0, "safe": False}, {"run": 1, "safe": True}]}}]}
    p = tmp_path / "sil.json"
    p.write_text(json.dumps(doc))
    assert _open_loop_safe(FlightConfig(index=7, run=1, open_loop_doc=str(p))) is True
    assert _open_loop_safe(FlightConfig(index=7, run=0, open_loop_doc=str(p))) is False
    with pytest.raises(SitlError, match="no neurosymland run 0 of scenario 8"):
        _open_loop_safe(FlightConfig(index=8, open_loop_doc=str(p)))
    with pytest.raises(SitlError, match="perception"):
        _open_loop_safe(FlightConfig(index=7, perception="gt", open_loop_doc=str(p)))
