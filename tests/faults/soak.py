"""The soak (`make soak`): the `all` profile for a long run with the camera faster than the pipeline.

Every stage runs as its own process under `nsl stack up` (plain Zenoh on loopback, ports moved by
`--port-offset` so a running deployment is not disturbed), the camera publishing `--fps` frames a
second (default 4: twice the shipped profile's 2). A Zenoh peer of this process counts every
proposal and asks each stage for its Health every `--sample` seconds; psutil reads each stage
process's RSS at the same moments.

Checks, each printed and in --json:
- memory: each process's RSS at the end within `--rss-tolerance` (10 %) of its value when the warm-up
  ended (each the median of the first / last few samples, since rendering and inference make RSS
  breathe by a few per cent between samples), and the largest value seen, so nothing grows with time;
- no loss beyond drop-oldest: each stage accounts for every message it received (processed +
  dropped by its newest-frame queue + errors, up to what is still queued), errors stay 0, and this
  process receives every proposal the ranker says it published (up to those still in flight);
- no restarts: every stage process has the pid it had after the warm-up.
Exit status 0 when all hold, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import yaml

REPO = Path(__file__).resolve().parents[2]
IN_FLIGHT = 3  # messages a stage may hold between its counters' reads (queue of 1, one in hand, one in the callback)


def _profile(tmp: Path, fps: float, source: str) -> Path:
    from nsl_runtime.profiles import load_profile

    shipped = yaml.safe_load((Path(load_profile("all").path)).read_text())
    shipped["name"] = "soak"
    shipped["stages"]["camera"]["args"] = ["--source", source, "--fps", str(fps), "--loop"]
    shipped["stages"].pop("ground", None)  # the soak's own peer watches; a headless ground adds nothing
    path = tmp / "soak.yaml"
    path.write_text(yaml.safe_dump(shipped, sort_keys=False))
    return path


def _stage_processes(supervisor: psutil.Process) -> dict[str, psutil.Process]:
    out = {}
    for child in supervisor.children():
        argv = child.cmdline()
        if "stage" in argv and "run" in argv:
            out[argv[argv.index("run") + 1]] = child
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0, help="soak length after the warm-up")
    ap.add_argument("--warmup", type=float, default=120.0, help="seconds before the RSS reference is taken")
    ap.add_argument("--fps", type=float, default=4.0, help="camera rate (frames/s)")
    ap.add_argument("--source", default="sim://sil/0")
    ap.add_argument("--sample", type=float, default=15.0, help="seconds between samples")
    ap.add_argument("--rss-tolerance", type=float, default=0.10)
    ap.add_argument("--port-offset", type=int, default=300)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    import zenoh
    from nsl_runtime.profiles import load_profile
    from nsl_runtime.zconfig import ZenohOptions, open_session, zenoh_config
    from nsl_schemas import Keys, decode

    tmp = Path(tempfile.mkdtemp(prefix="nsl-soak-"))
    profile = _profile(tmp, args.fps, args.source)
    prof = load_profile(str(profile))
    prof.port_offset = args.port_offset
    endpoints = [prof.endpoint(e.listen) for e in prof.stages if e.listen]
    keys = Keys(prof.vehicle)
    stages = [e.name for e in prof.stages if e.name != "camera"] + ["camera"]

    sup = subprocess.Popen([sys.executable, "-m", "nsl_cli.main", "stack", "up", "--profile", str(profile),
                            "--port-offset", str(args.port_offset), "--log-level", "warning"],
                           cwd=REPO, stdout=subprocess.DEVNULL, stderr=open(tmp / "stack.log", "w"))
    proposals = {"n": 0, "bad": 0}
    lock = threading.Lock()

    def on_proposal(sample: zenoh.Sample) -> None:
        try:
            decode(sample.payload.to_bytes())
            with lock:
                proposals["n"] += 1
        except Exception:  # counted: the soak watches, it does not judge the bytes
            with lock:
                proposals["bad"] += 1

    def health() -> dict[str, dict]:
        out = {}
        for name in stages:
            for reply in session.get(keys.health(name), timeout=2.0):
                if reply.ok is not None:
                    h = decode(reply.ok.payload.to_bytes())
                    out[name] = {"received": h.received, "processed": h.processed, "dropped": h.dropped,
                                 "errors": h.errors, "error_kinds": dict(h.error_kinds)}
        return out

    samples: list[dict] = []
    ok = True
    try:
        session = open_session(zenoh_config(ZenohOptions(mode="peer", connect=endpoints)))
        session.declare_subscriber(keys.proposal, on_proposal)
        t0 = time.monotonic()
        supervisor = psutil.Process(sup.pid)
        reference: dict[str, tuple[int, int]] = {}  # stage -> (pid, rss) after the warm-up
        end = t0 + args.warmup + args.minutes * 60.0
        next_sample = t0 + args.warmup
        print(f"soak: {args.minutes:g} min after {args.warmup:g} s warm-up, camera {args.fps:g} fps, "
              f"logs in {tmp}", file=sys.stderr)
        while time.monotonic() < end:
            time.sleep(max(0.0, next_sample - time.monotonic()))
            next_sample += args.sample
            if sup.poll() is not None:
                print(f"soak: the supervisor exited ({sup.returncode}); see {tmp / 'stack.log'}", file=sys.stderr)
                ok = False
                break
            procs = _stage_processes(supervisor)
            rss = {}
            for name, p in procs.items():
                try:
                    rss[name] = p.memory_info().rss
                except psutil.Error:
                    continue
            if not reference:
                reference = {n: (procs[n].pid, rss[n]) for n in rss}
            with lock:
                got = dict(proposals)
            h = health()
            samples.append({"t_s": round(time.monotonic() - t0, 1), "rss_mb": {n: round(v / 1e6, 1) for n, v in rss.items()},
                            "pids": {n: p.pid for n, p in procs.items()}, "health": h, "proposals_seen": got["n"]})
            print(f"  t={samples[-1]['t_s']:7.0f} s  RSS MB " + " ".join(f"{n}={v:.0f}" for n, v in samples[-1]["rss_mb"].items())
                  + f"  proposals {got['n']}", file=sys.stderr)
        last = samples[-1] if samples else None
        report: dict = {"minutes": args.minutes, "warmup_s": args.warmup, "fps": args.fps, "samples": samples,
                        "checks": {}}
        if last is None:
            ok = False
        else:
            mem = {}
            k = max(1, min(3, len(samples) // 4))  # median of a few samples: rendering frames makes RSS breathe
            for name in reference:
                rss0 = float(np.median([s["rss_mb"].get(name, 0.0) for s in samples[:k]])) * 1e6
                rss_end = float(np.median([s["rss_mb"].get(name, 0.0) for s in samples[-k:]])) * 1e6
                peak = max(s["rss_mb"].get(name, 0.0) for s in samples) * 1e6
                within = abs(rss_end - rss0) <= args.rss_tolerance * rss0
                mem[name] = {"warm_mb": round(rss0 / 1e6, 1), "end_mb": round(rss_end / 1e6, 1),
                             "peak_mb": round(peak / 1e6, 1), "change": round(rss_end / rss0 - 1.0, 4), "ok": within}
                ok &= within
            restarts = {n: last["pids"].get(n) != pid for n, (pid, _) in reference.items()}
            accounting = {}
            for name, c in last["health"].items():
                unaccounted = c["received"] - c["processed"] - c["dropped"] - c["errors"]
                fine = 0 <= unaccounted <= IN_FLIGHT and c["errors"] == 0
                accounting[name] = c | {"unaccounted": unaccounted, "ok": fine}
                ok &= fine
            ranker_out = last["health"].get("ranker", {}).get("processed", 0)
            lost = ranker_out - last["proposals_seen"]
            report["checks"] = {"memory": mem, "restarted": restarts, "accounting": accounting,
                                "proposals": {"ranker_processed": ranker_out, "seen": last["proposals_seen"],
                                              "lost": lost, "bad": proposals["bad"]}}
            ok &= not any(restarts.values()) and 0 <= lost <= IN_FLIGHT and proposals["bad"] == 0 \
                and len(last["health"]) == len(stages)
            print("\n| process | warm RSS MB | end RSS MB | peak MB | change |\n|---|---|---|---|---|")
            for n, m in mem.items():
                print(f"| {n} | {m['warm_mb']} | {m['end_mb']} | {m['peak_mb']} | {m['change'] * 100:+.1f} % |")
            print(f"\nproposals: ranker processed {ranker_out}, seen {last['proposals_seen']}, lost {lost}; "
                  f"restarts: {sum(restarts.values())}; per-stage received/processed/dropped/errors: "
                  + ", ".join(f"{n} {c['received']}/{c['processed']}/{c['dropped']}/{c['errors']}"
                              for n, c in accounting.items()))
        report["ok"] = bool(ok)
        print("soak: " + ("PASS" if ok else "FAIL"))
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(report, indent=1))
        session.close()
    finally:
        sup.send_signal(signal.SIGINT)
        try:
            sup.wait(20)
        except subprocess.TimeoutExpired:
            sup.kill()
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
