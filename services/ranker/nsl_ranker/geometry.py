"""Camera geometry and clearance: nadir point, bearings, ground offsets, inscribed disks.

Camera model: a pinhole camera looking straight down from the body, image top = vehicle forward,
image right = vehicle right (so camera x = body y, camera y = -body x, optical axis = body z / down).
Pixel coordinates are image px (x right, y down). Bearings are radians in the camera frame, as
MAVLink LANDING_TARGET (angle_x positive right, angle_y positive down). Ground offsets are metres
(forward, right) in the heading-aligned level frame under the vehicle; with no attitude that is body FRD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from nsl_schemas.messages import RELIEF_NOT_FLAT_P, Attitude, Intrinsics, PssgGraph

__all__ = [
    "map_frame",
    "map_boxes",
    "to_map",
    "to_image",
    "cell_bias_px",
    "nadir_px",
    "bearing",
    "ground_offset",
    "ground_offsets",
    "ground_to_image",
    "Clearance",
    "region_clearance",
    "crop_clearance",
    "disk_mask",
    "RELIEF_P",
    "relief_mask",
]

RELIEF_P = RELIEF_NOT_FLAT_P  # a relief cell at or above this P(not flat) is kept out of the touchdown disk


def map_frame(graph: PssgGraph) -> tuple[Intrinsics, float, float]:
    """Intrinsics and GSD (m/px) at the region map's resolution, and the map-px per image-px scale.

    The region map may be coarser than the image (the PSSG sends it on its work grid, 1/4 of the
    image per axis by default: the finer map would only repeat each cell); region centroids and
    bboxes are image px either way (`map_boxes`, `to_map` bring them onto the map's grid).
    """
    h, w = graph.region_map.shape
    intr = graph.intrinsics
    if (w, h) == (intr.width, intr.height):
        return intr, graph.gsd_m, 1.0
    scale = w / intr.width
    return intr.scaled(w, h), graph.gsd_m / scale, scale


def to_map(x: float, y: float, scale: float) -> tuple[float, float]:
    """Image px -> region-map px (pixel centres map to pixel centres)."""
    if scale == 1.0:
        return x, y
    return (x + 0.5) * scale - 0.5, (y + 0.5) * scale - 0.5


def to_image(x: float, y: float, scale: float) -> tuple[float, float]:
    """Region-map px -> image px: the centre of the image pixels a map pixel covers."""
    if scale == 1.0:
        return x, y
    return (x + 0.5) / scale - 0.5, (y + 0.5) / scale - 0.5


def cell_bias_px(scale: float) -> float:
    """What a distance transform on a map coarser than the image overstates, in map px.

    A distance transform measures to the nearest outside pixel's centre: the boundary (a cell
    edge) plus half a pixel. On a map of `scale` map px per image px that half pixel is 1/scale
    image px, where the image-resolution map would have added half an image px; subtracting
    0.5 * (1 - scale) map px gives the clearance the image-resolution map measures at a cell centre.
    """
    return 0.5 * (1.0 - scale) if scale < 1.0 else 0.0


def map_boxes(graph: PssgGraph, scale: float) -> np.ndarray:
    """(N, 4) int64 region boxes (x0, y0, x1, y1, exclusive end) on the region map's grid.

    The boxes are image px in the message; on a coarser map each grows to the map pixels it touches.
    """
    if not graph.regions:
        return np.zeros((0, 4), np.int64)
    b = np.asarray([r.bbox_px for r in graph.regions], dtype=np.float64).reshape(-1, 4)
    if scale == 1.0:
        return b.astype(np.int64)
    h, w = graph.region_map.shape
    out = np.empty(b.shape, np.int64)
    # The epsilon keeps exact multiples (the PSSG's boxes are work-grid boxes times 1/scale) exact.
    out[:, :2] = np.floor(b[:, :2] * scale + 1e-6)
    out[:, 2:] = np.ceil(b[:, 2:] * scale - 1e-6)
    np.clip(out[:, 0::2], 0, w, out=out[:, 0::2])
    np.clip(out[:, 1::2], 0, h, out=out[:, 1::2])
    return out


def _level_from_body(att: Attitude | None) -> np.ndarray:
    """(3, 3) rotation taking body-frame vectors to the heading-aligned level frame (yaw left out)."""
    if att is None:
        return np.eye(3)
    cr, sr = math.cos(att.roll), math.sin(att.roll)
    cp, sp = math.cos(att.pitch), math.sin(att.pitch)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return ry @ rx


def _ray_body(x: float, y: float, intr: Intrinsics) -> np.ndarray:
    """Body-frame (FRD) direction of the ray through image pixel (x, y); z component 1."""
    return np.array([-(y - intr.cy) / intr.fy, (x - intr.cx) / intr.fx, 1.0])


def nadir_px(intr: Intrinsics, att: Attitude | None = None) -> tuple[float, float]:
    """Image px (x, y) of the point straight below the camera; the principal point when level.

    When the vehicle is tilted so far that the nadir is behind the image plane, returns the
    principal point (the caller then has no better reference).
    """
    d = _level_from_body(att).T @ np.array([0.0, 0.0, 1.0])  # "down" in the body frame
    if d[2] <= 1e-6:
        return intr.cx, intr.cy
    return intr.cx + intr.fx * d[1] / d[2], intr.cy - intr.fy * d[0] / d[2]


def bearing(x: float, y: float, intr: Intrinsics) -> tuple[float, float]:
    """(angle_x, angle_y) in rad of image px (x, y) from the optical axis (camera frame)."""
    return math.atan2(x - intr.cx, intr.fx), math.atan2(y - intr.cy, intr.fy)


def ground_offset(
    x: float, y: float, intr: Intrinsics, altitude_m: float, att: Attitude | None = None
) -> tuple[tuple[float, float], float] | None:
    """Flat-ground intersection of the ray through px (x, y) from `altitude_m` above ground.

    Returns ((forward_m, right_m), slant_distance_m), or None when the ray does not reach the ground.
    """
    d = _level_from_body(att) @ _ray_body(x, y, intr)
    if d[2] <= 1e-6 or altitude_m <= 0:
        return None
    t = altitude_m / d[2]
    return (float(t * d[0]), float(t * d[1])), float(t * np.linalg.norm(d))


def ground_offsets(xy: np.ndarray, intr: Intrinsics, altitude_m: float, att: Attitude | None = None) -> np.ndarray:
    """`ground_offset` for many points: (N, 2) image px -> (N, 2) (forward, right) m; NaN rows where
    the ray does not reach the ground."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    rays = np.stack([-(xy[:, 1] - intr.cy) / intr.fy, (xy[:, 0] - intr.cx) / intr.fx, np.ones(len(xy))], axis=1)
    d = rays @ _level_from_body(att).T
    out = np.full((len(xy), 2), np.nan)
    ok = d[:, 2] > 1e-6
    if altitude_m > 0 and ok.any():
        out[ok] = d[ok, :2] * (altitude_m / d[ok, 2])[:, None]
    return out


