"""`nsl rules stats` on a JSON-lines recording (rules eval --record) and a ground-station .rrd."""

from __future__ import annotations

import json

import numpy as np
import pytest
from nsl_reasoner.fixtures import fixture_graph
from nsl_rulebench.record import AssessmentRecorder, read_jsonl
from nsl_rulebench.stats import RuleStats, parse_proof_line
from nsl_schemas.messages import Assessment, Fact, Proof, RegionVerdict

from .conftest import invoke


def _assessment(frame: int, proofs: dict[int, list[tuple[float, str]]]) -> Assessment:
    verdicts = [RegionVerdict(id=rid, hazard=max(p for p, _ in ps), safe=0.0, landable=1.0,
                              hazard_proofs=[Proof(prob=p, rules=[r], facts=[Fact(pred="grass", args=[rid], p=0.9)])
                                             for p, r in ps]) for rid, ps in proofs.items()]
    return Assessment(frame_id=frame, verdicts=verdicts, graph=fixture_graph([], []))


def test_counts_triggers_frames_and_weights():
    st = RuleStats(min_weight=0.5)
    st.add(_assessment(0, {1: [(0.9, "r_a"), (0.6, "r_a"), (0.2, "r_b")], 2: [(0.7, "r_a")]}))
    st.add(_assessment(1, {1: [(0.3, "r_a")], 2: [(0.8, "r_b")]}))
    a, b = st.rules["r_a"], st.rules["r_b"]
    assert (a.triggers, a.frames, a.proofs) == (2, 1, 4)  # regions 1 and 2 in frame 0
    assert a.mean_weight == pytest.approx((0.9 + 0.7) / 2)  # the strongest proof per firing
    assert a.mean_weight_all == pytest.approx((0.9 + 0.6 + 0.7 + 0.3) / 4)
    assert (b.triggers, b.frames, b.proofs) == (1, 1, 2) and b.mean_weight == pytest.approx(0.8)
    other = RuleStats()
    other.merge(st)
    assert other.to_json() == st.to_json()


def test_jsonl_round_trip(tmp_path):
    a = _assessment(4, {7: [(0.8, "r_hazard_x")]})
    p = tmp_path / "r.jsonl"
    with AssessmentRecorder(p) as rec:
        rec.write(a, {"role": "baseline"})
    (back, ctx), = list(read_jsonl(p))
    assert ctx == {"role": "baseline"} and back.frame_id == 4
    assert back.verdicts[0].hazard_proofs[0].rules == ["r_hazard_x"]
    assert back.verdicts[0].hazard_proofs[0].facts[0].args == [7]


def test_stats_of_an_eval_recording(eval_run):
    _, doc, _, record = eval_run
    lines = record.read_text().splitlines()
    assert len(lines) == 2 * 3  # two rule sets x 3 frames
    res = invoke("rules", "stats", record, "--json")
    assert res.exit_code == 0, res.output
    groups = json.loads(res.output)["groups"]
    base = next(v for k, v in groups.items() if k.startswith("baseline"))
    # the recording gives the same table as the evaluator computed on the fly
    assert base["rules"] == {k: v for k, v in doc["baseline"]["rule_stats"]["rules"].items() if v["proofs"]}
    text = invoke("rules", "stats", record)
    assert text.exit_code == 0 and "triggers" in text.output and "candidate no_candidates.scl@" in text.output


def _painted_labels() -> np.ndarray:
    """(120, 160) class map: a lawn with a paved pad, a person beside the pad and a tree."""
    from nsl_schemas.taxonomy import CLASS_ID

    lab = np.full((120, 160), CLASS_ID["grass"], np.uint8)
    lab[30:80, 40:100] = CLASS_ID["paved_area"]
    lab[50:56, 104:108] = CLASS_ID["person"]
    lab[85:110, 120:150] = CLASS_ID["tree"]
    return lab


