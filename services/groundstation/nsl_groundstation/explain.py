"""Proofs in the human form the ground station shows them, e.g.

    hazard(r12) 0.83 because r_hazard_near_person: near_to(r12, r31) 0.91, person(r31) 0.92

Built from the schema's `Proof.rules` / `Proof.facts` only, so the ground station needs neither the
reasoner nor the ranker installed. Integer fact arguments that are region ids of the frame's graph
are written `r{id}`; other arguments as they are.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable
from dataclasses import dataclass
from typing import Final, Literal

from nsl_schemas.messages import Assessment, Fact, Proof, Proposal, RegionVerdict, WhyAnswer
from nsl_schemas.taxonomy import CLASS_NAMES

__all__ = [
    "ProofLine", "Focus", "class_name", "format_arg", "format_fact", "format_proof", "chosen_site_proofs",
    "focus_of", "md_escape", "region_label", "why_markdown", "discharged_any",
]

MAX_FACTS: Final[int] = 8


@dataclass(frozen=True)
class ProofLine:
    """One rendered proof: which conclusion it supports, for which region, and the text."""

    kind: Literal["safe", "hazard"]
    region_id: int
    prob: float
    text: str


def region_label(region_id: int) -> str:
    return f"r{region_id}"


def format_arg(arg: int | float | str | bool, region_ids: Collection[int] = ()) -> str:
    """A fact argument: `r12` for a known region id, `0.5` for a float, the value otherwise."""
    if isinstance(arg, bool):
        return str(arg).lower()
    if isinstance(arg, int):
        return region_label(arg) if arg in region_ids else str(arg)
    if isinstance(arg, float):
        return f"{arg:g}"
    return str(arg)


def format_fact(fact: Fact, region_ids: Collection[int] = ()) -> str:
    """`near_to(r12, r31) 0.91`; a negated fact as `not person(r31) 0.08`, with the negation's probability."""
    args = ", ".join(format_arg(a, region_ids) for a in fact.args)
    if fact.negated:
        return f"not {fact.pred}({args}) {1.0 - fact.p:.2f}"
    return f"{fact.pred}({args}) {fact.p:.2f}"


def format_proof(kind: str, region_id: int, proof: Proof, region_ids: Collection[int] = (),
                 *, max_facts: int = MAX_FACTS) -> str:
    """`hazard(r12) 0.83 because r_hazard_near_person: near_to(r12, r31) 0.91, person(r31) 0.92`.

    Several rules (outermost first) are joined with ` <- `.
    """
    rules = " <- ".join(proof.rules) if proof.rules else "(unnamed rule)"
    facts = [format_fact(f, region_ids) for f in proof.facts[:max_facts]]
    if len(proof.facts) > max_facts:
        facts.append(f"... {len(proof.facts) - max_facts} more")
    body = ", ".join(facts) if facts else "(no facts)"
    return f"{kind}({region_label(region_id)}) {proof.prob:.2f} because {rules}: {body}"


def _verdict_lines(v: RegionVerdict, region_ids: Collection[int], k: int,
                   kinds: Iterable[Literal["safe", "hazard"]]) -> list[ProofLine]:
    out: list[ProofLine] = []
    for kind in kinds:
        proofs = v.safe_proofs if kind == "safe" else v.hazard_proofs
        out += [ProofLine(kind, v.id, p.prob, format_proof(kind, v.id, p, region_ids)) for p in proofs[:k]]
    return out


def chosen_site_proofs(proposal: Proposal, assessment: Assessment | None, *, k: int = 3,
                       rejected: int = 3) -> list[ProofLine]:
    """The proofs behind a proposal.

    For an `ok` proposal: the chosen region's safe proofs, then its hazard proofs (the residual risk).
    For `no_safe_site`: the hazard proofs of the `rejected` best-scored candidates, which say why
    nothing could be chosen. Empty when the assessment of that frame is unknown.
    """
    if assessment is None:
        return []
    verdicts = {v.id: v for v in assessment.verdicts}
    region_ids = {r.id for r in assessment.graph.regions}
    if proposal.status == "ok" and proposal.region_id is not None:
        v = verdicts.get(proposal.region_id)
        return [] if v is None else _verdict_lines(v, region_ids, k, ("safe", "hazard"))
    ranked = sorted(proposal.candidates, key=lambda c: c.score, reverse=True)
    ids = [c.region_id for c in ranked] or sorted(verdicts, key=lambda i: -verdicts[i].hazard)
    out: list[ProofLine] = []
    for rid in ids[:rejected]:
        if rid in verdicts:
            out += _verdict_lines(verdicts[rid], region_ids, 1, ("hazard",))
    return out


def class_name(cls: int) -> str:
    return CLASS_NAMES[cls] if 0 <= cls < len(CLASS_NAMES) else f"class{cls}"


# -- which regions a view labels, and the "why here, why not there" text ----------------------------


