"""A ground frame that stays fixed as the camera moves, for the mission's target (docs/DESIGN.md#ranking).

An operator picks the rescue target (or the emergency centre) on one image; the camera then moves
on, so the pixel is converted once into a point on the ground and re-projected into every new
frame.

The ground frame: metres (north, east) on the flat ground plane, origin at the nadir point of the
first frame of the track (the first frame the ranker ranked since it started or was reset).
North / east come from each frame's attitude yaw (heading 0 = north, clockwise); a frame without
attitude counts as yaw 0, so its axes are the image's up / right. The vehicle's nadir moves
between two frames by what the autopilot's estimator says (`PssgGraph.position_m`, the local
position the camera stamped on the frame) when both frames carry it: visual odometry drifts
most where it matters most, in the descent onto a held point, whose view zooms in on a surface
with ever fewer landmarks (docs/RESULTS.md, closed loop). Otherwise it is integrated frame to
frame by visual odometry on the scene graph:
1. the image shift between the two frames' class-boundary maps (phase correlation on the region
   map's grid, things that move left out) says where the previous frame's principal point went;
   projected with each frame's intrinsics, altitude and attitude that is a coarse ground shift;
2. the regions seen in both frames that are landmarks (not cut by the border, not a tile of a
   cut-up region, not moving, not of a class that moves) each give a ground shift; those within
   `INLIER_M` of the coarse one are the inliers, and their median is the shift (sub-cell accurate);
3. with fewer than `MIN_SHARED` inliers the coarse shift is used if the correlation is confident,
   else the position is held (counted in `held`).
So it drifts with tracking errors, and a reset starts a new track (`epoch`), after which a target
fixed in the old one is no longer known.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np
from nsl_schemas.messages import Attitude, Intrinsics, PssgGraph
from nsl_schemas.taxonomy import DYNAMIC

from .geometry import ground_offset, ground_offsets, ground_to_image

__all__ = ["View", "GroundTrack", "MIN_SHARED"]

MIN_SHARED = 3  # inlier regions before their median shift counts (outvotes one bad track)
INLIER_M = 1.0  # a region's shift within this of the correlation's is an inlier (about 2 work cells at 30 m)
MIN_RESPONSE = 0.3  # phase-correlation peak below this: no confident image shift
MAX_LANDMARK_SPEED_MPS = 0.5  # a region the PSSG saw moving faster is no landmark


@dataclass(frozen=True)
class View:
    """One frame's camera over the ground frame: where its nadir is and how it looks."""

    frame_id: int
    intrinsics: Intrinsics  # image px
    altitude_m: float  # above ground: the graph's, else gsd * fx (the nadir camera's scale)
    attitude: Attitude | None
    position_m: tuple[float, float]  # (north, east) m of the nadir point
    ids: np.ndarray  # (K,) int64 ids of the regions used for odometry
    rel_m: np.ndarray  # (K, 2) their (north, east) m relative to the nadir (yaw removed)
    edges: np.ndarray | None = None  # (h, w) float32 class boundaries on the region map's grid
    vehicle_m: tuple[float, float] | None = None  # the autopilot's local (north, east) m, when the frame had it

    @property
    def yaw(self) -> float:
        return self.attitude.yaw if self.attitude is not None else 0.0

    def ground(self, x: float, y: float) -> tuple[float, float] | None:
        """Image px (x, y) -> (north, east) m in the ground frame; None when the ray misses the ground."""
        rel = _relative(self, x, y)
        if rel is None:
            return None
        return self.position_m[0] + rel[0], self.position_m[1] + rel[1]

    def pixel(self, north_m: float, east_m: float) -> tuple[float, float] | None:
        """(north, east) m in the ground frame -> image px (x, y), possibly off the image; None behind the camera."""
        dn, de = north_m - self.position_m[0], east_m - self.position_m[1]
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return ground_to_image(dn * c + de * s, -dn * s + de * c, self.intrinsics, self.altitude_m, self.attitude)


def _edges(graph: PssgGraph) -> np.ndarray:
    """(h, w) float32 boundaries between classes on the region map (moving classes blanked), smoothed."""
    lut = np.zeros(len(graph.regions) + 1, np.int32)
    if graph.regions:
        lut[1:] = [r.cls + 1 for r in graph.regions]
    cls = lut[graph.region_map]
    e = np.zeros(cls.shape, np.float32)
    e[:, 1:] += cls[:, 1:] != cls[:, :-1]
    e[1:, :] += cls[1:, :] != cls[:-1, :]
    moving = np.zeros(int(lut.max()) + 1, bool)
    moving[[c + 1 for c in DYNAMIC if c + 1 < moving.size]] = True
    e[moving[cls]] = 0.0
    return cv2.GaussianBlur(e, (0, 0), 1.0)


