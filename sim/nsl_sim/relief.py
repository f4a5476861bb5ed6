"""Relief ground truth in image space: which pixels see ground that is not flat enough to touch down on.

The definition follows the simulator's safe zone (docs/DESIGN.md#safe-zone, `Scenario.ground_truth`):
a slope over `MAX_SLOPE_DEG` once the height is smoothed over about a landing-gear footprint, or a
step of more than `STEP_M` within a small window (kerbs; the safe zone counts a 0.14 m kerb as a
slope through the same smoothing, and the step test keeps it when coarse pixels blur the slope).
Both work on a frame's per-pixel height (`Frame.height`) with the per-pixel or a single GSD, so the
same function gives ground-truth perception its relief cue and the segmenter its training target.

Like the safe zone, relief is the shape of the ground: pass `objects` (the pixels that see a car, a
person, a roof: the hazard classes) and their height is replaced by the nearest ground pixel's, so an
object's outline is not a "step" (its class already keeps a touchdown 2 m away) and those pixels are
never marked.
"""

from __future__ import annotations

import cv2
import numpy as np

from .camera import rotation_world_from_camera
from .scenario import _HAZARD_LUT, MAX_SLOPE_DEG, Frame

__all__ = ["STEP_M", "FOOTPRINT_SIGMA_M", "STEP_WINDOW_M", "not_flat_mask", "surface_gsd", "ground_points", "frame_not_flat",
           "relief_grid"]

STEP_M = 0.1  # a height change over the step window larger than this is a step, m
FOOTPRINT_SIGMA_M = 0.2  # Gaussian smoothing of the height before the slope (as the safe zone), m
STEP_WINDOW_M = 0.3  # side of the square window the step test spans, m; 0.3 m at 10 deg rises only 0.05 m


def _gsd_scalar(gsd_m: np.ndarray | float, shape: tuple[int, int]) -> float:
    """One GSD for the window sizes: the median of a per-pixel map, or the value given."""
    if np.ndim(gsd_m) == 0:
        g = float(gsd_m)
    else:
        gsd = np.asarray(gsd_m)
        if gsd.shape != shape:
            raise ValueError(f"not_flat_mask: gsd_m shape {gsd.shape} differs from height_m {shape}")
        g = float(np.median(gsd))
    if not np.isfinite(g) or g <= 0:
        raise ValueError(f"not_flat_mask: gsd_m must be positive and finite, got {g}")
    return g


def _ground_only(h: np.ndarray, objects: np.ndarray) -> np.ndarray:
    """h with every object pixel set to the height of its nearest non-object pixel."""
    if not objects.any() or objects.all():
        return h
    _d, lab = cv2.distanceTransformWithLabels(objects.astype(np.uint8), cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL)
    ground = ~objects
    vals = np.zeros(int(lab.max()) + 1, np.float32)
    vals[lab[ground]] = h[ground]  # each ground pixel is its own label
    return np.where(objects, vals[lab], h)


def not_flat_mask(height_m: np.ndarray, gsd_m: np.ndarray | float, *, objects: np.ndarray | None = None,
                  max_slope_deg: float = MAX_SLOPE_DEG, step_m: float = STEP_M, sigma_m: float = FOOTPRINT_SIGMA_M,
                  window_m: float = STEP_WINDOW_M) -> np.ndarray:
    """(H, W) bool: True where the surface a pixel sees is not flat.

    height_m: (H, W) float height of the surface each pixel sees, m (any datum; only differences count).
    gsd_m:    (H, W) metres per pixel at that surface, or one number (altitude / fx at the image centre).
    objects:  optional (H, W) bool, pixels that see an object, not the ground (e.g. hazard classes); they are
              filled with the nearest ground height first and are False in the result.
    A pixel is not flat where the height, smoothed by a Gaussian of `sigma_m` (at least 0.7 px), rises
    more than `max_slope_deg` (gradient in px divided by the pixel's GSD), or where max - min of the raw
    height over a square window of about `window_m` (at least 3x3 px) exceeds `step_m`.
    """
    h = np.asarray(height_m)
    if h.ndim != 2:
        raise ValueError(f"not_flat_mask: height_m must be (H, W), got shape {h.shape}")
    h = h.astype(np.float32, copy=False)
    if not np.all(np.isfinite(h)):
        raise ValueError("not_flat_mask: height_m holds NaN or inf")
    g = _gsd_scalar(gsd_m, h.shape)
    if objects is not None:
        objects = np.asarray(objects, bool)
        if objects.shape != h.shape:
            raise ValueError(f"not_flat_mask: objects shape {objects.shape} differs from height_m {h.shape}")
        h = _ground_only(h, objects)
    gsd = np.float32(g) if np.ndim(gsd_m) == 0 else np.maximum(np.asarray(gsd_m, np.float32), np.float32(1e-6))
    sm = cv2.GaussianBlur(h, (0, 0), max(0.7, sigma_m / g), borderType=cv2.BORDER_REPLICATE)
    gx = cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3, borderType=cv2.BORDER_REPLICATE) / np.float32(8)
    gy = cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3, borderType=cv2.BORDER_REPLICATE) / np.float32(8)
    steep = (gx * gx + gy * gy) > (np.float32(np.tan(np.deg2rad(max_slope_deg))) * gsd) ** 2
    k = max(3, int(round(window_m / g)) | 1)  # odd, so the window is centred on the pixel
    kern = np.ones((k, k), np.uint8)
    rise = cv2.dilate(h, kern, borderType=cv2.BORDER_REPLICATE) - cv2.erode(h, kern, borderType=cv2.BORDER_REPLICATE)
    out = steep | (rise > np.float32(step_m))
    if objects is not None:
        out &= ~objects
    return out


