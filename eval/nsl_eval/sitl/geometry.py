"""Frames of the closed loop: the simulator's world (ENU) against SITL's local NED, and ground points.

World (`nsl_sim.camera`): x east, y north, z up, metres, z = 0 the ground datum. SITL: local NED
in metres from its home, which the harness places at world (home_x, home_y, 0) on flat ground, so

    north = y - home_y,  east = x - home_x,  down = -z.

Attitude needs no conversion: ATTITUDE's roll, pitch, yaw (rad, body FRD to NED, ZYX) is the
simulator's body attitude, and its camera looks down with the image top towards the nose, as the
gateway assumes (docs/AUTOPILOTS.md#camera-convention).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["WorldFrame", "HOME_LAT_DEG", "HOME_LON_DEG", "HOME_ALT_M", "ground_xy", "locate", "touchdown_safe", "touchdown_safe_at"]

# Where SITL's home is on the earth. Any point would do (the scene is local and flat-earth); this
# one is ArduPilot's usual SITL location, so its logs open in the usual tools.
HOME_LAT_DEG = -35.363261
HOME_LON_DEG = 149.165230
HOME_ALT_M = 584.0


@dataclass(frozen=True)
class WorldFrame:
    """SITL home at world (home_x, home_y) m, heading `home_heading_rad` (the vehicle's yaw at boot)."""

    home_x: float = 0.0
    home_y: float = 0.0
    home_heading_rad: float = 0.0

    def ned_from_world(self, x: float, y: float, z: float) -> tuple[float, float, float]:
        """World ENU (m) -> local NED (m)."""
        return (float(y - self.home_y), float(x - self.home_x), float(-z))

    def world_from_ned(self, n: float, e: float, d: float) -> tuple[float, float, float]:
        """Local NED (m) -> world ENU (m)."""
        return (float(self.home_x + e), float(self.home_y + n), float(-d))

    def camera_pose(self, ned: tuple[float, float, float], roll: float, pitch: float, yaw: float):
        """The simulator camera `Pose` of a vehicle at local NED `ned` (m) with attitude roll, pitch, yaw (rad)."""
        from nsl_sim import Pose

        x, y, z = self.world_from_ned(*ned)
        return Pose(x, y, z, float(roll), float(pitch), float(yaw % (2 * math.pi)))

    def home_arg(self) -> str:
        """SITL's `--home LAT,LON,ALT,HEADING` (degrees, metres)."""
        return f"{HOME_LAT_DEG:.7f},{HOME_LON_DEG:.7f},{HOME_ALT_M:.1f},{math.degrees(self.home_heading_rad) % 360:.1f}"


def _ground_world(frame) -> np.ndarray:
    """(H, W, 2) float64 world (x, y) m of the surface each pixel of a simulator frame sees."""
    from nsl_sim.relief import ground_points

    return ground_points(frame).astype(np.float64) + np.asarray(frame.position[:2], np.float64)


def ground_xy(frame, px: tuple[float, float]) -> tuple[float, float]:
    """World (x, y) m of the surface seen at pixel `px` = (u, v) of a simulator `Frame` (nearest pixel centre).

    Off the image (a held point proposed out of view) the pixel's ray meets the ground plane below
    the camera (no relief known there); (nan, nan) when it points above the horizon.
    """
    g = _ground_world(frame)
    h, w = g.shape[:2]
    u, v = int(math.floor(px[0] + 0.5)), int(math.floor(px[1] + 0.5))
    if 0 <= u < w and 0 <= v < h:
        return float(g[v, u, 0]), float(g[v, u, 1])
    from nsl_sim.camera import rotation_world_from_camera

    k = frame.intrinsics
    r = rotation_world_from_camera(frame.roll, frame.pitch, frame.yaw)
    d = r[:, 0] * ((px[0] - k.cx) / k.fx) + r[:, 1] * ((px[1] - k.cy) / k.fy) + r[:, 2]
    if d[2] >= -1e-3:
        return math.nan, math.nan
    east, north = d[:2] / -d[2] * float(frame.altitude_m)
    return float(frame.position[0] + east), float(frame.position[1] + north)


def locate(frame, xy: tuple[float, float]) -> tuple[tuple[int, int], float]:
    """The pixel (u, v) of `frame` whose surface lies nearest the world point `xy` (m), and that distance (m)."""
    g = _ground_world(frame)
    d2 = (g[..., 0] - xy[0]) ** 2 + (g[..., 1] - xy[1]) ** 2
    v, u = np.unravel_index(int(np.argmin(d2)), d2.shape)
    return (int(u), int(v)), float(math.sqrt(d2[v, u]))


def touchdown_safe(scenario, xy: tuple[float, float], view=None) -> dict:
    """Whether the world point `xy` (m) lies in the scenario's safe zone, by the open-loop SIL's check.

    The point is found in the scenario's final frame (the pixel whose surface lies there) and
    `nsl_eval.metrics.is_safe` reads that frame's ground-truth safe mask, as the SIL scores a
    touchdown pixel. A point farther than 2 pixels' ground spacing from every pixel's surface is
    outside that view: with the scene open (`view`, a `nsl_sim.SceneView`) it is judged the same
    way on a nadir view rendered above it from the final frame's height, at the final frame's
    time (its moving agents); without one it is not safe. Returns {"safe", "pixel" ((u, v) in
    the final frame, or None), "miss_m", "judged_on" ("final frame", "nadir view" or "none")}.
    """
    (u, v), miss, safe = _judge(scenario.frames[-1], scenario.safe_mask, xy)
    if safe is not None:
        return {"safe": safe, "pixel": [u, v], "miss_m": round(miss, 3), "judged_on": "final frame"}
    out = {"safe": False, "pixel": None, "miss_m": round(miss, 3), "judged_on": "none"}
    if view is None:
        return out
    safe = _nadir_safe(view, xy, view.final_time_s)
    if safe is not None:
        out.update(safe=safe, judged_on="nadir view")
    return out


def touchdown_safe_at(view, xy: tuple[float, float], t: float) -> dict:
    """Whether the world point `xy` (m) is in the safe zone at `t` s of the scenario's clock (the
    touchdown's: people and vehicles where they are then), on a nadir view rendered above it from
    the final frame's height. Returns {"safe" (None where that render does not show the point),
    "t_s"}."""
    return {"safe": _nadir_safe(view, xy, t), "t_s": round(float(t), 2)}


def _nadir_safe(view, xy: tuple[float, float], t: float) -> bool | None:
    from nsl_sim import Pose

    f = view.scenario.frames[-1]
    nadir, mask = view.safe_view(Pose(float(xy[0]), float(xy[1]), float(f.position[2]), 0.0, 0.0, float(f.yaw)), t)
    return _judge(nadir, mask, xy)[2]


def _judge(frame, safe_mask, xy: tuple[float, float]) -> tuple[tuple[int, int], float, bool | None]:
    """(pixel of `frame` nearest `xy`, its miss m, whether `safe_mask` holds the touchdown there:
    `nsl_eval.metrics.is_safe`), the verdict None when no pixel's surface lies within 2 pixels'
    ground spacing of `xy` (the frame does not show it)."""
    from ..metrics import is_safe

    (u, v), miss = locate(frame, xy)
    if miss > max(2.0 * float(np.asarray(frame.gsd)[v, u]), 0.05):
        return (u, v), miss, None
    return (u, v), miss, bool(is_safe(np.asarray(safe_mask, bool), (float(u), float(v))))