def ground_to_image(
    forward_m: float, right_m: float, intr: Intrinsics, altitude_m: float, att: Attitude | None = None
) -> tuple[float, float] | None:
    """Image px (x, y) of the flat-ground point (forward, right) m from below the camera: the
    inverse of `ground_offset`. None when the point is behind the image plane or altitude <= 0."""
    if altitude_m <= 0:
        return None
    b = _level_from_body(att).T @ np.array([forward_m, right_m, altitude_m])
    if b[2] <= 1e-6:
        return None
    return float(intr.cx + intr.fx * b[1] / b[2]), float(intr.cy - intr.fy * b[0] / b[2])


def relief_mask(graph: PssgGraph, shape: tuple[int, int]) -> np.ndarray | None:
    """(h, w) bool cells at `shape` (the region map's grid) the graph's relief cue calls not flat
    (P >= RELIEF_P), or None when the graph carries no relief cue or it sees none."""
    relief = graph.relief
    if relief is None:
        return None
    m = np.asarray(relief) >= RELIEF_P
    if m.shape != tuple(shape):
        m = cv2.resize(m.astype(np.uint8), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST).astype(bool)
    return m if m.any() else None


def disk_mask(shape: tuple[int, int], centre: tuple[float, float], radius_px: float) -> np.ndarray:
    """(H, W) bool mask of the pixels within `radius_px` of `centre` (x, y)."""
    h, w = shape
    yy, xx = np.ogrid[:h, :w]
    return (xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= radius_px**2


@dataclass(frozen=True)
class Clearance:
    """Distance transform of one region, cropped to its bounding box (+1 px).

    `dist_px[r, c]` is the distance in px from image pixel (x0 + c, y0 + r) to the nearest pixel
    outside the region (another region, a blocked pixel, or the image edge when that counts).
    """

    dist_px: np.ndarray  # (h, w) float32
    x0: int
    y0: int

    @property
    def max_px(self) -> float:
        return float(self.dist_px.max()) if self.dist_px.size else 0.0

    def at(self, x: float, y: float) -> float:
        c, r = int(round(x)) - self.x0, int(round(y)) - self.y0
        if 0 <= r < self.dist_px.shape[0] and 0 <= c < self.dist_px.shape[1]:
            return float(self.dist_px[r, c])
        return 0.0

    def within(self, region_map: np.ndarray, index: int, bbox: tuple[int, int, int, int]) -> Clearance:
        """This (whole-image) map cropped to region `index`'s bbox, zero outside the region's pixels."""
        x0, y0, x1, y1 = (int(v) for v in bbox)
        crop = self.dist_px[y0 - self.y0:y1 - self.y0, x0 - self.x0:x1 - self.x0]
        mask = region_map[y0:y1, x0:x1] == index + 1
        return Clearance(np.where(mask, crop, np.float32(0)), x0, y0)

    def best_point(self, prefer: tuple[float, float], cap_px: float | None = None,
                   tolerance_px: float = 0.5, floor_px: float = 0.0) -> tuple[float, float]:
        """The pixel (x, y) maximising clearance, capped at `cap_px`; near-ties go to the one nearest `prefer`.

        Pixels within `tolerance_px` of the best (capped) clearance count as best, but never
        one below `floor_px` (the required disk) when the best reaches it. With a cap, every
        pixel whose clearance reaches min(max, cap) counts, so the point moves towards `prefer`
        (mission centre, rescue target, nadir, last frame's point) once the disk is big enough.
        """
        target = self.max_px if cap_px is None else min(self.max_px, cap_px)
        threshold = target - max(tolerance_px, 0.5)
        if target >= floor_px:
            threshold = max(threshold, floor_px)
        rows, cols = np.nonzero(self.dist_px >= threshold)
        xs, ys = cols + self.x0, rows + self.y0
        i = int(np.argmin((xs - prefer[0]) ** 2 + (ys - prefer[1]) ** 2))
        return float(xs[i]), float(ys[i])


def region_clearance(
    region_map: np.ndarray,
    index: int,
    bbox: tuple[int, int, int, int] | None = None,
    *,
    blocked: np.ndarray | None = None,
    border_is_boundary: bool = True,
    bias_px: float = 0.0,
) -> Clearance:
    """Largest-inscribed-disk map of region `index` (its pixels hold `index + 1` in `region_map`).

    region_map: (H, W) uint16 PSSG region map. bbox: (x0, y0, x1, y1) exclusive end, a hint; the
    whole map is searched when it does not hold the region. blocked: (H, W) bool pixels that must
    not be touched (e.g. a rescue target footprint). Distances are in px (L2, exact), less
    `bias_px` (see `cell_bias_px`) inside the region.
    """
    h, w = region_map.shape
    value = index + 1
    if bbox is not None:
        x0, y0, x1, y1 = (int(v) for v in bbox)
        x0, y0, x1, y1 = max(0, x0 - 1), max(0, y0 - 1), min(w, x1 + 1), min(h, y1 + 1)
    if bbox is None or x1 <= x0 or y1 <= y0 or not np.any(region_map[y0:y1, x0:x1] == value):
        rows, cols = np.nonzero(region_map == value)
        if rows.size == 0:
            return Clearance(np.zeros((0, 0), np.float32), 0, 0)
        x0, y0 = max(0, int(cols.min()) - 1), max(0, int(rows.min()) - 1)
        x1, y1 = min(w, int(cols.max()) + 2), min(h, int(rows.max()) + 2)
    mask = region_map[y0:y1, x0:x1] == value
    if blocked is not None:
        mask &= ~blocked[y0:y1, x0:x1]
    return crop_clearance(mask, (x0, y0, x1, y1), (h, w), border_is_boundary=border_is_boundary, bias_px=bias_px)


def crop_clearance(mask: np.ndarray, box: tuple[int, int, int, int], shape: tuple[int, int], *,
                   border_is_boundary: bool = True, bias_px: float = 0.0) -> Clearance:
    """Distance (px) from each pixel of bool `mask` to the nearest pixel outside it.

    mask: the crop `box` = (x0, y0, x1, y1) of a (h, w) = `shape` map; every pixel of the map
    outside the crop counts as outside only through the crop's own border ring (the caller
    grows the box by 1 px). The image edge is a boundary when `border_is_boundary`; `bias_px`
    (see `cell_bias_px`) is taken off inside the mask.
    """
    x0, y0, x1, y1 = box
    h, w = shape
    # Pixels outside the image count as "far" for OpenCV; pad with zeros where the edge is a boundary.
    pad = (int(y0 == 0), int(y1 == h), int(x0 == 0), int(x1 == w)) if border_is_boundary else (0, 0, 0, 0)
    src = cv2.copyMakeBorder(mask.astype(np.uint8), *pad, cv2.BORDER_CONSTANT, value=0)
    # The 5x5 chamfer mask: exact along the axes, within ~2 % elsewhere, 3x faster than the exact one.
    dist = cv2.distanceTransform(src, cv2.DIST_L2, cv2.DIST_MASK_5)
    dist = dist[pad[0] : dist.shape[0] - pad[1], pad[2] : dist.shape[1] - pad[3]]
    # With no boundary anywhere (one region fills an image whose edge does not count) OpenCV
    # returns ~1.8e19: cap at the image diagonal.
    np.minimum(dist, float(math.hypot(h, w)), out=dist)
    if bias_px:
        np.subtract(dist, np.float32(bias_px), out=dist, where=dist > 0)
    return Clearance(dist, x0, y0)
