"""The Zenoh pipeline under load: capture stamp to proposal, per hop, and memory per stage process.

Part of `nsl bench run` (`nsl_eval.bench.zenoh_pipeline`).

Starts the `all` profile's camera, segmenter, pssg, reasoner and ranker as supervised processes
(exactly what `nsl stack up --profile all --only ...` starts) in three layouts, one after the other:
`separate` (a process per stage), `hosted` (pssg, reasoner and ranker in one `nsl stage host`
process, `HOSTED`) and `one host` (the segmenter too). The camera sends the frames file the
in-process pipeline ran on (`nsl_eval.bench.render_frames`), in lockstep (the next frame leaves once
the ranker answered the last, so nothing is dropped and each frame sees an idle pipeline). This
process subscribes to the proposals only, plus, without decoding them, to the keys no host hands
over in process (a subscriber to such a key would make the host encode it); per frame it reports,
from each stage's own record of the frame (its health answer, `Health.frame_times`):

* `stages`: each stage's own compute (the start of its core to its output's stamp), to set beside
  the in-process pipeline's stage times on the same frames;
* hop `camera->segmenter` = labels.produced - frame.stamp (capture), `segmenter->pssg`,
  `pssg->reasoner`, `reasoner->ranker` = each message's produced time minus the previous one's;
* the hop's overhead = the hop minus the receiving stage's own compute for that frame: the
  upstream output's encode, put, transport, receive, queue hand-off, decode and checks;
* `delivery` = the proposal's arrival here minus its stamp (the ranker's publish and one hop),
  so capture to proposal is exactly the stages' compute + the overheads + delivery;
* `e2e` = arrival of the proposal here minus the capture stamp (`x_inprocess`: over the
  in-process E2E of the same run, when given); `outside_stages` = per frame, e2e minus the
  stages' own compute: the whole data plane's cost, which a loaded machine inflates less than e2e;
* each stage process's peak resident set (`VmHWM` in /proc/PID/status) and CPU time per measured
  frame (utime + stime in /proc/PID/stat), and their sums; the camera's CPU per frame on its own.

Besides, `host_hop`: a camera frame put into a real one-stage host in another process, from its
stamp to the start of the stage's core (the hop as a stage sees it), with the host idle and with a
co-located stage computing in Python the whole time, at the stage processes' thread switch interval
(`nsl_runtime.stagehost.SWITCH_INTERVAL_S`) and at CPython's default 5 ms.

All on one machine, so the stages' wall clocks agree. Never asserts anything about timings. On a
loaded machine only the CPU times and RSS mean something (`zenoh_table` says so).
"""

from __future__ import annotations

import collections
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from nsl_schemas.dataflow import pipeline

__all__ = ["run_zenoh_bench", "run_layouts", "zenoh_table", "host_hop", "HOSTED"]

PIPE = pipeline().inprocess  # the stages between the camera and the gateway
HOSTED = PIPE[1:]  # the `hosted` layout's one process: the in-process stages after the segmenter


def _vm_hwm_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        return None
    return None


