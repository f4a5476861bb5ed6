"""Pipelining and replicas (`nsl bench run --areas scale`, docs/DESIGN.md#deployment).

One run, one machine, side by side:

1. **In-process** (`nsl_eval.bench.inprocess`, a fresh process each): the sequential pipeline's
   FPS over the frames below, with the segmenter on 1 and on 2 ONNX Runtime threads.
2. **Distributed, camera faster than the pipeline**: the camera, segmenter, pssg, reasoner and
   ranker as separate `nsl stage run` processes (the `all` profile's commands, peers on loopback
   ports of their own), the camera publishing a folder of pre-rendered simulator frames at a fixed
   rate above what the pipeline can take (`--fps`, not lockstep; frames the pipeline cannot take
   are dropped by the stages' newest-only queues). Proposals are counted here once the pipeline
   is warm: FPS = proposals / time, capture to proposal, and each process's CPU seconds in the
   window (from /proc: comparable between configurations even on a busy machine). Configurations:
   * `seg1`: one segmenter, 1 ORT thread (the light stages run beside it on the other core);
   * `seg2`: one segmenter, 2 ORT threads;
   * `pin1`: one segmenter replica, 1 thread, pinned to core 0 (`taskset`);
   * `rep2`: two segmenter replicas (`--replica`), 1 thread each, pinned to cores 0 and 1.

Each row also gives the rate of the slowest stage (the segmenter's median processing time from its
health, times the replicas), so "delivers at its slowest stage's rate" reads as one ratio. The
frames come from a folder, so the camera's cost is reading a BMP and sending it, not rendering.
Timings are never asserted; the document records the 1-minute load average before and after.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import subprocess
import tempfile
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
from nsl_schemas.dataflow import pipeline

from .machine import busy_warning, describe, load_1min, load_record

__all__ = ["CONFIGS", "distributed", "inprocess_fps", "main", "table", "write_folder"]

PIPE = pipeline().inprocess  # the stages between the camera and the gateway, segmenter first
# name -> (segmenter ORT threads, cores of each segmenter replica; None = one unpinned segmenter)
CONFIGS: dict[str, tuple[int, tuple[int, ...] | None]] = {
    "seg1": (1, None),
    "seg2": (2, None),
    "pin1": (1, (0,)),
    "rep2": (1, (0, 1)),
}
_TICK_S = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of process `pid` (all its threads), None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / _TICK_S


def write_folder(frames_npz: str | Path, folder: Path) -> dict[str, float]:
    """The frames of `frames_npz` (nsl_eval.bench.render_frames) as BMP files in `folder` (cheap to
    read: the camera's cost stays the sending); returns the horizontal field of view (deg) and the
    median altitude (m) the camera is told, since an image folder carries no calibration."""
    import cv2

    data = np.load(frames_npz)
    folder.mkdir(parents=True, exist_ok=True)
    for i, rgb in enumerate(data["rgb"]):
        cv2.imwrite(str(folder / f"{i:04d}.bmp"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    w = data["rgb"].shape[2]
    hfov = math.degrees(2 * math.atan(w / (2 * float(np.median(data["fx"])))))
    return {"hfov_deg": round(hfov, 3), "altitude_m": round(float(np.median(data["altitude"])), 2)}


def inprocess_fps(frames_npz: str, warmup: int, threads: int) -> dict[str, Any]:
    """In a fresh process: `nsl_eval.bench.inprocess` at `threads`; its FPS, e2e and segmenter rows."""
    from .bench import inprocess

    ctx = __import__("multiprocessing").get_context("spawn")
    with ProcessPoolExecutor(1, mp_context=ctx) as ex:
        ip = ex.submit(inprocess, frames_npz, warmup, threads).result()
    return {"threads": threads, "fps": ip["e2e"]["fps"], "e2e": ip["e2e"], "segmenter": ip["stages"]["segmenter"],
            "frames": ip["frames"]}


class _Procs:
    """The stage processes of one configuration: started, watched, stopped."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.procs: dict[str, subprocess.Popen] = {}

    def start(self, name: str, argv: list[str]) -> None:
        with open(self.log_dir / f"{name}.log", "wb") as log:
            self.procs[name] = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)

    def dead(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    def last_line(self, name: str) -> str:
        try:
            lines = (self.log_dir / f"{name}.log").read_text(errors="replace").strip().splitlines()
        except OSError:
            return ""
        return lines[-1] if lines else ""

    def stop(self, grace_s: float = 10.0) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                p.terminate()
        end = time.monotonic() + grace_s
        for p in self.procs.values():
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def _pinned(argv: list[str], cores: tuple[int, ...] | None) -> list[str]:
    if not cores:
        return argv
    if shutil.which("taskset") is None:
        raise RuntimeError("taskset is not installed: cannot pin the segmenter replicas to cores")
    return ["taskset", "-c", ",".join(map(str, cores)), *argv]


def distributed(config: str, folder: Path, camera: dict[str, float], *, fps: float, proposals: int = 40,
                warmup: int = 8, timeout_s: float = 240.0, vehicle: str = "uav0") -> dict[str, Any]:
    """Runs configuration `config` (CONFIGS) and returns its row; raises RuntimeError when a stage
    does not come up or no proposal arrives within `timeout_s`."""
    import zenoh
    from nsl_runtime import ZenohOptions, zenoh_config
    from nsl_schemas import Health, Proposal, SchemaError, decode
    from nsl_schemas.dataflow import pipeline
    from nsl_schemas.keys import Keys

    threads, cores = CONFIGS[config]
    flow = pipeline()
    keys = Keys(vehicle)
    seg_names = ["segmenter"] if cores is None else [f"segmenter{i}" for i in range(len(cores))]
    names = [*seg_names, *PIPE[1:], "camera"]
    eps = {n: f"tcp/127.0.0.1:{_free_port()}" for n in names}

    def argv(name: str, stage: str, *args: str) -> list[str]:
        net = ["--mode", "peer", "--listen", eps[name]]
        for other in names:
            if other != name:
                net += ["--connect", eps[other]]
        return flow.argv(stage, "--vehicle", vehicle, *net, "--log-level", "warning", *args)

    arrivals: list[tuple[float, int, int]] = []  # (monotonic arrival, frame_id, capture -> arrival ns)
    lock = threading.Lock()

    def on_proposal(sample: zenoh.Sample) -> None:
        now_ns, mono = time.time_ns(), time.monotonic()
        try:
            msg = decode(sample.payload.to_bytes())
        except SchemaError:
            return
        if isinstance(msg, Proposal) and msg.frame_id >= 0:
            with lock:
                arrivals.append((mono, msg.frame_id, now_ns - msg.stamp_ns))

    with tempfile.TemporaryDirectory(prefix=f"nsl-scale-{config}-") as tmp:
        procs = _Procs(Path(tmp))
        conf = zenoh_config(ZenohOptions(mode="peer", connect=list(eps.values())))
        try:
            with zenoh.open(conf) as session:
                sub = session.declare_subscriber(keys.proposal, on_proposal)
                for i, name in enumerate(seg_names):
                    extra = ["--threads", str(threads)]
                    if cores is not None:
                        extra += ["--replica", "--replica-id", f"r{i}"]
                    procs.start(name, _pinned(argv(name, "segmenter", *extra), None if cores is None else (cores[i],)))
                for stage in PIPE[1:]:
                    procs.start(stage, argv(stage, stage))
                _await_stages(session, keys, procs, replicas=len(seg_names) if cores is not None else 0,
                              deadline=time.monotonic() + timeout_s)
                procs.start("camera", argv("camera", "camera", "--source", str(folder), "--fps", f"{fps:g}", "--loop",
                                           "--hfov", str(camera["hfov_deg"]), "--altitude", str(camera["altitude_m"])))
                deadline = time.monotonic() + timeout_s
                cpu0: dict[str, float] = {}
                while time.monotonic() < deadline:
                    with lock:
                        n = len(arrivals)
                    if not cpu0 and n >= warmup:
                        cpu0 = {k: c for k, p in procs.procs.items() if (c := _cpu_s(p.pid)) is not None}
                        t0 = time.monotonic()
                    if n >= warmup + proposals:
                        break
                    if procs.dead():
                        break
                    time.sleep(0.05)
                cpu1 = {k: c for k, p in procs.procs.items() if (c := _cpu_s(p.pid)) is not None}
                t1 = time.monotonic()
                healths = _healths(session, keys, Health)
                sub.undeclare()
        finally:
            dead = {n: procs.last_line(n) for n in procs.dead()}
            procs.stop()
    with lock:
        window = arrivals[warmup:warmup + proposals]
    if len(window) < 2:
        raise RuntimeError(f"{config}: {len(arrivals)} proposals within {timeout_s:.0f} s"
                           + (f"; exited: {dead}" if dead else ""))
    span = window[-1][0] - window[0][0]
    e2e = np.asarray([w[2] / 1e6 for w in window])
    seg = [h for h in healths if h.stage == "segmenter"]
    seg_ms = float(np.median([h.latency_ms_p50 for h in seg if h.latency_ms_p50 is not None])) if seg else float("nan")
    window_s = t1 - t0 if cpu0 else float("nan")
    cpu = {k: round(cpu1[k] - cpu0[k], 2) for k in cpu0 if k in cpu1}
    n = len(window)
    row: dict[str, Any] = {
        "config": config, "segmenter_threads": threads, "replicas": len(seg_names),
        "pinned": None if cores is None else list(cores), "camera_fps": fps,
        "proposals": n, "fps": round((n - 1) / span, 2) if span > 0 else float("nan"),
        "e2e_ms": {"median": round(float(np.median(e2e)), 1), "p95": round(float(np.percentile(e2e, 95)), 1)},
        "segmenter_ms_p50": round(seg_ms, 1),
        "slowest_stage_fps": round(1000.0 * len(seg_names) / seg_ms, 2) if seg_ms > 0 else float("nan"),
        "cpu_s": cpu, "window_s": round(window_s, 2),
        "cpu_s_per_proposal": round(sum(cpu.values()) / n, 3) if cpu else float("nan"),
        # one entry per process (each replica answers for itself): where frames went
        "health": [{"stage": h.stage, "received": h.received, "processed": h.processed, "dropped": h.dropped,
                    "late": h.late, "errors": h.errors} for h in healths],
    }
    if len(seg) > 1:
        row["replica_share"] = sorted(h.processed for h in seg)
    if dead:
        row["exited"] = dead
    return row


def _await_stages(session, keys, procs: _Procs, *, replicas: int, deadline: float) -> None:
    """Until every pipeline stage holds its liveliness token (and `replicas` segmenter replicas theirs)."""
    def tokens(sel: str) -> set[str]:
        return {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in session.liveliness().get(sel, timeout=1.0) if r.ok is not None}

    while time.monotonic() < deadline:
        dead = procs.dead()
        if dead:
            raise RuntimeError(f"stage exited before serving: {', '.join(f'{n}: {procs.last_line(n)}' for n in dead)}")
        if set(PIPE) <= tokens(keys.alive_all) and (not replicas or len(tokens(f"{keys.alive('segmenter')}/*")) >= replicas):
            return
        time.sleep(0.2)
    raise RuntimeError("the stages did not come up in time")


def _healths(session, keys, health_type) -> list:
    import zenoh
    from nsl_schemas import SchemaError, decode

    out = []
    for stage in PIPE:
        for r in session.get(keys.health(stage), timeout=5, target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE):
            if r.ok is None:
                continue
            try:
                h = decode(r.ok.payload.to_bytes())
            except SchemaError:
                continue
            if isinstance(h, health_type):
                out.append(h)
    return out


def table(doc: dict[str, Any]) -> str:
    """Markdown: in-process rows, then one row per distributed configuration with its FPS against
    the in-process FPS at 1 thread and at 2 threads."""
    ip = {r["threads"]: r for r in doc["inprocess"]}
    lines = ["| pipeline | segmenter | FPS | x in-process (1 thread) | x in-process (2 threads) | capture to proposal ms "
             "(median / p95) | slowest stage FPS | CPU s per proposal |", "|---|---|---|---|---|---|---|---|"]
    base1, base2 = ip.get(1, {}).get("fps"), ip.get(2, {}).get("fps")

    def ratio(x: float, b: float | None) -> str:
        return f"{x / b:.2f}" if b else "-"

    for t, r in sorted(ip.items()):
        lines.append(f"| in-process | {t} thread{'s' if t > 1 else ''} | {r['fps']:.2f} | {ratio(r['fps'], base1)} | "
                     f"{ratio(r['fps'], base2)} | {r['e2e']['median_ms']:.0f} / {r['e2e']['p95_ms']:.0f} | - | - |")
    for r in doc["distributed"]:
        if "skipped" in r:
            lines.append(f"| distributed {r['config']} | skipped: {r['skipped']} | | | | | | |")
            continue
        t = r["segmenter_threads"]
        if r["pinned"]:
            n = r["replicas"]
            seg = (f"{n} replica{'s' if n > 1 else ''} x {t} thread{'s' if t > 1 else ''}, "
                   f"core{'s' if n > 1 else ''} {','.join(map(str, r['pinned']))}")
        else:
            seg = f"1 process x {t} thread{'s' if t > 1 else ''}"
        lines.append(f"| distributed {r['config']} | {seg} | {r['fps']:.2f} | {ratio(r['fps'], base1)} | {ratio(r['fps'], base2)} | "
                     f"{r['e2e_ms']['median']:.0f} / {r['e2e_ms']['p95']:.0f} | {r['slowest_stage_fps']:.2f} | "
                     f"{r['cpu_s_per_proposal']:.3f} |")
    warning = busy_warning(doc["load"]) if doc.get("load") else None
    head = f"**{warning}**\n\n" if warning else ""
    return head + f"Camera at {doc['camera_fps']:g} FPS ({doc['machine']}).\n\n" + "\n".join(lines)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """`--area-args 'scale=--proposals 40 --configs seg1,rep2'`: the rows above; the document."""
    ap = argparse.ArgumentParser(prog="bench_scale")
    ap.add_argument("--frames", type=int, default=10, help="simulator frames rendered (the camera loops over them)")
    ap.add_argument("--proposals", type=int, default=40, help="proposals counted per distributed configuration")
    ap.add_argument("--warmup", type=int, default=8, help="proposals skipped first")
    ap.add_argument("--camera-fps", type=float, default=0.0,
                    help="camera rate (0: 3 x the in-process FPS at 1 thread, so above any configuration's)")
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated, of {', '.join(CONFIGS)}")
    ap.add_argument("--inprocess-threads", default="1,2", help="comma-separated ORT thread counts")
    a = ap.parse_args(argv or [])
    configs = [c.strip() for c in a.configs.split(",") if c.strip()]
    unknown = sorted(set(configs) - set(CONFIGS))
    if unknown:
        raise SystemExit(f"bench_scale: unknown configuration {unknown[0]!r}; known: {', '.join(CONFIGS)}")
    from .bench import render_frames

    load_before = load_1min()
    doc: dict[str, Any] = {"machine": describe(), "inprocess": [], "distributed": []}
    with tempfile.TemporaryDirectory(prefix="nsl-scale-") as tmp:
        npz = render_frames(a.frames, Path(tmp) / "frames.npz")
        folder = Path(tmp) / "frames"
        camera = write_folder(npz, folder)
        # The in-process rows cycle over the same frames the camera sends (as many as it measures).
        looped = Path(tmp) / "looped.npz"
        d = np.load(npz)
        reps = math.ceil((a.warmup + a.proposals) / len(d["rgb"]))
        np.savez(looped, **{k: np.concatenate([d[k]] * reps)[: a.warmup + a.proposals] for k in d.files})
        for t in (int(x) for x in a.inprocess_threads.split(",") if x.strip()):
            doc["inprocess"].append(inprocess_fps(str(looped), a.warmup, t))
        base = next((r["fps"] for r in doc["inprocess"] if r["threads"] == 1), doc["inprocess"][0]["fps"] if doc["inprocess"] else 5.0)
        fps = a.camera_fps or round(min(30.0, 3.0 * base), 1)
        doc["camera_fps"], doc["camera"] = fps, camera
        for c in configs:
            cores = CONFIGS[c][1]
            if cores and max(cores) >= len(os.sched_getaffinity(0)):
                doc["distributed"].append({"config": c, "skipped": f"needs core {max(cores)}"})
                continue
            try:
                doc["distributed"].append(distributed(c, folder, camera, fps=fps, proposals=a.proposals, warmup=a.warmup))
            except RuntimeError as exc:
                doc["distributed"].append({"config": c, "skipped": str(exc)})
    doc["load"] = load_record(load_before, load_1min(), own_threads=2)
    doc["table"] = table(doc)
    return doc

