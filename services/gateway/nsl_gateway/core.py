"""Pure core of the MAVLink gateway: no sockets, no zenoh, no pymavlink.

What it decides, from the newest proposal, upstream liveliness, autopilot telemetry and the time:

* whether a landing target may be forwarded to the autopilot (`Decision`), and if not, why;
* the MAV_STATE the companion computer reports in its HEARTBEAT;
* the LANDING_TARGET fields (`LandingTarget`) in the frame the autopilot expects.

Frames and conventions (docs/DESIGN.md#messages, `nsl_schemas.messages`):

* Bearings `angle_x` / `angle_y` are radians from the optical axis of a downward camera whose image
  top points to the vehicle's nose: `angle_x` positive to the right (body +y), `angle_y` positive
  down the image (body -x, behind the vehicle). This is ArduPilot's LANDING_TARGET convention with
  `PLND_ORIENT = 25` (down) and `PLND_YAW_ALIGN = 0`, and PX4's IR-LOCK convention with
  `LTEST_SENS_ROT = 2` (yaw 90).
* Body frame: FRD (x forward, y right, z down), metres. Local frame: NED, metres, origin the
  autopilot's EKF origin. Attitude: roll, pitch, yaw in radians, body-to-NED as Rz(yaw) Ry(pitch)
  Rx(roll).
* Times are integer nanoseconds on the gateway's clock (`time.time_ns()` in production, anything
  monotonic in tests).

What reaches the autopilot (docs/DESIGN.md#gateway): a proposal is held only if every number in it
is finite and in range and none of its stamps lies more than `max_clock_skew_s` ahead of the
gateway's clock (`check_proposal`); refusals are counted by reason and reported in the status. A
held proposal is forwarded until `produced_ns` + its lifetime (the TTL, shortened to the sender's
own validity window), and the status text reports the age that rule compares.

The MAVLink enum values used here are declared below, not imported from pymavlink, so that the core
stays free of it; `tests/gateway/test_core.py` checks them against pymavlink's dialect.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field, replace
from typing import Final, Literal

from nsl_schemas.dataflow import pipeline
from nsl_schemas.keys import STAGES
from nsl_schemas.messages import Attitude, GatewayStatus, Proposal, VehicleTelemetry

__all__ = [
    "MAV_FRAME_LOCAL_NED",
    "MAV_FRAME_BODY_FRD",
    "MAV_STATE_BOOT",
    "MAV_STATE_STANDBY",
    "MAV_STATE_ACTIVE",
    "MAV_STATE_CRITICAL",
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "MAV_AUTOPILOT_PX4",
    "MAV_AUTOPILOT_INVALID",
    "MAV_TYPE_ONBOARD_CONTROLLER",
    "MAV_COMP_ID_ONBOARD_COMPUTER",
    "MAV_SENSOR_ROTATION_PITCH_270",
    "LANDING_TARGET_TYPE_VISION_OTHER",
    "MAV_SEVERITY_CRITICAL",
    "MAV_SEVERITY_WARNING",
    "MAV_SEVERITY_NOTICE",
    "MAV_SEVERITY_INFO",
    "STATUSTEXT_MAX_CHARS",
    "DEFAULT_REQUIRED_STAGES",
    "AutopilotKind",
    "ReasonCode",
    "GatewayConfig",
    "Decision",
    "LandingTarget",
    "TelemetryTracker",
    "GatewayCore",
    "Ticker",
    "CoreCounters",
    "RejectReason",
    "REJECT_REASONS",
    "NO_DISTANCE",
    "check_proposal",
    "autopilot_from_heartbeat",
    "rotation_body_to_ned",
    "los_body_from_angles",
    "landing_target_from",
    "landing_target_from_anchor",
    "anchor_target_ned",
    "statustext_for",
]

# -- MAVLink enum values (common.xml) -------------------------------------------------------------
MAV_FRAME_LOCAL_NED: Final = 1
MAV_FRAME_BODY_FRD: Final = 12
MAV_STATE_BOOT: Final = 1
MAV_STATE_STANDBY: Final = 3
MAV_STATE_ACTIVE: Final = 4
MAV_STATE_CRITICAL: Final = 5
MAV_AUTOPILOT_ARDUPILOTMEGA: Final = 3
MAV_AUTOPILOT_INVALID: Final = 8
MAV_AUTOPILOT_PX4: Final = 12
MAV_TYPE_ONBOARD_CONTROLLER: Final = 18
MAV_COMP_ID_ONBOARD_COMPUTER: Final = 191
MAV_SENSOR_ROTATION_PITCH_270: Final = 25  # facing down
LANDING_TARGET_TYPE_VISION_OTHER: Final = 3
MAV_SEVERITY_CRITICAL: Final = 2
MAV_SEVERITY_WARNING: Final = 4
MAV_SEVERITY_NOTICE: Final = 5
MAV_SEVERITY_INFO: Final = 6
STATUSTEXT_MAX_CHARS: Final = 50  # one STATUSTEXT without chunking

DEFAULT_REQUIRED_STAGES: Final[tuple[str, ...]] = pipeline().requires("gateway")  # the pipeline definition

AutopilotKind = Literal["px4", "ardupilot", "unknown"]
ReasonCode = Literal[
    "forwarding",  # a valid proposal is being sent
    "upstream_lost",  # a required stage was alive and lost its liveliness token
    "waiting_upstream",  # a required stage has not been seen alive yet
    "no_proposal",  # nothing received yet
    "no_safe_site",  # the ranker says there is nowhere safe to land
    "mission_hold",  # the operator holds the mission: the ranker ranks but proposes no target
    "mission_aborted",  # the operator aborted the mission
    "expired",  # the newest proposal is past its TTL / validity window
    "unusable",  # the newest proposal carries no bearing to send
]
RejectReason = Literal["vehicle", "invalid", "future", "stale"]
REJECT_REASONS: Final[tuple[RejectReason, ...]] = ("vehicle", "invalid", "future", "stale")
NO_DISTANCE: Final = "no distance"  # Decision.warning: angles only, distance unknown to the gateway

_NS_PER_S: Final = 1_000_000_000


def _s_to_ns(seconds: float) -> int:
    return int(round(seconds * _NS_PER_S))


@dataclass(frozen=True, kw_only=True)
class GatewayConfig:
    """Gateway behaviour. Rates in Hz, durations in seconds."""

    vehicle: str = "uav0"
    ttl_s: float = 1.0  # a proposal is never forwarded longer than this after it was produced
    # how far ahead of the gateway's clock a proposal's stamps may be (clocks of different machines)
    max_clock_skew_s: float = 0.5
    target_rate_hz: float = 10.0
    heartbeat_rate_hz: float = 1.0
    required_stages: tuple[str, ...] = DEFAULT_REQUIRED_STAGES
    autopilot: Literal["auto", "px4", "ardupilot"] = "auto"  # "auto": from the autopilot's HEARTBEAT
    telemetry_max_age_s: float = 1.0  # older attitude / altitude is treated as unknown
    # Keep steering to the touchdown point already sent while each new proposal proves it clear:
    # its own clear disk (`clearance_m`) minus its distance from the held point still leaves this
    # much (m; e.g. the safe zone's 2 m disk). None (default): follow every proposal. Off because
    # a point held from high up was less precise than the ranker's own held site, re-anchored from
    # each frame (closed-loop suite, docs/RESULTS.md "What changed in the sixth session").
    hold_clearance_m: float | None = None

    def __post_init__(self) -> None:
        if not (self.ttl_s > 0 and math.isfinite(self.ttl_s)):
            raise ValueError(f"ttl_s must be positive, got {self.ttl_s}")
        if not (0 <= self.max_clock_skew_s and math.isfinite(self.max_clock_skew_s)):
            raise ValueError(f"max_clock_skew_s must be zero or positive, got {self.max_clock_skew_s}")
        if not self.target_rate_hz > 0:
            raise ValueError(f"target_rate_hz must be positive, got {self.target_rate_hz}")
        if not self.heartbeat_rate_hz > 0:
            raise ValueError(f"heartbeat_rate_hz must be positive, got {self.heartbeat_rate_hz}")
        if not self.telemetry_max_age_s > 0:
            raise ValueError(f"telemetry_max_age_s must be positive, got {self.telemetry_max_age_s}")
        if self.hold_clearance_m is not None and not (0 <= self.hold_clearance_m and math.isfinite(self.hold_clearance_m)):
            raise ValueError(f"hold_clearance_m must be zero or positive (or None: no hold), got {self.hold_clearance_m}")
        if self.autopilot not in ("auto", "px4", "ardupilot"):
            raise ValueError(f"autopilot must be auto, px4 or ardupilot, got {self.autopilot!r}")
        unknown = sorted(set(self.required_stages) - set(STAGES))
        if unknown:
            raise ValueError(f"unknown required stages {unknown}; known stages are {list(STAGES)}")


@dataclass(frozen=True, kw_only=True)
class Decision:
    """What the gateway does now and why.

    `key` identifies the state for change detection: two decisions with the same key are the same
    state even if their human-readable `reason` differs (e.g. an age that keeps growing).
    """

    code: ReasonCode
    reason: str
    mav_state: int
    proposal: Proposal | None = None
    stages: tuple[str, ...] = ()  # the stages a liveliness reason names
    warning: str = ""  # forwarding, but degraded: NO_DISTANCE
    age_s: float | None = None  # "expired": the proposal's age since production, as the expiry rule measures it
    lifetime_s: float | None = None  # "expired": the lifetime that age was compared with

    @property
    def forwarding(self) -> bool:
        return self.code == "forwarding"

    @property
    def state(self) -> str:
        return "forwarding" if self.forwarding else "holding"

    @property
    def key(self) -> tuple[str, tuple[str, ...], str]:
        return (self.code, self.stages, self.warning)


@dataclass(frozen=True, kw_only=True)
class LandingTarget:
    """The fields of one MAVLink LANDING_TARGET message (angles and sizes in rad, lengths in m)."""

    time_usec: int
    frame: int
    angle_x: float
    angle_y: float
    distance: float
    size_x: float
    size_y: float
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # w, x, y, z; target orientation unknown
    type: int = LANDING_TARGET_TYPE_VISION_OTHER
    position_valid: int = 0
    target_num: int = 0


def autopilot_from_heartbeat(autopilot: int) -> AutopilotKind | None:
    """The autopilot family a HEARTBEAT's `autopilot` field names; None for non-autopilots (GCS, companions)."""
    if autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return "ardupilot"
    if autopilot == MAV_AUTOPILOT_PX4:
        return "px4"
    if autopilot == MAV_AUTOPILOT_INVALID:
        return None
    return "unknown"


