"""What the relief cue costs after segmentation: `python -m nsl_eval.bench_relief [--scenarios N]`.

The relief cue (docs/DESIGN.md#scene-graph) enters the chain as one extra (h, w) P(not flat) map at
the segmenter's 1/4 grid. Downstream of the segmenter it costs the PSSG its relief statistics and
overlay map, the reasoner the `r_hazard_slope` facts and the ranker its keep-off test. This bench runs
the same `sil` approaches (ground-truth labels, the simulator's relief map as the cue) through two
in-process pipelines, one fed the relief map and one not, frame by frame alternately, and reports
per stage the median wall and CPU time with and without the cue and their difference.

In the segmenter the cue is one more output channel of the decode head's last 1x1 convolution
(256 -> classes + 1 at 96 x 128 logits: about 3 M multiply-adds next to the network's ~8 G), so its
cost there is below what a timing can resolve; it is not measured here.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np
from nsl_schemas.dataflow import pipeline

# the in-process stages after the segmenter, as the pipeline definition orders them
_STAGES = tuple(s for s in pipeline().inprocess if s != "segmenter")


def _median(xs: list[float]) -> float:
    return float(np.median(np.asarray(xs))) if xs else 0.0


def _p95(xs: list[float]) -> float:
    return float(np.percentile(np.asarray(xs), 95)) if xs else 0.0


def _frames(scenarios: int, frames: int) -> list[list[tuple[Any, np.ndarray]]]:
    """Per scenario, its frames with their ground-truth relief cue (the grid `nsl eval sil` uses)."""
    from nsl_sim import render_scenario
    from nsl_sim.relief import frame_not_flat, relief_grid

    out = []
    for i in range(scenarios):
        sc = render_scenario("sil", i, run=0, frames=frames, size=(480, 640))
        seq = []
        for f in sc.frames:
            h, w = np.asarray(f.labels).shape
            seq.append((f, relief_grid(frame_not_flat(f), (-(-h // 4), -(-w // 4)))))
        out.append(seq)
    return out


def measure(scenarios: int = 9, frames: int = 5, repeats: int = 3) -> dict[str, Any]:
    """Per stage: median / p95 wall ms and median CPU ms with and without the relief cue, and the
    median extra per frame (with - without, paired frame by frame)."""
    from nsl_pipeline import Pipeline

    data = _frames(scenarios, frames)
    pipes = {"with": Pipeline(perception="gt"), "without": Pipeline(perception="gt")}
    wall: dict[str, dict[str, list[float]]] = {v: {s: [] for s in (*_STAGES, "after_segmentation")} for v in pipes}
    cpu: dict[str, list[float]] = {v: [] for v in pipes}
    with_map = {v: 0 for v in pipes}  # graphs that carry a relief map: shows the cue reached the PSSG
    order = list(pipes)
    for r in range(repeats):
        for seq in data:
            for p in pipes.values():
                p.reset()
            for j, (f, relief) in enumerate(seq):
                # alternate which variant runs first, so neither always finds warm caches
                for v in (order if (r + j) % 2 == 0 else order[::-1]):
                    c = time.thread_time()
                    res = pipes[v].process(labels=np.asarray(f.labels), intrinsics=f.intrinsics,
                                           altitude_m=float(f.altitude_m), frame_id=j,
                                           relief=relief if v == "with" else None)
                    cpu[v].append((time.thread_time() - c) * 1e3)
                    for s in _STAGES:
                        wall[v][s].append(res.timings_ms.get(s, 0.0))
                    wall[v]["after_segmentation"].append(sum(res.timings_ms.get(s, 0.0) for s in _STAGES))
                    with_map[v] += res.graph.relief is not None
    rows = {}
    for s in (*_STAGES, "after_segmentation"):
        w, wo = np.asarray(wall["with"][s]), np.asarray(wall["without"][s])
        rows[s] = {"with_median_ms": round(_median(list(w)), 3), "with_p95_ms": round(_p95(list(w)), 3),
                   "without_median_ms": round(_median(list(wo)), 3), "without_p95_ms": round(_p95(list(wo)), 3),
                   "extra_median_ms": round(float(np.median(w - wo)), 3)}
    return {
        "scenarios": scenarios, "frames_per_scenario": frames, "repeats": repeats,
        "frames_measured": len(cpu["with"]),
        "stages": rows,
        "cpu_ms_per_frame": {v: round(_median(cpu[v]), 3) for v in cpu},
        "cpu_extra_ratio": round(_median(cpu["with"]) / max(_median(cpu["without"]), 1e-9), 4),
        "graphs_with_relief": with_map,
    }


def _print(doc: dict[str, Any]) -> None:
    print(f"relief cue, {doc['frames_measured']} frames per variant (sil 0-{doc['scenarios'] - 1}, gt labels, "
          f"{doc['repeats']} repeats):")
    print(f"  {'stage':<20} {'without ms':>11} {'with ms':>9} {'extra ms':>9}   (median wall; p95 with: ms)")
    for s, row in doc["stages"].items():
        print(f"  {s:<20} {row['without_median_ms']:>11.2f} {row['with_median_ms']:>9.2f} "
              f"{row['extra_median_ms']:>9.2f}   p95 {row['with_p95_ms']:.2f}")
    c = doc["cpu_ms_per_frame"]
    print(f"  CPU per frame after segmentation: {c['without']:.2f} ms without, {c['with']:.2f} ms with "
          f"({doc['cpu_extra_ratio']:.3f}x)")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(prog="python -m nsl_eval.bench_relief", description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=9, help="sil scenarios 0..N-1 (default 9)")
    ap.add_argument("--frames", type=int, default=5, help="frames per approach (default 5)")
    ap.add_argument("--repeats", type=int, default=3, help="passes over the frames (default 3)")
    a = ap.parse_args(argv)
    if a.scenarios < 1 or a.frames < 1 or a.repeats < 1:
        ap.error("--scenarios, --frames and --repeats must be at least 1")
    doc = measure(a.scenarios, a.frames, a.repeats)
    _print(doc)
    return doc


if __name__ == "__main__":
    main()
