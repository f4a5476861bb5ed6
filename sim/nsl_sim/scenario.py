"""Scenarios: a world, a camera approach of T frames, and the ground truth (docs/DESIGN.md#safe-zone).

Determinism: every random stream is `rng.stream(suite, index, <purpose>, ...)` (SHA-256 seeded), so a
(suite, index, run) gives the same bytes on every run of the same library versions. The static world
depends on (suite, index) only; a run varies the lighting, the sensor noise and the moving agents.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace

import cv2
import numpy as np
from nsl_schemas.taxonomy import HAZARD, LANDABLE, NUM_CLASSES

from . import rng as rngmod
from .camera import Intrinsics, Pose, project, rotation_world_from_camera
from .families import FAMILIES, build_world, spawn_agents
from .raster import Grid
from .render import Light, cast, direct_light, expose, occlusion, shade_hits, shadow_map, texture_pass
from .world import agent_obj, draw_agents, draw_world_static, rescue_instance

__all__ = ["SUITES", "FAMILIES", "Frame", "Scenario", "render_scenario", "render_training_sample", "family_of",
           "SAFE_RADIUS_M", "MAX_SLOPE_DEG", "FRAME_DT_S", "SceneView", "open_scene"]

SUITES: dict[str, int | None] = {"train": None, "val": 200, "sil": 72}
SAFE_RADIUS_M = 2.0
MAX_SLOPE_DEG = 10.0
FRAME_DT_S = 0.5  # time between frames of an approach sequence
_EPOCH_NS = 1_767_225_600_000_000_000  # 2026-01-01T00:00:00Z: base of the synthetic capture clock
_HAZARD_LUT = np.zeros(256, bool)
_HAZARD_LUT[list(HAZARD)] = True
_LANDABLE_LUT = np.zeros(256, bool)
_LANDABLE_LUT[list(LANDABLE)] = True


@dataclass
class Frame:
    """One camera frame and its per-pixel ground truth.

    rgb:        (H, W, 3) uint8 RGB as the camera delivers it (after noise and JPEG)
    labels:     (H, W) uint8 class id of the surface each pixel sees (nsl_schemas.taxonomy)
    height:     (H, W) float32 height of that surface above the local ground datum (world z = 0), metres
    gsd:        (H, W) float32 ground sample distance at that surface, metres per pixel. It is NOT uniform:
                it grows towards the image edges, with tilt and with distance, and shrinks on roofs.
    instances:  (H, W) int32 instance id of that surface (stable across the frames of a scenario)
    intrinsics: pinhole intrinsics in px
    altitude_m: camera height above the datum, m; roll, pitch, yaw: body attitude, rad (see nsl_sim.camera)
    position:   camera (x east, y north, z up) in world metres
    stamp_ns:   synthetic capture time, ns (deterministic)
    """

    rgb: np.ndarray
    labels: np.ndarray
    height: np.ndarray
    gsd: np.ndarray
    instances: np.ndarray
    intrinsics: Intrinsics
    altitude_m: float
    roll: float
    pitch: float
    yaw: float
    position: tuple[float, float, float]
    stamp_ns: int


@dataclass
class Scenario:
    """A scene plus its approach sequence; the ground truth refers to the final frame.

    safe_mask:          (H, W) bool, the safe zone (docs/DESIGN.md#safe-zone) on the final frame
    obstacle_boundary:  (H, W) bool, boundary pixels of hazard regions on the final frame (for MOD)
    mission_centre_px:  (x, y) float pixel of the emergency mission centre on the final frame
    rescue_target_mask: (H, W) bool footprint of the rescue target (a casualty lying down) on the final frame
    """

    suite: str
    index: int
    run: int
    family: str
    frames: list[Frame]
    safe_mask: np.ndarray
    obstacle_boundary: np.ndarray
    mission_centre_px: tuple[float, float]
    rescue_target_mask: np.ndarray
    meta: dict = field(default_factory=dict)


def family_of(suite: str, index: int) -> str:
    """Family of a scenario: families cycle with the index, so any 9 consecutive indices cover all of them."""
    return FAMILIES[index % len(FAMILIES)]


def _check(suite: str, index: int, run: int) -> None:
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; known: {', '.join(SUITES)}")
    n = SUITES[suite]
    if index < 0 or (n is not None and index >= n):
        raise IndexError(f"index {index} outside suite {suite!r} (0..{'inf' if n is None else n - 1})")
    if run < 0:
        raise ValueError(f"run must be >= 0, got {run}")


@dataclass(frozen=True)
class _Path:
    """Camera poses in the internal render frame, whose north is the final heading `heading` (rad) of the true ENU frame.

    Rendering in a frame aligned with the camera keeps the top-down map small (no rotated footprint).
    """

    poses: list[Pose]
    k: Intrinsics
    heading: float

    def to_true_xy(self, x: float, y: float) -> tuple[float, float]:
        c, s = np.cos(self.heading), np.sin(self.heading)
        return float(x * c + y * s), float(-x * s + y * c)

    def true_pose(self, p: Pose) -> Pose:
        x, y = self.to_true_xy(p.x, p.y)
        return Pose(x, y, p.z, p.roll, p.pitch, float((p.yaw + self.heading) % (2 * np.pi)))

    def internal_pose(self, p: Pose) -> Pose:
        """The inverse of `true_pose`: a true ENU pose in the internal render frame."""
        c, s = np.cos(self.heading), np.sin(self.heading)
        return Pose(float(p.x * c - p.y * s), float(p.x * s + p.y * c), p.z, p.roll, p.pitch,
                    float((p.yaw - self.heading) % (2 * np.pi)))


def _camera_path(rng: np.random.Generator, k: Intrinsics, frames: int) -> _Path:
    alt_f = float(rng.uniform(15.0, 55.0))
    rate = 0.0 if rng.uniform() < 0.3 else float(rng.uniform(0.5, 2.5))
    heading = float(rng.uniform(0, 2 * np.pi))
    yaw_f = 0.0
    yaw_rate = float(rng.normal(0, 0.05))
    vel = rng.normal(0, 0.6, 2)
    poses = []
    tilt = np.deg2rad(2.5)
    for i in range(frames):
        back = (frames - 1 - i) * FRAME_DT_S
        alt = min(alt_f + rate * back, 60.0)
        jit = rng.normal(0, 0.04 * alt / 30.0, 2)
        x, y = -vel * back + jit
        roll, pitch = np.clip(rng.normal(0, tilt, 2), -np.deg2rad(7), np.deg2rad(7))
        poses.append(Pose(float(x), float(y), alt, float(roll), float(pitch), float(yaw_f - yaw_rate * back + rng.normal(0, 0.01))))
    return _Path(poses, k, heading)


def _footprint(k: Intrinsics, pose: Pose, z: float) -> np.ndarray:
    """(8, 2) ground points (m) where the corner and edge-middle rays meet the plane at height z."""
    H, W = k.height, k.width
    u = np.array([0, W - 1, W - 1, 0, W // 2, W - 1, W // 2, 0], np.float64)
    v = np.array([0, 0, H - 1, H - 1, 0, H // 2, H - 1, H // 2], np.float64)
    r = rotation_world_from_camera(pose.roll, pose.pitch, pose.yaw)
    cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], axis=1)
    pts = cam @ r.T
    t = (pose.z - z) / np.maximum(-pts[:, 2], 0.05)
    return np.stack([pose.x + t * pts[:, 0], pose.y + t * pts[:, 1]], axis=1)


def _light(rng: np.random.Generator, heading: float) -> tuple[Light, dict]:
    """Sun, sky and camera settings; the azimuth is returned in the internal frame (true azimuth - heading)."""
    overcast = rng.uniform() < 0.2
    elev = float(np.deg2rad(rng.uniform(25, 72)))
    az = float(rng.uniform(0, 2 * np.pi)) - heading
    warm = rng.uniform(0, 0.08) + (0.1 if elev < np.deg2rad(35) else 0.0)
    sun = np.array([1.0, 0.97 - warm * 0.5, 0.93 - warm]) * (0.35 if overcast else rng.uniform(0.9, 1.1))
    sky = np.array([0.55, 0.66, 0.88]) if not overcast else np.array([0.8, 0.82, 0.86])
    amb = float(rng.uniform(0.9, 1.2) if overcast else rng.uniform(0.28, 0.5))
    light = Light(az, elev, tuple(sun), tuple(sky), amb)
    cam = {
        "exposure": float(rng.uniform(0.8, 1.25)),
        "wb": (float(1 + rng.normal(0, 0.04)), 1.0, float(1 + rng.normal(0, 0.05))),
        "haze_rgb": tuple(np.array([0.62, 0.68, 0.78]) * rng.uniform(0.5, 0.9)),
        "visibility_m": float(rng.uniform(350, 4000)),
        "blur_px": float(rng.choice([0.0, rng.uniform(0.6, 2.2)], p=[0.65, 0.35])),
        "blur_angle": float(rng.uniform(0, np.pi)),
        "noise": float(rng.uniform(0.004, 0.02)),
        "jpeg_q": int(rng.integers(60, 96)),
        "vignette": float(rng.uniform(0.05, 0.3)),
    }
    return light, cam


def _gsd(hit, k: Intrinsics) -> np.ndarray:
    """(H, W) float32 metres per pixel on the surface hit: range / f, widened by the obliquity of the ray to the ground."""
    return (hit.rng / np.float32(k.fx) / np.sqrt(np.maximum(-hit.dz, 0.2))).astype(np.float32)


class _Scene:
    """One attempt at building a scenario: world, maps and camera path. Frames are rendered on demand."""

    def __init__(self, suite: str, index: int, run: int, attempt: int, frames: int, size: tuple[int, int], gt: bool = True) -> None:
        H, W = size
        self.family = family_of(suite, index)
        wr = rngmod.stream(suite, index, "world", attempt)
        self.k = Intrinsics.for_size(H, W)
        self.path = _camera_path(wr, self.k, frames)
        fin = self.path.poses[-1]
        pts = np.concatenate([_footprint(self.k, p, -3.5) for p in self.path.poses])
        margin = 5.0 if gt else 3.0
        xmin, ymin = pts.min(0) - margin
        xmax, ymax = pts.max(0) + margin
        # Focus: where the final frame looks; clearings and the rescue target go within its inner part.
        ctr = _footprint(self.k, fin, 0.0)
        focus_c = ctr[[0, 1, 2, 3]].mean(0)
        fin_pts = _footprint(self.k, fin, 0.0)
        inner = float(np.min(np.linalg.norm(fin_pts[4:] - focus_c, axis=1))) * 0.65
        self.duration = (frames - 1) * FRAME_DT_S
        self.world, ctx = build_world(self.family, wr, (float(xmin), float(xmax), float(ymin), float(ymax)),
                                      (float(focus_c[0]), float(focus_c[1]), inner))
        rr = rngmod.stream(suite, index, "run", run, attempt)
        spawn_agents(ctx, rr, self.duration)
        self.light, self.cam = _light(rr, self.path.heading)
        self.noise_seed = (suite, index, run, attempt)
        gsd_min = min(p.z for p in self.path.poses) / self.k.fx
        res = float(np.clip(gsd_min / (1.2 if gt else 1.0), 0.02, 0.4))
        side = max(xmax - xmin, ymax - ymin)
        res = max(res, side / 2400.0)
        gw, gh = int(np.ceil((xmax - xmin) / res)), int(np.ceil((ymax - ymin) / res))
        self.grid = Grid(float(xmin), float(ymax), res, gh, gw)
        self.static, self.table = draw_world_static(self.world, self.grid, attempt)
        texture_pass(self.static, rngmod.stream(suite, index, "texture", attempt), dry=float(wr.uniform(0, 0.6)))
        off = 1 + len(self.world.regions)
        self.static_casters = [(o, off + j) for j, o in enumerate(self.world.objects)]
        self.static_shadow = shadow_map(self.static, self.static_casters, self.light)
        self.ao = occlusion(self.static)
        mc = np.array([focus_c[0], focus_c[1]]) + wr.uniform(-0.5, 0.5, 2) * inner
        self.mission_world = (float(mc[0]), float(mc[1]), 0.0)
        self.stamp0 = _EPOCH_NS + (rngmod.seed_words(suite, index, run)[0] % 86_400) * 1_000_000_000
        self.rescue_inst = rescue_instance(self.world)

    def frame(self, i: int):
        """Render frame i: (Frame, final-frame extras: maps, hit, labels, instances)."""
        return self.frame_at(self.path.poses[i], i * FRAME_DT_S, i)

    def frame_at(self, pose: Pose, t: float, noise_key: int):
        """Render from `pose` (internal render frame) at time t s: (Frame, extras); `noise_key` picks the sensor noise."""
        maps = self.static.copy()
        agents = draw_agents(maps, self.world, t, self.table, 0)
        off = 1 + len(self.world.regions) + len(self.world.objects)
        agent_sh = shadow_map(maps, [(o, off + j) for j, o in enumerate(agents)], self.light) if agents else 0.0
        shadow = np.maximum(self.static_shadow, agent_sh)
        direct = direct_light(maps, shadow, self.light)
        hit = cast(maps, self.k, pose)
        labels, inst, img = shade_hits(maps, direct, self.ao, self.table, hit, self.light)
        nr = rngmod.stream(*self.noise_seed, "noise", noise_key)
        cam = dict(self.cam)
        mean = float(np.mean(img)) + 1e-4
        cam["exposure"] = cam["exposure"] * 0.2 / mean  # auto exposure towards mid-grey, with the run's bias
        rgb = expose(img, hit, nr, **cam)
        gsd = _gsd(hit, self.k)
        tp = self.path.true_pose(pose)
        f = Frame(rgb, labels, hit.z.astype(np.float32), gsd, inst, self.k, float(tp.z), tp.roll, tp.pitch, tp.yaw,
                  (tp.x, tp.y, tp.z), int(self.stamp0 + round(t * 1e9)))
        return f, (maps, hit)

    def static_has_safe(self) -> bool:
        """Whether the final view of the world without its moving agents shows a safe zone."""
        # At half resolution: this only picks the world attempt; the final frame is checked at full size.
        k = self.k
        kh = Intrinsics(fx=k.fx / 2, fy=k.fy / 2, cx=(k.cx - 0.5) / 2, cy=(k.cy - 0.5) / 2, width=max(8, k.width // 2),
                        height=max(8, k.height // 2))
        hit = cast(self.static, kh, self.path.poses[-1])
        zero = np.zeros((self.grid.h, self.grid.w), np.float32)
        labels, _inst, _img = shade_hits(self.static, zero, zero, self.table, hit, self.light)
        view = SimpleNamespace(labels=labels, gsd=_gsd(hit, kh))
        safe, _ = self.ground_truth(view, self.static, hit)
        return _has_safe_zone(safe)

    def ground_truth(self, f: Frame, maps, hit) -> tuple[np.ndarray, np.ndarray]:
        """(safe_mask, obstacle_boundary) of a frame, per docs/DESIGN.md#safe-zone, from the world maps at that frame's time."""
        g = maps.grid
        # Slope of the terrain (objects excluded), smoothed over about a landing-gear footprint.
        sg = cv2.GaussianBlur(maps.ground, (0, 0), max(0.7, 0.2 / g.res))
        gx = cv2.Sobel(sg, cv2.CV_32F, 1, 0, ksize=3) / np.float32(8 * g.res)
        gy = cv2.Sobel(sg, cv2.CV_32F, 0, 1, ksize=3) / np.float32(8 * g.res)
        steep = (gx * gx + gy * gy) > np.float32(np.tan(np.deg2rad(MAX_SLOPE_DEG)) ** 2)
        bad = _HAZARD_LUT[maps.cls] | steep
        bad[[0, -1], :] = True  # beyond the map is unknown: never safe
        bad[:, [0, -1]] = True
        dist = cv2.distanceTransform((~bad).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * np.float32(g.res)
        safe_world = (_LANDABLE_LUT[maps.cls] & (dist > SAFE_RADIUS_M + 0.75 * g.res)).astype(np.uint8)
        safe = cv2.remap(safe_world, hit.col, hit.row, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0).view(bool)
        safe &= ~hit.side & _LANDABLE_LUT[f.labels]
        # The image-space definition: the 2 m disk converted to pixels through the GSD holds no hazard pixel.
        hz = _HAZARD_LUT[f.labels]
        dimg = cv2.distanceTransform((~hz).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        safe &= dimg * f.gsd > SAFE_RADIUS_M
        er = cv2.erode(hz.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_REPLICATE).view(bool)
        boundary = hz & ~er
        return safe, boundary


def _build(suite: str, index: int, run: int, frames: int, size: tuple[int, int], need_safe: bool, gt: bool):
    """Build the scenario, trying world attempts 0, 1, ... until the final frame has a safe zone (when needed).

    The attempt is chosen on the static world (no moving agents), so all runs of a scenario share one world;
    only if the run's agents then cover every safe pixel (they never enter the first clearing, so this is
    rare) does the search move on for that run.
    """
    last = None
    for attempt in range(12):
        sc = _Scene(suite, index, run, attempt, frames, size, gt)
        if need_safe and gt and not sc.static_has_safe() and attempt < 11:
            continue
        f, extra = sc.frame(frames - 1)
        if not gt:
            return sc, f, extra, None, attempt
        safe, boundary = sc.ground_truth(f, *extra)
        last = (sc, f, extra, (safe, boundary), attempt)
        if not need_safe or _has_safe_zone(safe):
            return last
    return last


def _has_safe_zone(safe: np.ndarray) -> bool:
    """At least one safe pixel away from the image border (the whole 2 m disk is then in the world and free)."""
    return bool(safe[2:-2, 2:-2].any())


# What one render may ask for: a frame keeps ~16 bytes a pixel (RGB, labels, heights, GSD,
# instances) and a scenario keeps all its frames, so frames x pixels is bounded too (~1 GB).
MAX_RENDER_SIDE = 4096  # px
MAX_RENDER_FRAMES = 300
MAX_RENDER_FRAME_PIXELS = 64 * 2**20  # frames x H x W


def check_render_size(frames: int, size: tuple[int, int]) -> None:
    """Raises ValueError naming the bound unless `frames` frames of `size` (H, W) px may be rendered."""
    h, w = int(size[0]), int(size[1])
    if frames < 1 or frames > MAX_RENDER_FRAMES:
        raise ValueError(f"frames must be 1..{MAX_RENDER_FRAMES}, got {frames}")
    if not (16 <= h <= MAX_RENDER_SIDE and 16 <= w <= MAX_RENDER_SIDE):
        raise ValueError(f"size must be 16..{MAX_RENDER_SIDE} px a side, got {w}x{h} (W x H)")
    if frames * h * w > MAX_RENDER_FRAME_PIXELS:
        raise ValueError(f"{frames} frames of {w}x{h} px are {frames * h * w / 2**20:.0f} Mpx; at most "
                         f"{MAX_RENDER_FRAME_PIXELS // 2**20} Mpx (frames x width x height) are rendered at once")


def render_scenario(suite: str, index: int, run: int = 0, frames: int = 5, size: tuple[int, int] = (480, 640)) -> Scenario:
    """Render scenario `index` of `suite` (noise / lighting / agents variant `run`) as `frames` frames of size (H, W).

    Raises ValueError for an unknown suite or frames / size outside `check_render_size`, and
    IndexError for an index outside the suite.
    `sil` and `val` scenarios are regenerated deterministically until the final frame shows a safe zone.
    """
    return _open(suite, index, run, frames, size)[1]


def _open(suite: str, index: int, run: int, frames: int, size: tuple[int, int]) -> tuple[_Scene, Scenario]:
    _check(suite, index, run)
    check_render_size(frames, size)
    H, W = int(size[0]), int(size[1])
    sc, f_last, (maps, hit), (safe, boundary), attempt = _build(suite, index, run, frames, (H, W), suite != "train", True)
    out = [sc.frame(i)[0] for i in range(frames - 1)] + [f_last]
    uv = project(sc.k, sc.path.poses[-1], np.array([sc.mission_world]))[0]
    uv = np.clip(np.nan_to_num(uv, nan=0.0), [0, 0], [W - 1, H - 1])
    rescue = (f_last.instances == sc.rescue_inst) if sc.rescue_inst >= 0 else np.zeros((H, W), bool)
    meta = {
        "attempt": attempt,
        "sun_azimuth_rad": float((sc.light.azimuth + sc.path.heading) % (2 * np.pi)),
        "sun_elevation_rad": sc.light.elevation,
        "map_res_m": sc.grid.res,
        "clearings_world": [(*sc.path.to_true_xy(c[0], c[1]), float(c[2])) for c in sc.world.clearings],
        "mission_centre_world": (*sc.path.to_true_xy(*sc.mission_world[:2]), 0.0),
        "agent_tracks_world": [[sc.path.to_true_xy(*xy) for xy in agent_positions(sc, i * FRAME_DT_S)] for i in range(frames)],
        "n_agents": len(sc.world.agents),
        "camera": dict(sc.cam),
    }
    return sc, Scenario(suite, index, run, sc.family, out, safe, boundary, (float(uv[0]), float(uv[1])), rescue, meta)


class SceneView:
    """A scenario's world rendered from any camera pose (a closed loop: the camera follows a flown vehicle).

    `scenario` is what `render_scenario` gives for the same arguments (the approach and its final
    frame's ground truth); `frame(pose, t)` renders the same world, lighting and sensor model from
    `pose` (world ENU metres, body attitude rad: nsl_sim.camera) at `t` seconds of the scenario's
    clock (0 = its first frame; the moving agents walk on). The map covers the approach's view plus
    a margin: a camera looking far beyond it sees the map's edge.
    """

    def __init__(self, scene: _Scene, scenario: Scenario) -> None:
        self._scene = scene
        self.scenario = scenario
        self._rendered = 0

    @property
    def intrinsics(self) -> Intrinsics:
        return self._scene.k

    def frame(self, pose: Pose, t: float) -> Frame:
        """One frame from `pose` at time `t` s; each call draws fresh sensor noise (deterministic in the call count)."""
        self._rendered += 1
        return self._scene.frame_at(self._scene.path.internal_pose(pose), float(t), 10_000 + self._rendered)[0]

    def safe_view(self, pose: Pose, t: float) -> tuple[Frame, np.ndarray]:
        """A frame from `pose` at `t` s and its (H, W) bool safe zone (docs/DESIGN.md#safe-zone), as the
        final frame's: for judging a touchdown the approach's final view does not show."""
        self._rendered += 1
        f, (maps, hit) = self._scene.frame_at(self._scene.path.internal_pose(pose), float(t), 10_000 + self._rendered)
        return f, self._scene.ground_truth(f, maps, hit)[0]

    @property
    def final_time_s(self) -> float:
        """The scenario clock (s) of its final frame, whose moving agents the safe zone is judged with."""
        return self._scene.duration


def open_scene(suite: str, index: int, run: int = 0, frames: int = 5, size: tuple[int, int] = (480, 640)) -> SceneView:
    """`render_scenario`'s world kept open for rendering from other poses (`SceneView`); same errors."""
    return SceneView(*_open(suite, index, run, frames, size))


def render_training_sample(index: int, size: tuple[int, int] = (256, 256)) -> tuple[np.ndarray, np.ndarray]:
    """One training frame of the `train` suite: (rgb (H, W, 3) uint8, labels (H, W) uint8). Deterministic in `index`.

    Same world, camera and look as ``render_scenario("train", index, frames=1, size=size)``, but without the
    ground-truth work and on a slightly coarser top-down map (so not byte-identical to it). Costs about
    0.14 s of one core at 256x256; run one worker process per core for throughput.
    """
    _check("train", index, 0)
    sc, f, _extra, _gt, _a = _build("train", index, 0, 1, (int(size[0]), int(size[1])), False, False)
    assert f.labels.max() < NUM_CLASSES
    return f.rgb, f.labels


# Used by tests and tools that want the moving agents' positions.
def agent_positions(sc: _Scene, t: float) -> np.ndarray:
    """(N, 2) positions (m) of the moving agents at time t."""
    return np.array([agent_obj(a, t).poly.mean(0) for a in sc.world.agents]).reshape(-1, 2)
