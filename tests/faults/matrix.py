"""The fault matrix (`make faults`, as root): the secured edge + ground deployment split over two
network namespaces, each stage killed (SIGKILL) and frozen (SIGSTOP), and the vehicle <-> ground
link cut, made lossy and slow, while the autopilot's side records every LANDING_TARGET.

Topology: namespace `nslf-veh` runs the edge profile (camera on a simulated scenario .. gateway,
supervised by `nsl stack up`) and the probe (tests/faults/probe.py: the autopilot, signed, and a
proposal reader); namespace `nslf-gnd` runs the ground profile's router. The two are joined by a
point-to-point link 10.77.0.1 <-> 10.77.0.2 whose packets this process forwards, dropping or
delaying them on demand: the kernel here has no netem qdisc, so the link is two TUN devices and a
userspace forwarder (per packet, both directions, like `netem loss` / `netem delay`). With the
shipped profiles the router is on the ground, so every stage-to-stage hop crosses the link twice.

Each LANDING_TARGET is traced to its proposal by its bearing (the probe reads both). Per scenario:
`stop_s`, from the fault to the last target before the recovered stream;
`stale`, targets whose proposal was older than the gateway's TTL when the target arrived (must
be 0); `recover_s`, from the end of the fault (for SIGKILL: the kill; the supervisor restarts the
stage) to the first target from a proposal produced after it; `targets_during_fault`, targets
from proposals produced while the fault lasted. Figures go to stdout (a Markdown table) and --json.
"""

from __future__ import annotations

import argparse
import ctypes
import fcntl
import heapq
import json
import os
import random
import select
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

VEH, GND = "nslf-veh", "nslf-gnd"
VEH_IP, GND_IP = "10.77.0.1", "10.77.0.2"
PORT = 7447
AUTOPILOT_UDP = 14561
TTL_S = 1.0
STAGES = ("camera", "segmenter", "pssg", "reasoner", "ranker", "gateway")
REPO = Path(__file__).resolve().parents[2]


# --- the link -------------------------------------------------------------------------------------

_libc = ctypes.CDLL(None, use_errno=True)
_CLONE_NEWNET = 0x40000000
_TUNSETIFF = 0x400454CA
_IFF_TUN, _IFF_NO_PI = 0x0001, 0x1000


def _setns(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        if _libc.setns(fd, _CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), f"setns {path}")
    finally:
        os.close(fd)


def _tun_in(ns: str, name: str) -> int:
    """A TUN device created inside namespace `ns` (this thread enters it and comes back)."""
    own = f"/proc/self/task/{threading.get_native_id()}/ns/net"
    back = os.open(own, os.O_RDONLY)
    try:
        _setns(f"/var/run/netns/{ns}")
        fd = os.open("/dev/net/tun", os.O_RDWR)
        fcntl.ioctl(fd, _TUNSETIFF, struct.pack("16sH", name.encode(), _IFF_TUN | _IFF_NO_PI))
    finally:
        if _libc.setns(back, _CLONE_NEWNET) != 0:
            raise OSError(ctypes.get_errno(), "setns back")
        os.close(back)
    return fd


def _sh(*argv: str) -> None:
    subprocess.run(argv, check=True, capture_output=True)


