"""Zenoh shell of the gateway, on the shared stage kit (`nsl_runtime`).

Subscribes `nsl/{v}/ranker/proposal` and the liveliness tokens `nsl/{v}/alive/*` (with history, so
stages already alive are known at once), drives a `link.GatewayLink`, and publishes
`nsl/{v}/gateway/status` on every state change and once a second, and `nsl/{v}/vehicle/telemetry`
when the autopilot sends any. The gateway's own health queryable and liveliness token come from
`nsl_runtime.run_stage`; Zenoh callbacks only queue bytes / events, all work runs on the stage
thread.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import zenoh
from nsl_runtime import LatestQueue, Stage, StageContext, ZenohOptions, run_stage
from nsl_schemas import Proposal, SchemaError, decode
from nsl_schemas.messages import GatewayStatus, VehicleTelemetry

from .core import MAV_COMP_ID_ONBOARD_COMPUTER, GatewayConfig, GatewayCore
from .link import GatewayLink, LinkCounters, MavlinkLink

__all__ = ["GatewayServiceConfig", "GatewaySummary", "open_link", "gateway_stage", "run_gateway"]

log = logging.getLogger("nsl_gateway.service")


@dataclass(kw_only=True)
class GatewayServiceConfig:
    """Everything `nsl stage run gateway` configures. Rates in Hz, times in seconds."""

    mavlink: str  # pymavlink connection string
    gateway: GatewayConfig = field(default_factory=GatewayConfig)
    source_system: int = 1
    source_component: int = MAV_COMP_ID_ONBOARD_COMPUTER
    signing_key: bytes | None = None
    allow_unsigned: bool = False
    telemetry_rate_hz: float = 10.0
    request_streams: bool = True  # ask the autopilot for ATTITUDE, positions, DISTANCE_SENSOR
    poll_s: float = 0.01  # longest sleep between loop turns
    duration_s: float | None = None  # stop after this long (smoke runs); None = until stopped


@dataclass
class GatewaySummary:
    """What a run did, for the CLI's closing line and for tests."""

    link: LinkCounters
    targets_sent: int = 0
    heartbeats_sent: int = 0
    statustexts_sent: int = 0
    proposals: int = 0
    state: str = ""
    reason: str = ""
    autopilot: str = "unknown"
    health: Any = None  # nsl_schemas.Health


def open_link(cfg: GatewayServiceConfig) -> MavlinkLink:
    """Opens the MAVLink connection; raises MavlinkUrlError / ValueError / OSError with what failed."""
    return MavlinkLink(cfg.mavlink, source_system=cfg.source_system, source_component=cfg.source_component,
                       signing_key=cfg.signing_key, allow_unsigned=cfg.allow_unsigned)


def _stage_of(key: object) -> str:
    return str(key).rsplit("/", 1)[-1]


