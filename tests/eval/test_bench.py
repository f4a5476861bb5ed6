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


def test_the_bench_frames_file_is_a_camera_source(tmp_path):
    # The Zenoh layouts' camera sends the very frames the in-process pipeline ran on.
    from nsl_camera.sources import open_source
    from nsl_eval.bench import render_frames

    path = render_frames(6, tmp_path / "frames.npz", size=(48, 64))
    data = np.load(path)
    got = list(open_source(str(path)))
    assert len(got) == 6
    for i, f in enumerate(got):
        assert np.array_equal(f.rgb, data["rgb"][i]) and f.altitude_m == float(data["altitude"][i])
        k = f.intrinsics
        assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (float(data["fx"][i]), float(data["fy"][i]),
                                                               float(data["cx"][i]), float(data["cy"][i]), 64, 48)
        assert f.attitude is None and f.name == f"frames.npz#{i}"


@pytest.mark.parametrize(("arrays", "match"), [
    ({"fx": None, "altitude": None}, "missing fx, altitude"),
    ({"rgb": np.zeros((2, 4, 4), np.uint8)}, "rgb must be (N, H, W, 3) uint8"),
    ({"altitude": np.array([30.0])}, "altitude must hold one finite number per frame (2)"),
    ({"fx": np.array([np.nan, 1.0])}, "fx must hold one finite number per frame"),
    ({"fx": np.array([-1.0, 1.0])}, "frame 0: "),
])
def test_a_bad_frames_file_is_refused_naming_what(tmp_path, arrays, match):
    import re

    from nsl_camera.sources import SourceError, open_source

    good = {"rgb": np.zeros((2, 4, 4, 3), np.uint8), "fx": np.ones(2), "fy": np.ones(2), "cx": np.full(2, 2.0),
            "cy": np.full(2, 2.0), "altitude": np.full(2, 30.0)}
    merged = {k: v for k, v in {**good, **arrays}.items() if v is not None}
    path = tmp_path / "bad.npz"
    np.savez(path, **merged)
    with pytest.raises(SourceError, match=re.escape(str(path)) + ".*" + re.escape(match)):
        open_source(str(path))
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(SourceError, match="not a readable frames file"):
        open_source(str(tmp_path / "junk.npz"))


def test_decisions_agree_on_status_and_a_touchdown_within_a_pixel():
    from nsl_eval.bench import same_decisions

    ours = [[0, "ok", 10.0, 20.0], [1, "no_safe_site", None, None], [2, "ok", 5.0, 5.0], [3, "ok", 1.0, 1.0]]
    theirs = [[0, "ok", 10.6, 20.0], [1, "no_safe_site", None, None], [2, "ok", 9.0, 8.0], [3, "no_safe_site", None, None],
              [9, "ok", 0.0, 0.0]]
    assert same_decisions(ours, theirs) == {"frames": 4, "same": 2, "max_touchdown_px": 5.0}
