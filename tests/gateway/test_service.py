"""The Zenoh shell: two peers on tcp/127.0.0.1 (multicast scouting off), a pymavlink autopilot peer.

The pipeline side declares the upstream liveliness tokens and publishes proposals; the gateway
forwards them, reports on nsl/{v}/gateway/status, publishes telemetry, answers health, and
stops the stream when a token disappears.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest
import zenoh
from nsl_gateway.core import GatewayConfig
from nsl_gateway.service import GatewayServiceConfig, run_gateway
from nsl_runtime import ZenohOptions, zenoh_config
from nsl_schemas import GatewayStatus, Health, Keys, VehicleTelemetry, decode, encode
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .conftest import Peer, free_port, make_proposal, wait_until

pytestmark = pytest.mark.timeout(60)
KEYS = Keys("uav0")
STAGES = ("camera", "segmenter", "pssg", "reasoner", "ranker")


def _health(session: zenoh.Session) -> Health:
    for reply in session.get(KEYS.health("gateway"), timeout=5):
        if reply.ok is not None:
            msg = decode(reply.ok.payload.to_bytes())
            assert isinstance(msg, Health)
            return msg
    raise AssertionError("no health reply from the gateway")


def test_gateway_service_end_to_end() -> None:
    zport = free_port(socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{zport}"
    ap = Peer(None, sysid=1, compid=1)  # the autopilot, listening; the gateway sends to it (udpout)
    cfg = GatewayServiceConfig(mavlink=f"udpout:127.0.0.1:{ap.port}", gateway=GatewayConfig(ttl_s=1.0))
    stop, ready = threading.Event(), threading.Event()
    result: dict = {}
    statuses: list[GatewayStatus] = []
    telemetry: list[VehicleTelemetry] = []
    pipeline = zenoh.open(zenoh_config(ZenohOptions(listen=[endpoint])))
    tokens = {s: pipeline.liveliness().declare_token(KEYS.alive(s)) for s in STAGES}
    sub_s = pipeline.declare_subscriber(KEYS.gateway_status, lambda smp: statuses.append(decode(smp.payload.to_bytes())))
    sub_t = pipeline.declare_subscriber(KEYS.telemetry, lambda smp: telemetry.append(decode(smp.payload.to_bytes())))
    alive_gateway: list[bool] = []
    sub_l = pipeline.liveliness().declare_subscriber(
        KEYS.alive("gateway"), lambda smp: alive_gateway.append(smp.kind == zenoh.SampleKind.PUT), history=True)
    thread = threading.Thread(
        target=lambda: result.setdefault("summary", run_gateway(cfg, ZenohOptions(connect=[endpoint]), stop, ready)),
        daemon=True)
    thread.start()
    try:
        assert ready.wait(15), "gateway did not come up"
        wait_until(lambda: any(s.reason.startswith("no_proposal") for s in statuses), 10, "a 'no proposal' status")
        wait_until(lambda: alive_gateway == [True], 10, "the gateway's liveliness token")

        # the autopilot says hello and streams telemetry; the gateway answers to its address
        def autopilot_turn() -> None:
            ap.drain()
            if ap.dest is not None:
                ap.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA)
                ap.mav.attitude_send(1000, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0)
                ap.mav.distance_sensor_send(1000, 20, 4000, 1800, 0, 0, mavlink2.MAV_SENSOR_ROTATION_PITCH_270, 0)

        def pump(cond, what: str) -> None:  # noqa: ANN001
            def turn() -> bool:
                autopilot_turn()
                return bool(cond())
            wait_until(turn, 15, what, step_s=0.02)

        pump(lambda: telemetry and telemetry[-1].altitude_m is not None, "telemetry with altitude")
        t = telemetry[-1]
        assert t.altitude_m == pytest.approx(18.0) and t.attitude is not None and t.attitude.yaw == pytest.approx(0.5)
        assert t.vehicle == "uav0" and t.rangefinder_m == pytest.approx(18.0)

        # proposals flow: forwarding, LANDING_TARGETs in ArduPilot's frame with position fields
        pub = pipeline.declare_publisher(KEYS.proposal)
        fid = [0]

        def propose() -> None:
            fid[0] += 1
            pub.put(encode(make_proposal(fid[0], time.time_ns(), angle_x=0.0, angle_y=0.0)))

        def with_proposals(cond, what: str) -> None:  # noqa: ANN001
            def turn() -> bool:
                propose()
                autopilot_turn()
                return bool(cond())
            wait_until(turn, 15, what, step_s=0.05)

        with_proposals(lambda: len(ap.of_type("LANDING_TARGET")) >= 5, "five LANDING_TARGETs")
        lt = ap.of_type("LANDING_TARGET")[-1]
        assert (lt.frame, lt.position_valid) == (mavlink2.MAV_FRAME_BODY_FRD, 1)
        assert lt.z == pytest.approx(18.0, abs=1e-3)
        fwd = [s for s in statuses if s.forwarding]
        assert fwd and fwd[-1].autopilot == "ardupilot" and fwd[-1].link == cfg.mavlink
        assert fwd[-1].state == "forwarding" and fwd[-1].last_proposal_frame is not None

        # a malformed payload on the proposal key is counted in health, the gateway carries on
        pub.put(b"\x93not msgpack of a proposal")
        wait_until(lambda: _health(pipeline).errors >= 1, 10, "the bad payload counted")
        h = _health(pipeline)
        assert h.stage == "gateway" and h.processed >= 5 and "ranker/proposal" in h.last_error

        # a proposal stamped an hour ahead is refused, counted, reported, and locks nothing
        pub.put(encode(make_proposal(10_000, time.time_ns() + 3600 * 10**9, angle_x=0.0, angle_y=0.0)))
        wait_until(lambda: "future" in _health(pipeline).last_error, 10, "the future proposal counted")
        n = len(ap.of_type("LANDING_TARGET"))
        with_proposals(lambda: len(ap.of_type("LANDING_TARGET")) >= n + 5 and statuses[-1].rejected.get("future") == 1,
                       "targets from the real proposals after it, and a status reporting the refusal")
        assert statuses[-1].forwarding and statuses[-1].last_rejected.startswith("future: frame 10000: produced_ns is 3")
        assert all(m.time_usec < (time.time_ns() + 60 * 10**9) // 1000 for m in ap.of_type("LANDING_TARGET"))

        # the ranker's token disappears: hold, critical, say why; no target after the announcement
        tokens.pop("ranker").undeclare()
        with_proposals(lambda: any(s.reason.startswith("upstream_lost") for s in statuses), "an upstream_lost status")
        lost = [s for s in statuses if s.reason.startswith("upstream_lost")][0]
        assert (lost.state, lost.forwarding) == ("holding", False) and "ranker" in lost.reason
        with_proposals(lambda: any(m.get_type() == "HEARTBEAT" and m.system_status == mavlink2.MAV_STATE_CRITICAL
                                   for m in ap.received), "a CRITICAL heartbeat")
        seq = [m for m in ap.received if m.get_type() in ("STATUSTEXT", "LANDING_TARGET")]
        i = max(k for k, m in enumerate(seq) if m.get_type() == "STATUSTEXT")
        assert seq[i].text == "NSL hold: upstream lost: ranker" and seq[i].severity == mavlink2.MAV_SEVERITY_CRITICAL
        assert all(m.get_type() != "LANDING_TARGET" for m in seq[i + 1:])

        # it comes back: forwarding resumes
        tokens["ranker"] = pipeline.liveliness().declare_token(KEYS.alive("ranker"))
        n = len(ap.of_type("LANDING_TARGET"))
        with_proposals(lambda: len(ap.of_type("LANDING_TARGET")) > n + 2, "targets again")
    finally:
        stop.set()
        thread.join(15)
        for tok in tokens.values():
            tok.undeclare()
        for s in (sub_s, sub_t, sub_l):
            s.undeclare()
        pipeline.close()
        ap.close()
    summary = result["summary"]
    assert summary.targets_sent >= 8 and summary.heartbeats_sent >= 1 and summary.link.malformed == 0
    assert summary.health.errors >= 1


def test_duration_stops_the_service_and_closes_the_link() -> None:
    port = free_port()
    cfg = GatewayServiceConfig(mavlink=f"udpout:127.0.0.1:{port}", gateway=GatewayConfig(required_stages=()),
                               duration_s=0.3)
    summary = run_gateway(cfg, ZenohOptions(listen=[f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"]))
    assert summary.heartbeats_sent >= 1 and summary.state == "holding" and summary.reason.startswith("no_proposal")
