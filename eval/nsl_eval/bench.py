"""`nsl bench run` (docs/DESIGN.md#evaluation): stage-wise latency, throughput and memory of the pipeline.

    nsl bench run [--frames 40] [--warmup 5] [--json OUT] [--png OUT]

Three measurements, each in its own fresh process so one does not inflate another's memory:

1. **In-process pipeline** (`nsl_pipeline.Pipeline`, perception="model") on simulator frames
   (`val` suite, 5-frame approaches, 480 x 640) read from a file as one stream (the Zenoh layouts'
   camera sends the same file): per-stage median / p95 / share of the end-to-end time, end-to-end
   latency and sequential FPS, the process's peak RSS, and each frame's decision.
2. **Region count**: PSSG build and reasoning time against the number of regions (10 .. 1000) on
   synthetic label maps whose neighbouring cells never share a class (so every cell is a region).
3. **Zenoh pipeline** (when the stage services are installed): `nsl stack up --profile all`-style stage
   processes in three layouts (`nsl_eval.bench_zenoh`), the camera sending the in-process
   pipeline's frames file in lockstep: capture stamp to proposal against the in-process E2E, each
   stage's own compute, each hop's overhead, peak RSS and CPU per stage process. Skipped with a
   note when the services cannot start.

The document records the 1-minute load average before and after (`load`, `nsl_eval.machine`);
when other work shared the CPU the output and the document say so (`load.busy`) and the numbers
are not to be quoted. Timings are never asserted anywhere.
"""

from __future__ import annotations

import math
import resource
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from nsl_schemas.dataflow import pipeline

from .machine import busy_warning, describe, load_1min, load_record

__all__ = ["render_frames", "inprocess", "decision", "same_decisions", "region_sweep", "synthetic_labels", "zenoh_pipeline", "run", "table", "figure"]

STAGES = pipeline().inprocess
REGION_COUNTS = (10, 30, 100, 300, 1000)


def _stats(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs, np.float64)
    return {"median_ms": round(float(np.median(a)), 2), "p95_ms": round(float(np.percentile(a, 95)), 2),
            "mean_ms": round(float(a.mean()), 2)}


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _rss_mb() -> float:
    import psutil

    return psutil.Process().memory_info().rss / 2**20


# ------------------------------------------------------------------------------ in-process
def render_frames(n: int, path: Path, *, suite: str = "val", size: tuple[int, int] = (480, 640)) -> Path:
    """Renders `n` frames (whole 5-frame approaches of `suite`, in order) into an .npz at `path`."""
    from nsl_sim import render_scenario

    rgb, fx, fy, cx, cy, alt, scen = [], [], [], [], [], [], []
    i = 0
    while len(rgb) < n:
        sc = render_scenario(suite, i, 0, frames=5, size=size)
        for f in sc.frames:
            k = f.intrinsics
            rgb.append(f.rgb)
            fx.append(k.fx), fy.append(k.fy), cx.append(k.cx), cy.append(k.cy)
            alt.append(f.altitude_m)
            scen.append(i)
        i += 1
    np.savez(path, rgb=np.stack(rgb[:n]), fx=np.array(fx[:n]), fy=np.array(fy[:n]), cx=np.array(cx[:n]),
             cy=np.array(cy[:n]), altitude=np.array(alt[:n]), scenario=np.array(scen[:n]))
    return path


