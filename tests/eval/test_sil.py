"""A small SIL evaluation end to end (real simulator, segmenter, pipeline, baselines) and `nsl eval`.

Frames are rendered at 240 x 320 to keep the suite fast; the harness is the one `nsl eval sil` runs.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from nsl_eval.baselines import safe_mask_touchdown
from nsl_eval.sil import METHODS, SilConfig, SilError, deterministic_part, evaluate, scenario_indices
from nsl_sim import render_scenario
from typer.testing import CliRunner

SMALL = dict(suite="sil", scenarios=(1, 2), runs=1, size=(240, 320), perception="model")
KEYS = {"safe", "land", "succ", "mod_median_px", "mod_p20_px"}


@pytest.fixture(scope="module")
def small_doc():
    return evaluate(SilConfig(**SMALL, workers=1))


def test_small_evaluation_has_the_design_shape(small_doc):
    doc = json.loads(json.dumps(small_doc))  # JSON-serialisable as is
    assert doc["scenarios"] == 2 and doc["runs"] == 1 and doc["suite"] == "sil"
    assert list(doc["methods"]) == list(METHODS)
    for m, s in doc["methods"].items():
        assert KEYS <= set(s), m
        assert 0 <= s["safe"] <= s["land"] <= 2
        assert s["succ"] == pytest.approx(s["safe"] / 2, abs=1e-4)
        assert s["total_runs"] == 2
    assert set(doc["families"]) == {"park", "suburban_houses"}  # families cycle with the index
    assert [s["index"] for s in doc["per_scenario"]] == [1, 2]
    for sc in doc["per_scenario"]:
        for m in METHODS:
            (run,) = sc["runs"][m]
            assert run["run"] == 0
            assert run["land"] == (run["touchdown_px"] is not None)
            assert not run["safe"] or run["land"]
    assert doc["model"]["sha256"] and doc["perception"] == "model"


def test_small_evaluation_is_deterministic_across_runs_and_workers(small_doc):
    again = evaluate(SilConfig(**SMALL, workers=2))
    assert deterministic_part(again) == deterministic_part(small_doc)


def test_gt_perception_baseline_matches_the_baseline_on_the_simulator_labels():
    doc = evaluate(SilConfig(suite="sil", scenarios=(4,), runs=1, size=(240, 320), perception="gt",
                             methods=("safe-mask",), workers=1))
    sc = render_scenario("sil", 4, 0, frames=5, size=(240, 320))
    expect = safe_mask_touchdown(sc.frames[-1].labels)
    got = doc["per_scenario"][0]["runs"]["safe-mask"][0]["touchdown_px"]
    assert got == pytest.approx(list(expect), abs=1e-3)
    assert doc["model"] == {"perception": "gt"}


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"methods": ("neurosymland", "magic")}, "unknown method"),
        ({"methods": ("flow", "flow")}, "listed twice"),
        ({"perception": "oracle"}, "perception must be"),
        ({"perturb": "rain"}, "unknown perturbation"),
        ({"runs": 0}, "runs must be"),
        ({"frames": 1}, "at least 2 frames"),
    ],
)
def test_config_errors(kwargs, match):
    with pytest.raises(SilError, match=match):
        SilConfig(**kwargs).validate()


def test_scenario_selection():
    assert scenario_indices("sil") == tuple(range(72))
    assert scenario_indices("sil", 9) == tuple(range(9))
    assert scenario_indices("sil", 500) == tuple(range(72))
    assert scenario_indices("sil", indices=[5, 3, 5]) == (5, 3)
    with pytest.raises(SilError, match="outside suite"):
        scenario_indices("sil", indices=[72])
    with pytest.raises(SilError, match="unknown suite"):
        scenario_indices("nope")
    with pytest.raises(SilError, match="unbounded"):
        scenario_indices("train")


def _nsl(*args):
    from nsl_cli.main import app

    return CliRunner().invoke(app, list(args))


def test_cli_eval_sil_writes_json_markdown_and_png(tmp_path):
    out = tmp_path / "r.json"
    md = tmp_path / "r.md"
    png = tmp_path / "r.png"
    res = _nsl("eval", "sil", "--scenario", "sil:7", "--runs", "1", "--methods", "safe-mask,flow", "--perception", "gt",
               "--size", "240x320", "--workers", "1", "--no-progress", "--json", str(out), "--md", str(md), "--png", str(png))
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    assert doc["scenarios"] == 1 and set(doc["methods"]) == {"safe-mask", "flow"}
    assert "| safe-mask |" in md.read_text() and "| flow |" in res.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = _nsl("eval", "report", str(out))
    assert res.exit_code == 0 and "| flow |" in res.output


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--methods", "neurosymland,oracle"], "unknown method"),
        (["--scenario", "nope"], "unknown suite"),
        (["--scenario", "sil:99"], "outside suite"),
        (["--scenario", "sil:a,b"], "not an index"),
        (["--perturb", "rain"], "unknown perturbation"),
        (["--perception", "oracle"], "perception must be"),
        (["--size", "big"], "HxW"),
        (["--json", "/nonexistent-dir/x.json"], "does not exist"),
        (["--model", "/nonexistent.onnx"], "does not exist"),
        (["--missions", "/nonexistent.yaml"], "does not exist"),
        (["--pssg", "tile_area"], "NAME=VALUE"),
        (["--pssg", "tile_area=100"], "unknown PSSG setting"),
        (["--pssg", "tile_area_m2=big"], "expected a float"),
        (["--pssg", "track=maybe"], "expected a bool"),
        (["--pssg", "priors=1"], "cannot be set from the command line"),
        (["--pssg", "map_resolution=half"], "map_resolution must be"),
    ],
)
def test_cli_eval_sil_user_errors_exit_2_with_a_message(args, match):
    res = _nsl("eval", "sil", "--no-progress", *args)
    assert res.exit_code == 2
    assert match in res.output
    assert "Traceback" not in res.output


def test_cli_eval_sil_with_a_ranker_file_and_pssg_settings(tmp_path):
    """The settings reach the pipeline (a 20 m disk fits nowhere in the scene) and the document records them."""
    cfg = tmp_path / "big_disk.yaml"
    cfg.write_text("missions:\n  safe:\n    min_clearance_m: 20.0\n")
    out = tmp_path / "r.json"
    args = ["eval", "sil", "--scenario", "sil:7", "--runs", "1", "--methods", "neurosymland", "--perception", "gt",
            "--size", "240x320", "--workers", "1", "--no-progress"]
    res = _nsl(*args, "--json", str(out))
    assert res.exit_code == 0, res.output
    plain = json.loads(out.read_text())
    res = _nsl(*args, "--missions", str(cfg), "--pssg", "map_resolution=frame", "--pssg", "tile_area_m2=150",
               "--json", str(out))
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    assert doc["missions_file"] == str(cfg) and doc["pssg_settings"] == {"map_resolution": "frame", "tile_area_m2": 150.0}
    assert plain["methods"]["neurosymland"]["land"] == 1 and doc["methods"]["neurosymland"]["land"] == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("missions:\n  safe:\n    min_clearance_m: -1\n")
    res = _nsl(*args, "--missions", str(bad))
    assert res.exit_code == 2 and "ranker configuration" in res.output and "Traceback" not in res.output


def test_cli_blame_and_missing_files(tmp_path):
    res = _nsl("eval", "blame", str(tmp_path / "a.json"), str(tmp_path / "b.json"))
    assert res.exit_code == 2 and "cannot read" in res.output
    doc = {"runs": 1, "methods": {"neurosymland": {}}, "per_scenario": [
        {"index": 0, "family": "park", "safe": {"neurosymland": False}, "runs": {"neurosymland": [{"safe": False}]}}]}
    gt = {"runs": 1, "methods": {"neurosymland": {}}, "per_scenario": [
        {"index": 0, "family": "park", "safe": {"neurosymland": True}, "runs": {"neurosymland": [{"safe": True}]}}]}
    (tmp_path / "m.json").write_text(json.dumps(doc))
    (tmp_path / "g.json").write_text(json.dumps(gt))
    res = _nsl("eval", "blame", str(tmp_path / "m.json"), str(tmp_path / "g.json"))
    assert res.exit_code == 0 and "| 0 | park | 0 | 1 | perception |" in res.output


def test_rendered_perturbation_is_applied_deterministically():
    from nsl_eval.sil import render

    cfg = SilConfig(scenarios=(0,), runs=1, size=(240, 320), perturb="haze", frames=2)
    sc, a = render(cfg, 0, 0)
    _, b = render(cfg, 0, 0)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[-1], sc.frames[-1].rgb)


def test_render_cache_gives_the_same_result(tmp_path):
    base = dict(suite="sil", scenarios=(3,), runs=1, size=(240, 320), perception="gt", methods=("safe-mask", "flow"),
                workers=1)
    plain = evaluate(SilConfig(**base))
    first = evaluate(SilConfig(**base, cache_dir=str(tmp_path)))
    assert len(list(tmp_path.rglob("*.npz"))) == 1
    again = evaluate(SilConfig(**base, cache_dir=str(tmp_path)))  # read back from the cache
    assert deterministic_part(plain) == deterministic_part(first) == deterministic_part(again)


def test_cli_sweep_refuses_a_mismatched_clean_run_and_unknown_perturbations(tmp_path):
    doc = {"perturb": "none", "scenario_indices": [0], "runs": 1, "perception": "gt", "size": [480, 640], "seed": 0,
           "methods": {"flow": {}}}
    clean = tmp_path / "clean.json"
    clean.write_text(json.dumps(doc))
    res = _nsl("sweep", "--scenario", "sil:0", "--runs", "1", "--methods", "flow", "--clean", str(clean), "--no-progress")
    assert res.exit_code != 0  # no such top-level command
    res = _nsl("eval", "sweep", "--scenario", "sil:0", "--runs", "1", "--methods", "flow", "--clean", str(clean),
               "--no-progress")  # perception model vs the file's gt
    assert res.exit_code == 2 and "not an unperturbed run" in res.output
    res = _nsl("eval", "sweep", "--perturbs", "rain", "--no-progress")
    assert res.exit_code == 2 and "unknown perturbation" in res.output
