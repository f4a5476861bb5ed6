"""Per-stage counters and latency percentiles, served on `nsl/{v}/{stage}/health`."""

from __future__ import annotations

import collections
import threading
import time

import numpy as np
from nsl_schemas import Health

__all__ = ["HealthCounters", "MAX_ERROR_KINDS", "LOG_PERIOD_S"]

MAX_ERROR_KINDS = 32  # distinct kinds counted; later ones count as "other" (kinds come from input)
LOG_PERIOD_S = 10.0  # per kind: the first error is logged, then at most one line per period
_MAX_ERROR_TEXT = 1000  # characters of `last_error` (the Health message bounds its strings)


class HealthCounters:
    """received / processed / dropped / late / errors (in all and by kind) and a window of recent latencies (ms).

    `on_error` also rate-limits logging per kind, so one bad message a millisecond costs a log line
    every `log_period_s`, not a line each.
    """

    def __init__(self, stage: str, vehicle: str, window: int = 200, log_period_s: float = LOG_PERIOD_S) -> None:
        self.stage, self.vehicle = stage, vehicle
        self.received = self.processed = self.dropped = self.errors = self.late = 0
        self.last_error = ""
        self.error_kinds: collections.Counter[str] = collections.Counter()
        self.log_period_s = log_period_s
        self._unlogged: dict[str, tuple[float, int]] = {}  # kind -> (monotonic time of its last line, errors since)
        self._latencies: collections.deque[float] = collections.deque(maxlen=window)
        self._lock = threading.Lock()
        self._started = time.monotonic()

    def on_received(self) -> None:
        with self._lock:
            self.received += 1

    def on_dropped(self, n: int = 1) -> None:
        with self._lock:
            self.dropped += n

    def on_late(self) -> None:
        """An input older than the last one taken (nsl_runtime.replica.FrameOrder), dropped."""
        with self._lock:
            self.late += 1

    def on_error(self, what: str, kind: str = "error") -> int | None:
        """Counts one error of `kind` (e.g. ``decode``, ``process:ValueError``).

        Returns None when the caller should not log it, else how many errors of this kind went
        unlogged since its last line (0 for the first of a kind).
        """
        now = time.monotonic()
        with self._lock:
            self.errors += 1
            self.last_error = what[:_MAX_ERROR_TEXT]
            if kind not in self.error_kinds and len(self.error_kinds) >= MAX_ERROR_KINDS:
                kind = "other"
            self.error_kinds[kind] += 1
            last = self._unlogged.get(kind)
            if last is None or now - last[0] >= self.log_period_s:
                self._unlogged[kind] = (now, 0)
                return 0 if last is None else last[1]
            self._unlogged[kind] = (last[0], last[1] + 1)
            return None

    def on_processed(self, latency_ms: float) -> None:
        with self._lock:
            self.processed += 1
            self._latencies.append(latency_ms)

    def snapshot(self) -> Health:
        with self._lock:
            lat = np.asarray(self._latencies, dtype=np.float64)
            return Health(
                vehicle=self.vehicle,
                stage=self.stage,
                received=self.received,
                processed=self.processed,
                dropped=self.dropped,
                errors=self.errors,
                late=self.late,
                latency_ms_p50=float(np.percentile(lat, 50)) if lat.size else None,
                latency_ms_p95=float(np.percentile(lat, 95)) if lat.size else None,
                uptime_s=time.monotonic() - self._started,
                last_error=self.last_error,
                error_kinds=dict(self.error_kinds),
            )
