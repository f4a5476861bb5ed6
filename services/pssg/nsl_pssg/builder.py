"""PSSG builder: one frame's class map + posteriors -> `nsl_schemas.messages.PssgGraph`. Pure core (no I/O).

    builder = PssgBuilder(PssgConfig())
    graph = builder.build(labels, posteriors, gsd_m, intrinsics, altitude_m=40.0, frame_id=7, stamp_ns=t)

Inputs
    labels      (H, W) uint8 class ids (nsl_schemas.taxonomy) at frame resolution
    posteriors  (NUM_CLASSES, h, w) float16/32 class posteriors at any resolution (the segmenter's
                is 1/4 of its input), or None: made from `labels` by nsl_pssg.posteriors.from_labels
    gsd_m       metres per frame px: a scalar, an (H, W) map (the simulator's), or None to use
                altitude_m / fx (nadir camera over flat ground)
    intrinsics  nsl_schemas.messages.Intrinsics of the frame (rescaled to (H, W) when it differs)
    rgb         optional (H, W, 3) uint8 RGB: gradient texture statistics (else posterior entropy)
    height_m    optional (H, W) surface height in metres (e.g. a depth sensor or the simulator's):
                slope statistics for is_flat_surface (else the class prior and texture)
    relief      optional (h, w) P(not flat) in [0, 1] at any resolution (the segmenter's relief output
                on its 1/4 grid, or nsl_sim.relief's ground truth): is_flat_surface, the descriptors
                relief_fraction / relief_edge (nsl_pssg.relief), and the graph's `relief` map

Regions are built at the work resolution (H, W) / `work_scale` (default 4: the segmenter's own
resolution) and reported in frame px.

Output: `PssgGraph` with one `Region` per region (id = track id, stable across the frames given to
the same builder; cls = the region's class in `labels`; posterior = mean posterior over its cells,
boundary-straddling cells down-weighted; area_m2, centroid_px, bbox_px in frame px; attributes of
vocab.ATTRIBUTES; descriptors below) and its relations between region ids (vocab.RELATIONS) as a
`RelationTable` (columns). `region_map` is uint16: 0 = no region, k = regions[k - 1] (an index into
the message's list, NOT a track id), on the work grid (H/s, W/s) when s divides the frame
(`map_resolution`), else (H, W). `build_ms` is the wall time of the call. After a build,
`builder.timings` holds the ms per stage and `builder.last` the arrays behind the message (FrameArrays).

An empty class map (0 rows or columns) raises ValueError: there is no frame to describe (as do
class ids outside the taxonomy, posteriors without NUM_CLASSES channels, a GSD that is not
positive). A map of one class everywhere is one region (cut into tiles if it is a landable class
larger than `split_area_m2`); a map whose every component is below its minimum area is a graph
with no regions (region_map all 0). More than `max_regions` (65535) regions: the smallest go.

Region.descriptors (floats; shape from the convex hull for landable regions >= 1 m2, from the box
otherwise): solidity, rectangularity, compactness, extent, elongation, perimeter_m,
inscribed_radius_m (largest disk inside, image border counts as an edge), border_fraction (share
of the boundary on the image border), entropy, confidence, texture, flatness, hazard_enclosure,
split (1.0 for a tile of a split component), speed_mps, displacement_m; grad_mean and
intensity_std with `rgb`; slope_deg with `height_m`; relief_fraction and relief_edge with `relief`.

Formulas: attributes in nsl_pssg.attributes, relations in nsl_pssg.relations, regions in
nsl_pssg.regions, tracking in nsl_pssg.tracking (module docstrings); constants in PssgConfig.
"""

from __future__ import annotations

import math
import time

import numpy as np
from nsl_schemas.messages import Attitude, Intrinsics, PssgGraph, Region, RelationTable
from nsl_schemas.taxonomy import NUM_CLASSES
from nsl_schemas.vocab import ATTRIBUTES

