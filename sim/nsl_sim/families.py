"""The nine terrain families: procedural layouts in world metres.

Each family function fills a `World` inside the given bounds around a focus (the ground point the
final frame looks at). Layout randomness comes from the world stream only, so a scenario's static
world is the same for all its runs; moving agents come from `spawn_agents` with the run's stream.
Every family reserves one or more *clearings*: open landable disks (radius >= 2.6 m) of different
size, the candidate safe zones. Hazards are never placed inside a clearing plus their own radius.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from nsl_schemas.taxonomy import CLASS_ID, LANDABLE

from .raster import srgb_to_linear
from .world import Agent, Bump, Obj, Surface, World, agent_obj, buffer_line, ellipse, lobed, rect

__all__ = ["FAMILIES", "Ctx", "build_world", "spawn_agents"]

C = CLASS_ID

FAMILIES: tuple[str, ...] = (
    "urban_plaza",
    "park",
    "suburban_houses",
    "parking_lot",
    "construction_site",
    "waterfront",
    "rural_field",
    "sports_ground",
    "crowded_event",
)


# ------------------------------------------------------------------------------------ colours
def tone(rng: np.random.Generator, rgb: tuple[int, int, int], var: float = 0.08, hue: float = 0.03) -> np.ndarray:
    """A linear albedo near the sRGB colour `rgb`: brightness varies by `var`, each channel by `hue`."""
    z = rng.standard_normal(4)
    base = np.asarray(rgb, np.float64) * ((1.0 + var * z[0]) * (1.0 + hue * z[1:]))
    return ((np.clip(base, 0, 255) / 255.0) ** 2.2).astype(np.float32)


GRASS = [(88, 112, 52), (98, 122, 58), (76, 100, 46), (110, 124, 64), (92, 106, 56)]
ASPHALT = [(78, 78, 80), (92, 92, 94), (64, 65, 68), (104, 102, 100)]
CONCRETE = [(176, 172, 164), (160, 156, 148), (190, 186, 176), (150, 146, 140)]
PAVERS = [(168, 150, 132), (150, 122, 104), (186, 178, 166), (140, 136, 132), (176, 160, 140)]
DIRT = [(134, 108, 78), (150, 122, 88), (116, 92, 68), (160, 136, 102)]
GRAVEL = [(156, 150, 138), (170, 162, 146), (140, 136, 128)]
TREE = [(56, 80, 38), (66, 92, 44), (48, 70, 36), (80, 98, 50), (92, 96, 46)]
BUSH = [(60, 84, 40), (70, 92, 46), (52, 76, 38)]
CLOTHES = [(200, 40, 40), (40, 60, 150), (30, 30, 34), (230, 230, 225), (60, 120, 60), (210, 180, 40), (120, 70, 140),
           (100, 100, 110), (240, 120, 30), (150, 100, 70), (60, 150, 190), (190, 80, 120)]
SKIN = [(224, 188, 160), (198, 150, 120), (150, 104, 76), (96, 64, 46), (236, 206, 180)]
HAIR = [(30, 24, 20), (60, 40, 28), (110, 80, 50), (190, 160, 110), (150, 150, 150), (200, 160, 130)]
CARS = [(225, 225, 225), (30, 30, 34), (165, 168, 172), (100, 102, 108), (150, 26, 26), (32, 52, 112), (60, 70, 80),
        (200, 200, 205), (120, 100, 70), (20, 70, 60)]
DOGS = [(120, 84, 50), (40, 34, 30), (210, 190, 150), (180, 130, 70), (90, 90, 90)]
ROOF_FLAT = [(128, 128, 126), (100, 100, 104), (150, 146, 140), (84, 86, 90), (170, 170, 166)]
ROOF_TILE = [(150, 76, 56), (120, 78, 62), (72, 74, 82), (160, 100, 70), (96, 66, 56), (140, 144, 150)]
WALLS = [(205, 198, 186), (186, 166, 144), (150, 96, 76), (220, 214, 200), (170, 170, 165), (196, 180, 150)]


# ------------------------------------------------------------------------------------ context
class DiscIndex:
    """Occupied disks (x, y, r) in metres with a spatial hash, so overlap tests stay cheap with hundreds of objects.

    A disk is filed under every hash cell its bounding box touches; a query looks only at the cells its
    own bounding box touches. Very large disks (water, reserved areas) sit in a short list checked always.
    """

    def __init__(self, cell: float = 3.0, big: float = 10.0) -> None:
        self.cell = cell
        self.big_r = big
        self.grid: dict[tuple[int, int], list[tuple[float, float, float]]] = {}
        self.big: list[tuple[float, float, float]] = []
        self.all: list[tuple[float, float, float]] = []

    def add(self, x: float, y: float, r: float) -> None:
        d = (float(x), float(y), float(r))
        self.all.append(d)
        if r > self.big_r:
            self.big.append(d)
            return
        c = self.cell
        for i in range(int((x - r) // c), int((x + r) // c) + 1):
            for j in range(int((y - r) // c), int((y + r) // c) + 1):
                self.grid.setdefault((i, j), []).append(d)

    def hits(self, x: float, y: float, r: float) -> bool:
        """True if a disk of radius r at (x, y) overlaps any stored disk."""
        for cx, cy, cr in self.big:
            if (x - cx) ** 2 + (y - cy) ** 2 < (r + cr) ** 2:
                return True
        c = self.cell
        g = self.grid
        for i in range(int((x - r) // c), int((x + r) // c) + 1):
            for j in range(int((y - r) // c), int((y + r) // c) + 1):
                for cx, cy, cr in g.get((i, j), ()):
                    if (x - cx) ** 2 + (y - cy) ** 2 < (r + cr) ** 2:
                        return True
        return False


@dataclass
class Ctx:
    """Layout state: bounds (m), focus point and radius (m), the world being built and occupied disks."""

    rng: np.random.Generator
    xmin: float
    xmax: float
    ymin: float
    ymax: float
    fx: float
    fy: float
    fr: float
    world: World
    occ: DiscIndex = field(default_factory=DiscIndex)
    resv: DiscIndex = field(default_factory=DiscIndex)  # reserved for layout only (roads): agents may enter
    walk: list[tuple[np.ndarray, int, dict]] = field(default_factory=list)  # (polygon, count, mix)
    lanes: list[tuple[np.ndarray, np.ndarray, int, tuple[float, float]]] = field(default_factory=list)
    clutter: float = 1.0  # multiplies object and people counts (0.6 sparse .. 2.4 busy)
    _bbox_cache: list = field(default_factory=list)

    def n(self, lo: int, hi: int) -> int:
        """A count in [lo, hi) scaled by the scene's clutter level."""
        return int(round(int(self.rng.integers(lo, hi)) * self.clutter))

    # --- geometry helpers
    def uniform(self, margin: float = 0.0) -> tuple[float, float]:
        r = self.rng
        return float(r.uniform(self.xmin - margin, self.xmax + margin)), float(r.uniform(self.ymin - margin, self.ymax + margin))

    def near_focus(self, frac: float = 1.0) -> tuple[float, float]:
        a = self.rng.uniform(0, 2 * np.pi)
        d = self.fr * frac * np.sqrt(self.rng.uniform())
        return float(self.fx + d * np.cos(a)), float(self.fy + d * np.sin(a))

    def free(self, x: float, y: float, r: float) -> bool:
        """True if a hazard of radius r at (x, y) overlaps no occupied disk and stays 2.2 m clear of every clearing."""
        if self.occ.hits(x, y, r) or self.resv.hits(x, y, r):
            return False
        for cx, cy, cr in self.world.clearings:
            if (x - cx) ** 2 + (y - cy) ** 2 < (r + cr + 0.2) ** 2:
                return False
        return True

    def free_poly(self, poly: np.ndarray, pad: float = 0.0) -> bool:
        c = poly.mean(0)
        r = float(np.sqrt(((poly - c) ** 2).sum(1).max())) + pad
        return self.free(float(c[0]), float(c[1]), r)

    def occupy(self, x: float, y: float, r: float) -> None:
        self.occ.add(x, y, r)

    def clear_of_clearings(self, poly: np.ndarray, pad: float = 0.0) -> bool:
        c = poly.mean(0)
        r = float(np.sqrt(((poly - c) ** 2).sum(1).max())) + pad
        return all((c[0] - cx) ** 2 + (c[1] - cy) ** 2 >= (r + cr + 0.2) ** 2 for cx, cy, cr in self.world.clearings)

    def surface_at(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Class ids of the ground regions painted so far at points (xs, ys) (the last region painted wins)."""
        out = np.full(np.shape(xs), self.world.base.cls if self.world.base is not None else 0, np.int64)
        done = np.zeros(np.shape(xs), bool)
        regs = self.world.regions
        if len(self._bbox_cache) != len(regs):
            self._bbox_cache = [np.concatenate([r.poly.min(0), r.poly.max(0)]) for r in regs]
        boxes = np.array(self._bbox_cache).reshape(-1, 4)
        hit = ((boxes[:, None, 0] <= xs[None]) & (boxes[:, None, 2] >= xs[None]) & (boxes[:, None, 1] <= ys[None])
               & (boxes[:, None, 3] >= ys[None])).any(axis=1)
        for k in np.nonzero(hit)[0][::-1]:
            reg = regs[k]
            lo, hi = self._bbox_cache[k][:2], self._bbox_cache[k][2:]
            cand = ~done & (xs >= lo[0]) & (xs <= hi[0]) & (ys >= lo[1]) & (ys <= hi[1])
            if cand.any():
                ins = np.zeros(np.shape(xs), bool)
                ins[cand] = _inside(reg.poly, xs[cand], ys[cand])
                out[ins] = reg.cls
                done |= ins
            if done.all():
                break
        return out

    def landable_disk(self, x: float, y: float, r: float) -> bool:
        """True if the centre and 12 points on the rim of the disk lie on landable ground regions."""
        t = np.linspace(0, 2 * np.pi, 12, endpoint=False)
        xs = np.concatenate([[x], x + r * np.cos(t)])
        ys = np.concatenate([[y], y + r * np.sin(t)])
        return bool(np.isin(self.surface_at(xs, ys), list(LANDABLE)).all())

    def add_clearing(self, rmin: float = 2.8, rmax: float = 7.0, frac: float = 0.8, test: Callable[[float, float], bool] | None = None,
                     tries: int = 60) -> bool:
        """Reserve an open disk near the focus, on landable ground, overlapping no occupied disk or other clearing."""
        for _ in range(tries):
            r = float(self.rng.uniform(rmin, rmax))
            x, y = self.near_focus(frac)
            if test is not None and not test(x, y):
                continue
            if (all((x - cx) ** 2 + (y - cy) ** 2 >= (r + cr + 1.0) ** 2 for cx, cy, cr in self.world.clearings) and self.free(x, y, r)
                    and self.landable_disk(x, y, r)):
                self.world.clearings.append((x, y, r))
                return True
        return False

    # --- adding things
    def region(self, poly: np.ndarray, cls: str, color: np.ndarray, tex: str = "plain", dz: float = 0.0, **params) -> None:
        self.world.regions.append(Surface(np.asarray(poly, float), C[cls], color, tex, params, dz))

    def obj(self, o: Obj, pad: float = 0.0, force: bool = False) -> bool:
        """Add a hazard object if its footprint disk is free (or `force`); occupies its disk."""
        c = o.poly.mean(0)
        r = float(np.sqrt(((o.poly - c) ** 2).sum(1).max()))
        if not force and not self.free(float(c[0]), float(c[1]), r + pad):
            return False
        if force and not self.clear_of_clearings(o.poly, pad):
            return False
        self.world.objects.append(o)
        self.occupy(float(c[0]), float(c[1]), r)
        return True

    def scatter(self, n: int, make: Callable[[float, float], Obj | None], where: Callable[[float, float], bool] | None = None,
                pad: float = 0.2, tries: int = 4, near: bool = False) -> int:
        got = 0
        for _ in range(n * tries):
            if got >= n:
                break
            x, y = self.near_focus(1.6) if near else self.uniform(3.0)
            if where is not None and not where(x, y):
                continue
            if not self.free(x, y, max(0.1, 0.3 + pad)):  # cheap pre-test before building the object
                continue
            o = make(x, y)
            if o is not None and self.obj(o, pad):
                got += 1
        return got

    # --- object factories
    def tree(self, x: float, y: float, r: float | None = None, h: float | None = None, color=None) -> Obj:
        rng = self.rng
        r = float(r if r is not None else rng.uniform(1.8, 4.5))
        h = float(h if h is not None else rng.uniform(5.0, 12.0) * (r / 3.5) ** 0.5)
        col = color if color is not None else tone(rng, TREE[rng.integers(len(TREE))], 0.1)
        zb = h * rng.uniform(0.3, 0.5)
        return Obj("dome", C["tree"], lobed(rng, x, y, r, 0.18), h, col, 0.0, zb,
                   {"rx": r * 1.05, "ry": r * 1.05, "clump": r * 0.18, "clump_scale": rng.uniform(0.7, 1.3), "shadow": 0.9})

    def bush(self, x: float, y: float, r: float | None = None, h: float | None = None) -> Obj:
        rng = self.rng
        r = float(r if r is not None else rng.uniform(0.6, 1.8))
        h = float(h if h is not None else rng.uniform(0.5, 1.6))
        return Obj("dome", C["vegetation"], lobed(rng, x, y, r, 0.25), h, tone(rng, BUSH[rng.integers(len(BUSH))], 0.1), 0.0, 0.0,
                   {"rx": r * 1.1, "ry": r * 1.1, "clump": 0.25, "clump_scale": 0.35})

    def rock(self, x: float, y: float, r: float | None = None) -> Obj:
        rng = self.rng
        r = float(r if r is not None else rng.uniform(0.3, 1.2))
        return Obj("dome", C["rocks"], lobed(rng, x, y, r, 0.35, n=14), r * rng.uniform(0.5, 0.9), tone(rng, (128, 122, 112), 0.15), 0.0, 0.0,
                   {"rx": r * 1.2, "ry": r * 1.2, "clump": 0.08, "clump_scale": 0.3})

    def box(self, x: float, y: float, w: float, ln: float, h: float, yaw: float, cls: str, rgb, pattern: str | None = None, **params) -> Obj:
        return Obj("box", C[cls], rect(x, y, w, ln, yaw), h, tone(self.rng, rgb, 0.06), yaw, 0.0,
                   {"pattern": pattern, "hw": w / 2, "hl": ln / 2, **params})

    def building(self, x: float, y: float, w: float, ln: float, h: float, yaw: float, gable: bool = False, hip: bool = False,
                 base: float = 0.0) -> Obj:
        rng = self.rng
        wall = tone(rng, WALLS[rng.integers(len(WALLS))], 0.06)
        p = {"building": True, "hw": w / 2, "hl": ln / 2, "wall": wall, "floor_h": float(rng.uniform(2.8, 3.4)),
             "win_sp": float(rng.uniform(2.2, 3.5)), "door_s": float(rng.uniform(-w / 3, w / 3)), "base": base}
        if gable:
            p.update(eave=h - min(w, ln) * rng.uniform(0.2, 0.32), hip=hip)
            return Obj("gable", C["roof"], rect(x, y, w, ln, yaw), h + base, tone(rng, ROOF_TILE[rng.integers(len(ROOF_TILE))], 0.07), yaw, 0.0, p)
        p.update(pattern="rim", rim=0.35, absolute=True)
        return Obj("box", C["roof"], rect(x, y, w, ln, yaw), h + base, tone(rng, ROOF_FLAT[rng.integers(len(ROOF_FLAT))], 0.06), yaw, 0.0, p)

    def roof_clutter(self, b: Obj, n: int) -> None:
        """AC units (obstacle) and skylights (window) on a flat roof."""
        rng = self.rng
        hw, hl = b.params["hw"], b.params["hl"]
        c, s = np.cos(b.yaw), np.sin(b.yaw)
        cx, cy = b.poly.mean(0)
        for _ in range(n):
            u, v = rng.uniform(-hw + 1.2, hw - 1.2), rng.uniform(-hl + 1.2, hl - 1.2)
            x, y = cx + u * c - v * s, cy + u * s + v * c
            if rng.uniform() < 0.6:
                o = Obj("box", C["obstacle"], rect(x, y, rng.uniform(0.8, 2.0), rng.uniform(0.8, 2.5), b.yaw), b.h + rng.uniform(0.6, 1.4),
                        tone(rng, (185, 185, 182), 0.05), b.yaw, 0.0, {"absolute": True, "base_h": b.h})
            else:
                o = Obj("box", C["window"], rect(x, y, rng.uniform(0.8, 1.6), rng.uniform(0.8, 2.2), b.yaw), b.h + 0.15,
                        tone(rng, (70, 90, 110), 0.1), b.yaw, 0.0, {"absolute": True, "base_h": b.h})
            self.world.objects.append(o)

    def line(self, pts, cls: str, h: float, width: float, rgb, posts: float = 0.0, shadow: float = 1.0, pad: float = 0.0) -> bool:
        pts = np.asarray(pts, float)
        for q in buffer_line(pts, width + 2 * pad):
            if not self.clear_of_clearings(q):
                return False
        d = pts[-1] - pts[0]
        o = Obj("line", C[cls], pts, h, tone(self.rng, rgb, 0.06), float(np.arctan2(d[1], d[0])), 0.0,
                {"width": width, "posts": posts, "shadow": shadow})
        self.world.objects.append(o)
        return True

    def fence(self, pts, h: float | None = None, metal: bool | None = None) -> bool:
        metal = bool(self.rng.uniform() < 0.5) if metal is None else metal
        rgb = (150, 152, 150) if metal else (130, 105, 78)
        return self.line(pts, "fence", h or float(self.rng.uniform(1.0, 2.0)), 0.12 if metal else 0.16, rgb, posts=2.5, shadow=0.55 if metal else 0.85)

    def wall(self, pts, h: float | None = None) -> bool:
        return self.line(pts, "wall", h or float(self.rng.uniform(0.8, 2.2)), float(self.rng.uniform(0.22, 0.4)),
                         WALLS[self.rng.integers(len(WALLS))])

    def static_agent(self, kind: str, x: float, y: float, heading: float, **params) -> Obj:
        a = make_agent(self.rng, kind, x, y, heading, 0.0, **params)
        return agent_obj(a, 0.0)

    def car_static(self, x: float, y: float, heading: float) -> Obj:
        return self.static_agent("car", x, y, heading)

    def road(self, p0, p1, width: float, kerb: bool = True, lanes: int = 2, cars: int = 2, sidewalk: float = 2.0) -> np.ndarray:
        """An asphalt road along p0->p1 with centre / edge markings and optional raised sidewalks; returns its polygon."""
        rng = self.rng
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        poly = buffer_line(np.array([p0, p1]), width)[0]
        if sidewalk > 0:
            sw = buffer_line(np.array([p0, p1]), width + 2 * sidewalk)[0]
            self.region(sw, "paved_area", tone(rng, CONCRETE[rng.integers(len(CONCRETE))], 0.05), "tiles", dz=0.14 if kerb else 0.0,
                        tile=1.5, grout=0.03, angle=float(np.arctan2(*(p1 - p0)[::-1])))
        self.region(poly, "paved_area", tone(rng, ASPHALT[rng.integers(len(ASPHALT))], 0.06))
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        nrm = np.array([-d[1], d[0]])
        white = srgb_to_linear((215, 215, 205))
        L = np.linalg.norm(p1 - p0)
        for k in range(int(L / 6)):  # dashed centre line
            a = p0 + d * (k * 6)
            self.region(buffer_line(np.array([a, a + d * 3]), 0.15)[0], "paved_area", white)
        for sgn in (-1, 1):
            e = nrm * sgn * (width / 2 - 0.3)
            self.region(buffer_line(np.array([p0 + e, p1 + e]), 0.12)[0], "paved_area", white * 0.9)
            self.lanes.append((p0 + nrm * sgn * width / 4, p1 + nrm * sgn * width / 4, cars, (3.0, 11.0)))
        return poly

    def paths_walk(self, poly: np.ndarray, n: int, **mix) -> None:
        self.walk.append((np.asarray(poly, float), n, mix))


def tones(rng: np.random.Generator, palette: list[tuple[int, int, int]], n: int, var: float = 0.1, hue: float = 0.03) -> np.ndarray:
    """(n, 3) float32 linear albedos drawn from `palette` with brightness / hue jitter (vectorised `tone`)."""
    pal = np.asarray(palette, np.float64)[rng.integers(len(palette), size=n)]
    z = rng.standard_normal((n, 4))
    base = pal * ((1.0 + var * z[:, :1]) * (1.0 + hue * z[:, 1:]))
    return ((np.clip(base, 0, 255) / 255.0) ** 2.2).astype(np.float32)


def make_people(rng: np.random.Generator, xs, ys, hd, v, hivis: bool = False) -> list[Agent]:
    """Many walking / standing people at once (same looks distribution as `make_agent`)."""
    n = len(xs)
    if n == 0:
        return []
    body = tones(rng, [(240, 130, 20), (220, 230, 40)] if hivis else CLOTHES, n, 0.1, 0.05)
    hair = tones(rng, HAIR, n, 0.1)
    legs = tones(rng, CLOTHES, n, 0.1)
    skin = tones(rng, SKIN, n, 0.05)
    return [Agent("person", float(xs[i]), float(ys[i]), float(hd[i]), float(v[i]), body[i],
                  params={"hair": hair[i], "legs": legs[i], "skin": skin[i]}) for i in range(n)]


def make_agent(rng: np.random.Generator, kind: str, x: float, y: float, heading: float, speed: float, **params) -> Agent:
    """An agent with a randomised look (clothes, hair, car size and colour)."""
    if kind in ("person", "casualty"):
        cl = CLOTHES[rng.integers(len(CLOTHES))]
        p = {"hair": tone(rng, HAIR[rng.integers(len(HAIR))], 0.1), "legs": tone(rng, CLOTHES[rng.integers(len(CLOTHES))], 0.1),
             "skin": tone(rng, SKIN[rng.integers(len(SKIN))], 0.05)}
        p.update(params)
        return Agent(kind, x, y, heading, speed, tone(rng, cl, 0.1, 0.05), params=p)
    if kind == "dog":
        return Agent(kind, x, y, heading, speed, tone(rng, DOGS[rng.integers(len(DOGS))], 0.1), params=dict(params))
    if kind == "car":
        big = rng.uniform() < 0.2
        p = {"hw": float(rng.uniform(0.85, 0.95) * (1.1 if big else 1.0)), "hl": float(rng.uniform(2.05, 2.4) * (1.15 if big else 1.0)),
             "h": float(rng.uniform(1.4, 1.55) * (1.25 if big else 1.0)), "cab_off": float(rng.uniform(-0.45, 0.0)),
             "sunroof": bool(rng.uniform() < 0.15)}
        p.update(params)
        return Agent(kind, x, y, heading, speed, tone(rng, CARS[rng.integers(len(CARS))], 0.05, 0.02), params=p)
    if kind == "bicycle":
        return Agent(kind, x, y, heading, speed, tone(rng, CLOTHES[rng.integers(len(CLOTHES))], 0.1), params=dict(params))
    raise ValueError(kind)


# ------------------------------------------------------------------------------------ families
def _base(ctx: Ctx, cls: str, palette, tex: str = "plain", **params) -> None:
    rng = ctx.rng
    big = np.array([[ctx.xmin - 50, ctx.ymin - 50], [ctx.xmax + 50, ctx.ymin - 50], [ctx.xmax + 50, ctx.ymax + 50], [ctx.xmin - 50, ctx.ymax + 50]])
    ctx.world.base = Surface(big, C[cls], tone(rng, palette[rng.integers(len(palette))], 0.06), tex, params)


def _lawn_clutter(ctx: Ctx, people: tuple[int, int] = (2, 10), things: tuple[int, int] = (2, 8)) -> None:
    """People standing or sitting about, and small things (signs, bins, sprinklers, cones) anywhere open."""
    rng = ctx.rng
    for _ in range(ctx.n(*people)):
        x, y = ctx.uniform()
        o = ctx.static_agent("person", x, y, float(rng.uniform(0, 2 * np.pi)))
        if rng.uniform() < 0.5:  # sitting
            o.h = 1.0
        ctx.obj(o, pad=0.1)
    kinds = [((60, 60, 64), 0.09, 2.2), ((40, 80, 50), 0.3, 0.95), ((200, 200, 200), 0.12, 0.15), ((230, 100, 30), 0.2, 0.7),
             ((120, 110, 100), 0.25, 0.5)]
    for _ in range(ctx.n(*things)):
        x, y = ctx.uniform()
        rgb, r, h = kinds[rng.integers(len(kinds))]
        ctx.obj(Obj("dome", C["obstacle"], ellipse(x, y, r, r, n=10), h, tone(rng, rgb), 0, 0, {"rx": r, "ry": r}), pad=0.1)


def _clearings(ctx: Ctx, n: int, rmin: float = 2.8, rmax: float = 7.5, test=None) -> None:
    for _ in range(n):
        ctx.add_clearing(rmin, rmax, test=test)
    if not ctx.world.clearings:  # always at least one candidate; a small one near the focus
        ctx.add_clearing(2.7, 3.5, frac=1.0, tries=200)


def fam_urban_plaza(ctx: Ctx) -> None:
    rng = ctx.rng
    ang = rng.uniform(0, np.pi)
    _base(ctx, "paved_area", PAVERS, "tiles", tile=float(rng.uniform(0.4, 1.2)), angle=float(ang), var=0.14, grout=0.05)
    _clearings(ctx, int(rng.integers(1, 4)), 3.0, 8.0)
    c, s = np.cos(ang), np.sin(ang)
    d = np.array([c, s])
    n = np.array([-s, c])
    f = np.array([ctx.fx, ctx.fy])
    R = max(ctx.xmax - ctx.xmin, ctx.ymax - ctx.ymin)
    # A road across one side and building blocks beyond it.
    off = rng.uniform(0.55, 0.9) * ctx.fr * 1.6
    side = rng.choice([-1, 1])
    rc = f + n * side * off
    ctx.road(rc - d * R, rc + d * R, float(rng.uniform(6, 9)), cars=int(rng.integers(1, 4)))
    for k in range(-4, 5):
        w, ln, h = rng.uniform(12, 30), rng.uniform(10, 22), rng.uniform(8, 32)
        cpos = rc + n * side * (rng.uniform(8, 12) + ln / 2) + d * (k * 24 + rng.uniform(-3, 3))
        b = ctx.building(float(cpos[0]), float(cpos[1]), w, ln, h, float(ang))
        if ctx.obj(b, force=True):
            ctx.roof_clutter(b, int(rng.integers(0, 6)))
    # Buildings on the other side too, sometimes.
    if rng.uniform() < 0.6:
        oc = f - n * side * rng.uniform(1.0, 1.5) * ctx.fr * 1.4
        for k in range(-3, 4):
            w, ln, h = rng.uniform(12, 26), rng.uniform(10, 18), rng.uniform(6, 24)
            cpos = oc - n * side * (ln / 2) + d * (k * 22 + rng.uniform(-3, 3))
            b = ctx.building(float(cpos[0]), float(cpos[1]), w, ln, h, float(ang), gable=rng.uniform() < 0.3)
            if ctx.obj(b, force=True) and b.kind == "box":
                ctx.roof_clutter(b, int(rng.integers(0, 4)))
    # Fountain.
    if rng.uniform() < 0.55:
        x, y = ctx.near_focus(1.3)
        r = rng.uniform(2.5, 6.0)
        if ctx.free(x, y, r + 1.0):
            ctx.region(ellipse(x, y, r + 0.6, r + 0.6, n=40), "paved_area", tone(rng, CONCRETE[0], 0.05), dz=0.45)
            pool = ellipse(x, y, r, r, n=40)
            ctx.region(pool, "water", tone(rng, (70, 120, 140), 0.1), dz=-0.1)
            ctx.occupy(x, y, r + 0.6)
            ctx.obj(Obj("dome", C["obstacle"], ellipse(x, y, 0.6, 0.6), 1.6, tone(rng, (170, 168, 160)), 0, 0, {"rx": 0.6, "ry": 0.6}), force=True)
    # Trees in rows with grates, planters, benches, lamp posts, bollards.
    row_dir = d if rng.uniform() < 0.5 else n
    base = f + (n if row_dir is d else d) * rng.uniform(-1, 1) * ctx.fr
    for k in range(-6, 7):
        p = base + row_dir * k * rng.uniform(7, 9)
        if rng.uniform() < 0.85:
            t = ctx.tree(float(p[0]), float(p[1]), rng.uniform(2.0, 3.5))
            if ctx.free_poly(t.poly):
                ctx.region(rect(p[0], p[1], 1.6, 1.6, ang), "gravel", tone(rng, (90, 84, 74)))
                ctx.obj(t, force=True)
    ctx.scatter(ctx.n(2, 6), lambda x, y: ctx.box(x, y, rng.uniform(1.5, 3), rng.uniform(3, 6), 0.6, ang, "vegetation", BUSH[0]), near=True)
    ctx.scatter(ctx.n(4, 10), lambda x, y: ctx.box(x, y, 0.55, 1.8, 0.45, ang + rng.choice([0, np.pi / 2]), "obstacle", (120, 90, 60), "slats"))
    ctx.scatter(ctx.n(5, 12), lambda x, y: Obj("dome", C["obstacle"], ellipse(x, y, 0.14, 0.14, n=8), float(rng.uniform(5, 8)),
                                                          tone(rng, (70, 72, 76)), 0, 0, {"rx": 0.14, "ry": 0.14}))
    ctx.scatter(ctx.n(0, 12), lambda x, y: Obj("dome", C["obstacle"], ellipse(x, y, 0.1, 0.1, n=8), 0.9, tone(rng, (60, 60, 62)), 0, 0,
                                                          {"rx": 0.1, "ry": 0.1}))
    for _ in range(ctx.n(0, 3)):  # bike racks
        x, y = ctx.near_focus(1.5)
        a = ang + rng.choice([0, np.pi / 2])
        for j in range(int(rng.integers(2, 7))):
            p = np.array([x, y]) + np.array([np.cos(a), np.sin(a)]) * j * 0.75
            ctx.obj(ctx.static_agent("bicycle", float(p[0]), float(p[1]), a + np.pi / 2), pad=0.0)
    if rng.uniform() < 0.4:  # a market stall / kiosk
        x, y = ctx.near_focus(1.4)
        ctx.obj(ctx.box(x, y, rng.uniform(2, 4), rng.uniform(2, 5), 2.6, ang, "obstacle", CLOTHES[rng.integers(len(CLOTHES))], "stripes"))
    ctx.paths_walk(_bbox(ctx), ctx.n(15, 60), dog=0.06, bicycle=0.08)


def _bbox(ctx: Ctx) -> np.ndarray:
    return np.array([[ctx.xmin, ctx.ymin], [ctx.xmax, ctx.ymin], [ctx.xmax, ctx.ymax], [ctx.xmin, ctx.ymax]])


def _curve(rng: np.random.Generator, p0: np.ndarray, p1: np.ndarray, wiggle: float, n: int = 12) -> np.ndarray:
    t = np.linspace(0, 1, n)[:, None]
    d = p1 - p0
    nrm = np.array([-d[1], d[0]]) / (np.linalg.norm(d) + 1e-9)
    k1, k2, a1, a2 = rng.uniform(0.5, 1.5), rng.uniform(1.5, 3), rng.uniform(-1, 1), rng.uniform(-0.5, 0.5)
    off = wiggle * (a1 * np.sin(np.pi * k1 * t) + a2 * np.sin(np.pi * k2 * t))
    return p0 + d * t + nrm * off


def _through_focus(ctx: Ctx, spread: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    rng = ctx.rng
    a = rng.uniform(0, np.pi)
    R = max(ctx.xmax - ctx.xmin, ctx.ymax - ctx.ymin)
    c = np.array(ctx.near_focus(spread))
    d = np.array([np.cos(a), np.sin(a)])
    return c - d * R, c + d * R


def fam_park(ctx: Ctx) -> None:
    rng = ctx.rng
    _base(ctx, "grass", GRASS, "stripes" if rng.uniform() < 0.5 else "plain", width=float(rng.uniform(1.2, 2.5)), angle=float(rng.uniform(0, np.pi)),
          amp=0.06)
    ctx.world.bumps += [Bump("gauss", *ctx.uniform(), float(rng.uniform(-1.5, 2.0)), float(rng.uniform(12, 25))) for _ in range(3)]
    # Pond first (clearings avoid it).
    if rng.uniform() < 0.6:
        x, y = ctx.near_focus(2.0)
        r = rng.uniform(5, 14)
        pond = lobed(rng, x, y, r, 0.3, n=40)
        ctx.region(lobed(rng, x, y, r + 0.8, 0.3, n=40), "dirt", tone(rng, DIRT[2], 0.08))
        ctx.region(pond, "water", tone(rng, [(50, 72, 64), (44, 66, 80), (70, 84, 60)][rng.integers(3)], 0.1))
        ctx.occupy(x, y, r * 1.3)
        if rng.uniform() < 0.6:
            for t in np.linspace(0, 2 * np.pi, int(rng.integers(6, 20)), endpoint=False):
                rr = r * rng.uniform(0.95, 1.25)
                ctx.world.objects.append(ctx.rock(x + rr * np.cos(t), y + rr * np.sin(t)))
    for _ in range(int(rng.integers(1, 4))):  # paths
        p0, p1 = _through_focus(ctx, 1.4)
        pts = _curve(rng, p0, p1, rng.uniform(3, 12), 30)
        kind = rng.choice(["dirt", "gravel", "paved_area"])
        pal = {"dirt": DIRT, "gravel": GRAVEL, "paved_area": ASPHALT + CONCRETE}[kind]
        col = tone(rng, pal[rng.integers(len(pal))], 0.05)
        w = rng.uniform(2.0, 4.0)
        for q in buffer_line(pts, w):
            ctx.region(q, kind, col)
        ctx.paths_walk(np.concatenate(buffer_line(pts[[0, -1]], w)), ctx.n(3, 12), dog=0.2, bicycle=0.2)
    _clearings(ctx, int(rng.integers(1, 4)), 3.0, 9.0)
    # Tree clusters and bushes.
    for _ in range(ctx.n(2, 6)):
        cx, cy = ctx.uniform()
        for _ in range(ctx.n(3, 12)):
            x, y = cx + rng.normal(0, 7), cy + rng.normal(0, 7)
            if ctx.free(x, y, 1.0):
                ctx.obj(ctx.tree(x, y), pad=-0.6)
    ctx.scatter(ctx.n(6, 25), lambda x, y: ctx.tree(x, y), pad=0.5)
    ctx.scatter(ctx.n(5, 25), lambda x, y: ctx.bush(x, y), pad=0.2)
    if rng.uniform() < 0.5:  # flower bed
        x, y = ctx.near_focus(1.5)
        bed = lobed(rng, x, y, rng.uniform(1.5, 4), 0.2)
        if ctx.free_poly(bed, 0.3):
            ctx.world.objects.append(Obj("dome", C["vegetation"], bed, 0.4, tone(rng, (150, 90, 110), 0.2, 0.2), 0, 0,
                                         {"rx": 5, "ry": 5, "clump": 0.15, "clump_scale": 0.2}))
            ctx.occupy(x, y, 4)
    ctx.scatter(ctx.n(2, 8), lambda x, y: ctx.box(x, y, 0.6, 1.8, 0.45, rng.uniform(0, np.pi), "obstacle", (110, 84, 60), "slats"))
    ctx.scatter(ctx.n(1, 5), lambda x, y: Obj("dome", C["obstacle"], ellipse(x, y, 0.3, 0.3, n=10), 0.95, tone(rng, (40, 70, 50)), 0, 0,
                                                          {"rx": 0.3, "ry": 0.3}))
    for _ in range(ctx.n(0, 5)):  # picnic blankets: flat, not landable, not a hazard
        x, y = ctx.uniform()
        bl = rect(x, y, rng.uniform(1.4, 2.2), rng.uniform(1.4, 2.2), rng.uniform(0, np.pi))
        if ctx.clear_of_clearings(bl, 0.2) and ctx.free_poly(bl):
            ctx.region(bl, "unlabeled", tone(rng, CLOTHES[rng.integers(len(CLOTHES))], 0.1), "stripes", width=0.25, amp=0.15)
            ctx.obj(ctx.static_agent("person", x + rng.uniform(-0.5, 0.5), y + rng.uniform(-0.5, 0.5), rng.uniform(0, 6.3)))
    if rng.uniform() < 0.4:  # playground
        x, y = ctx.near_focus(1.6)
        pg = rect(x, y, rng.uniform(8, 14), rng.uniform(8, 14), rng.uniform(0, np.pi))
        if ctx.free_poly(pg, 0.5):
            ctx.region(pg, rng.choice(["gravel", "dirt"]), tone(rng, GRAVEL[1], 0.05))
            ctx.occupy(x, y, 2)
            for _ in range(4):
                xx, yy = x + rng.uniform(-3, 3), y + rng.uniform(-3, 3)
                ctx.obj(ctx.box(xx, yy, rng.uniform(0.8, 2.5), rng.uniform(1.5, 4), rng.uniform(1, 3), rng.uniform(0, np.pi), "obstacle",
                                CLOTHES[rng.integers(len(CLOTHES))]), force=True)
            ctx.fence(rect(x, y, 15, 15, 0)[[0, 1, 2, 3, 0]])
    ctx.paths_walk(_bbox(ctx), ctx.n(4, 20), dog=0.25, bicycle=0.05)
    _lawn_clutter(ctx, (2, 14), (2, 10))


def fam_suburban_houses(ctx: Ctx) -> None:
    rng = ctx.rng
    _base(ctx, "grass", GRASS)
    ang = rng.uniform(0, np.pi)
    d = np.array([np.cos(ang), np.sin(ang)])
    n = np.array([-d[1], d[0]])
    f = np.array([ctx.fx, ctx.fy]) + n * rng.uniform(-0.6, 0.6) * ctx.fr
    R = max(ctx.xmax - ctx.xmin, ctx.ymax - ctx.ymin)
    rw = rng.uniform(6, 8)
    ctx.road(f - d * R, f + d * R, rw, cars=int(rng.integers(0, 3)), sidewalk=float(rng.uniform(1.5, 2.2)))
    # The road is not a hazard but keep lots and houses off it.
    for k in range(-int(R / 20) - 2, int(R / 20) + 3):
        ctx.resv.add(*(f + d * k * 10), rw / 2 + 2.0)
    lot_w = rng.uniform(16, 24)
    lot_d = rng.uniform(22, 32)
    for sgn in (-1, 1):
        for k in range(-int(R / lot_w) - 1, int(R / lot_w) + 2):
            lc = f + d * k * lot_w + n * sgn * (rw / 2 + 2.5 + lot_d / 2)
            lot = rect(lc[0], lc[1], lot_w, lot_d, ang - np.pi / 2)
            if np.linalg.norm(lc - np.array([ctx.fx, ctx.fy])) > R:
                continue
            yard_clear = any(np.linalg.norm(lc - np.array(c[:2])) < lot_d / 2 + c[2] for c in ctx.world.clearings)
            if rng.uniform() < 0.3 and len(ctx.world.clearings) < 3 and not yard_clear:
                # an open lawn lot: a candidate landing spot
                cxy = lc + n * sgn * rng.uniform(-2, 4)
                rr = float(rng.uniform(3.0, min(lot_w, lot_d) / 2 - 2.5))
                if ctx.free(float(cxy[0]), float(cxy[1]), rr):
                    ctx.world.clearings.append((float(cxy[0]), float(cxy[1]), rr))
                    yard_clear = True
            # house
            hw_, hl_ = rng.uniform(8, 12), rng.uniform(9, 13)
            hc = lc - n * sgn * (lot_d / 2 - 3.5 - hl_ / 2) + d * rng.uniform(-1.5, 1.5)
            if yard_clear:
                hc = lc - n * sgn * (lot_d / 2 - 2.0 - hl_ / 2 + 2.0)
            h = ctx.building(float(hc[0]), float(hc[1]), hw_, hl_, float(rng.uniform(5.5, 8.5)), float(ang), gable=rng.uniform() < 0.85,
                             hip=rng.uniform() < 0.35)
            ctx.obj(h, force=True)
            # driveway + parked car
            dwx = hc + d * (hw_ / 2 + 1.8) * rng.choice([-1, 1])
            drive = rect(*(dwx - n * sgn * (lot_d / 4)), 3.0, lot_d / 2 + 2, ang - np.pi / 2)
            ctx.region(drive, "paved_area", tone(rng, CONCRETE[rng.integers(len(CONCRETE))], 0.05))
            if rng.uniform() < 0.6:
                cp = dwx - n * sgn * rng.uniform(3, 7)
                ctx.obj(ctx.car_static(float(cp[0]), float(cp[1]), float(ang + np.pi / 2 * (1 if sgn < 0 else -1))), force=True)
            # lot boundary: fence, hedge or wall on the back and sides
            corners = lot[[1, 2, 3, 0]] if sgn > 0 else lot[[3, 0, 1, 2]]
            kind = rng.choice(["fence", "hedge", "wall", "none"], p=[0.45, 0.25, 0.15, 0.15])
            if kind == "fence":
                ctx.fence(lot[[0, 1, 2, 3]])
            elif kind == "wall":
                ctx.wall(lot[[0, 1, 2, 3]])
            elif kind == "hedge":
                for q in buffer_line(lot[[0, 1, 2, 3]], rng.uniform(0.8, 1.4)):
                    if ctx.clear_of_clearings(q):
                        ctx.world.objects.append(Obj("box", C["vegetation"], q, float(rng.uniform(1.0, 2.0)), tone(rng, BUSH[0], 0.1), 0, 0,
                                                     {"pattern": None}))
            del corners
            backc = lc + n * sgn * (lot_d / 4)
            if rng.uniform() < 0.3:  # pool with deck
                pw, pl = rng.uniform(3, 5), rng.uniform(6, 10)
                deck = rect(*backc, pw + 2.4, pl + 2.4, ang)
                if ctx.clear_of_clearings(deck, 2.0):
                    ctx.region(deck, "paved_area", tone(rng, (200, 190, 170), 0.05), "tiles", tile=0.5, angle=float(ang))
                    ctx.region(rect(*backc, pw, pl, ang), "pool", tone(rng, (60, 170, 200), 0.08, 0.05), "tiles", tile=0.3, var=0.03,
                               grout_dark=0.9, angle=float(ang), dz=-0.05)
            if rng.uniform() < 0.5:  # patio and garden furniture
                pp = hc + n * sgn * (hl_ / 2 + 2.0)
                pat = rect(*pp, rng.uniform(3, 6), 3.0, ang)
                if ctx.clear_of_clearings(pat, 2.0):
                    ctx.region(pat, "paved_area", tone(rng, PAVERS[rng.integers(len(PAVERS))]), "tiles", tile=0.4, angle=float(ang))
                    ctx.obj(ctx.box(*pp, 0.9, 1.6, 0.75, ang, "obstacle", (200, 200, 200)), force=True)
            if rng.uniform() < 0.4:  # shed
                sp = lc + n * sgn * (lot_d / 2 - 2.2) + d * rng.uniform(-lot_w / 3, lot_w / 3)
                ctx.obj(ctx.building(float(sp[0]), float(sp[1]), rng.uniform(2, 3.5), rng.uniform(2, 3.5), 2.4, float(ang),
                                     gable=rng.uniform() < 0.5))
            if rng.uniform() < 0.2:  # trampoline
                tp = lc + n * sgn * (lot_d / 2 - 5) + d * rng.uniform(-4, 4)
                ctx.obj(Obj("dome", C["obstacle"], ellipse(*tp, 1.8, 1.8, n=20), 0.9, tone(rng, (30, 30, 34)), 0, 0.8, {"rx": 2.5, "ry": 2.5}))
            for _ in range(ctx.n(0, 4)):
                tp = lc + n * rng.uniform(-lot_d / 2, lot_d / 2) + d * rng.uniform(-lot_w / 2, lot_w / 2)
                if ctx.free(float(tp[0]), float(tp[1]), 1.0):
                    ctx.obj(ctx.tree(float(tp[0]), float(tp[1]), rng.uniform(1.8, 4.0)), pad=-0.5)
            for _ in range(ctx.n(0, 4)):
                tp = lc + n * rng.uniform(-lot_d / 2, lot_d / 2) + d * rng.uniform(-lot_w / 2, lot_w / 2)
                ctx.obj(ctx.bush(float(tp[0]), float(tp[1])))
            if rng.uniform() < 0.25:
                ctx.paths_walk(rect(*backc, lot_w * 0.6, lot_d * 0.3, ang), 1, dog=1.0)
    if not ctx.world.clearings:
        _clearings(ctx, 1, 2.7, 4.0)
    _lawn_clutter(ctx, (0, 4), (1, 6))
    ctx.paths_walk(buffer_line(np.array([f - d * R, f + d * R]), rw + 4)[0], ctx.n(1, 6), dog=0.3, bicycle=0.2)


def fam_parking_lot(ctx: Ctx) -> None:
    rng = ctx.rng
    _base(ctx, "paved_area", ASPHALT)
    ang = rng.uniform(0, np.pi)
    d = np.array([np.cos(ang), np.sin(ang)])
    n = np.array([-d[1], d[0]])
    f = np.array([ctx.fx, ctx.fy])
    R = max(ctx.xmax - ctx.xmin, ctx.ymax - ctx.ymin) * 0.8
    white = srgb_to_linear((220, 220, 210))
    bay_w, bay_l, aisle = rng.uniform(2.4, 2.7), rng.uniform(4.8, 5.4), rng.uniform(6, 7.5)
    pitch = 2 * bay_l + aisle
    occupancy = rng.uniform(0.35, 0.9)
    # One block of bays is left empty (a candidate landing spot), plus the aisles.
    empty_row = int(rng.integers(-1, 2))
    empty_k0 = int(rng.integers(-4, 1))
    off0 = rng.uniform(0, pitch)
    for r_i in range(-int(R / pitch) - 1, int(R / pitch) + 2):
        rc = f + n * (r_i * pitch + off0)
        if r_i in (-2, 3) and rng.uniform() < 0.6:  # a landscaped island with trees instead of this row pair
            isl = buffer_line(np.array([rc - d * R, rc + d * R]), 2 * bay_l * 0.5)[0]
            ctx.region(isl, "grass", tone(rng, GRASS[rng.integers(len(GRASS))]), dz=0.15)
            for k in range(-int(R / 8), int(R / 8)):
                p = rc + d * (k * 8 + rng.uniform(-1, 1))
                if rng.uniform() < 0.7:
                    ctx.obj(ctx.tree(float(p[0]), float(p[1]), rng.uniform(2.0, 3.5)), force=True)
            ctx.lanes.append((rc + n * (bay_l + aisle / 2) - d * R, rc + n * (bay_l + aisle / 2) + d * R, 1, (2.0, 6.0)))
            continue
        for sgn in (-1, 1):
            for k in range(-int(R / bay_w), int(R / bay_w) + 1):
                bc = rc + n * sgn * bay_l / 2 + d * k * bay_w
                a = bc - n * sgn * bay_l / 2 + d * bay_w / 2
                ctx.region(buffer_line(np.array([a, a + n * sgn * bay_l]), 0.12)[0], "paved_area", white)
                empty = r_i == empty_row and empty_k0 <= k <= empty_k0 + 5
                if not empty and rng.uniform() < occupancy:
                    hd = ang + np.pi / 2 * sgn + (np.pi if rng.uniform() < 0.3 else 0) + rng.normal(0, 0.03)
                    ctx.obj(ctx.car_static(float(bc[0] + rng.normal(0, 0.1)), float(bc[1]), float(hd)), pad=-0.2)
            ctx.region(buffer_line(np.array([rc - d * R, rc + d * R]), 0.12)[0], "paved_area", white)
        ctx.lanes.append((rc + n * (bay_l + aisle / 2) - d * R, rc + n * (bay_l + aisle / 2) + d * R, 1, (1.5, 5.0)))
    _clearings(ctx, int(rng.integers(1, 3)), 2.8, 5.5)
    ctx.scatter(ctx.n(3, 10), lambda x, y: Obj("dome", C["obstacle"], ellipse(x, y, 0.15, 0.15, n=8), float(rng.uniform(6, 9)),
                                                         tone(rng, (80, 80, 84)), 0, 0, {"rx": 0.15, "ry": 0.15}))
    ctx.scatter(ctx.n(0, 6), lambda x, y: ctx.box(x, y, 0.6, 0.9, 1.0, rng.uniform(0, 6.3), "obstacle", (150, 150, 150), "slats"))
    if rng.uniform() < 0.7:  # the shop beside the lot
        bc = f + n * (R * rng.uniform(0.6, 0.9) + 12) * rng.choice([-1, 1])
        b = ctx.building(float(bc[0]), float(bc[1]), rng.uniform(40, 80), rng.uniform(20, 35), rng.uniform(6, 10), float(ang))
        if ctx.obj(b, force=True):
            ctx.roof_clutter(b, int(rng.integers(3, 10)))
    ctx.paths_walk(_bbox(ctx), ctx.n(3, 15), dog=0.05, bicycle=0.05)


def fam_construction_site(ctx: Ctx) -> None:
    rng = ctx.rng
    _base(ctx, "dirt", DIRT, "rows" if rng.uniform() < 0.5 else "plain", period=float(rng.uniform(0.4, 0.8)), angle=float(rng.uniform(0, np.pi)),
          amp=0.06)
    ang = rng.uniform(0, np.pi)
    d = np.array([np.cos(ang), np.sin(ang)])
    n = np.array([-d[1], d[0]])
    R = max(ctx.xmax - ctx.xmin, ctx.ymax - ctx.ymin)
    # Haul road of gravel through the site.
    p0, p1 = _through_focus(ctx, 1.2)
    for q in buffer_line(_curve(rng, p0, p1, 5, 20), rng.uniform(5, 8)):
        ctx.region(q, "gravel", tone(rng, GRAVEL[rng.integers(len(GRAVEL))]))
    # Mounds and pits first, so clearings avoid them.
    for _ in range(int(rng.integers(1, 5))):
        x, y = ctx.uniform()
        r = rng.uniform(4, 10)
        if ctx.free(x, y, r):
            ctx.world.bumps.append(Bump("mound", x, y, float(rng.uniform(1.5, 4.5)), float(r)))
            ctx.region(lobed(rng, x, y, r * 0.95, 0.15), "dirt", tone(rng, DIRT[rng.integers(len(DIRT))], 0.1))
            ctx.occupy(x, y, r)
    for _ in range(int(rng.integers(0, 3))):
        x, y = ctx.uniform()
        r = rng.uniform(3, 7)
        if ctx.free(x, y, r):
            ctx.world.bumps.append(Bump("pit", x, y, float(rng.uniform(1.0, 2.5)), float(r)))
            ctx.occupy(x, y, r)
    for _ in range(ctx.n(0, 4)):  # puddles
        x, y = ctx.uniform()
        pd = lobed(rng, x, y, rng.uniform(0.8, 2.5), 0.4)
        if ctx.free_poly(pd, 0.1):
            ctx.region(pd, "water", tone(rng, (90, 86, 70), 0.1))
            ctx.occupy(x, y, 1.5)
    _clearings(ctx, int(rng.integers(1, 4)), 2.8, 7.0)
    # Building under construction: a slab on columns, partial walls, scaffolding fence.
    bc = np.array(ctx.near_focus(1.8))
    bw, bl = rng.uniform(12, 25), rng.uniform(10, 20)
    if ctx.clear_of_clearings(rect(*bc, bw + 4, bl + 4, ang)):
        lvl = int(rng.integers(0, 3))
        if lvl:
            b = ctx.building(float(bc[0]), float(bc[1]), bw, bl, 3.2 * lvl, float(ang))
            b.color = tone(rng, (170, 168, 160), 0.05)
            ctx.obj(b, force=True)
        else:
            ctx.region(rect(*bc, bw, bl, ang), "paved_area", tone(rng, CONCRETE[0]), "tiles", tile=3.0, grout=0.01, angle=float(ang))
            ctx.occupy(float(bc[0]), float(bc[1]), 2)
        cor = rect(*bc, bw, bl, ang)
        for i in range(4):
            if rng.uniform() < 0.7:
                a, b2 = cor[i], cor[(i + 1) % 4]
                t0, t1 = sorted(rng.uniform(0, 1, 2))
                ctx.wall([a + (b2 - a) * t0, a + (b2 - a) * t1], h=3.2 * lvl + rng.uniform(0.8, 2.5))
        ctx.fence(rect(*bc, bw + 3, bl + 3, ang)[[0, 1, 2, 3]], metal=True)
    # Materials: containers, pipe stacks, pallets, cones, an excavator, portable toilets, tarps.
    ctx.scatter(ctx.n(1, 5), lambda x, y: ctx.box(x, y, 2.44, rng.choice([6.06, 12.2]), 2.6, ang + rng.choice([0, np.pi / 2]), "obstacle",
                                                             [(40, 90, 140), (170, 60, 40), (60, 120, 70), (200, 200, 196)][rng.integers(4)], "corrugated"))
    for _ in range(ctx.n(0, 3)):
        x, y = ctx.uniform()
        a = rng.uniform(0, np.pi)
        r = rng.uniform(0.2, 0.45)
        for j in range(int(rng.integers(2, 6))):
            p = np.array([x, y]) + np.array([np.cos(a), np.sin(a)]) * j * 2.05 * r
            ctx.obj(Obj("cyl", C["obstacle"], rect(p[0], p[1], 2 * r, rng.uniform(4, 6), a - np.pi / 2 + np.pi / 2), 2 * r,
                        tone(rng, [(90, 90, 92), (40, 40, 44), (170, 120, 60)][rng.integers(3)]), a, 0, {"r": r}), pad=-r)
    ctx.scatter(ctx.n(2, 10), lambda x, y: ctx.box(x, y, 1.2, 1.0, rng.uniform(0.15, 1.2), rng.uniform(0, 3.2), "obstacle", (160, 130, 90), "slats"))
    ctx.scatter(ctx.n(0, 12), lambda x, y: Obj("dome", C["obstacle"], ellipse(x, y, 0.2, 0.2, n=10), 0.7, tone(rng, (235, 100, 30)), 0, 0,
                                                          {"rx": 0.22, "ry": 0.22}))
    if rng.uniform() < 0.7:
        x, y = ctx.uniform()
        a = rng.uniform(0, 6.3)
        yel = (220, 170, 30)
        ex = ctx.box(x, y, 2.6, 3.6, 2.9, a, "obstacle", yel)
        if ctx.obj(ex, pad=1.0):
            for sg in (-1, 1):
                tr = rect(x + sg * 1.25 * np.cos(a), y + sg * 1.25 * np.sin(a), 0.7, 4.2, a)
                ctx.world.objects.append(Obj("box", C["obstacle"], tr, 0.9, tone(rng, (40, 40, 40)), a, 0, {}))
            arm = rect(x - 3.5 * np.sin(a), y + 3.5 * np.cos(a), 0.6, 5.0, a)
            ctx.world.objects.append(Obj("box", C["obstacle"], arm, 2.2, tone(rng, yel), a, 0, {}))
    ctx.scatter(ctx.n(0, 4), lambda x, y: ctx.box(x, y, 1.1, 1.1, 2.3, ang, "obstacle", [(40, 110, 60), (40, 80, 160)][rng.integers(2)]))
    for _ in range(ctx.n(0, 3)):
        x, y = ctx.uniform()
        tp = rect(x, y, rng.uniform(2, 5), rng.uniform(2, 5), rng.uniform(0, 3.2))
        if ctx.clear_of_clearings(tp, 0.3):
            ctx.region(tp, "unlabeled", tone(rng, [(40, 80, 160), (220, 220, 210), (60, 110, 60)][rng.integers(3)], 0.1), "rows", period=0.6, amp=0.1)
    # Site perimeter fence.
    fp = rect(ctx.fx, ctx.fy, R * rng.uniform(0.7, 1.1), R * rng.uniform(0.7, 1.1), ang)
    ctx.fence(fp[[0, 1, 2, 3, 0]], metal=True)
    ctx.paths_walk(_bbox(ctx), ctx.n(3, 15), hivis=1.0, dog=0.0)
    _lawn_clutter(ctx, (0, 4), (3, 16))
    # Rubble and spoil: stones and small heaps all over a working site.
    ctx.scatter(ctx.n(4, 20), lambda x, y: ctx.rock(x, y, rng.uniform(0.25, 0.7)))
    ctx.scatter(ctx.n(2, 10), lambda x, y: ctx.box(x, y, rng.uniform(0.8, 2.5), rng.uniform(0.8, 3.0), rng.uniform(0.3, 1.2), rng.uniform(0, np.pi),
                                                   "obstacle", [(150, 150, 150), (120, 90, 60), (200, 190, 170)][rng.integers(3)]))
    del n


def fam_waterfront(ctx: Ctx) -> None:
    rng = ctx.rng
    _base(ctx, "grass", GRASS)
    ang = rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(ang), np.sin(ang)])  # along the shore
    n = np.array([-d[1], d[0]])  # towards the water
    f = np.array([ctx.fx, ctx.fy])
    R = max(ctx.xmax - ctx.xmin, ctx.ymax - ctx.ymin)
    shore = f + n * rng.uniform(0.3, 1.0) * ctx.fr
    ts = np.linspace(-R, R, 40)
    wig = rng.uniform(0, 3) * np.sin(ts / rng.uniform(8, 20) + rng.uniform(0, 6))
    line = shore + ts[:, None] * d + wig[:, None] * n
    water = np.concatenate([line, (line + n * 3 * R)[::-1]])
    wcol = tone(rng, [(34, 70, 90), (44, 78, 80), (30, 56, 76), (60, 84, 80)][rng.integers(4)], 0.1)
    prom_w = rng.uniform(4, 10)
    ctx.world.bumps.append(Bump("bank", float(shore[0]), float(shore[1]), float(rng.uniform(0.8, 2.0)), float(rng.uniform(1.0, 3.0)), float(ang + np.pi / 2)))
    kind = rng.choice(["promenade", "beach", "riprap"])
    if kind == "beach":
        sand = np.concatenate([line - n * rng.uniform(6, 14), (line + n * 2)[::-1]])
        ctx.region(sand, "dirt", tone(rng, (196, 178, 140), 0.05))
    prom = np.concatenate([line - n * (prom_w + 1.5), (line - n * 1.2)[::-1]])
    ctx.region(prom, "paved_area", tone(rng, PAVERS[rng.integers(len(PAVERS))]), "tiles", tile=float(rng.uniform(0.3, 0.8)), angle=float(ang))
    ctx.region(water, "water", wcol, "rows", period=float(rng.uniform(1.5, 4)), amp=0.04, angle=float(ang + rng.uniform(-0.5, 0.5)))
    # Reserve the water, then clearings on the land side.
    for t in np.linspace(-R, R, 30):
        ctx.occupy(*(shore + d * t + n * (R * 0.5 + 1.0)), R * 0.5)
    land = lambda x, y: float(np.dot(np.array([x, y]) - shore, n)) < -3.5  # noqa: E731
    _clearings(ctx, int(rng.integers(1, 3)), 2.8, 6.5, test=land)
    if kind != "beach":
        if kind == "riprap":
            for t in np.linspace(-R, R, int(R * 1.2)):
                p = shore + d * t + n * rng.uniform(-0.8, 0.8)
                ctx.world.objects.append(ctx.rock(float(p[0]), float(p[1]), rng.uniform(0.4, 1.0)))
        rail = line - n * 1.3
        ctx.fence(rail[::2], h=1.1, metal=True)
    # Pier with railings and boats.
    if rng.uniform() < 0.6:
        t = rng.uniform(-0.5, 0.5) * R * 0.5
        p0 = shore + d * t
        L = rng.uniform(12, 30)
        pw = rng.uniform(2.5, 4)
        deck = rect(*(p0 + n * L / 2), pw, L, ang)
        ctx.region(deck, "paved_area", tone(rng, (150, 120, 90), 0.08), "planks", tile=0.2, angle=float(ang), dz=1.0)
        for sg in (-1, 1):
            e = d * sg * (pw / 2)
            ctx.fence([p0 + e, p0 + e + n * L], h=1.0, metal=True)
        for _ in range(ctx.n(0, 4)):
            bp = p0 + n * rng.uniform(3, L) + d * rng.choice([-1, 1]) * (pw / 2 + rng.uniform(1.5, 2.5))
            ctx.world.objects.append(Obj("dome", C["obstacle"], ellipse(*bp, 1.1, 3.2, ang + np.pi / 2, n=20), 1.2,
                                         tone(rng, [(230, 230, 230), (40, 60, 120), (160, 40, 40)][rng.integers(3)]), ang + np.pi / 2, 0.0,
                                         {"rx": 1.1, "ry": 3.2}))
    for _ in range(ctx.n(0, 4)):  # boats further out
        bp = shore + d * rng.uniform(-R / 2, R / 2) + n * rng.uniform(8, 30)
        a = rng.uniform(0, np.pi)
        ctx.world.objects.append(Obj("dome", C["obstacle"], ellipse(*bp, 1.2, 3.5, a, n=20), 1.1, tone(rng, (235, 235, 235)), a, 0.0,
                                     {"rx": 1.2, "ry": 3.5}))
    # Trees, benches, lamp posts on the land side.
    ctx.scatter(ctx.n(5, 20), lambda x, y: ctx.tree(x, y), where=lambda x, y: float(np.dot(np.array([x, y]) - shore, n)) < -prom_w - 3)
    ctx.scatter(ctx.n(2, 8), lambda x, y: ctx.box(x, y, 0.6, 1.8, 0.45, ang, "obstacle", (110, 84, 60), "slats"),
                where=lambda x, y: -prom_w < float(np.dot(np.array([x, y]) - shore, n)) < -2)
    ctx.scatter(ctx.n(2, 8), lambda x, y: Obj("dome", C["obstacle"], ellipse(x, y, 0.14, 0.14, n=8), 5.0, tone(rng, (60, 60, 64)), 0, 0,
                                                         {"rx": 0.14, "ry": 0.14}), where=lambda x, y: -prom_w < float(np.dot(np.array([x, y]) - shore, n)) < -1.5)
    if rng.uniform() < 0.5:  # a building row inland
        for k in range(-3, 4):
            bc = shore - n * (prom_w + rng.uniform(14, 22)) + d * k * 20
            b = ctx.building(float(bc[0]), float(bc[1]), rng.uniform(10, 18), rng.uniform(8, 14), rng.uniform(6, 18), float(ang),
                             gable=rng.uniform() < 0.4)
            ctx.obj(b, force=True)
    walk = np.concatenate([line - n * (prom_w + 1.5), (line - n * 1.5)[::-1]])
    ctx.paths_walk(walk, ctx.n(5, 30), dog=0.15, bicycle=0.15)
    _lawn_clutter(ctx, (1, 8), (1, 6))


def fam_rural_field(ctx: Ctx) -> None:
    rng = ctx.rng
    _base(ctx, "grass", GRASS)
    ctx.world.bumps += [Bump("gauss", *ctx.uniform(20), float(rng.uniform(-3, 3)), float(rng.uniform(25, 45))) for _ in range(3)]
    ang = rng.uniform(0, np.pi)
    d = np.array([np.cos(ang), np.sin(ang)])
    n = np.array([-d[1], d[0]])
    f = np.array([ctx.fx, ctx.fy]) + rng.uniform(-1, 1, 2) * ctx.fr * 0.5
    R = max(ctx.xmax - ctx.xmin, ctx.ymax - ctx.ymin)
    # Fields: a grid of large parcels with different crops.
    fw, fl = rng.uniform(25, 60), rng.uniform(25, 60)
    for i in range(-3, 4):
        for j in range(-3, 4):
            c = f + d * i * fw + n * j * fl
            if np.linalg.norm(c - f) > R * 1.2:
                continue
            kind = rng.choice(["crop", "plough", "meadow", "stubble"], p=[0.35, 0.2, 0.3, 0.15])
            pa = rect(*c, fw - 1.0, fl - 1.0, ang)
            if kind == "crop":  # standing crops (maize, wheat) are vegetation: not a landing surface
                ctx.region(pa, "vegetation", tone(rng, [(96, 128, 56), (120, 136, 60), (140, 140, 70)][rng.integers(3)]), "rows",
                           period=float(rng.uniform(0.5, 0.9)), amp=0.18, angle=float(ang + rng.choice([0, np.pi / 2])))
            elif kind == "plough":
                ctx.region(pa, "dirt", tone(rng, DIRT[rng.integers(len(DIRT))]), "rows", period=float(rng.uniform(0.35, 0.7)), amp=0.16,
                           angle=float(ang + rng.choice([0, np.pi / 2])))
            elif kind == "stubble":
                ctx.region(pa, "grass", tone(rng, (176, 160, 100), 0.06), "rows", period=0.25, amp=0.12, angle=float(ang))
            else:
                ctx.region(pa, "grass", tone(rng, GRASS[rng.integers(len(GRASS))]))
    # Dirt track.
    p0, p1 = _through_focus(ctx, 1.3)
    trk = _curve(rng, p0, p1, 6, 24)
    for q in buffer_line(trk, rng.uniform(3, 4.5)):
        ctx.region(q, "dirt", tone(rng, DIRT[3], 0.05))
    _clearings(ctx, int(rng.integers(1, 4)), 3.0, 9.0)
    # Hedgerows and tree lines along parcel boundaries.
    for j in range(-3, 4):
        if rng.uniform() < 0.4:
            a = f + n * (j * fl + fl / 2)
            pts = np.array([a - d * R, a + d * R])
            for q in buffer_line(pts, rng.uniform(1.2, 2.5)):
                for s0 in np.linspace(0, 1, 12, endpoint=False):
                    seg = q.copy()
                    q0, q1 = q[0] + (q[1] - q[0]) * s0, q[0] + (q[1] - q[0]) * (s0 + 1 / 12)
                    q3, q2 = q[3] + (q[2] - q[3]) * s0, q[3] + (q[2] - q[3]) * (s0 + 1 / 12)
                    seg = np.array([q0, q1, q2, q3])
                    if ctx.clear_of_clearings(seg):
                        ctx.world.objects.append(Obj("box", C["vegetation"], seg, float(rng.uniform(1.5, 3.0)), tone(rng, BUSH[1], 0.1), 0, 0, {}))
        elif rng.uniform() < 0.3:
            a = f + n * (j * fl + fl / 2)
            for t in np.arange(-R, R, rng.uniform(5, 9)):
                p = a + d * t
                if ctx.free(float(p[0]), float(p[1]), 0.8):
                    ctx.obj(ctx.tree(float(p[0]), float(p[1])), pad=-1.0)
        elif rng.uniform() < 0.4:
            a = f + n * (j * fl + fl / 2)
            ctx.fence([a - d * R, a + d * R], h=1.2, metal=False)
    # Farmstead.
    if rng.uniform() < 0.6:
        c = f + d * rng.uniform(-1, 1) * R * 0.5 + n * rng.uniform(-1, 1) * R * 0.5
        yard = rect(*c, 40, 30, ang)
        if ctx.clear_of_clearings(yard):
            ctx.region(yard, "gravel", tone(rng, GRAVEL[0]))
            ctx.obj(ctx.building(float(c[0]), float(c[1]), 14, 26, 7.5, float(ang), gable=True), force=True)
            hc = c + d * 15
            ctx.obj(ctx.building(float(hc[0]), float(hc[1]), 9, 11, 7, float(ang), gable=True), force=True)
            if rng.uniform() < 0.7:
                tc = c - d * 12 + n * 8
                ctx.obj(ctx.box(*tc, 2.4, 4.2, 2.8, ang, "obstacle", (40, 120, 50)), force=True)
    # Hay bales, a pond, a few animals/people.
    for _ in range(ctx.n(0, 3)):
        x, y = ctx.uniform()
        a = rng.uniform(0, np.pi)
        for j in range(int(rng.integers(3, 12))):
            p = np.array([x, y]) + np.array([np.cos(a), np.sin(a)]) * j * rng.uniform(3, 8) + rng.normal(0, 1, 2)
            ctx.obj(Obj("cyl", C["obstacle"], rect(p[0], p[1], 1.5, 1.2, a), 1.5, tone(rng, (190, 170, 110)), a, 0, {"r": 0.75}))
    if rng.uniform() < 0.4:
        x, y = ctx.uniform()
        r = rng.uniform(4, 10)
        pond = lobed(rng, x, y, r, 0.3)
        if ctx.clear_of_clearings(pond, 0.5):
            ctx.region(pond, "water", tone(rng, (60, 80, 64), 0.1))
            ctx.occupy(x, y, r)
            for _ in range(ctx.n(0, 6)):
                t = rng.uniform(0, 6.3)
                ctx.world.objects.append(ctx.rock(x + r * np.cos(t), y + r * np.sin(t)))
    ctx.scatter(ctx.n(0, 12), lambda x, y: ctx.tree(x, y, rng.uniform(2.5, 5.5)), pad=1.0)
    ctx.scatter(ctx.n(0, 8), lambda x, y: ctx.rock(x, y))
    ctx.paths_walk(_bbox(ctx), ctx.n(0, 5), dog=0.4)
    _lawn_clutter(ctx, (0, 3), (0, 6))


def fam_sports_ground(ctx: Ctx) -> None:
    rng = ctx.rng
    _base(ctx, "grass", GRASS)
    ang = rng.uniform(0, np.pi)
    d = np.array([np.cos(ang), np.sin(ang)])
    n = np.array([-d[1], d[0]])
    f = np.array([ctx.fx, ctx.fy]) + rng.uniform(-1, 1, 2) * ctx.fr * 0.4
    white = srgb_to_linear((230, 230, 225))
    PL, PW = rng.uniform(60, 100), rng.uniform(40, 64)
    skate = rng.uniform() < 0.45
    if skate:  # skate park beside the pitch
        sc = f + n * (PW / 2 + rng.uniform(12, 18))
        sk = rect(*sc, 26, 20, ang)
        ctx.region(sk, "paved_area", tone(rng, CONCRETE[rng.integers(len(CONCRETE))]), "tiles", tile=3.0, grout=0.01, angle=float(ang))
        for _ in range(ctx.n(1, 3)):
            bp = sc + d * rng.uniform(-7, 7) + n * rng.uniform(-4, 4)
            ctx.world.bumps.append(Bump("bowl", float(bp[0]), float(bp[1]), float(rng.uniform(1.2, 2.2)), float(rng.uniform(3, 5))))
        rp = sc + d * 11
        ctx.world.bumps.append(Bump("ramp", float(rp[0]), float(rp[1]), float(rng.uniform(1.0, 2.0)), float(rng.uniform(2, 3)), float(ang)))
        ctx.occupy(float(sc[0]), float(sc[1]), 5)
        ctx.fence(rect(*sc, 28, 22, ang)[[0, 1, 2, 3, 0]], metal=True)
        ctx.paths_walk(sk, ctx.n(3, 10), bicycle=0.3)
    # Running track round the pitch.
    if rng.uniform() < 0.5:
        trk = rect(*f, PW + 14, PL + 14, ang + np.pi / 2)
        ctx.region(trk, "paved_area", tone(rng, [(170, 80, 60), (60, 110, 160), (150, 70, 60)][rng.integers(3)], 0.05))
        for k in range(1, 7):
            o = rect(*f, PW + 14 - k * 2.2, PL + 14 - k * 2.2, ang + np.pi / 2)
            ctx.region(o, "paved_area", white)
            ctx.region(rect(*f, PW + 14 - k * 2.2 - 0.1, PL + 14 - k * 2.2 - 0.1, ang + np.pi / 2), "paved_area",
                       tone(rng, (170, 80, 60), 0.02))
    pitch = rect(*f, PW, PL, ang + np.pi / 2)
    ctx.region(pitch, "grass", tone(rng, [(70, 120, 50), (80, 128, 56)][rng.integers(2)], 0.05), "stripes", width=float(PL / 16), angle=float(ang), amp=0.08)
    # Line markings (painted lines stay grass).
    lw = 0.12
    pc = pitch[[0, 1, 2, 3, 0]]
    for a, b in zip(pc[:-1], pc[1:], strict=True):
        ctx.region(buffer_line(np.array([a, b]), lw)[0], "grass", white)
    ctx.region(buffer_line(np.array([f - n * PW / 2, f + n * PW / 2]), lw)[0], "grass", white)
    circ = ellipse(*f, 9.15, 9.15, n=48)
    ctx.region(circ, "grass", white)
    ctx.region(ellipse(*f, 9.15 - lw, 9.15 - lw, n=48), "grass", tone(rng, (74, 124, 54), 0.03), "stripes", width=float(PL / 16), angle=float(ang), amp=0.08)
    for sg in (-1, 1):
        gc = f + d * sg * PL / 2
        box = rect(*(gc - d * sg * 8.25), 40.3, 16.5, ang + np.pi / 2)
        for a, b in zip(box[[0, 1, 2, 3]][:-1], box[[1, 2, 3, 0]][:-1], strict=True):
            ctx.region(buffer_line(np.array([a, b]), lw)[0], "grass", white)
        gp = [gc + n * 3.66, gc + n * 3.66 + d * sg * 1.5, gc - n * 3.66 + d * sg * 1.5, gc - n * 3.66]
        ctx.line(gp, "obstacle", 2.44, 0.12, (235, 235, 235))
    _clearings(ctx, int(rng.integers(1, 4)), 3.0, 9.0, test=lambda x, y: abs(np.dot(np.array([x, y]) - f, d)) < PL / 2 - 2)
    # Spectator stand and fences, players.
    if rng.uniform() < 0.6:
        sc = f - n * (PW / 2 + rng.uniform(9, 14))
        st = ctx.box(*sc, PL * 0.6, 6, rng.uniform(3, 6), ang + np.pi / 2, "roof", (180, 182, 185), "corrugated")
        ctx.obj(st, force=True)
    ctx.fence(rect(*f, PW + 24, PL + 24, ang + np.pi / 2)[[0, 1, 2, 3, 0]], metal=True, h=2.5)
    ctx.scatter(ctx.n(2, 8), lambda x, y: Obj("dome", C["obstacle"], ellipse(x, y, 0.15, 0.15, n=8), float(rng.uniform(10, 16)),
                                                         tone(rng, (90, 90, 95)), 0, 0, {"rx": 0.15, "ry": 0.15}),
                where=lambda x, y: abs(np.dot(np.array([x, y]) - f, n)) > PW / 2 + 3)
    ctx.scatter(ctx.n(2, 12), lambda x, y: ctx.tree(x, y), where=lambda x, y: abs(np.dot(np.array([x, y]) - f, n)) > PW / 2 + 8)
    if rng.uniform() < 0.4:  # basketball court
        bc = f - n * (PW / 2 + 16) + d * rng.uniform(-20, 20)
        ct = rect(*bc, 15, 28, ang + np.pi / 2)
        if ctx.clear_of_clearings(ct, 1.0):
            ctx.region(ct, "paved_area", tone(rng, [(60, 110, 150), (150, 70, 60), (90, 120, 90)][rng.integers(3)]))
            for sg in (-1, 1):
                hp = bc + d * sg * 13.5
                ctx.obj(Obj("dome", C["obstacle"], ellipse(*hp, 0.15, 0.15, n=8), 3.05, tone(rng, (200, 200, 200)), 0, 0, {"rx": 0.15, "ry": 0.15}), force=True)
    ctx.paths_walk(pitch, ctx.n(10, 40), bicycle=0.0, dog=0.02, running=1.0)
    # Training gear on the pitch: cone lines, mannequins, ball bags, a mini goal or two.
    for _ in range(ctx.n(1, 5)):
        x, y = ctx.uniform()
        a = rng.uniform(0, np.pi)
        for j in range(int(rng.integers(4, 10))):
            p = np.array([x, y]) + np.array([np.cos(a), np.sin(a)]) * j * rng.uniform(1.5, 3.0)
            ctx.obj(Obj("dome", C["obstacle"], ellipse(*p, 0.12, 0.12, n=8), 0.3, tone(rng, [(240, 120, 20), (240, 230, 40), (40, 90, 200)][j % 3]),
                        0, 0, {"rx": 0.12, "ry": 0.12}), pad=0.05)
    ctx.scatter(ctx.n(0, 6), lambda x, y: ctx.box(x, y, 1.8, 0.8, 1.0, rng.uniform(0, np.pi), "obstacle", (230, 230, 230)))
    ctx.paths_walk(_bbox(ctx), ctx.n(2, 12), bicycle=0.15, dog=0.1)
    _lawn_clutter(ctx, (2, 12), (2, 10))
    for _ in range(ctx.n(0, 8)):
        x, y = ctx.uniform()
        if abs(np.dot(np.array([x, y]) - f, n)) > PW / 2 + 2:
            ctx.obj(ctx.static_agent("bicycle", x, y, rng.uniform(0, 6.3)))


def fam_crowded_event(ctx: Ctx) -> None:
    rng = ctx.rng
    if rng.uniform() < 0.6:
        _base(ctx, "grass", GRASS)
    else:
        _base(ctx, "paved_area", PAVERS + ASPHALT, "tiles", tile=float(rng.uniform(0.5, 1.0)), angle=float(rng.uniform(0, np.pi)))
    ang = rng.uniform(0, np.pi)
    d = np.array([np.cos(ang), np.sin(ang)])
    n = np.array([-d[1], d[0]])
    f = np.array([ctx.fx, ctx.fy])
    # Cordoned-off open areas (the clearings) inside the crowd.
    _clearings(ctx, int(rng.integers(1, 3)), 3.0, 6.0)
    for cx, cy, cr in list(ctx.world.clearings):
        if rng.uniform() < 0.6:  # crowd barriers round a clearing, outside its 2 m margin
            ring = ellipse(cx, cy, cr + 2.6, cr + 2.6, n=16)
            pts = np.concatenate([ring, ring[:1]])
            o = Obj("line", C["fence"], pts, 1.1, tone(rng, (180, 182, 185)), 0.0, 0.0, {"width": 0.1, "posts": 2.0, "shadow": 0.5})
            ctx.world.objects.append(o)
            ctx.occupy(cx, cy, cr + 2.8)
    # Stage and marquees.
    sc = f + n * rng.uniform(1.0, 1.6) * ctx.fr
    ctx.obj(ctx.box(*sc, rng.uniform(10, 16), rng.uniform(6, 10), 1.4, ang, "obstacle", (40, 40, 44)), force=True)
    if rng.uniform() < 0.7:
        ctx.obj(ctx.box(*(sc + n * 3), rng.uniform(10, 16), 2.0, rng.uniform(6, 8), ang, "obstacle", (60, 60, 64)), force=True)
    for _ in range(ctx.n(3, 12)):
        x, y = ctx.uniform()
        w, ln = rng.uniform(3, 8), rng.uniform(3, 10)
        a = ang + rng.choice([0, np.pi / 2])
        if rng.uniform() < 0.5:
            t = Obj("gable", C["obstacle"], rect(x, y, w, ln, a), rng.uniform(2.8, 4.0), tone(rng, (235, 235, 232), 0.03), a, 0,
                    {"hw": w / 2, "hl": ln / 2, "eave": 2.3, "hip": rng.uniform() < 0.5})
        else:
            t = ctx.box(x, y, w, ln, rng.uniform(2.5, 3.5), a, "obstacle", CLOTHES[rng.integers(len(CLOTHES))], "stripes")
        ctx.obj(t, pad=0.5)
    for _ in range(ctx.n(0, 3)):  # food trucks
        x, y = ctx.uniform()
        a = rng.uniform(0, 6.3)
        ctx.obj(ctx.static_agent("car", x, y, a, hw=1.15, hl=3.2, h=2.9), pad=0.5)
    ctx.scatter(ctx.n(2, 8), lambda x, y: ctx.box(x, y, 1.2, 1.2, 2.3, ang, "obstacle", (40, 90, 160)))
    # Barrier lines.
    for _ in range(ctx.n(1, 4)):
        p0 = np.array(ctx.uniform())
        a = rng.uniform(0, np.pi)
        ctx.fence([p0, p0 + np.array([np.cos(a), np.sin(a)]) * rng.uniform(8, 25)], h=1.1, metal=True)
    # The crowd: dense round the stage, looser elsewhere; people mostly still or slow.
    crowd = ellipse(*(sc - n * rng.uniform(8, 14)), rng.uniform(10, 20), rng.uniform(8, 14), ang, n=16)
    ctx.paths_walk(crowd, ctx.n(80, 220), dog=0.01, slow=1.0)
    ctx.paths_walk(_bbox(ctx), ctx.n(30, 90), dog=0.02, bicycle=0.02)


_FAMILY_FN: dict[str, Callable[[Ctx], None]] = {
    "urban_plaza": fam_urban_plaza,
    "park": fam_park,
    "suburban_houses": fam_suburban_houses,
    "parking_lot": fam_parking_lot,
    "construction_site": fam_construction_site,
    "waterfront": fam_waterfront,
    "rural_field": fam_rural_field,
    "sports_ground": fam_sports_ground,
    "crowded_event": fam_crowded_event,
}


def build_world(family: str, rng: np.random.Generator, bounds: tuple[float, float, float, float], focus: tuple[float, float, float]) -> tuple[World, Ctx]:
    """Lay out one static world of `family` inside bounds (xmin, xmax, ymin, ymax) around focus (x, y, radius), metres."""
    if family not in _FAMILY_FN:
        raise ValueError(f"unknown family {family!r}; known: {', '.join(FAMILIES)}")
    w = World(family)
    ctx = Ctx(rng, *bounds, *focus, w)
    area = (bounds[1] - bounds[0]) * (bounds[3] - bounds[2])
    # Busy-ness varies per scene; counts also grow (sub-linearly) with the area the camera sees.
    ctx.clutter = float(rng.uniform(0.7, 2.0) * np.clip(np.sqrt(area / 2000.0), 0.6, 2.5))
    _FAMILY_FN[family](ctx)
    # The rescue target: a casualty lying on open ground near the focus, never inside a clearing.
    for _ in range(200):
        x, y = ctx.near_focus(1.3)
        if ctx.free(x, y, 1.2):
            w.rescue = make_agent(rng, "casualty", x, y, float(rng.uniform(0, 2 * np.pi)), 0.0)
            w.rescue.color = tone(rng, [(240, 120, 20), (230, 40, 40), (240, 220, 40)][rng.integers(3)], 0.05)
            ctx.occupy(x, y, 1.2)
            break
    return w, ctx


def _inside(poly: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Vectorised even-odd point-in-polygon."""
    inside = np.zeros(x.shape, bool)
    px, py = poly[:, 0], poly[:, 1]
    j = len(poly) - 1
    for i in range(len(poly)):
        cond = ((py[i] > y) != (py[j] > y)) & (x < (px[j] - px[i]) * (y - py[i]) / (py[j] - py[i] + 1e-12) + px[i])
        inside ^= cond
        j = i
    return inside


def spawn_agents(ctx: Ctx, rng: np.random.Generator, duration: float) -> None:
    """Create the moving agents (run-dependent) from the family's walk areas and lanes.

    Agents keep out of the *first* clearing for the whole sequence so every scenario keeps at least one
    safe zone; the other clearings may be crossed (their quality then varies between runs).
    """
    w = ctx.world
    keep = np.array(w.clearings[:1], np.float64).reshape(-1, 3)
    hard = np.array([c for c in ctx.occ.all if c[2] > 1.0], np.float64).reshape(-1, 3)
    times = np.linspace(0, duration, 4)

    def ok_keep(a: Agent, rad: float) -> bool:
        pts = np.array([[a.at(float(t))[:2] for t in times]])
        return not blocked(pts, keep, rad)[0]

    def tracks(x, y, hd, v, turn) -> np.ndarray:
        """(N, len(times), 2) positions of N candidate agents (vectorised `Agent.at`)."""
        straight = np.abs(turn) < 1e-6
        ts = np.where(straight, 1.0, turn)
        out = []
        for t in times:
            h = hd + turn * t
            r = v / ts
            px = np.where(straight, x + v * t * np.cos(hd), x + r * (np.sin(h) - np.sin(hd)))
            py = np.where(straight, y + v * t * np.sin(hd), y - r * (np.cos(h) - np.cos(hd)))
            out.append(np.stack([px, py], axis=-1))
        return np.stack(out, axis=1)

    def blocked(pts: np.ndarray, discs: np.ndarray, rad: np.ndarray | float) -> np.ndarray:
        if not len(discs) or not len(pts):
            return np.zeros(len(pts), bool)
        d2 = ((pts[:, :, None, :] - discs[None, None, :, :2]) ** 2).sum(-1)  # (N, T, D)
        lim = (discs[None, None, :, 2] + np.asarray(rad, np.float64).reshape(-1, 1, 1)) ** 2
        return (d2 < lim).any(axis=(1, 2))

    for poly, count, mix in ctx.walk:
        if count <= 0:
            continue
        lo, hi = poly.min(0), poly.max(0)
        n_try = count * 3
        xs = rng.uniform(lo[0], hi[0], n_try)
        ys = rng.uniform(lo[1], hi[1], n_try)
        u = rng.uniform(size=n_try)
        p_dog, p_bike = mix.get("dog", 0.05), mix.get("bicycle", 0.05)
        kind = np.where(u < p_dog, 1, np.where(u < p_dog + p_bike, 2, 0))  # 0 person, 1 dog, 2 bicycle
        moving = rng.uniform(size=n_try)
        if mix.get("slow"):
            v_person = np.where(moving < 0.5, 0.0, rng.uniform(0.2, 0.8, n_try))
        elif mix.get("running"):
            v_person = rng.uniform(1.5, 5.0, n_try)
        else:
            v_person = np.where(moving < 0.3, 0.0, rng.uniform(0.8, 1.7, n_try))
        v_dog = np.where(moving < 0.5, 0.0, rng.uniform(0.8, 3.0, n_try))
        v = np.select([kind == 0, kind == 1], [v_person, v_dog], rng.uniform(2.5, 6.0, n_try))
        hd = rng.uniform(0, 2 * np.pi, n_try)
        turn = rng.normal(0, 0.15, n_try)
        rad = np.array([0.4, 0.6, 1.0])[kind]
        pts = tracks(xs, ys, hd, v, turn)
        good = _inside(poly, xs, ys) & ~blocked(pts, keep, rad) & ~blocked(pts, hard, 0.3)
        names = ("person", "dog", "bicycle")
        sel = np.nonzero(good)[0][:count]
        ppl = sel[kind[sel] == 0]
        made = dict(zip(ppl.tolist(), make_people(rng, xs[ppl], ys[ppl], hd[ppl], v[ppl], bool(mix.get("hivis"))), strict=True))
        for i in sel.tolist():
            a = made.get(i) or make_agent(rng, names[kind[i]], float(xs[i]), float(ys[i]), float(hd[i]), float(v[i]))
            a.turn = float(turn[i])
            w.agents.append(a)
    for p0, p1, count, (vmin, vmax) in ctx.lanes:
        dvec = p1 - p0
        hd = float(np.arctan2(dvec[1], dvec[0]))
        for _ in range(count):
            if rng.uniform() < 0.35:
                continue
            t = rng.uniform(0.2, 0.8)
            pos = p0 + dvec * t
            a = make_agent(rng, "car", float(pos[0]), float(pos[1]), hd, float(rng.uniform(vmin, vmax)))
            if ok_keep(a, 2.5):
                w.agents.append(a)