def test_stats_of_a_ground_station_recording(tmp_path):
    """A real .rrd written by the ground station's translator and recorder from a pipeline run."""
    from nsl_groundstation.blueprint import blueprint
    from nsl_groundstation.explain import chosen_site_proofs
    from nsl_groundstation.recorder import Outputs, Recorder
    from nsl_groundstation.translate import Translator
    from nsl_pipeline import Pipeline
    from nsl_schemas.messages import Intrinsics

    k = Intrinsics(fx=160.0, fy=160.0, cx=80.0, cy=60.0, width=160, height=120)
    path = tmp_path / "ground.rrd"
    rec = Recorder.open(Outputs(save=path), blueprint(["uav0"]), strict=True)
    tr = Translator()
    pipe = Pipeline(perception="gt")
    hazard_lines = 0
    for i in range(3):
        r = pipe.process(None, intrinsics=k, labels=_painted_labels(), altitude_m=20.0, frame_id=i,
                         stamp_ns=(i + 1) * 500_000_000)
        rec.log(tr.translate(r.assessment))
        rec.log(tr.translate(r.proposal))
        # what the ground station logs as text under {v}/proposal/proofs for this proposal
        hazard_lines += sum(1 for line in chosen_site_proofs(r.proposal, r.assessment) if line.kind == "hazard")
    rec.close()
    assert hazard_lines > 0
    res = invoke("rules", "stats", path, "--json")
    assert res.exit_code == 0, res.output
    (name, g), = json.loads(res.output)["groups"].items()
    assert "uav0" in name and g["frames"] == 3
    assert sum(s["proofs"] for s in g["rules"].values()) == hazard_lines
    bad = tmp_path / "bad.rrd"
    bad.write_bytes(b"not a recording")
    res = invoke("rules", "stats", bad)
    assert res.exit_code == 2 and "not a readable Rerun recording" in res.output


def test_proof_line_parser():
    assert parse_proof_line("hazard(r12) 0.83 because r_hazard_near_person: near_to(r12, r31) 0.91") == (
        "hazard", 12, 0.83, ["r_hazard_near_person"])
    assert parse_proof_line("hazard(r3) 0.50 because r_a <- r_b: x(r3) 0.5")[3] == ["r_a", "r_b"]
    assert parse_proof_line("frame 3: no safe site") is None


def test_bad_recordings(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_text('{"schema": "nsl.pssg.graph"}\n')
    res = invoke("rules", "stats", p)
    assert res.exit_code == 2 and "x.jsonl:1: not an Assessment line" in res.output


def test_live_stats_over_zenoh(tmp_path):
    """The running system's assessment stream on loopback: a publisher peer and `rules stats --live`."""
    import socket
    import threading
    import time

    import zenoh
    from nsl_rulebench.live import collect_live
    from nsl_runtime import ZenohOptions, zenoh_config
    from nsl_schemas import Keys, encode

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    ready, out = threading.Event(), {}

    def listen() -> None:
        out["res"] = collect_live(ZenohOptions(listen=[endpoint]), "uav7", duration_s=20.0, max_frames=3, ready=ready)

    t = threading.Thread(target=listen, daemon=True)
    t.start()
    assert ready.wait(10)
    pub_session = zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint])))
    try:
        pub = pub_session.declare_publisher(Keys("uav7").assessment)
        end = time.monotonic() + 10
        while not pub.matching_status.matching and time.monotonic() < end:
            time.sleep(0.02)
        pub.put(b"\x01not msgpack")  # counted and skipped, like every receiver does
        for i in range(3):
            a = _assessment(i, {1: [(0.9, "r_hazard_live")]})
            a.vehicle = "uav7"
            pub.put(encode(a))
        t.join(20)
    finally:
        pub_session.close()
    res = out["res"]
    assert res.ended_by == "frames" and res.received == 3 and res.errors == 1
    assert res.stats.rules["r_hazard_live"].triggers == 3 and res.stats.rules["r_hazard_live"].frames == 3
    # the command: nothing publishes here, so it says so after its listening time
    free = f"tcp/127.0.0.1:{port}"
    r = invoke("rules", "stats", "--live", "--vehicle", "uav7", "--duration", "0.3", "--listen", free)
    assert r.exit_code == 2 and "no assessment arrived" in r.output
