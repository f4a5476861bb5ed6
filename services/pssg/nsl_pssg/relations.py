"""Relations of the PSSG vocabulary (docs/DESIGN.md#scene-graph) as probabilistic facts, from region geometry. No all-pairs loop.

Candidate pairs come from three pruned sources, never from all N^2 pairs:
* neighbours: pixel pairs with different region values (shifted arrays) give every pair sharing a
  boundary and its length (RegionSet.pairs / shared_edges);
* distance: each *source* region (landable ones by default, `near_sources="all"` for every region)
  computes a Euclidean distance transform on its box grown by `near_emit_m`; the
  boundary pixels of other regions inside give boundary-to-boundary gaps. So every landable region
  gets its gap to every region (hazards included) within the radius;
* enclosure: one depth-first search (Tarjan's articulation points) on the region adjacency graph
  plus a virtual "image border" node: region a is enclosed by b when every path from a to the
  border passes through b.

Notation: sigma(x) = 1 / (1 + exp(-x)); f_ab = fraction of a's boundary (crack length, image border
included) shared with b; gap = boundary-to-boundary distance in metres (0 for touching regions,
(d - 1) px x GSD for pixel-centre distance d); dx, dy = centroid offset of b from a in metres
(image x right, y down); pi_a = region a's mean class posterior; tables of nsl_pssg.config.

    adjacent_to(a, b) = sigma((shared_m - 0.25) / 0.1)                     shared boundary length, m
    surrounded_by(a, b) = sigma((f_ab - 0.6) / 0.08)
    contain(b, a)     = 1 if b topologically encloses a, else sigma((f_ab - 0.85) / 0.04) for neighbours
    on(a, b)          = object(pi_a) * support(pi_b) * sigma((f_ab - 0.4) / 0.1)   neighbours only
    near_to(a, b)     = sigma((3.0 - gap) / 0.75)     0.98 touching, 0.79 at 2 m, 0.5 at 3 m, 0.018 at 6 m
    far_from(a, b)    = 1 - near_to(a, b)
    left(a, b)        = sigma(dx / 1.0),   right(a, b) = sigma(-dx / 1.0)     a left of b: b lies to the right
    above(a, b)       = sigma(dy / 1.0),   below(a, b) = sigma(-dy / 1.0)     image "above" = smaller y

Emission (the probability floor is `prob_floor` = 0.05):
* near_to for EVERY landable-hazard pair (by region class, both orders) with gap <= `near_emit_m`
  (6.5 m), whatever its probability: every landable region has a near_to fact to every hazard
  region within 6.5 m; near_to for other pairs and far_from when >= the floor;
* left / right / above / below for pairs with gap <= `direction_radius_m` (1 m: touching or nearly),
  one fact per axis and ordered pair, the more likely direction (p >= 0.5);
* with `relation_scope="landable"` (default) near_to, far_from and the directions only between a
  landable and a non-landable region (`"all"`: every pair found, landable-landable included);
* contain for every enclosure, adjacent_to, surrounded_by and on when >= the floor.
Symmetric relations (adjacent_to, near_to, far_from) come in both orders, directions too
(left(a, b) and right(b, a) are the same fact). Pairs farther apart than `near_emit_m` get no
relation: read "no near_to" as far (a rule "far from every hazard" is `not near_to(...)`, not
far_from). near_to between two non-landable regions is found only when they touch, unless
`near_sources="all"`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from nsl_schemas.vocab import RELATIONS

from .config import IS_HAZARD, IS_LANDABLE, PssgConfig
from .regions import RegionSet

__all__ = ["RelationArrays", "NeighbourFeatures", "neighbour_features", "enclosure_pairs", "distance_pairs",
           "compute_relations", "sigmoid", "REL_CODE"]

REL_CODE: dict[str, int] = {name: i for i, name in enumerate(RELATIONS)}


def sigmoid(x: np.ndarray | float) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.asarray(x, dtype=np.float64)))


@dataclass
class NeighbourFeatures:
    """Directed neighbour pairs (each boundary-sharing pair in both orders).

    a, b: (2P,) region indices; shared_m: (2P,) shared boundary length in metres;
    f_ab: (2P,) fraction of a's boundary shared with b.
    """

    a: np.ndarray
    b: np.ndarray
    shared_m: np.ndarray
    f_ab: np.ndarray


@dataclass
class RelationArrays:
    """Relations as parallel arrays: code (index into vocab.RELATIONS), a, b (region indices), p."""

    code: np.ndarray
    a: np.ndarray
    b: np.ndarray
    p: np.ndarray

    def __len__(self) -> int:
        return int(self.code.shape[0])


def neighbour_features(rs: RegionSet) -> NeighbourFeatures:
    i, j = rs.pairs[:, 0], rs.pairs[:, 1]
    a = np.concatenate([i, j])
    b = np.concatenate([j, i])
    e = np.concatenate([rs.shared_edges, rs.shared_edges]).astype(np.float64)
    g = 0.5 * (rs.gsd_w[a] + rs.gsd_w[b]) if a.size else np.zeros(0)
    f = e / np.maximum(rs.perimeter_edges[a], 1) if a.size else np.zeros(0)
    return NeighbourFeatures(a=a, b=b, shared_m=e * g, f_ab=f)


def enclosure_pairs(n: int, pairs: np.ndarray, touches_border: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(container, contained) region index arrays: b encloses a when removing b cuts a off the border.

    Iterative DFS from a virtual border node n linked to every region touching the image border; a
    tree child c of u (u not the root) with low[c] >= disc[u] roots a subtree that only reaches the
    border through u, so u encloses every node of that subtree. O(N + E). Regions not connected to
    the border at all (only possible around map value 0) enclose nothing and are enclosed by nothing.
    """
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    root = n
    border = np.flatnonzero(touches_border)
    src = np.concatenate([pairs[:, 0], pairs[:, 1], border, np.full(border.size, root)]).astype(np.int64)
    dst = np.concatenate([pairs[:, 1], pairs[:, 0], np.full(border.size, root), border]).astype(np.int64)
    order = np.argsort(src, kind="stable")
    nbr = dst[order].tolist()
    start = np.searchsorted(src[order], np.arange(n + 2)).tolist()  # CSR row pointers
    disc = [-1] * (n + 1)
    low = [0] * (n + 1)
    size = [1] * (n + 1)
    ptr = start[:-1]
    parent = [-1] * (n + 1)
    order_l: list[int] = [root]
    disc[root] = 0
    t = 1
    stack = [root]
    cuts: list[tuple[int, int]] = []
    while stack:
        u = stack[-1]
        k, end_u = ptr[u], start[u + 1]
        descended = False
        while k < end_u:
            v = nbr[k]
            k += 1
            if disc[v] < 0:
                ptr[u] = k
                disc[v] = low[v] = t
                t += 1
                parent[v] = u
                order_l.append(v)
                stack.append(v)
                descended = True
                break
            if v != parent[u] and disc[v] < low[u]:
                low[u] = disc[v]
        if descended:
            continue
        ptr[u] = k
        stack.pop()
        p = parent[u]
        if p >= 0:
            if low[u] < low[p]:
                low[p] = low[u]
            size[p] += size[u]
            if p != root and low[u] >= disc[p]:
                cuts.append((p, u))
    if not cuts:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    order_arr = np.asarray(order_l, dtype=np.int64)
    cont, inner = [], []
    for p, c in cuts:
        sub = order_arr[disc[c]: disc[c] + size[c]]
        cont.append(np.full(sub.size, p, np.int64))
        inner.append(sub)
    return np.concatenate(cont), np.concatenate(inner)


