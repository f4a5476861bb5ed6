"""Which part of a region's P(hazard) the ranker checks itself, and which part it must gate on.

The rule set blames a region for what is near it (`r_hazard_near_person(x) = ... close(x, y),
living(y)`): region-level proximity, so one bicycle at the edge of a 100 m2 plaza tile makes the
whole tile hazardous. The ranker measures that very thing at pixel level: the touchdown disk keeps
`min_clearance_m` from every pixel outside the region (neighbour y included), plus a margin from
things that move. A proof whose rule is a proximity rule and which names the neighbour y through a
relation fact (`near_to(x, y)`, `contain(x, y)`) is therefore *discharged* by the geometry, and
the gate (Eq. 1) uses the probability of the remaining proofs: the hazard that is the region's own
(rough, unstable, moving itself, inside vegetation) or that the ranker cannot check. Proofs of the
`geometric_rules` (too small, irregular shape) are discharged too: they ask whether there is room
to land, which the ranker's disk test measures directly.

Under `topkproofs` a tuple's probability is the weighted model count of its retained proofs, so
the residual is computed the same way: exact inclusion-exclusion over the kept proofs, with the
facts independent except the class facts of one region, which are mutually exclusive.
Caveat: with k proofs per tuple the reasoner may have dropped intrinsic proofs weaker than the k
proximity proofs it kept; the residual cannot see those (see services/ranker/README.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

from nsl_schemas.messages import Proof, RegionVerdict
from nsl_schemas.taxonomy import CLASS_NAMES, DYNAMIC

__all__ = ["HazardSource", "LocalisedHazard", "localise", "dnf_probability", "proof_neighbour"]

_CLASS_PREDS = frozenset(CLASS_NAMES)
_DYNAMIC_PREDS = frozenset(CLASS_NAMES[c] for c in DYNAMIC)


@dataclass(frozen=True)
class HazardSource:
    """A neighbour a discharged proof blamed: the ranker keeps the touchdown disk clear of it."""

    region_id: int
    rule: str
    moving: bool  # a person, dog, vehicle or anything `is_moving`: keep an extra margin


@dataclass(frozen=True)
class LocalisedHazard:
    residual: float  # P(hazard) of the proofs the geometry does not discharge
    sources: tuple[HazardSource, ...]
    kept: tuple[Proof, ...]
    discharged: tuple[Proof, ...]


def _literal_key(f) -> tuple:
    return (f.pred, tuple(f.args))


def _conjunction_probability(proofs: tuple[Proof, ...]) -> float:
    """P(all proofs hold) with independent facts and exclusive class facts per region."""
    lits: dict[tuple, tuple[bool, float]] = {}
    for pr in proofs:
        for f in pr.facts:
            key = _literal_key(f)
            prev = lits.get(key)
            if prev is not None and prev[0] != f.negated:
                return 0.0  # a fact and its negation
            lits[key] = (f.negated, float(f.p))
    prob = 1.0
    groups: dict[tuple, list[tuple[str, bool, float]]] = {}
    for (pred, args), (neg, p) in lits.items():
        if pred in _CLASS_PREDS and len(args) == 1:
            groups.setdefault(args, []).append((pred, neg, p))
        else:
            prob *= (1.0 - p) if neg else p
    for members in groups.values():
        pos = [m for m in members if not m[1]]
        if len(pos) > 1:
            return 0.0  # one region, two classes
        if pos:
            prob *= pos[0][2]  # the positive class excludes every negated one
        else:
            prob *= max(0.0, 1.0 - sum(m[2] for m in members))
    return prob


def dnf_probability(proofs: list[Proof] | tuple[Proof, ...]) -> float:
    """Exact probability of the disjunction of `proofs` (inclusion-exclusion; k is small)."""
    proofs = tuple(proofs)
    if not proofs:
        return 0.0
    if len(proofs) > 12:
        raise ValueError(f"inclusion-exclusion over {len(proofs)} proofs is too expensive (max 12)")
    total = 0.0
    for n in range(1, len(proofs) + 1):
        sign = 1.0 if n % 2 else -1.0
        for subset in combinations(proofs, n):
            total += sign * _conjunction_probability(subset)
    return min(1.0, max(0.0, total))


def proof_neighbour(proof: Proof, region_id: int, relations: frozenset[str]) -> int | None:
    """The neighbour y a proximity proof is about: the `rel(region_id, y)` fact it used, if any."""
    for f in proof.facts:
        if f.pred in relations and not f.negated and len(f.args) == 2 and f.args[0] == region_id \
                and f.args[1] != region_id:
            return int(f.args[1])
    return None


def localise(verdict: RegionVerdict, proximity_rules: frozenset[str], relations: frozenset[str],
             geometric_rules: frozenset[str] = frozenset()) -> LocalisedHazard:
    """Split a verdict's hazard proofs into discharged and kept.

    Discharged: a proof of one of `proximity_rules` that names the neighbour it is about, or a
    proof of one of `geometric_rules` (too small, irregular shape: "is there room to land"),
    which the ranker's touchdown-disk test answers by measurement.
    """
    kept, discharged, sources = [], [], []
    for pr in verdict.hazard_proofs:
        if not geometric_rules.isdisjoint(pr.rules):
            discharged.append(pr)
            continue
        y = None if proximity_rules.isdisjoint(pr.rules) else proof_neighbour(pr, verdict.id, relations)
        if y is None:
            kept.append(pr)
            continue
        discharged.append(pr)
        moving = any(
            (f.pred in _DYNAMIC_PREDS or f.pred == "is_moving") and not f.negated and list(f.args) == [y]
            for f in pr.facts
        )
        sources.append(HazardSource(region_id=y, rule=next(r for r in pr.rules if r in proximity_rules), moving=moving))
    if not discharged:
        # Nothing to discharge (or no proofs at all, e.g. a provenance without them): as given.
        residual = float(verdict.hazard)
    else:
        residual = dnf_probability(kept)
    return LocalisedHazard(residual=residual, sources=tuple(sources), kept=tuple(kept), discharged=tuple(discharged))

