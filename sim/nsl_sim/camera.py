"""Pinhole camera, pose conventions and ray generation.

Frames
------
* World: local ENU in metres, x east, y north, z up; z = 0 is the local ground datum.
* Body: FRD (forward, right, down). Attitude is ZYX Euler relative to local NED: yaw (heading,
  0 = north, positive clockwise seen from above), pitch (positive nose up), roll (positive right
  side down), all in radians.
* Camera: nadir-looking, rigidly mounted; image x (right) = body right, image y (down) = body
  backward, optical axis = body down. So with zero roll and pitch, the top of the image points
  along the heading.
* Image: OpenCV convention, pixel (u, v) centre at integer coordinates, u right, v down.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from nsl_schemas.messages import Intrinsics  # the one intrinsics type; `Intrinsics.for_size` is this camera

__all__ = ["Intrinsics", "Pose", "rotation_world_from_camera", "pixel_rays", "project"]


@dataclass(frozen=True)
class Pose:
    """Camera position in world metres (x east, y north, z up) and body attitude in radians."""

    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float


_NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_CAM_TO_BODY = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # columns: cam x, y, z in FRD


def rotation_world_from_camera(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """(3, 3) rotation taking camera-frame vectors to world ENU vectors."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return _NED_TO_ENU @ rz @ ry @ rx @ _CAM_TO_BODY


def pixel_rays(k: Intrinsics, pose: Pose) -> np.ndarray:
    """(H, W, 3) float32 unit ray directions in world ENU for every pixel centre."""
    u = (np.arange(k.width, dtype=np.float32) - k.cx) / k.fx
    v = (np.arange(k.height, dtype=np.float32) - k.cy) / k.fy
    r = rotation_world_from_camera(pose.roll, pose.pitch, pose.yaw).astype(np.float32)
    d = r[:, 0][None, None, :] * u[None, :, None] + r[:, 1][None, None, :] * v[:, None, None] + r[:, 2][None, None, :]
    d /= np.linalg.norm(d, axis=2, keepdims=True)
    return d


def project(k: Intrinsics, pose: Pose, pts: np.ndarray) -> np.ndarray:
    """World points (N, 3) in metres -> (N, 2) pixel coordinates (u, v); points behind the camera give NaN."""
    r = rotation_world_from_camera(pose.roll, pose.pitch, pose.yaw)
    pc = (np.asarray(pts, dtype=np.float64) - np.array([pose.x, pose.y, pose.z])) @ r  # world -> camera
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([k.fx * pc[:, 0] / z + k.cx, k.fy * pc[:, 1] / z + k.cy], axis=1)
    uv[z <= 0] = np.nan
    return uv
