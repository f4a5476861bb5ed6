"""The metric world description (ground regions, objects, moving agents) and how it is drawn onto a map.

A world is a list of ground `Surface`s painted in order (later ones cover earlier ones), terrain
height `Bump`s, static `Obj`ects with heights and `Agent`s that move with time. All coordinates are
world metres (x east, y north); heights are metres above the local terrain unless said otherwise.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import cv2
import numpy as np
from nsl_schemas.taxonomy import CLASS_ID

from .raster import Grid, Maps, srgb_to_linear

__all__ = ["Surface", "Bump", "Obj", "Agent", "World", "InstanceTable", "rect", "ellipse", "lobed", "buffer_line",
           "draw_world_static", "draw_agents", "agent_obj"]

C = CLASS_ID


# ----------------------------------------------------------------------------------------- shapes
def rect(cx: float, cy: float, w: float, ln: float, yaw: float = 0.0) -> np.ndarray:
    """(4, 2) corners of a w (across, local x) by ln (along, local y) rectangle centred at (cx, cy), rotated by yaw (rad, CCW)."""
    c, s = np.cos(yaw), np.sin(yaw)
    loc = np.array([[-w / 2, -ln / 2], [w / 2, -ln / 2], [w / 2, ln / 2], [-w / 2, ln / 2]])
    return np.stack([cx + loc[:, 0] * c - loc[:, 1] * s, cy + loc[:, 0] * s + loc[:, 1] * c], axis=1)


@functools.lru_cache(maxsize=64)
def _circle(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return t, np.cos(t), np.sin(t)


_LOBES = np.array([2.0, 3.0, 5.0, 7.0])


def ellipse(cx: float, cy: float, rx: float, ry: float, yaw: float = 0.0, n: int = 20) -> np.ndarray:
    """(n, 2) ellipse polygon with semi-axes rx (local x) and ry (local y)."""
    _, ct, st = _circle(n)
    c, s = np.cos(yaw), np.sin(yaw)
    lx, ly = rx * ct, ry * st
    return np.stack([cx + lx * c - ly * s, cy + lx * s + ly * c], axis=1)


def lobed(rng: np.random.Generator, cx: float, cy: float, r: float, rough: float = 0.15, n: int = 28) -> np.ndarray:
    """(n, 2) irregular blob of mean radius r (tree canopies, ponds, bushes)."""
    t, ct, st = _circle(n)
    u = rng.uniform(-1, 1, 8)
    amp = rough / np.sqrt(_LOBES) * u[:4]
    rr = 1.0 + (amp[:, None] * np.cos(_LOBES[:, None] * t[None, :] + np.pi * (u[4:, None] + 1))).sum(0)
    rr = r * np.clip(rr, 0.55, 1.6)
    return np.stack([cx + rr * ct, cy + rr * st], axis=1)


def buffer_line(pts: np.ndarray, width: float) -> list[np.ndarray]:
    """Quadrilaterals (each (4, 2)) covering a polyline of the given width: one per segment."""
    pts = np.asarray(pts, dtype=np.float64)
    out = []
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        d = b - a
        n = np.linalg.norm(d)
        if n < 1e-6:
            continue
        nrm = np.array([-d[1], d[0]]) / n * (width / 2)
        ext = d / n * (width / 2)
        out.append(np.array([a - ext + nrm, b + ext + nrm, b + ext - nrm, a - ext - nrm]))
    return out


# ----------------------------------------------------------------------------------------- world
@dataclass
class Surface:
    """Ground surface painted onto the terrain. `tex` names a procedural pattern; `dz` raises the ground inside (kerbs, decks)."""

    poly: np.ndarray
    cls: int
    color: np.ndarray  # linear RGB albedo
    tex: str = "plain"
    params: dict = field(default_factory=dict)
    dz: float = 0.0


@dataclass
class Bump:
    """Terrain relief: kind 'gauss' (amp m, sigma m), 'mound' (amp, radius: cone-like), 'plane' (gx, gy slopes), 'bank' (a straight embankment)."""

    kind: str
    x: float
    y: float
    a: float
    b: float = 0.0
    c: float = 0.0


@dataclass
class Obj:
    """A static object with a height. kind: box, gable, dome, cyl, line (fence / wall / frame), person, dog, car, bicycle.

    poly: footprint (N, 2) metres; h: top height above the terrain (m); zb: lowest height of the part that
    casts a shadow (m, canopies float on trunks); yaw: orientation of the local axes (rad, CCW from east).
    """

    kind: str
    cls: int
    poly: np.ndarray
    h: float
    color: np.ndarray
    yaw: float = 0.0
    zb: float = 0.0
    params: dict = field(default_factory=dict)


@dataclass
class Agent:
    """Something that moves (person, dog, car, bicycle): position at time t = p0 + v t + wiggle."""

    kind: str
    x: float
    y: float
    heading: float  # rad, CCW from east, direction of travel
    speed: float  # m/s
    color: np.ndarray
    turn: float = 0.0  # rad/s
    params: dict = field(default_factory=dict)

    def at(self, t: float) -> tuple[float, float, float]:
        """(x, y, heading) at time t seconds."""
        if abs(self.turn) < 1e-6:
            return self.x + self.speed * t * np.cos(self.heading), self.y + self.speed * t * np.sin(self.heading), self.heading
        h = self.heading + self.turn * t
        r = self.speed / self.turn
        return (self.x + r * (np.sin(h) - np.sin(self.heading)), self.y - r * (np.cos(h) - np.cos(self.heading)), h)


@dataclass
class World:
    """Everything in a scene. `clearings` are (x, y, r) metres: reserved open landable disks (candidate safe zones)."""

    family: str
    regions: list[Surface] = field(default_factory=list)
    bumps: list[Bump] = field(default_factory=list)
    objects: list[Obj] = field(default_factory=list)
    agents: list[Agent] = field(default_factory=list)
    clearings: list[tuple[float, float, float]] = field(default_factory=list)
    base: Surface | None = None  # the surface under everything
    rescue: Agent | None = None  # the rescue target (a casualty lying down), drawn like an agent with speed 0


@dataclass
class InstanceTable:
    """Per-instance facts the renderer needs (index = instance id). Buildings carry a facade frame."""

    n: int
    building: np.ndarray  # (n,) bool
    cx: np.ndarray  # (n,) float32 m
    cy: np.ndarray
    yaw: np.ndarray  # rad
    hw: np.ndarray  # half width along local x, m
    hl: np.ndarray  # half length along local y, m
    floor_h: np.ndarray  # m
    win_sp: np.ndarray  # window spacing along the facade, m
    door_s: np.ndarray  # door position along the front (local -y) facade, m
    wall_rgb: np.ndarray  # (n, 3) linear
    cls: np.ndarray  # (n,) uint8 class of the instance's top (used for side hits of non-buildings)
    side_lo: np.ndarray  # (n, 3) linear colour of the lower part seen from the side (legs, tyres), NaN = top colour
    side_hi: np.ndarray  # (n, 3) linear colour of the upper part seen from the side (head), NaN = top colour
    zb: np.ndarray  # (n,) float32 m: underside of a canopy (rays passing below it reach the ground)

    @classmethod
    def make(cls, n: int) -> InstanceTable:
        f = lambda: np.zeros(n, np.float32)  # noqa: E731
        return cls(n, np.zeros(n, bool), f(), f(), f(), f(), f(), f() + 3.0, f() + 2.5, f(), np.full((n, 3), 0.5, np.float32),
                   np.zeros(n, np.uint8), np.full((n, 3), np.nan, np.float32), np.full((n, 3), np.nan, np.float32), f())

    def note(self, inst: int, o: Obj) -> None:
        """Record the side colours of people and vehicles."""
        self.cls[inst] = o.cls
        self.zb[inst] = o.zb
        if o.kind == "person":
            self.side_lo[inst] = o.params.get("legs", o.color * 0.5)
            self.side_hi[inst] = o.params.get("skin", o.params.get("hair", o.color))
        elif o.kind == "car":
            self.side_lo[inst] = (0.02, 0.02, 0.022)
        elif o.kind == "dog":
            self.side_lo[inst] = o.color * 0.7


# ----------------------------------------------------------------------------------------- drawing
def _hash2(a: np.ndarray, b: np.ndarray, salt: int) -> np.ndarray:
    """Deterministic pseudo-random 0..1 per integer cell (tiles, planks)."""
    a = a.astype(np.int64)
    b = b.astype(np.int64)
    h = (a * 73856093) ^ (b * 19349663) ^ (salt * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    return ((h >> 8) & 0xFFFF).astype(np.float32) / 65535.0


def _local(xs: np.ndarray, ys: np.ndarray, cx: float, cy: float, yaw: float) -> tuple[np.ndarray, np.ndarray]:
    c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
    dx, dy = xs - np.float32(cx), ys - np.float32(cy)
    return dx * c + dy * s, -dx * s + dy * c


def _region_pattern(reg: Surface, xs: np.ndarray, ys: np.ndarray, salt: int) -> np.ndarray:
    """Brightness multiplier (h, w) of a region's pattern, evaluated at world coordinates."""
    p = reg.params
    u, v = _local(xs, ys, 0.0, 0.0, p.get("angle", 0.0))
    kind = reg.tex
    if kind == "tiles":  # pavers / slabs with grout lines and per-tile shade
        t = p.get("tile", 0.6)
        tl = p.get("tile_l", t)
        fu, fv = u / t, v / tl
        iu, iv = np.floor(fu), np.floor(fv)
        shade = 1.0 + p.get("var", 0.12) * (_hash2(iu, iv, salt) - 0.5) * 2
        gw = p.get("grout", 0.06)
        grout = ((fu - iu) < gw) | ((fv - iv) < gw * t / tl)
        return np.where(grout, p.get("grout_dark", 0.7), shade).astype(np.float32)
    if kind == "stripes":  # mowing stripes
        wdt = p.get("width", 1.5)
        par = (np.floor(u / wdt).astype(np.int64) & 1).astype(np.float32)
        return (1.0 + p.get("amp", 0.07) * (par * 2 - 1)).astype(np.float32) + 0 * v
    if kind == "rows":  # crop rows / furrows, slightly wavy
        per = p.get("period", 0.75)
        wav = np.float32(0.25 * per) * np.sin(v * np.float32(2 * np.pi / 23.0) + np.float32(salt % 7))
        return (1.0 + p.get("amp", 0.15) * np.sin((u + wav) * np.float32(2 * np.pi / per))).astype(np.float32)
    if kind == "planks":
        t = p.get("tile", 0.15)
        iu = np.floor(u / t)
        iv = np.floor((v + _hash2(iu, iu, salt) * 3.0) / 2.4)
        shade = 1.0 + 0.18 * (_hash2(iu, iv, salt + 1) - 0.5)
        return np.where((u / t - iu) < 0.1, 0.65, shade).astype(np.float32)
    if kind == "corrugated":
        per = p.get("period", 0.2)
        return (1.0 + 0.12 * np.sin(2 * np.pi * u / per)).astype(np.float32) + 0 * v
    return np.ones((ys.shape[0], xs.shape[1]), np.float32)