@dataclass
class Link:
    """Forwards IP packets between the two namespaces' TUN devices; `loss` (0..1), `delay_s` (each
    direction) and `down` apply per packet, as netem would."""

    loss: float = 0.0
    delay_s: float = 0.0
    down: bool = False
    fds: tuple[int, int] = (-1, -1)
    stop: threading.Event = field(default_factory=threading.Event)
    forwarded: int = 0
    dropped: int = 0

    def up(self) -> None:
        for ns in (VEH, GND):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
            _sh("ip", "netns", "add", ns)
            _sh("ip", "-n", ns, "link", "set", "lo", "up")
        a, b = _tun_in(VEH, "nslf0"), _tun_in(GND, "nslf0")
        self.fds = (a, b)
        for ns, me, peer in ((VEH, VEH_IP, GND_IP), (GND, GND_IP, VEH_IP)):
            _sh("ip", "-n", ns, "addr", "add", f"{me}/32", "peer", f"{peer}/32", "dev", "nslf0")
            _sh("ip", "-n", ns, "link", "set", "nslf0", "mtu", "1400", "up")
        threading.Thread(target=self._run, daemon=True).start()

    def _run(self) -> None:
        a, b = self.fds
        other = {a: b, b: a}
        queue: list[tuple[float, int, int, bytes]] = []
        seq = 0
        rng = random.Random(7)
        while not self.stop.is_set():
            timeout = 0.05 if not queue else max(0.0, min(0.05, queue[0][0] - time.monotonic()))
            ready, _, _ = select.select([a, b], [], [], timeout)
            now = time.monotonic()
            for fd in ready:
                pkt = os.read(fd, 65535)
                if self.down or (self.loss and rng.random() < self.loss):
                    self.dropped += 1
                    continue
                if self.delay_s:
                    seq += 1
                    heapq.heappush(queue, (now + self.delay_s, seq, other[fd], pkt))
                else:
                    os.write(other[fd], pkt)
                    self.forwarded += 1
            while queue and queue[0][0] <= time.monotonic():
                _, _, out, pkt = heapq.heappop(queue)
                if not self.down:
                    os.write(out, pkt)
                    self.forwarded += 1

    def close(self) -> None:
        self.stop.set()
        time.sleep(0.1)
        for fd in self.fds:
            if fd >= 0:
                os.close(fd)
        for ns in (VEH, GND):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


# --- the deployment -------------------------------------------------------------------------------

def _profiles(tmp: Path, secrets: Path) -> tuple[Path, Path]:
    edge = tmp / "edge.yaml"
    edge.write_text(f"""name: faults-edge
vehicle: uav0
mode: client
router: "tls/{GND_IP}:{PORT}"
secrets: {secrets / 'vehicle'}
stages:
  segmenter: {{}}
  pssg: {{}}
  reasoner: {{}}
  ranker: {{}}
  gateway: {{args: ["--mavlink", "udpout:127.0.0.1:{AUTOPILOT_UDP}", "--ttl", "{TTL_S}"]}}
  camera: {{args: ["--source", "sim://sil/0", "--fps", "2", "--loop"]}}
""")
    ground = tmp / "ground.yaml"
    ground.write_text(f"""name: faults-ground
vehicle: uav0
mode: client
router: "tls/{GND_IP}:{PORT}"
router_listen: "tls/{GND_IP}:{PORT}"
secrets: {secrets / 'ground'}
stages:
  router: {{}}
""")
    return edge, ground


