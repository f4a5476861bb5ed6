"""Validation of a `Mission` before the ranker takes it (docs/DESIGN.md#ranking).

A mission arrives over the bus and may be wrong or hostile: meant for another vehicle, with a NaN
or off-image target, or weights that switch a safety term off. `check_mission` refuses such a
mission with a `MissionRejected` that says why (its `kind` is a short, bounded label to count
by); the ranker then keeps the mission it had.
"""

from __future__ import annotations

import math

from nsl_schemas.messages import MAX_IMAGE_SIDE, MAX_METRES, Mission

from .config import FEATURES, ConfigError, RankerConfig

__all__ = ["MissionRejected", "check_mission"]


class MissionRejected(ConfigError):
    """A mission the ranker refuses; `kind` is one of vehicle, mode, target, weights, stale."""

    def __init__(self, kind: str, reason: str) -> None:
        self.kind = kind
        super().__init__(reason)


def check_mission(mission: Mission, config: RankerConfig, *, vehicle: str | None = None,
                  image_size: tuple[int, int] | None = None, allow_zero_weights: bool = False) -> None:
    """Raises MissionRejected unless the ranker can act on `mission`.

    vehicle: this ranker's vehicle id; a mission naming another one is refused (None: not checked).
    image_size: (width, height) px of the latest frame: `target_px` must lie on it (on
    [0, MAX_IMAGE_SIDE] px a side while no frame was seen).
    Weights: each override must name a feature of Eq. 2 and be finite and > 0: a mission from the
    bus may shift the balance between the terms but never switch one off. `allow_zero_weights`
    (in-process callers: experiments, tests) also takes 0.
    """
    if vehicle is not None and mission.vehicle != vehicle:
        raise MissionRejected("vehicle", f"mission for vehicle {mission.vehicle!r}, this is {vehicle!r}")
    if mission.mode not in config.missions:
        raise MissionRejected("mode", f"unknown mission {mission.mode!r}; known: {', '.join(config.missions)}")
    if mission.target_px is not None:
        x, y = mission.target_px
        w, h = image_size if image_size is not None else (MAX_IMAGE_SIDE, MAX_IMAGE_SIDE)
        if not (isinstance(x, (int, float)) and isinstance(y, (int, float)) and math.isfinite(x) and math.isfinite(y)):
            raise MissionRejected("target", f"{mission.mode} target {mission.target_px!r} is not a finite point (image px)")
        if not (0 <= x <= w and 0 <= y <= h):
            raise MissionRejected("target", f"{mission.mode} target ({x:g}, {y:g}) px is outside the {w}x{h} px image")
    if mission.target_ground_m is not None:
        n, e = mission.target_ground_m
        ok = all(isinstance(v, (int, float)) and math.isfinite(v) and abs(v) <= MAX_METRES for v in (n, e))
        if not ok:
            raise MissionRejected("target", f"{mission.mode} ground target {mission.target_ground_m!r} is not a finite "
                                            f"(north, east) point within {MAX_METRES:g} m")
    for name, value in (mission.weights or {}).items():
        if name not in FEATURES:
            raise MissionRejected("weights", f"unknown weight {name!r}; known: {', '.join(FEATURES)}")
        ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
        if not ok or value < 0 or (value == 0 and not allow_zero_weights):
            least = ">= 0" if allow_zero_weights else "> 0"
            raise MissionRejected("weights", f"weight {name!r} must be a finite number {least}, got {value!r}")
