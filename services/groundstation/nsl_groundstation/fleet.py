"""The fleet overview (docs/DESIGN.md#ground-station): one row per vehicle, and how fast decisions reach the screen.

Fed by the ground station's worker with every message it has decoded and shown (`on_message`),
every liveliness change (`on_alive`) and, from its loop, the inbox's length (`sample_backlog`).
Per vehicle it keeps the health of each stage (liveliness, last `Health`), the latest decision
(proposal status, region, score) and when it was shown; over the fleet, the proposal-to-display
latency (the proposal's `produced_ns` to the moment the worker finished showing it, wall clock
of the ground; the vehicles' clocks must agree, as NTP / PTP or one machine give) and the
backlog over time.

Every row has a `status`, the worst thing known about the vehicle: `down` (a stage's liveliness
token is gone), `quiet` (no proposal, or nothing at all, for `quiet_after_s`), `errors` (a stage's
error count rose), `no site` / `holding` (the ranker found no safe site, or the gateway forwards
nothing), `?` (nothing known) or `ok`. The rows are sorted by it, worst first, so a problem is at
the top of every rendering: `table()` (a rich Table), `lines()` (fixed-width text rows for the
terminal view's screen) and `entries()` (a Rerun `TextDocument` at `FLEET_ENTITY`, markdown).
Memory is bounded: at most `max_vehicles` rows, `max_samples` latencies and backlog samples (the
newest kept).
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
from rich.text import Text

from .explain import region_label

__all__ = ["FLEET_ENTITY", "QUIET_AFTER_S", "STATUS_ORDER", "StageState", "VehicleRow", "FleetOverview"]

FLEET_ENTITY: Final[str] = "fleet/overview"
# A vehicle that proposed and then sent no proposal (or nothing at all) for this long is flagged
# quiet: the ranker proposes for every frame, a mission on hold included.
QUIET_AFTER_S: Final[float] = 5.0
# Row status, worst first: the sort order of every rendering.
STATUS_ORDER: Final[tuple[str, ...]] = ("down", "quiet", "errors", "no site", "holding", "?", "ok")
STATUS_STYLE: Final[dict[str, str]] = {"down": "bold red", "quiet": "bold red", "errors": "yellow", "no site": "yellow",
                                       "holding": "yellow", "?": "dim", "ok": "green"}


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
    forwarding: bool | None = None  # the gateway's own flag (None: no status seen)
    last_seen_mono: float = field(default_factory=time.monotonic)

    def decision_text(self) -> str:
        p = self.decision
        if p is None:
            return "-"
        if p.status == "ok" and p.region_id is not None:
            return f"LAND {region_label(p.region_id)} score {p.score:.2f}"
        if p.status in ("hold", "aborted"):
            return p.status.upper()
        return "NO SAFE SITE"

    def _ordered(self) -> list[str]:
        order = {s: i for i, s in enumerate(STAGES)}
        return sorted(self.stages, key=lambda s: (order.get(s, 99), s))

    def health_text(self) -> str:
        """`camera ok, segmenter down, ...` in pipeline order, stages known from either source."""
        return ", ".join(f"{s} {self.stages[s].state()}" for s in self._ordered()) or "-"

    def stages_text(self) -> str:
        """Compact: `6/6 alive`, `5/6 alive, lost pssg`, `6/6 alive, errors segmenter` (pipeline order)."""
        if not self.stages:
            return "-"
        names = self._ordered()
        lost = [s for s in names if self.stages[s].alive is False]
        errors = [s for s in names if self.stages[s].state() == "errors"]
        text = f"{len(names) - len(lost)}/{len(names)} alive"
        if lost:
            text += ", lost " + " ".join(lost)
        if errors:
            text += ", errors " + " ".join(errors)
        return text

    def worst(self) -> str:
        """The worst stage state: down, errors, ? or ok."""
        states = {st.state() for st in self.stages.values()}
        for s in ("down", "errors", "?", "ok"):
            if s in states:
                return s
        return "?"

    def age_s(self, now: float | None = None) -> float | None:
        """Seconds since the latest decision was shown (None: none yet)."""
        if self.decided_mono is None:
            return None
        return max(0.0, (time.monotonic() if now is None else now) - self.decided_mono)

    def quiet(self, now: float | None = None, after_s: float = QUIET_AFTER_S) -> bool:
        """Gone quiet: it proposed, and no proposal came for `after_s`; or nothing at all came for `after_s`."""
        now = time.monotonic() if now is None else now
        return (self.decided_mono is not None and now - self.decided_mono > after_s) or now - self.last_seen_mono > after_s

    def status(self, now: float | None = None, after_s: float = QUIET_AFTER_S) -> str:
        """The worst thing known about the vehicle, one of `STATUS_ORDER`."""
        worst = self.worst()
        if worst == "down":
            return "down"
        if self.quiet(now, after_s):
            return "quiet"
        if worst == "errors":
            return worst
        if self.decision is not None and self.decision.status == "no_safe_site":
            return "no site"
        if self.forwarding is False:
            return "holding"
        if worst == "ok" or self.decision is not None:
            return "ok"
        return "?"


class FleetOverview:
    """Worker-thread only (no locking): the ground station calls every hook from its one worker."""

    def __init__(self, *, max_vehicles: int = 64, max_samples: int = 200_000, backlog_period_s: float = 0.5,
                 quiet_after_s: float = QUIET_AFTER_S) -> None:
        self.max_vehicles = max_vehicles
        self.quiet_after_s = quiet_after_s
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
            row.gateway, row.forwarding = msg.state, msg.forwarding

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

    def order(self, now: float | None = None) -> list[VehicleRow]:
        """The rows, worst status first (then by vehicle id)."""
        now = time.monotonic() if now is None else now
        rank = {s: i for i, s in enumerate(STATUS_ORDER)}
        return sorted(self.rows.values(), key=lambda r: (rank[r.status(now, self.quiet_after_s)], r.vehicle))

    def _cells(self, r: VehicleRow, now: float) -> tuple[str, str, str, str, str, str]:
        """(status, stages, gateway, decision, age s, proposals) of one row, as text."""
        age = r.age_s(now)
        return (r.status(now, self.quiet_after_s), r.stages_text(), r.gateway or "-", r.decision_text(),
                f"{age:.1f}" if age is not None else "-", str(r.proposals))

    def problems(self, now: float | None = None) -> int:
        """Vehicles whose status is not ok."""
        now = time.monotonic() if now is None else now
        return sum(r.status(now, self.quiet_after_s) != "ok" for r in self.rows.values())

    def title(self, now: float | None = None) -> str:
        n = self.problems(now)
        return f"fleet: {len(self.rows)} vehicle(s), " + (f"{n} need attention" if n else "all ok")

    def table(self, now: float | None = None) -> Table:
        """A rich Table, one row per vehicle, worst first."""
        now = time.monotonic() if now is None else now
        t = Table(title=self.title(now), show_lines=False)
        for col in ("vehicle", "status", "stages", "gateway", "latest decision", "age s", "proposals"):
            t.add_column(col, justify="right" if col in ("age s", "proposals") else "left",
                         no_wrap=col != "stages", overflow="fold")
        for r in self.order(now):
            status, *rest = self._cells(r, now)
            t.add_row(r.vehicle, f"[{STATUS_STYLE[status]}]{status}[/]", *rest)
        return t

    def lines(self, width: int = 100, now: float | None = None, limit: int | None = None) -> list[Text]:
        """The overview as one-line rows of aligned columns (a header, then the vehicles worst first; at
        most `limit` vehicle rows, the rest counted on a last line), none wider than `width`: the
        stages come last and take what is left of the width."""
        now = time.monotonic() if now is None else now
        rows = self.order(now)
        shown = rows if limit is None else rows[:limit]
        idw = max([7] + [len(r.vehicle) for r in shown])
        cols = (("vehicle", idw), ("status", 7), ("age s", 5), ("latest decision", 22), ("gateway", 11))

        def row(cells: tuple[str, ...], stages: str) -> str:
            return " ".join(c.ljust(w) for c, (_, w) in zip(cells, cols, strict=True)) + " " + stages

        out = [Text(self.title(now), style="bold"), Text(row(tuple(name for name, _ in cols), "stages"), style="dim")]
        for r in shown:
            status, stages, gateway, decision, age, _ = self._cells(r, now)
            line = Text(row((r.vehicle, status, age.rjust(5), decision[:22], gateway[:11]), stages))
            line.stylize(STATUS_STYLE[status], idw + 1, idw + 1 + len(status))
            if r.worst() == "down":
                line.stylize("bold red", len(line) - len(stages), len(line))
            line.truncate(width, overflow="ellipsis")
            out.append(line)
        if len(shown) < len(rows):
            out.append(Text(f"... {len(rows) - len(shown)} more vehicle(s), all of them no worse", style="dim"))
        return out

    def markdown(self, now: float | None = None) -> str:
        now = time.monotonic() if now is None else now
        lat = self.latency_summary()
        head = (f"**{self.title(now)}**, proposal-to-display p50 {lat['p50_ms']} ms, "
                f"p95 {lat['p95_ms']} ms over {lat['n']}; backlog now {self.backlog[-1][1] if self.backlog else 0}, "
                f"peak {self.backlog_peak}")
        lines = [head, "", "| vehicle | status | stages | gateway | latest decision | age s | proposals |",
                 "|---|---|---|---|---|---|---|"]
        for r in self.order(now):
            lines.append(f"| {r.vehicle} | " + " | ".join(self._cells(r, now)) + " |")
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
        """JSON-ready: vehicles with their proposal counts, health, status and the age of their latest
        decision (s), `order` (worst status first), latency, backlog (samples, peak, p95)."""
        queued = [q for _, q in self.backlog]
        now = time.monotonic()

        def vehicle(r: VehicleRow) -> dict[str, Any]:
            age = r.age_s(now)
            return {"proposals": r.proposals, "health": r.worst(), "stages": r.health_text(),
                    "alive": r.stages_text(), "status": r.status(now, self.quiet_after_s),
                    "quiet": r.quiet(now, self.quiet_after_s), "age_s": None if age is None else round(age, 2),
                    "gateway": r.gateway, "decision": r.decision_text()}

        return {
            "vehicles": {v: vehicle(r) for v, r in sorted(self.rows.items())},
            "order": [r.vehicle for r in self.order(now)],
            "latency": self.latency_summary(),
            "backlog": {"samples": len(queued), "peak": self.backlog_peak,
                        "p95": int(np.percentile(queued, 95)) if queued else 0,
                        "last": queued[-1] if queued else 0, "series": list(self.backlog)},
            "refused": self.refused,
        }