def gateway_stage(cfg: GatewayServiceConfig, link: MavlinkLink, summary: GatewaySummary,
                  clock: Callable[[], int] = time.time_ns) -> Stage:
    """The gateway as an `nsl_runtime.Stage` (a source-style stage: its loop is `tick`)."""
    core = GatewayCore(cfg.gateway)
    inbox: LatestQueue[bytes] = LatestQueue(1)  # proposals: only the newest matters
    events: collections.deque[tuple[str, bool]] = collections.deque()  # liveliness: every PUT / DELETE, in order
    state: dict[str, Any] = {"gl": None, "errors_seen": 0, "t0": None}

    def setup(ctx: StageContext, stack: contextlib.ExitStack) -> None:
        def on_proposal(sample: zenoh.Sample) -> None:
            ctx.counters.on_received()
            if not inbox.put(sample.payload.to_bytes()):
                ctx.counters.on_dropped()

        def on_alive(sample: zenoh.Sample) -> None:
            events.append((_stage_of(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

        def publish_status(msg: GatewayStatus) -> None:
            ctx.publish(ctx.keys.gateway_status, msg)

        def publish_telemetry(msg: VehicleTelemetry) -> None:
            ctx.publish(ctx.keys.telemetry, msg)

        stack.enter_context(ctx.session.liveliness().declare_subscriber(ctx.keys.alive_all, on_alive, history=True))
        stack.enter_context(ctx.session.declare_subscriber(ctx.keys.proposal, on_proposal))
        ctx.publishers[ctx.keys.telemetry] = stack.enter_context(ctx.session.declare_publisher(ctx.keys.telemetry))
        state["gl"] = GatewayLink(core, link, on_status=publish_status, on_telemetry=publish_telemetry,
                                  telemetry_rate_hz=cfg.telemetry_rate_hz, request_streams=cfg.request_streams,
                                  clock=clock)

    def drain(ctx: StageContext, now_ns: int) -> None:
        while events:
            stage, alive = events.popleft()
            core.on_liveliness(stage, alive)
        raw = inbox.get(timeout=0)
        if raw is None:
            return
        # Counted by kind and logged rate-limited (ctx.drop): a flood of bad proposals costs a line per
        # kind every 10 s, and nothing one proposal triggers may end the gateway's loop.
        try:
            msg = decode(raw)
        except SchemaError as exc:
            ctx.drop("decode", f"{ctx.keys.proposal}: {exc}")
            return
        if not isinstance(msg, Proposal):
            ctx.drop("schema", f"{ctx.keys.proposal}: schema {msg.SCHEMA} is not {Proposal.SCHEMA}")
            return
        t0 = time.perf_counter()
        try:
            taken = core.on_proposal(msg, now_ns)
        except Exception as exc:  # the core's checks should refuse first; this is the last net
            ctx.drop(f"process:{type(exc).__name__}", f"{ctx.keys.proposal}: frame {msg.frame_id}: {exc}", exc)
            return
        if taken:
            ctx.counters.on_processed((time.perf_counter() - t0) * 1e3)
        else:
            ctx.counters.on_error(f"{ctx.keys.proposal}: refused, {core.counters.last_rejected}", "refused")

    def account_link_errors(ctx: StageContext) -> None:
        c = link.counters
        total = c.malformed + c.rejected_unsigned + c.bad_signature + c.link_errors
        for _ in range(total - state["errors_seen"]):
            ctx.counters.on_error(f"mavlink: {c.last_error or 'rejected message'}")
        state["errors_seen"] = total

    def tick(ctx: StageContext) -> bool:
        gl: GatewayLink = state["gl"]
        now = clock()
        if state["t0"] is None:
            state["t0"] = now
        drain(ctx, now)
        d = gl.step(now)
        account_link_errors(ctx)
        summary.targets_sent, summary.heartbeats_sent = gl.targets_sent, gl.heartbeats_sent
        summary.statustexts_sent, summary.proposals = gl.statustexts_sent, core.counters.proposals
        summary.state, summary.reason, summary.autopilot = d.state, f"{d.code}: {d.reason}", core.autopilot
        if cfg.duration_s is not None and now - state["t0"] >= cfg.duration_s * 1e9:
            return False
        if events or len(inbox):
            return True
        deadline = gl.next_deadline_ns()
        wait_s = cfg.poll_s if deadline is None else min(cfg.poll_s, max(0.0, (deadline - clock()) / 1e9))
        link.wait(wait_s)
        return not ctx.stop.is_set()

    return Stage(name="gateway", input_key=None, output_key=None, accepts=(Proposal,),
                 process=lambda _msg, _ctx: None, setup=setup, tick=tick)


def run_gateway(cfg: GatewayServiceConfig, zopts: ZenohOptions, stop: threading.Event | None = None,
                ready: threading.Event | None = None, link: MavlinkLink | None = None) -> GatewaySummary:
    """Runs the gateway until `stop` is set (or `cfg.duration_s` passed); closes the link it opened.

    `link` may be passed already open (the CLI opens it first to report a bad URL before Zenoh
    starts); it is closed on return either way.
    """
    link = link or open_link(cfg)
    summary = GatewaySummary(link=link.counters)
    try:
        health = run_stage(gateway_stage(cfg, link, summary), cfg.gateway.vehicle, zopts, stop, ready)
        summary.health = health.snapshot()
    finally:
        link.close()
    return summary
