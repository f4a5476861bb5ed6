"""`nsl bench run --areas scale` (nsl_eval.bench_scale): a real two-replica run over Zenoh with real
stage processes, the table it feeds and its argument errors. No timing is asserted."""

from __future__ import annotations

import numpy as np
import pytest
from nsl_eval import bench
from nsl_eval.bench_scale import CONFIGS, distributed, main, table, write_folder


def _frames(path, n: int = 2):
    rng = np.random.default_rng(0)
    np.savez(path, rgb=rng.integers(0, 255, (n, 96, 128, 3), dtype=np.uint8), fx=np.full(n, 100.0),
             fy=np.full(n, 100.0), cx=np.full(n, 64.0), cy=np.full(n, 48.0), altitude=np.full(n, 30.0),
             scenario=np.zeros(n, int))
    return path


def test_the_area_is_registered_and_the_folder_carries_the_camera_model(tmp_path):
    assert bench.AREAS["scale"] == "nsl_eval.bench_scale" and bench.area_takes_argv("scale")
    cam = write_folder(_frames(tmp_path / "f.npz"), tmp_path / "frames")
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == ["0000.bmp", "0001.bmp"]
    assert cam == {"hfov_deg": pytest.approx(2 * np.degrees(np.arctan(64 / 100.0)), abs=1e-3), "altitude_m": 30.0}


def test_unknown_configuration_is_refused():
    with pytest.raises(SystemExit, match="unknown configuration 'rep9'"):
        main(["--configs", "seg1,rep9"])


@pytest.mark.slow
def test_two_replicas_share_the_frames_and_the_table_reads_the_row(tmp_path):
    cam = write_folder(_frames(tmp_path / "f.npz"), tmp_path / "frames")
    row = distributed("rep2", tmp_path / "frames", cam, fps=8.0, proposals=4, warmup=1, timeout_s=240)
    assert row["replicas"] == 2 and row["pinned"] == list(CONFIGS["rep2"][1]) and row["proposals"] == 4
    seg = [h for h in row["health"] if h["stage"] == "segmenter"]
    assert len(seg) == 2 and all(h["processed"] >= 1 for h in seg)  # each replica answered for itself
    assert row["replica_share"] == sorted(h["processed"] for h in seg)
    assert {h["stage"] for h in row["health"]} == {"segmenter", "pssg", "reasoner", "ranker"}
    assert set(row["cpu_s"]) == {"segmenter0", "segmenter1", "pssg", "reasoner", "ranker", "camera"}
    assert row["fps"] > 0 and row["e2e_ms"]["median"] > 0 and "exited" not in row
    doc = {"machine": "test", "camera_fps": 8.0, "load": None,
           "inprocess": [{"threads": 1, "fps": 2.0, "e2e": {"median_ms": 500.0, "p95_ms": 600.0}}],
           "distributed": [row, {"config": "seg2", "skipped": "not run"}]}
    text = table(doc)
    assert "| distributed rep2 | 2 replicas x 1 thread, cores 0,1 |" in text
    assert f"| {row['fps'] / 2.0:.2f} |" in text and "| distributed seg2 | skipped: not run" in text