def _cpu_s(pid: int) -> float | None:
    """utime + stime of process `pid` (all its threads) in seconds."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _stats(xs: list[float]) -> dict[str, float]:
    a = np.asarray(xs, np.float64)
    return {"median_ms": round(float(np.median(a)), 2), "p95_ms": round(float(np.percentile(a, 95)), 2)}


def run_layouts(frames: int = 30, warmup: int = 5, timeout_s: float = 180.0, frames_path: str | Path | None = None,
                profile: str = "all", inprocess_e2e_ms: float | None = None) -> dict[str, Any]:
    """`separate`, `hosted` and `one host` (all four stages in one process) on the frames of
    `frames_path` (an .npz of at least frames + warmup frames, `nsl_eval.bench.render_frames`;
    rendered here when None): {"layouts": {name: run_zenoh_bench's document}}, `hop_cpu`, and the
    separate layout's keys at the top (hops, e2e, rss_mb: what the bench reported before hosts).
    `inprocess_e2e_ms`: the in-process E2E median of the same frames, for each layout's `x_inprocess`."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="nsl-bench-zenoh-") as tmp:
        if frames_path is None:
            from .bench import render_frames

            frames_path = render_frames(frames + warmup, Path(tmp) / "frames.npz")
        out: dict[str, Any] = {"layouts": {}, "frames_file": Path(frames_path).name}
        for name, hosts in (("separate", []), ("hosted", [list(HOSTED)]), ("one host", [list(PIPE)])):
            try:
                out["layouts"][name] = run_zenoh_bench(frames, warmup, timeout_s, str(frames_path), profile, hosts=hosts)
            except Exception as exc:  # one layout that cannot start must not lose the other
                out["layouts"][name] = {"skipped": f"{type(exc).__name__}: {exc}"}
        payloads: dict[str, bytes] = {"camera": _frame_payload(Path(frames_path))}
        for v in out["layouts"].values():
            payloads.update(v.pop("_payloads", {}))
    first = next((v for v in out["layouts"].values() if "skipped" not in v), None)
    if first is None:
        return {"skipped": "; ".join(f"{k}: {v['skipped']}" for k, v in out["layouts"].items())}
    if inprocess_e2e_ms:
        for v in out["layouts"].values():
            if "skipped" not in v:
                v["e2e"]["x_inprocess"] = round(v["e2e"]["median_ms"] / inprocess_e2e_ms, 3)
    out.update({k: first[k] for k in ("hops", "e2e", "rss_mb", "frames", "profile")})
    out["hop_cpu"] = hop_cpu(payloads)
    try:
        out["host_hop"] = host_hop()
    except Exception as exc:  # a side measurement must not lose the layouts
        out["host_hop"] = {"skipped": f"{type(exc).__name__}: {exc}"}
    return out


_BUSY_LOOP = 20000  # additions per tick of the busy stage: about a millisecond of bytecode


def _host_hop_child(endpoint: str, busy: bool) -> None:
    """A stage host (`run_host`) listening at `endpoint`: a sink stage on the camera key, and with
    `busy` a source stage that runs Python bytecode without pause (a co-located stage at work)."""
    from nsl_runtime import Stage, ZenohOptions
    from nsl_runtime.stage import stop_on_signals
    from nsl_runtime.stagehost import run_host
    from nsl_schemas import CameraFrame, Keys

    keys = Keys("uav0")
    stages = [Stage("sink", keys.frame, None, (CameraFrame,), lambda m, c: None)]
    if busy:
        def tick(_ctx) -> bool:
            x = 0
            for i in range(_BUSY_LOOP):
                x += i
            return True

        stages.append(Stage("busy", None, None, (), lambda m, c: None, tick=tick))
    with stop_on_signals() as stop:
        run_host(stages, "uav0", ZenohOptions(listen=[endpoint]), stop)


def host_hop(frames: int = 40, rounds: int = 2, gap_s: float = 0.03, timeout_s: float = 30.0) -> dict[str, Any]:
    """Wall ms from a 480 x 640 camera frame's stamp (taken before its encode and `ShmPool` put, as a
    stage publishes) to the start of a one-stage host's core in another process (its health's
    `frame_times`), over tcp/127.0.0.1, one frame every `gap_s` so each meets an idle stage thread.
    Configurations, alternating for `rounds`: {idle, busy} host x {the stage processes' switch
    interval, CPython's 5 ms} (set through `SWITCH_INTERVAL_ENV` in the host's environment).
    Returns {"switch_ms": the shipped interval, "rows": {name: {median_ms, p95_ms, frames}}}."""
    import signal
    import socket
    import subprocess
    import sys

    import zenoh
    from nsl_runtime import ZenohOptions, zenoh_config
    from nsl_runtime.shm import ShmPool
    from nsl_runtime.stagehost import SWITCH_INTERVAL_ENV, SWITCH_INTERVAL_S
    from nsl_schemas import CameraFrame, Intrinsics, Keys, SchemaError, decode, encode

    keys = Keys("uav0")
    image = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    intrinsics = Intrinsics(fx=500, fy=500, cx=320, cy=240, width=640, height=480)
    shipped = f"{SWITCH_INTERVAL_S * 1e3:g}"
    configs = {f"idle host, switch {shipped} ms": (False, shipped), "idle host, switch 5 ms": (False, "5"),
               f"busy host, switch {shipped} ms": (True, shipped), "busy host, switch 5 ms": (True, "5")}
    got: dict[str, list[float]] = {name: [] for name in configs}

    def one(busy: bool, switch_ms: str) -> list[float]:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        code = f"from nsl_eval.bench_zenoh import _host_hop_child; _host_hop_child({ep!r}, {busy!r})"
        child = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, SWITCH_INTERVAL_ENV: switch_ms},
                                 stderr=subprocess.DEVNULL)
        conf = zenoh_config(ZenohOptions(connect=[ep]))
        stamps: dict[int, int] = {}
        starts: dict[int, int] = {}
        try:
            deadline = time.monotonic() + timeout_s
            while True:  # the child's listener is up once a session can connect to it
                try:
                    session = zenoh.open(conf)
                    break
                except Exception:
                    if time.monotonic() > deadline or child.poll() is not None:
                        raise RuntimeError(f"host_hop: the stage host at {ep} did not come up") from None
                    time.sleep(0.1)
            with session:
                pool = ShmPool.for_config(conf)
                pub = session.declare_publisher(keys.frame)
                while not pub.matching_status.matching and time.monotonic() < deadline:
                    time.sleep(0.05)
                time.sleep(0.3)
                for i in range(frames):
                    t = time.time_ns()
                    pool.put(pub, encode(CameraFrame(frame_id=i, stamp_ns=t, produced_ns=t, image=image,
                                                     intrinsics=intrinsics)))
                    stamps[i] = t
                    time.sleep(gap_s)
                time.sleep(0.2)
                for reply in session.get(keys.health("sink"), timeout=5.0):
                    try:
                        h = decode(reply.ok.payload.to_bytes()) if reply.ok is not None else None
                    except SchemaError:
                        h = None
                    if h is not None and getattr(h, "stage", None) == "sink":
                        starts = {f: start for f, start, _end in h.frame_times}
        finally:
            child.send_signal(signal.SIGTERM)
            try:
                child.wait(15)
            except subprocess.TimeoutExpired:
                child.kill()
                child.wait()
        return [(starts[i] - stamps[i]) / 1e6 for i in sorted(stamps)[3:] if i in starts]  # 3: warm-up

    for _ in range(rounds):
        for name, (busy, switch_ms) in configs.items():
            got[name] += one(busy, switch_ms)
    return {"switch_ms": SWITCH_INTERVAL_S * 1e3, "frame_bytes": image.nbytes,
            "rows": {name: {**_stats(xs), "frames": len(xs)} for name, xs in got.items() if xs}}