def _paint(maps: Maps, win, m: np.ndarray, cls_id: int, inst: int, color: np.ndarray, pattern: np.ndarray | None) -> None:
    r0, r1, c0, c1 = win
    np.copyto(maps.cls[r0:r1, c0:c1], np.uint8(cls_id), where=m)
    np.copyto(maps.inst[r0:r1, c0:c1], np.int32(inst), where=m)
    col = np.asarray(color, np.float32)
    src = col if pattern is None else pattern[..., None] * col
    np.copyto(maps.alb[r0:r1, c0:c1], src, where=m[..., None])


def draw_region(maps: Maps, reg: Surface, inst: int) -> None:
    got = maps.grid.poly_mask(reg.poly)
    if got is None:
        return
    win, m = got
    if not m.any():
        return
    xs, ys = maps.grid.coords(win)
    pat = _region_pattern(reg, xs, ys, inst) if reg.tex != "plain" else None
    _paint(maps, win, m, reg.cls, inst, reg.color, pat)
    if reg.dz:
        r0, r1, c0, c1 = win
        maps.ground[r0:r1, c0:c1][m] += np.float32(reg.dz)


def terrain(grid: Grid, bumps: list[Bump]) -> np.ndarray:
    """(Hm, Wm) float32 terrain height from relief features."""
    xs, ys = grid.coords((0, grid.h, 0, grid.w))
    z = np.zeros((grid.h, grid.w), np.float32)
    for b in bumps:
        if b.kind == "gauss":
            z += np.float32(b.a) * np.exp(-((xs - b.x) ** 2 + (ys - b.y) ** 2) / np.float32(2 * b.b * b.b))
        elif b.kind == "mound":  # a heap with a flattened cone profile (spoil heaps, sand piles)
            d = np.sqrt((xs - b.x) ** 2 + (ys - b.y) ** 2) / np.float32(b.b)
            z += np.float32(b.a) * np.clip(1.0 - d, 0, None) ** 1.3
        elif b.kind == "pit":
            d = np.sqrt((xs - b.x) ** 2 + (ys - b.y) ** 2) / np.float32(b.b)
            z -= np.float32(b.a) * np.clip(1.5 * (1.0 - d), 0, 1)
        elif b.kind == "plane":
            z += np.float32(b.a) * (xs - b.x) + np.float32(b.b) * (ys - b.y)
        elif b.kind == "bank":  # ground falls by a over a band of width b across the line through (x, y) with normal angle c
            u = (xs - b.x) * np.float32(np.cos(b.c)) + (ys - b.y) * np.float32(np.sin(b.c))
            z -= np.float32(b.a) * np.clip(u / np.float32(b.b), 0, 1)
        elif b.kind == "bowl":  # skate bowl: a depression with steep walls
            d = np.sqrt((xs - b.x) ** 2 + (ys - b.y) ** 2) / np.float32(b.b)
            z -= np.float32(b.a) * np.clip((1.0 - d) * 3.0, 0, 1) ** 0.7
        elif b.kind == "ramp":  # quarter pipe along a line: rises to a over width b in direction c
            u = (xs - b.x) * np.float32(np.cos(b.c)) + (ys - b.y) * np.float32(np.sin(b.c))
            lat = -(xs - b.x) * np.float32(np.sin(b.c)) + (ys - b.y) * np.float32(np.cos(b.c))
            prof = np.where((u > 0) & (u < b.b), (u / np.float32(b.b)) ** 2 * b.a, 0).astype(np.float32)
            z += prof * (np.abs(lat) < 4.0)
    return z


