"""Reasoner latency: the shipped landing rule set on synthetic PSSGs of 10, 100 and 1000 regions.

    .venv/bin/python -m nsl_eval.bench_reasoner [--sizes 10,100,1000] [--ks 1,3,10] [--runs 20] [--json OUT]

Times `nsl_reasoner.bridge.Reasoner.assess` end to end (graph -> facts -> evaluation -> Assessment
with proofs) under topkproofs for every k, plus the DetFOL variant (unit provenance, thresholded
facts). Prints median, p95 and min wall-clock ms, median, p95 and min CPU ms of this process (less
sensitive to other load on the machine), the number of input facts and the median CPU microseconds
per fact (flat when cost grows linearly). Says whether the optional C accelerator of topkproofs is
built; `NSL_REASONER_PURE=1` measures the pure-Python path. Never asserts timings.
Graphs come from `nsl_reasoner.synthetic.synthetic_graph` (seeded), regions on a jittered grid with
PSSG-like posteriors, attributes and relations.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

from .machine import cpu_name


def _p95(xs: list[float]) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(0.95 * (len(s) - 1))))]


def bench_one(reasoner, graph, runs: int, warmup: int = 2) -> dict:
    for _ in range(warmup):
        reasoner.assess(graph)
    wall, cpu = [], []
    for _ in range(runs):
        t0, c0 = time.perf_counter(), time.process_time()
        reasoner.assess(graph)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    n_facts = len(reasoner.facts(graph))
    med = statistics.median(wall)
    return {"median_ms": med, "p95_ms": _p95(wall), "min_ms": min(wall), "cpu_median_ms": statistics.median(cpu),
            "cpu_p95_ms": _p95(cpu), "cpu_min_ms": min(cpu), "facts": n_facts,
            "us_per_fact": 1e3 * statistics.median(cpu) / max(1, n_facts), "runs": runs}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m nsl_eval.bench_reasoner", description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="10,100,1000", help="region counts, comma separated")
    ap.add_argument("--ks", default="1,3,10", help="topkproofs k values, comma separated")
    ap.add_argument("--runs", type=int, default=0, help="timed runs per setting (default: 30, 10 at >= 1000 regions)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-detfol", action="store_true", help="skip the DetFOL (unit) rows")
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    args = ap.parse_args(argv)
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s]
        ks = [int(s) for s in args.ks.split(",") if s]
    except ValueError:
        print("error: --sizes and --ks take comma-separated integers", file=sys.stderr)
        return 2
    if any(n < 1 for n in sizes) or any(k < 1 for k in ks):
        print("error: sizes and k must be positive", file=sys.stderr)
        return 2

    from nsl_reasoner.bridge import Reasoner
    from nsl_reasoner.synthetic import synthetic_graph

    print(f"reasoner bench: shipped landing.scl, synthetic PSSGs; {cpu_name()}, {os.cpu_count()} cpus, "
          f"Python {platform.python_version()}")
    try:
        print(f"load average {os.getloadavg()[0]:.2f} (other work on the machine inflates wall-clock times)")
    except OSError:
        pass
    try:
        from nsl_engine.provenance import TopKProofsProvenance

        accel = TopKProofsProvenance(1).accelerated
    except Exception:
        accel = False
    print(f"topkproofs C accelerator: {'on' if accel else 'off (pure Python)'}")
    print(f"{'regions':>7} {'setting':>14} {'median_ms':>10} {'p95_ms':>8} {'min_ms':>8} {'cpu_ms':>8} {'cpu_p95':>8}"
          f" {'cpu_min':>8} {'facts':>7} {'us/fact':>8}")
    rows = []
    settings = [("topkproofs", k, False) for k in ks] + ([] if args.no_detfol else [("unit", 1, True)])
    for n in sizes:
        graph = synthetic_graph(n, seed=args.seed)
        runs = args.runs or (10 if n >= 1000 else 30)
        for prov, k, det in settings:
            reasoner = Reasoner(provenance=prov, k=k, deterministic=det)
            r = bench_one(reasoner, graph, runs)
            label = "detfol(unit)" if det else f"{prov} k={k}"
            r.update({"regions": n, "provenance": prov, "k": k, "deterministic": det})
            rows.append(r)
            print(f"{n:>7} {label:>14} {r['median_ms']:>10.1f} {r['p95_ms']:>8.1f} {r['min_ms']:>8.1f} "
                  f"{r['cpu_median_ms']:>8.1f} {r['cpu_p95_ms']:>8.1f} {r['cpu_min_ms']:>8.1f} {r['facts']:>7}"
                  f" {r['us_per_fact']:>8.2f}",
                  flush=True)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"cpu": cpu_name(), "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
