"""PSSG vocabulary (docs/DESIGN.md#scene-graph): attribute and relation names as the rule set spells them."""

from __future__ import annotations

from typing import Final

__all__ = ["ATTRIBUTES", "RELATIONS", "SYMMETRIC_RELATIONS", "INVERSE_RELATIONS"]

ATTRIBUTES: Final[tuple[str, ...]] = (
    "is_large_area",
    "is_regular_shape",
    "is_flat_surface",
    "is_stable_surface",
    "is_moving",
    "is_smooth_surface",
    "is_accessible",
)

RELATIONS: Final[tuple[str, ...]] = (
    "above",
    "below",
    "left",
    "right",
    "adjacent_to",
    "contain",
    "on",
    "near_to",
    "far_from",
    "surrounded_by",
)

SYMMETRIC_RELATIONS: Final[frozenset[str]] = frozenset({"adjacent_to", "near_to", "far_from"})
INVERSE_RELATIONS: Final[dict[str, str]] = {"above": "below", "below": "above", "left": "right", "right": "left"}