@dataclass(frozen=True)
class Focus:
    """The regions worth a label in one frame: the chosen site, the runners-up (candidates that
    passed the gate, best score first), the rejected best candidates (no safe site), and the
    neighbours their hazard proofs name (`hazards`: the person or car a proximity rule blamed)."""

    chosen: int | None = None
    runners_up: tuple[int, ...] = ()
    rejected: tuple[int, ...] = ()
    hazards: tuple[int, ...] = ()

    @property
    def candidates(self) -> tuple[int, ...]:
        return ((self.chosen,) if self.chosen is not None else ()) + self.runners_up + self.rejected

    @property
    def ids(self) -> frozenset[int]:
        return frozenset(self.candidates + self.hazards)


def _named_neighbours(v: RegionVerdict, region_ids: Collection[int]) -> list[int]:
    """Region ids other than `v.id` that its hazard proofs' facts name, strongest proof first."""
    out: list[int] = []
    for proof in sorted(v.hazard_proofs, key=lambda p: -p.prob):
        for fact in proof.facts:
            for arg in fact.args:
                if isinstance(arg, int) and not isinstance(arg, bool) and arg != v.id and arg in region_ids and arg not in out:
                    out.append(arg)
    return out


def focus_of(proposal: Proposal | None, assessment: Assessment | None, *, runners_up: int = 2,
             rejected: int = 3, hazards_per_site: int = 3) -> Focus:
    """The `Focus` of a frame from its proposal (chosen site, candidates) and assessment (proofs)."""
    if proposal is None:
        return Focus()
    chosen = proposal.region_id if proposal.status == "ok" else None
    ranked = sorted(proposal.candidates, key=lambda c: -c.score)
    ups = tuple(c.region_id for c in ranked if c.passed_gate and c.region_id != chosen)[:runners_up]
    rej: tuple[int, ...] = ()
    if chosen is None:
        rej = tuple(c.region_id for c in ranked if c.region_id not in ups)[:rejected]
    sites = ((chosen,) if chosen is not None else ()) + ups + rej
    near: list[int] = []
    if assessment is not None:
        verdicts = {v.id: v for v in assessment.verdicts}
        region_ids = {r.id for r in assessment.graph.regions}
        for rid in sites:
            if rid in verdicts:
                near += [n for n in _named_neighbours(verdicts[rid], region_ids)[:hazards_per_site]
                         if n not in near and n not in sites]
    return Focus(chosen=chosen, runners_up=ups, rejected=rej, hazards=tuple(near))


def md_escape(text: str) -> str:
    """Text safe inside a markdown list item: no emphasis or table syntax from rule names like r_a_b."""
    for ch in ("\\", "*", "_", "`", "|", "<", ">", "#", "["):
        text = text.replace(ch, "\\" + ch)
    return text


_MARK: Final[dict[str, str]] = {"safe": "SAFE", "kept": "HAZARD (kept)", "discharged": "DISCHARGED"}


def discharged_any(answer: WhyAnswer) -> bool:
    return any(c.status == "discharged" for c in answer.hazard_proofs)


def _p(x: float | None) -> str:
    # each probability of an answer is optional on the wire: one missing is said, not a crash
    return "?" if x is None else f"{x:.2f}"


def why_markdown(answer: WhyAnswer) -> list[str]:
    """The ranker's why / why-not answer as markdown lines: its verdict, the gate, and every proof
    with what became of it (a discharged proximity proof with the measured clearance in metres)."""
    a = answer
    if not a.found:
        return [f"- {md_escape(line)}" for line in a.lines[:2]]
    out: list[str] = []
    head = a.lines[0] if a.lines else f"region {a.region_id}: {a.verdict}"
    out.append(f"- {md_escape(head)}")
    if a.hazard is not None:
        own = f", **{a.own_hazard:.2f} its own** after discharging" if a.own_hazard is not None and discharged_any(a) else ""
        out.append(f"- reasoner: P(hazard) {a.hazard:.2f} as a region{own}; P(safe) {_p(a.safe)}; "
                   f"P(landable) {_p(a.landable)}")
    gate = "passed" if a.gate_passed else "failed"
    out.append(f"- gate: seen in {a.frames_present} of {a.frames_window} frames, {gate}")
    out += [f"- failed: {md_escape(t)}" for t in a.failures]
    if a.clearance_m is not None:
        out.append(f"- clearance {a.clearance_m:.1f} m at the touchdown point"
                   + (f" (largest in the region {a.max_clearance_m:.1f} m)" if a.max_clearance_m is not None else ""))
    if a.terms:
        terms = " + ".join(f"{k} {v:.2f}" for k, v in sorted(a.terms.items(), key=lambda kv: -kv[1]) if v > 0)
        out.append(f"- score {a.score:.2f} = {terms}")
    for c in a.hazard_proofs:
        out.append(f"- **{_MARK[c.status]}** hazard {md_escape(c.text)}")
        if c.status == "discharged":
            metres = f"**{c.clearance_m:.1f} m**" if c.clearance_m is not None else "not measured"
            need = f", need {c.required_m:.1f} m" if c.required_m is not None else ""
            who = f" from r{c.neighbour}" if c.neighbour is not None else ""
            out.append(f"    - clearance {metres}{who}{need}: {md_escape(c.how)}")
        elif c.how:
            out.append(f"    - {md_escape(c.how)}")
    for c in a.safe_proofs[:2]:
        out.append(f"- **SAFE** proof {md_escape(c.text)}")
    return out