from .attributes import ATTR_INDEX, moving_probability, static_attributes
from .config import PssgConfig
from .posteriors import check_labels, from_labels
from .regions import (
    RegionSet,
    TileGrid,
    downsample_labels,
    extract_regions,
    inscribed_radius,
    region_posteriors,
    shape_descriptors,
    slope_stats,
    texture_stats,
)
from .relations import RelationArrays, compute_relations, enclosure_pairs, neighbour_features
from .relief import check_relief, relief_on_grid, relief_stats
from .tracking import RegionTracker

__all__ = ["PssgBuilder", "FrameArrays"]


class FrameArrays:
    """Array view of one built frame (what the graph message was made from), for tests and tools."""

    def __init__(self, rs: RegionSet, post: np.ndarray, attrs: np.ndarray, desc: dict[str, np.ndarray],
                 rel: RelationArrays, ids: np.ndarray) -> None:
        self.regions = rs
        self.posteriors = post
        self.attributes = attrs
        self.descriptors = desc
        self.relations = rel
        self.ids = ids


def _no_clock() -> float:
    return 0.0


class PssgBuilder:
    """Builds PSSG graphs frame after frame; keeps a RegionTracker so ids persist across calls."""

    def __init__(self, config: PssgConfig | None = None, *, cpu_timings: bool = False) -> None:
        """cpu_timings: also record thread CPU ms per stage (`cpu_timings`), for benchmarks. Off by
        default: reading the thread clock costs ~65 us per call on a KVM guest (8 reads per build)."""
        self.config = config or PssgConfig()
        self._cpu_clock = time.thread_time if cpu_timings else _no_clock
        self.tracker = RegionTracker(self.config.tracker, jitter_px=self.config.jitter_px)
        self.last: FrameArrays | None = None
        self.timings: dict[str, float] = {}  # wall ms per stage of the last build (check, regions, ..., message)
        self.cpu_timings: dict[str, float] = {}  # the same in thread CPU ms, with cpu_timings=True
        self._anchor_gsd_w: float | None = None  # metres per work px at the tracker's anchor frame

    def reset(self) -> None:
        """Start a new sequence: forget the tracks (new ids keep increasing)."""
        self.tracker.reset()
        self._anchor_gsd_w = None

    def build(
        self,
        labels: np.ndarray,
        posteriors: np.ndarray | None,
        gsd_m: float | np.ndarray | None,
        intrinsics: Intrinsics,
        altitude_m: float | None = None,
        frame_id: int = 0,
        stamp_ns: int = 0,
        vehicle: str = "uav0",
        *,
        rgb: np.ndarray | None = None,
        height_m: np.ndarray | None = None,
        attitude: Attitude | None = None,
        relief: np.ndarray | None = None,
        position_m: tuple[float, float] | None = None,
    ) -> PssgGraph:
        """One frame -> PssgGraph (see the module docstring for inputs and outputs)."""
        t0 = time.perf_counter()
        cfg = self.config
        labels = check_labels(labels)
        H, W = labels.shape
        if not isinstance(intrinsics, Intrinsics):
            raise ValueError(f"intrinsics must be nsl_schemas.messages.Intrinsics, got {type(intrinsics).__name__}")
        if (intrinsics.width, intrinsics.height) != (W, H):
            intrinsics = intrinsics.scaled(W, H)
        gsd, gsd_centre = _check_gsd(gsd_m, altitude_m, intrinsics, (H, W))
        if posteriors is None:
            posteriors = from_labels(labels, scale=4)
        posteriors = _check_posteriors(posteriors)
        for name, arr in (("rgb", rgb), ("height_m", height_m)):
            if arr is not None and (not isinstance(arr, np.ndarray) or arr.shape[:2] != (H, W)):
                raise ValueError(f"{name} must be an array of shape ({H}, {W}, ...), got "
                                 f"{getattr(arr, 'shape', type(arr).__name__)}")
        if relief is not None:
            relief = check_relief(relief)

        marks = [("check", time.perf_counter(), self._cpu_clock())]
        lab_w = downsample_labels(labels, cfg.work_scale, cfg.downsample)
        g_centre = gsd_centre * cfg.work_scale
        if cfg.track:
            to_anchor, fresh = self.tracker.predict(lab_w)
            if fresh or self._anchor_gsd_w is None:
                self._anchor_gsd_w = g_centre
            grid = TileGrid(to_anchor, math.sqrt(cfg.tile_area_m2) / self._anchor_gsd_w)
        else:
            grid = TileGrid(np.eye(3), math.sqrt(cfg.tile_area_m2) / g_centre)
        rs = extract_regions(labels, gsd, cfg, labels_w=lab_w, grid=grid)
        marks.append(("regions", time.perf_counter(), self._cpu_clock()))
        post = region_posteriors(rs, posteriors)
        marks.append(("posteriors", time.perf_counter(), self._cpu_clock()))
        desc = shape_descriptors(rs, cfg)
        desc["inscribed_radius_m"] = inscribed_radius(rs)
        desc["border_fraction"] = rs.border_edges / np.maximum(rs.perimeter_edges, 1)
        desc["split"] = rs.split_from.astype(np.float64)
        if rgb is not None:
            desc.update(texture_stats(rs, rgb))
        if height_m is not None:
            desc.update(slope_stats(rs, height_m, gsd))
        relief_w = None
        if relief is not None:
            relief_w = relief_on_grid(relief, rs.rmap.shape)
            desc.update(relief_stats(rs, relief_w))
        marks.append(("descriptors", time.perf_counter(), self._cpu_clock()))
        nf = neighbour_features(rs)
        enclosed = enclosure_pairs(rs.n, rs.pairs, rs.border_edges > 0)
        attrs = static_attributes(rs, post, desc, nf, enclosed, cfg)
        marks.append(("attributes", time.perf_counter(), self._cpu_clock()))

        if cfg.track:
            tr = self.tracker.update(rs.rmap, rs.cls, rs.area_px, rs.centroid_w, rs.border_edges > 0, rs.gsd_w,
                                     stamp_ns=stamp_ns, attributes=attrs, labels=rs.labels_w,
                                     anchor=(rs.border_edges == 0) & ~rs.split_from)
            ids, age, speed, disp, known = tr.ids, tr.age, tr.speed_mps, tr.displacement_m, tr.motion_known
            attrs = tr.attributes
        else:
            ids = np.arange(1, rs.n + 1, dtype=np.int64)
            age = np.ones(rs.n, np.int64)
            speed = disp = np.zeros(rs.n)
            known = np.zeros(rs.n, dtype=bool)
        attrs[:, ATTR_INDEX["is_moving"]] = moving_probability(post, speed, known, cfg)
        desc["speed_mps"] = speed
        desc["displacement_m"] = disp
        marks.append(("tracking", time.perf_counter(), self._cpu_clock()))

        rel = compute_relations(rs, post, nf, enclosed, cfg)
        marks.append(("relations", time.perf_counter(), self._cpu_clock()))
        self.last = FrameArrays(rs, post, attrs, desc, rel, ids)
        regions = _make_regions(rs, post, attrs, desc, ids, age)
        relations = _make_relations(rel, ids)
        region_map = rs.region_map_message(cfg.map_resolution)
        relief_msg = None if relief_w is None else relief_on_grid(relief_w, region_map.shape).astype(np.float16)
        marks.append(("message", time.perf_counter(), self._cpu_clock()))
        self.timings = {name: (t - marks[k][1]) * 1e3 for k, (name, t, _) in enumerate(marks[1:])}
        self.timings["check"] = (marks[0][1] - t0) * 1e3
        if self._cpu_clock is not _no_clock:
            self.cpu_timings = {name: (c - marks[k][2]) * 1e3 for k, (name, _, c) in enumerate(marks[1:])}
        return PssgGraph(
            vehicle=vehicle, frame_id=int(frame_id), stamp_ns=int(stamp_ns), regions=regions, relations=relations,
            region_map=region_map, intrinsics=intrinsics, gsd_m=gsd_centre,
            altitude_m=None if altitude_m is None else float(altitude_m), attitude=attitude,
            position_m=None if position_m is None else (float(position_m[0]), float(position_m[1])),
            build_ms=(time.perf_counter() - t0) * 1e3, relief=relief_msg,
        )


