"""Segmenter latency: INT8 (shipped) vs FP32 (data/segmenter/segformer_b0_fp32.onnx), 1 and 2 threads.

    .venv/bin/python -m nsl_eval.bench_segmenter [--frames 40] [--warmup 5] [--json OUT]

Times `Segmenter.segment` end to end on 480x640 RGB frames (resize, normalise, ONNX Runtime,
softmax, argmax, nearest upsample) and, separately, the ONNX Runtime call alone. Prints median and
p95 in ms per model and thread count and the FP32 / INT8 ratio of the medians, and the 1-minute
load average before and after (`load`; a loud warning when other work shared the CPU). Never
asserts timings.
The FP32 model is not shipped; `python -m nsl_segmenter.export` writes it. Without it only INT8 runs.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from .machine import busy_warning, describe, load_1min, load_record

REPO_ROOT = Path(__file__).resolve().parents[2]
FP32_DEFAULT = REPO_ROOT / "data" / "segmenter" / "segformer_b0_fp32.onnx"


def _frames(n: int, size: tuple[int, int] = (480, 640)) -> list[np.ndarray]:
    """Simulator val frames when nsl_sim is importable (realistic content), else smooth random images."""
    try:
        from nsl_sim import render_scenario

        out: list[np.ndarray] = []
        i = 0
        while len(out) < n:
            sc = render_scenario(suite="val", index=i, run=0, frames=5, size=size)
            out.extend(np.asarray(f.rgb, dtype=np.uint8) for f in sc.frames)
            i += 1
        return out[:n]
    except ImportError:
        import cv2

        rng = np.random.default_rng(0)
        small = rng.integers(0, 256, (n, size[0] // 16, size[1] // 16, 3), dtype=np.uint8)
        return [cv2.resize(s, (size[1], size[0]), interpolation=cv2.INTER_LINEAR) for s in small]




def bench(model: Path, label: str, threads: int, frames: list[np.ndarray], warmup: int) -> dict:
    from nsl_segmenter import Segmenter
    from nsl_segmenter.preprocess import as_rgb_uint8, to_input_tensor

    seg = Segmenter(model, threads=threads)
    for f in frames[:warmup]:
        seg.segment(f)
    e2e, ort_ms = [], []
    x = [to_input_tensor(as_rgb_uint8(f), seg.input_size) for f in frames]
    for f in frames:
        e2e.append(seg.segment(f).inference_ms)
    sess, name = seg._session, seg._input_name  # noqa: SLF001 - timing the raw session call on purpose
    for xi in x:
        t = time.perf_counter()
        sess.run(None, {name: xi})
        ort_ms.append((time.perf_counter() - t) * 1e3)
    return {
        "model": label, "threads": threads, "input_size": list(seg.input_size), "frames": len(frames),
        "median_ms": float(np.median(e2e)), "p95_ms": float(np.percentile(e2e, 95)),
        "ort_median_ms": float(np.median(ort_ms)), "ort_p95_ms": float(np.percentile(ort_ms, 95)),
    }


def main(argv: list[str] | None = None) -> dict:
    from nsl_segmenter import DEFAULT_MODEL_PATH

    p = argparse.ArgumentParser(prog="nsl_eval.bench_segmenter", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--int8", default=str(DEFAULT_MODEL_PATH))
    p.add_argument("--fp32", default=str(FP32_DEFAULT))
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--json", help="write the results here")
    a = p.parse_args(argv)

    load_before = load_1min()
    frames = _frames(a.frames)
    models = [("int8", Path(a.int8))]
    if Path(a.fp32).exists():
        models.append(("fp32", Path(a.fp32)))
    else:
        print(f"FP32 model not found at {a.fp32} (export it with `.venv-train/bin/python -m "
              "nsl_segmenter.export`); reporting INT8 only", file=sys.stderr)
    results = [bench(m, label, t, frames, a.warmup) for t in a.threads for label, m in models]
    ratios = {}
    for t in a.threads:
        r = {x["model"]: x for x in results if x["threads"] == t}
        if "fp32" in r:
            ratios[f"{t} thread{'s' if t > 1 else ''}"] = r["fp32"]["median_ms"] / r["int8"]["median_ms"]
    load = load_record(load_before, load_1min(), own_threads=max(a.threads))
    out = {"machine": describe(), "load": load,
           "frames": a.frames, "warmup": a.warmup, "frame_size": [480, 640], "results": results, "ratios": ratios}

    warning = busy_warning(load)
    if warning:
        print(warning, file=sys.stderr)
        print(warning)
    print(f"segmenter latency on {out['machine']}, {a.frames} frames 480x640, input {results[0]['input_size']}; "
          f"load (1 min) {load['load_1min_before']} before, {load['load_1min_after']} after: "
          f"{'BUSY' if load['busy'] else 'quiet'}")
    print(f"{'model':6} {'threads':>7} {'median ms':>10} {'p95 ms':>8} {'ort median':>11} {'ort p95':>8}")
    for r in results:
        print(f"{r['model']:6} {r['threads']:>7} {r['median_ms']:>10.1f} {r['p95_ms']:>8.1f} "
              f"{r['ort_median_ms']:>11.1f} {r['ort_p95_ms']:>8.1f}")
    for k, v in ratios.items():
        print(f"FP32 / INT8 median ratio, {k}: {v:.2f}x")
    if warning:
        print(warning)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
