"""Procedural aerial scene simulator with per-pixel ground truth (docs/DESIGN.md#safe-zone).

    from nsl_sim import SUITES, FAMILIES, render_scenario, render_training_sample, Scenario, Frame
"""

from __future__ import annotations

from .camera import Intrinsics, Pose
from .families import FAMILIES
from .scenario import (
    FRAME_DT_S,
    MAX_SLOPE_DEG,
    SAFE_RADIUS_M,
    SUITES,
    Frame,
    Scenario,
    family_of,
    render_scenario,
    render_training_sample,
)

__all__ = [
    "SUITES",
    "FAMILIES",
    "Frame",
    "Scenario",
    "Intrinsics",
    "Pose",
    "render_scenario",
    "render_training_sample",
    "family_of",
    "SAFE_RADIUS_M",
    "MAX_SLOPE_DEG",
    "FRAME_DT_S",
]
