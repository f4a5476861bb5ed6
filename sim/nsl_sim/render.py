"""Lighting on the map, ray casting into the camera, and the camera's image formation.

The renderer casts every camera ray into the map's height layer (a height-field ray march plus a
bisection), so tall objects lean and occlude and building walls are seen from the side, exactly as
the labels say. Appearance and ground truth are sampled at the same hit point, so they agree.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
from nsl_schemas.taxonomy import CLASS_ID, NUM_CLASSES

from .camera import Intrinsics, Pose, pixel_rays
from .raster import Maps, srgb_to_linear, value_noise
from .world import InstanceTable, Obj

__all__ = ["Light", "Hit", "texture_pass", "shadow_map", "direct_light", "occlusion", "cast", "shade_hits", "expose"]

C = CLASS_ID


@dataclass(frozen=True)
class Light:
    """Sun and sky. azimuth: rad clockwise from north; elevation: rad above the horizon."""

    azimuth: float
    elevation: float
    sun_rgb: tuple[float, float, float]
    sky_rgb: tuple[float, float, float]
    ambient: float  # sky light relative to direct sun on a flat surface

    def vec(self) -> np.ndarray:
        """(3,) unit vector towards the sun in world ENU."""
        ce = np.cos(self.elevation)
        return np.array([ce * np.sin(self.azimuth), ce * np.cos(self.azimuth), np.sin(self.elevation)])


# Texture strength per class: (coarse, mid, fine, per-cell) multiplicative noise amplitudes.
_TEX = np.zeros((NUM_CLASSES, 4), np.float32)
for _name, _amp in {
    "unlabeled": (0.05, 0.05, 0.05, 0.03), "paved_area": (0.08, 0.05, 0.05, 0.06), "dirt": (0.15, 0.12, 0.10, 0.10),
    "grass": (0.14, 0.12, 0.14, 0.10), "gravel": (0.06, 0.06, 0.12, 0.22), "water": (0.08, 0.05, 0.03, 0.02),
    "rocks": (0.10, 0.12, 0.12, 0.12), "pool": (0.03, 0.04, 0.04, 0.01), "vegetation": (0.12, 0.14, 0.14, 0.10),
    "roof": (0.04, 0.05, 0.05, 0.05), "wall": (0.04, 0.04, 0.04, 0.04), "window": (0.03, 0.03, 0.03, 0.03),
    "door": (0.03, 0.03, 0.03, 0.03), "fence": (0.05, 0.05, 0.05, 0.10), "person": (0.0, 0.02, 0.03, 0.04),
    "dog": (0.0, 0.03, 0.05, 0.06), "car": (0.0, 0.01, 0.02, 0.02), "bicycle": (0.0, 0.0, 0.0, 0.03),
    "tree": (0.10, 0.12, 0.14, 0.10), "obstacle": (0.03, 0.04, 0.05, 0.05),
}.items():
    _TEX[CLASS_ID[_name]] = _amp


_TEX_LUT = [np.ascontiguousarray(np.concatenate([_TEX[:, j], np.zeros(256 - NUM_CLASSES, np.float32)])[None, :]) for j in range(4)]


def _white(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) float32 per-cell white noise: a random window of a fixed, cached 1024x1024 tile (cheaper than drawing afresh)."""
    global _WHITE
    if _WHITE is None:
        _WHITE = np.random.Generator(np.random.PCG64(20260101)).standard_normal((1024, 1024), dtype=np.float32)
    h, w = shape
    src = _WHITE if (h <= 768 and w <= 768) else np.tile(_WHITE, (h // 1024 + 2, w // 1024 + 2))
    oy = int(rng.integers(0, src.shape[0] - h + 1))
    ox = int(rng.integers(0, src.shape[1] - w + 1))
    out = src[oy : oy + h, ox : ox + w]
    return out if rng.uniform() < 0.5 else out[::-1]


_WHITE: np.ndarray | None = None


def texture_pass(maps: Maps, rng: np.random.Generator, dry: float = 0.0) -> None:
    """Multiply the albedo by per-class noise anchored in the world (coarse 6 m, mid 1.2 m, fine 0.25 m, per cell).

    Grass also gets coarse worn / dry patches so lawns are not one flat colour.
    """
    g = maps.grid
    shp = (g.h, g.w)
    n_c = value_noise(rng, shp, 6.0 / g.res)
    n_m = value_noise(rng, shp, 1.2 / g.res)
    n_f = value_noise(rng, shp, 0.25 / g.res)
    n_p = _white(rng, shp)
    cls = maps.cls
    mod = cv2.LUT(cls, _TEX_LUT[0]) * n_c
    mod += cv2.LUT(cls, _TEX_LUT[1]) * n_m
    mod += cv2.LUT(cls, _TEX_LUT[2]) * n_f
    mod += cv2.LUT(cls, _TEX_LUT[3]) * n_p
    mod += 1.0
    np.clip(mod, 0.3, 2.0, out=mod)
    # Slight chroma variation everywhere (real materials are never one hue).
    tint = value_noise(rng, (max(2, g.h // 8), max(2, g.w // 8)), 4.0)
    tint = cv2.resize(tint, (g.w, g.h), interpolation=cv2.INTER_LINEAR) * np.float32(0.04)
    maps.alb[..., 0] *= mod * (1.0 + tint)
    maps.alb[..., 1] *= mod
    maps.alb[..., 2] *= mod * (1.0 - tint)
    # Worn / dry patches in lawns: blend towards straw.
    grass = cls == C["grass"]
    if grass.any():
        n_h = value_noise(rng, shp, 5.0 / g.res)
        iy, ix = np.nonzero(grass & (n_h > (1.3 - dry)))
        if iy.size:
            w = np.clip((n_h[iy, ix] - (1.3 - dry)) * 0.25, 0, 0.4)[:, None]
            straw = srgb_to_linear((150, 140, 90)) * (0.85 + 0.15 * n_m[iy, ix])[:, None]
            maps.alb[iy, ix] = maps.alb[iy, ix] * (1 - w) + straw * w
    np.clip(maps.alb, 0.0, 1.0, out=maps.alb)


def shadow_map(maps: Maps, casters: list[tuple[Obj, int]], light: Light) -> np.ndarray:
    """(Hm, Wm) float32 0..1 cast-shadow strength from object footprints swept along the sun direction.

    Each caster's shadow is the convex hull of its footprint lifted to its bottom and top heights and
    projected onto the ground along the sun ray. Casters are painted lowest first into a "shadow height"
    layer; a cell is shaded when its own surface is clearly lower than the tallest caster over it, so a
    car in a building's shadow is dark while a roof (or a person's head) does not shade itself.
    """
    g = maps.grid
    sh_h = np.zeros((g.h, g.w), np.float32)
    sh_s = np.zeros((g.h, g.w), np.float32)
    s = light.vec()
    off = -s[:2] / max(np.tan(light.elevation), 0.15)  # metres of shadow per metre of height
    scale = np.array([16.0 / g.res, -16.0 / g.res])
    origin = np.array([g.x0 + 0.5 * g.res, g.y1 - 0.5 * g.res])
    trunk_w = max(1, int(round(0.3 / g.res)))
    for o, _inst in sorted(casters, key=lambda c: c[0].h):
        strength = float(o.params.get("shadow", 1.0))
        h = float(o.h)
        base = float(o.params.get("base_h", 0.0))  # things standing on a roof cast from the roof up
        if o.kind == "line":
            p = o.poly
            a = np.round((p - origin + off * o.zb) * scale).astype(np.int32)
            b = np.round((p - origin + off * h) * scale).astype(np.int32)
            for i in range(len(p) - 1):
                quad = np.array([a[i], a[i + 1], b[i + 1], b[i]])
                cv2.fillConvexPoly(sh_h, quad, h, cv2.LINE_8, 4)
                cv2.fillConvexPoly(sh_s, quad, strength, cv2.LINE_8, 4)
            cv2.polylines(sh_h, [b.reshape(-1, 1, 2)], False, h, 1, cv2.LINE_8, 4)
            cv2.polylines(sh_s, [b.reshape(-1, 1, 2)], False, strength, 1, cv2.LINE_8, 4)
            continue
        p = o.poly - origin
        pts = np.round(np.concatenate([p + off * max(o.zb - base, 0.0), p + off * (h - base)]) * scale).astype(np.int32)
        hull = cv2.convexHull(pts)
        cv2.fillConvexPoly(sh_h, hull, h, cv2.LINE_8, 4)
        cv2.fillConvexPoly(sh_s, hull, strength, cv2.LINE_8, 4)
        if o.zb > 0.5:  # the trunk under a canopy
            c0 = p.mean(0)
            t = np.round(np.array([c0, c0 + off * o.zb]) * scale).astype(np.int32)
            cv2.line(sh_h, tuple(t[0]), tuple(t[1]), h, trunk_w, cv2.LINE_8, 4)
            cv2.line(sh_s, tuple(t[0]), tuple(t[1]), strength, trunk_w, cv2.LINE_8, 4)
    hrel = maps.hgt - maps.ground
    sh = np.where(hrel < 0.6 * sh_h, sh_s, np.float32(0))
    soft = max(0.5, 0.07 / g.res)
    return cv2.GaussianBlur(sh, (0, 0), soft)


def direct_light(maps: Maps, shadow: np.ndarray, light: Light) -> np.ndarray:
    """(Hm, Wm) float32 direct-sun factor of the top surfaces: cos(incidence) x (1 - cast shadow)."""
    g = maps.grid
    gx = cv2.Sobel(maps.hgt, cv2.CV_32F, 1, 0, ksize=3) * np.float32(1.0 / (8 * g.res))
    gy = cv2.Sobel(maps.hgt, cv2.CV_32F, 0, 1, ksize=3) * np.float32(-1.0 / (8 * g.res))  # rows run south
    lim = np.float32(2.5)  # cap at ~68 deg so object rims do not turn black
    np.clip(gx, -lim, lim, out=gx)
    np.clip(gy, -lim, lim, out=gy)
    s = light.vec().astype(np.float32)
    cosi = (s[2] - gx * s[0] - gy * s[1]) / np.sqrt(gx * gx + gy * gy + 1.0)
    np.clip(cosi, 0, None, out=cosi)
    return cosi * (1.0 - shadow)


def occlusion(maps: Maps) -> np.ndarray:
    """(Hm, Wm) float32 sky visibility 0.55..1: cells lower than their surroundings (next to walls, cars,
    under canopies) see less sky. Blurred at reduced resolution because the kernel is metres wide."""
    g = maps.grid
    sigma_px = 1.5 / g.res
    f = max(1, int(sigma_px / 3))
    small = cv2.resize(maps.hgt, (max(2, g.w // f), max(2, g.h // f)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma_px / f)
    blur = cv2.resize(small, (g.w, g.h), interpolation=cv2.INTER_LINEAR)
    return 1.0 - np.clip((blur - maps.hgt) * 0.25, 0, 0.45)


@dataclass
class Hit:
    """Where each camera pixel's ray meets the world (all (H, W)).

    col, row: float32 map coordinates (cv2.remap convention, cell centres at integers)
    z: float32 hit height above the datum (m); rng: float32 range from the camera (m)
    side: bool, the ray entered an object through its side (walls seen obliquely)
    """

    col: np.ndarray
    row: np.ndarray
    z: np.ndarray
    rng: np.ndarray
    side: np.ndarray
    dz: np.ndarray  # ray direction z component (negative down)
    gcol: np.ndarray  # where the ray meets the bare terrain (map coordinates), for rays passing under canopies
    grow: np.ndarray
    gz: np.ndarray


def _sample(img: np.ndarray, col: np.ndarray, row: np.ndarray, interp: int) -> np.ndarray:
    return cv2.remap(img, col, row, interp, borderMode=cv2.BORDER_REPLICATE)


def _sample_points(img: np.ndarray, col: np.ndarray, row: np.ndarray, interp: int) -> np.ndarray:
    """`_sample` at N scattered points (1-D col / row): (N,) or (N, channels).

    cv2.remap needs both sides of its output below 32767 px, so the points are laid out in rows of
    1024 rather than as one (1, N) row (which failed for scenes with many pixels under canopies).
    """
    n = col.shape[0]
    width = 1024
    rows_n = max(1, -(-n // width))
    pad = rows_n * width - n
    c = np.pad(col.astype(np.float32), (0, pad), mode="edge" if n else "constant").reshape(rows_n, width)
    r = np.pad(row.astype(np.float32), (0, pad), mode="edge" if n else "constant").reshape(rows_n, width)
    out = _sample(img, c, r, interp)
    return out.reshape((rows_n * width,) + out.shape[2:])[:n]


def _pool_max(img: np.ndarray, f: int) -> np.ndarray:
    """Max over f x f tiles (a rectangular dilation, then every f-th cell): shape (ceil(h/f), ceil(w/f))."""
    big = cv2.dilate(img, np.ones((f, f), np.uint8), anchor=(0, 0), borderType=cv2.BORDER_REPLICATE)
    return big[::f, ::f]


def _march_start(maps: Maps, gcol: np.ndarray, grow: np.ndarray, tan_max: float) -> np.ndarray:
    """(H, W) float32: height above the terrain point from which each ray must be marched (0 = never meets an object).

    Objects are split into height bands; each band's tiles are dilated by how far a ray can travel sideways
    while descending through that band's height, so a ray far from tall things only marches the low levels
    and a ray far from everything (over smooth terrain) not at all.
    """
    g = maps.grid
    f = 8
    obj = maps.hgt - maps.ground
    omax = _pool_max(obj, f)
    grange = _pool_max(maps.ground, f) + _pool_max(-maps.ground, f)
    start_t = np.zeros(omax.shape, np.float32)
    rough = grange > 0.35  # banks, heaps, pits, bowls: a ray may meet the slope before its terrain point
    if rough.any():
        rise = float(grange.max())
        r = int(np.ceil(rise * tan_max / (f * g.res))) + 1
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        start_t[cv2.dilate(rough.astype(np.uint8), ker).view(bool)] = rise + max(float(omax.max()), 0.0) + 0.5
    edges = (0.02, 2.5, 8.0, np.inf)
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        band = (omax > lo) & (omax <= hi)
        if not band.any():
            continue
        lim = float(omax[band].max())
        r = int(np.ceil(lim * tan_max / (f * g.res))) + 1
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        hit = cv2.dilate(band.astype(np.uint8), ker).view(bool)
        start_t = np.where(hit, np.maximum(start_t, np.float32(lim + 0.05)), start_t)
    tc = np.clip((gcol + 0.5) / f, 0, start_t.shape[1] - 1).astype(np.int32)
    tr = np.clip((grow + 0.5) / f, 0, start_t.shape[0] - 1).astype(np.int32)
    return start_t[tr, tc]


_PACK = 1024  # remap maps are packed into rows of this many rays


def cast(maps: Maps, k: Intrinsics, pose: Pose) -> Hit:
    """Ray-march every pixel's ray through the height layer, then bisect to the first surface it meets.

    Each ray is marched only from the height at which it could first meet an object near its path
    (`_march_start`); rays far from everything take the terrain intersection directly. Heights are
    sampled nearest-cell, so a hit always lies in the cell of the surface it reports (a linear blend
    across a roof edge would put wall hits on ground cells and flicker the labels).
    """
    g = maps.grid
    d = pixel_rays(k, pose)
    dz = np.minimum(d[..., 2], np.float32(-1e-3))
    a = (d[..., 0] / -dz) / np.float32(g.res)  # map columns moved per metre of descent
    b = -(d[..., 1] / -dz) / np.float32(g.res)  # map rows moved per metre of descent
    c0 = np.float32((pose.x - g.x0) / g.res - 0.5)
    r0 = np.float32((g.y1 - pose.y) / g.res - 0.5)
    pz = np.float32(pose.z)
    H, W = dz.shape
    # The bare-terrain intersection of every ray (fixed-point steps on the terrain layer).
    gz = np.full((H, W), np.float32(np.median(maps.ground)), np.float32)
    for _ in range(3):
        gd = pz - gz
        gcol, grow = c0 + gd * a, r0 + gd * b
        gz = _sample(maps.ground, gcol, grow, cv2.INTER_LINEAR)
    tan_max = float(np.sqrt(a * a + b * b).max()) * g.res
    start = _march_start(maps, gcol, grow, tan_max)
    zhi_full = gz.copy()
    iy, ix = np.nonzero(start > 0)
    if iy.size:
        hgt = maps.hgt
        zs = gz[iy, ix] + start[iy, ix]
        order = np.argsort(-zs, kind="stable")
        iy, ix, zs = iy[order], ix[order], zs[order]
        n = iy.size
        npad = -(-n // _PACK) * _PACK
        A = np.empty(npad, np.float32)
        B = np.empty(npad, np.float32)
        A[:n], B[:n] = a[iy, ix], b[iy, ix]
        A[n:], B[n:] = A[n - 1], B[n - 1]
        zs_p = np.concatenate([zs, np.full(npad - n, zs[-1], np.float32)])
        top = float(zs[0]) + 0.05
        bot = float(hgt.min()) - 0.05
        gmax = float(maps.ground.max())
        # Dense levels near the ground where people, cars and fences are; sparse above.
        lo_levels = np.arange(min(top, gmax + 2.2), bot, -float(np.clip(2.0 * g.res, 0.3, 0.6)))
        hi_levels = np.linspace(top, min(top, gmax + 2.2), max(2, int((top - gmax - 2.2) / 1.5) + 2))
        levels = np.unique(np.concatenate([hi_levels, lo_levels, [bot]]))[::-1].astype(np.float32)
        zhi = np.full(npad, levels[-1], np.float32)
        zlo = np.full(npad, levels[0], np.float32)
        done = np.zeros(npad, bool)
        prev = levels[0]
        neg_zs = -zs_p
        for z in levels:
            m = int(np.searchsorted(neg_zs, -z, side="right"))  # rays whose start is at or above z (a prefix)
            m = min(npad, -(-m // _PACK) * _PACK)
            if m:
                desc = pz - z
                s = _sample(hgt, (c0 + desc * A[:m]).reshape(-1, _PACK), (r0 + desc * B[:m]).reshape(-1, _PACK), cv2.INTER_NEAREST).ravel()
                new = (~done[:m]) & (s >= z)
                zhi[:m][new] = z
                zlo[:m][new] = prev
                done[:m] |= new
            # Rays not started yet have nothing above them down to here.
            zlo[m:] = np.where(done[m:], zlo[m:], z)
            prev = z
            if done.all():
                break
        A2, B2 = A.reshape(-1, _PACK), B.reshape(-1, _PACK)
        zhi, zlo = zhi.reshape(-1, _PACK), zlo.reshape(-1, _PACK)
        for _ in range(5):
            zm = (zhi + zlo) * np.float32(0.5)
            desc = pz - zm
            s = _sample(hgt, c0 + desc * A2, r0 + desc * B2, cv2.INTER_NEAREST)
            up = s >= zm
            zhi = np.where(up, zm, zhi)
            zlo = np.where(up, zlo, zm)
        zhi_full[iy, ix] = zhi.ravel()[:n]
    desc = pz - zhi_full
    col = c0 + desc * a
    row = r0 + desc * b
    s_near = _sample(maps.hgt, col, row, cv2.INTER_NEAREST)
    side = (s_near - zhi_full) > 0.4
    rng = desc / -dz
    return Hit(col.astype(np.float32), row.astype(np.float32), zhi_full, rng.astype(np.float32), side, dz,
               gcol.astype(np.float32), grow.astype(np.float32), gz)


def shade_hits(maps: Maps, direct: np.ndarray, ao: np.ndarray, table: InstanceTable, hit: Hit, light: Light
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample class, instance, albedo and light at the hits; walls seen from the side get facades.

    Returns labels (H, W) uint8, instance ids (H, W) int32, radiance (H, W, 3) float32 linear.
    """
    cls = _sample(maps.cls, hit.col, hit.row, cv2.INTER_NEAREST)
    inst = _sample(maps.inst.astype(np.float32), hit.col, hit.row, cv2.INTER_NEAREST).astype(np.int32)
    alb = _sample(maps.alb, hit.col, hit.row, cv2.INTER_LINEAR)
    dl = _sample(direct, hit.col, hit.row, cv2.INTER_LINEAR)
    sk = _sample(ao, hit.col, hit.row, cv2.INTER_LINEAR)
    sun0 = np.asarray(light.sun_rgb, np.float32)
    sky0 = np.asarray(light.sky_rgb, np.float32) * np.float32(light.ambient)
    img = alb * (dl[..., None] * sun0 + sk[..., None] * sky0)
    if not hit.side.any():
        return cls, inst, img
    g = maps.grid
    iy, ix = np.nonzero(hit.side)
    ids = inst[iy, ix]
    x = g.x0 + (hit.col[iy, ix] + 0.5) * g.res
    y = g.y1 - (hit.row[iy, ix] + 0.5) * g.res
    z = hit.z[iy, ix]
    ground = _sample(maps.ground, hit.col, hit.row, cv2.INTER_LINEAR)[iy, ix]
    bld = table.building[ids]
    s = light.vec()
    sun = np.asarray(light.sun_rgb, np.float32)
    sky = np.asarray(light.sky_rgb, np.float32) * np.float32(light.ambient)
    # Non-building sides (cars, trees, people, crates): the top colour, darker, as sides face away from the sky;
    # people show legs below and a face / hair above, vehicles tyres and bumpers low down.
    out = img[iy, ix] * np.float32(0.6)
    lab = table.cls[ids].copy()
    zr = z - ground
    side_light = (0.35 * sun + 0.8 * sky).astype(np.float32)
    lo = table.side_lo[ids]
    use_lo = ~np.isnan(lo[:, 0]) & (zr < np.where(lab == C["car"], 0.45, 0.85))
    out[use_lo] = lo[use_lo] * side_light
    hi = table.side_hi[ids]
    use_hi = ~np.isnan(hi[:, 0]) & (zr > 1.48)
    out[use_hi] = hi[use_hi] * side_light
    glass = (lab == C["car"]) & (zr > 0.95) & (zr < 1.35)
    out[glass] = np.float32(0.025) * side_light
    # Rays passing under a canopy (below its underside) see the shaded ground beneath, not a "wall" of leaves.
    under = (table.zb[ids] > 0.3) & (zr < table.zb[ids])
    if under.any() and maps.gcls is not None:
        uy, ux = iy[under], ix[under]
        gc, gr = hit.gcol[uy, ux], hit.grow[uy, ux]
        lab[under] = _sample_points(maps.gcls, gc, gr, cv2.INTER_NEAREST)
        out[under] = _sample_points(maps.galb, gc, gr, cv2.INTER_LINEAR) * (0.1 * sun + 0.5 * sky)
        hit.col[uy, ux], hit.row[uy, ux] = gc, gr
        newz = hit.gz[uy, ux]
        hit.rng[uy, ux] = (hit.rng[uy, ux] + (hit.z[uy, ux] - newz) / -hit.dz[uy, ux]).astype(np.float32)
        hit.z[uy, ux] = newz
        hit.side[uy, ux] = False
        inst[uy, ux] = 0
    if bld.any():
        b = np.nonzero(bld)[0]
        bi = ids[b]
        cy_, sy_ = np.cos(table.yaw[bi]), np.sin(table.yaw[bi])
        dx, dy = x[b] - table.cx[bi], y[b] - table.cy[bi]
        u = dx * cy_ + dy * sy_
        v = -dx * sy_ + dy * cy_
        on_u = np.abs(u) / np.maximum(table.hw[bi], 0.1) > np.abs(v) / np.maximum(table.hl[bi], 0.1)
        along = np.where(on_u, v, u)  # position along the facade
        # Facade normal in world coordinates.
        nlx = np.where(on_u, np.sign(u), 0.0)
        nly = np.where(on_u, 0.0, np.sign(v))
        nx = nlx * cy_ - nly * sy_
        ny = nlx * sy_ + nly * cy_
        cosi = np.clip(nx * s[0] + ny * s[1], 0, None)
        zr = z[b] - ground[b]
        fh = table.floor_h[bi]
        sp = table.win_sp[bi]
        fz = (zr / fh) % 1.0
        fa = (along / sp) % 1.0
        window = (fz > 0.35) & (fz < 0.8) & (fa > 0.25) & (fa < 0.75) & (zr > 0.8)
        front = (~on_u) & (v < 0)
        back = (~on_u) & (v > 0)
        ds = table.door_s[bi]
        hw_b = table.hw[bi]
        # Front door, a back door, and on wide low buildings a garage / shop door near one end of the front.
        door = (front & (np.abs(along - ds) < 0.55) & (zr < 2.2)) | (back & (np.abs(along + 0.6 * ds) < 0.5) & (zr < 2.1))
        door |= front & (hw_b > 3.5) & (np.abs(along - np.sign(ds + 1e-3) * -(hw_b - 2.0)) < 1.3) & (zr < 2.3)
        window &= ~door
        wl = np.where(door, C["door"], np.where(window, C["window"], C["wall"])).astype(np.uint8)
        alb = table.wall_rgb[bi].copy()
        alb[window] = srgb_to_linear((45, 58, 72)) * (1.0 + 0.5 * ((along[window] * 7.3) % 1.0))[:, None]
        alb[door] = srgb_to_linear((95, 65, 45))
        light_ = cosi[:, None] * sun + 0.85 * sky
        out[b] = alb * light_.astype(np.float32)
        lab[b] = wl
    cls[iy, ix] = lab
    img[iy, ix] = out
    return cls, inst, img


@functools.lru_cache(maxsize=8)
def _vignette_r2(h: int, w: int) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    return ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / np.float32((w / 2) ** 2 + (h / 2) ** 2)


def _tone_lut() -> np.ndarray:
    # Indexed by sqrt(x / 4): filmic shoulder x / (1 + x/4), then sRGB-like gamma 1/2.2, as 0..1.
    q = (np.arange(4096, dtype=np.float64) / 4095.0) ** 2 * 4.0
    y = q / (1.0 + 0.25 * q)
    return np.clip(y * 1.25, 0, 1) ** (1 / 2.2)


_TONE = _tone_lut().astype(np.float32)


def expose(img_lin: np.ndarray, hit: Hit, rng: np.random.Generator, *, exposure: float, wb: tuple[float, float, float],
           haze_rgb: tuple[float, float, float], visibility_m: float, blur_px: float, blur_angle: float, noise: float,
           jpeg_q: int, vignette: float) -> np.ndarray:
    """Linear radiance (H, W, 3) -> uint8 sRGB image through haze, exposure, white balance, lens, motion blur, noise, JPEG."""
    H, W = img_lin.shape[:2]
    a = (1.0 - np.exp(-hit.rng / np.float32(visibility_m)))[..., None]
    gain = (np.float32(exposure) * np.asarray(wb, np.float32)) * (1.0 - np.float32(vignette) * _vignette_r2(H, W))[..., None]
    img = (img_lin + (np.asarray(haze_rgb, np.float32) - img_lin) * a) * gain
    if blur_px > 0.6:
        n = int(np.ceil(blur_px)) | 1
        ker = np.zeros((n, n), np.float32)
        c = n // 2
        dx, dy = np.cos(blur_angle) * blur_px / 2, np.sin(blur_angle) * blur_px / 2
        cv2.line(ker, (int(round((c - dx) * 8)), int(round((c - dy) * 8))), (int(round((c + dx) * 8)), int(round((c + dy) * 8))), 1.0, 1,
                 cv2.LINE_AA, 3)
        ker /= max(float(ker.sum()), 1e-6)
        img = cv2.filter2D(img, -1, ker, borderType=cv2.BORDER_REFLECT)
    img = cv2.GaussianBlur(img, (0, 0), 0.55)  # lens + demosaic softness
    np.clip(img, 0, 4.0, out=img)
    idx = (np.sqrt(img * np.float32(0.25)) * np.float32(4095)).astype(np.int32)
    disp = _TONE[idx]
    # Sensor noise: shot-like (signal-dependent) + read noise, in display space.
    nz = _white(rng, (H, W * 3)).reshape(H, W, 3)
    disp += nz * (np.float32(noise) * (0.4 + 0.6 * disp))
    out = cv2.convertScaleAbs(disp, alpha=255.0)
    if jpeg_q < 100:
        ok, buf = cv2.imencode(".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_q)])
        if ok:
            out = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1])
    return out
