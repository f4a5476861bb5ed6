"""The 20-class Semantic Drone Dataset taxonomy: the one place class ids, names and colours live.

Ids are the index in `CLASSES`; the model's output channels, the simulator's label maps and the
rule set's unary predicates all use these ids and names. Colours follow the Semantic Drone
Dataset's `class_dict.csv` so overlays look like the dataset people know.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np

__all__ = [
    "ClassInfo",
    "CLASSES",
    "NUM_CLASSES",
    "CLASS_NAMES",
    "CLASS_ID",
    "LANDABLE",
    "HAZARD",
    "DYNAMIC",
    "STRUCTURE",
    "PALETTE",
    "class_id",
    "colorize",
]


@dataclass(frozen=True)
class ClassInfo:
    id: int
    name: str
    color: tuple[int, int, int]  # RGB, 0..255
    landable: bool  # a surface a drone may touch down on (docs/DESIGN.md#safe-zone)
    hazard: bool  # must be at least 2 m from a touchdown point (docs/DESIGN.md#safe-zone)
    dynamic: bool  # can move between frames


def _c(i: int, name: str, rgb: tuple[int, int, int], *, landable=False, hazard=False, dynamic=False) -> ClassInfo:
    return ClassInfo(i, name, rgb, landable, hazard, dynamic)


CLASSES: Final[tuple[ClassInfo, ...]] = (
    _c(0, "unlabeled", (0, 0, 0)),
    _c(1, "paved_area", (128, 64, 128), landable=True),
    _c(2, "dirt", (130, 76, 0), landable=True),
    _c(3, "grass", (0, 102, 0), landable=True),
    _c(4, "gravel", (112, 103, 87), landable=True),
    _c(5, "water", (28, 42, 168), hazard=True),
    _c(6, "rocks", (48, 41, 30), hazard=True),
    _c(7, "pool", (0, 50, 89), hazard=True),
    _c(8, "vegetation", (107, 142, 35), hazard=True),
    _c(9, "roof", (70, 70, 70), hazard=True),
    _c(10, "wall", (102, 102, 156), hazard=True),
    _c(11, "window", (254, 228, 12), hazard=True),
    _c(12, "door", (254, 148, 12), hazard=True),
    _c(13, "fence", (190, 153, 153), hazard=True),
    _c(14, "person", (255, 22, 96), hazard=True, dynamic=True),
    _c(15, "dog", (102, 51, 0), hazard=True, dynamic=True),
    _c(16, "car", (9, 143, 150), hazard=True, dynamic=True),
    _c(17, "bicycle", (119, 11, 32), hazard=True, dynamic=True),
    _c(18, "tree", (51, 51, 0), hazard=True),
    _c(19, "obstacle", (2, 135, 115), hazard=True),
)

NUM_CLASSES: Final[int] = len(CLASSES)
CLASS_NAMES: Final[tuple[str, ...]] = tuple(c.name for c in CLASSES)
CLASS_ID: Final[dict[str, int]] = {c.name: c.id for c in CLASSES}
LANDABLE: Final[frozenset[int]] = frozenset(c.id for c in CLASSES if c.landable)
HAZARD: Final[frozenset[int]] = frozenset(c.id for c in CLASSES if c.hazard)
DYNAMIC: Final[frozenset[int]] = frozenset(c.id for c in CLASSES if c.dynamic)
# Parts of buildings: the simulator draws them together and the rules treat them alike.
STRUCTURE: Final[frozenset[int]] = frozenset(CLASS_ID[n] for n in ("roof", "wall", "window", "door"))
PALETTE: Final[np.ndarray] = np.array([c.color for c in CLASSES], dtype=np.uint8)  # (20, 3) RGB


def class_id(name: str) -> int:
    """Id of a class by name; raises KeyError naming the valid names."""
    try:
        return CLASS_ID[name]
    except KeyError:
        raise KeyError(f"unknown class {name!r}; known: {', '.join(CLASS_NAMES)}") from None


def colorize(labels: np.ndarray) -> np.ndarray:
    """(H, W) integer class map -> (H, W, 3) uint8 RGB image in the taxonomy colours."""
    if labels.ndim != 2:
        raise ValueError(f"labels must be (H, W), got shape {labels.shape}")
    return PALETTE[np.clip(labels, 0, NUM_CLASSES - 1).astype(np.intp)]