class Events:
    """The probe's JSON lines, collected by a reader thread."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.lock = threading.Lock()
        self.targets: list[dict] = []
        self.proposals: list[dict] = []
        threading.Thread(target=self._read, args=(proc,), daemon=True).start()

    def _read(self, proc: subprocess.Popen) -> None:
        for line in proc.stdout:
            try:
                e = json.loads(line)
            except ValueError:
                continue
            with self.lock:
                if e["kind"] == "target":
                    self.targets.append(e)
                elif e["kind"] == "proposal":
                    self.proposals.append(e)

    def target_times(self, since: float) -> list[float]:
        with self.lock:
            return [e["t"] for e in self.targets if e["t"] > since]

    def steady(self, window_s: float = 1.5, need: int = 3) -> bool:
        now = time.time()
        return len(self.target_times(now - window_s)) >= need


def _stage_pid(supervisor: int, name: str) -> int | None:
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            argv = Path(f"/proc/{d}/cmdline").read_bytes().split(b"\0")
            status = Path(f"/proc/{d}/status").read_text()
        except OSError:
            continue
        ppid = int(next(ln.split()[1] for ln in status.splitlines() if ln.startswith("PPid:")))
        if ppid == supervisor and b"stage" in argv and b"run" in argv and name.encode() in argv:
            return int(d)
    return None


def _wait(cond, timeout_s: float) -> bool:  # noqa: ANN001
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.1)
    return False


# --- one scenario ---------------------------------------------------------------------------------

def _sources(ev: Events, since: float) -> list[tuple[float, float | None, bool]]:
    """(arrival, produced stamp of its proposal or None, matched by bearing) of each target after `since`."""
    with ev.lock:
        targets = [e for e in ev.targets if e["t"] > since]
        props = [p for p in ev.proposals if p["status"] == "ok" and p["ax"] is not None]
    out = []
    for e in targets:
        match = [p["produced"] for p in props if p["produced"] <= e["t"]
                 and abs(p["ax"] - e["ax"]) < 1e-5 and abs(p["ay"] - e["ay"]) < 1e-5]
        if match:
            out.append((e["t"], max(match), True))
        else:  # no proposal with this bearing: the newest produced before it stands in
            older = [p["produced"] for p in props if p["produced"] <= e["t"]]
            out.append((e["t"], max(older) if older else None, False))
    return out


def _fresh_after(ev: Events, t: float, n: int = 3) -> bool:
    """`n` targets from proposals produced after `t` have arrived."""
    return sum(1 for _, produced, _ in _sources(ev, t) if produced is not None and produced > t) >= n


def _analyse(ev: Events, t0: float, t_restore: float, judge_ttl: float = TTL_S) -> dict:
    rows = _sources(ev, t0)
    fresh = [t for t, produced, _ in rows if produced is not None and produced > t_restore]
    first_fresh = min(fresh) if fresh else float("inf")
    recover_s = first_fresh - t_restore if fresh else None
    # The last target before the recovered stream: frames already in the pipeline when an upstream
    # stage froze still make (fresh) targets for one pipeline latency.
    before = [t for t, _, _ in rows if t < first_fresh]
    stop_s = max(before) - t0 if before else 0.0
    during = [t for t, produced, _ in rows if produced is not None and t0 < produced and t <= t_restore]
    ages = [t - produced if produced is not None else float("inf") for t, produced, _ in rows]
    stale = sum(1 for a in ages if a > judge_ttl + 0.05)  # 50 ms for the gateway -> probe hop and scheduling
    worst = max(ages, default=0.0)
    return {"stop_s": round(stop_s, 2), "stale": stale,
            "recover_s": None if recover_s is None else round(recover_s, 2),
            "targets_during_fault": len(during), "unmatched": sum(1 for r in rows if not r[2]),
            "worst_target_age_s": None if worst == float("inf") else round(worst, 2)}


def run_matrix(args: argparse.Namespace) -> list[dict]:
    from nsl_runtime.provision import provision

    tmp = Path(tempfile.mkdtemp(prefix="nsl-faults-"))
    secrets = tmp / "secrets"
    provision(secrets, router_hosts=[GND_IP], port=PORT)
    edge_yaml, ground_yaml = _profiles(tmp, secrets)
    link = Link()
    link.up()
    procs: list[subprocess.Popen] = []
    py = sys.executable
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    results: list[dict] = []
    try:
        ground = subprocess.Popen(["ip", "netns", "exec", GND, py, "-m", "nsl_cli.main", "stack", "up", "--profile",
                                   str(ground_yaml), "--log-level", "warning"],
                                  stdout=(tmp / "ground.log").open("w"), stderr=subprocess.STDOUT, env=env)
        procs.append(ground)
        time.sleep(2)
        edge = subprocess.Popen(["ip", "netns", "exec", VEH, py, "-m", "nsl_cli.main", "stack", "up", "--profile",
                                 str(edge_yaml), "--log-level", "warning"],
                                stdout=(tmp / "edge.log").open("w"), stderr=subprocess.STDOUT, env=env)
        procs.append(edge)
        probe = subprocess.Popen(["ip", "netns", "exec", VEH, py, str(REPO / "tests" / "faults" / "probe.py"),
                                  "--port", str(AUTOPILOT_UDP), "--key", str(secrets / "vehicle" / "mavlink.key"),
                                  "--zenoh-config", str(secrets / "vehicle" / "gateway.json5"),
                                  "--connect", f"tls/{GND_IP}:{PORT}"],
                                 stdout=subprocess.PIPE, stderr=(tmp / "probe.log").open("w"), text=True, env=env)
        procs.append(probe)
        ev = Events(probe)
        print(f"# logs in {tmp}; waiting for a steady target stream", file=sys.stderr)
        if not _wait(ev.steady, args.warmup):
            raise SystemExit(f"no steady LANDING_TARGET stream after {args.warmup:.0f} s; see {tmp}/edge.log")
        scenarios = [(f"kill -9 {s}", "kill", s) for s in STAGES] + [(f"SIGSTOP {s}", "stop", s) for s in STAGES]
        scenarios += [("partition", "down", None), ("30 % loss", "loss", None), ("500 ms delay", "delay", None)]
        if args.only:
            scenarios = [s for s in scenarios if any(o in s[0] for o in args.only)]
        for label, kind, stage in scenarios:
            if not _wait(ev.steady, 120):
                results.append({"fault": label, "error": "no steady stream before the fault"})
                continue
            if kind in ("kill", "stop"):
                pid = _stage_pid(edge.pid, stage)  # looked up first: scanning /proc takes a while
                if pid is None:
                    results.append({"fault": label, "error": f"no {stage} process"})
                    continue
                t0 = time.time()
                os.kill(pid, signal.SIGKILL if kind == "kill" else signal.SIGSTOP)
                if kind == "stop":
                    time.sleep(args.hold)
                    os.kill(pid, signal.SIGCONT)
                t_restore = t0 if kind == "kill" else time.time()
            else:
                t0 = time.time()
                if kind == "down":
                    link.down = True
                elif kind == "loss":
                    link.loss = 0.3
                else:
                    link.delay_s = 0.5
                time.sleep(args.hold)
                link.down, link.loss, link.delay_s = False, 0.0, 0.0
                t_restore = time.time()
            _wait(lambda t_restore=t_restore: _fresh_after(ev, t_restore), 120)
            time.sleep(1.5)
            row = {"fault": label, "t0": t0, "t_restore": t_restore, **_analyse(ev, t0, t_restore, args.judge_ttl)}
            print(json.dumps(row), file=sys.stderr)
            results.append(row)
        with ev.lock:
            signed = all(e.get("signed") for e in ev.targets)
        results.append({"summary": True, "targets": len(ev.targets), "proposals": len(ev.proposals),
                        "all_targets_signed": signed, "link_forwarded": link.forwarded, "link_dropped": link.dropped})
        if args.events:
            with ev.lock:
                args.events.write_text(json.dumps({"targets": ev.targets, "proposals": ev.proposals}) + "\n")
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
        link.close()
    return results


def _table(results: list[dict]) -> str:
    lines = ["| fault | autopilot stops receiving targets after (s) | stale targets sent | recovered after (s) | targets during the fault |",
             "|---|---|---|---|---|"]
    for r in results:
        if r.get("summary"):
            continue
        if "error" in r:
            lines.append(f"| {r['fault']} | error: {r['error']} | | | |")
            continue
        stop = f"{r['stop_s']:.2f}"
        rec = "not within 120 s" if r["recover_s"] is None else f"{r['recover_s']:.2f}"
        lines.append(f"| {r['fault']} | {stop} | {r['stale']} | {rec} | {r['targets_during_fault']} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, default=None, help="write the rows here")
    ap.add_argument("--hold", type=float, default=8.0, help="how long a SIGSTOP or link fault lasts (s)")
    ap.add_argument("--warmup", type=float, default=240.0, help="wait this long for the first steady stream (s)")
    ap.add_argument("--only", action="append", help="run only faults whose label contains this (repeatable)")
    ap.add_argument("--events", type=Path, default=None, help="write every target and proposal seen here")
    ap.add_argument("--judge-ttl", type=float, default=TTL_S,
                    help=f"count a target stale above this proposal age (s; default the gateway's {TTL_S}); a "
                         "smaller value checks that the matrix does count stale targets")
    args = ap.parse_args()
    if os.geteuid() != 0:
        raise SystemExit("make faults needs root (network namespaces, TUN devices)")
    if not os.path.exists("/dev/net/tun"):
        raise SystemExit("make faults needs /dev/net/tun")
    results = run_matrix(args)
    print(_table(results))
    summary = next((r for r in results if r.get("summary")), {})
    print(f"\n{summary}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"ttl_s": TTL_S, "hold_s": args.hold, "rows": results}, indent=2) + "\n")
    bad = [r for r in results if not r.get("summary") and (r.get("error") or r["stale"] or r["recover_s"] is None)]
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
