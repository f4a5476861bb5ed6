"""The parameter file ArduCopter SITL boots with (`--defaults FILE` after `-w` wipes its storage).

The precision-landing settings are the ones docs/AUTOPILOTS.md gives for ArduPilot (section 2);
the rest make a bare SITL binary flyable from a script: the SITL airframe's defaults, no RC or
GCS failsafe (no radio and no ground station take part) and a fixed heading on guided legs, so the
camera looks the way the approach did.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

__all__ = ["PRECLAND", "sitl_params", "write_param_file"]

# docs/AUTOPILOTS.md section 2, as flown.
PRECLAND: dict[str, float] = {
    "PLND_ENABLED": 1,
    "PLND_TYPE": 1,  # MAVLink LANDING_TARGET
    "PLND_EST_TYPE": 1,  # Kalman filter
    "PLND_ORIENT": 25,  # camera down
    "PLND_YAW_ALIGN": 0,
    "PLND_LAG": 0.03,  # the age of the telemetry a repeat was re-projected from, not the pipeline's latency
    "PLND_STRICT": 1,
    "RNGFND1_TYPE": 100,  # SITL rangefinder
    "RNGFND1_ORIENT": 25,  # down
    # its range must cover the approach altitudes (15-60 m): 4.7 names in metres, older ones in cm
    # (a name the firmware does not know is ignored, with a warning on its console)
    "RNGFND1_MIN": 0.2,
    "RNGFND1_MAX": 70.0,
    "RNGFND1_MIN_CM": 20,
    "RNGFND1_MAX_CM": 7000,
}

_AIRFRAME: dict[str, float] = {
    # the SITL "+" quad (ArduPilot's Tools/autotest/default_params/copter.parm values for it)
    "FRAME_CLASS": 1,
    "FRAME_TYPE": 0,
    "MOT_THST_HOVER": 0.39,
    "MOT_THST_EXPO": 0.65,
    "ATC_RAT_YAW_P": 0.3,
    "ATC_RAT_YAW_I": 0.02,
    "BATT_MONITOR": 4,
    "SIM_BARO_RND": 0,
}

_SCRIPTED: dict[str, float] = {
    "FS_THR_ENABLE": 0,  # no radio in the loop
    "FS_GCS_ENABLE": 0,  # no ground station either
    "ARMING_CHECK": 0,  # the RC checks would refuse; the EKF must still be ready to take GUIDED
    "WP_YAW_BEHAVIOR": 0,  # keep the commanded heading on guided legs
    "WPNAV_SPEED_UP": 500,  # climb to the approach at 5 m/s (the landing keeps ArduPilot's descent speeds)
    "LOG_DISARMED": 0,
    "LOG_FILE_DSRMROT": 1,  # one dataflash log per flight, closed at disarm
    "SYSID_THISMAV": 1,
    "SERIAL0_PROTOCOL": 2,  # MAVLink 2 on the harness's port
    "SERIAL1_PROTOCOL": 2,  # and on the gateway's (its position fields are MAVLink 2 extensions)
}


def sitl_params(*, lag_s: float = PRECLAND["PLND_LAG"], extra: Mapping[str, float] | None = None) -> dict[str, float]:
    """Every parameter the harness sets: airframe, scripted-flight settings, precision landing.

    lag_s: `PLND_LAG` (s, 0..0.25). extra: further NAME -> value pairs, applied last.
    Raises ValueError for a lag out of range or a name that is not an ArduPilot parameter name.
    """
    if not (math.isfinite(lag_s) and 0.0 <= lag_s <= 0.25):
        raise ValueError(f"PLND_LAG must be 0..0.25 s, got {lag_s}")
    out = {**_AIRFRAME, **_SCRIPTED, **PRECLAND, "PLND_LAG": float(lag_s)}
    for name, value in (extra or {}).items():
        if not (name.isascii() and name.replace("_", "").isalnum() and name.upper() == name and 0 < len(name) <= 16):
            raise ValueError(f"{name!r} is not an ArduPilot parameter name (upper case, digits, _; at most 16)")
        if not math.isfinite(float(value)):
            raise ValueError(f"parameter {name}: value {value!r} is not finite")
        out[name] = float(value)
    return out


def write_param_file(path: str | Path, params: Mapping[str, float]) -> Path:
    """Writes `NAME VALUE` lines (ArduPilot's .parm format) and returns the path."""
    p = Path(path)
    lines = [f"{k} {float(v):g}" for k, v in params.items()]
    p.write_text("\n".join(lines) + "\n")
    return p