def _stamp_height(maps: Maps, win, m: np.ndarray, hrel: np.ndarray, cls_id: int, inst: int, alb: np.ndarray,
                  absolute: bool = False) -> np.ndarray:
    """Write an object's top surface where it is higher than what is there (z-buffer). Returns the written mask."""
    r0, r1, c0, c1 = win
    g = maps.ground[r0:r1, c0:c1]
    z = np.broadcast_to(hrel if absolute else g + hrel, m.shape)
    cur = maps.hgt[r0:r1, c0:c1]
    w = m & (z >= cur - 1e-3)
    np.copyto(cur, z, where=w)
    np.copyto(maps.cls[r0:r1, c0:c1], np.uint8(cls_id), where=w)
    np.copyto(maps.inst[r0:r1, c0:c1], np.int32(inst), where=w)
    np.copyto(maps.alb[r0:r1, c0:c1], alb, where=w[..., None])
    return w


def _line_mask(grid: Grid, pts: np.ndarray, width: float, pad: float = 0.0):
    win = grid.window(np.asarray(pts), pad_m=width + pad)
    if win is None:
        return None
    r0, r1, c0, c1 = win
    m = np.zeros((r1 - r0, c1 - c0), np.uint8)
    px = np.round((grid.to_px(np.asarray(pts)) - 0.5 - np.array([c0, r0])) * 16).astype(np.int32)
    th = max(1, int(round(width / grid.res)))
    cv2.polylines(m, [px], False, 1, thickness=th, lineType=cv2.LINE_8, shift=4)
    return win, m.view(bool)