def _frame_payload(frames_path: Path) -> bytes:
    """The camera's message for the last frame of `frames_path`, encoded (the bench does not
    subscribe to the frames: a second receiver of every 0.9 MB frame would load the hop it measures)."""
    from nsl_camera.sources import open_source
    from nsl_schemas import CameraFrame, encode

    kept = collections.deque(open_source(str(frames_path)), maxlen=1)
    if not kept:
        return b""
    last = kept[0]
    return encode(CameraFrame(vehicle="uav0", frame_id=0, stamp_ns=time.time_ns(), image=last.rgb,
                              intrinsics=last.intrinsics, altitude_m=last.altitude_m, source=last.name))


def hop_cpu(payloads: dict[str, bytes], repeats: int = 20) -> dict[str, dict[str, float]]:
    """CPU ms (this process, all threads) of what a hop between two processes adds, per hop, from
    the last message each stage sent in the run: encode, Zenoh put -> receive (`to_bytes`) over
    tcp/127.0.0.1 between two sessions, decode. The put and the decode are a stage's
    (`nsl_runtime.shm.ShmPool`: a large payload from shared memory; `decode_paused`: with the
    cyclic collector paused). Medians of `repeats`; CPU time, so a loaded machine inflates it far
    less than the wall-clock hops."""
    import socket

    import zenoh
    from nsl_runtime import ZenohOptions, zenoh_config
    from nsl_runtime.shm import ShmPool
    from nsl_runtime.stage import decode_paused
    from nsl_schemas import decode, encode

    def cpu_ms(fn) -> float:
        xs = []
        for _ in range(repeats):
            t = time.process_time()
            fn()
            xs.append((time.process_time() - t) * 1e3)
        return float(np.median(xs))

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    out: dict[str, dict[str, float]] = {}
    got = threading.Semaphore(0)
    conf = zenoh_config(ZenohOptions(listen=[ep]))
    pool = ShmPool.for_config(conf)
    with zenoh.open(conf) as a, zenoh.open(zenoh_config(ZenohOptions(connect=[ep]))) as b:
        sub = b.declare_subscriber("nsl/bench/hop", lambda smp: (smp.payload.to_bytes(), got.release()))
        pub = a.declare_publisher("nsl/bench/hop")
        deadline = time.monotonic() + 5
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
        for (a_name, b_name) in zip(("camera", *PIPE[:-1]), PIPE, strict=True):
            raw = payloads.get(a_name)
            if not raw:
                continue
            msg = decode(raw)

            def put(raw: bytes = raw) -> None:
                pool.put(pub, raw)
                got.acquire(timeout=5)

            row = {"bytes": len(raw), "encode_ms": cpu_ms(lambda msg=msg: encode(msg)), "transport_ms": cpu_ms(put),
                   "decode_ms": cpu_ms(lambda raw=raw: decode_paused(raw))}
            row["total_ms"] = row["encode_ms"] + row["transport_ms"] + row["decode_ms"]
            out[f"{a_name}->{b_name}"] = {k: round(v, 3) if k != "bytes" else v for k, v in row.items()}
        sub.undeclare()
        pub.undeclare()
    return out


