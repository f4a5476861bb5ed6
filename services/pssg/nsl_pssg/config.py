"""Configuration of the PSSG builder: every threshold and soft-threshold scale in one frozen dataclass.

Units: metres (m), square metres (m2), degrees (deg), metres per second (m/s); "work px" are pixels of
the builder's working resolution (the frame downsampled by `work_scale`). Per-class priors are keyed
by the taxonomy's class names and turned into (NUM_CLASSES,) arrays indexed by class id, so the
taxonomy stays the one place names and ids live.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from nsl_schemas.taxonomy import CLASS_ID, CLASSES, DYNAMIC, HAZARD, LANDABLE, NUM_CLASSES

__all__ = ["PssgConfig", "TrackerConfig", "class_table", "DEFAULT_PRIORS", "IS_LANDABLE", "IS_HAZARD", "IS_DYNAMIC"]


def _lut(ids: frozenset[int]) -> np.ndarray:
    m = np.zeros(256, dtype=bool)
    m[list(ids)] = True
    return m


# Class-id lookup tables (index with a uint8 class array): cheaper than np.isin per call.
IS_LANDABLE = _lut(LANDABLE)
IS_HAZARD = _lut(HAZARD)
IS_DYNAMIC = _lut(DYNAMIC)


# Per-class priors (0..1) used by the attribute and relation formulas (see nsl_pssg.attributes).
# stable:  the surface bears a landing drone (firm ground).
# flat:    the surface is level at landing-gear scale when nothing else is known.
# smooth:  the surface is free of small bumps / clutter when nothing else is known.
# support: things can stand on it (the `on` relation's lower side).
# object:  it is a thing standing on a surface rather than a surface (the `on` relation's upper side).
# Classes not named get 0.0.
#
# The landing surfaces (taxonomy.LANDABLE: paved_area, dirt, grass, gravel) are 1.0 in stable / flat /
# smooth: the class says what the ground is; whether this patch of it is rough or sloping is image
# evidence (texture, slope), which the attribute formulas multiply in. A prior below 1 here charged
# every dirt or gravel region a fixed hazard whatever the image showed (dirt 0.6 smooth made
# r_hazard_rough alone 0.4 > the safe mission's 0.3 gate, so no construction site was ever landable),
# and since the rules take stable, flat and smooth as independent facts, the class doubt was counted
# three times over on top of landable(x) (docs/RESULTS.md#what-changed-in-the-second-session).
DEFAULT_PRIORS: dict[str, dict[str, float]] = {
    "stable": {
        "unlabeled": 0.3, "paved_area": 1.0, "dirt": 1.0, "grass": 1.0, "gravel": 1.0, "rocks": 0.4,
        "vegetation": 0.2, "roof": 0.7, "wall": 0.3, "window": 0.1, "door": 0.2, "car": 0.2, "obstacle": 0.2,
    },
    "flat": {
        "unlabeled": 0.4, "paved_area": 1.0, "dirt": 1.0, "grass": 1.0, "gravel": 1.0, "water": 0.9,
        "rocks": 0.2, "pool": 0.95, "vegetation": 0.3, "roof": 0.6, "wall": 0.3, "window": 0.5, "door": 0.5,
        "fence": 0.1, "person": 0.1, "dog": 0.1, "car": 0.4, "bicycle": 0.1, "tree": 0.05, "obstacle": 0.2,
    },
    "smooth": {
        "unlabeled": 0.4, "paved_area": 1.0, "dirt": 1.0, "grass": 1.0, "gravel": 1.0, "water": 0.9,
        "rocks": 0.1, "pool": 0.95, "vegetation": 0.2, "roof": 0.7, "wall": 0.5, "window": 0.8, "door": 0.6,
        "fence": 0.1, "person": 0.3, "dog": 0.3, "car": 0.7, "bicycle": 0.2, "tree": 0.1, "obstacle": 0.3,
    },
    "support": {
        "unlabeled": 0.5, "paved_area": 1.0, "dirt": 1.0, "grass": 1.0, "gravel": 1.0, "roof": 1.0,
        "rocks": 0.6, "water": 0.3, "pool": 0.3, "vegetation": 0.3,
    },
    "object": {
        "unlabeled": 0.3, "person": 1.0, "dog": 1.0, "car": 1.0, "bicycle": 1.0, "obstacle": 1.0, "tree": 0.8,
        "rocks": 0.5, "vegetation": 0.5, "fence": 0.5, "wall": 0.3,
    },
}


def class_table(values: dict[str, float], default: float = 0.0) -> np.ndarray:
    """{class name: value} -> (NUM_CLASSES,) float64 indexed by class id; unknown names raise KeyError."""
    out = np.full(NUM_CLASSES, default, dtype=np.float64)
    for name, v in values.items():
        if name not in CLASS_ID:
            raise KeyError(f"unknown class {name!r} in a PSSG prior table; known: {', '.join(c.name for c in CLASSES)}")
        out[CLASS_ID[name]] = float(v)
    return out


def _mask(ids: frozenset[int]) -> np.ndarray:
    m = np.zeros(NUM_CLASSES, dtype=np.float64)
    m[list(ids)] = 1.0
    return m


@dataclass(frozen=True)
class TrackerConfig:
    """Region tracking across frames (nsl_pssg.tracking)."""

    min_iou: float = 0.3  # overlap matching: mutual best pair needs at least this IoU
    part_of_child: float = 0.5  # split / merge: a piece counts when >= this fraction of it lies in the other region
    part_of_parent: float = 0.15  # ... and it covers >= this fraction of the other region
    gate_m: float = 3.0  # centroid fallback for unmatched regions (moving objects): max distance after ego-motion
    area_ratio: float = 3.0  # centroid fallback: areas within this factor of each other (small blobs flicker)
    ambiguity_ratio: float = 0.6  # centroid fallback: nearest candidate <= this x the second nearest
    window: int = 5  # frames of attribute smoothing and of displacement history
    frame_dt_s: float = 0.5  # time between frames when stamps do not tell (nsl_sim.FRAME_DT_S)
    max_pairs: int = 4_000_000  # dense overlap histogram up to this many (prev, cur) bins, sparse above
    ransac_px: float = 3.0  # ego-motion RANSAC inlier threshold, work px
    min_shift_response: float = 0.1  # phase-correlation peak below this: no global shift
    rematch_fraction: float = 0.6  # fewer anchors matched than this fraction: match again via the homography
    max_ego_residual_px: float = 1.0  # median anchor residual (px) above which the ego-motion is not trusted


@dataclass(frozen=True)
class PssgConfig:
    """All knobs of `PssgBuilder`; the defaults are the documented formulas' constants."""

    # -- regions ----------------------------------------------------------------------------------
    # Frame px per work px: regions are built at (H/s, W/s). 4 = the segmenter's own resolution (its
    # posteriors are 1/4 of its input, its labels an upsampling of them); 1 or 2 for fine ground truth.
    work_scale: int = 4
    # The region map in the message: "work" sends the work grid itself when it divides the frame
    # exactly (the frame-size map only repeats each cell s x s times: 16x the bytes to publish,
    # decode and distance-transform downstream); "frame" upsamples it to the frame. Centroids and
    # bboxes are frame px either way.
    map_resolution: Literal["work", "frame"] = "work"
    downsample: Literal["priority", "nearest"] = "priority"  # priority: hazards win a block (conservative)
    min_area_m2: float = 0.5  # smaller components are absorbed into a neighbour ...
    min_area_m2_hazard: float = 0.25  # ... except hazard classes, kept down to this ...
    min_area_m2_dynamic: float = 0.08  # ... and people, dogs, cars, bicycles down to this (a person is ~0.2 m2)
    absorb_small: bool = True  # absorbed (True) or left as region_map 0 = no region (False)
    split_classes: frozenset[int] = LANDABLE  # classes whose oversized components are cut into tiles
    split_area_m2: float = 200.0  # components larger than this are split ...
    tile_area_m2: float = 100.0  # ... into a grid of tiles of about this area
    sliver_fraction: float = 0.3  # tile pieces under this fraction of a tile join a neighbouring piece
    max_regions: int = 65535  # region_map is uint16; the smallest regions beyond this are dropped
    shape_min_m2: float = 1.0  # smaller regions get box-based shape descriptors (no hull) ...
    hull_classes: frozenset[int] = LANDABLE  # ... and so do regions of other classes (hazards: their shape
    # does not decide a landing; frozenset(range(NUM_CLASSES)) for hull descriptors everywhere)
    # -- attributes -------------------------------------------------------------------------------
    clearance_radius_m: float = 2.0  # the safe zone's disk radius (docs/DESIGN.md#safe-zone); footprint = pi r^2
    large_factor: float = 1.5  # is_large_area is 0.5 at large_factor * footprint ...
    large_log_scale: float = 0.35  # ... logistic in ln(area) with this scale
    regular_weights: tuple[float, float, float] = (0.5, 0.3, 0.2)  # solidity, rectangularity, compactness
    regular_q0: float = 0.8
    regular_scale: float = 0.06
    texture_g0: float = 18.0  # rgb: mean Sobel gradient (grey levels / work px) where smoothness halves (sim grass ~7)
    texture_scale: float = 4.0
    entropy_weight: float = 0.5  # no rgb: texture factor = 1 - entropy_weight * normalised entropy
    max_slope_deg: float = 10.0  # the safe zone's slope limit (height map given)
    slope_scale_deg: float = 2.0
    moving_v0_mps: float = 0.8  # is_moving: logistic in speed (walking is 1-1.5 m/s)
    moving_scale_mps: float = 0.2
    moving_prior: float = 0.5  # is_moving without a motion history (times P(dynamic class))
    jitter_px: float = 1.0  # work px of centroid jitter not counted as motion
    access_e0: float = 0.6  # is_accessible: 1 - logistic in the hazard-enclosed boundary fraction
    access_scale: float = 0.08
    # -- relations --------------------------------------------------------------------------------
    prob_floor: float = 0.05  # relations below this probability are not emitted (near_to: see near_emit_m)
    near_sources: Literal["landable", "all"] = "landable"  # regions whose distance field finds near pairs
    relation_scope: Literal["landable", "all"] = "landable"  # near / far / directions: landable vs non-landable
    near_d0_m: float = 3.0  # near_to = sigmoid((near_d0 - gap) / near_scale); far_from = 1 - near_to
    near_scale_m: float = 0.75
    near_emit_m: float = 6.5  # distance search radius: every pair with gap <= this gets near_to / far_from
    direction_radius_m: float = 1.0  # left / right / above / below only for pairs with gap <= this
    direction_scale_m: float = 1.0  # left / right / above / below: logistic in centroid offset (m)
    adjacent_l0_m: float = 0.25  # adjacent_to = sigmoid((shared boundary - l0) / scale)
    adjacent_scale_m: float = 0.1
    surround_f0: float = 0.6  # surrounded_by(a, b) = sigmoid((f_ab - f0) / scale), f_ab: a's boundary on b
    surround_scale: float = 0.08
    contain_f0: float = 0.85  # contain(b, a) soft part for neighbours; 1.0 when b topologically encloses a
    contain_scale: float = 0.04
    on_f0: float = 0.4  # on(a, b) = object(a) support(b) sigmoid((f_ab - f0) / scale)
    on_scale: float = 0.1
    # -- tracking ---------------------------------------------------------------------------------
    track: bool = True
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    priors: dict[str, dict[str, float]] = field(default_factory=lambda: {k: dict(v) for k, v in DEFAULT_PRIORS.items()})

    def __post_init__(self) -> None:
        if int(self.work_scale) != self.work_scale or self.work_scale < 1:
            raise ValueError(f"work_scale must be a positive integer, got {self.work_scale}")
        if self.downsample not in ("priority", "nearest"):
            raise ValueError(f"downsample must be 'priority' or 'nearest', got {self.downsample!r}")
        if self.map_resolution not in ("work", "frame"):
            raise ValueError(f"map_resolution must be 'work' or 'frame', got {self.map_resolution!r}")
        if self.near_sources not in ("landable", "all"):
            raise ValueError(f"near_sources must be 'landable' or 'all', got {self.near_sources!r}")
        if self.relation_scope not in ("landable", "all"):
            raise ValueError(f"relation_scope must be 'landable' or 'all', got {self.relation_scope!r}")
        if not 0.0 <= self.prob_floor < 0.5:
            raise ValueError(f"prob_floor must be in [0, 0.5), got {self.prob_floor}")
        if not 1 <= self.max_regions <= 65535:
            raise ValueError(f"max_regions must be in [1, 65535] (region_map is uint16), got {self.max_regions}")
        for name in ("stable", "flat", "smooth", "support", "object"):
            if name not in self.priors:
                raise ValueError(f"priors lacks the {name!r} table")
        tables = {name: class_table(self.priors[name]) for name in ("stable", "flat", "smooth", "support", "object")}
        object.__setattr__(self, "_tables", tables)

    # Derived constants (not fields: they follow from the fields above).
    @property
    def footprint_m2(self) -> float:
        return math.pi * self.clearance_radius_m**2

    def table(self, name: str) -> np.ndarray:
        """(NUM_CLASSES,) prior table by name: stable, flat, smooth, support, object."""
        return self._tables[name]  # type: ignore[attr-defined]

    @property
    def hazard_mask(self) -> np.ndarray:
        return _mask(HAZARD)

    @property
    def landable_mask(self) -> np.ndarray:
        return _mask(LANDABLE)

    @property
    def dynamic_mask(self) -> np.ndarray:
        return _mask(DYNAMIC)
