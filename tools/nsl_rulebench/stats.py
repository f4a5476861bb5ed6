"""Per-rule trigger statistics (the seed paper's rule-level table) over a stream of Assessments.

For every named rule (`r_*`) in the hazard proofs:
- `triggers`: (frame, region) pairs where the rule *fired*: a retained hazard proof of that region
  names it with probability >= `min_weight` (default 0.5, `fixtures.FIRE_WEIGHT`; the rule tests use
  the same definition);
- `frames`: frames (Assessment messages) in which it fired at least once;
- `mean_weight`: mean, over its triggers, of the strongest proof naming it (the proof weight);
- `proofs` / `mean_weight_all`: every retained proof naming it, whatever its weight.
Only the top-k proofs the reasoner kept are seen (k = 3 by default): a rule whose proofs are always
out-weighed by three stronger ones does not appear, as in the ground station's audit view.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from nsl_reasoner.fixtures import FIRE_WEIGHT
from nsl_schemas.messages import Assessment

__all__ = ["RuleStat", "RuleStats", "stats_from_rrd", "parse_proof_line", "RrdError"]


@dataclass
class RuleStat:
    rule: str
    triggers: int = 0
    frames: int = 0
    weight_sum: float = 0.0
    proofs: int = 0
    weight_sum_all: float = 0.0

    @property
    def mean_weight(self) -> float | None:
        return self.weight_sum / self.triggers if self.triggers else None

    @property
    def mean_weight_all(self) -> float | None:
        return self.weight_sum_all / self.proofs if self.proofs else None

    def to_json(self) -> dict:
        mw, mwa = self.mean_weight, self.mean_weight_all
        return {"triggers": self.triggers, "frames": self.frames,
                "mean_weight": None if mw is None else round(mw, 4), "proofs": self.proofs,
                "mean_weight_all": None if mwa is None else round(mwa, 4)}


@dataclass
class RuleStats:
    """Accumulates rule statistics frame by frame; `merge` adds another accumulator (other processes)."""

    min_weight: float = FIRE_WEIGHT
    frames: int = 0
    verdicts: int = 0
    rules: dict[str, RuleStat] = field(default_factory=dict)

    def _stat(self, name: str) -> RuleStat:
        s = self.rules.get(name)
        if s is None:
            s = self.rules[name] = RuleStat(name)
        return s

    def add_frame(self, proofs: Iterable[tuple[int, float, Iterable[str]]], n_verdicts: int = 0) -> None:
        """One frame's hazard proofs as (region id, proof probability, rule names)."""
        self.frames += 1
        self.verdicts += n_verdicts
        best: dict[tuple[str, int], float] = {}
        for region, prob, rules in proofs:
            for r in dict.fromkeys(rules):
                if not r.startswith("r_"):
                    continue
                s = self._stat(r)
                s.proofs += 1
                s.weight_sum_all += prob
                if prob >= self.min_weight:
                    key = (r, region)
                    best[key] = max(best.get(key, 0.0), prob)
        fired: set[str] = set()
        for (r, _region), w in best.items():
            s = self.rules[r]
            s.triggers += 1
            s.weight_sum += w
            fired.add(r)
        for r in fired:
            self.rules[r].frames += 1

    def add(self, a: Assessment) -> None:
        """One Assessment (one frame)."""
        self.add_frame(((v.id, p.prob, p.rules) for v in a.verdicts for p in v.hazard_proofs), len(a.verdicts))

    def merge(self, other: RuleStats) -> None:
        self.frames += other.frames
        self.verdicts += other.verdicts
        for name, o in other.rules.items():
            s = self._stat(name)
            s.triggers += o.triggers
            s.frames += o.frames
            s.weight_sum += o.weight_sum
            s.proofs += o.proofs
            s.weight_sum_all += o.weight_sum_all

    def ordered(self, names: Iterable[str] = ()) -> list[RuleStat]:
        """Stats for `names` first (in that order, zero rows for rules that never fired), then the rest by name."""
        names = list(dict.fromkeys(names))
        out = [self.rules.get(n) or RuleStat(n) for n in names]
        out += [self.rules[n] for n in sorted(self.rules) if n not in names]
        return out

    def to_json(self, names: Iterable[str] = ()) -> dict:
        return {"frames": self.frames, "verdicts": self.verdicts, "min_weight": self.min_weight,
                "rules": {s.rule: s.to_json() for s in self.ordered(names)}}

    def table(self, names: Iterable[str] = (), title: str = "") -> str:
        rows = self.ordered(names)
        width = max([len(s.rule) for s in rows] + [4])
        head = f"{'rule':<{width}}  {'triggers':>8}  {'frames':>6}  {'mean w':>6}  {'proofs':>6}  {'w(all)':>6}"
        lines = [title] if title else []
        lines += [f"{self.frames} frames, {self.verdicts} region verdicts; a rule fires on a region when a retained"
                  f" hazard proof >= {self.min_weight:g} names it", head, "-" * len(head)]
        for s in rows:
            mw = "-" if s.mean_weight is None else f"{s.mean_weight:.3f}"
            mwa = "-" if s.mean_weight_all is None else f"{s.mean_weight_all:.3f}"
            lines.append(f"{s.rule:<{width}}  {s.triggers:>8}  {s.frames:>6}  {mw:>6}  {s.proofs:>6}  {mwa:>6}")
        return "\n".join(lines)


