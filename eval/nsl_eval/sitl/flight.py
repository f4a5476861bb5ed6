"""One closed-loop flight: ArduCopter SITL, a camera rendering the scenario's world from its live
pose, the in-process pipeline, and the real gateway on SITL's second serial port.

    result = fly(FlightConfig(index=7))      # one flight, in its own network namespace
    doc = fly_suite([...configs...])         # several, one after another, with the table's summary

Per flight (all clocks `time.time_ns()`, one process):

1. SITL boots with `params.sitl_params()` and home at the world point under the approach's
   first frame, heading the final frame's yaw (`geometry.WorldFrame`).
2. The harness's control link (serial 0) streams ATTITUDE and LOCAL_POSITION_NED at 20 Hz,
   sets GUIDED, arms, takes off to the first frame's altitude and flies to the final frame's
   pose (the open-loop approach's end).
3. Meanwhile the camera loop renders the world (`nsl_sim.scenario.SceneView`) from the newest
   pose and attitude, runs `nsl_pipeline.Pipeline` on the frame and hands each proposal to the
   gateway (`nsl_gateway.GatewayLink` over `MavlinkLink("tcp:127.0.0.1:5762")`), which
   forwards LANDING_TARGETs at its target rate, re-projected from its own telemetry.
4. After hovering there `settle_s` with `min_proposals` proposals, the harness switches to LAND;
   ArduPilot's precision landing steers onto the target. Touchdown is the position when SITL
   reports the vehicle landed (EXTENDED_SYS_STATE), and the flight ends when it disarms.

The result: touchdown on the ground (world m), whether it is in the safe zone by the open-loop
SIL's check (`geometry.touchdown_safe`), the open-loop result of the same scenario, the horizontal
error (m) to the last proposed point (the one the autopilot was steering to at touchdown) and to
the one held when LAND was switched on, the time from LAND to touchdown (s), the gateway's and the
pipeline's counts and the dataflash log's precision-landing check (`report.precland_log`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import queue
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .geometry import WorldFrame, ground_xy, touchdown_safe, touchdown_safe_at
from .params import sitl_params, write_param_file
from .process import SERIAL0_PORT, SERIAL1_PORT, SitlError, SitlProcess, find_binary, isolated_command

__all__ = ["FlightConfig", "fly", "fly_suite", "run_flight"]

COPTER_GUIDED = 4  # ArduCopter custom modes
COPTER_LAND = 9
MAV_LANDED_STATE_ON_GROUND = 1
_POSE_HZ = 20.0


@dataclass(frozen=True)
class FlightConfig:
    """One closed-loop flight. Times in seconds, rates in Hz, size (H, W) px.

    validity_s: the ranker's proposal validity and the gateway's TTL (1.0 = as shipped); a
    pipeline slower than that leaves gaps in the target stream. perception: "model" (the shipped
    segmenter) or "gt" (the simulator's labels). isolate: run in a private network namespace
    (`process.isolated_command`); off only where the caller already is in one.
    """

    suite: str = "sil"
    index: int = 7
    run: int = 0
    binary: str | None = None
    perception: str = "model"
    size: tuple[int, int] = (480, 640)
    validity_s: float = 1.0
    lag_s: float = 0.03
    speedup: float = 1.0
    target_rate_hz: float = 10.0
    settle_s: float = 3.0
    min_proposals: int = 3
    timeout_s: float = 300.0
    isolate: bool = True
    keep_dir: str | None = None
    plot: str | None = None
    open_loop: bool = True
    open_loop_doc: str | None = None  # an `nsl eval sil` result to read the open-loop verdict from
    missions: str | None = None  # a ranker config merged over the shipped missions.yaml (`RankerConfig.load`)
    gateway_hold_m: float | None = None  # the gateway's `hold_clearance_m` (None, as shipped: follow every proposal)

    def validate(self) -> None:
        if self.perception not in ("model", "gt"):
            raise ValueError(f"perception must be model or gt, got {self.perception!r}")
        if not (0.1 <= self.validity_s <= 10.0):
            raise ValueError(f"validity must be 0.1..10 s, got {self.validity_s}")
        if not (0.5 <= self.speedup <= 10.0):
            raise ValueError(f"speedup must be 0.5..10, got {self.speedup}")
        if not (1.0 <= self.target_rate_hz <= 50.0):
            raise ValueError(f"target rate must be 1..50 Hz, got {self.target_rate_hz}")
        if not (30.0 <= self.timeout_s <= 3600.0):
            raise ValueError(f"timeout must be 30..3600 s, got {self.timeout_s}")
        if self.min_proposals < 0 or self.settle_s < 0:
            raise ValueError("settle time and proposal count must be >= 0")
        sitl_params(lag_s=self.lag_s)
        if self.gateway_hold_m is not None and not (0 <= self.gateway_hold_m < float("inf")):
            raise ValueError(f"gateway hold must be a clearance of 0 m or more, got {self.gateway_hold_m}")
        if self.missions is not None:
            from nsl_ranker import RankerConfig

            RankerConfig.load(self.missions)  # ConfigError (a ValueError) names the file and key


# ------------------------------------------------------------------------------ the vehicle link
@dataclass
class _State:
    ned: tuple[float, float, float] | None = None
    ned_ns: int = 0
    att: tuple[float, float, float] | None = None
    att_ns: int = 0
    armed: bool = False
    mode: int = -1
    landed_state: int = 0
    heartbeat_ns: int = 0
    texts: list[tuple[float, str]] = field(default_factory=list)
    landing_targets_seen: int = 0  # the gateway's LANDING_TARGETs as routed to this port by ArduPilot


class Vehicle:
    """The harness's own MAVLink link to SITL's serial 0 (as a ground station, system 255).

    `pump()` reads what arrived (call it often, from one thread); `pose()` may be called from any
    thread and gives the newest (local NED m, (roll, pitch, yaw) rad, arrival ns of the newer).
    """

    def __init__(self, port: int = SERIAL0_PORT) -> None:
        from pymavlink import mavutil
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        self._m = mavlink2
        self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255, source_component=190,
                                               retries=10)
        self.conn.mav = mavlink2.MAVLink(self.conn, srcSystem=255, srcComponent=190)
        self.conn.mav.robust_parsing = True
        self.conn.WIRE_PROTOCOL_VERSION = "2.0"
        self.state = _State()
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._hb_next = 0.0
        self.track: list[tuple[float, float, float, float]] = []  # (t s since start, n, e, d)

    def pump(self) -> None:
        now = time.monotonic()
        if now >= self._hb_next:
            self._hb_next = now + 1.0
            self.conn.mav.heartbeat_send(self._m.MAV_TYPE_GCS, self._m.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        while True:
            msg = self.conn.recv_match(blocking=False)
            if msg is None:
                return
            self._handle(msg)

    def _handle(self, msg: Any) -> None:
        t = msg.get_type()
        ns = time.time_ns()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        with self._lock:
            s = self.state
            if t == "LANDING_TARGET":
                s.landing_targets_seen += 1
                return
            if src != (1, 1):
                return
            if t == "LOCAL_POSITION_NED":
                s.ned, s.ned_ns = (float(msg.x), float(msg.y), float(msg.z)), ns
                self.track.append((time.monotonic() - self._t0, *s.ned))
            elif t == "ATTITUDE":
                s.att, s.att_ns = (float(msg.roll), float(msg.pitch), float(msg.yaw)), ns
            elif t == "HEARTBEAT":
                s.armed = bool(msg.base_mode & self._m.MAV_MODE_FLAG_SAFETY_ARMED)
                s.mode, s.heartbeat_ns = int(msg.custom_mode), ns
            elif t == "EXTENDED_SYS_STATE":
                s.landed_state = int(msg.landed_state)
            elif t == "STATUSTEXT":
                s.texts.append((round(time.monotonic() - self._t0, 2), str(msg.text).rstrip("\x00")))

    def pose(self) -> tuple[tuple[float, float, float], tuple[float, float, float], int] | None:
        with self._lock:
            s = self.state
            if s.ned is None or s.att is None:
                return None
            return s.ned, s.att, max(s.ned_ns, s.att_ns)

    def snapshot(self) -> _State:
        with self._lock:
            return dataclasses.replace(self.state, texts=list(self.state.texts))

    def command(self, cmd: int, *params: float) -> None:
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)

    def request_streams(self) -> None:
        m = self._m
        for msg_id, hz in ((m.MAVLINK_MSG_ID_ATTITUDE, _POSE_HZ), (m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, _POSE_HZ),
                           (m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 5.0), (m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5.0)):
            self.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def set_mode(self, custom_mode: int) -> None:
        self.command(self._m.MAV_CMD_DO_SET_MODE, self._m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)

    def arm(self) -> None:
        self.command(self._m.MAV_CMD_COMPONENT_ARM_DISARM, 1)

    def takeoff(self, alt_m: float) -> None:
        self.command(self._m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)

    def goto(self, ned: tuple[float, float, float], yaw: float) -> None:
        """GUIDED position target in local NED (m) with a heading (rad)."""
        ignore_all_but_pos_yaw = 0b0000_1001_1111_1000
        self.conn.mav.set_position_target_local_ned_send(0, 1, 1, self._m.MAV_FRAME_LOCAL_NED,
                                                         ignore_all_but_pos_yaw, *ned, 0, 0, 0, 0, 0, 0, yaw, 0)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.conn.close()


# ------------------------------------------------------------------------------ the gateway
class GatewayRunner(threading.Thread):
    """The real gateway (`GatewayCore` + `GatewayLink` over a `MavlinkLink`) on its own thread.

    Required stages are none (the pipeline runs in this process, not as Zenoh stages); proposals
    arrive by `offer`. Records when it forwarded, for the result.
    """

    def __init__(self, *, ttl_s: float, rate_hz: float, hold_clearance_m: float | None = None,
                 port: int = SERIAL1_PORT) -> None:
        super().__init__(name="gateway", daemon=True)
        from nsl_gateway.core import GatewayConfig, GatewayCore
        from nsl_gateway.link import GatewayLink, MavlinkLink

        self.core = GatewayCore(GatewayConfig(required_stages=(), autopilot="ardupilot", ttl_s=ttl_s,
                                              target_rate_hz=rate_hz, hold_clearance_m=hold_clearance_m))
        self.link = MavlinkLink(f"tcp:127.0.0.1:{port}")
        self.gl = GatewayLink(self.core, self.link, clock=time.time_ns)
        self.inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.stop_event = threading.Event()
        self.changes: list[tuple[float, str]] = []
        self.error: str | None = None
        self._t0 = time.monotonic()

    def offer(self, proposal: Any) -> None:
        self.inbox.put(proposal)

    def run(self) -> None:
        try:
            last = None
            while not self.stop_event.is_set():
                while True:
                    try:
                        p = self.inbox.get_nowait()
                    except queue.Empty:
                        break
                    self.core.on_proposal(p, time.time_ns())
                d = self.gl.step(time.time_ns())
                if d.key != last:
                    last = d.key
                    self.changes.append((round(time.monotonic() - self._t0, 2), f"{d.code}: {d.reason}"[:120]))
                deadline = self.gl.next_deadline_ns()
                wait = 0.01 if deadline is None else min(0.01, max(0.0, (deadline - time.time_ns()) / 1e9))
                self.link.wait(wait)
        except Exception as exc:  # reported in the result; the flight then lands without targets
            self.error = f"{type(exc).__name__}: {exc}"
        finally:
            self.link.close()

    def summary(self) -> dict[str, Any]:
        c = self.core.counters
        return {"targets_sent": self.gl.targets_sent, "proposals_taken": c.proposals, "rejected": c.rejected(),
                "held": c.held, "hold_released": c.hold_released,
                "targets_without_distance": c.targets_without_distance, "autopilot": self.core.autopilot,
                "link": self.link.counters.as_dict(), "state_changes": self.changes[-40:], "error": self.error}


# ------------------------------------------------------------------------------ the camera + pipeline
class CameraLoop(threading.Thread):
    """Renders the world from the vehicle's newest pose, runs the pipeline, offers each proposal.

    Frames below `min_alt_m` are skipped (on the ground the view is a few pixels of grass).
    `proposals` keeps, per frame: time (s), frame id, status, the chosen region, whether the ranker
    held the last frame's point (and, when it gave a held point up, its reason), touchdown px, its
    world point (m, from the rendered frame's own geometry) and the pipeline's latency (ms).
    """

    def __init__(self, view: Any, frame: WorldFrame, vehicle: Vehicle, gateway: GatewayRunner, pipeline: Any,
                 *, perception: str, t_scene0: float, min_alt_m: float = 1.0) -> None:
        super().__init__(name="camera", daemon=True)
        self.view, self.frame, self.vehicle, self.gateway, self.pipe = view, frame, vehicle, gateway, pipeline
        self.perception = perception
        self.t_scene0 = t_scene0
        self.min_alt_m = min_alt_m
        self.stop_event = threading.Event()
        self.proposals: list[dict[str, Any]] = []
        self.error: str | None = None
        self._t0 = time.monotonic()
        self._lock = threading.Lock()

    def ok_count(self, since_s: float = 0.0) -> int:
        with self._lock:
            return sum(1 for p in self.proposals if p["status"] == "ok" and p["t_s"] >= since_s)

    def last_ok(self) -> dict[str, Any] | None:
        with self._lock:
            oks = [p for p in self.proposals if p["status"] == "ok"]
            return oks[-1] if oks else None

    def elapsed(self) -> float:
        return time.monotonic() - self._t0

    def run(self) -> None:
        from nsl_schemas.messages import Attitude

        n = 0
        try:
            while not self.stop_event.is_set():
                snap = self.vehicle.pose()
                if snap is None or -snap[0][2] < self.min_alt_m:
                    time.sleep(0.05)
                    continue
                ned, (roll, pitch, yaw), stamp_ns = snap
                pose = self.frame.camera_pose(ned, roll, pitch, yaw)
                f = self.view.frame(pose, self.t_scene0 + self.elapsed())
                relief = None
                if self.perception == "gt":
                    from nsl_sim.relief import frame_not_flat, relief_grid

                    h, w = f.labels.shape
                    relief = relief_grid(frame_not_flat(f), (-(-h // 4), -(-w // 4)))
                t_cap = self.elapsed()
                r = self.pipe.process(f.rgb, intrinsics=f.intrinsics, labels=f.labels, altitude_m=float(pose.z),
                                      attitude=Attitude(roll=roll, pitch=pitch, yaw=yaw), stamp_ns=stamp_ns,
                                      frame_id=n, relief=relief, position_m=(float(ned[0]), float(ned[1])))
                p = r.proposal
                self.gateway.offer(p)
                rec: dict[str, Any] = {"t_s": round(t_cap, 3), "frame": n, "status": p.status,
                                       "latency_ms": round((time.time_ns() - stamp_ns) / 1e6, 1),
                                       "vehicle_world_m": [round(v, 3) for v in (pose.x, pose.y, pose.z)]}
                given_up = next((t for t in p.reasons if " was given up: " in t), None)
                if given_up is not None:
                    rec["given_up"] = given_up
                if p.status == "ok" and p.touchdown_px is not None:
                    rec["region"] = p.region_id
                    rec["held"] = any("held on the ground" in t for t in p.reasons)
                    rec["touchdown_px"] = [round(float(v), 1) for v in p.touchdown_px]
                    rec["point_world_m"] = [round(v, 3) for v in ground_xy(f, p.touchdown_px)]
                with self._lock:
                    self.proposals.append(rec)
                n += 1
        except Exception as exc:  # reported in the result; the gateway then holds and ArduPilot lands blind
            import traceback

            where = traceback.extract_tb(exc.__traceback__)[-1]
            self.error = f"{type(exc).__name__}: {exc} ({Path(where.filename).name}:{where.lineno})"


# ------------------------------------------------------------------------------ the flight
def _wait(vehicle: Vehicle, cond: Callable[[_State], bool], timeout_s: float, what: str,
          every: Callable[[], None] | None = None, period_s: float = 2.0, sitl: SitlProcess | None = None) -> _State:
    """Pumps the link until `cond(state)`; `every()` is called each `period_s` (retries). SitlError on timeout."""
    deadline = time.monotonic() + timeout_s
    next_call = 0.0
    while True:
        vehicle.pump()
        s = vehicle.snapshot()
        if cond(s):
            return s
        now = time.monotonic()
        if now > deadline:
            last = "; ".join(t for _, t in s.texts[-3:]) or "no message"
            raise SitlError(f"timed out after {timeout_s:.0f} s waiting for {what} (SITL said: {last})")
        if sitl is not None and not sitl.alive():
            raise SitlError(f"SITL exited while waiting for {what}")
        if every is not None and now >= next_call:
            next_call = now + period_s
            every()
        time.sleep(0.01)


def _open_loop_safe(cfg: FlightConfig) -> bool | None:
    """The open-loop SIL's verdict on the same (scenario, run): is the pipeline's touchdown safe?

    From `cfg.open_loop_doc` (an `nsl eval sil` document of the same suite, perception and size)
    when given, else evaluated here. SitlError when the document lacks the run or does not match.
    """
    from ..sil import Evaluator, SilConfig

    if cfg.open_loop_doc:
        doc = json.loads(Path(cfg.open_loop_doc).read_text())
        what = (doc.get("suite"), doc.get("perception"), tuple(doc.get("size") or ()))
        if what != (cfg.suite, cfg.perception, tuple(cfg.size)):
            raise SitlError(f"{cfg.open_loop_doc} is suite / perception / size {what}, the flight "
                            f"{(cfg.suite, cfg.perception, tuple(cfg.size))}")
        for e in doc.get("per_scenario", []):
            if e.get("index") == cfg.index:
                for r in e.get("runs", {}).get("neurosymland", []):
                    if r.get("run") == cfg.run:
                        return bool(r["safe"])
        raise SitlError(f"{cfg.open_loop_doc} has no neurosymland run {cfg.run} of scenario {cfg.index}")

    sil = SilConfig(suite=cfg.suite, methods=("neurosymland",), scenarios=(cfg.index,), runs=1,
                    perception=cfg.perception, size=tuple(cfg.size), workers=1)
    rec = Evaluator(sil).run(cfg.index, cfg.run)
    return bool(rec.outcomes[0].safe)


def _pipeline(cfg: FlightConfig) -> Any:
    from nsl_pipeline import Pipeline
    from nsl_ranker import RankerConfig

    rc = RankerConfig.load(cfg.missions)
    rc = dataclasses.replace(rc, proposal=dataclasses.replace(rc.proposal, validity_s=float(cfg.validity_s)))
    seg = None
    if cfg.perception == "model":
        from nsl_segmenter import Segmenter

        seg = Segmenter(threads=1)
    return Pipeline(perception=cfg.perception, mission="safe", ranker_config=rc, segmenter=seg)


def run_flight(cfg: FlightConfig) -> dict[str, Any]:
    """One flight in this process (already in a private network namespace); the result document.

    Raises SitlError when SITL cannot start or a step of the flight does not happen in time.
    """
    from nsl_sim.scenario import open_scene

    cfg.validate()
    binary = find_binary(cfg.binary)
    t_start = time.time()
    view = open_scene(cfg.suite, cfg.index, cfg.run, frames=5, size=tuple(cfg.size))
    sc = view.scenario
    first, final = sc.frames[0], sc.frames[-1]
    world = WorldFrame(float(first.position[0]), float(first.position[1]), float(final.yaw))
    approach_ned = world.ned_from_world(*final.position)
    takeoff_alt = float(max(first.altitude_m, final.altitude_m))
    open_loop = _open_loop_safe(cfg) if cfg.open_loop else None
    pipe = _pipeline(cfg)

    workdir = Path(cfg.keep_dir) if cfg.keep_dir else Path(tempfile.mkdtemp(prefix="nsl-sitl-"))
    workdir.mkdir(parents=True, exist_ok=True)
    pfile = write_param_file(workdir / "nsl.parm", sitl_params(lag_s=cfg.lag_s))
    sitl = SitlProcess(binary, workdir, world.home_arg(), pfile, speedup=cfg.speedup)
    vehicle: Vehicle | None = None
    gateway: GatewayRunner | None = None
    camera: CameraLoop | None = None
    result: dict[str, Any] = {"suite": cfg.suite, "scenario": cfg.index, "run": cfg.run, "family": sc.family,
                              "config": {k: v for k, v in asdict(cfg).items() if k not in ("plot", "keep_dir")},
                              "binary": str(binary), "open_loop_safe": open_loop}
    times: dict[str, float] = {}
    steered = None
    try:
        sitl.start()
        vehicle = Vehicle()
        t0 = time.monotonic()
        _wait(vehicle, lambda s: s.heartbeat_ns > 0, 60, "SITL's first HEARTBEAT", sitl=sitl)
        vehicle.request_streams()
        sitl.wait_port(SERIAL1_PORT)
        gateway = GatewayRunner(ttl_s=max(1.0, cfg.validity_s), rate_hz=cfg.target_rate_hz,
                                hold_clearance_m=cfg.gateway_hold_m)
        gateway.start()
        _wait(vehicle, lambda s: s.ned is not None and s.att is not None, 120, "a local position (EKF origin)",
              every=vehicle.request_streams, period_s=5.0, sitl=sitl)
        _wait(vehicle, lambda s: s.mode == COPTER_GUIDED, 120, "GUIDED mode (EKF ready)",
              every=lambda: vehicle.set_mode(COPTER_GUIDED), sitl=sitl)
        _wait(vehicle, lambda s: s.armed, 60, "arming", every=vehicle.arm, sitl=sitl)
        times["armed_s"] = time.monotonic() - t0
        vehicle.takeoff(takeoff_alt)
        _wait(vehicle, lambda s: s.ned is not None and -s.ned[2] >= takeoff_alt - 1.0, 120,
              f"the take-off altitude {takeoff_alt:.1f} m", every=lambda: vehicle.takeoff(takeoff_alt), period_s=5.0,
              sitl=sitl)
        # The approach: the camera starts, the vehicle flies to the final frame's pose and hovers.
        t_scene0 = 0.0
        camera = CameraLoop(view, world, vehicle, gateway, pipe, perception=cfg.perception, t_scene0=t_scene0)
        camera.start()
        times["approach_start_s"] = time.monotonic() - t0

        def near(s: _State) -> bool:
            if s.ned is None:
                return False
            dn, de, dd = (a - b for a, b in zip(s.ned, approach_ned, strict=True))
            return math.hypot(dn, de) < 1.0 and abs(dd) < 1.0

        _wait(vehicle, near, 120, "the approach point", every=lambda: vehicle.goto(approach_ned, final.yaw),
              sitl=sitl)
        arrived = camera.elapsed()
        _wait(vehicle, lambda s: camera.elapsed() - arrived >= cfg.settle_s and (
            camera.ok_count(arrived) >= cfg.min_proposals or camera.elapsed() - arrived > 60), 90,
            "proposals over the approach point", sitl=sitl)
        # LAND: ArduPilot's precision landing takes it from here.
        at_land = camera.last_ok()
        vehicle.set_mode(COPTER_LAND)
        _wait(vehicle, lambda s: s.mode == COPTER_LAND, 20, "LAND mode", every=lambda: vehicle.set_mode(COPTER_LAND),
              sitl=sitl)
        t_land = time.monotonic()
        times["land_s"] = t_land - t0
        s = _wait(vehicle, lambda s: s.landed_state == MAV_LANDED_STATE_ON_GROUND or not s.armed,
                  cfg.timeout_s, "touchdown", sitl=sitl)
        t_touch = time.monotonic()
        scene_touch_s = t_scene0 + camera.elapsed()  # the scenario clock at touchdown (its agents walked on)
        touch_ned = s.ned
        last = camera.last_ok()
        steered = gateway.core.held_target_ned()
        camera.stop_event.set()
        _wait(vehicle, lambda s: not s.armed, 30, "disarm after touchdown", sitl=sitl)
        times["disarmed_s"] = time.monotonic() - t0
        time.sleep(1.0)  # let the logger close the file
    finally:
        if camera is not None:
            camera.stop_event.set()
            camera.join(timeout=10)
        if gateway is not None:
            gateway.stop_event.set()
            gateway.join(timeout=5)
        if vehicle is not None:
            vehicle.close()
        code = sitl.stop()
        result["sitl_exit"] = code
        result["sitl_console_tail"] = sitl.console.read_text(errors="replace").splitlines()[-5:] if sitl.console.exists() else []

    from .report import plot_flight, precland_log

    assert vehicle is not None and gateway is not None and camera is not None and touch_ned is not None
    tx, ty, _ = world.world_from_ned(*touch_ned)
    verdict = touchdown_safe(sc, (tx, ty), view)
    then = touchdown_safe_at(view, (tx, ty), scene_touch_s)
    # the point the gateway was steering to at touchdown (its held point: a proposal's or an earlier one's)
    target_xy = None
    if steered is not None:
        target_xy = [round(v, 3) for v in world.world_from_ned(*steered)[:2]]
    result.update({
        "touchdown_world_m": [round(tx, 3), round(ty, 3)],
        "safe": verdict["safe"],
        "safe_judged_on": verdict["judged_on"],
        "safe_at_touchdown": then["safe"],
        "touchdown_pixel_final_frame": verdict["pixel"],
        "last_proposal": last,
        "proposal_at_land": at_land,
        "error_to_proposal_m": _dist((tx, ty), last),
        "error_to_proposal_at_land_m": _dist((tx, ty), at_land),
        "target_world_m": target_xy,
        "error_to_target_m": (None if target_xy is None else
                              round(math.hypot(tx - target_xy[0], ty - target_xy[1]), 3)),
        "time_to_land_s": round(t_touch - t_land, 2),
        "times_s": {k: round(v, 2) for k, v in times.items()},
        "home_world_m": [world.home_x, world.home_y],
        "approach_world_m": [round(float(v), 3) for v in final.position],
        "pipeline": {"frames": len(camera.proposals), "ok": camera.ok_count(), "error": camera.error,
                     "latency_ms_median": (float(np.median([p["latency_ms"] for p in camera.proposals]))
                                           if camera.proposals else None)},
        "gateway": gateway.summary(),
        "proposals": camera.proposals,
        "landing_targets_routed_to_gcs_port": vehicle.snapshot().landing_targets_seen,
        "statustexts": [f"{t:.1f} {m}" for t, m in vehicle.snapshot().texts if "PrecLand" in m or "NSL" in m
                        or "Land" in m][:40],
        "wall_s": round(time.time() - t_start, 1),
    })
    logs = sitl.logs()
    try:
        result["log"] = precland_log(logs[-1]) if logs else {"error": "no dataflash log written"}
    except Exception as exc:  # a truncated log must not cost the flight's result
        result["log"] = {"error": f"{logs[-1].name}: {type(exc).__name__}: {exc}"}
    result["log_file"] = str(logs[-1]) if logs and cfg.keep_dir else None
    if cfg.plot:
        try:
            plot_flight(result, view, world, vehicle.track, camera.proposals, cfg.plot)
            result["plot"] = cfg.plot
        except Exception as exc:  # likewise a plot
            result["plot_error"] = f"{type(exc).__name__}: {exc}"
    if not cfg.keep_dir:
        shutil.rmtree(workdir, ignore_errors=True)
    return result


def _dist(xy: tuple[float, float], rec: dict[str, Any] | None) -> float | None:
    """Horizontal distance (m) from `xy` to a proposal record's world point, None without one."""
    return None if rec is None else round(math.hypot(xy[0] - rec["point_world_m"][0], xy[1] - rec["point_world_m"][1]), 3)


# ------------------------------------------------------------------------------ entry points
def fly(cfg: FlightConfig) -> dict[str, Any]:
    """One flight, in a child process in a private network namespace (when `cfg.isolate`).

    Raises SitlError (no binary, no namespace, the flight failed: the message says which step).
    """
    cfg.validate()
    binary = find_binary(cfg.binary)
    cfg = dataclasses.replace(cfg, binary=str(binary))
    if not cfg.isolate:
        return run_flight(cfg)
    with tempfile.TemporaryDirectory(prefix="nsl-sitl-job-") as tmp:
        out = Path(tmp) / "result.json"
        argv = isolated_command([sys.executable, "-m", "nsl_eval.sitl.flight", json.dumps(asdict(cfg)), str(out)])
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        try:
            proc = subprocess.run(argv, env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                                  timeout=cfg.timeout_s + 600)
        except subprocess.TimeoutExpired:
            raise SitlError(f"the flight process did not finish within {cfg.timeout_s + 600:.0f} s") from None
        if out.is_file():
            doc = json.loads(out.read_text())
            if "error" in doc and len(doc) == 1:
                raise SitlError(doc["error"])
            return doc
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise SitlError(f"the flight process exited with code {proc.returncode}: {tail}")


def fly_suite(configs: Sequence[FlightConfig], progress: Callable[[dict[str, Any]], None] | None = None,
              workers: int = 1) -> dict[str, Any]:
    """The flights, `workers` at a time (each in its own namespace, so they never share a port); a
    flight that fails is recorded with its error. The suite document (`report.summarize`): per
    flight in the order given, and the closed-loop table's numbers."""
    from concurrent.futures import ThreadPoolExecutor

    from ..machine import describe
    from .report import summarize

    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    lock = threading.Lock()

    def one(c: FlightConfig) -> dict[str, Any]:
        try:
            r = fly(c)
        except SitlError as exc:
            r = {"suite": c.suite, "scenario": c.index, "run": c.run, "error": str(exc)}
        if progress is not None:
            with lock:
                progress(r)
        return r

    t0 = time.time()
    with ThreadPoolExecutor(max_workers=workers) as pool:
        flights = list(pool.map(one, configs))
    doc = summarize(flights)
    doc["meta"] = {"wall_s": round(time.time() - t0, 1), "workers": workers, "machine": describe()}
    return doc


def _main(argv: list[str]) -> int:
    """`python -m nsl_eval.sitl.flight CONFIG_JSON OUT_JSON` inside the namespace `fly` made."""
    from .process import bring_loopback_up

    cfg = FlightConfig(**{**json.loads(argv[0]), "isolate": False})
    cfg = dataclasses.replace(cfg, size=tuple(cfg.size))
    out = Path(argv[1])
    try:
        bring_loopback_up()
        doc = run_flight(cfg)
    except (SitlError, ValueError, OSError) as exc:
        out.write_text(json.dumps({"error": str(exc)}))
        return 3
    out.write_text(json.dumps(doc, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
