"""PSSG construction time against the number of regions: `python -m nsl_eval.bench_pssg`.

Scenes at the default resolution (480 x 640 frame px): hand-built maps with about 10, 100 and 1000
regions (nsl_pssg.synthetic.grid_scene: rectangles of every class on vegetation at 0.09 m / px),
the demo scene (~30 regions) and, with --sim, the final frames of simulated SIL scenarios (ground
truth labels as perception). Each scene is built `--frames` times by one builder (tracking on, so
the tracker's work is included) after 3 warm-up builds.

Printed per scene: regions N, relations, median / p95 wall time and thread CPU time (ms), and the
median thread CPU time per stage (PssgBuilder.cpu_timings). The CPU time is what one build costs the core it runs on; on a shared machine it
is the steadier number (wall time includes waiting for the CPU). The goal (issue 5): at most a tenth
of the segmenter's ~90 ms, i.e. <= ~9 ms at typical region counts. Timings are never asserted.
"""

from __future__ import annotations

import argparse
import json
import resource
import time
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np

SEGMENTER_MS = 90.0  # INT8 SegFormer-B0 at 384x512, logits at 1/4, on a VNNI CPU: the PSSG gets a tenth


def _scenes(sim: int) -> list[tuple[str, np.ndarray, object, float]]:
    from nsl_pssg.synthetic import default_intrinsics, demo_scene, grid_scene

    k = default_intrinsics(480, 640)
    out = [
        ("grid-10", grid_scene(9, seed=1), k, 0.09),
        ("demo-30", demo_scene(), k, 0.09),
        ("grid-100", grid_scene(99, seed=1), k, 0.09),
        ("grid-300", grid_scene(299, seed=1), k, 0.09),
        ("grid-1000", grid_scene(999, seed=1), k, 0.09),
    ]
    if sim:
        from nsl_sim import render_scenario

        for idx in range(sim):
            sc = render_scenario("sil", idx, 0, frames=1)
            f = sc.frames[-1]
            out.append((f"sil-{idx}-{sc.family}", f.labels, f.intrinsics, np.asarray(f.gsd)))
    return out


def _pct(v: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(v), q)) if v else float("nan")


def bench(frames: int = 30, work_scale: int | None = None, sim: int = 0) -> dict:
    from nsl_pssg import PssgBuilder, PssgConfig, from_labels

    cfg = PssgConfig() if work_scale is None else PssgConfig(work_scale=work_scale)
    results = {}
    for name, lab, k, gsd in _scenes(sim):
        post = from_labels(lab)
        b = PssgBuilder(cfg, cpu_timings=True)
        wall, cpu, stages = [], [], defaultdict(list)
        g = None
        for i in range(frames + 3):
            t0, c0 = time.perf_counter(), time.thread_time()
            g = b.build(lab, post, gsd, k, frame_id=i, stamp_ns=(i + 1) * 500_000_000)
            t1, c1 = time.perf_counter(), time.thread_time()
            if i >= 3:
                wall.append((t1 - t0) * 1e3)
                cpu.append((c1 - c0) * 1e3)
                for s, v in b.cpu_timings.items():
                    stages[s].append(v)
        results[name] = {
            "regions": len(g.regions),
            "relations": len(g.relations),
            "median_ms": float(np.median(wall)),
            "p95_ms": _pct(wall, 95),
            "cpu_median_ms": float(np.median(cpu)),
            "cpu_p95_ms": _pct(cpu, 95),
            "stages_cpu_median_ms": {s: float(np.median(v)) for s, v in stages.items()},
        }
    return {"frames": frames, "work_scale": cfg.work_scale, "frame_size": [480, 640], "results": results,
            "goal_ms": SEGMENTER_MS / 10, "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m nsl_eval.bench_pssg", description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30, help="timed builds per scene (after 3 warm-up builds)")
    ap.add_argument("--work-scale", type=int, default=None, help="override PssgConfig.work_scale")
    ap.add_argument("--sim", type=int, default=0, help="also time the final frames of the first N SIL scenarios")
    ap.add_argument("--threads", type=int, default=1, help="OpenCV threads (cv2.setNumThreads)")
    ap.add_argument("--json", type=Path, default=None, help="write the results as JSON")
    args = ap.parse_args(argv)
    cv2.setNumThreads(args.threads)
    res = bench(args.frames, args.work_scale, args.sim)
    print(f"PSSG build at 480x640, work scale {res['work_scale']}, {res['frames']} frames per scene, "
          f"goal <= {res['goal_ms']:.1f} ms (a tenth of the segmenter's {SEGMENTER_MS:.0f} ms)")
    print(f"{'scene':<28s} {'N':>5s} {'rels':>6s} {'wall med':>9s} {'p95':>7s} {'cpu med':>8s} {'p95':>7s}  stages (cpu median ms)")
    for name, r in res["results"].items():
        st = " ".join(f"{k}={v:.2f}" for k, v in r["stages_cpu_median_ms"].items())
        print(f"{name:<28s} {r['regions']:5d} {r['relations']:6d} {r['median_ms']:9.2f} {r['p95_ms']:7.2f} "
              f"{r['cpu_median_ms']:8.2f} {r['cpu_p95_ms']:7.2f}  {st}")
    print(f"peak RSS {res['rss_mb']:.0f} MB")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