def compare_table(base: RuleStats, cand: RuleStats, names: Iterable[str] = ()) -> str:
    """Baseline and candidate side by side: triggers, frames and mean weight of each rule."""
    names = list(dict.fromkeys(list(names) + sorted(set(base.rules) | set(cand.rules))))
    width = max([len(n) for n in names] + [4])
    head = (f"{'rule':<{width}}  {'base trig':>9} {'frames':>6} {'mean w':>6}   {'cand trig':>9} {'frames':>6}"
            f" {'mean w':>6}   {'d trig':>6}")
    lines = [head, "-" * len(head)]
    for n in names:
        b, c = base.rules.get(n) or RuleStat(n), cand.rules.get(n) or RuleStat(n)

        def w(s: RuleStat) -> str:
            return "-" if s.mean_weight is None else f"{s.mean_weight:.3f}"

        d = c.triggers - b.triggers
        lines.append(f"{n:<{width}}  {b.triggers:>9} {b.frames:>6} {w(b):>6}   {c.triggers:>9} {c.frames:>6} {w(c):>6}"
                     f"   {d:>+6}")
    return "\n".join(lines)


__all__ += ["compare_table"]


# ------------------------------------------------------------------ Rerun recordings


class RrdError(ValueError):
    """A file that is not a readable Rerun recording of the ground station."""


def parse_proof_line(text: str) -> tuple[str, int, float, list[str]] | None:
    """`hazard(r12) 0.83 because r_a <- r_b: facts` (nsl_groundstation.explain.format_proof) ->
    (kind, region id, proof probability, rule names); None for any other line."""
    import re

    m = re.match(r"^(hazard|safe)\(r(-?\d+)\)\s+([0-9.]+)\s+because\s+(.*?):\s", text + " ")
    if not m:
        return None
    rules = [r.strip() for r in m.group(4).split("<-") if r.strip()]
    return m.group(1), int(m.group(2)), float(m.group(3)), rules


def stats_from_rrd(path, *, min_weight: float = FIRE_WEIGHT) -> tuple[RuleStats, dict]:
    """Rule statistics from a ground-station recording (`nsl ground --save FILE.rrd`).

    The ground station logs, per proposal, the proofs behind it as text under
    `{vehicle}/proposal/proofs` on the `frame` timeline: the chosen region's safe and hazard proofs,
    or for "no safe site" the strongest hazard proof of each of the best-scored candidates. So the
    statistics cover the regions the ranker looked at, not every region of every frame (record
    JSON lines with `nsl rules eval --record` for those). Returns (stats, info) with the vehicles
    and proposal frames found.
    """
    try:
        from rerun.chunk import RrdReader
    except ImportError as e:  # pragma: no cover - rerun-sdk is in the ground-station environment
        raise RrdError(f"reading .rrd needs rerun-sdk (rerun.chunk.RrdReader): {e}") from None
    try:
        reader = RrdReader(str(path))
        chunks = list(reader.stream().collect().stream())
    except Exception as e:  # the Rust reader raises plain exceptions for non-recordings
        raise RrdError(f"{path}: not a readable Rerun recording: {e}") from None
    by_frame: dict[tuple[str, int], list[tuple[int, float, list[str]]]] = {}
    for chunk in chunks:
        ent = str(chunk.entity_path)
        if not ent.endswith("/proposal/proofs"):
            continue
        vehicle = ent.strip("/").split("/")[0]
        batch = chunk.to_record_batch()
        names = batch.schema.names
        text_col = next((n for n in names if n.endswith("TextLog:text")), None)
        if text_col is None or "frame" not in names:
            continue
        frames = batch.column("frame").to_pylist()
        for frame, row in zip(frames, batch.column(text_col).to_pylist(), strict=True):
            for text in row or []:
                parsed = parse_proof_line(str(text))
                if parsed is None or frame is None:
                    continue
                kind, region, prob, rules = parsed
                lst = by_frame.setdefault((vehicle, int(frame)), [])  # a proposal frame, even without hazard proofs
                if kind == "hazard":
                    lst.append((region, prob, rules))
    stats = RuleStats(min_weight=min_weight)
    for key in sorted(by_frame):
        stats.add_frame(by_frame[key])
    info = {"vehicles": sorted({v for v, _ in by_frame}), "proposal_frames": len(by_frame)}
    return stats, info