def draw_obj(maps: Maps, o: Obj, inst: int, rng_salt: int) -> None:
    """Rasterise one object (its top surface, heights and albedo) with a z-test."""
    g = maps.grid
    k = o.kind
    col = o.color
    if k == "line":  # fences, walls, goal frames: a polyline of width params['width']
        got = _line_mask(g, o.poly, o.params.get("width", 0.1))
        if got is None:
            return
        win, m = got
        xs, ys = g.coords(win)
        shade = np.ones(m.shape, np.float32)
        post = o.params.get("posts", 0.0)
        if post:  # fence posts slightly darker and taller
            u = (xs * np.float32(np.cos(o.yaw)) + ys * np.float32(np.sin(o.yaw)))
            shade = np.where(np.abs(((u / post) % 1.0) - 0.5) > 0.45, 0.75, 1.0).astype(np.float32)
        _stamp_height(maps, win, m, np.float32(o.h), o.cls, inst, col * shade[..., None])
        return
    got = g.poly_mask(o.poly)
    if got is None:
        return
    win, m = got
    if not m.any():
        return
    xs, ys = g.coords(win)
    cx, cy = float(o.poly[:, 0].mean()), float(o.poly[:, 1].mean())
    u, v = _local(xs, ys, cx, cy, o.yaw)
    p = o.params
    if k == "box":
        alb = np.broadcast_to(col, m.shape + (3,)).copy()
        pat = p.get("pattern")
        if pat == "corrugated":
            alb *= (1.0 + 0.1 * np.sin(2 * np.pi * u / 0.25))[..., None]
        elif pat == "slats":
            alb *= np.where((v / 0.12) % 1.0 < 0.25, 0.6, 1.0)[..., None]
        elif pat == "rim":  # lighter edge (parapet) round a flat roof
            edge = p.get("rim", 0.3)
            rim = (np.abs(u) > p["hw"] - edge) | (np.abs(v) > p["hl"] - edge)
            alb = np.where(rim[..., None], alb * 1.35, alb)
        elif pat == "stripes":  # barriers
            alb = np.where(((u + v) / 0.5 % 1.0 < 0.5)[..., None], srgb_to_linear((200, 30, 30)), alb)
        _stamp_height(maps, win, m, np.float32(o.h), o.cls, inst, alb, absolute=p.get("absolute", False))
    elif k == "gable":  # pitched roof, ridge along local y (or a hip roof with params['hip'])
        hw, hl = p["hw"], p["hl"]
        eave = p.get("eave", o.h - 2.0)
        slope = (o.h - eave) / hw
        d_eave = hw - np.abs(u)
        if p.get("hip", False):
            d_eave = np.minimum(d_eave, hl - np.abs(v))
        z = np.float32(p.get("base", 0.0) + eave) + slope * np.clip(d_eave, 0, None)
        tile = 1.0 + 0.08 * np.sin(2 * np.pi * v / 0.33) * np.sign(u + 1e-3)
        rows = np.where((np.abs(u) % 0.4) < 0.05, 0.85, 1.0)
        alb = col[None, None, :] * (tile * rows)[..., None].astype(np.float32)
        ridge = np.abs(u) < 0.12
        alb = np.where(ridge[..., None], col * 0.8, alb)
        _stamp_height(maps, win, m, z.astype(np.float32), o.cls, inst, alb.astype(np.float32), absolute=True)
    elif k == "dome":  # canopies, bushes, rocks, hay bales seen from above
        rx, ry = p["rx"], p["ry"]
        d2 = np.clip((u / rx) ** 2 + (v / ry) ** 2, 0, 1)
        clump = p.get("clump", 0.0)
        z = np.float32(o.zb) + np.float32(o.h - o.zb) * np.sqrt(1.0 - d2)
        alb = np.broadcast_to(col, m.shape + (3,)).astype(np.float32)
        if clump:
            n = _clump(xs, ys, p.get("clump_scale", 0.6), rng_salt + inst)
            z = z + np.float32(clump) * n
            alb = alb * (0.78 + 0.35 * n)[..., None]
        if o.zb > 0:  # the canopy edge droops
            z = np.maximum(z, np.float32(o.zb))
        _stamp_height(maps, win, m, z.astype(np.float32), o.cls, inst, alb)
    elif k == "cyl":  # pipes / logs lying along local y
        r = p["r"]
        z = np.sqrt(np.clip(r * r - u * u, 0, None)) + r
        alb = np.broadcast_to(col, m.shape + (3,)).astype(np.float32)
        _stamp_height(maps, win, m, z.astype(np.float32), o.cls, inst, alb)
    elif k in ("person", "dog", "car", "bicycle", "casualty"):
        _draw_agent_shape(maps, win, m, u, v, o, inst)


