"""Deterministic replay (`nsl_eval.replay`, `nsl replay`): a short real run of a sil scenario through the
in-process cores (the shipped INT8 segmenter on ONNX Runtime), recorded and replayed: 0 differences;
replayed under a changed rule: the differences name the frames and regions; a mid-run rule swap and
mission change are replayed as they happened; a damaged recording is refused with a clear message.
"""

from __future__ import annotations

import json
import time

import pytest
from nsl_eval.replay import MANIFEST, STREAM, Recording, RecordingWriter, ReplayError, record_pipeline, replay
from nsl_reasoner.bridge import load_rules, rules_identity
from nsl_schemas import CameraFrame, Mission, RuleSet
from nsl_schemas.messages import Attitude

TEXT, SHIPPED_ID = load_rules()
# one rule turned around: smooth ground (where the run lands) becomes a hazard
SMOOTH = TEXT.replace("rel hazard(x) = candidate(x), not is_smooth_surface(x)",
                      "rel hazard(x) = candidate(x), is_smooth_surface(x)", 1)
assert SMOOTH != TEXT


@pytest.fixture(scope="module")
def frames() -> list[CameraFrame]:
    import nsl_sim

    sc = nsl_sim.render_scenario(suite="sil", index=0, run=0, frames=4, size=(240, 320))
    t0 = time.time_ns()
    return [CameraFrame(vehicle="uav0", frame_id=k, stamp_ns=t0 + k * 200_000_000, image=f.rgb,
                        intrinsics=f.intrinsics, altitude_m=float(f.altitude_m),
                        attitude=Attitude(roll=float(f.roll), pitch=float(f.pitch), yaw=float(f.yaw)),
                        source=f"sil/0/frame{k}") for k, f in enumerate(sc.frames)]


@pytest.fixture(scope="module")
def pipe():
    from nsl_pipeline import Pipeline

    return Pipeline(perception="model")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, frames, pipe):
    folder = tmp_path_factory.mktemp("rec") / "run"
    from nsl_pipeline import Pipeline

    with RecordingWriter(folder, source="inprocess") as w:
        results = record_pipeline(frames, w, Pipeline(perception="model", segmenter=pipe.segmenter))
    return folder, results


def test_a_recorded_run_replays_with_zero_differences(recorded, pipe):
    folder, results = recorded
    man = json.loads((folder / MANIFEST).read_text())
    assert man["records"]["camera/frame"] == 4 and man["records"]["ranker/proposal"] == 4 and not man["truncated"]
    rep = replay(folder, pipe=pipe)
    assert rep.ok, [d.format() for d in rep.differences]
    assert (rep.frames, rep.assessments, rep.proposals) == (4, 4, 4)
    assert rep.rules == [SHIPPED_ID]
    assert "0 differences, bit for bit" in rep.summary()
    assert any(r.proposal.status == "ok" for r in results)  # a run that decided something


def test_a_changed_rule_is_reported_with_frames_and_regions(recorded, tmp_path, pipe):
    folder, results = recorded
    chosen = {r.proposal.region_id for r in results if r.proposal.status == "ok"}
    cand = tmp_path / "smooth.scl"
    cand.write_text(SMOOTH)
    rep = replay(folder, rules=cand, pipe=pipe)
    assert not rep.ok and rep.rules == [rules_identity("smooth.scl", SMOOTH)]
    regions = {d.region for d in rep.differences if d.what == "region"}
    assert chosen <= regions  # the chosen sites are smooth: their verdicts changed
    assert any(d.what == "proposal" for d in rep.differences)
    assert {d.field for d in rep.differences if d.region in chosen} >= {"hazard", "safe"}
    assert "difference(s) in" in rep.summary() and "regions" in rep.summary()


