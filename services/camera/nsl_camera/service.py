"""Camera stage shell: publishes `nsl/{v}/camera/frame` from a source.

Pacing: `fps` publishes at a fixed rate (a real camera); `lockstep` publishes the next frame once
the ranker has answered the previous one, so offline runs over Zenoh see every frame without
drops (the evaluation and the multi-process test use it).
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from dataclasses import dataclass, field

import zenoh
from nsl_runtime import Stage, StageContext, ZenohOptions, run_stage
from nsl_runtime.downlink import THUMBNAIL_HZ, thumbnail
from nsl_schemas import CameraFrame, Proposal, SchemaError, VehicleTelemetry, decode

from .sources import SourceFrame, open_source, paced

__all__ = ["CameraConfig", "camera_stage", "main"]

log = logging.getLogger("nsl.camera")


@dataclass
class CameraConfig:
    source: str = "sim://sil/0"
    fps: float = 5.0
    lockstep: bool = False
    loop: bool = False
    max_frames: int | None = None
    size: tuple[int, int] = (480, 640)  # (H, W) for simulator sources
    hfov_deg: float = 78.0
    altitude_m: float | None = None
    wait_for: list[str] = field(default_factory=list)  # stages whose liveliness to await first
    wait_timeout_s: float = 60.0
    # Once the awaited stages are alive, this long before the first frame: a stage's token can reach
    # the camera before its subscription reaches the stage upstream of it (another link), and a frame
    # sent into that gap is lost (in lockstep, held for lockstep_timeout_s). 0 = no wait.
    settle_s: float = 1.0
    lockstep_timeout_s: float = 30.0  # 0 = wait for every answer (offline evaluation)
    # At most this many JPEG thumbnails a second on nsl/{v}/camera/thumbnail, the ground link's
    # light stream (nsl_runtime.downlink); 0 = none.
    thumbnail_hz: float = THUMBNAIL_HZ


def _alive(session: zenoh.Session, key: str) -> set[str]:
    return {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in session.liveliness().get(key, timeout=1.0) if r.ok is not None}


def camera_stage(cfg: CameraConfig) -> Stage:
    # "thumbs": a token bucket (at most 2) for thumbnails, refilled at thumbnail_hz
    state: dict = {"frames": None, "sent": 0, "telemetry": None, "thumbs": 1.0, "thumbs_at": time.monotonic()}
    answered = threading.Event()
    answered.set()

    def setup(ctx: StageContext, stack: contextlib.ExitStack) -> None:
        def on_telemetry(sample: zenoh.Sample) -> None:
            try:
                msg = decode(sample.payload.to_bytes())
            except SchemaError as exc:
                ctx.counters.on_error(f"{ctx.keys.telemetry}: {exc}")
                return
            if isinstance(msg, VehicleTelemetry):
                state["telemetry"] = msg

        def on_proposal(sample: zenoh.Sample) -> None:
            try:
                msg = decode(sample.payload.to_bytes())
            except SchemaError:
                return
            if isinstance(msg, Proposal) and msg.frame_id >= state["sent"] - 1:
                answered.set()

        stack.enter_context(ctx.session.declare_subscriber(ctx.keys.telemetry, on_telemetry))
        if cfg.lockstep:
            stack.enter_context(ctx.session.declare_subscriber(ctx.keys.proposal, on_proposal))
        # Offline runs (lockstep) must not lose a frame to a full transmission queue; a live camera
        # would rather drop one than fall behind.
        congestion = zenoh.CongestionControl.BLOCK if cfg.lockstep else zenoh.CongestionControl.DROP
        publisher = ctx.publishers[ctx.keys.frame] = stack.enter_context(
            ctx.session.declare_publisher(ctx.keys.frame, congestion_control=congestion))
        deadline = time.monotonic() + cfg.wait_timeout_s
        missing = set(cfg.wait_for)
        while missing and not ctx.stop.is_set():
            missing -= _alive(ctx.session, ctx.keys.alive_all)
            if not missing:
                break
            if time.monotonic() > deadline:
                log.warning("camera: starting without %s (not alive after %.0f s)", sorted(missing), cfg.wait_timeout_s)
                break
            time.sleep(0.2)
        # A liveliness token can reach us before the route to its stage's subscriber does; when we
        # wait for stages, also wait until the frame key has a subscriber, or the first frame is lost.
        while cfg.wait_for and not publisher.matching_status and not ctx.stop.is_set() and time.monotonic() < deadline:
            time.sleep(0.05)
        if cfg.wait_for and cfg.settle_s > 0:
            ctx.stop.wait(cfg.settle_s)

    def frames():
        # A simulated scenario is the same every pass: keep its frames instead of rendering them again
        # (0.3 s of CPU a frame on a 2-core board, taken from the pipeline and stalling the camera).
        kept: list[SourceFrame] = []
        keep = cfg.loop and cfg.source.startswith("sim://")
        while True:
            if kept:
                yield from kept
            else:
                for f in open_source(cfg.source, size=cfg.size, hfov_deg=cfg.hfov_deg, altitude_m=cfg.altitude_m):
                    if keep:
                        kept.append(f)
                    yield f
            if not cfg.loop:
                return

    def tick(ctx: StageContext) -> bool:
        if state["frames"] is None:
            state["frames"] = iter(paced(frames(), 0.0 if cfg.lockstep else cfg.fps))
        if cfg.max_frames is not None and state["sent"] >= cfg.max_frames:
            return False
        if cfg.lockstep and not _await_answer(answered, ctx.stop, cfg.lockstep_timeout_s):
            if ctx.stop.is_set():
                return False
            log.warning("camera: no proposal for frame %d within %.0f s; sending the next one", state["sent"] - 1, cfg.lockstep_timeout_s)
        frame: SourceFrame | None = next(state["frames"], None)
        if frame is None:
            return False
        answered.clear()
        ctx.counters.on_received()
        t0 = time.perf_counter()
        msg = _to_message(frame, ctx.keys.vehicle, state["sent"], state["telemetry"])
        ctx.publish(ctx.keys.frame, msg)
        ctx.counters.on_processed((time.perf_counter() - t0) * 1e3)
        if cfg.thumbnail_hz > 0:
            now = time.monotonic()
            state["thumbs"] = min(2.0, state["thumbs"] + (now - state["thumbs_at"]) * cfg.thumbnail_hz)
            state["thumbs_at"] = now
            if state["thumbs"] >= 1.0:
                state["thumbs"] -= 1.0
                try:  # a JPEG nobody subscribes to (the ground station) is not made
                    if ctx.wants(ctx.keys.thumbnail):
                        ctx.publish(ctx.keys.thumbnail, thumbnail(msg))
                except Exception as exc:  # the ground's thumbnail must never stop the frames
                    ctx.drop(f"thumbnail:{type(exc).__name__}", f"frame {msg.frame_id}: no thumbnail: {exc}", exc)
        state["sent"] += 1
        return True

    return Stage(name="camera", input_key=None, output_key=None, accepts=(), process=lambda m, c: None,
                 setup=setup, tick=tick)


def _await_answer(answered: threading.Event, stop: threading.Event, timeout_s: float) -> bool:
    """Waits for the ranker's answer to the last frame (False after `timeout_s`, 0 = never) in short
    slices, so a stop (SIGTERM from the supervisor) is not held up by the wait."""
    deadline = time.monotonic() + timeout_s if timeout_s else None
    while not answered.wait(0.1):
        if stop.is_set() or (deadline is not None and time.monotonic() >= deadline):
            return False
    return True


def _to_message(frame: SourceFrame, vehicle: str, frame_id: int, telemetry: VehicleTelemetry | None) -> CameraFrame:
    altitude, attitude, position = frame.altitude_m, frame.attitude, None
    if telemetry is not None:  # the autopilot knows better than a configured guess
        altitude = telemetry.altitude_m if telemetry.altitude_m is not None else altitude
        attitude = telemetry.attitude or attitude
        # North / east only mean something with the autopilot's own heading beside them.
        if telemetry.local_ned_m is not None and telemetry.attitude is not None:
            position = (float(telemetry.local_ned_m[0]), float(telemetry.local_ned_m[1]))
    return CameraFrame(vehicle=vehicle, frame_id=frame_id, stamp_ns=time.time_ns(), image=frame.rgb,
                       intrinsics=frame.intrinsics, altitude_m=altitude, attitude=attitude, position_m=position,
                       source=frame.name)


def main(cfg: CameraConfig, vehicle: str, zopts: ZenohOptions, stop: threading.Event | None = None) -> None:
    counters = run_stage(camera_stage(cfg), vehicle, zopts, stop)
    log.info("camera: sent %d frames", counters.processed)