_CLUMP_N = 512
_CLUMP_TEXEL = 0.04  # metres per texel at clump scale 1 m
_CLUMP: np.ndarray | None = None


def _clump_tile() -> np.ndarray:
    """A fixed, seamless 0..1 leafy pattern: blurred noise at two scales (leaf clusters and twigs), cached."""
    global _CLUMP
    if _CLUMP is None:
        rs = np.random.default_rng(7)
        acc = np.zeros((_CLUMP_N, _CLUMP_N), np.float32)
        for sigma, w in ((6.0, 1.0), (2.2, 0.45), (0.8, 0.2)):
            n = rs.standard_normal((_CLUMP_N, _CLUMP_N)).astype(np.float32)
            big = cv2.GaussianBlur(np.tile(n, (3, 3)), (0, 0), sigma)[_CLUMP_N : 2 * _CLUMP_N, _CLUMP_N : 2 * _CLUMP_N]
            acc += w * big / big.std()
        acc /= acc.std()
        _CLUMP = (1.0 / (1.0 + np.exp(-1.6 * acc))).astype(np.float32)  # soft clumps with dark gaps
    return _CLUMP


def _clump(xs: np.ndarray, ys: np.ndarray, scale: float, salt: int) -> np.ndarray:
    """0..1 leafy clump pattern anchored in the world: a lookup in a cached tile (cheap, deterministic)."""
    t = _clump_tile()
    k = np.float32(1.0 / (_CLUMP_TEXEL * scale))
    o = (salt * 97) % _CLUMP_N
    ix = (np.floor(xs * k).astype(np.int64) + o) % _CLUMP_N
    iy = (np.floor(ys * k).astype(np.int64) + 3 * o) % _CLUMP_N
    return t[iy, ix]


def _draw_agent_shape(maps: Maps, win, m: np.ndarray, u: np.ndarray, v: np.ndarray, o: Obj, inst: int) -> None:
    """People, dogs, cars and bicycles: local y = forward, local x = right (o.yaw is the heading)."""
    k, p, col = o.kind, o.params, o.color
    alb = np.broadcast_to(col, m.shape + (3,)).astype(np.float32).copy()
    if k == "person":
        head = (u * u + v * v) < 0.11**2
        z = np.where(head, 1.72, 1.45).astype(np.float32)
        alb[head] = p["hair"]
        arms = np.abs(u) > 0.17
        alb[arms & ~head] *= 0.8
    elif k == "casualty":  # lying on the ground, head at +y
        head = (u * u + (v - 0.75) ** 2) < 0.12**2
        z = np.where(head, 0.25, 0.2).astype(np.float32)
        alb[head] = p["hair"]
        legs = v < -0.15
        alb[legs] = p.get("legs", col * 0.5)
    elif k == "dog":
        head = (u * u + (v - 0.36) ** 2) < 0.11**2
        z = np.where(head, 0.55, 0.5).astype(np.float32)
        alb[head] *= 0.85
    elif k == "car":
        hl, hw = p["hl"], p["hw"]
        cabin = (np.abs(v - p.get("cab_off", -0.2)) < hl * 0.42) & (np.abs(u) < hw * 0.82)
        z = np.where(cabin, p.get("h", 1.45), p.get("h", 1.45) * 0.68).astype(np.float32)
        glass = srgb_to_linear((28, 32, 40))
        front = cabin & (v > p.get("cab_off", -0.2) + hl * 0.22)
        rear = cabin & (v < p.get("cab_off", -0.2) - hl * 0.3)
        side = cabin & (np.abs(u) > hw * 0.66)
        alb[front | rear | side] = glass
        if p.get("sunroof", False):
            alb[cabin & (np.abs(u) < hw * 0.3) & (np.abs(v - p.get("cab_off", -0.2)) < hl * 0.12)] = glass
        lights = (np.abs(v) > hl * 0.93) & (np.abs(u) > hw * 0.55)
        alb[lights] = srgb_to_linear((230, 230, 220)) if True else col
    else:  # bicycle: two wheels + frame, drawn as thin shapes; the rest of the footprint is not the bike
        wheel_r = 0.34
        rw = np.sqrt(u * u + (np.abs(v) - 0.52) ** 2)
        wheels = np.abs(rw - wheel_r) < max(0.04, maps.grid.res * 0.6)
        frame = (np.abs(u) < max(0.03, maps.grid.res * 0.6)) & (np.abs(v) < 0.55)
        bar = (np.abs(v - 0.45) < max(0.03, maps.grid.res * 0.6)) & (np.abs(u) < 0.3)
        seat = (u * u + (v + 0.2) ** 2) < 0.07**2
        part = wheels | frame | bar | seat
        m = m & part
        z = np.where(wheels, 0.7, 1.0).astype(np.float32)
        alb[wheels] = srgb_to_linear((25, 25, 25))
        alb[seat] = srgb_to_linear((20, 20, 20))
    _stamp_height(maps, win, m, z, o.cls, inst, alb)


