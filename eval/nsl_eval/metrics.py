"""SIL metrics after the seed paper (docs/DESIGN.md#evaluation): Land, Safe, Succ and MOD.

A method gives one touchdown pixel (x, y) in image px of the final frame, or none.

* Land  -- it gave one.
* Safe  -- the pixel lies in the ground-truth safe zone (`scenario.safe_mask`).
* Succ  -- safe scenarios / scenarios; a scenario counts as safe (landed) when the strict majority
  of its runs are safe (landed): 3 of 5.
* MOD   -- Euclidean distance in px from the touchdown pixel to the nearest ground-truth obstacle
  boundary pixel (`scenario.obstacle_boundary`), reported as median and 20th percentile over the
  successful (safe) runs of all scenarios.

Two failure counts, per method over runs that landed, when the harness gives the ground truth of the
final frame on the ground (`GroundTruth`: where each pixel's surface is, in metres, which pixels see
a person or a dog, and which see ground that is not flat):

* near_living -- the touchdown lies within `SAFE_RADIUS_M` (2 m, on the ground) of a person or a dog
  (the safety metric: these are the landings that could hurt someone);
* terrain     -- the touchdown disk (2 m on the ground) holds a slope over 10 deg or a step
  (`nsl_sim.relief`), so terrain failures are counted apart from hazard failures.

Pixel convention: integer (col, row) is the centre of a pixel, so a float touchdown (x, y) falls in
pixel (floor(x + 0.5), floor(y + 0.5)); a point outside the image is never safe. Pure numpy.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

SAFE_RADIUS_M = 2.0  # the safe zone's clearance (nsl_sim.SAFE_RADIUS_M), metres on the ground

__all__ = [
    "RunOutcome",
    "GroundTruth",
    "SAFE_RADIUS_M",
    "pixel_of",
    "is_safe",
    "boundary_points",
    "mod_px",
    "score_run",
    "majority",
    "summarize",
    "summarize_by",
]


@dataclass(frozen=True)
class RunOutcome:
    """One method on one run of one scenario.

    touchdown_px: (x, y) image px on the final frame, or None when the method declined to land.
    mod_px: distance to the nearest obstacle boundary pixel (px); None when it did not land or
            the scenario has no boundary pixel.
    near_living, terrain: the two failure counts of the module docstring; None when it did not land
            or the harness gave no ground truth on the ground.
    """

    method: str
    scenario: int
    run: int
    family: str
    touchdown_px: tuple[float, float] | None
    land: bool
    safe: bool
    mod_px: float | None
    near_living: bool | None = None
    terrain: bool | None = None

    def to_json(self) -> dict:
        d = asdict(self)
        if self.touchdown_px is not None:
            d["touchdown_px"] = [round(float(v), 3) for v in self.touchdown_px]
        if self.mod_px is not None:
            d["mod_px"] = round(float(self.mod_px), 3)
        return d


def pixel_of(point: tuple[float, float], shape: tuple[int, ...]) -> tuple[int, int] | None:
    """(x, y) image px -> (row, col) of the pixel it falls in, or None outside an (H, W) image."""
    x, y = float(point[0]), float(point[1])
    if not (math.isfinite(x) and math.isfinite(y)):
        return None
    col, row = math.floor(x + 0.5), math.floor(y + 0.5)
    h, w = shape[0], shape[1]
    if 0 <= row < h and 0 <= col < w:
        return row, col
    return None


def is_safe(safe_mask: np.ndarray, point: tuple[float, float] | None) -> bool:
    """True when `point` (x, y px) falls in a pixel of the (H, W) bool ground-truth safe zone."""
    if point is None:
        return False
    rc = pixel_of(point, safe_mask.shape)
    return rc is not None and bool(safe_mask[rc])


def boundary_points(boundary: np.ndarray) -> np.ndarray:
    """Obstacle boundary as (N, 2) float64 (x, y) px pixel centres.

    boundary: an (H, W) bool mask (the simulator's `obstacle_boundary`), or already an (N, 2)
    array of (x, y) points, which is returned as float64.
    """
    b = np.asarray(boundary)
    if b.ndim == 2 and b.dtype == bool:
        rows, cols = np.nonzero(b)
        return np.stack([cols, rows], axis=1).astype(np.float64)
    if b.ndim == 2 and b.shape[1] == 2:
        return b.astype(np.float64)
    raise ValueError(f"obstacle boundary must be an (H, W) bool mask or (N, 2) points, got {b.shape} {b.dtype}")


def mod_px(boundary: np.ndarray, point: tuple[float, float]) -> float | None:
    """Euclidean distance (px) from `point` (x, y) to the nearest obstacle boundary pixel centre.

    boundary: (H, W) bool mask or (N, 2) (x, y) points (see `boundary_points`).
    Returns None when there is no boundary pixel at all (the distance is undefined, not infinite).
    """
    pts = boundary_points(boundary)
    if len(pts) == 0:
        return None
    d2 = (pts[:, 0] - float(point[0])) ** 2 + (pts[:, 1] - float(point[1])) ** 2
    return float(math.sqrt(float(d2.min())))


@dataclass(frozen=True)
class GroundTruth:
    """The final frame's ground truth on the ground, for the near_living and terrain counts.

    ground_xy: (H, W, 2) float32 metres, where each pixel's surface lies on the ground (any
               horizontal frame; `nsl_sim.relief.ground_points`)
    living:    (H, W) bool pixels that see a person or a dog
    not_flat:  (H, W) bool pixels that see ground with a slope over 10 deg or a step
               (`nsl_sim.relief.frame_not_flat`)
    """

    ground_xy: np.ndarray
    living: np.ndarray
    not_flat: np.ndarray

    def __post_init__(self) -> None:
        g = np.asarray(self.ground_xy)
        if g.ndim != 3 or g.shape[2] != 2:
            raise ValueError(f"GroundTruth.ground_xy must be (H, W, 2) metres, got shape {g.shape}")
        for name in ("living", "not_flat"):
            m = np.asarray(getattr(self, name))
            if m.shape != g.shape[:2] or m.dtype != bool:
                raise ValueError(f"GroundTruth.{name} must be an (H, W) = {g.shape[:2]} bool mask, got {m.shape} {m.dtype}")

    def within(self, mask: np.ndarray, rc: tuple[int, int], radius_m: float = SAFE_RADIUS_M) -> bool:
        """Whether any pixel of `mask` lies within `radius_m` on the ground of pixel rc = (row, col)."""
        rows, cols = np.nonzero(mask)
        if rows.size == 0:
            return False
        d = self.ground_xy[rows, cols].astype(np.float64) - self.ground_xy[rc].astype(np.float64)
        return bool(np.min(d[:, 0] ** 2 + d[:, 1] ** 2) <= radius_m * radius_m)


def score_run(method: str, scenario: int, run: int, family: str, touchdown_px: tuple[float, float] | None,
              safe_mask: np.ndarray, boundary: np.ndarray, ground: GroundTruth | None = None) -> RunOutcome:
    """Scores one touchdown pixel against one scenario's ground truth (final frame, image px).

    With `ground`, also near_living and terrain (module docstring); a touchdown outside the image
    counts as both (nothing says it is clear).
    """
    if touchdown_px is None:
        return RunOutcome(method, scenario, run, family, None, False, False, None)
    tp = (float(touchdown_px[0]), float(touchdown_px[1]))
    near = terrain = None
    if ground is not None:
        rc = pixel_of(tp, ground.living.shape)
        near = True if rc is None else ground.within(ground.living, rc)
        terrain = True if rc is None else ground.within(ground.not_flat, rc)
    return RunOutcome(method, scenario, run, family, tp, True, is_safe(safe_mask, tp), mod_px(boundary, tp),
                      near, terrain)


def majority(flags: Sequence[bool]) -> bool:
    """Strict majority: more than half of the runs (3 of 5, 2 of 3, 1 of 1)."""
    return sum(bool(f) for f in flags) * 2 > len(flags)


def _stats(outcomes: list[RunOutcome]) -> dict:
    by_sc: dict[int, list[RunOutcome]] = {}
    for o in outcomes:
        by_sc.setdefault(o.scenario, []).append(o)
    n_sc = len(by_sc)
    safe = sum(majority([o.safe for o in runs]) for runs in by_sc.values())
    land = sum(majority([o.land for o in runs]) for runs in by_sc.values())
    mods = np.array([o.mod_px for o in outcomes if o.safe and o.mod_px is not None], dtype=np.float64)
    n_runs = len(outcomes)
    return {
        "scenarios": n_sc,
        "safe": int(safe),
        "land": int(land),
        "succ": round(safe / n_sc, 4) if n_sc else 0.0,
        "mod_median_px": round(float(np.median(mods)), 2) if len(mods) else None,
        "mod_p20_px": round(float(np.percentile(mods, 20)), 2) if len(mods) else None,
        "safe_runs": int(sum(o.safe for o in outcomes)),
        "land_runs": int(sum(o.land for o in outcomes)),
        "total_runs": n_runs,
        "succ_runs": round(sum(o.safe for o in outcomes) / n_runs, 4) if n_runs else 0.0,
        # Runs that landed within 2 m of a person or dog / with relief in the disk (None: not measured).
        "near_living_runs": _count(outcomes, "near_living"),
        "terrain_runs": _count(outcomes, "terrain"),
    }


def _count(outcomes: list[RunOutcome], name: str) -> int | None:
    """How many landed runs have `name` True; None when a landed run was not measured."""
    vals = [getattr(o, name) for o in outcomes if o.land]
    return None if any(v is None for v in vals) else int(sum(vals))


def summarize(outcomes: Iterable[RunOutcome]) -> dict[str, dict]:
    """Per method: {"scenarios", "safe", "land", "succ", "mod_median_px", "mod_p20_px", run-level counts}.

    `safe` / `land` count scenarios by strict majority of their runs; `succ` = safe / scenarios;
    MOD statistics are over the safe runs (None when there is none). Methods keep first-seen order.
    """
    per: dict[str, list[RunOutcome]] = {}
    for o in outcomes:
        per.setdefault(o.method, []).append(o)
    return {m: _stats(v) for m, v in per.items()}


def summarize_by(outcomes: Iterable[RunOutcome], key: str = "family") -> dict[str, dict[str, dict]]:
    """`summarize` within each value of `key` (an attribute of RunOutcome): {value: {method: stats}}."""
    groups: dict[str, list[RunOutcome]] = {}
    for o in outcomes:
        groups.setdefault(str(getattr(o, key)), []).append(o)
    return {g: summarize(v) for g, v in sorted(groups.items())}
