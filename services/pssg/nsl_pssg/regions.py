"""Regions: per-class connected components of the class map, cleaned, split and described.

Everything here works at the *work resolution*: the (H, W) frame class map downsampled by an integer
`work_scale` s to (h, w) = (ceil(H/s), ceil(W/s)); frame pixel (y, x) belongs to work pixel
(y // s, x // s). Region i is the set of work pixels where `rmap == i + 1`; `rmap == 0` is "no region".

Pipeline (all vectorised; the only per-region Python loops are the hull descriptors of the landing
candidates and the tiling of the few oversized components):

1. downsample: `priority` takes, per s x s block, the class of highest rank (dynamic hazard > hazard >
   other > landable, ties to the larger id), so a thin fence or a small person survives; `nearest`
   takes the block's centre pixel.
2. components of equal class, 4-connected, for all classes in ONE OpenCV call: the map is drawn on a
   (2h-1, 2w-1) lattice whose even cells are pixels and whose odd cells link two neighbours iff their
   classes are equal; the lattice's 4-connected components are exactly the per-class components.
3. split: components of a `split_classes` class larger than `split_area_m2` are cut by a square
   grid of `tile_area_m2` cells (TileGrid: fixed on the ground through the tracker's ego-motion);
   each piece is re-labelled as a component and pieces under `sliver_fraction` of a tile join the
   neighbouring piece of the same component they share most boundary with.
4. suppress: components smaller than `min_area_m2` (hazard classes: `min_area_m2_hazard`, dynamic
   ones: `min_area_m2_dynamic`) are absorbed into their neighbours by 4-neighbour dilation (or left
   as 0 when `absorb_small` is off).
5. stats: area (m2, through the ground sample distance), centroid, bounding box, boundary edges per
   neighbour (shared boundary length), edges on the image border.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from nsl_schemas.taxonomy import DYNAMIC, HAZARD, LANDABLE, NUM_CLASSES

from .config import IS_DYNAMIC, IS_HAZARD, PssgConfig

__all__ = ["RegionSet", "TileGrid", "downsample_labels", "connected_components", "extract_regions", "shape_descriptors",
           "region_posteriors", "texture_stats", "slope_stats", "inscribed_radius"]

_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))

# Rank used by priority downsampling, stored in the high bits so one max() picks rank then class id.
_RANK = np.zeros(256, dtype=np.uint8)
for _c in range(NUM_CLASSES):
    _r = 1 if _c in LANDABLE else 4 if _c in DYNAMIC else 3 if _c in HAZARD else 2
    _RANK[_c] = _r * 32 + _c


@dataclass
class RegionSet:
    """N regions at work resolution, as arrays indexed by region index i (map value i + 1).

    rmap:          (h, w) uint16 region map, 0 = no region
    labels_w:      (h, w) uint8 work-resolution class map the regions were cut from
    scale:         frame px per work px; frame_shape: (H, W)
    cls:           (N,) uint8 class id of each region (its component's class)
    area_px:       (N,) int64 work px;  area_m2: (N,) float64 m2
    gsd_w:         (N,) float64 mean metres per work px over the region
    centroid_w:    (N, 2) float64 (x, y) work px (pixel centres at integers)
    bbox_w:        (N, 4) int64 (x0, y0, x1, y1) work px, exclusive end
    border_edges:  (N,) int64 pixel edges on the image border;  void_edges: (N,) edges to map value 0
    perimeter_edges: (N,) int64 all boundary edges (crack length in work px)
    pairs:         (P, 2) int64 region index pairs (i < j) sharing a boundary; shared_edges: (P,) int64
    boundary:      (h, w) bool pixels with a 4-neighbour of another region or on the image border
    split_from:    (N,) bool region is a tile of a split component
    bpix_y, bpix_x, bpix_id: (B,) boundary pixels in raster order (sorted by y) and their region values
    """

    rmap: np.ndarray
    labels_w: np.ndarray
    scale: int
    frame_shape: tuple[int, int]
    cls: np.ndarray
    area_px: np.ndarray
    area_m2: np.ndarray
    gsd_w: np.ndarray
    centroid_w: np.ndarray
    bbox_w: np.ndarray
    border_edges: np.ndarray
    void_edges: np.ndarray
    perimeter_edges: np.ndarray
    pairs: np.ndarray
    shared_edges: np.ndarray
    boundary: np.ndarray
    split_from: np.ndarray
    bpix_y: np.ndarray
    bpix_x: np.ndarray
    bpix_id: np.ndarray

    @property
    def n(self) -> int:
        return int(self.cls.shape[0])

    def centroid_frame(self) -> np.ndarray:
        """(N, 2) centroids in frame px (x, y)."""
        return (self.centroid_w + 0.5) * self.scale - 0.5

    def bbox_frame(self) -> np.ndarray:
        """(N, 4) boxes in frame px (x0, y0, x1, y1), exclusive end, clipped to the frame."""
        H, W = self.frame_shape
        b = self.bbox_w * self.scale
        b[:, 2] = np.minimum(b[:, 2], W)
        b[:, 3] = np.minimum(b[:, 3], H)
        return b

    def region_map_message(self, resolution: str) -> np.ndarray:
        """The region map a message carries: the work grid when `resolution` is "work" and it tiles
        the frame exactly (consumers scale by map width / image width), else the frame-size map."""
        H, W = self.frame_shape
        s = self.scale
        if resolution == "work" and H % s == 0 and W % s == 0:
            return self.rmap.copy()
        return self.region_map_frame()

    def region_map_frame(self) -> np.ndarray:
        """(H, W) uint16 region map at frame resolution (nearest: each work px covers s x s frame px)."""
        H, W = self.frame_shape
        s = self.scale
        if s == 1:
            return self.rmap.copy()
        return np.ascontiguousarray(self.rmap.repeat(s, axis=0).repeat(s, axis=1)[:H, :W])


def _pad_to(a: np.ndarray, s: int) -> np.ndarray:
    H, W = a.shape[:2]
    ph, pw = (-H) % s, (-W) % s
    if ph or pw:
        a = cv2.copyMakeBorder(a, 0, ph, 0, pw, cv2.BORDER_REPLICATE)
    return a


def downsample_labels(labels: np.ndarray, scale: int, mode: str = "priority") -> np.ndarray:
    """(H, W) uint8 class map -> (ceil(H/s), ceil(W/s)) uint8 (see the module docstring for the modes)."""
    s = int(scale)
    if s == 1:
        return labels
    lab = _pad_to(labels, s)
    if mode == "nearest":
        o = (s - 1) // 2
        return np.ascontiguousarray(lab[o::s, o::s])
    key = cv2.LUT(lab, _RANK)
    # Block maximum: an s x s dilation anchored at the block's top-left corner, sampled per block.
    key = cv2.dilate(key, np.ones((s, s), np.uint8), anchor=(0, 0), borderType=cv2.BORDER_REPLICATE)
    return np.ascontiguousarray(key[::s, ::s] & np.uint8(31))


def connected_components(key: np.ndarray) -> tuple[np.ndarray, int]:
    """4-connected components of equal `key` values: ((h, w) int32 labels 1..n, n). One OpenCV call.

    The key map is drawn on a (2h-1, 2w-1) lattice: even cells are the pixels (always set), odd
    cells between two horizontal or vertical neighbours are set iff the neighbours' keys are equal,
    the centres of 2x2 blocks stay 0. A lattice component is then exactly a component of equal keys.
    """
    h, w = key.shape
    g = np.zeros((2 * h - 1, 2 * w - 1), dtype=np.uint8)
    g[::2, ::2] = 1
    if w > 1:
        g[::2, 1::2] = key[:, 1:] == key[:, :-1]
    if h > 1:
        g[1::2, ::2] = key[1:] == key[:-1]
    n, lab = cv2.connectedComponents(g, connectivity=4, ltype=cv2.CV_32S)
    return np.ascontiguousarray(lab[::2, ::2]), int(n) - 1


def _component_class(cc: np.ndarray, n: int, labels_w: np.ndarray) -> np.ndarray:
    cls = np.zeros(n + 1, dtype=np.uint8)
    cls[cc.ravel()] = labels_w.ravel()  # every pixel of a component has its class: any write wins
    return cls[1:]


def _areas(cc: np.ndarray, n: int, px_area: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    flat = cc.ravel()
    area_px = np.bincount(flat, minlength=n + 1)[1:]
    if isinstance(px_area, np.ndarray):
        area_m2 = np.bincount(flat, weights=px_area.ravel(), minlength=n + 1)[1:]
    else:
        area_m2 = area_px * float(px_area)
    return area_px, area_m2


@dataclass(frozen=True)
class TileGrid:
    """Where oversized components are cut: square cells of `side` px in an *anchor* image, reached
    from the current work image by the homography `to_anchor` (3, 3): current work px -> anchor px.

    With the tracker's accumulated ego-motion as `to_anchor` the grid stays put on the ground while
    the camera moves, so a lawn's tiles keep their outlines (and their track ids) frame to frame;
    without it (identity) the grid is fixed to the image.
    """

    to_anchor: np.ndarray
    side: float


def _split_oversized(cc: np.ndarray, n: int, cls: np.ndarray, area_m2: np.ndarray, lab: np.ndarray,
                     cfg: PssgConfig, grid: TileGrid) -> tuple[np.ndarray, bool]:
    """Key map in which every grid cell of every oversized component has its own key (vectorised).

    Other pixels keep their component number (1..n); a cell of an oversized component gets
    n + 1 + cell * NUM_CLASSES + class, so two oversized components never share a key where they
    touch (they differ in class: components of one class never touch). Returns (key map, anything cut).
    """
    split_cls = np.zeros(256, dtype=bool)
    split_cls[list(cfg.split_classes)] = True
    big = np.zeros(n + 1, dtype=bool)
    big[1:] = split_cls[cls] & (area_m2 > cfg.split_area_m2)
    if not big[1:].any():
        return cc, False
    h, w = cc.shape
    m = big[cc]
    ys, xs = np.nonzero(m)
    px, py = xs + 0.5, ys + 0.5  # pixel centres
    H = grid.to_anchor
    if not np.allclose(H, np.eye(3)):
        d = H[2, 0] * px + H[2, 1] * py + H[2, 2]
        px, py = (H[0, 0] * px + H[0, 1] * py + H[0, 2]) / d, (H[1, 0] * px + H[1, 1] * py + H[1, 2]) / d
    tx = np.floor(px / grid.side).astype(np.int64)
    ty = np.floor(py / grid.side).astype(np.int64)
    tx -= tx.min()
    ty -= ty.min()
    cell = ty * (int(tx.max()) + 1) + tx
    key = cc.astype(np.int64)
    key[ys, xs] = n + 1 + cell * NUM_CLASSES + lab[ys, xs]
    return key, True


def _merge_slivers(cc: np.ndarray, n: int, parent: np.ndarray, is_tile: np.ndarray, area_m2: np.ndarray,
                   cfg: PssgConfig) -> tuple[np.ndarray, int, np.ndarray]:
    """Fold tile pieces under `sliver_fraction` of a tile into the same-component neighbour piece
    they share most boundary with (grid lines passing near a hole or a bay leave such slivers).
    `parent`: (n + 1,) the component each piece was cut from."""
    small = is_tile & (area_m2 < cfg.sliver_fraction * cfg.tile_area_m2)
    if not small.any():
        return cc, n, is_tile
    small1 = np.concatenate([[False], small])
    # Neighbours of the sliver pixels only (few): same-component pieces across a 4-neighbour step.
    h, w = cc.shape
    ys, xs = np.nonzero(small1[cc])
    src_l, dst_l = [], []
    for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
        y2, x2 = ys + dy, xs + dx
        ok = (y2 >= 0) & (y2 < h) & (x2 >= 0) & (x2 < w)
        a, b = cc[ys[ok], xs[ok]], cc[y2[ok], x2[ok]]
        m = (a != b) & (parent[a] == parent[b])
        src_l.append(a[m])
        dst_l.append(b[m])
    src = np.concatenate(src_l).astype(np.int64)
    dst = np.concatenate(dst_l).astype(np.int64)
    lut = np.arange(n + 1, dtype=np.int64)
    if src.size:
        keys, cnt = np.unique(src * (n + 1) + dst, return_counts=True)
        s_, d_ = keys // (n + 1), keys % (n + 1)
        # Prefer a large neighbour, then the longest shared boundary.
        score = cnt + np.where(small1[d_], 0, 1 << 40)
        order = np.lexsort((-score, s_))
        first = np.ones(order.size, dtype=bool)
        first[1:] = s_[order][1:] != s_[order][:-1]
        lut[s_[order][first]] = d_[order][first]
        for _ in range(8):  # resolve chains small -> small -> large
            nxt = lut[lut]
            if np.array_equal(nxt, lut):
                break
            lut = nxt
    used = np.zeros(n + 1, dtype=bool)
    used[lut] = True
    used[0] = False
    new_id = np.cumsum(used) * used
    lut = new_id[lut]
    tile = np.zeros(int(new_id.max()) + 1, dtype=bool)
    tile[lut[1:]] |= is_tile
    return lut[cc].astype(np.int32), int(new_id.max()), tile[1:]


def extract_regions(labels: np.ndarray, gsd_m: float | np.ndarray, cfg: PssgConfig, *,
                    labels_w: np.ndarray | None = None, grid: TileGrid | None = None) -> RegionSet:
    """(H, W) uint8 class map + ground sample distance (m / frame px, scalar or (H, W)) -> RegionSet.

    `labels_w`: the work-resolution class map when already computed (downsample_labels);
    `grid`: where to cut oversized components (default: tiles of `tile_area_m2` fixed to the image).
    """
    H, W = labels.shape
    s = int(cfg.work_scale)
    lab = downsample_labels(labels, s, cfg.downsample) if labels_w is None else labels_w
    h, w = lab.shape
    if isinstance(gsd_m, np.ndarray):
        g = _pad_to(gsd_m.astype(np.float32, copy=False), s)
        gsd_map = cv2.resize(g, (w, h), interpolation=cv2.INTER_AREA) * np.float32(s) if s > 1 else g
        px_area: float | np.ndarray = (gsd_map.astype(np.float64) ** 2)
    else:
        gsd_map = None
        px_area = (float(gsd_m) * s) ** 2

    cc, n = connected_components(lab)
    cls = _component_class(cc, n, lab)
    area_px, area_m2 = _areas(cc, n, px_area)
    if grid is None:
        g_centre = float(gsd_map[h // 2, w // 2]) if gsd_map is not None else float(gsd_m) * s
        grid = TileGrid(np.eye(3), math.sqrt(cfg.tile_area_m2) / g_centre)
    key, did_split = _split_oversized(cc, n, cls, area_m2, lab, cfg, grid)
    split_from = np.zeros(n, dtype=bool)
    if did_split:
        n_before = n
        orig = cc
        cc, n = connected_components(key)
        area_px, area_m2 = _areas(cc, n, px_area)
        # One pixel per new component tells its old component and whether its key is a tile key.
        rep = np.zeros(n + 1, dtype=np.int64)
        rep[cc.ravel()] = np.arange(cc.size)
        parent = orig.ravel()[rep]
        split_from = key.ravel()[rep][1:] > n_before
        cc, n, split_from = _merge_slivers(cc, n, parent, split_from, area_m2, cfg)
        cls = _component_class(cc, n, lab)
        area_px, area_m2 = _areas(cc, n, px_area)

    # Suppression of small components (tiles of a split component are real surface: always kept).
    min_area = np.where(IS_DYNAMIC[cls], cfg.min_area_m2_dynamic,
                        np.where(IS_HAZARD[cls], cfg.min_area_m2_hazard, cfg.min_area_m2))
    keep = (area_m2 >= min_area) | split_from
    if int(keep.sum()) > cfg.max_regions:
        order = np.argsort(-area_px, kind="stable")
        keep = np.zeros(n, dtype=bool)
        keep[order[: cfg.max_regions]] = True
    lut = np.zeros(n + 1, dtype=np.uint16)
    lut[1:][keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.uint16)
    rmap = lut[cc]
    cls = cls[keep]
    split_from = split_from[keep]
    N = int(cls.shape[0])
    if cfg.absorb_small and N > 0 and not keep.all():
        max_small = int(area_px[~keep].max())
        for _ in range(int(math.isqrt(max_small)) + 2):
            void = rmap == 0
            if not void.any():
                break
            grown = cv2.dilate(rmap, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
            np.copyto(rmap, grown, where=void)
    return _stats(rmap, lab, cls, split_from, s, (H, W), px_area, gsd_map)


_INDEX_CACHE: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}


def _pixel_coords(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat float64 x and y of every pixel of an (h, w) map (cached per shape)."""
    got = _INDEX_CACHE.get((h, w))
    if got is None:
        ys, xs = np.indices((h, w), dtype=np.float64)
        got = (xs.ravel(), ys.ravel())
        if len(_INDEX_CACHE) > 16:
            _INDEX_CACHE.clear()
        _INDEX_CACHE[(h, w)] = got
    return got


def _stats(rmap: np.ndarray, lab: np.ndarray, cls: np.ndarray, split_from: np.ndarray, s: int,
           frame_shape: tuple[int, int], px_area: float | np.ndarray, gsd_map: np.ndarray | None) -> RegionSet:
    h, w = rmap.shape
    N = int(cls.shape[0])
    flat = rmap.ravel()
    area_px = np.bincount(flat, minlength=N + 1)
    if isinstance(px_area, np.ndarray):
        area_m2 = np.bincount(flat, weights=px_area.ravel(), minlength=N + 1)[1:]
        gsd_w = np.bincount(flat, weights=gsd_map.ravel(), minlength=N + 1)[1:] / np.maximum(area_px[1:], 1)
    else:
        area_m2 = area_px[1:] * float(px_area)
        gsd_w = np.full(N, math.sqrt(float(px_area)))
    xs, ys = _pixel_coords(h, w)
    denom = np.maximum(area_px[1:], 1)
    cx = np.bincount(flat, weights=xs, minlength=N + 1)[1:] / denom
    cy = np.bincount(flat, weights=ys, minlength=N + 1)[1:] / denom

    # Neighbour edges: every horizontal / vertical pixel pair with different region values.
    dh = rmap[:, 1:] != rmap[:, :-1]
    dv = rmap[1:, :] != rmap[:-1, :]
    ea = np.concatenate([rmap[:, :-1][dh], rmap[:-1, :][dv]])
    eb = np.concatenate([rmap[:, 1:][dh], rmap[1:, :][dv]])
    perim = np.bincount(ea, minlength=N + 1) + np.bincount(eb, minlength=N + 1)
    border = (np.bincount(rmap[0], minlength=N + 1) + np.bincount(rmap[-1], minlength=N + 1)
              + np.bincount(rmap[:, 0], minlength=N + 1) + np.bincount(rmap[:, -1], minlength=N + 1))
    perim = perim + border
    lo = np.minimum(ea, eb).astype(np.int64)
    hi = np.maximum(ea, eb).astype(np.int64)
    void_edges = np.bincount(hi[lo == 0], minlength=N + 1)[1:]
    real = lo > 0
    keys, shared = np.unique(lo[real] * (N + 1) + hi[real], return_counts=True)
    pairs = np.stack([keys // (N + 1) - 1, keys % (N + 1) - 1], axis=1) if keys.size else np.zeros((0, 2), np.int64)

    bm = np.zeros((h, w), dtype=bool)
    bm[:, :-1] |= dh
    bm[:, 1:] |= dh
    bm[:-1, :] |= dv
    bm[1:, :] |= dv
    bm[0, :] = bm[-1, :] = True
    bm[:, 0] = bm[:, -1] = True
    # Bounding boxes from boundary pixels only: a region's extreme pixels are always on its boundary.
    by, bx = np.nonzero(bm)
    ids = rmap[by, bx].astype(np.intp)
    big = np.iinfo(np.int64).max
    x0 = np.full(N + 1, big, np.int64)
    y0 = np.full(N + 1, big, np.int64)
    x1 = np.full(N + 1, -1, np.int64)
    y1 = np.full(N + 1, -1, np.int64)
    np.minimum.at(x0, ids, bx)
    np.minimum.at(y0, ids, by)
    np.maximum.at(x1, ids, bx)
    np.maximum.at(y1, ids, by)
    bbox = np.stack([x0[1:], y0[1:], x1[1:] + 1, y1[1:] + 1], axis=1)
    return RegionSet(
        rmap=rmap, labels_w=lab, scale=s, frame_shape=frame_shape, cls=cls.astype(np.uint8),
        area_px=area_px[1:].astype(np.int64), area_m2=area_m2.astype(np.float64), gsd_w=gsd_w,
        centroid_w=np.stack([cx, cy], axis=1), bbox_w=bbox, border_edges=border[1:].astype(np.int64),
        void_edges=void_edges.astype(np.int64), perimeter_edges=perim[1:].astype(np.int64), pairs=pairs,
        shared_edges=shared.astype(np.int64), boundary=bm, split_from=split_from,
        bpix_y=by, bpix_x=bx, bpix_id=ids,
    )


def shape_descriptors(rs: RegionSet, cfg: PssgConfig) -> dict[str, np.ndarray]:
    """(N,) solidity, rectangularity, compactness, extent, elongation, perimeter_m per region.

    Regions of a `hull_classes` class (the landing candidates: landable classes by default) of at
    least `shape_min_m2` (and 9 work px) use the convex hull of their boundary pixels
    (pixel centres), grown by half a pixel so an axis-aligned rectangle scores exactly 1: hull area
    + hull perimeter / 2 + 1, minimum-area rectangle (w + 1)(h + 1). Smaller regions are box-based
    (solidity = rectangularity = extent = area / box area). perimeter = max(crack length * pi / 4,
    hull perimeter + pi): exact for axis-aligned rectangles and for disks, and still long for ragged
    shapes. compactness = 4 pi A / perimeter^2, clipped to 1.
    """
    N = rs.n
    names = ("solidity", "rectangularity", "compactness", "extent", "elongation", "perimeter_m")
    if N == 0:
        return {k: np.zeros(0) for k in names}
    area = rs.area_px.astype(np.float64)
    bw = (rs.bbox_w[:, 2] - rs.bbox_w[:, 0]).astype(np.float64)
    bh = (rs.bbox_w[:, 3] - rs.bbox_w[:, 1]).astype(np.float64)
    extent = area / np.maximum(bw * bh, 1.0)
    solidity = extent.copy()
    rect = extent.copy()
    elong = np.maximum(bw, bh) / np.maximum(np.minimum(bw, bh), 1.0)
    crack = rs.perimeter_edges.astype(np.float64)
    perim = crack.copy()  # crack length: exact for axis-aligned boundaries
    hull_cls = np.zeros(256, dtype=bool)
    hull_cls[list(cfg.hull_classes)] = True
    big = np.flatnonzero(hull_cls[rs.cls] & (rs.area_m2 >= cfg.shape_min_m2) & (rs.area_px >= 9))
    if big.size:
        # Boundary pixels grouped by region with one stable sort; a region's hull is its boundary's hull.
        order = np.argsort(rs.bpix_id, kind="stable")
        ids = rs.bpix_id[order]
        pts = np.stack([rs.bpix_x[order], rs.bpix_y[order]], axis=1).astype(np.int32)
        lo = np.searchsorted(ids, big + 1, side="left")
        hi = np.searchsorted(ids, big + 1, side="right")
        for i, a, b in zip(big.tolist(), lo.tolist(), hi.tolist(), strict=True):
            hull = cv2.convexHull(pts[a:b])
            hp = cv2.arcLength(hull, True)
            solidity[i] = area[i] / (cv2.contourArea(hull) + 0.5 * hp + 1.0)
            (rw, rh) = cv2.minAreaRect(hull)[1]
            rect[i] = area[i] / ((rw + 1.0) * (rh + 1.0))
            elong[i] = (max(rw, rh) + 1.0) / (min(rw, rh) + 1.0)
            perim[i] = max(crack[i] * math.pi / 4.0, hp + math.pi)
    compact = 4.0 * math.pi * area / np.maximum(perim, 1.0) ** 2
    return {
        "solidity": np.clip(solidity, 0.0, 1.0),
        "rectangularity": np.clip(rect, 0.0, 1.0),
        "compactness": np.clip(compact, 0.0, 1.0),
        "extent": np.clip(extent, 0.0, 1.0),
        "elongation": elong,
        "perimeter_m": perim * rs.gsd_w,
    }


def region_posteriors(rs: RegionSet, posteriors: np.ndarray) -> np.ndarray:
    """(N, NUM_CLASSES) mean class posterior over each region, sampled at the posteriors' resolution.

    The region map is sampled at the posterior cells' centres. A cell whose footprint corners are
    interior pixels of that same region is *pure*; impure cells (straddling a boundary, so their
    posterior mixes the neighbours' classes) weigh `impure_weight` = 0.01, so a region with pure
    cells is described by them and a thin one (no pure cell) by all of its cells. A region too small
    to own a cell takes the cell under one of its pixels. Rows sum to 1.
    """
    N = rs.n
    C, hp, wp = posteriors.shape
    if N == 0:
        return np.zeros((0, C))
    h, w = rs.rmap.shape
    ys = np.minimum(((np.arange(hp) + 0.5) * h / hp).astype(np.int64), h - 1)
    xs = np.minimum(((np.arange(wp) + 0.5) * w / wp).astype(np.int64), w - 1)
    rp = rs.rmap[ys[:, None], xs[None, :]]
    y_lo = np.minimum((np.arange(hp) * h) // hp, h - 1)
    y_hi = np.clip(((np.arange(hp) + 1) * h) // hp - 1, y_lo, h - 1)
    x_lo = np.minimum((np.arange(wp) * w) // wp, w - 1)
    x_hi = np.clip(((np.arange(wp) + 1) * w) // wp - 1, x_lo, w - 1)
    inner = np.where(rs.boundary, 0, rs.rmap)
    if (hp, wp) == (h, w):
        pure = inner == rp  # one cell per work px: pure = interior
    else:
        pure = np.ones((hp, wp), dtype=bool)
        ycs = (y_lo,) if np.array_equal(y_lo, y_hi) else (y_lo, y_hi)
        xcs = (x_lo,) if np.array_equal(x_lo, x_hi) else (x_lo, x_hi)
        for yy in ycs:
            for xx in xcs:
                pure &= inner[yy[:, None], xx[None, :]] == rp
    idx = rp.ravel()
    counts = np.bincount(idx, minlength=N + 1)
    # Runs of equal (region, purity) in raster order are summed in place (contiguous reads, no
    # gather); the few thousand run sums are then grouped by region.
    key = idx.astype(np.int64) * 2 + pure.ravel()
    starts = np.flatnonzero(np.concatenate([[True], key[1:] != key[:-1]]))
    run_sums = np.add.reduceat(np.ascontiguousarray(posteriors.reshape(C, -1)), starts, axis=1)
    run_key = key[starts]
    run_sums *= np.where(run_key & 1, np.float32(1.0), np.float32(0.01))
    run_reg = run_key >> 1
    order = np.argsort(run_reg, kind="stable")
    reg_sorted = run_reg[order]
    first = np.flatnonzero(np.concatenate([[True], reg_sorted[1:] != reg_sorted[:-1]]))
    sums = np.zeros((N + 1, C))
    sums[reg_sorted[first]] = np.add.reduceat(run_sums[:, order], first, axis=1).T
    out = sums[1:]
    missing = np.flatnonzero(counts[1:] == 0)
    if missing.size:
        # Any pixel of the region: its first pixel on the box's top row.
        x0, y0 = rs.bbox_w[missing, 0], rs.bbox_w[missing, 1]
        my = np.empty(missing.size, np.int64)
        mx = np.empty(missing.size, np.int64)
        for k, i in enumerate(missing):
            row = rs.rmap[y0[k], x0[k]: rs.bbox_w[i, 2]]
            mx[k] = x0[k] + int(np.argmax(row == i + 1))
            my[k] = y0[k]
        py = np.minimum(((my + 0.5) * hp / h).astype(np.int64), hp - 1)
        px = np.minimum(((mx + 0.5) * wp / w).astype(np.int64), wp - 1)
        out[missing] = posteriors[:, py, px].T
    tot = out.sum(axis=1, keepdims=True)
    return out / np.where(tot > 0, tot, 1.0)


def texture_stats(rs: RegionSet, rgb: np.ndarray) -> dict[str, np.ndarray]:
    """(N,) grad_mean (mean Sobel gradient magnitude, grey levels per work px) and intensity_std (grey levels)."""
    N = rs.n
    h, w = rs.rmap.shape
    s = rs.scale
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
    if s > 1:
        g = cv2.resize(_pad_to(g, s), (w, h), interpolation=cv2.INTER_AREA)
    g = g.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    mag = cv2.magnitude(gx, gy) * np.float32(1.0 / 8.0)  # Sobel 3x3 gain is 8 per unit gradient
    interior = ~rs.boundary  # gradients across region borders are edges, not texture
    idx = np.where(interior, rs.rmap, 0).ravel()
    cnt = np.maximum(np.bincount(idx, minlength=N + 1)[1:], 1)
    gm = np.bincount(idx, weights=mag.ravel(), minlength=N + 1)[1:] / cnt
    flat = rs.rmap.ravel()
    cnt_all = np.maximum(np.bincount(flat, minlength=N + 1)[1:], 1)
    m1 = np.bincount(flat, weights=g.ravel(), minlength=N + 1)[1:] / cnt_all
    m2 = np.bincount(flat, weights=(g * g).ravel(), minlength=N + 1)[1:] / cnt_all
    return {"grad_mean": gm, "intensity_std": np.sqrt(np.maximum(m2 - m1 * m1, 0.0))}


def slope_stats(rs: RegionSet, height_m: np.ndarray, gsd_m: float | np.ndarray) -> dict[str, np.ndarray]:
    """(N,) slope_deg (mean surface slope over the region's interior) from an (H, W) height map in metres."""
    N = rs.n
    h, w = rs.rmap.shape
    s = rs.scale
    z = height_m.astype(np.float32, copy=False)
    g = gsd_m.astype(np.float32, copy=False) if isinstance(gsd_m, np.ndarray) else None
    if s > 1:
        z = cv2.resize(_pad_to(z, s), (w, h), interpolation=cv2.INTER_AREA)
        if g is not None:
            g = cv2.resize(_pad_to(g, s), (w, h), interpolation=cv2.INTER_AREA)
    step = (g * np.float32(s)) if g is not None else np.float32(float(gsd_m) * s)
    gx = cv2.Sobel(z, cv2.CV_32F, 1, 0, ksize=3) * np.float32(1.0 / 8.0)
    gy = cv2.Sobel(z, cv2.CV_32F, 0, 1, ksize=3) * np.float32(1.0 / 8.0)
    slope = np.degrees(np.arctan(cv2.magnitude(gx, gy) / np.maximum(step, 1e-6)))
    idx = np.where(~rs.boundary, rs.rmap, 0).ravel()
    cnt = np.bincount(idx, minlength=N + 1)[1:]
    mean = np.bincount(idx, weights=slope.ravel(), minlength=N + 1)[1:] / np.maximum(cnt, 1)
    # Regions without interior pixels (thin ones): their boundary pixels.
    thin = cnt == 0
    if thin.any():
        flat = rs.rmap.ravel()
        c2 = np.maximum(np.bincount(flat, minlength=N + 1)[1:], 1)
        m2 = np.bincount(flat, weights=slope.ravel(), minlength=N + 1)[1:] / c2
        mean = np.where(thin, m2, mean)
    return {"slope_deg": mean}


def inscribed_radius(rs: RegionSet) -> np.ndarray:
    """(N,) radius in metres of the largest disk inside each region (image border counts as its edge)."""
    N = rs.n
    if N == 0:
        return np.zeros(0)
    dt = cv2.distanceTransform((~rs.boundary).view(np.uint8), cv2.DIST_L2, 3)
    best = np.zeros(N + 1, np.float32)
    np.maximum.at(best, rs.rmap.ravel(), dt.ravel())
    return (best[1:].astype(np.float64) + 0.5) * rs.gsd_w
