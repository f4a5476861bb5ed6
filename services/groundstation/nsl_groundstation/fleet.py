"""The fleet overview (docs/DESIGN.md#ground-station): one row per vehicle, and how fast decisions reach the screen.

Fed by the ground station's worker with every message it has decoded and shown (`on_message`),
every liveliness change (`on_alive`) and, from its loop, the inbox's length (`sample_backlog`).
Per vehicle it keeps the health of each stage (liveliness, last `Health`), the latest decision
(proposal status, region, score) and when it was shown; over the fleet, the proposal-to-display
latency (the proposal's `produced_ns` to the moment the worker finished showing it, wall clock
of the ground; the vehicles' clocks must agree, as NTP / PTP or one machine give) and the
backlog over time.

Two renderings for the views to place: `table()` (a rich Table for the terminal view) and
`entries()` (a Rerun `TextDocument` at `FLEET_ENTITY`, markdown). Memory is bounded: at most
`max_vehicles` rows, `max_samples` latencies and backlog samples (the newest kept).
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import rerun as rr
from nsl_schemas.keys import STAGES
from nsl_schemas.messages import GatewayStatus, Health, Message, Proposal
from rich.table import Table

from .explain import region_label

__all__ = ["FLEET_ENTITY", "StageState", "VehicleRow", "FleetOverview"]

FLEET_ENTITY: Final[str] = "fleet/overview"


@dataclass
class StageState:
    alive: bool | None = None  # None: no liveliness seen either way
    health: Health | None = None
    errors_before: int = 0  # the previous report's error count: rising errors mark the stage

    def state(self) -> str:
        """"down", "errors" (rising since the previous report), "ok", or "?" (nothing known)."""
        if self.alive is False:
            return "down"
        if self.health is not None and self.health.errors > self.errors_before:
            return "errors"
        return "ok" if self.alive or self.health is not None else "?"


@dataclass
class VehicleRow:
    vehicle: str
    stages: dict[str, StageState] = field(default_factory=dict)
    decision: Proposal | None = None
    decided_mono: float | None = None  # when the latest decision was shown (time.monotonic)
    proposals: int = 0
    gateway: str = ""  # the gateway's state, "forwarding" / "holding" / ...
    last_seen_mono: float = field(default_factory=time.monotonic)

    def decision_text(self) -> str:
        p = self.decision
        if p is None:
            return "-"
        if p.status == "ok" and p.region_id is not None:
            return f"LAND {region_label(p.region_id)} score {p.score:.2f}"
        return "NO SAFE SITE"

    def health_text(self) -> str:
        """`camera ok, segmenter down, ...` in pipeline order, stages known from either source."""
        order = {s: i for i, s in enumerate(STAGES)}
        names = sorted(self.stages, key=lambda s: (order.get(s, 99), s))
        return ", ".join(f"{s} {self.stages[s].state()}" for s in names) or "-"

    def worst(self) -> str:
        states = {st.state() for st in self.stages.values()}
        for s in ("down", "errors", "?", "ok"):
            if s in states:
                return s
        return "?"


class FleetOverview:
    """Worker-thread only (no locking): the ground station calls every hook from its one worker."""

    def __init__(self, *, max_vehicles: int = 64, max_samples: int = 200_000, backlog_period_s: float = 0.5) -> None:
        self.max_vehicles = max_vehicles
        self.rows: dict[str, VehicleRow] = {}
        self.latency_ms: collections.deque[float] = collections.deque(maxlen=max_samples)
        self.latencies = 0  # all proposals measured, also those past `max_samples`
        # (seconds since the first sample, queued items) every `backlog_period_s`
        self.backlog: collections.deque[tuple[float, int]] = collections.deque(maxlen=max_samples)
        self.backlog_period_s = backlog_period_s
        self.backlog_peak = 0
        self.refused = 0  # messages of vehicles past `max_vehicles`
        self._t0: float | None = None
        self._next_backlog = 0.0

    def _row(self, vehicle: str) -> VehicleRow | None:
        row = self.rows.get(vehicle)
        if row is None:
            if len(self.rows) >= self.max_vehicles:
                self.refused += 1
                return None
            row = self.rows[vehicle] = VehicleRow(vehicle)
        row.last_seen_mono = time.monotonic()
        return row

    # -- hooks ------------------------------------------------------------------------------------

    def on_message(self, msg: Message, shown_ns: int | None = None) -> None:
        """A message the ground station has shown; `shown_ns` (default now, wall clock) ends its latency."""
        row = self._row(msg.vehicle)
        if row is None:
            return
        if isinstance(msg, Proposal):
            if msg.frame_id < 0:  # the ranker's "stage lost" notice: a decision, but not of a frame
                row.decision, row.decided_mono = msg, time.monotonic()
                return
            shown = time.time_ns() if shown_ns is None else shown_ns
            self.latency_ms.append((shown - msg.produced_ns) / 1e6)
            self.latencies += 1
            row.decision, row.decided_mono = msg, time.monotonic()
            row.proposals += 1
        elif isinstance(msg, Health):
            st = row.stages.setdefault(msg.stage, StageState())
            st.errors_before = st.health.errors if st.health is not None else msg.errors
            st.health = msg
        elif isinstance(msg, GatewayStatus):
            row.gateway = msg.state

    def on_alive(self, vehicle: str, stage: str, alive: bool) -> None:
        row = self._row(vehicle)
        if row is not None:
            row.stages.setdefault(stage, StageState()).alive = alive

    def sample_backlog(self, queued: int, now: float | None = None) -> None:
        """Records the inbox's length, at most once per `backlog_period_s` (call it as often as you like)."""
        now = time.monotonic() if now is None else now
        self.backlog_peak = max(self.backlog_peak, queued)
        if now < self._next_backlog:
            return
        if self._t0 is None:
            self._t0 = now
        self._next_backlog = now + self.backlog_period_s
        self.backlog.append((round(now - self._t0, 3), int(queued)))

    # -- views ------------------------------------------------------------------------------------

    def table(self) -> Table:
        t = Table(title=f"fleet: {len(self.rows)} vehicle(s)", show_lines=False)
        for col in ("vehicle", "health", "stages", "gateway", "latest decision", "age s", "proposals"):
            t.add_column(col, justify="right" if col in ("age s", "proposals") else "left",
                         no_wrap=col != "stages", overflow="fold")
        now = time.monotonic()
        style = {"ok": "green", "errors": "yellow", "down": "bold red", "?": "dim"}
        for v in sorted(self.rows):
            r = self.rows[v]
            worst = r.worst()
            age = f"{now - r.decided_mono:.1f}" if r.decided_mono is not None else "-"
            t.add_row(v, f"[{style[worst]}]{worst}[/]", r.health_text(), r.gateway or "-", r.decision_text(), age,
                      str(r.proposals))
        return t

    def markdown(self) -> str:
        now = time.monotonic()
        lat = self.latency_summary()
        head = (f"**fleet: {len(self.rows)} vehicle(s)**, proposal-to-display p50 {lat['p50_ms']} ms, "
                f"p95 {lat['p95_ms']} ms over {lat['n']}; backlog now {self.backlog[-1][1] if self.backlog else 0}, "
                f"peak {self.backlog_peak}")
        lines = [head, "", "| vehicle | health | stages | gateway | latest decision | age s | proposals |",
                 "|---|---|---|---|---|---|---|"]
        for v in sorted(self.rows):
            r = self.rows[v]
            age = f"{now - r.decided_mono:.1f}" if r.decided_mono is not None else "-"
            lines.append(f"| {v} | {r.worst()} | {r.health_text()} | {r.gateway or '-'} | {r.decision_text()} | "
                         f"{age} | {r.proposals} |")
        return "\n".join(lines)

    def entries(self) -> list[tuple[str, rr.AsComponents]]:
        """What to log to Rerun: the overview as one markdown document at `FLEET_ENTITY`."""
        return [(FLEET_ENTITY, rr.TextDocument(self.markdown(), media_type=rr.MediaType.MARKDOWN))]

    # -- numbers ----------------------------------------------------------------------------------

    def latency_summary(self) -> dict[str, Any]:
        """Proposal-to-display latency in ms over the kept samples: n, p50, p95, max (None when none)."""
        if not self.latency_ms:
            return {"n": 0, "p50_ms": None, "p95_ms": None, "max_ms": None}
        a = np.fromiter(self.latency_ms, np.float64, len(self.latency_ms))
        return {"n": self.latencies, "p50_ms": round(float(np.percentile(a, 50)), 2),
                "p95_ms": round(float(np.percentile(a, 95)), 2), "max_ms": round(float(a.max()), 2)}

    def summary(self) -> dict[str, Any]:
        """JSON-ready: vehicles with their proposal counts and health, latency, backlog (samples, peak, p95)."""
        queued = [q for _, q in self.backlog]
        return {
            "vehicles": {v: {"proposals": r.proposals, "health": r.worst(), "stages": r.health_text(),
                             "decision": r.decision_text()} for v, r in sorted(self.rows.items())},
            "latency": self.latency_summary(),
            "backlog": {"samples": len(queued), "peak": self.backlog_peak,
                        "p95": int(np.percentile(queued, 95)) if queued else 0,
                        "last": queued[-1] if queued else 0, "series": list(self.backlog)},
            "refused": self.refused,
        }
