"""Relief evidence: a per-pixel P(not flat) map (slope over 10 deg or a step, docs/DESIGN.md#scene-graph)
turned into region statistics.

The cue comes from the segmenter's relief output (`SegmenterLabels.relief`, on its 1/4 grid) or,
for ground-truth perception, from the simulator's height map through `nsl_sim.relief`. Per region i
(cells c of the region on the work grid, P_c the cue there):

relief_fraction_i = mean over the region's cells of P_c        (the share of the region that is not flat)
relief_edge_i     = mean over the region's boundary cells of max P in their 3x3 neighbourhood
                    (how much of the region's outline runs along a step or a slope: a strip next to a kerb
                    has a high relief_edge and a low relief_fraction)

is_flat_surface multiplies the class prior by (1 - relief_fraction) (nsl_pssg.attributes); the
ranker keeps the touchdown disk off every cell with P >= 0.5 (the graph carries the map).
"""

from __future__ import annotations

import cv2
import numpy as np

from .regions import RegionSet

__all__ = ["check_relief", "relief_on_grid", "relief_stats"]


def check_relief(relief: np.ndarray) -> np.ndarray:
    """Validate an (h, w) P(not flat) map and return it as float32; raises ValueError naming the problem."""
    if not isinstance(relief, np.ndarray) or relief.ndim != 2:
        raise ValueError(f"relief must be an (h, w) array, got {getattr(relief, 'shape', type(relief).__name__)}")
    if relief.size == 0:
        raise ValueError(f"relief is empty: shape {relief.shape}")
    if relief.dtype.kind not in "fb":
        raise ValueError(f"relief must be float probabilities (or bool), got {relief.dtype}")
    r = relief.astype(np.float32, copy=False)
    if not np.all((r >= 0) & (r <= 1)):
        raise ValueError("relief must hold probabilities in [0, 1] (no NaN)")
    return r


def relief_on_grid(relief: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) float32 P(not flat) at `shape` = (h, w): unchanged when it already is; max-pooled onto a
    coarser grid (a thin kerb line must survive); nearest-upsampled onto a finer one."""
    h, w = int(shape[0]), int(shape[1])
    if relief.shape == (h, w):
        return relief
    rh, rw = relief.shape
    if rh >= h and rw >= w:
        rows = (np.arange(rh) * h) // rh
        cols = (np.arange(rw) * w) // rw
        out = np.zeros((h, w), np.float32)
        np.maximum.at(out, (rows[:, None], cols[None, :]), relief)
        return out
    return cv2.resize(relief, (w, h), interpolation=cv2.INTER_NEAREST)


def relief_stats(rs: RegionSet, relief_w: np.ndarray) -> dict[str, np.ndarray]:
    """(N,) relief_fraction and relief_edge (module docstring) from a (h, w) work-grid P(not flat) map."""
    N = rs.n
    if N == 0:
        return {"relief_fraction": np.zeros(0), "relief_edge": np.zeros(0)}
    idx = rs.rmap.ravel()
    cnt = np.maximum(np.bincount(idx, minlength=N + 1)[1:], 1)
    frac = np.bincount(idx, weights=relief_w.ravel(), minlength=N + 1)[1:] / cnt
    near = cv2.dilate(relief_w, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE)
    bidx = np.where(rs.boundary, rs.rmap, 0).ravel()
    bcnt = np.bincount(bidx, minlength=N + 1)[1:]
    edge = np.bincount(bidx, weights=near.ravel(), minlength=N + 1)[1:] / np.maximum(bcnt, 1)
    return {"relief_fraction": np.clip(frac, 0.0, 1.0), "relief_edge": np.clip(np.where(bcnt > 0, edge, frac), 0.0, 1.0)}