def _check_gsd(gsd_m, altitude_m, k: Intrinsics, shape: tuple[int, int]) -> tuple[float | np.ndarray, float]:
    H, W = shape
    if gsd_m is None:
        if altitude_m is None or not (altitude_m > 0 and math.isfinite(altitude_m)):
            raise ValueError("gsd_m is None and no positive altitude_m to derive it from (gsd = altitude / fx)")
        g = float(altitude_m) / k.fx
        return g, g
    if isinstance(gsd_m, np.ndarray) and gsd_m.ndim > 0:
        if gsd_m.shape != (H, W):
            raise ValueError(f"gsd_m map must be ({H}, {W}), got {gsd_m.shape}")
        if not (np.all(np.isfinite(gsd_m)) and float(gsd_m.min()) > 0):
            raise ValueError("gsd_m map must be finite and positive everywhere")
        return gsd_m.astype(np.float32, copy=False), float(gsd_m[H // 2, W // 2])
    g = float(gsd_m)
    if not (g > 0 and math.isfinite(g)):
        raise ValueError(f"gsd_m must be a positive finite number of metres per pixel, got {gsd_m}")
    return g, g


def _check_posteriors(p: np.ndarray) -> np.ndarray:
    if not isinstance(p, np.ndarray) or p.ndim != 3 or p.shape[0] != NUM_CLASSES:
        raise ValueError(f"posteriors must be a ({NUM_CLASSES}, h, w) array, got {getattr(p, 'shape', type(p).__name__)}")
    if p.shape[1] == 0 or p.shape[2] == 0:
        raise ValueError(f"posteriors are empty: shape {p.shape}")
    if p.dtype.kind != "f":
        raise ValueError(f"posteriors must be float, got {p.dtype}")
    return p.astype(np.float32, copy=False)


def _make_regions(rs: RegionSet, post: np.ndarray, attrs: np.ndarray, desc: dict[str, np.ndarray],
                  ids: np.ndarray, age: np.ndarray) -> list[Region]:
    if rs.n == 0:
        return []
    cen = rs.centroid_frame().tolist()
    box = rs.bbox_frame().tolist()
    names = sorted(desc)
    dcols = np.stack([np.asarray(desc[k], dtype=np.float64) for k in names], axis=1).tolist()
    acols = attrs.tolist()
    posts = post.tolist()
    areas = rs.area_m2.tolist()
    cls = rs.cls.tolist()
    idl = ids.tolist()
    agel = age.tolist()
    out = []
    for i in range(rs.n):
        out.append(Region(
            id=idl[i], cls=cls[i], posterior=posts[i], area_m2=areas[i], centroid_px=(cen[i][0], cen[i][1]),
            bbox_px=(box[i][0], box[i][1], box[i][2], box[i][3]), attributes=dict(zip(ATTRIBUTES, acols[i], strict=True)),
            descriptors=dict(zip(names, dcols[i], strict=True)), age=agel[i],
        ))
    return out


def _make_relations(rel: RelationArrays, ids: np.ndarray) -> RelationTable:
    if len(rel) == 0:
        return RelationTable.empty()
    return RelationTable(code=rel.code.astype(np.uint8), a=ids[rel.a].astype(np.int64), b=ids[rel.b].astype(np.int64),
                         p=rel.p.astype(np.float64))
