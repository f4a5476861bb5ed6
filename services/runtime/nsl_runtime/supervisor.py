"""Starts a profile's stages as separate processes and keeps them running.

A child that exits non-zero is restarted with exponential back-off (reset after it has stayed up
a while); a child that exits 0 has finished its work (a camera at the end of its source) and is
left alone. SIGINT / SIGTERM stop every child: SIGTERM first, SIGKILL after a grace period.

Two exits are not retried. A child that exits with CONFIG_ERROR (2, what every `nsl` command
returns for a user or configuration error: a bad rule file, a port in use, a missing device) stops
the whole run with its one-line message, since a restart would fail the same way. A child that
crashes more than `max_restarts` times within `window_s` seconds is given up on: its state becomes
CRITICAL (`health()`, and a CRITICAL event), the other children keep running and the run ends 1.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

__all__ = ["ChildSpec", "Supervisor", "CONFIG_ERROR"]

# The exit status of a configuration error (the CLI's user-error code); never restarted.
CONFIG_ERROR = 2

log = logging.getLogger("nsl.supervisor")


@dataclass
class ChildSpec:
    name: str
    argv: list[str]
    env: dict[str, str] = field(default_factory=dict)
    restart: bool = True
    # A child that exits 0 ends the whole run (e.g. the ground station after its frame budget).
    ends_run: bool = False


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
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        self.children = [_Child(s) for s in specs]
        self.max_backoff_s, self.stable_after_s, self.grace_s = max_backoff_s, stable_after_s, grace_s
        self.max_restarts, self.window_s = max_restarts, window_s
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
        self._say(f"started {child.spec.name} (pid {child.proc.pid}): {' '.join(child.spec.argv[-6:])}")

    def pid(self, name: str) -> int | None:
        for c in self.children:
            if c.spec.name == name and c.proc is not None and c.proc.poll() is None:
                return c.proc.pid
        return None

    def health(self) -> dict[str, str]:
        """Each child's state: up, restarting, finished, config error, CRITICAL (given up) or stopped."""
        return {c.spec.name: c.state for c in self.children}

    def run(self, poll_s: float = 0.1) -> int:
        """Returns 0 after a clean stop or when the work is done, CONFIG_ERROR if a child reported a
        configuration error, 1 if a child was given up on."""
        for child in self.children:
            self._spawn(child)
        try:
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
            if c.state in ("up", "restarting", "starting"):
                c.state = "stopped"
        if live:
            self._say("all stages stopped")


def _relay_stderr(child: _Child, proc: subprocess.Popen) -> None:
    """Copies a child's stderr to ours line by line, keeping the last non-empty line."""
    out = getattr(sys.stderr, "buffer", None)
    for raw in proc.stderr:
        if out is not None:
            with contextlib.suppress(OSError, ValueError):
                out.write(raw)
                out.flush()
        line = raw.decode("utf-8", "replace").strip()
        if line:
            child.last_line = line


class _quiet:
    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type, exc, tb) -> bool:
        return exc_type is ProcessLookupError
