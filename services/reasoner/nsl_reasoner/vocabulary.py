"""What a rule file may read: the predicates the bridge feeds from a PSSG graph, with meanings.

Names come from `nsl_schemas.taxonomy.CLASS_NAMES` and `nsl_schemas.vocab` (never re-declared
here); this module only adds what the lint and the drafting prompt need to say about them: arity,
the fact format the bridge emits (`nsl_reasoner.bridge.graph_facts`) and a one-line meaning taken
from how `nsl_pssg` computes each attribute and relation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from nsl_schemas.taxonomy import CLASS_NAMES, CLASSES
from nsl_schemas.vocab import ATTRIBUTES, RELATIONS, SYMMETRIC_RELATIONS

__all__ = ["InputPredicate", "INPUTS", "CERTAIN_INPUTS", "ATTRIBUTE_MEANINGS", "RELATION_MEANINGS",
           "input_predicate", "class_groups"]

# The certain (probability 1) facts `nsl_reasoner.bridge.graph_facts` adds for every region.
CERTAIN_INPUTS: Final[dict[str, tuple[int, str, str]]] = {
    "region": (1, "region(r)", "r is a region id of this frame's graph (PSSG tracking id, stable across frames)"),
    "area_m2": (2, "area_m2(r, a)", "a = floor(ground area of r in m2)"),
    "landable_pct": (2, "landable_pct(r, n)",
                     "n = round(100 * posterior mass of r on the landable classes paved_area, dirt, grass, gravel)"),
}

ATTRIBUTE_MEANINGS: Final[dict[str, str]] = {
    "is_large_area": "the region's ground area can hold the 2.0 m touchdown disk: 0.24 at 12.6 m2, 0.5 at 18.8 m2, "
                     "0.88 at 37.7 m2",
    "is_regular_shape": "compact outline (solidity, rectangularity, compactness): square 0.93, disk 0.87, "
                        "L-shape 0.38, ragged blob ~0",
    "is_flat_surface": "flat ground: class flatness prior x slope factor (0.5 at 10 degrees) or image texture",
    "is_stable_surface": "firm ground by class: paved 1.0, grass / gravel 0.9, dirt 0.85, roof 0.7, water 0",
    "is_moving": "a dynamic class (person, dog, car, bicycle) whose track moves faster than ~0.5 m/s after "
                 "ego-motion compensation; 0.5 x P(dynamic) for a track seen once",
    "is_smooth_surface": "smooth surface: class smoothness prior x low image texture (Sobel gradient)",
    "is_accessible": "not enclosed by hazards: falls as the hazard-enclosed share of its boundary passes 75 %",
}

RELATION_MEANINGS: Final[dict[str, str]] = {
    "above": "a lies above b in the image (smaller y); only for regions closer than 1 m",
    "below": "a lies below b in the image; only for regions closer than 1 m",
    "left": "a lies left of b in the image; only for regions closer than 1 m",
    "right": "a lies right of b in the image; only for regions closer than 1 m",
    "adjacent_to": "a and b share a boundary (0.5 at 0.25 m of shared edge)",
    "contain": "a encloses b (1.0 when b is topologically inside a, else by the share of b's boundary on a)",
    "on": "object a stands on support surface b",
    "near_to": "boundary gap: 0.98 touching, 0.79 at 2 m, 0.5 at 3 m, 0.02 at 6 m; every landable region gets "
               "near_to to every hazard region within 6.5 m; no fact = farther",
    "far_from": "1 - near_to (read a missing near_to as far; write `not near_to(x, y)` for 'far from')",
    "surrounded_by": "most of a's boundary (0.5 at 60 %) lies on b",
}


@dataclass(frozen=True)
class InputPredicate:
    """One predicate the bridge can feed. kind: class | attribute | relation | certain."""

    name: str
    arity: int
    kind: str
    form: str  # the fact as the bridge emits it
    meaning: str


def _build() -> dict[str, InputPredicate]:
    missing = [n for n in ATTRIBUTES if n not in ATTRIBUTE_MEANINGS] + [n for n in RELATIONS
                                                                        if n not in RELATION_MEANINGS]
    extra = [n for n in ATTRIBUTE_MEANINGS if n not in ATTRIBUTES] + [n for n in RELATION_MEANINGS
                                                                      if n not in RELATIONS]
    if missing or extra:  # the vocabulary changed: say so at import, not in a confusing prompt
        raise RuntimeError(f"workbench meanings out of date with nsl_schemas.vocab: missing {missing}, extra {extra}")
    out: dict[str, InputPredicate] = {}
    for c in CLASSES:
        tags = [t for t, on in (("landable", c.landable), ("hazard", c.hazard), ("dynamic", c.dynamic)) if on]
        out[c.name] = InputPredicate(c.name, 1, "class", f"p::{c.name}(r)",
                                     f"class posterior of r ({', '.join(tags) or 'neither landable nor hazard'})")
    for a in ATTRIBUTES:
        out[a] = InputPredicate(a, 1, "attribute", f"p::{a}(r)", ATTRIBUTE_MEANINGS[a])
    for r in RELATIONS:
        sym = " (symmetric)" if r in SYMMETRIC_RELATIONS else ""
        out[r] = InputPredicate(r, 2, "relation", f"p::{r}(a, b)", RELATION_MEANINGS[r] + sym)
    for name, (arity, form, meaning) in CERTAIN_INPUTS.items():
        out[name] = InputPredicate(name, arity, "certain", form, meaning)
    return out


INPUTS: Final[dict[str, InputPredicate]] = _build()


def input_predicate(name: str) -> InputPredicate | None:
    return INPUTS.get(name)


def class_groups() -> dict[str, list[str]]:
    """Class names by taxonomy flag: landable, hazard, dynamic, other."""
    groups: dict[str, list[str]] = {"landable": [], "hazard": [], "dynamic": [], "other": []}
    for c in CLASSES:
        if c.landable:
            groups["landable"].append(c.name)
        if c.hazard:
            groups["hazard"].append(c.name)
        if c.dynamic:
            groups["dynamic"].append(c.name)
        if not (c.landable or c.hazard):
            groups["other"].append(c.name)
    assert len(CLASS_NAMES) == len(CLASSES)
    return groups
