"""The terminal view (`nsl ground view --headless`, a laptop without a browser, or over ssh): one
screen that is redrawn in place, never a scrolling wall of text (docs/DESIGN.md#ground-station).

Per vehicle the screen shows the mission in force and its seq, the rule set, the gateway's state,
the stages alive or lost, and the age of the latest proposal; the decision; **why here**: the
ranker's why answer for the chosen site (the gate, the score terms, the clearance, every hazard
proof kept or discharged, a discharged proximity proof with its measured clearance in metres from
the neighbour it names) or, before an answer came, the proposal's own reasons and the
assessment's proofs; **why not** the runners-up (the ranker's why-not: the term or test each
loses on); and the latest changes (mission, rule set, gateway, stages). With several vehicles the
fleet overview (`fleet.FleetOverview.lines`, worst first) comes first and the details are those of
the vehicle at its top. Everything comes from the light downlink (proposal, digest) as well as
from `--raw`; the why answers from the ranker's `nsl/{v}/ranker/why` queryable.

On a terminal the screen is a rich `Live` display, at most `refresh_hz` redraws a second, cut to
the terminal's height. Piped (a log, `make demo`, the tests) there is no screen to redraw: each
change is one line (a new decision with its reasons, the first why answer for it, mission, rule,
gateway and liveliness changes, warnings), the screen is printed every `table_period_s` when
something changed, and at the end with the stage health table.

`why_lines(answer, width)` renders a `WhyAnswer` for a person; `nsl site why|why-not` prints it.
"""

from __future__ import annotations

import collections
import dataclasses
import re
import textwrap
import time
from dataclasses import dataclass, field
from typing import Final

from nsl_schemas.keys import STAGES
from nsl_schemas.messages import Assessment, GatewayStatus, Health, ProofCheck, Proposal, WhyAnswer
from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from .explain import Focus, chosen_site_proofs, class_name, focus_of, region_label
from .fleet import FleetOverview
from .translate import WHY_MAX_AGE_FRAMES  # an older answer is not shown next to a proposal

__all__ = ["HeadlessView", "StageRow", "why_lines", "decision_line"]

ASSESSMENTS_KEPT: Final[int] = 8  # per vehicle: the digest of a frame lands after its proposal
ANSWERS_KEPT: Final[int] = 16  # why answers per vehicle, the latest per region
EVENTS_KEPT: Final[int] = 8
_STATUS_STYLE: Final[dict[str, str]] = {"safe": "green", "kept": "yellow", "discharged": "cyan"}
_STATUS_WORD: Final[dict[str, str]] = {"safe": "SAFE", "kept": "KEPT", "discharged": "DISCHARGED"}


@dataclass
class StageRow:
    alive: bool | None = None  # None: no liveliness seen either way
    health: Health | None = None
    changed_s: float = field(default_factory=time.monotonic)


@dataclass
class _Vehicle:
    """What the screen shows of one vehicle (bounded: a few assessments, answers and events)."""

    proposal: Proposal | None = None
    decision: tuple[str, int | None] | None = None  # (status, region) of the latest frame proposal
    assessments: collections.OrderedDict[int, Assessment] = field(default_factory=collections.OrderedDict)
    answers: collections.OrderedDict[int, WhyAnswer] = field(default_factory=collections.OrderedDict)
    answered: set[int] = field(default_factory=set)  # regions whose answer was printed for the current decision
    gateway: GatewayStatus | None = None
    mission: tuple[str, int] | None = None
    rules: str = ""
    events: collections.deque[tuple[str, str, str]] = field(default_factory=lambda: collections.deque(maxlen=EVENTS_KEPT))

    def source(self) -> Assessment | None:
        return None if self.proposal is None else self.assessments.get(self.proposal.frame_id)

    def answer(self, region_id: int) -> WhyAnswer | None:
        a = self.answers.get(region_id)
        if a is None or self.proposal is None or self.proposal.frame_id - a.frame_id > WHY_MAX_AGE_FRAMES:
            return None
        return a