def run_zenoh_bench(frames: int = 30, warmup: int = 5, timeout_s: float = 180.0, source: str = "sim://val/0",
                    profile: str = "all", idle_s: float = 10.0, hosts: list[list[str]] | None = None) -> dict[str, Any]:
    """Runs the stage processes (`hosts`: groups sharing a process, as a profile's `hosts:`) with
    the camera sending `source` (a frames file for the in-process frames) and returns {"stages",
    "hops", "overhead", "delivery", "e2e", "rss_mb", "cpu_ms_per_frame", "frames", ...}.

    Raises RuntimeError when no proposal arrives within `timeout_s` (a stage did not start).
    """
    import zenoh
    from nsl_runtime import ZenohOptions, zenoh_config
    from nsl_runtime.profiles import load_profile
    from nsl_runtime.supervisor import Supervisor
    from nsl_schemas import Health, Proposal, SchemaError, decode, keys_for

    from .bench import decision

    prof = load_profile(profile)
    if hosts is not None:
        prof.hosts = [list(g) for g in hosts]
    total = frames + warmup
    # A frame lost at start-up (a route not yet known when it left) would hold the lockstep camera
    # for its default 30 s; no frame takes 10 s here, even on a loaded machine.
    cam_args = ["--source", source, "--lockstep", "--lockstep-timeout", "10", "--fps", "0", "--max-frames", str(total)]
    for s in PIPE:
        cam_args += ["--wait-for", s]
    specs = prof.children(extra={"camera": cam_args}, only={"camera", *PIPE})
    procs = [s.name for s in specs if s.name != "camera"]  # stage processes: "pssg+reasoner+ranker" for a host
    names = {n for s in specs for n in s.name.split("+")}
    if not set(PIPE) <= names:
        raise RuntimeError(f"profile {profile} lacks stages {sorted(set(PIPE) - names)}")
    listens = [s.listen for s in prof.stages if s.listen and s.name in names]
    keys = keys_for(prof.vehicle)
    # Kept raw for hop_cpu, never decoded here: a key a host hands over in process is left out (a
    # subscriber would make the host encode it), and so are the frames (see _frame_payload).
    key_stage = {keys.labels: "segmenter", keys.graph: "pssg", keys.assessment: "reasoner"}
    internal = {keys.labels: "pssg", keys.graph: "reasoner", keys.assessment: "ranker"}
    for group in prof.hosts:
        key_stage = {k: v for k, v in key_stage.items() if not (v in group and internal.get(k) in group)}
    answered: dict[int, tuple[int, int, int]] = {}  # frame_id -> the proposal's (stamp, produced, arrival) ns
    decisions: dict[int, list] = {}  # frame_id -> bench.decision of its proposal
    lock = threading.Lock()
    done = threading.Event()
    last_arrival = [time.monotonic()]
    last_payload: dict[str, Any] = {}  # stage -> the ZBytes of the last message it sent (bench_zenoh.hop_cpu)
    # (per process CPU s, proposals so far): when the warm-up ended, and at the latest proposal
    cpu_marks: list[tuple[dict[str, float], int]] = []
    camera_marks: list[tuple[float, int]] = []
    sup_ref: list[Any] = []

    def mark_cpu() -> None:
        sup = sup_ref[0]
        cpu_marks.append(({p: c for p in procs if (pid := sup.pid(p)) and (c := _cpu_s(pid)) is not None}, len(answered)))
        # The camera ends once its last frame is answered, perhaps before this reads it: its own marks.
        if (pid := sup.pid("camera")) and (c := _cpu_s(pid)) is not None:
            camera_marks.append((c, len(answered)))
            del camera_marks[1:-1]
        del cpu_marks[1:-1]

    def on_output(sample: zenoh.Sample) -> None:
        stage = key_stage.get(str(sample.key_expr))
        if stage is not None:
            last_payload[stage] = sample.payload  # no copy, no decode: only the last one is ever read

    def on_proposal(sample: zenoh.Sample) -> None:
        arrived = time.time_ns()
        raw = sample.payload.to_bytes()
        try:
            msg = decode(raw)
        except SchemaError:
            return
        if not isinstance(msg, Proposal) or msg.frame_id < 0:  # frame -1: a liveliness notice, no frame's answer
            return
        with lock:
            last_payload["ranker"] = raw
            answered[msg.frame_id] = (msg.stamp_ns, msg.produced_ns, arrived)
            decisions[msg.frame_id] = decision(msg)
            last_arrival[0] = time.monotonic()
            if len(answered) >= warmup:  # the warm-up's end, then the latest answer (frames may be lost)
                mark_cpu()
            if len(answered) >= total:
                done.set()

    def camera_sent() -> int:
        for reply in session.get(keys.health("camera"), timeout=1.0):
            try:
                h = decode(reply.ok.payload.to_bytes()) if reply.ok is not None else None
            except SchemaError:
                continue
            if isinstance(h, Health):
                return h.processed
        return 0

    conf = zenoh_config(ZenohOptions(mode="peer", connect=listens))
    sup = Supervisor(specs, on_event=lambda text: None)
    sup_ref.append(sup)
    if warmup == 0:
        cpu_marks.append(({}, 0))
        camera_marks.append((0.0, 0))
    peak: dict[str, float] = {}
    records: dict[str, dict[int, tuple[int, int]]] = {}  # stage -> frame_id -> (core start, output stamp) ns
    with zenoh.open(conf) as session:
        subs = [session.declare_subscriber(keys.proposal, on_proposal)]
        subs += [session.declare_subscriber(k, on_output) for k in key_stage]
        th = threading.Thread(target=sup.run, daemon=True)
        th.start()
        deadline = time.monotonic() + timeout_s
        while not done.is_set() and time.monotonic() < deadline:
            done.wait(0.5)
            # A frame lost at start-up (before every subscription matched) never gets a proposal:
            # once the camera has sent everything and the pipeline has gone quiet, stop waiting.
            if time.monotonic() - last_arrival[0] > idle_s and camera_sent() >= total:
                break
            for p in procs:  # VmHWM is a high-water mark, but a restarted child starts a new one
                pid = sup.pid(p)
                hwm = _vm_hwm_mb(pid) if pid else None
                if hwm is not None:
                    peak[p] = max(peak.get(p, 0.0), hwm)
        for s in PIPE:  # each stage's own compute per frame, for the hops' overhead
            for reply in session.get(keys.health(s), timeout=5.0):
                try:
                    h = decode(reply.ok.payload.to_bytes()) if reply.ok is not None else None
                except SchemaError:
                    h = None
                if h is not None and getattr(h, "stage", None) == s:
                    records[s] = {f: (start, end) for f, start, end in h.frame_times}
        sup.stop.set()
        th.join(timeout=15)
        for sub in subs:
            sub.undeclare()
        payloads = {k: v if isinstance(v, bytes) else v.to_bytes() for k, v in last_payload.items()}
    with lock:
        complete = {f: v for f, v in answered.items() if all(f in records.get(s, {}) for s in PIPE)}
    if not complete:
        raise RuntimeError(f"no frame made it through all stages within {timeout_s:.0f} s")
    ids = sorted(complete)[warmup:] or sorted(complete)
    pairs = list(zip(("camera", *PIPE[:-1]), PIPE, strict=True))
    hops: dict[str, list[float]] = {f"{a}->{b}": [] for a, b in pairs}
    over: dict[str, list[float]] = {h: [] for h in hops}
    own: dict[str, list[float]] = {s: [] for s in PIPE}
    e2e, delivery, outside = [], [], []
    for f in ids:
        stamp, _produced, arrived = complete[f]
        prev = stamp  # the capture stamp, which every message of the frame carries
        for a, b in pairs:
            start, end = records[b][f]
            hops[f"{a}->{b}"].append((end - prev) / 1e6)
            over[f"{a}->{b}"].append((start - prev) / 1e6)  # upstream output made -> this core starts on it
            own[b].append((end - start) / 1e6)
            prev = end
        delivery.append((arrived - prev) / 1e6)
        e2e.append((arrived - stamp) / 1e6)
        outside.append(e2e[-1] - sum(own[s][-1] for s in PIPE))
    cpu, camera_cpu = {}, None
    if len(cpu_marks) == 2 and cpu_marks[1][1] > cpu_marks[0][1]:
        (c0, n0), (c1, n1) = cpu_marks
        cpu = {p: round(1e3 * (c1[p] - c0.get(p, 0.0)) / (n1 - n0), 2) for p in c1 if p in c0 or warmup == 0}
    if len(camera_marks) == 2 and camera_marks[1][1] > camera_marks[0][1]:
        (c0, n0), (c1, n1) = camera_marks
        camera_cpu = round(1e3 * (c1 - c0) / (n1 - n0), 2)
    with lock:
        lost = sorted(set(range(total)) - set(answered))
    out = {"frames": len(ids), "warmup": warmup, "frames_without_proposal": lost, "source": Path(source).name,
           "profile": profile, "pacing": "lockstep", "hosts": [list(g) for g in prof.hosts], "processes": procs,
           "stages": {s: _stats(x) for s, x in own.items()},
           "hops": {h: _stats(x) for h, x in hops.items()},
           "overhead": {h: _stats(x) for h, x in over.items() if x}, "delivery": _stats(delivery),
           "outside_stages": _stats(outside), "e2e": _stats(e2e),
           "rss_mb": {p: round(peak.get(p, float("nan")), 1) for p in procs},
           "cpu_ms_per_frame": cpu, "camera_cpu_ms_per_frame": camera_cpu, "decisions": [decisions[f] for f in sorted(decisions)]}
    out["rss_mb_total"] = round(sum(peak.get(p, 0.0) for p in procs), 1)
    out["_payloads"] = payloads
    out["cpu_ms_per_frame_total"] = round(sum(cpu.values()), 2) if cpu else None
    out["e2e"]["fps_lockstep"] = round(1000.0 / out["e2e"]["median_ms"], 2)
    return out