def distance_pairs(rs: RegionSet, sources: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unordered pairs (i < j) with boundary-to-boundary gap <= radius_m, found from `sources`.

    Returns (i, j, gap_m). Exact within the radius for every pair with at least one source region
    (5x5 chamfer Euclidean distance transform, error < 2 %, of the source on its box grown by the radius).
    """
    N = rs.n
    rmap, bnd = rs.rmap, rs.boundary
    h, w = rmap.shape
    best = np.full(N + 1, np.inf, np.float32)
    out_i, out_j, out_d = [], [], []
    for i in sources.tolist():
        R = int(math.ceil(radius_m / rs.gsd_w[i])) + 1
        x0, y0, x1, y1 = rs.bbox_w[i].tolist()
        X0, Y0, X1, Y1 = max(0, x0 - R), max(0, y0 - R), min(w, x1 + R), min(h, y1 + R)
        crop = rmap[Y0:Y1, X0:X1]
        other = crop != i + 1
        dt = cv2.distanceTransform(other.view(np.uint8), cv2.DIST_L2, 5)
        # A region's nearest pixel to the source is on its boundary: look only there.
        sel = bnd[Y0:Y1, X0:X1] & other
        sel &= dt <= R
        ids = crop[sel]
        if ids.size == 0:
            continue
        np.minimum.at(best, ids, dt[sel])
        hit = np.flatnonzero(best < np.inf)
        out_i.append(np.full(hit.size, i, np.int64))
        out_j.append(hit)
        out_d.append(best[hit])
        best[hit] = np.inf
    if not out_i:
        z = np.zeros(0, np.int64)
        return z, z, np.zeros(0)
    ii = np.concatenate(out_i)
    jj = np.concatenate(out_j).astype(np.int64) - 1
    dpx = np.concatenate(out_d).astype(np.float64)
    valid = jj >= 0
    ii, jj, dpx = ii[valid], jj[valid], dpx[valid]
    gap = np.maximum(dpx - 1.0, 0.0) * 0.5 * (rs.gsd_w[ii] + rs.gsd_w[jj])
    lo, hi = np.minimum(ii, jj), np.maximum(ii, jj)
    key = lo * (N + 1) + hi
    order = np.lexsort((gap, key))
    key, gap = key[order], gap[order]
    first = np.ones(key.size, dtype=bool)
    first[1:] = key[1:] != key[:-1]
    key, gap = key[first], gap[first]
    keep = gap <= radius_m
    return key[keep] // (N + 1), key[keep] % (N + 1), gap[keep]


def compute_relations(
    rs: RegionSet,
    post: np.ndarray,
    nf: NeighbourFeatures,
    enclosed: tuple[np.ndarray, np.ndarray],
    cfg: PssgConfig,
) -> RelationArrays:
    """All relations of the frame as arrays over region indices (see the module docstring)."""
    N = rs.n
    codes, As, Bs, Ps = [], [], [], []

    def emit(name: str, a: np.ndarray, b: np.ndarray, p: np.ndarray, keep: np.ndarray | None = None) -> None:
        m = p >= cfg.prob_floor if keep is None else keep
        if m.any():
            codes.append(np.full(int(m.sum()), REL_CODE[name], np.int64))
            As.append(a[m])
            Bs.append(b[m])
            Ps.append(p[m])

    if N == 0:
        z = np.zeros(0, np.int64)
        return RelationArrays(z, z, z, np.zeros(0))

    # Neighbour relations.
    emit("adjacent_to", nf.a, nf.b, sigmoid((nf.shared_m - cfg.adjacent_l0_m) / cfg.adjacent_scale_m))
    emit("surrounded_by", nf.a, nf.b, sigmoid((nf.f_ab - cfg.surround_f0) / cfg.surround_scale))
    obj = post @ cfg.table("object")
    sup = post @ cfg.table("support")
    emit("on", nf.a, nf.b, obj[nf.a] * sup[nf.b] * sigmoid((nf.f_ab - cfg.on_f0) / cfg.on_scale))
    # contain(b, a): soft from a's boundary fraction on b, 1.0 where b topologically encloses a.
    soft = sigmoid((nf.f_ab - cfg.contain_f0) / cfg.contain_scale)
    cb, ca = enclosed
    c_key = np.concatenate([nf.b * (N + 1) + nf.a, cb * (N + 1) + ca])
    c_p = np.concatenate([soft, np.ones(cb.size)])
    order = np.lexsort((-c_p, c_key))
    c_key, c_p = c_key[order], c_p[order]
    first = np.ones(c_key.size, dtype=bool)
    first[1:] = c_key[1:] != c_key[:-1]
    c_key, c_p = c_key[first], c_p[first]
    emit("contain", c_key // (N + 1), c_key % (N + 1), c_p, (c_p >= cfg.prob_floor) | (c_p >= 1.0))

    # Distance relations over pairs found by the source regions' distance fields, plus neighbours.
    if cfg.near_sources == "all":
        sources = np.arange(N)
    else:
        sources = np.flatnonzero(IS_LANDABLE[rs.cls])
    di, dj, gap = distance_pairs(rs, sources, cfg.near_emit_m)
    ni, nj = rs.pairs[:, 0], rs.pairs[:, 1]
    key = np.concatenate([di * (N + 1) + dj, ni * (N + 1) + nj])
    gp = np.concatenate([gap, np.zeros(ni.size)])
    order = np.lexsort((gp, key))
    key, gp = key[order], gp[order]
    first = np.ones(key.size, dtype=bool)
    first[1:] = key[1:] != key[:-1]
    key, gp = key[first], gp[first]
    i, j = key // (N + 1), key % (N + 1)
    land = IS_LANDABLE[rs.cls]
    haz = IS_HAZARD[rs.cls]
    if cfg.relation_scope == "landable":
        # A landable region against a non-landable one: the pairs landing decisions turn on
        # (between two landable regions adjacent_to says what matters and halves the facts).
        keep = land[i] != land[j]
        i, j, gp = i[keep], j[keep], gp[keep]
    a = np.concatenate([i, j])
    b = np.concatenate([j, i])
    g2 = np.concatenate([gp, gp])
    p_near = sigmoid((cfg.near_d0_m - g2) / cfg.near_scale_m)
    forced = (land[a] & haz[b]) | (haz[a] & land[b])
    emit("near_to", a, b, p_near, forced | (p_near >= cfg.prob_floor))
    emit("far_from", a, b, 1.0 - p_near)
    close = g2 <= cfg.direction_radius_m
    a, b = a[close], b[close]
    if a.size:
        # One fact per axis and ordered pair: the more likely of left / right and of above / below.
        c = rs.centroid_w
        gm = 0.5 * (rs.gsd_w[a] + rs.gsd_w[b])
        dx = (c[b, 0] - c[a, 0]) * gm / cfg.direction_scale_m
        dy = (c[b, 1] - c[a, 1]) * gm / cfg.direction_scale_m
        px, py = sigmoid(np.abs(dx)), sigmoid(np.abs(dy))
        emit("left", a, b, px, dx >= 0)
        emit("right", a, b, px, dx < 0)
        emit("above", a, b, py, dy >= 0)
        emit("below", a, b, py, dy < 0)

    if not codes:
        z = np.zeros(0, np.int64)
        return RelationArrays(z, z, z, np.zeros(0))
    code, A, B, P = np.concatenate(codes), np.concatenate(As), np.concatenate(Bs), np.concatenate(Ps)
    order = np.lexsort((B, A, code))
    return RelationArrays(code[order], A[order], B[order], np.clip(P[order], 0.0, 1.0))