# -- text helpers -------------------------------------------------------------------------------------


# Spaces never wrapped at: between a number and its unit ("7.3 m"), a probability and its value ("P(safe) 0.99").
_KEEP = re.compile(r"(?<=\d) (?=(?:m2|m|s|px|ms|Hz)\b)|(?<=\)) (?=\d)")


def _wrap(label: str, body: str, width: int, *, style: str = "", body_style: str = "", indent: int = 0,
          hang: int = 0) -> list[Text]:
    """`label` + `body` wrapped to `width` with a hanging indent under the body (one Text per line;
    `hang`: further columns in on the continuation lines)."""
    pad = indent + len(label) + hang
    # A number stays with its unit ("7.3 m" is never cut in two): a no-break space while wrapping.
    body = _KEEP.sub("\xa0", body)
    chunks = textwrap.wrap(body, max(20, width - pad), break_on_hyphens=False) or [""]
    if hang and len(chunks) > 1:  # the first line has the hang's columns to itself
        first = textwrap.wrap(body, max(20, width - pad + hang), break_on_hyphens=False)
        chunks = first[:1] + textwrap.wrap(" ".join(first[1:]), max(20, width - pad), break_on_hyphens=False)
    out = []
    for i, chunk in enumerate(chunks):
        line = Text(" " * (indent + (hang if i else 0)))
        line.append(label if i == 0 else " " * len(label), style=style)
        line.append(chunk.replace("\xa0", " "), style=body_style)
        out.append(line)
    return out


def _name(rid: int, classes: dict[int, int]) -> str:
    return region_label(rid) + (f" ({class_name(classes[rid])})" if rid in classes else "")


_FACT = re.compile(r"(\w+)\(([^()]*)\)")


def _region_ids(text: str, region_ids: set[int] | dict[int, int]) -> str:
    """The ranker's proof text (`near_to(12, 31) 0.91`) with the frame's region ids written `r12`, as
    everywhere else on the ground station; other integers stay as they are."""
    if not region_ids:
        return text

    def args(m: re.Match[str]) -> str:
        parts = [a.strip() for a in m.group(2).split(",")]
        out = [region_label(int(a)) if a.isdigit() and int(a) in region_ids else a for a in parts]
        return f"{m.group(1)}({', '.join(out)})"

    return _FACT.sub(args, text)


def _terms(a: WhyAnswer) -> str:
    terms = " + ".join(f"{k} {v:.2f}" for k, v in sorted(a.terms.items(), key=lambda kv: -kv[1]) if v > 0)
    return f"{a.score:.2f} = {terms}" if terms else f"{a.score:.2f}"


def _probs(a: WhyAnswer, landable: bool = False) -> str:
    if a.hazard is None:
        return "no verdict from the reasoner"
    discharged = any(c.status == "discharged" for c in a.hazard_proofs)
    own = f", {a.own_hazard:.2f} its own after discharging" if a.own_hazard is not None and discharged else ""
    safe = f"; P(safe) {a.safe:.2f}" if a.safe is not None else ""
    landable = f"; P(landable) {a.landable:.2f}" if landable and a.landable is not None else ""
    return f"P(hazard) {a.hazard:.2f} as a region{own}{safe}{landable}"


def _mission(mode: str, seq: int) -> str:
    return f"{mode} #{seq}" if seq else mode  # seq 0: a proposal from before missions were numbered


def _checked(c: ProofCheck, classes: dict[int, int]) -> str:
    """What became of a discharged proof: in metres from the named neighbour when it was measured
    (without the frame's classes, in the ranker's own words, which name the neighbour's class)."""
    if c.clearance_m is not None and (classes or not c.how):
        who = f" from {_name(c.neighbour, classes)}" if c.neighbour is not None else ""
        need = f", need {c.required_m:.1f} m" if c.required_m is not None else ""
        return f"clear: {c.clearance_m:.1f} m{who}{need} (checked at pixel level)"
    return c.how


