"""`nsl bench run` smoke run (a few frames, one region count, no Zenoh) and its user errors. No timing is asserted."""

from __future__ import annotations

import json

import numpy as np
import pytest
from nsl_eval.bench import synthetic_labels
from nsl_schemas.dataflow import pipeline
from typer.testing import CliRunner


def _nsl(*args):
    from nsl_cli.main import app

    return CliRunner().invoke(app, list(args))


def test_bench_smoke_writes_the_design_keys(tmp_path):
    out, png = tmp_path / "b.json", tmp_path / "b.png"
    res = _nsl("bench", "run", "--frames", "2", "--warmup", "1", "--regions", "10", "--no-zenoh", "--json", str(out),
               "--png", str(png))
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    for s in pipeline().inprocess:
        assert {"median_ms", "p95_ms", "share"} <= set(doc["stages"][s])
    assert {"median_ms", "p95_ms", "fps"} <= set(doc["e2e"])
    assert doc["rss_mb"] > 0 and doc["inprocess"]["frames"] == 2
    assert doc["regions"]["rows"][0]["target"] == 10 and doc["regions"]["rows"][0]["regions"] >= 1
    assert "skipped" in doc["zenoh"]
    assert sum(doc["stages"][s]["share"] for s in doc["stages"]) == pytest.approx(1.0, abs=0.05)
    assert png.read_bytes()[:4] == b"\x89PNG"
    load = doc["load"]  # the machine's load around the run, and whether it was busy
    assert {"load_1min_before", "load_1min_after", "cores", "busy"} <= set(load) and load["cores"] >= 1
    assert "Load (1 min)" in res.stdout and ("MACHINE BUSY" in res.stdout) == load["busy"]


@pytest.mark.parametrize(("args", "match"), [(["--frames", "0"], ">= 1"), (["--regions", "a"], "comma-separated"),
                                             (["--areas", "gpu"], "unknown --areas"),
                                             (["--areas", "sim", "--area-args", "sim=--x"], "takes no arguments"),
                                             (["--areas", "pssg", "--area-args", "reasoner=--runs 2"], "AREA=ARGS"),
                                             (["--json", "/nonexistent-dir/b.json"], "cannot write")])
def test_bench_user_errors(args, match):
    res = _nsl("bench", "run", "--no-zenoh", *args)
    assert res.exit_code == 2 and match in res.output


@pytest.mark.parametrize("n", [10, 100, 1000])
def test_synthetic_labels_have_no_two_neighbouring_cells_of_one_class(n):
    lab = synthetic_labels(n)
    assert lab.shape == (480, 640) and lab.dtype == np.uint8
    import cv2

    count = 0
    for c in np.unique(lab):
        k, _ = cv2.connectedComponents((lab == c).astype(np.uint8), connectivity=8)
        count += k - 1
    assert 0.8 * n <= count <= 1.2 * n  # every grid cell is its own connected region
