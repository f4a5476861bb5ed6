"""Starts a profile's stages as separate processes and keeps them running.

A child that exits non-zero is restarted with exponential back-off (reset after it has stayed up
a while); a child that exits 0 has finished its work (a camera at the end of its source) and is
left alone. SIGINT / SIGTERM stop every child: SIGTERM first, SIGKILL after a grace period.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

__all__ = ["ChildSpec", "Supervisor"]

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


class Supervisor:
    """Runs children until stopped, until every child is done, or until an `ends_run` child exits 0."""

    def __init__(
        self,
        specs: Sequence[ChildSpec],
        *,
        max_backoff_s: float = 10.0,
        stable_after_s: float = 20.0,
        grace_s: float = 5.0,
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        self.children = [_Child(s) for s in specs]
        self.max_backoff_s, self.stable_after_s, self.grace_s = max_backoff_s, stable_after_s, grace_s
        self.stop = threading.Event()
        self._say = on_event or (lambda text: log.info("%s", text))

    def _spawn(self, child: _Child) -> None:
        env = {**os.environ, **child.spec.env}
        child.proc = subprocess.Popen(child.spec.argv, env=env, start_new_session=True)
        child.started = time.monotonic()
        self._say(f"started {child.spec.name} (pid {child.proc.pid}): {' '.join(child.spec.argv[-6:])}")

    def pid(self, name: str) -> int | None:
        for c in self.children:
            if c.spec.name == name and c.proc is not None and c.proc.poll() is None:
                return c.proc.pid
        return None

    def run(self, poll_s: float = 0.1) -> int:
        """Returns 0 after a clean stop or when the work is done, 1 if a child could not be kept up."""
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
                        self._say(f"{child.spec.name} finished (exit {code})")
                        if code == 0 and child.spec.ends_run:
                            return 0
                        continue
                    child.proc = None
                    child.next_start = now + child.backoff
                    self._say(f"{child.spec.name} exited with {code}; restarting in {child.backoff:.1f} s")
                    child.backoff = min(child.backoff * 2, self.max_backoff_s)
                if all(c.done for c in self.children):
                    return 0
                self.stop.wait(poll_s)
            return 0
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
        if live:
            self._say("all stages stopped")


class _quiet:
    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type, exc, tb) -> bool:
        return exc_type is ProcessLookupError
