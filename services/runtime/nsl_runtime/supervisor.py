"""Starts a profile's stages as separate processes and keeps them running.

A child that exits non-zero is restarted with exponential back-off (reset after it has stayed up
a while); a child that exits 0 has finished its work (a camera at the end of its source) and is
left alone. SIGINT / SIGTERM stop every child: SIGTERM first, SIGKILL after a grace period.

Two exits are not retried. A child that exits with CONFIG_ERROR (2, what every `nsl` command
returns for a user or configuration error: a bad rule file, a port in use, a missing certificate)
stops the whole run with its one-line message, since a restart would fail the same way. A child that
crashes more than `max_restarts` times within `window_s` seconds is given up on: its state becomes
CRITICAL (`health()`, and a CRITICAL event), the other children keep running and the run ends 1.

A child that exits with UNAVAILABLE (75, sysexits' EX_TEMPFAIL: something it needs is not there
yet, a camera or serial device, the router of another machine) is waiting, not crashing: its
one-line message is reported once (again only when it changes), it is retried with the same
back-off and never given up on, and the others keep running; so a drone booted before its camera
is plugged in, or a ground station started before the vehicle, comes up by itself. A retry's
stderr is held back until it has stayed up `stable_after_s`, then shown with an "is up" line.

A child with `ready_ports` (a router) counts as started once something listens on each of those
TCP ports; the children after it are started only then (at most `ready_timeout_s` later), so they
connect instead of failing into their first restart.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["ChildSpec", "Supervisor", "CONFIG_ERROR", "UNAVAILABLE", "tcp_listening"]

# The exit status of a configuration error (the CLI's user-error code); never restarted.
CONFIG_ERROR = 2
# The exit status of "a device or peer it needs is not there yet" (EX_TEMPFAIL): retried quietly.
UNAVAILABLE = 75

log = logging.getLogger("nsl.supervisor")


@dataclass
class ChildSpec:
    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    restart: bool = True
    # A child that exits 0 ends the whole run (e.g. the ground station after its frame budget).
    ends_run: bool = False
    # TCP ports this child listens on once it is up (a router); later children wait for them.
    ready_ports: tuple[int, ...] = ()


@dataclass
class _Child:
    spec: ChildSpec
    proc: subprocess.Popen | None = None
    started: float = 0.0
    restarts: int = 0
    backoff: float = 0.5
    next_start: float = 0.0
    done: bool = False
    state: str = "starting"  # starting, up, restarting, finished, config error, CRITICAL, stopped
    crashes: deque = field(default_factory=deque)  # monotonic times of recent crashes
    last_line: str = ""  # the child's last stderr line: what a config error says
    relay: threading.Thread | None = None
    waiting_for: str = ""  # while UNAVAILABLE: the message last reported (said once, not per retry)
    tries: int = 0  # starts since it began waiting
    held: deque = field(default_factory=lambda: deque(maxlen=200))  # stderr of retries, shown once it is up


class Supervisor:
    """Runs children until stopped, until every child is done, or until an `ends_run` child exits 0."""

    def __init__(
        self,
        specs: Sequence[ChildSpec],
        *,
        max_backoff_s: float = 10.0,
        stable_after_s: float = 20.0,
        grace_s: float = 5.0,
        max_restarts: int = 5,
        window_s: float = 60.0,
        ready_timeout_s: float = 15.0,
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        self.children = [_Child(s) for s in specs]
        self.max_backoff_s, self.stable_after_s, self.grace_s = max_backoff_s, stable_after_s, grace_s
        self.max_restarts, self.window_s, self.ready_timeout_s = max_restarts, window_s, ready_timeout_s
        self.failed = False
        self.stop = threading.Event()
        self._say = on_event or (lambda text: log.info("%s", text))

    def _spawn(self, child: _Child) -> None:
        env = {**os.environ, **child.spec.env}
        child.proc = subprocess.Popen(child.spec.argv, env=env, start_new_session=True, stderr=subprocess.PIPE)
        child.started = time.monotonic()
        child.state = "up"
        child.relay = threading.Thread(target=_relay_stderr, args=(child, child.proc), daemon=True)
        child.relay.start()
        if child.waiting_for:
            child.tries += 1  # a retry while waiting: said once it stays up, not on every try
        else:
            self._say(f"started {child.spec.name} (pid {child.proc.pid}): {' '.join(child.spec.argv[-6:])}")

    def _await_ready(self, child: _Child) -> None:
        """Blocks until `child` listens on its `ready_ports`, exits, the run stops or the timeout passes."""
        ports = child.spec.ready_ports
        if not ports:
            return
        deadline = time.monotonic() + self.ready_timeout_s
        while not all(tcp_listening(p) for p in ports):
            if child.proc is None or child.proc.poll() is not None or self.stop.is_set():
                return  # the main loop reports the exit
            if time.monotonic() > deadline:
                self._say(f"{child.spec.name} is not listening on port {', '.join(map(str, ports))} after "
                          f"{self.ready_timeout_s:.0f} s; starting the rest anyway")
                return
            self.stop.wait(0.05)

    def pid(self, name: str) -> int | None:
        for c in self.children:
            if c.spec.name == name and c.proc is not None and c.proc.poll() is None:
                return c.proc.pid
        return None

    def health(self) -> dict[str, str]:
        """Each child's state: up, restarting, waiting (UNAVAILABLE), finished, config error, CRITICAL
        (given up) or stopped."""
        return {c.spec.name: c.state for c in self.children}

    def run(self, poll_s: float = 0.1) -> int:
        """Returns 0 after a clean stop or when the work is done, CONFIG_ERROR if a child reported a
        configuration error, 1 if a child was given up on."""
        try:
            for child in self.children:
                if self.stop.is_set():
                    break
                self._spawn(child)
                self._await_ready(child)
            while not self.stop.is_set():
                now = time.monotonic()
                for child in self.children:
                    if child.done:
                        continue
                    if child.proc is None:
                        if now >= child.next_start:
                            child.restarts += 1
                            self._spawn(child)
                        continue
                    code = child.proc.poll()
                    if code is None:
                        if now - child.started > self.stable_after_s:
                            child.backoff = 0.5
                        if child.waiting_for and now - child.started > self.stable_after_s:
                            self._say(f"{child.spec.name} is up (pid {child.proc.pid}) after {child.tries + 1} "
                                      f"tries; it was waiting: {child.waiting_for}")
                            child.waiting_for, child.tries = "", 0
                            _write_stderr(b"".join(child.held))  # what this run said while on probation
                            child.held.clear()
                        continue
                    if code == 0 or not child.spec.restart:
                        child.done = True
                        child.state = "finished"
                        self._say(f"{child.spec.name} finished (exit {code})")
                        if code == 0 and child.spec.ends_run:
                            return 0
                        continue
                    if code == CONFIG_ERROR:
                        child.done, child.state = True, "config error"
                        if child.relay is not None:
                            child.relay.join(1.0)  # the message is the last line of its stderr
                        self._say(f"{child.spec.name}: configuration error, not restarted; stopping: "
                                  f"{child.last_line or f'exit {code}'}")
                        return CONFIG_ERROR
                    if code == UNAVAILABLE:
                        if child.relay is not None:
                            child.relay.join(1.0)
                        said = child.last_line or f"exit {code}"
                        child.held.clear()  # the retry's own noise (OpenCV's warnings...): not shown
                        child.proc, child.state, child.next_start = None, "waiting", now + child.backoff
                        if said != child.waiting_for:
                            self._say(f"{child.spec.name}: unavailable, retrying with back-off up to "
                                      f"{self.max_backoff_s:g} s (said once): {said}")
                            child.waiting_for = said
                        child.backoff = min(child.backoff * 2, self.max_backoff_s)
                        continue
                    if child.waiting_for:  # it got past what it waited for and then crashed: show why
                        if child.relay is not None:
                            child.relay.join(1.0)
                        child.waiting_for, child.tries = "", 0
                        _write_stderr(b"".join(child.held))
                        child.held.clear()
                    child.crashes.append(now)
                    while child.crashes and now - child.crashes[0] > self.window_s:
                        child.crashes.popleft()
                    if len(child.crashes) > self.max_restarts:
                        child.done, child.state, child.proc = True, "CRITICAL", None
                        self.failed = True
                        text = (f"CRITICAL {child.spec.name}: {len(child.crashes)} crashes in {self.window_s:.0f} s "
                                f"(last exit {code}); given up, not restarted")
                        log.critical("%s", text)
                        self._say(text)
                        continue
                    child.proc = None
                    child.state = "restarting"
                    child.next_start = now + child.backoff
                    self._say(f"{child.spec.name} exited with {code}; restarting in {child.backoff:.1f} s")
                    child.backoff = min(child.backoff * 2, self.max_backoff_s)
                if all(c.done for c in self.children):
                    return 1 if self.failed else 0
                self.stop.wait(poll_s)
            return 1 if self.failed else 0
        finally:
            self.shutdown()

    def shutdown(self) -> None:
        live = [c for c in self.children if c.proc is not None and c.proc.poll() is None]
        for c in live:
            with _quiet():
                os.killpg(c.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + self.grace_s
        for c in live:
            try:
                c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with _quiet():
                    os.killpg(c.proc.pid, signal.SIGKILL)
                c.proc.wait()
                self._say(f"{c.spec.name} did not stop in {self.grace_s:.0f} s; killed")
        for c in self.children:
            if c.state in ("up", "restarting", "starting", "waiting"):
                c.state = "stopped"
        if live:
            self._say("all stages stopped")


def tcp_listening(port: int) -> bool:
    """Whether a socket on this host listens on TCP `port` (any address). Reads /proc/net/tcp{,6}
    (no connection, so a TLS listener logs no aborted handshake); elsewhere tries 127.0.0.1."""
    tables = [Path("/proc/net/tcp"), Path("/proc/net/tcp6")]
    if tables[0].exists():
        want = f":{port:04X}"
        for table in tables:
            with contextlib.suppress(OSError):
                for line in table.read_text().splitlines()[1:]:
                    cols = line.split()
                    if len(cols) > 3 and cols[3] == "0A" and cols[1].endswith(want):  # 0A: LISTEN
                        return True
        return False
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _relay_stderr(child: _Child, proc: subprocess.Popen) -> None:
    """Copies a child's stderr to ours line by line, keeping the last non-empty line. A retry of a
    waiting child is held back until it has stayed up, so a missing device is not a stream of
    the same warnings every few seconds."""
    for raw in proc.stderr:
        if child.waiting_for:
            child.held.append(raw)
        else:
            _write_stderr(raw)
        line = raw.decode("utf-8", "replace").strip()
        if line:
            child.last_line = line


def _write_stderr(data: bytes) -> None:
    out = getattr(sys.stderr, "buffer", None)
    if out is not None and data:
        with contextlib.suppress(OSError, ValueError):
            out.write(data)
            out.flush()


class _quiet:
    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type, exc, tb) -> bool:
        return exc_type is ProcessLookupError