def _proof_lines(a: WhyAnswer, width: int, indent: int, classes: dict[int, int] | None = None,
                 safe: bool = True) -> list[Text]:
    """Every hazard proof as KEPT / DISCHARGED (with how), then (`safe`) the safe proofs (at most 2).
    `classes`: the frame's region classes, when known (ids written `r12`, neighbours with their class)."""
    classes = classes or {}
    out: list[Text] = []
    for c in list(a.hazard_proofs) + (list(a.safe_proofs[:2]) if safe else []):
        word = _STATUS_WORD[c.status]
        kind = "safe" if c.status == "safe" else "hazard"
        out += _wrap(f"{word:<10} ", f"{kind} {_region_ids(c.text, classes)}", width, style=_STATUS_STYLE[c.status],
                     indent=indent)
        if c.status == "discharged":
            out += _wrap(" " * 11, _checked(c, classes), width, body_style="cyan", indent=indent)
    return out


def _said(a: WhyAnswer, prefix: str) -> str:
    """The rest of the ranker's indented answer line that starts with `prefix` ("" when none does)."""
    for line in a.lines:
        text = line.strip()
        if line.startswith(" ") and (text.startswith(prefix + " ") or text == prefix):
            return text[len(prefix):].strip()
    return ""


def why_lines(a: WhyAnswer, width: int = 100, *, head: bool = True) -> list[Text]:
    """A `WhyAnswer` for a person, wrapped to `width`: the ranker's verdict (for why-not, first what
    the region loses against the chosen one), the reasoner's probabilities, the gate, failed tests,
    clearance and score terms, then every proof marked SAFE, KEPT or DISCHARGED (a discharged
    proximity proof with the clearance in metres from the neighbour it names). `head`: with the
    ranker's verdict lines."""
    if not a.found:
        return [line for text in (a.lines or [f"region {a.region_id} not found"]) for line in _wrap("", text, width)]
    out: list[Text] = []
    for text in (a.lines if head else ()):
        if not text.startswith(" "):  # the verdict lines; the indented rest is rebuilt below from the fields
            out += _wrap("", text, width, style="bold", hang=4)
    # The ranker's own gate, clearance and score lines say more than the fields (the threshold, what
    # the disk test needs, weight * feature): used when present, else rebuilt from the fields.
    rows = [("reasoner", _probs(a, landable=True)),
            ("gate", _said(a, "gate over the window:") or f"seen in {a.frames_present} of {a.frames_window} frames: "
             + ("passed" if a.gate_passed else "failed"))]
    rows += [("failed", t) for t in a.failures]
    if a.clearance_m is not None:
        largest = f" (largest in the region {a.max_clearance_m:.1f} m)" if a.max_clearance_m is not None else ""
        rows.append(("clearance", _said(a, "clearance") or f"{a.clearance_m:.1f} m at the touchdown point{largest}"))
    if a.terms:
        rows.append(("score", _said(a, "score") or _terms(a)))
    for label, body in rows:
        out += _wrap(f"{label:<10} ", body, width, style="dim", indent=2)
    if a.hazard_proofs:
        out.append(Text("  hazard proofs", style="dim"))
        out += _proof_lines(a, width, indent=4, safe=False)
    if a.safe_proofs:
        discharged = any(c.status == "discharged" for c in a.hazard_proofs)
        out.append(Text("  safe proofs" + (" (the reasoner's P(safe) still counts the hazards discharged above)"
                                           if discharged else ""), style="dim"))
        out += _proof_lines(dataclasses.replace(a, hazard_proofs=[]), width, indent=4)
    return out


def _loses(a: WhyAnswer) -> str:
    """What a why-not answer says the region loses on: `why not region 7 over region 12 (grass)?
    score 0.30 vs 0.81; it loses on ...` -> the part after the question."""
    first = a.lines[0] if a.lines else a.verdict
    return first.split("? ", 1)[1] if first.startswith("why not") and "? " in first else first