def _relative(view: View, x: float, y: float) -> tuple[float, float] | None:
    hit = ground_offset(x, y, view.intrinsics, view.altitude_m, view.attitude)
    if hit is None:
        return None
    (f, r), _ = hit
    c, s = math.cos(view.yaw), math.sin(view.yaw)
    return f * c - r * s, f * s + r * c


class GroundTrack:
    """The camera's nadir over the ground frame, frame by frame; keeps the last `history` views."""

    def __init__(self, history: int = 16) -> None:
        self.views: deque[View] = deque(maxlen=history)
        self._window: np.ndarray | None = None  # Hanning window of the last map shape
        self.epoch = 0  # +1 on every reset: a ground point of another epoch is in another frame
        self.held = 0  # frames whose position was held (too few shared regions)

    def reset(self) -> None:
        self.views.clear()
        self.epoch += 1

    @property
    def latest(self) -> View | None:
        return self.views[-1] if self.views else None

    def view(self, frame_id: int) -> View | None:
        for v in reversed(self.views):
            if v.frame_id == frame_id:
                return v
        return None

    def push(self, graph: PssgGraph, frame_id: int) -> View:
        """Add one frame; its nadir position follows from the previous view and the shared regions."""
        intr = graph.intrinsics
        alt = graph.altitude_m if graph.altitude_m else graph.gsd_m * intr.fx
        base = View(frame_id, intr, float(alt), graph.attitude, (0.0, 0.0), np.zeros(0, np.int64), np.zeros((0, 2)))
        ids, xy = [], []
        w, h = intr.width, intr.height
        for r in graph.regions:
            x0, y0, x1, y1 = r.bbox_px
            if x0 <= 0 or y0 <= 0 or x1 >= w or y1 >= h or r.cls in DYNAMIC:
                continue  # cut by the border (moves with the cut) or able to move (a player is no landmark)
            d = r.descriptors
            if d.get("split", 0.0) >= 0.5 or d.get("speed_mps", 0.0) > MAX_LANDMARK_SPEED_MPS:
                continue  # a tile of a cut-up lawn (its outline is the cut), or seen moving
            ids.append(r.id)
            xy.append(r.centroid_px)
        fr = ground_offsets(np.asarray(xy, np.float64).reshape(-1, 2), intr, base.altitude_m, base.attitude)
        c, s = math.cos(base.yaw), math.sin(base.yaw)
        rel_a = np.stack([fr[:, 0] * c - fr[:, 1] * s, fr[:, 0] * s + fr[:, 1] * c], axis=1)
        hit = ~np.isnan(rel_a[:, 0])
        ids_a, rel_a = np.asarray(ids, np.int64).reshape(-1)[hit], rel_a[hit]
        view = View(frame_id, intr, float(alt), graph.attitude, (0.0, 0.0), ids_a, rel_a, _edges(graph),
                    graph.position_m)
        prev = self.latest
        if prev is not None:
            d = self._shift(prev, view)
            if d is None:
                self.held += 1
                d = (0.0, 0.0)
            # The same ground point: prev.position + prev.rel = position + rel.
            view = dataclasses.replace(view, position_m=(prev.position_m[0] + d[0], prev.position_m[1] + d[1]))
        self.views.append(view)
        return view

    def _shift(self, prev: View, cur: View) -> tuple[float, float] | None:
        """(north, east) m the nadir moved from `prev` to `cur`, or None when nothing says."""
        # The autopilot's north / east, with the headings that put the image in them (without an
        # attitude the ground frame's axes are the image's, not north and east).
        if prev.vehicle_m is not None and cur.vehicle_m is not None and prev.attitude is not None \
                and cur.attitude is not None:
            return cur.vehicle_m[0] - prev.vehicle_m[0], cur.vehicle_m[1] - prev.vehicle_m[1]
        coarse = None
        if prev.edges is not None and cur.edges is not None and prev.edges.shape == cur.edges.shape \
                and min(cur.edges.shape) >= 8:
            h, w = cur.edges.shape
            if self._window is None or self._window.shape != (h, w):
                self._window = cv2.createHanningWindow((w, h), cv2.CV_32F)
            (sx, sy), response = cv2.phaseCorrelate(prev.edges, cur.edges, self._window)
            if response >= MIN_RESPONSE:
                scale = w / cur.intrinsics.width  # map px per image px
                px, py = prev.intrinsics.cx, prev.intrinsics.cy
                a = _relative(prev, px, py)
                b = _relative(cur, px + sx / scale, py + sy / scale)
                if a is not None and b is not None:
                    coarse = np.array([a[0] - b[0], a[1] - b[1]])
        _, ia, ib = np.intersect1d(prev.ids, cur.ids, return_indices=True)
        fine = prev.rel_m[ia] - cur.rel_m[ib]
        if coarse is not None and len(fine):
            fine = fine[np.hypot(*(fine - coarse).T) <= INLIER_M]
        if len(fine) >= MIN_SHARED:
            d = np.median(fine, axis=0)
            return float(d[0]), float(d[1])
        return None if coarse is None else (float(coarse[0]), float(coarse[1]))