def _ground_rays(frame: Frame) -> np.ndarray:
    """(H, W, 2) float64 horizontal ray offset (east, north) per metre of height below the camera, per pixel centre."""
    k = frame.intrinsics
    u = (np.arange(k.width, dtype=np.float64) - k.cx) / k.fx
    v = (np.arange(k.height, dtype=np.float64) - k.cy) / k.fy
    r = rotation_world_from_camera(frame.roll, frame.pitch, frame.yaw)
    d = r[:, 0][None, None, :] * u[None, :, None] + r[:, 1][None, None, :] * v[:, None, None] + r[:, 2][None, None, :]
    return d[..., :2] / np.maximum(-d[..., 2:3], 1e-3)


def ground_points(frame: Frame) -> np.ndarray:
    """(H, W, 2) float32 where each pixel's surface lies on the ground: (east, north) metres from the point
    below the camera, in the world frame (nsl_sim.camera), from the frame's attitude, altitude and height."""
    below = np.maximum(frame.altitude_m - frame.height.astype(np.float64), 0.0)
    return (_ground_rays(frame) * below[..., None]).astype(np.float32)


def surface_gsd(frame: Frame) -> np.ndarray:
    """(H, W) float32 horizontal metres between neighbouring pixels on a level plane at each pixel's surface height.

    This is the spacing a slope is measured against. `Frame.gsd` is not it: that one grows towards the
    image edges (range / f over the square root of the obliquity), where a nadir camera's horizontal
    spacing stays altitude / f; dividing height differences by it under-reads slopes off-centre.
    """
    q = _ground_rays(frame)
    du = np.linalg.norm(np.gradient(q, axis=1), axis=2)
    dv = np.linalg.norm(np.gradient(q, axis=0), axis=2)
    below = np.maximum(frame.altitude_m - frame.height.astype(np.float64), 0.05)
    return (below * np.sqrt(du * dv)).astype(np.float32)


def frame_not_flat(frame: Frame) -> np.ndarray:
    """(H, W) bool relief ground truth of a simulator frame: `not_flat_mask` on its height, its surface GSD, hazards as objects."""
    return not_flat_mask(frame.height, surface_gsd(frame), objects=_HAZARD_LUT[frame.labels])


def relief_grid(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) float32 in {0, 1}: a frame-size not-flat mask on a coarser grid (the posteriors'), 1 where any pixel of the cell is.

    Max-pooling keeps a one-pixel kerb line, which an average over a 4x4 cell would thin to 0.25.
    Cells are the pixel blocks a resize to `shape` maps onto each other (exact blocks when H, W divide).
    """
    m = np.asarray(mask, bool)
    if m.ndim != 2:
        raise ValueError(f"relief_grid: mask must be (H, W), got shape {m.shape}")
    h, w = int(shape[0]), int(shape[1])
    if h < 1 or w < 1 or h > m.shape[0] or w > m.shape[1]:
        raise ValueError(f"relief_grid: grid {shape} must be between 1x1 and the mask's {m.shape}")
    H, W = m.shape
    rows = (np.arange(H) * h) // H
    cols = (np.arange(W) * w) // W
    out = np.zeros((h, w), np.float32)
    ri, ci = np.nonzero(m)
    out[rows[ri], cols[ci]] = 1.0
    return out