def inprocess(frames_path: str, warmup: int = 5, threads: int = 1, model_path: str | None = None) -> dict[str, Any]:
    """Runs in a fresh process: the in-process pipeline over the frames file; stats and peak RSS.

    The frames are one stream, as the camera sends them to the stage processes (`bench_zenoh`), so
    the pipeline is not reset between approaches: both see the same inputs with the same state, and
    `decisions` ([frame, status, touchdown x, y] per frame) can be held against theirs."""
    from nsl_pipeline import Pipeline
    from nsl_schemas.messages import Intrinsics
    from nsl_segmenter import Segmenter

    base_rss = _rss_mb()
    data = np.load(frames_path, mmap_mode="r")
    seg = Segmenter(model_path, threads=threads)
    pipe = Pipeline(perception="model", segmenter=seg)
    n = len(data["rgb"])
    per: dict[str, list[float]] = {s: [] for s in (*STAGES, "total")}
    cpu = 0.0  # process CPU s over the measured frames (the Zenoh layouts report theirs per frame)
    regions: list[int] = []
    decisions: list[list] = []
    for i in range(n):
        h, w = data["rgb"].shape[1:3]
        k = Intrinsics(fx=float(data["fx"][i]), fy=float(data["fy"][i]), cx=float(data["cx"][i]), cy=float(data["cy"][i]),
                       width=int(w), height=int(h))
        rgb = np.array(data["rgb"][i])
        t, c = time.perf_counter(), time.process_time()
        res = pipe.process(rgb, intrinsics=k, altitude_m=float(data["altitude"][i]), frame_id=i)
        wall = (time.perf_counter() - t) * 1e3
        decisions.append(decision(res.proposal))
        if i < warmup:
            continue
        cpu += time.process_time() - c
        for s in STAGES:
            per[s].append(res.timings_ms.get(s, 0.0))
        per["total"].append(wall)
        regions.append(len(res.graph.regions))
    total_mean = float(np.mean(per["total"]))
    stages = {}
    for s in STAGES:
        st = _stats(per[s])
        st["share"] = round(float(np.mean(per[s])) / total_mean, 4)
        stages[s] = st
    e2e = _stats(per["total"])
    e2e["fps"] = round(1000.0 / e2e["median_ms"], 2)
    after_seg = sum(float(np.mean(per[s])) for s in STAGES if s != "segmenter")
    return {
        "frames": len(per["total"]), "warmup": warmup, "segmenter_threads": threads,
        "stages": stages, "e2e": e2e,
        "after_segmentation_share": round(after_seg / total_mean, 4),
        "regions_median": float(np.median(regions)) if regions else 0.0,
        "rss_mb": round(_peak_rss_mb(), 1), "rss_start_mb": round(base_rss, 1),
        "cpu_ms_per_frame": round(1e3 * cpu / max(len(per["total"]), 1), 2),
        "decisions": decisions,
    }


def decision(proposal: Any) -> list:
    """[frame_id, status, touchdown x, y (px, 0.1 px; None without one)] of a proposal: what two runs
    of the same frames must agree on."""
    px = proposal.touchdown_px
    return [proposal.frame_id, proposal.status, *(round(v, 1) for v in px)] if px else [proposal.frame_id, proposal.status, None, None]


def same_decisions(a: list[list], b: list[list], tol_px: float = 1.0) -> dict[str, Any]:
    """How many frames two runs both answered, on how many their `decision`s agree (same status, the
    touchdowns within `tol_px`: two runs of one pipeline on one frame differ by a fraction of a
    pixel now and then), and the largest touchdown difference, px."""
    by_frame = {d[0]: d for d in b}
    same, worst = 0, 0.0
    both = [d for d in a if d[0] in by_frame]
    for d in both:
        e = by_frame[d[0]]
        gap = math.hypot(d[2] - e[2], d[3] - e[3]) if d[2] is not None and e[2] is not None else None
        if gap is not None:
            worst = max(worst, gap)
        same += d[1] == e[1] and (gap is None and d[2] is None and e[2] is None or gap is not None and gap <= tol_px)
    return {"frames": len(both), "same": same, "max_touchdown_px": round(worst, 2)}


# ------------------------------------------------------------------------------ region sweep
_SWEEP_CLASSES = ("grass", "paved_area", "tree", "car", "dirt", "person", "roof", "gravel", "water")