# ----------------------------------------------------------------------------------------- batched small shapes
_AGENT_KINDS = ("person", "casualty", "dog", "car", "bicycle")
_BATCH_MAX_CELLS = 81  # window side (cells) up to which shapes are drawn all at once


def _kind_radius(kind: str, objs: list[Obj]) -> float:
    if kind == "person":
        return 0.3
    if kind == "dog":
        return 0.5
    if kind in ("casualty", "bicycle"):
        return 0.95
    return max(float(np.hypot(o.params["hw"], o.params["hl"])) for o in objs) + 0.05


def _shape_parts(kind: str, objs: list[Obj], u: np.ndarray, v: np.ndarray, res: float):
    """(mask, z above terrain, part index) (N, K, K) and per-object palettes (N, P, 3) of one kind."""
    n = len(objs)
    col = np.array([o.color for o in objs], np.float32)
    if kind == "person":
        h = np.array([o.h for o in objs], np.float32)[:, None, None]
        mask = (u / 0.26) ** 2 + (v / 0.15) ** 2 <= 1.0
        head = (u * u + v * v) < 0.11**2
        z = np.where(head, h, h * 0.84)
        part = np.where(head, 1, np.where(np.abs(u) > 0.17, 2, 0))
        pal = np.stack([col, np.array([o.params["hair"] for o in objs], np.float32), col * 0.8], axis=1)
    elif kind == "casualty":
        mask = (np.abs(u) <= 0.25) & (np.abs(v) <= 0.9)
        head = (u * u + (v - 0.75) ** 2) < 0.12**2
        z = np.where(head, np.float32(0.25), np.float32(0.2)) + 0 * u
        part = np.where(head, 1, np.where(v < -0.15, 2, 0))
        pal = np.stack([col, np.array([o.params["hair"] for o in objs], np.float32),
                        np.array([o.params.get("legs", o.color * 0.5) for o in objs], np.float32)], axis=1)
    elif kind == "dog":
        mask = (u / 0.14) ** 2 + (v / 0.46) ** 2 <= 1.0
        head = (u * u + (v - 0.36) ** 2) < 0.11**2
        z = np.where(head, np.float32(0.55), np.float32(0.5)) + 0 * u
        part = head.astype(np.int8)
        pal = np.stack([col, col * 0.85], axis=1)
    elif kind == "car":
        f = lambda key, d: np.array([o.params.get(key, d) for o in objs], np.float32)[:, None, None]  # noqa: E731
        hw, hl, h, cab = f("hw", 0.9), f("hl", 2.2), f("h", 1.45), f("cab_off", -0.2)
        sun = f("sunroof", 0.0) > 0.5
        r = np.float32(0.35)
        du = np.maximum(np.abs(u) - (hw - r), 0)
        dv = np.maximum(np.abs(v) - (hl - r), 0)
        mask = (np.abs(u) <= hw) & (np.abs(v) <= hl) & (du * du + dv * dv <= r * r)
        cabin = (np.abs(v - cab) < hl * 0.42) & (np.abs(u) < hw * 0.82)
        z = np.where(cabin, h, h * 0.68)
        glass = cabin & ((v > cab + hl * 0.22) | (v < cab - hl * 0.3) | (np.abs(u) > hw * 0.66)
                         | (sun & (np.abs(u) < hw * 0.3) & (np.abs(v - cab) < hl * 0.12)))
        lights = (np.abs(v) > hl * 0.93) & (np.abs(u) > hw * 0.55)
        part = np.where(glass, 1, np.where(lights, 2, 0))
        pal = np.stack([col, np.broadcast_to(srgb_to_linear((28, 32, 40)), (n, 3)),
                        np.broadcast_to(srgb_to_linear((230, 230, 220)), (n, 3))], axis=1)
    else:  # bicycle: two wheels + frame + bar + seat; the rest of the footprint is not the bike
        t = max(0.035, res * 0.6)
        rw = np.sqrt(u * u + (np.abs(v) - 0.52) ** 2)
        wheels = np.abs(rw - 0.34) < t
        frame = (np.abs(u) < t) & (np.abs(v) < 0.55)
        bar = (np.abs(v - 0.45) < t) & (np.abs(u) < 0.3)
        seat = (u * u + (v + 0.2) ** 2) < 0.07**2
        mask = wheels | frame | bar | seat
        z = np.where(wheels, np.float32(0.7), np.float32(1.0)) + 0 * u
        part = np.where(wheels, 1, np.where(seat, 2, 0))
        dark = np.broadcast_to(srgb_to_linear((25, 25, 25)), (n, 3))
        pal = np.stack([col, dark, dark], axis=1)
    return mask, z.astype(np.float32), part, pal