def zenoh_table(zn: dict[str, Any], inprocess: dict[str, Any] | None = None) -> str:
    """Markdown of `run_layouts`' document: one row per layout (capture to proposal against the
    in-process E2E, each hop's overhead, delivery, RSS, CPU per frame), then per layout its hops with
    each stage's own compute beside the in-process stage time (`inprocess`: bench.inprocess's
    document), and the CPU a hop between two processes costs."""
    if "skipped" in zn:
        return f"\nZenoh pipeline: {zn['skipped']}\n"
    layouts = zn.get("layouts") or {"separate": zn}
    ip_e2e = (inprocess or {}).get("e2e", {}).get("median_ms")
    ip_cpu = (inprocess or {}).get("cpu_ms_per_frame")
    ip_stages = (inprocess or {}).get("stages", {})
    done = {k: v for k, v in layouts.items() if "skipped" not in v}
    out = ""
    if done:
        hop_names = list(next(iter(done.values()))["hops"])
        out += ("\n**Data plane per layout** (the in-process pipeline's frames, camera in lockstep, medians over the frames "
                "measured; overhead = a hop minus the receiving stage's own compute, ms; delivery = the proposal's publish and "
                "its one hop to the listener, ms; outside the stages = capture to proposal minus the stages' own compute, ms)\n\n"
                f"| layout | processes | frames | capture to proposal ms | x in-process E2E{f' ({ip_e2e:.1f} ms)' if ip_e2e else ''} | "
                + " | ".join(f"{h} overhead" for h in hop_names) + " | delivery | outside the stages | RSS MB, all | CPU ms / frame, all | "
                "decisions as in-process |\n" + "|---" * (10 + len(hop_names)) + "|\n")
        for name, d in done.items():
            e = d["e2e"]
            ratio = f"{e['median_ms'] / ip_e2e:.3f}" if ip_e2e else "-"
            overs = [f"{d['overhead'][h]['median_ms']:.2f}" if h in d.get("overhead", {}) else "-" for h in hop_names]
            deliv = d.get("delivery", {}).get("median_ms")
            outside = d.get("outside_stages", {}).get("median_ms")
            cpu_total = d.get("cpu_ms_per_frame_total")
            out += (f"| {name} | {len(d.get('processes', d['rss_mb']))} | {d['frames']} | {e['median_ms']:.1f} | {ratio} | "
                    + " | ".join(overs)
                    + f" | {f'{deliv:.2f}' if deliv is not None else '-'} | {f'{outside:.2f}' if outside is not None else '-'} | "
                    + f"{d.get('rss_mb_total', sum(d['rss_mb'].values())):.0f} | "
                    + (f"{cpu_total:.1f}" if cpu_total else "-") + " | "
                    + (f"{sd['same']} / {sd['frames']} (touchdowns within {sd['max_touchdown_px']:.1f} px)"
                       if (sd := d.get("same_decisions_as_inprocess")) else "-") + " |\n")
    for name, d in layouts.items():
        if "skipped" in d:
            out += f"\nZenoh pipeline, {name}: {d['skipped']}\n"
            continue
        procs = d.get("processes", list(d["rss_mb"]))
        out += (f"\n**Zenoh pipeline, {name}** ({len(procs)} stage processes: {', '.join(procs)}; {d['frames']} frames, lockstep)\n\n"
                "| hop | median ms | p95 ms | receiving stage's own ms (in-process) | overhead median ms | overhead p95 ms |\n"
                "|---|---|---|---|---|---|\n")
        for h, v in d["hops"].items():
            o = d.get("overhead", {}).get(h)
            stage = h.split("->")[1]
            st = d.get("stages", {}).get(stage)
            ip = ip_stages.get(stage, {}).get("median_ms")
            own = (f"{st['median_ms']:.1f}" + (f" ({ip:.1f})" if ip is not None else "")) if st else "-"
            out += (f"| {h} | {v['median_ms']:.1f} | {v['p95_ms']:.1f} | {own} | "
                    + (f"{o['median_ms']:.2f} | {o['p95_ms']:.2f} |" if o else "- | - |") + "\n")
        dl = d.get("delivery")
        if dl:
            out += f"| delivery (ranker -> listener) | | | | {dl['median_ms']:.2f} | {dl['p95_ms']:.2f} |\n"
        e = d["e2e"]
        ratio = f" ({e['median_ms'] / ip_e2e:.3f} x the in-process E2E {ip_e2e:.1f} ms)" if ip_e2e else ""
        out += f"| **capture to proposal** | {e['median_ms']:.1f} | {e['p95_ms']:.1f} | | | |\n\nCapture to proposal median{ratio}.\n"
        out += ("Peak RSS per stage process (MB): " + ", ".join(f"{k} {v:.0f}" for k, v in d["rss_mb"].items())
                + f"; all together {d.get('rss_mb_total', sum(d['rss_mb'].values())):.0f} MB.\n")
        cpu = d.get("cpu_ms_per_frame") or {}
        if cpu:
            vs = f" ({d['cpu_ms_per_frame_total'] / ip_cpu:.3f} x the in-process {ip_cpu:.1f} ms)" if ip_cpu else ""
            cam = d.get("camera_cpu_ms_per_frame")
            out += ("CPU ms per frame per stage process: " + ", ".join(f"{k} {v:.1f}" for k, v in cpu.items())
                    + f"; all together {d['cpu_ms_per_frame_total']:.1f}{vs}" + (f"; the camera {cam:.1f}" if cam is not None else "")
                    + ".\n")
    if zn.get("hop_cpu"):
        out += ("\n**CPU per hop between two processes** (ms of CPU in one process, medians; the message each stage last sent)\n\n"
                "| hop | KB | encode | put -> receive | decode | total |\n|---|---|---|---|---|---|\n")
        for h, r in zn["hop_cpu"].items():
            out += (f"| {h} | {r['bytes'] / 1e3:.0f} | {r['encode_ms']:.2f} | {r['transport_ms']:.2f} | {r['decode_ms']:.2f} "
                    f"| {r['total_ms']:.2f} |\n")
        out += "\nInside a host a hop costs none of this: the message object is handed over.\n"
    hh = zn.get("host_hop")
    if hh and "skipped" in hh:
        out += f"\nHop into a stage host: {hh['skipped']}\n"
    elif hh:
        out += (f"\n**Hop into a stage host** (a {hh['frame_bytes'] / 1e3:.0f} kB camera frame: its stamp, encode and shared-memory put "
                "to the start of the host's core in another process, ms; busy: another stage of the host runs Python the whole "
                "time; switch: the host's thread switch interval)\n\n| host | median ms | p95 ms | frames |\n|---|---|---|---|\n")
        for name, r in hh["rows"].items():
            out += f"| {name} | {r['median_ms']:.2f} | {r['p95_ms']:.2f} | {r['frames']} |\n"
    return out