def synthetic_labels(n: int, size: tuple[int, int] = (480, 640)) -> np.ndarray:
    """(H, W) uint8 class map of about `n` grid cells; class = (col + 2 row) mod 9 over a mix of
    landable and hazard classes, so no two 8-neighbouring cells share a class and each is a region."""
    from nsl_schemas.taxonomy import CLASS_ID

    h, w = size
    cols = max(1, round(math.sqrt(n * w / h)))
    rows = max(1, round(n / cols))
    ids = np.array([CLASS_ID[c] for c in _SWEEP_CLASSES], np.uint8)
    r = (np.arange(h) * rows // h)[:, None]
    c = (np.arange(w) * cols // w)[None, :]
    return ids[(c + 2 * r) % len(ids)]


def region_sweep(counts: tuple[int, ...] = REGION_COUNTS, repeats: int = 3, budget_s: float = 120.0) -> dict[str, Any]:
    """Runs in a fresh process: PSSG and reasoner time per region count (gt perception, one frame).

    A count whose first repeat alone exceeds `budget_s` stops the sweep (larger counts would too).
    """
    from nsl_pipeline import Pipeline
    from nsl_schemas.messages import Intrinsics

    h, w = 480, 640
    fx = w / (2 * math.tan(math.radians(73.7) / 2))
    k = Intrinsics(fx=fx, fy=fx, cx=w / 2, cy=h / 2, width=w, height=h)
    pipe = Pipeline(perception="gt")
    rows = []
    for n in counts:
        labels = synthetic_labels(n, (h, w))
        t_pssg, t_reason, t_rank, nreg, nrel = [], [], [], 0, 0
        stopped = False
        for rep in range(repeats):
            pipe.reset()
            t0 = time.perf_counter()
            res = pipe.process(labels=labels, intrinsics=k, altitude_m=30.0, frame_id=0)
            t_pssg.append(res.timings_ms["pssg"])
            t_reason.append(res.timings_ms["reasoner"])
            t_rank.append(res.timings_ms["ranker"])
            nreg, nrel = len(res.graph.regions), len(res.graph.relations)
            if rep == 0 and time.perf_counter() - t0 > budget_s:
                stopped = True
                break
        rows.append({"target": n, "regions": nreg, "relations": nrel, "pssg_ms": round(float(np.median(t_pssg)), 2),
                     "reasoner_ms": round(float(np.median(t_reason)), 2), "ranker_ms": round(float(np.median(t_rank)), 2),
                     "repeats": len(t_pssg)})
        if stopped:
            break
    return {"rows": rows}


# ------------------------------------------------------------------------------ zenoh
def zenoh_pipeline(frames: int = 30, timeout_s: float = 180.0, *, warmup: int = 5, frames_path: str | Path | None = None,
                   inprocess_e2e_ms: float | None = None) -> dict[str, Any]:
    """The stage services over Zenoh on loopback on the frames of `frames_path` (the in-process
    pipeline's); see `nsl_eval.bench_zenoh` (skipped when absent)."""
    try:
        from .bench_zenoh import run_layouts
    except ImportError as exc:
        return {"skipped": f"Zenoh bench unavailable: {exc}"}
    try:
        return run_layouts(frames=frames, warmup=warmup, timeout_s=timeout_s, frames_path=frames_path,
                           inprocess_e2e_ms=inprocess_e2e_ms)
    except Exception as exc:  # a stage that cannot start must not lose the other measurements
        return {"skipped": f"Zenoh pipeline did not run: {type(exc).__name__}: {exc}"}


# ------------------------------------------------------------------------------ per-area benches
# Each area's own benchmark: `main(argv)` (or `main()` with keyword defaults), called only from here.
AREAS: dict[str, str] = {
    "segmenter": "nsl_eval.bench_segmenter",
    "pssg": "nsl_eval.bench_pssg",
    "reasoner": "nsl_eval.bench_reasoner",
    "ranker": "nsl_ranker.bench",
    "sim": "nsl_eval.bench_sim",
    "relief": "nsl_eval.bench_relief",
    "fleet": "nsl_eval.bench_fleet",  # ground-link bytes per key, fleet latency and backlog
    "scale": "nsl_eval.bench_scale",  # distributed vs in-process FPS, segmenter replicas pinned to cores
}


def area_takes_argv(area: str) -> bool:
    """Whether the area's bench reads command-line words (`main(argv)`)."""
    import importlib
    import inspect

    params = list(inspect.signature(importlib.import_module(AREAS[area]).main).parameters)
    return bool(params) and params[0] == "argv"


def area_bench(area: str, argv: tuple[str, ...] = ()) -> dict[str, Any]:
    """Runs in a fresh process: the area's `main` (with `argv`, else its defaults); its result or why not."""
    import importlib

    try:
        mod = importlib.import_module(AREAS[area])
    except ImportError as exc:
        return {"skipped": f"no bench for {area}: {exc}"}
    try:
        out = mod.main(list(argv)) if area_takes_argv(area) else mod.main()
    except SystemExit as exc:
        return {"skipped": f"{AREAS[area]} exited with {exc.code}"}
    return out if isinstance(out, dict) else {"result": out}


# ------------------------------------------------------------------------------ driver
def run(frames: int = 40, warmup: int = 5, threads: int = 1, counts: tuple[int, ...] = REGION_COUNTS,
        zenoh: bool = True, model_path: str | None = None, log=print, areas: tuple[str, ...] = (),
        area_args: dict[str, tuple[str, ...]] | None = None) -> dict[str, Any]:
    """All three measurements, then each of `areas` (`area_args[area]`: its bench's arguments); the
    document `nsl bench run --json` writes (the keys of docs/DESIGN.md#evaluation at the top)."""
    ctx = __import__("multiprocessing").get_context("spawn")
    load_before = load_1min()
    with tempfile.TemporaryDirectory(prefix="nsl-bench-") as tmp:
        path = Path(tmp) / "frames.npz"
        log(f"rendering {frames + warmup} val frames ...")
        render_frames(frames + warmup, path)
        log("in-process pipeline ...")
        with ProcessPoolExecutor(1, mp_context=ctx) as ex:
            ip = ex.submit(inprocess, str(path), warmup, threads, model_path).result()
        log("region-count sweep ...")
        with ProcessPoolExecutor(1, mp_context=ctx) as ex:
            sweep = ex.submit(region_sweep, counts).result() if counts else {"rows": []}
        zn = {"skipped": "not requested (--no-zenoh)"}
        if zenoh:  # the camera sends the in-process pipeline's frames file
            log("Zenoh pipeline ...")
            zn = zenoh_pipeline(frames=frames, warmup=warmup, frames_path=path, inprocess_e2e_ms=ip["e2e"]["median_ms"])
            for layout in zn.get("layouts", {}).values():
                if "decisions" in layout:
                    layout["same_decisions_as_inprocess"] = same_decisions(ip["decisions"], layout["decisions"])
    per_area = {}
    for area in areas:
        log(f"{AREAS[area]} ...")
        with ProcessPoolExecutor(1, mp_context=ctx) as ex:
            per_area[area] = ex.submit(area_bench, area, tuple((area_args or {}).get(area, ()))).result()
    load = load_record(load_before, load_1min(), own_threads=threads)
    warning = busy_warning(load)
    if warning:
        log(warning)
    return {
        "stages": ip["stages"], "e2e": ip["e2e"], "rss_mb": ip["rss_mb"],
        "after_segmentation_share": ip["after_segmentation_share"],
        "inprocess": ip, "regions": sweep, "zenoh": zn, "areas": per_area,
        "machine": describe(), "frame_size": [480, 640], "load": load,
    }


def table(doc: dict[str, Any]) -> str:
    """Markdown: the in-process stage table and the region-count table (and Zenoh hops when run),
    headed by the machine's load and, when it was busy, a warning."""
    lines = ["| stage | median ms | p95 ms | share of e2e |", "|---|---|---|---|"]
    for s, v in doc["stages"].items():
        lines.append(f"| {s} | {v['median_ms']:.1f} | {v['p95_ms']:.1f} | {100 * v['share']:.1f} % |")
    e = doc["e2e"]
    lines.append(f"| **end to end** | {e['median_ms']:.1f} | {e['p95_ms']:.1f} | {e['fps']:.2f} FPS |")
    out = _load_lines(doc.get("load")) + "\n".join(lines)
    out += (f"\n\nAfter segmentation (PSSG + reasoner + ranker): {100 * doc['after_segmentation_share']:.1f} % of the "
            f"end-to-end time. Peak RSS of the in-process pipeline: {doc['rss_mb']:.0f} MB.\n")
    rows = doc["regions"]["rows"]
    if rows:
        out += "\n| regions (target) | regions (built) | relations | PSSG ms | reasoner ms | ranker ms |\n|---|---|---|---|---|---|\n"
        out += "\n".join(f"| {r['target']} | {r['regions']} | {r['relations']} | {r['pssg_ms']:.1f} | {r['reasoner_ms']:.1f} | "
                         f"{r['ranker_ms']:.1f} |" for r in rows) + "\n"
    zn = doc.get("zenoh", {})
    if zn:  # hops and their overhead, capture to proposal against the in-process E2E, RSS and CPU per process
        from .bench_zenoh import zenoh_table

        out += zenoh_table(zn, doc.get("inprocess"))
    for area in ("fleet", "scale"):  # areas whose document carries its own table
        got = doc.get("areas", {}).get(area, {})
        if got.get("table"):
            out += "\n" + got["table"] + "\n"
    return out


def _load_lines(load: dict[str, Any] | None) -> str:
    if not load:
        return ""
    text = (f"Load (1 min) {load['load_1min_before']} before, {load['load_1min_after']} after, {load['cores']} cores: "
            f"{'BUSY' if load['busy'] else 'quiet'}.\n\n")
    warning = busy_warning(load)
    return (f"**{warning}**\n\n" if warning else "") + text


def figure(doc: dict[str, Any], out: str | Path) -> Path:
    """PNG: stage latency bars (in-process, median with p95 whiskers) and time against region count."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
    names = list(doc["stages"])
    med = [doc["stages"][s]["median_ms"] for s in names]
    p95 = [doc["stages"][s]["p95_ms"] for s in names]
    a.bar(names, med, color=["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd"][: len(names)])
    a.errorbar(names, med, yerr=[np.zeros(len(med)), np.subtract(p95, med)], fmt="none", ecolor="k", capsize=4)
    for i, s in enumerate(names):
        a.text(i, p95[i] + 0.01 * max(p95), f"{100 * doc['stages'][s]['share']:.1f} %", ha="center", va="bottom", fontsize=8)
    e = doc["e2e"]
    a.set_ylabel("ms per frame")
    a.set_title(f"in-process stages (e2e median {e['median_ms']:.0f} ms, {e['fps']:.1f} FPS, RSS {doc['rss_mb']:.0f} MB)",
                fontsize=9)
    rows = doc["regions"]["rows"]
    if rows:
        x = [r["regions"] for r in rows]
        b.loglog(x, [max(r["pssg_ms"], 1e-3) for r in rows], "o-", label="PSSG build")
        b.loglog(x, [max(r["reasoner_ms"], 1e-3) for r in rows], "s-", label="reasoning (topkproofs, k=3)")
        b.loglog(x, [max(r["ranker_ms"], 1e-3) for r in rows], "^-", label="ranking")
        b.set_xlabel("regions in the scene graph")
        b.set_ylabel("ms per frame")
        b.grid(True, which="both", alpha=0.3)
        b.legend(fontsize=8)
    b.set_title("time against region count", fontsize=9)
    fig.suptitle(doc["machine"], fontsize=9)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out)
    plt.close(fig)
    return out