def draw_shapes(maps: Maps, items: list[tuple[Obj, int]]) -> None:
    """Draw people, dogs, cars, bicycles and casualties; small ones of a kind all at once (one set of array ops)."""
    g = maps.grid
    by_kind: dict[str, list[tuple[Obj, int]]] = {}
    for o, inst in items:
        by_kind.setdefault(o.kind, []).append((o, inst))
    for kind, group in by_kind.items():
        objs = [o for o, _ in group]
        k = int(np.ceil(_kind_radius(kind, objs) / g.res))
        if 2 * k + 1 > _BATCH_MAX_CELLS:
            for o, inst in group:
                draw_obj(maps, o, inst, 0)
            continue
        insts = np.array([i for _, i in group], np.int32)
        cen = np.array([o.poly.mean(0) for o in objs])
        yaw = np.array([o.yaw for o in objs])
        cc = np.floor((cen[:, 0] - g.x0) / g.res).astype(np.int64)
        rr = np.floor((g.y1 - cen[:, 1]) / g.res).astype(np.int64)
        d = np.arange(-k, k + 1)
        cols = cc[:, None, None] + d[None, None, :]
        rows = rr[:, None, None] + d[None, :, None]
        dx = (g.x0 + (cols + 0.5) * g.res - cen[:, 0, None, None]).astype(np.float32)
        dy = (g.y1 - (rows + 0.5) * g.res - cen[:, 1, None, None]).astype(np.float32)
        c = np.cos(yaw).astype(np.float32)[:, None, None]
        s_ = np.sin(yaw).astype(np.float32)[:, None, None]
        u = dx * c + dy * s_
        v = -dx * s_ + dy * c
        mask, z, part, pal = _shape_parts(kind, objs, u, v, g.res)
        mask = mask & (rows >= 0) & (rows < g.h) & (cols >= 0) & (cols < g.w)
        ni, ri, ci = np.nonzero(mask)
        if not ni.size:
            continue
        R = rows[ni, ri, 0]
        Cc = cols[ni, 0, ci]
        zz = maps.ground[R, Cc] + z[ni, ri, ci]
        ok = zz >= maps.hgt[R, Cc] - 1e-3
        ni, R, Cc, zz, pi = ni[ok], R[ok], Cc[ok], zz[ok], part[ni, ri, ci][ok]
        maps.hgt[R, Cc] = zz
        maps.cls[R, Cc] = np.array([o.cls for o in objs], np.uint8)[ni]
        maps.inst[R, Cc] = insts[ni]
        maps.alb[R, Cc] = pal[ni, pi]



def agent_obj(a: Agent, t: float) -> Obj:
    """The Obj an agent is at time t (footprint oriented along its heading)."""
    x, y, hd = a.at(t)
    yaw = hd - np.pi / 2  # local +y = forward
    p = dict(a.params)
    if a.kind == "person":
        return Obj("person", C["person"], ellipse(x, y, 0.26, 0.15, yaw, n=12), 1.72, a.color, yaw, params=p)
    if a.kind == "casualty":
        return Obj("casualty", C["person"], rect(x, y, 0.5, 1.8, yaw), 0.25, a.color, yaw, params=p)
    if a.kind == "dog":
        return Obj("dog", C["dog"], ellipse(x, y + 0.0, 0.14, 0.46, yaw, n=12), 0.55, a.color, yaw, params=p)
    if a.kind == "car":
        hw, hl = p["hw"], p["hl"]
        return Obj("car", C["car"], _rounded_rect(x, y, 2 * hw, 2 * hl, yaw, 0.35), p.get("h", 1.45), a.color, yaw, params=p)
    if a.kind == "bicycle":
        return Obj("bicycle", C["bicycle"], rect(x, y, 0.62, 1.8, yaw), 1.0, a.color, yaw, params=p)
    raise ValueError(f"unknown agent kind {a.kind!r}")


_RR_A = np.concatenate([np.linspace(a0, a0 + np.pi / 2, 4) for a0 in (0.0, np.pi / 2, np.pi, 1.5 * np.pi)])
_RR_S = np.repeat(np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], float), 4, axis=0)


def _rounded_rect(cx: float, cy: float, w: float, ln: float, yaw: float, r: float) -> np.ndarray:
    loc = _RR_S * np.array([w / 2 - r, ln / 2 - r]) + r * np.stack([np.cos(_RR_A), np.sin(_RR_A)], axis=1)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([cx + loc[:, 0] * c - loc[:, 1] * s, cy + loc[:, 0] * s + loc[:, 1] * c], axis=1)


