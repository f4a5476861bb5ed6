"""The Zenoh pipeline under load: capture stamp to proposal, per hop, and peak RSS per stage process.

Part of `nsl bench run` (`nsl_eval.bench.zenoh_pipeline`).

Starts the `all` profile's camera, segmenter, pssg, reasoner and ranker as separate supervised
processes (exactly what `nsl stack up --profile all --only ...` starts) with the camera in lockstep
(the next frame leaves once the ranker answered the last, so nothing is dropped and each frame
sees an idle pipeline), listens to every stage's output from this process, and reports per frame:

* hop `camera->segmenter` = labels.produced - frame.stamp (capture), `segmenter->pssg`,
  `pssg->reasoner`, `reasoner->ranker` = each message's produced time minus the previous one's;
* `e2e` = arrival of the proposal here minus the capture stamp;
* each stage process's peak resident set (`VmHWM` in /proc/PID/status) at the end.

All on one machine, so the stages' wall clocks agree. Never asserts anything about timings.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from nsl_schemas.dataflow import pipeline

__all__ = ["run_zenoh_bench"]

PIPE = pipeline().inprocess  # the stages between the camera and the gateway


def _vm_hwm_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        return None
    return None


def _stats(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs, np.float64)
    return {"median_ms": round(float(np.median(a)), 2), "p95_ms": round(float(np.percentile(a, 95)), 2)}


def run_zenoh_bench(frames: int = 30, warmup: int = 5, timeout_s: float = 180.0, source: str = "sim://val/0",
                    profile: str = "all", idle_s: float = 10.0) -> dict[str, Any]:
    """Runs the stage processes and returns {"hops", "e2e", "rss_mb", "frames", ...}.

    Raises RuntimeError when no proposal arrives within `timeout_s` (a stage did not start).
    """
    import zenoh
    from nsl_runtime import ZenohOptions, zenoh_config
    from nsl_runtime.profiles import load_profile
    from nsl_runtime.supervisor import Supervisor
    from nsl_schemas import SchemaError, decode, keys_for

    prof = load_profile(profile)
    total = frames + warmup
    cam_args = ["--source", source, "--lockstep", "--fps", "0", "--max-frames", str(total)]
    for s in PIPE:
        cam_args += ["--wait-for", s]
    specs = prof.children(extra={"camera": cam_args}, only={"camera", *PIPE})
    names = {s.name for s in specs}
    if not set(PIPE) <= names:
        raise RuntimeError(f"profile {profile} lacks stages {sorted(set(PIPE) - names)}")
    listens = [s.listen for s in prof.stages if s.listen and s.name in names]
    keys = keys_for(prof.vehicle)
    key_stage = {keys.frame: "camera", keys.labels: "segmenter", keys.graph: "pssg", keys.assessment: "reasoner",
                 keys.proposal: "ranker"}
    seen: dict[int, dict[str, tuple[int, int, int]]] = {}  # frame_id -> stage -> (stamp, produced, arrived)
    lock = threading.Lock()
    done = threading.Event()
    last_arrival = [time.monotonic()]

    def on_sample(sample: zenoh.Sample) -> None:
        arrived = time.time_ns()
        stage = key_stage.get(str(sample.key_expr))
        if stage is None:
            return
        try:
            msg = decode(sample.payload.to_bytes())
        except SchemaError:
            return
        with lock:
            seen.setdefault(msg.frame_id, {})[stage] = (msg.stamp_ns, msg.produced_ns, arrived)
            last_arrival[0] = time.monotonic()
            if sum("ranker" in v for v in seen.values()) >= total:
                done.set()

    conf = zenoh_config(ZenohOptions(mode="peer", connect=listens))
    sup = Supervisor(specs, on_event=lambda text: None)
    peak: dict[str, float] = {}
    with zenoh.open(conf) as session:
        subs = [session.declare_subscriber(k, on_sample) for k in key_stage]
        th = threading.Thread(target=sup.run, daemon=True)
        th.start()
        deadline = time.monotonic() + timeout_s
        while not done.is_set() and time.monotonic() < deadline:
            done.wait(0.5)
            with lock:
                sent = sum("camera" in v for v in seen.values())
            # A frame lost at start-up (before every subscription matched) never gets a proposal:
            # once the camera has sent everything and the pipeline has gone quiet, stop waiting.
            if sent >= total and time.monotonic() - last_arrival[0] > idle_s:
                break
            for s in PIPE:  # VmHWM is a high-water mark, but a restarted child starts a new one
                pid = sup.pid(s)
                hwm = _vm_hwm_mb(pid) if pid else None
                if hwm is not None:
                    peak[s] = max(peak.get(s, 0.0), hwm)
        sup.stop.set()
        th.join(timeout=15)
        for sub in subs:
            sub.undeclare()
    with lock:
        complete = {f: v for f, v in seen.items() if all(s in v for s in ("camera", *PIPE))}
    if not complete:
        raise RuntimeError(f"no frame made it through all stages within {timeout_s:.0f} s")
    ids = sorted(complete)[warmup:] or sorted(complete)
    hops: dict[str, list[float]] = {f"{a}->{b}": [] for a, b in zip(("camera", *PIPE[:-1]), PIPE, strict=True)}
    e2e = []
    for f in ids:
        v = complete[f]
        prev = v["camera"][0]  # the capture stamp
        for a, b in zip(("camera", *PIPE[:-1]), PIPE, strict=True):
            hops[f"{a}->{b}"].append((v[b][1] - prev) / 1e6)
            prev = v[b][1]
        e2e.append((v["ranker"][2] - v["camera"][0]) / 1e6)
    with lock:
        lost = sorted(f for f, v in seen.items() if "camera" in v and "ranker" not in v)
    out = {"frames": len(ids), "warmup": warmup, "frames_without_proposal": lost, "source": source, "profile": profile, "pacing": "lockstep",
           "hops": {h: _stats(x) for h, x in hops.items()}, "e2e": _stats(e2e),
           "rss_mb": {s: round(peak.get(s, float("nan")), 1) for s in PIPE}}
    out["e2e"]["fps_lockstep"] = round(1000.0 / out["e2e"]["median_ms"], 2)
    return out
