"""The relief bench feeds the cue to one pipeline only and pairs the two frame by frame."""

from __future__ import annotations

import pytest
from nsl_eval import bench, bench_relief


def test_relief_reaches_only_the_pipeline_that_is_fed_it():
    doc = bench_relief.measure(scenarios=1, frames=2, repeats=1)
    assert doc["frames_measured"] == 2
    assert doc["graphs_with_relief"] == {"with": 2, "without": 0}
    for stage in ("pssg", "reasoner", "ranker", "after_segmentation"):
        row = doc["stages"][stage]
        assert row["with_median_ms"] > 0 and row["without_median_ms"] > 0
    assert doc["cpu_extra_ratio"] > 0


def test_relief_is_a_bench_area():
    assert bench.AREAS["relief"] == "nsl_eval.bench_relief"
    assert bench.area_takes_argv("relief")


def test_relief_bench_rejects_empty_runs():
    with pytest.raises(SystemExit):
        bench_relief.main(["--scenarios", "0"])