def _fill_full(img: np.ndarray, grid: Grid, poly: np.ndarray, value: int) -> None:
    pts = np.round((grid.to_px(poly) - 0.5) * 16.0).astype(np.int32)
    cv2.fillPoly(img, [pts], value, lineType=cv2.LINE_8, shift=4)


def draw_world_static(world: World, grid: Grid, salt: int) -> tuple[Maps, InstanceTable]:
    """Rasterise terrain, regions and static objects. Instance ids: 0 base, regions, then objects, then agents.

    Regions are filled as ids straight into the full layers (cheap even when a region covers the map); the
    albedo, patterns and kerb heights are then applied to the pixels each region finally owns.
    """
    maps = Maps.empty(grid)
    maps.ground[:] = terrain(grid, world.bumps)
    n = 1 + len(world.regions) + len(world.objects) + len(world.agents) + 2
    table = InstanceTable.make(n)
    base = world.base
    regions = ([base] if base is not None else []) + list(world.regions)
    first = 0 if base is not None else 1
    lut = np.zeros((1 + len(world.regions), 3), np.float32)
    # Runs of plain regions with the same class and colour (lane marks, bay lines) are filled in one call.
    i = 0
    while i < len(regions):
        reg = regions[i]
        rid = first + i
        table.cls[rid] = reg.cls
        lut[rid] = reg.color
        if rid == 0:
            maps.cls[:] = reg.cls
            i += 1
            continue
        j = i + 1
        if reg.tex == "plain" and not reg.dz:
            while (j < len(regions) and regions[j].tex == "plain" and not regions[j].dz and regions[j].cls == reg.cls
                   and np.array_equal(regions[j].color, reg.color)):
                table.cls[first + j] = reg.cls
                lut[first + j] = reg.color
                j += 1
        polys = [r.poly for r in regions[i:j]]
        allpx = np.round((grid.to_px(np.concatenate(polys)) - 0.5) * 16.0).astype(np.int32)
        # One polygon per call: a multi-contour fillPoly is even-odd and would punch holes where pieces overlap.
        for q in np.split(allpx, np.cumsum([len(q) for q in polys])[:-1]):
            cv2.fillPoly(maps.cls, [q], int(reg.cls), lineType=cv2.LINE_8, shift=4)
            cv2.fillPoly(maps.inst, [q], rid, lineType=cv2.LINE_8, shift=4)
        i = j
    maps.alb[:] = lut[maps.inst]
    for i, reg in enumerate(regions):
        rid = first + i
        if reg.tex == "plain" and not reg.dz:
            continue
        win = (0, grid.h, 0, grid.w) if rid == 0 else grid.window(reg.poly)
        if win is None:
            continue
        r0, r1, c0, c1 = win
        m = maps.inst[r0:r1, c0:c1] == rid
        if not m.any():
            continue
        if reg.tex != "plain":
            xs, ys = grid.coords(win)
            pat = _region_pattern(reg, xs, ys, salt + rid)
            a = maps.alb[r0:r1, c0:c1]
            np.copyto(a, a * pat[..., None], where=m[..., None])
        if reg.dz:
            gw = maps.ground[r0:r1, c0:c1]
            gw[m] += np.float32(reg.dz)
    maps.hgt[:] = maps.ground
    maps.gcls = maps.cls.copy()
    maps.galb = maps.alb.copy()
    off = 1 + len(world.regions)
    shapes = []
    for j, o in enumerate(world.objects):
        inst = off + j
        table.note(inst, o)
        if o.kind in _AGENT_KINDS:
            shapes.append((o, inst))
            continue
        if o.params.get("building"):
            p = o.params
            table.building[inst] = True
            table.cx[inst], table.cy[inst] = float(o.poly[:, 0].mean()), float(o.poly[:, 1].mean())
            table.yaw[inst], table.hw[inst], table.hl[inst] = o.yaw, p["hw"], p["hl"]
            table.floor_h[inst], table.win_sp[inst], table.door_s[inst] = p.get("floor_h", 3.0), p.get("win_sp", 2.6), p.get("door_s", 0.0)
            table.wall_rgb[inst] = p["wall"]
        draw_obj(maps, o, inst, salt)
    draw_shapes(maps, shapes)
    return maps, table


def draw_agents(maps: Maps, world: World, t: float, table: InstanceTable, salt: int) -> list[Obj]:
    """Draw the agents (and the rescue target) at time t onto `maps` in place; returns their Objs (for shadows)."""
    off = 1 + len(world.regions) + len(world.objects)
    objs = []
    agents = list(world.agents) + ([world.rescue] if world.rescue is not None else [])
    for j, a in enumerate(agents):
        o = agent_obj(a, t)
        table.note(off + j, o)
        objs.append(o)
    draw_shapes(maps, [(o, off + j) for j, o in enumerate(objs)])
    return objs


def rescue_instance(world: World) -> int:
    """Instance id of the rescue target (-1 when the world has none)."""
    if world.rescue is None:
        return -1
    return 1 + len(world.regions) + len(world.objects) + len(world.agents)