# -- geometry -------------------------------------------------------------------------------------


def rotation_body_to_ned(att: Attitude) -> tuple[tuple[float, float, float], ...]:
    """3x3 rotation matrix (rows) taking body FRD vectors to NED: Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr = math.cos(att.roll), math.sin(att.roll)
    cp, sp = math.cos(att.pitch), math.sin(att.pitch)
    cy, sy = math.cos(att.yaw), math.sin(att.yaw)
    return (
        (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
        (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
        (-sp, cp * sr, cp * cr),
    )


def _mul(r: tuple[tuple[float, float, float], ...], v: tuple[float, float, float]) -> tuple[float, float, float]:
    return (
        r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2],
        r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
        r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2],
    )


def los_body_from_angles(angle_x: float, angle_y: float) -> tuple[float, float, float]:
    """Unit line-of-sight vector in body FRD for camera bearings (rad), as ArduPilot builds it."""
    v = (-math.tan(angle_y), math.tan(angle_x), 1.0)
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    return (v[0] / n, v[1] / n, v[2] / n)


_MAX_BEARING: Final = math.pi / 2  # a bearing must be strictly inside this (the camera looks down)
_MIN_DOWN: Final = 1e-3  # a line of sight needs this much downward component to meet the ground
_MAX_INT: Final = 2**63  # stamps and ids are int64 on the wire


def _bearing(proposal: Proposal) -> tuple[float, float]:
    """(angle_x, angle_y) of `proposal`, rad; ValueError naming the frame when missing or not a bearing."""
    if proposal.angle_x is None or proposal.angle_y is None:
        raise ValueError(f"proposal of frame {proposal.frame_id} has no bearing (angle_x / angle_y)")
    for name, a in (("angle_x", proposal.angle_x), ("angle_y", proposal.angle_y)):
        if not (_finite(a) and abs(a) < _MAX_BEARING):
            raise ValueError(f"proposal of frame {proposal.frame_id}: {name} = {a!r} is not a bearing "
                             "(finite, |angle| < pi/2 rad)")
    return float(proposal.angle_x), float(proposal.angle_y)


def _finite(x: object) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _capture_usec(proposal: Proposal) -> int:
    return (proposal.stamp_ns or proposal.produced_ns) // 1000


def landing_target_from(
    proposal: Proposal,
    autopilot: AutopilotKind,
    *,
    altitude_m: float | None = None,
    attitude: Attitude | None = None,
    local_ned_m: tuple[float, float, float] | None = None,
) -> LandingTarget:
    """Map an 'ok' proposal (+ fresh telemetry) to LANDING_TARGET fields for `autopilot`.

    `altitude_m` is the height above ground (m), `attitude` the vehicle attitude, `local_ned_m` the
    vehicle's local NED position (m). The angle fields are always filled; the MAVLink 2 position
    fields (x, y, z, position_valid = 1) only when the ray through the touchdown bearing can be
    intersected with flat ground at `altitude_m` below the camera, which needs the attitude:

    * ArduPilot: frame MAV_FRAME_BODY_FRD, (x, y, z) the vector from the camera to the touchdown
      point in body FRD, `distance` its length (ArduPilot divides by it to get the line of sight).
    * PX4: frame MAV_FRAME_LOCAL_NED, (x, y, z) the touchdown point in local NED, which also needs
      `local_ned_m` (PX4 publishes it as `landing_target_pose.x_abs/y_abs/z_abs`).
    * unknown autopilot: angles only, frame MAV_FRAME_BODY_FRD.

    Without position fields `distance` is the proposal's own slant distance; a proposal without
    one is completed from telemetry: the ray to the ground plane with altitude and attitude, else
    `altitude_m` / cos(off-nadir angle of the bearing), which assumes a level vehicle. With
    neither it stays 0: the autopilot then needs its own rangefinder (ArduPilot drops the
    measurement silently without one), so `GatewayCore` reports it (`NO_DISTANCE`).

    `time_usec` is the frame's capture time: these angles are what the camera saw then.
    Raises ValueError (naming the frame) when the bearing is missing, not finite or not below the
    horizon of the camera (|angle| >= pi/2).
    """
    ax, ay = _bearing(proposal)
    size_x, size_y = proposal.size_rad if proposal.size_rad is not None else (0.0, 0.0)
    frame = MAV_FRAME_LOCAL_NED if autopilot == "px4" else MAV_FRAME_BODY_FRD
    given = proposal.distance_m
    distance = float(given) if given is not None and _finite(given) and given > 0 else 0.0
    target = LandingTarget(
        time_usec=_capture_usec(proposal),
        frame=frame,
        angle_x=ax,
        angle_y=ay,
        distance=distance,
        size_x=float(size_x),
        size_y=float(size_y),
    )
    if altitude_m is None or not _finite(altitude_m) or altitude_m <= 0:
        return target
    u_body = los_body_from_angles(ax, ay)
    if attitude is None:
        # level assumption: u_body z is the cosine of the bearing's off-nadir angle
        return target if distance > 0 or u_body[2] < _MIN_DOWN else replace(target, distance=altitude_m / u_body[2])
    u_ned = _mul(rotation_body_to_ned(attitude), u_body)
    if u_ned[2] < _MIN_DOWN:  # ray at or above the horizon: it never meets the ground
        return target
    rng = altitude_m / u_ned[2]
    if autopilot == "unknown" or (autopilot == "px4" and local_ned_m is None):
        return target if distance > 0 else replace(target, distance=float(rng))
    if autopilot == "ardupilot":
        x, y, z = (rng * c for c in u_body)
    else:
        assert local_ned_m is not None
        x, y, z = (p + rng * c for p, c in zip(local_ned_m, u_ned, strict=True))
    return replace(target, x=float(x), y=float(y), z=float(z), distance=float(rng), position_valid=1)


def _mul_t(r: tuple[tuple[float, float, float], ...], v: tuple[float, float, float]) -> tuple[float, float, float]:
    """r transposed times v: NED back to body for a rotation matrix r."""
    return (
        r[0][0] * v[0] + r[1][0] * v[1] + r[2][0] * v[2],
        r[0][1] * v[0] + r[1][1] * v[1] + r[2][1] * v[2],
        r[0][2] * v[0] + r[1][2] * v[1] + r[2][2] * v[2],
    )


def anchor_target_ned(angle_x: float, angle_y: float, *, altitude_m: float, attitude: Attitude,
                      local_ned_m: tuple[float, float, float]) -> tuple[float, float, float] | None:
    """The touchdown point in local NED (m), from camera bearings (rad) and the vehicle state at capture.

    Intersects the line of sight with flat ground `altitude_m` below the camera; None when the ray
    does not reach the ground.
    """
    if not (_finite(altitude_m) and altitude_m > 0):
        return None
    u_ned = _mul(rotation_body_to_ned(attitude), los_body_from_angles(angle_x, angle_y))
    if u_ned[2] < _MIN_DOWN:
        return None
    rng = altitude_m / u_ned[2]
    return (local_ned_m[0] + rng * u_ned[0], local_ned_m[1] + rng * u_ned[1], local_ned_m[2] + rng * u_ned[2])


def landing_target_from_anchor(proposal: Proposal, autopilot: AutopilotKind, target_ned: tuple[float, float, float], *,
                               attitude: Attitude, local_ned_m: tuple[float, float, float],
                               state_ns: int | None = None) -> LandingTarget | None:
    """LANDING_TARGET for a touchdown point fixed in local NED, seen from the vehicle state `attitude`, `local_ned_m`.

    The gateway repeats a proposal at `target_rate_hz` for up to a TTL; re-projecting its
    ground point keeps the repeats true while the vehicle moves and turns. Angles and (for
    ArduPilot) the body FRD vector are recomputed; PX4 gets the fixed point itself. `time_usec` is
    `state_ns` // 1000, the time of the telemetry the state comes from (default: the capture time):
    the autopilot takes each repeat as the new measurement it is (ArduPilot ignores one whose time
    equals the last one's). None when the point is not below the camera (the caller then falls
    back to the proposal's own bearing).
    """
    v_ned = tuple(t - p for t, p in zip(target_ned, local_ned_m, strict=True))
    v_body = _mul_t(rotation_body_to_ned(attitude), v_ned)  # type: ignore[arg-type]
    if not all(math.isfinite(c) for c in v_body) or v_body[2] < _MIN_DOWN:
        return None
    rng = math.sqrt(v_body[0] ** 2 + v_body[1] ** 2 + v_body[2] ** 2)
    size_x, size_y = proposal.size_rad if proposal.size_rad is not None else (0.0, 0.0)
    xyz = v_body if autopilot == "ardupilot" else target_ned
    return LandingTarget(
        time_usec=state_ns // 1000 if state_ns is not None else _capture_usec(proposal),
        frame=MAV_FRAME_LOCAL_NED if autopilot == "px4" else MAV_FRAME_BODY_FRD,
        angle_x=math.atan2(v_body[1], v_body[2]),
        angle_y=math.atan2(-v_body[0], v_body[2]),
        distance=float(rng),
        size_x=float(size_x),
        size_y=float(size_y),
        x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]),
        position_valid=1,
    )


# -- telemetry ------------------------------------------------------------------------------------


@dataclass
class _Sample:
    value: object
    t_ns: int


class TelemetryTracker:
    """Autopilot telemetry with the time each piece arrived, and a short history of it.

    Fed by the link shell from ATTITUDE, GLOBAL_POSITION_INT, LOCAL_POSITION_NED and
    DISTANCE_SENSOR (already converted to SI units). `*_now(t)` give the newest value when it is
    at most `max_age_s` old; `*_at(t)` the sample nearest to an earlier time `t` (a frame's capture
    time) within `max_age_s`, from the last `history_s` seconds. Anything else is unknown (None).
    """

    def __init__(self, max_age_s: float = 1.0, history_s: float = 3.0) -> None:
        self.max_age_ns = _s_to_ns(max_age_s)
        self.history_ns = _s_to_ns(history_s)
        self._h: dict[str, collections.deque[_Sample]] = {}
        self.updates = 0

    def _put(self, name: str, value: object, t_ns: int) -> None:
        h = self._h.setdefault(name, collections.deque())
        h.append(_Sample(value, t_ns))
        while h and t_ns - h[0].t_ns > self.history_ns:
            h.popleft()
        self.updates += 1

    def _get(self, name: str, now_ns: int) -> object | None:
        s = self._sample(name, now_ns)
        return None if s is None else s.value

    def _sample(self, name: str, now_ns: int) -> _Sample | None:
        h = self._h.get(name)
        if not h or now_ns - h[-1].t_ns > self.max_age_ns:
            return None
        return h[-1]

    def _at(self, name: str, t_ns: int) -> object | None:
        h = self._h.get(name)
        if not h:
            return None
        best = min(h, key=lambda s: abs(s.t_ns - t_ns))
        return best.value if abs(best.t_ns - t_ns) <= self.max_age_ns else None

    def attitude(self, roll: float, pitch: float, yaw: float, t_ns: int) -> None:
        """ATTITUDE: radians."""
        if all(math.isfinite(v) for v in (roll, pitch, yaw)):
            self._put("attitude", Attitude(roll=roll, pitch=pitch, yaw=yaw), t_ns)

    def global_position(self, lat_deg: float | None, lon_deg: float | None, alt_msl_m: float,
                        relative_alt_m: float, t_ns: int) -> None:
        """GLOBAL_POSITION_INT converted to degrees / metres; lat = lon = None when there is no fix."""
        if lat_deg is not None and lon_deg is not None:
            self._put("latlon", (lat_deg, lon_deg), t_ns)
        if math.isfinite(alt_msl_m):
            self._put("alt_msl", alt_msl_m, t_ns)
        if math.isfinite(relative_alt_m):
            self._put("relative_alt", relative_alt_m, t_ns)

    def local_position(self, x: float, y: float, z: float, t_ns: int) -> None:
        """LOCAL_POSITION_NED: metres from the EKF origin."""
        if all(math.isfinite(v) for v in (x, y, z)):
            self._put("local_ned", (x, y, z), t_ns)

    def distance_sensor(self, current_m: float, min_m: float, max_m: float, orientation: int,
                        t_ns: int, *, signal_quality: int = 0) -> bool:
        """DISTANCE_SENSOR in metres. Only a downward sensor reading inside its range counts.

        `signal_quality` follows MAVLink: 0 unknown, 1 invalid, 2..100 quality. Returns whether the
        reading was used.
        """
        if orientation != MAV_SENSOR_ROTATION_PITCH_270 or signal_quality == 1:
            return False
        if not (math.isfinite(current_m) and min_m <= current_m <= max_m and current_m > 0):
            return False
        self._put("rangefinder", current_m, t_ns)
        return True

    @staticmethod
    def _height(rf: object, rel: object, att: Attitude | None) -> float | None:
        if isinstance(rf, float):
            # the rangefinder measures along body z; the height is its NED-down component
            return rf * math.cos(att.roll) * math.cos(att.pitch) if att is not None else rf
        return rel if isinstance(rel, float) and rel > 0 else None

    def attitude_now(self, now_ns: int) -> Attitude | None:
        a = self._get("attitude", now_ns)
        return a if isinstance(a, Attitude) else None

    def local_ned_now(self, now_ns: int) -> tuple[float, float, float] | None:
        v = self._get("local_ned", now_ns)
        return v if isinstance(v, tuple) else None

    def pose_now(self, now_ns: int) -> tuple[Attitude, tuple[float, float, float], int] | None:
        """(attitude, local NED position in m, the newer of the two samples' arrival times in ns); None unless both fresh."""
        a, p = self._sample("attitude", now_ns), self._sample("local_ned", now_ns)
        if a is None or p is None or not isinstance(a.value, Attitude) or not isinstance(p.value, tuple):
            return None
        return a.value, p.value, max(a.t_ns, p.t_ns)

    def altitude_now(self, now_ns: int) -> float | None:
        """Height above ground (m): the downward rangefinder corrected for tilt, else relative altitude."""
        return self._height(self._get("rangefinder", now_ns), self._get("relative_alt", now_ns), self.attitude_now(now_ns))

    def attitude_at(self, t_ns: int) -> Attitude | None:
        a = self._at("attitude", t_ns)
        return a if isinstance(a, Attitude) else None

    def local_ned_at(self, t_ns: int) -> tuple[float, float, float] | None:
        v = self._at("local_ned", t_ns)
        return v if isinstance(v, tuple) else None

    def altitude_at(self, t_ns: int) -> float | None:
        return self._height(self._at("rangefinder", t_ns), self._at("relative_alt", t_ns), self.attitude_at(t_ns))

    def newest_ns(self) -> int:
        return max((h[-1].t_ns for h in self._h.values() if h), default=0)

    def message(self, vehicle: str, now_ns: int) -> VehicleTelemetry:
        """A VehicleTelemetry holding only what is fresh at `now_ns`; `stamp_ns` = newest sample time."""
        latlon = self._get("latlon", now_ns)
        alt_msl = self._get("alt_msl", now_ns)
        rel = self._get("relative_alt", now_ns)
        rf = self._get("rangefinder", now_ns)
        return VehicleTelemetry(
            vehicle=vehicle,
            stamp_ns=self.newest_ns(),
            produced_ns=now_ns,
            altitude_m=self.altitude_now(now_ns),
            attitude=self.attitude_now(now_ns),
            lat_deg=latlon[0] if isinstance(latlon, tuple) else None,
            lon_deg=latlon[1] if isinstance(latlon, tuple) else None,
            alt_msl_m=alt_msl if isinstance(alt_msl, float) else None,
            relative_alt_m=rel if isinstance(rel, float) else None,
            local_ned_m=self.local_ned_now(now_ns),
            rangefinder_m=rf if isinstance(rf, float) else None,
        )


# -- the state machine ----------------------------------------------------------------------------


def check_proposal(proposal: Proposal, now_ns: int, *, max_clock_skew_ns: int) -> tuple[RejectReason, str] | None:
    """Why `proposal` must not reach the autopilot at `now_ns` (gateway clock), or None when it is sane.

    "invalid": a number that is not finite or out of range (bearings |angle| < pi/2 rad, pixel
    points and offsets finite, `distance_m` > 0, `size_rad` in [0, pi), `clearance_m` >= 0, stamps
    and ids in [0, 2**63)) or a capture stamp more than the skew after `produced_ns`. "future":
    `produced_ns` or `stamp_ns` more than `max_clock_skew_ns` ahead of `now_ns`. The text is one
    line naming the frame and the field.
    """
    f = proposal.frame_id if isinstance(proposal.frame_id, int) else -1

    def bad(what: str) -> tuple[RejectReason, str]:
        return "invalid", f"frame {f}: {what}"

    for name in ("frame_id", "stamp_ns", "produced_ns", "valid_until_ns"):
        v = getattr(proposal, name)
        if not (isinstance(v, int) and not isinstance(v, bool) and 0 <= v < _MAX_INT):
            return bad(f"{name} = {v!r} is not a stamp / id in [0, 2**63)")
    rid = proposal.region_id
    if rid is not None and not (isinstance(rid, int) and 0 <= rid < _MAX_INT):
        return bad(f"region_id = {rid!r} is not an id")
    for name in ("angle_x", "angle_y"):
        a = getattr(proposal, name)
        if a is not None and not (_finite(a) and abs(a) < _MAX_BEARING):
            return bad(f"{name} = {a!r} is not a bearing (finite, |angle| < pi/2 rad)")
    for name in ("touchdown_px", "offset_m"):
        v = getattr(proposal, name)
        if v is not None and not all(_finite(c) for c in v):
            return bad(f"{name} = {v!r} is not finite")
    if proposal.distance_m is not None and not (_finite(proposal.distance_m) and proposal.distance_m > 0):
        return bad(f"distance_m = {proposal.distance_m!r} is not a positive distance (None when unknown)")
    if proposal.size_rad is not None and not all(_finite(c) and 0 <= c < math.pi for c in proposal.size_rad):
        return bad(f"size_rad = {proposal.size_rad!r} is not an angular size in [0, pi)")
    if proposal.clearance_m is not None and not (_finite(proposal.clearance_m) and proposal.clearance_m >= 0):
        return bad(f"clearance_m = {proposal.clearance_m!r} is not a clearance >= 0")
    if not _finite(proposal.score):
        return bad(f"score = {proposal.score!r} is not finite")
    if proposal.stamp_ns > proposal.produced_ns + max_clock_skew_ns:
        after_s = (proposal.stamp_ns - proposal.produced_ns) / _NS_PER_S
        return bad(f"captured (stamp_ns) {after_s:.3f} s after it was produced")
    for name in ("produced_ns", "stamp_ns"):
        ahead = getattr(proposal, name) - now_ns
        if ahead > max_clock_skew_ns:
            return "future", (f"frame {f}: {name} is {ahead / _NS_PER_S:.3f} s ahead of the gateway's clock "
                              f"(max skew {max_clock_skew_ns / _NS_PER_S:g} s)")
    return None


@dataclass
class CoreCounters:
    proposals: int = 0  # accepted
    rejected_vehicle: int = 0  # for another vehicle
    rejected_invalid: int = 0  # a number not finite / out of range (check_proposal)
    rejected_future: int = 0  # stamped beyond the clock-skew bound ahead of the gateway's clock
    rejected_stale: int = 0  # older than the one held
    state_changes: int = 0
    targets_without_distance: int = 0  # LANDING_TARGETs built with distance 0 (NO_DISTANCE)
    held: int = 0  # proposals whose own point was replaced by the held touchdown point (still proven clear)
    hold_released: int = 0  # proposals that moved the held point (it was no longer proven clear)
    last_rejected: str = ""  # "<reason>: <what>" of the last refused proposal

    def reject(self, reason: RejectReason, text: str) -> None:
        setattr(self, f"rejected_{reason}", getattr(self, f"rejected_{reason}") + 1)
        self.last_rejected = f"{reason}: {text}"

    def rejected(self) -> dict[str, int]:
        """Refused proposals by reason ("vehicle", "invalid", "future", "stale")."""
        return {r: getattr(self, f"rejected_{r}") for r in REJECT_REASONS}


_NO_DISTANCE_TEXT: Final = ("angles only, no distance (no altitude telemetry and none in the proposal): "
                            "the autopilot must range the target itself")


class GatewayCore:
    """Forwarding decision and LANDING_TARGET mapping, driven by explicit times.

    Use: `on_proposal`, `on_liveliness`, `on_autopilot` (and `telemetry`) as events arrive, then
    `decide(now_ns)`; `landing_target(decision, now_ns)` gives the message to send while forwarding.
    """

    def __init__(self, config: GatewayConfig | None = None) -> None:
        self.config = config or GatewayConfig()
        self.ttl_ns = _s_to_ns(self.config.ttl_s)
        self.skew_ns = _s_to_ns(self.config.max_clock_skew_s)
        self.telemetry = TelemetryTracker(self.config.telemetry_max_age_s)
        self.counters = CoreCounters()
        self._proposal: Proposal | None = None
        self._lifetime_ns = 0
        self._alive: set[str] = set()
        self._seen: set[str] = set()
        self.detected_autopilot: AutopilotKind | None = None
        self._last_key: tuple[str, tuple[str, ...], str] | None = None
        # the held proposal's touchdown point in local NED, fixed once from the state at capture
        self._anchor: tuple[tuple[int, int], tuple[float, float, float] | None] | None = None
        # the touchdown point being steered to across proposals (`_hold`): (frame it came from, local NED)
        self._held: tuple[int, tuple[float, float, float]] | None = None
        self._hold_text = ""  # "; touchdown of frame 330 held ..." while the anchor is a held one

    # events
    def on_proposal(self, proposal: Proposal, received_ns: int) -> bool:
        """Hold `proposal` as the newest one; False (and counted by reason) when it is refused.

        Refused: for another vehicle; `check_proposal` fails at `received_ns` (a number not
        finite or out of range, a stamp more than `max_clock_skew_s` ahead of the gateway's clock);
        or produced before the one held. A refused proposal never replaces the one held, so one
        stamped in the future cannot lock out the real ones that follow it.

        Its lifetime counts from `produced_ns`: the TTL, shortened to the sender's own window
        `valid_until_ns - stamp_ns` when it sets `valid_until_ns` (the ranker's is measured from
        capture; counting it from production keeps a pipeline's latency from eating it). As
        `produced_ns` is at most the skew ahead of arrival, nothing is forwarded longer than
        TTL + skew after it arrived.
        """
        c = self.counters
        if proposal.vehicle != self.config.vehicle:
            c.reject("vehicle", f"frame {proposal.frame_id} is for vehicle {str(proposal.vehicle)[:64]!r}, "
                                f"not {self.config.vehicle!r}")
            return False
        problem = check_proposal(proposal, received_ns, max_clock_skew_ns=self.skew_ns)
        if problem is not None:
            c.reject(*problem)
            return False
        held = self._proposal
        if held is not None and proposal.produced_ns < held.produced_ns:
            before_s = (held.produced_ns - proposal.produced_ns) / _NS_PER_S
            c.reject("stale", f"frame {proposal.frame_id} was produced {before_s:.3f} s before frame {held.frame_id} held")
            return False
        lifetime = self.ttl_ns
        if proposal.valid_until_ns > 0:
            lifetime = min(lifetime, proposal.valid_until_ns - (proposal.stamp_ns or proposal.produced_ns))
        self._proposal = proposal
        self._lifetime_ns = lifetime
        if proposal.status == "aborted":
            self._held = None  # the operator's abort: whatever comes next starts afresh
        c.proposals += 1
        return True

    def on_liveliness(self, stage: str, alive: bool) -> None:
        """A liveliness token of `stage` appeared (alive=True) or vanished."""
        if alive:
            self._alive.add(stage)
            self._seen.add(stage)
        else:
            self._alive.discard(stage)

    def on_autopilot(self, kind: AutopilotKind) -> None:
        """The autopilot's own HEARTBEAT said which family it is."""
        self.detected_autopilot = kind

    @property
    def autopilot(self) -> AutopilotKind:
        """The frame convention in use: config wins over the HEARTBEAT; unknown until either says."""
        if self.config.autopilot != "auto":
            return self.config.autopilot
        return self.detected_autopilot or "unknown"

    @property
    def proposal(self) -> Proposal | None:
        return self._proposal

    @property
    def alive(self) -> frozenset[str]:
        return frozenset(self._alive)

    def age_ns(self, now_ns: int) -> int | None:
        """The held proposal's age at `now_ns` since it was produced: what the expiry rule compares."""
        return None if self._proposal is None else now_ns - self._proposal.produced_ns

    # decisions
    def decide(self, now_ns: int) -> Decision:
        """The decision at `now_ns`, most severe reason first."""
        required = self.config.required_stages
        lost = tuple(s for s in required if s in self._seen and s not in self._alive)
        if lost:
            return Decision(code="upstream_lost", reason=f"upstream lost: {','.join(lost)}",
                            mav_state=MAV_STATE_CRITICAL, stages=lost)
        waiting = tuple(s for s in required if s not in self._seen)
        if waiting:
            return Decision(code="waiting_upstream", reason=f"waiting for upstream: {','.join(waiting)}",
                            mav_state=MAV_STATE_STANDBY, stages=waiting)
        p = self._proposal
        if p is None:
            return Decision(code="no_proposal", reason="no proposal received", mav_state=MAV_STATE_STANDBY)
        age = now_ns - p.produced_ns
        if age >= self._lifetime_ns:
            age_s, life_s = age / _NS_PER_S, self._lifetime_ns / _NS_PER_S
            return Decision(code="expired",
                            reason=f"proposal of frame {p.frame_id} expired: {age_s:.2f} s since it was produced, "
                                   f"lifetime {life_s:.2f} s (ttl {self.config.ttl_s:g} s)",
                            mav_state=MAV_STATE_STANDBY, proposal=p, age_s=age_s, lifetime_s=life_s)
        if p.status in ("hold", "aborted"):  # the operator's hold / abort (docs/DESIGN.md#ranking)
            return Decision(code="mission_hold" if p.status == "hold" else "mission_aborted",
                            reason=f"mission {p.mission} {p.status} by the operator (seq {p.mission_seq})",
                            mav_state=MAV_STATE_STANDBY, proposal=p)
        if p.status != "ok":
            return Decision(code="no_safe_site", reason="ranker reports no safe site",
                            mav_state=MAV_STATE_STANDBY, proposal=p)
        if p.angle_x is None or p.angle_y is None:
            return Decision(code="unusable", reason=f"proposal of frame {p.frame_id} has no bearing",
                            mav_state=MAV_STATE_STANDBY, proposal=p)
        target = self._target(p, now_ns)
        reason = f"region {p.region_id} score {p.score:.2f} frame {p.frame_id}{self._hold_text}"
        if target is None or target.distance > 0:
            return Decision(code="forwarding", reason=reason, mav_state=MAV_STATE_ACTIVE, proposal=p)
        return Decision(code="forwarding", reason=f"{reason}; {_NO_DISTANCE_TEXT}", mav_state=MAV_STATE_ACTIVE,
                        proposal=p, warning=NO_DISTANCE)

    def changed(self, decision: Decision) -> bool:
        """True the first time and whenever `decision.key` differs from the previous call's."""
        if decision.key == self._last_key:
            return False
        self._last_key = decision.key
        self.counters.state_changes += 1
        return True

    def landing_target(self, decision: Decision, now_ns: int) -> LandingTarget | None:
        """The LANDING_TARGET to send now, or None when the decision is to hold.

        With local position, attitude and altitude known both at the frame's capture time and
        now, the touchdown point is fixed in local NED once and re-projected into the current
        state on every send (`landing_target_from_anchor`), stamped with the time of the telemetry
        used; otherwise the proposal's own bearing goes out with whatever fresh telemetry allows
        (`landing_target_from`), stamped with the capture time. A distance the gateway cannot know
        goes out as 0 and is counted (`targets_without_distance`); `decide` reports it.
        """
        if not decision.forwarding or decision.proposal is None:
            return None
        target = self._target(decision.proposal, now_ns)
        if target is not None and target.distance <= 0:
            self.counters.targets_without_distance += 1
        return target

    def _target(self, p: Proposal, now_ns: int) -> LandingTarget | None:
        if p.angle_x is None or p.angle_y is None:
            return None
        t = self.telemetry
        key = (p.frame_id, p.produced_ns)
        if self._anchor is None or self._anchor[0] != key:
            self._anchor = (key, self._hold(p, self._anchor_for(p)))
        target_ned = self._anchor[1]
        pose = t.pose_now(now_ns)
        if target_ned is not None and pose is not None:
            att, pos, state_ns = pose
            lt = landing_target_from_anchor(p, self.autopilot, target_ned, attitude=att, local_ned_m=pos,
                                            state_ns=state_ns)
            if lt is not None:
                # an unknown autopilot gets angles only: its frame convention is not known
                return lt if self.autopilot != "unknown" else replace(lt, x=0.0, y=0.0, z=0.0, position_valid=0)
        return landing_target_from(p, self.autopilot, altitude_m=t.altitude_now(now_ns),
                                   attitude=t.attitude_now(now_ns), local_ned_m=t.local_ned_now(now_ns))

    def _hold(self, p: Proposal, own: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        """The point to steer to for proposal `p`, whose own touchdown point is `own` (local NED m).

        The ranker re-chooses its point every frame, and on a surface wider than the view that point
        moves with the camera: a descending vehicle would chase it. So the point already sent is
        kept while `p` proves it clear: every pixel within `clearance_m` of `p`'s point is clear,
        hence the held point, `d` m away, is clear for at least `clearance_m - d`; kept while that
        is >= `hold_clearance_m`. Otherwise `p`'s own point becomes the held one.
        """
        need = self.config.hold_clearance_m
        held = self._held
        self._hold_text = ""
        if own is None:
            self._held = None
            return own
        if need is not None and held is not None and p.clearance_m is not None:
            d = math.hypot(own[0] - held[1][0], own[1] - held[1][1])
            if p.clearance_m - d >= need:
                self.counters.held += 1
                self._hold_text = (f"; touchdown of frame {held[0]} held, {d:.1f} m off, "
                                   f"{p.clearance_m - d:.1f} m clear")
                return held[1]
            self.counters.hold_released += 1
        self._held = (p.frame_id, own)
        return own

    def held_target_ned(self) -> tuple[float, float, float] | None:
        """The touchdown point (local NED m) being steered to (held or the newest proposal's), None before one."""
        return None if self._held is None else self._held[1]

    def _anchor_for(self, p: Proposal) -> tuple[float, float, float] | None:
        t, at = self.telemetry, p.stamp_ns or p.produced_ns
        att, pos, alt = t.attitude_at(at), t.local_ned_at(at), t.altitude_at(at)
        if p.angle_x is None or p.angle_y is None or att is None or pos is None or alt is None:
            return None
        return anchor_target_ned(p.angle_x, p.angle_y, altitude_m=alt, attitude=att, local_ned_m=pos)

    def status(self, decision: Decision, now_ns: int, *, link: str = "", targets_sent: int = 0) -> GatewayStatus:
        """The `nsl/{v}/gateway/status` message for `decision`, with the refused proposals by reason."""
        p = decision.proposal or self._proposal
        return GatewayStatus(
            vehicle=self.config.vehicle,
            frame_id=p.frame_id if p is not None else 0,
            stamp_ns=p.stamp_ns if p is not None else 0,
            produced_ns=now_ns,
            state=decision.state,
            reason=f"{decision.code}: {decision.reason}",
            forwarding=decision.forwarding,
            autopilot=self.autopilot,
            link=link,
            targets_sent=targets_sent,
            last_proposal_frame=p.frame_id if p is not None else None,
            rejected=self.counters.rejected(),
            last_rejected=self.counters.last_rejected,
        )


def statustext_for(decision: Decision) -> tuple[int, str]:
    """(MAV_SEVERITY, text of at most 50 characters) announcing `decision` to the autopilot."""
    p = decision.proposal
    if decision.forwarding and decision.warning == NO_DISTANCE and p is not None:
        severity, text = MAV_SEVERITY_WARNING, f"NSL fwd, no distance: region {p.region_id} frame {p.frame_id}"
    elif decision.forwarding:
        severity, text = MAV_SEVERITY_INFO, f"NSL fwd: {decision.reason}"
    elif decision.code == "upstream_lost":
        severity, text = MAV_SEVERITY_CRITICAL, f"NSL hold: {decision.reason}"
    elif decision.code == "expired" and decision.age_s is not None and decision.lifetime_s is not None:
        severity = MAV_SEVERITY_NOTICE
        text = f"NSL hold: proposal expired, {decision.age_s:.2f} s old (max {decision.lifetime_s:.2f})"
    else:
        short = {"expired": "proposal expired", "unusable": "proposal has no bearing"}.get(decision.code, decision.reason)
        severity, text = MAV_SEVERITY_NOTICE, f"NSL hold: {short}"
    return severity, text[:STATUSTEXT_MAX_CHARS]


@dataclass
class Ticker:
    """Fixed-rate schedule on an explicit clock: `due(now)` is True once per period, without bursts."""

    rate_hz: float
    _next_ns: int | None = field(default=None, init=False)

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {self.rate_hz}")
        self.period_ns = _s_to_ns(1.0 / self.rate_hz)

    def reset(self, now_ns: int) -> None:
        """Make the next `due` fire at `now_ns`."""
        self._next_ns = now_ns

    def due(self, now_ns: int) -> bool:
        if self._next_ns is None:
            self._next_ns = now_ns
        if now_ns < self._next_ns:
            return False
        # keep the phase (stable mean rate) but never catch up on missed periods in a burst
        self._next_ns += self.period_ns
        if self._next_ns <= now_ns:
            self._next_ns = now_ns + self.period_ns
        return True

    def next_ns(self) -> int | None:
        return self._next_ns