def decision_line(p: Proposal, classes: dict[int, int] | None = None) -> Text:
    """`LAND on r12 (grass)  score 0.81  clearance 2.5 m  fwd +1.0 m right -0.5 m`, or NO SAFE SITE / HOLD / ABORTED."""
    if p.status == "ok" and p.region_id is not None:
        t = Text(f"LAND on {_name(p.region_id, classes or {})}", style="bold green")
        t.append(f"  score {p.score:.2f}")
        if p.clearance_m is not None:
            t.append(f"  clearance {p.clearance_m:.1f} m")
        if p.offset_m is not None:
            t.append(f"  fwd {p.offset_m[0]:+.1f} m right {p.offset_m[1]:+.1f} m")
        return t
    if p.status == "hold":
        return Text("HOLD: ranked, no target sent (mission on hold)", style="bold yellow")
    if p.status == "aborted":
        return Text("ABORTED: no targets", style="bold red")
    return Text("NO SAFE SITE", style="bold red")


def _fit(lines: list[Text], width: int) -> list[Text]:
    """Copies cut to `width` columns, never wrapped: one Text is one line on the screen."""
    out = []
    for line in lines:
        line = line.copy()
        line.no_wrap, line.overflow = True, "ellipsis"
        line.truncate(width, overflow="ellipsis")
        out.append(line)
    return out


def _crop(lines: list[Text], height: int | None) -> list[Text]:
    if height is None or len(lines) <= height:
        return lines
    cut = len(lines) - height + 1
    return lines[: height - 1] + [Text(f"... {cut} more line(s): a taller terminal shows them", style="dim")]


# -- the view -------------------------------------------------------------------------------------------


