"""SIL metrics after the seed paper (docs/DESIGN.md#evaluation): Land, Safe, Succ and MOD.

A method gives one touchdown pixel (x, y) in image px of the final frame, or none.

* Land  -- it gave one.
* Safe  -- the pixel lies in the ground-truth safe zone (`scenario.safe_mask`).
* Succ  -- safe scenarios / scenarios; a scenario counts as safe (landed) when the strict majority
  of its runs are safe (landed): 3 of 5.
* MOD   -- Euclidean distance in px from the touchdown pixel to the nearest ground-truth obstacle
  boundary pixel (`scenario.obstacle_boundary`), reported as median and 20th percentile over the
  successful (safe) runs of all scenarios.

Pixel convention: integer (col, row) is the centre of a pixel, so a float touchdown (x, y) falls in
pixel (floor(x + 0.5), floor(y + 0.5)); a point outside the image is never safe. Pure numpy.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

__all__ = [
    "RunOutcome",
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
    """

    method: str
    scenario: int
    run: int
    family: str
    touchdown_px: tuple[float, float] | None
    land: bool
    safe: bool
    mod_px: float | None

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


def score_run(method: str, scenario: int, run: int, family: str, touchdown_px: tuple[float, float] | None,
              safe_mask: np.ndarray, boundary: np.ndarray) -> RunOutcome:
    """Scores one touchdown pixel against one scenario's ground truth (final frame, image px)."""
    if touchdown_px is None:
        return RunOutcome(method, scenario, run, family, None, False, False, None)
    tp = (float(touchdown_px[0]), float(touchdown_px[1]))
    return RunOutcome(method, scenario, run, family, tp, True, is_safe(safe_mask, tp), mod_px(boundary, tp))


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
    }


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