def test_a_mid_run_swap_and_mission_change_replay_as_they_happened(tmp_path, frames, pipe):
    from nsl_reasoner.hotswap import vet_rules

    area14 = TEXT.replace("rel min_area_m2(13)", "rel min_area_m2(14)", 1)

    def swap(p):
        p.reasoner = vet_rules("area14.scl", area14, like=p.reasoner).reasoner
        return RuleSet(name="area14.scl", text=area14)

    def emergency(p):
        m = Mission(mode="emergency", target_px=(160.0, 120.0))
        p.set_mission(m)
        return m

    from nsl_pipeline import Pipeline

    live = Pipeline(perception="model", segmenter=pipe.segmenter)  # fresh tracks and window, the loaded model
    with RecordingWriter(tmp_path / "swap", source="inprocess") as w:
        res = record_pipeline(frames, w, live, events={1: swap, 2: emergency})
    assert [r.assessment.rules for r in res] == [SHIPPED_ID] + [rules_identity("area14.scl", area14)] * 3
    assert [r.proposal.mission for r in res] == ["safe", "safe", "emergency", "emergency"]
    rep = replay(tmp_path / "swap", pipe=pipe)
    assert rep.ok, [d.format() for d in rep.differences]
    assert rep.rules == [SHIPPED_ID, rules_identity("area14.scl", area14)]


def test_damaged_recordings_are_refused_with_the_file(recorded, tmp_path):
    folder, _ = recorded
    with pytest.raises(ReplayError, match="not a recording"):
        replay(tmp_path)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / MANIFEST).write_text((folder / MANIFEST).read_text())
    (bad / STREAM).write_bytes((folder / STREAM).read_bytes()[:5000] + b"\xc1garbage")
    with pytest.raises(ReplayError, match=f"{STREAM}"):
        list(Recording(bad).records())
    (bad / MANIFEST).write_text('{"format": "other/9"}')
    with pytest.raises(ReplayError, match="format is 'other/9', this replay reads 'nsl-replay/1'"):
        Recording(bad)


def test_the_writer_stops_at_its_bound(tmp_path, frames):
    with RecordingWriter(tmp_path / "small", max_bytes=50_000) as w:
        kept = [w.message("camera/frame", f) for f in frames]
    man = json.loads((tmp_path / "small" / MANIFEST).read_text())
    assert man["truncated"] and man["bytes"] <= 50_000 and kept[-1] is False


def test_nsl_replay_run_exit_codes_and_json(recorded, tmp_path):
    from nsl_cli.main import app
    from typer.testing import CliRunner

    folder, _ = recorded
    run = lambda *a: CliRunner().invoke(app, ["replay", "run", *map(str, a)])  # noqa: E731
    res = run(folder, "--json", tmp_path / "same.json")
    assert res.exit_code == 0 and "0 differences, bit for bit" in res.output, res.output
    assert json.loads((tmp_path / "same.json").read_text())["ok"] is True
    cand = tmp_path / "smooth.scl"
    cand.write_text(SMOOTH)
    res = run(folder, "--rules", cand, "--show", "3", "--json", tmp_path / "diff.json")
    assert res.exit_code == 1 and "difference(s) in" in res.output
    doc = json.loads((tmp_path / "diff.json").read_text())
    assert not doc["ok"] and doc["differences"] and doc["differing_frames"]
    assert res.output.splitlines()[0].lstrip().startswith("frame ") and "proposal" in res.output.splitlines()[0]
    res = run(tmp_path / "nowhere")
    assert res.exit_code == 2 and "is not a folder" in res.output


def test_nsl_replay_record_off_the_bus(tmp_path, frames):
    import socket
    import threading

    import zenoh
    from nsl_cli.main import app
    from nsl_runtime import ZenohOptions, zenoh_config
    from nsl_schemas import Keys, encode
    from typer.testing import CliRunner

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    done = threading.Event()
    with zenoh.open(zenoh_config(ZenohOptions(listen=[ep]))) as s:
        pub = s.declare_publisher(Keys("uav0").frame)

        def feed() -> None:
            k = 0
            while not done.is_set():
                pub.put(encode(frames[k % len(frames)]))
                k += 1
                time.sleep(0.1)

        feeder = threading.Thread(target=feed, daemon=True)
        feeder.start()
        try:
            res = CliRunner().invoke(app, ["replay", "record", str(tmp_path / "bus"), "--connect", ep, "--frames", "3"])
        finally:
            done.set()
            feeder.join(5)
    assert res.exit_code == 0, res.output
    man = json.loads((tmp_path / "bus" / MANIFEST).read_text())
    assert man["source"] == "bus" and man["records"]["camera/frame"] == 3
    res = CliRunner().invoke(app, ["replay", "record", str(tmp_path / "bus"), "--connect", ep, "--frames", "3"])
    assert res.exit_code == 2 and "already holds a recording" in res.output