class HeadlessView:
    """The terminal view; call the `on_*` hooks and `tick()` from the ground station's worker thread.

    `live`: redraw one screen in place (default: when `console` is a terminal); else print changes
    as lines. `fleet`: the overview the worker keeps (its stage states and ages); the view reads it.
    """

    def __init__(self, console: Console | None = None, *, top_reasons: int = 4, top_proofs: int = 2,
                 table_period_s: float = 10.0, live: bool | None = None, refresh_hz: float = 4.0,
                 fleet: FleetOverview | None = None, max_vehicles: int = 64) -> None:
        self.console = console or Console(highlight=False, soft_wrap=True)
        self.top_reasons = top_reasons
        self.top_proofs = top_proofs
        self.table_period_s = table_period_s
        self.fleet = fleet if fleet is not None else FleetOverview()
        self.live = self.console.is_terminal if live is None else live
        self.refresh_s = 1.0 / refresh_hz if refresh_hz > 0 else 0.0
        self.max_vehicles = max_vehicles
        self.stages: dict[tuple[str, str], StageRow] = {}
        self.vehicles: dict[str, _Vehicle] = {}
        self.notes: collections.deque[Text] = collections.deque(maxlen=2)  # warnings about no vehicle
        self._live: Live | None = None
        self._last_table = time.monotonic()
        self._last_refresh = 0.0
        self._dirty = False
        self._closed = False

    # -- state ----------------------------------------------------------------------------------

    def _vehicle(self, vehicle: str) -> _Vehicle | None:
        v = self.vehicles.get(vehicle)
        if v is None:
            if len(self.vehicles) >= self.max_vehicles:
                return None
            v = self.vehicles[vehicle] = _Vehicle()
        self._dirty = True
        return v

    def _event(self, vehicle: str | None, text: str, style: str = "") -> None:
        """A change: kept for the screen's `changes` lines and, piped, printed at once."""
        if vehicle is not None and (v := self._vehicle(vehicle)) is not None:
            v.events.append((time.strftime("%H:%M:%S"), text, style))
        elif vehicle is None:
            self.notes.append(Text(f"{time.strftime('%H:%M:%S')}  {text}", style=style))
            self._dirty = True
        if not self.live:
            self.console.print(Text((f"{vehicle} " if vehicle else "") + text, style=style))

    def _rules_seen(self, vehicle: str, v: _Vehicle, rules: str, frame_id: int) -> None:
        if not rules or rules == v.rules:
            return
        old, v.rules = v.rules, rules
        if old:
            self._event(vehicle, f"RULE SET CHANGED at frame {frame_id}: {old} -> {rules}", "bold yellow")

    # -- hooks ------------------------------------------------------------------------------------

    def on_proposal(self, msg: Proposal, source: Assessment | None) -> None:
        v = self._vehicle(msg.vehicle)
        if v is None:
            return
        if source is not None:
            self.on_assessment(source)
        if msg.frame_id < 0:  # the ranker's "stage lost" notice: a change, not a frame's decision
            self._event(msg.vehicle, "; ".join(msg.reasons[:2]) or f"ranker: {msg.status}", "bold red")
            return
        self._rules_seen(msg.vehicle, v, msg.rules, msg.frame_id)
        mission = (msg.mission, msg.mission_seq)
        if v.mission is not None and mission != v.mission:
            self._event(msg.vehicle, f"mission {_mission(*v.mission)} -> {_mission(*mission)} "
                                     f"in force from frame {msg.frame_id}", "bold")
        v.mission = mission
        v.proposal = msg
        decision = (msg.status, msg.region_id)
        changed, v.decision = decision != v.decision, decision
        if changed:
            v.answered.clear()
        if changed and not self.live:
            self._print_decision(msg.vehicle, v)

    def on_assessment(self, msg: Assessment) -> None:
        """An assessment (raw, or the light downlink's digest): the proofs and classes of its frame."""
        v = self._vehicle(msg.vehicle)
        if v is None:
            return
        v.assessments[msg.frame_id] = msg
        v.assessments.move_to_end(msg.frame_id)
        while len(v.assessments) > ASSESSMENTS_KEPT:
            v.assessments.popitem(last=False)
        self._rules_seen(msg.vehicle, v, msg.rules, msg.frame_id)

    def on_why(self, msg: WhyAnswer) -> None:
        """The ranker's why / why-not answer about a region of its latest frame."""
        v = self._vehicle(msg.vehicle)
        if v is None or not msg.found:
            return
        v.answers[msg.region_id] = msg
        v.answers.move_to_end(msg.region_id)
        while len(v.answers) > ANSWERS_KEPT:
            v.answers.popitem(last=False)
        p = v.proposal
        if self.live or p is None or msg.region_id in v.answered:
            return
        # Piped: the first answer about each site of a new decision, once.
        source = v.source()
        classes = {r.id: r.cls for r in source.graph.regions} if source is not None else {}
        focus = focus_of(p, source)
        c = self.console
        if msg.region_id == focus.chosen:
            c.print(Text(f"{msg.vehicle} why here, {_name(msg.region_id, classes)} (the ranker, frame {msg.frame_id}):"))
            for line in why_lines(msg, self._width(), head=False):
                c.print(line)
        elif msg.region_id in focus.runners_up + focus.rejected:
            word = "why not" if msg.region_id in focus.runners_up else "rejected"
            for line in _wrap(f"{msg.vehicle} {word} {_name(msg.region_id, classes)}: ", _loses(msg), self._width()):
                c.print(line)
        else:
            return
        v.answered.add(msg.region_id)

    def on_health(self, msg: Health) -> None:
        row = self.stages.setdefault((msg.vehicle, msg.stage), StageRow())
        row.health = msg
        self._dirty = True

    def on_alive(self, vehicle: str, stage: str, alive: bool) -> None:
        row = self.stages.setdefault((vehicle, stage), StageRow())
        if row.alive is not alive:
            row.alive, row.changed_s = alive, time.monotonic()
            self._dirty = True
            v = self._vehicle(vehicle)
            text = f"{vehicle}/{stage} {'is alive' if alive else 'went away'}"
            if v is not None:
                v.events.append((time.strftime("%H:%M:%S"), text, "green" if alive else "bold red"))
            if not self.live:
                self.console.print(Text(text, style="green" if alive else "bold red"))

    def on_gateway(self, msg: GatewayStatus, previous: GatewayStatus | None) -> None:
        v = self._vehicle(msg.vehicle)
        if v is not None:
            v.gateway = msg
        # A change of state, not of its reason (which names every frame it forwards).
        if previous is not None and (previous.state, previous.forwarding) == (msg.state, msg.forwarding):
            return
        why = msg.reason if msg.reason.startswith(msg.state) else f"{msg.state}: {msg.reason}"
        self._event(msg.vehicle, f"gateway {why}", "green" if msg.forwarding else "yellow")

    def on_warning(self, text: str) -> None:
        self._event(None, "warning: " + text, "yellow")

    # -- the screen -------------------------------------------------------------------------------

    def _width(self) -> int:
        return max(60, self.console.width or 100)

    def _header(self, name: str, v: _Vehicle, now: float) -> list[Text]:
        p = v.proposal
        head = Text(name, style="bold")
        if p is not None:
            head.append(f"  frame {p.frame_id}")
        if v.mission is not None:
            head.append(f"  mission {_mission(*v.mission)}", style="bold")
        if v.rules:
            head.append(f"  rules {v.rules}")
        row = self.fleet.rows.get(name)
        state = Text("gateway ")
        g = v.gateway
        if g is None:
            state.append("?", style="dim")
        else:
            state.append(g.state, style="green" if g.forwarding else "yellow")
            state.append(f" ({g.targets_sent} targets)")
        if row is not None:
            status = row.status(now, self.fleet.quiet_after_s)
            state.append("  stages " + row.stages_text(), style="bold red" if row.worst() == "down" else "")
            age = row.age_s(now)
            if age is not None:
                state.append(f"  proposal {age:.1f} s ago", style="bold red" if status == "quiet" else "")
            if status == "quiet":
                state.append("  GONE QUIET", style="bold red")
        return [head, state]

    def _why_here(self, v: _Vehicle, focus: Focus, classes: dict[int, int], width: int) -> list[Text]:
        p = v.proposal
        assert p is not None
        out: list[Text] = []
        if focus.chosen is not None:
            a = v.answer(focus.chosen)
            if a is not None:
                when = "" if a.frame_id == p.frame_id else f", frame {a.frame_id}"
                out.append(Text(f"why here (the ranker's answer{when})", style="bold"))
                rows = [("gate", f"seen in {a.frames_present} of {a.frames_window} frames, "
                                 + ("passed" if a.gate_passed else "failed") + "; " + _probs(a))]
                if a.clearance_m is not None:
                    largest = f" (largest {a.max_clearance_m:.1f} m)" if a.max_clearance_m is not None else ""
                    rows.append(("clearance", f"{a.clearance_m:.1f} m at the touchdown point{largest}"))
                if a.terms:
                    rows.append(("score", _terms(a)))
                for label, body in rows:
                    out += _wrap(f"{label:<10} ", body, width, style="dim", indent=2)
                extra = [r for r in p.reasons if r.startswith("also kept off")]
                # The safe proofs only where they mean something: the reasoner's P(safe) still counts
                # the hazards discharged above (the gate reads its own P(hazard) instead).
                discharged = any(c.status == "discharged" for c in a.hazard_proofs)
                out += _proof_lines(a, width, indent=2, classes=classes, safe=not discharged)
                for r in extra:  # the relief cue and the window's memory: what else stayed off the disk
                    out += _wrap("kept off   ", r.removeprefix("also kept off: "), width, style="dim", indent=2)
                return out
        out.append(Text("why here (the proposal's reasons; no answer from the ranker yet)" if focus.chosen is not None
                        else "why no site (the proposal's reasons)", style="bold"))
        for r in p.reasons[: self.top_reasons]:
            out += _wrap("- ", r, width, indent=2)
        if len(p.reasons) > self.top_reasons:
            out.append(Text(f"  ... {len(p.reasons) - self.top_reasons} more reason(s)", style="dim"))
        for line in chosen_site_proofs(p, v.source(), k=self.top_proofs):
            out += _wrap("proof      ", line.text, width, style="green" if line.kind == "safe" else "yellow", indent=2)
        if v.source() is not None:
            out.append(Text("  (without the ranker's answer no proof is marked discharged)", style="dim"))
        return out

    def _why_not(self, v: _Vehicle, focus: Focus, classes: dict[int, int], width: int) -> list[Text]:
        p = v.proposal
        assert p is not None
        out: list[Text] = []
        for rid, word in [(r, "why not") for r in focus.runners_up] + [(r, "rejected") for r in focus.rejected]:
            a = v.answer(rid)
            cand = next((c for c in p.candidates if c.region_id == rid), None)
            if a is not None and a.lines:
                body = _loses(a)
            elif cand is not None:
                body = cand.reasons[0] if cand.reasons else (
                    f"score {cand.score:.2f}, " + ("passed the gate" if cand.passed_gate else "failed the gate"))
            else:
                continue
            out += _wrap(f"{word} {_name(rid, classes)}: ", body, width, style="bold", indent=0)[:3]
        return out

    def vehicle_lines(self, name: str, width: int | None = None, height: int = 30, now: float | None = None) -> list[Text]:
        """One vehicle's part of the screen, at most `height` lines of at most `width` columns."""
        width = width or self._width()
        now = time.monotonic() if now is None else now
        v = self.vehicles.get(name) or _Vehicle()
        out = self._header(name, v, now)
        p = v.proposal
        if p is None:
            out.append(Text("no proposal yet", style="dim"))
            return _crop(out, height)
        source = v.source()
        classes = {r.id: r.cls for r in source.graph.regions} if source is not None else {}
        out.append(decision_line(p, classes))
        if p.target_px is not None:
            out.append(Text(f"  mission target at ({p.target_px[0]:.0f}, {p.target_px[1]:.0f}) px in this frame",
                            style="dim"))
        focus = focus_of(p, source)
        why_not = self._why_not(v, focus, classes, width)
        changes = [Text(f"{t}  {text}", style=style) for t, text, style in list(v.events)[-4:]]
        why_here = self._why_here(v, focus, classes, width)
        # Too tall for the terminal: fewer changes (the newest), one line per runner-up, then why
        # here is cut, saying where the rest is. The header and the decision always stay.
        room = height - len(out)
        while changes and len(why_here) + len(why_not) + len(changes) + 1 > room and len(changes) > 1:
            changes = changes[1:]
        if len(why_here) + len(why_not) + len(changes) + bool(changes) > room:
            why_not = [line for line in why_not if line.plain[:1] != " "]  # the first line of each
        keep = room - len(why_not) - len(changes) - bool(changes)
        if len(why_here) > keep:
            site = f" {focus.chosen}" if focus.chosen is not None else ""
            why_here = why_here[: max(1, keep - 1)] + [
                Text(f"  ... {len(why_here) - max(1, keep - 1)} more line(s): nsl site why{site}", style="dim")]
        out += why_here + why_not
        if changes:
            out.append(Text("changes", style="dim"))
            out += changes
        return _crop(out, height)

    def lines(self, width: int | None = None, height: int | None = 30, now: float | None = None) -> list[Text]:
        """The whole screen: one vehicle's details, or the fleet (worst first) and the details of its top row."""
        width = width or self._width()
        now = time.monotonic() if now is None else now
        names = sorted(set(self.vehicles) | set(self.fleet.rows))
        notes = list(self.notes) if self.live else []  # piped, they were printed as they came
        if not names:
            return _fit([Text("ground station: waiting for a vehicle ...", style="dim"), *notes], width)
        if height is not None:
            height = max(6, height - len(notes))
        if len(names) == 1:
            return _fit(self.vehicle_lines(names[0], width, height or 10**6, now) + notes, width)
        detail = 14 if height is not None else 10**6
        limit = None if height is None else max(1, height - detail - 3)
        out = self.fleet.lines(width, now, limit=limit)
        top = self.fleet.order(now)[0].vehicle if self.fleet.rows else names[0]
        out.append(Text(""))
        out += self.vehicle_lines(top, width, detail if height is None else height - len(out), now)
        return _fit(_crop(out, height) + notes, width)

    def render(self, width: int | None = None, height: int | None = None) -> Group:
        """The screen as one renderable: `lines`, one terminal line each."""
        return Group(*self.lines(width, height))

    # -- printing -------------------------------------------------------------------------------

    def _print_decision(self, name: str, v: _Vehicle) -> None:
        p = v.proposal
        assert p is not None
        source = v.source()
        classes = {r.id: r.cls for r in source.graph.regions} if source is not None else {}
        head = Text(f"{name} frame {p.frame_id} [{_mission(p.mission, p.mission_seq)}] ", style="bold")
        head.append_text(decision_line(p, classes))
        c = self.console
        c.print(head)
        for r in p.reasons[: self.top_reasons]:
            for line in _wrap("- ", r, self._width(), indent=2):
                c.print(line)
        if len(p.reasons) > self.top_reasons:
            c.print(Text(f"  ... {len(p.reasons) - self.top_reasons} more reason(s)", style="dim"))

    def tick(self, now: float | None = None) -> None:
        """From the worker's loop, as often as it likes: redraws the live screen at most `refresh_hz`
        times a second; piped, prints the screen every `table_period_s` when something changed."""
        if self._closed:
            return
        now = time.monotonic() if now is None else now
        if self.live:
            if now - self._last_refresh < self.refresh_s:
                return
            self._last_refresh = now
            if self._live is None:
                self._live = Live(console=self.console, auto_refresh=False, transient=False, vertical_overflow="crop",
                                  redirect_stdout=False, redirect_stderr=False)
                self._live.start()
            self._live.update(self.render(height=self.console.height), refresh=True)
        elif self._dirty and now - self._last_table >= self.table_period_s:
            self.print_screen()

    def print_screen(self) -> None:
        """The screen and the stage health table, printed (piped output)."""
        self._last_table = time.monotonic()
        self._dirty = False
        if self.vehicles or self.fleet.rows:
            self.console.rule("ground station", style="dim")
            self.console.print(self.render(height=None))
        if self.stages:
            self.console.print(self.table())

    def close(self) -> None:
        """Ends the view: the live screen stays as last drawn; piped, the screen is printed once more."""
        if self._closed:
            return
        self._closed = True
        if self._live is not None:
            self._live.update(self.render(height=self.console.height), refresh=True)
            self._live.stop()
            self._live = None
            if self.stages:
                self.console.print(self.table())
        else:
            self.print_screen()

    # -- the stage health table -----------------------------------------------------------------------

    def table(self) -> Table:
        t = Table(title="stage health", show_lines=False)
        for col in ("vehicle", "stage", "alive", "recv", "done", "dropped", "errors", "p50 ms", "p95 ms"):
            t.add_column(col, justify="left" if col in ("vehicle", "stage", "alive") else "right", no_wrap=True)
        t.add_column("last error", overflow="fold")
        order = {s: i for i, s in enumerate(STAGES)}
        for (vehicle, stage), row in sorted(self.stages.items(), key=lambda kv: (kv[0][0], order.get(kv[0][1], 99), kv[0][1])):
            h = row.health
            alive = {None: "?", True: "[green]yes[/]", False: "[red]no[/]"}[row.alive]
            if h is None:
                t.add_row(vehicle, stage, alive, *["-"] * 6, "")
                continue
            t.add_row(vehicle, stage, alive, str(h.received), str(h.processed), str(h.dropped),
                      f"[red]{h.errors}[/]" if h.errors else "0",
                      f"{h.latency_ms_p50:.1f}" if h.latency_ms_p50 is not None else "-",
                      f"{h.latency_ms_p95:.1f}" if h.latency_ms_p95 is not None else "-",
                      Text(h.last_error[:60]))
        return t
