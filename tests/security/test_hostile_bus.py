"""Every process survives any message: the real PSSG, reasoner, ranker and gateway loops and the
ground station, on one loopback Zenoh bus, get the issue's 226-byte overflow message, NaN / inf
proposals, garbage and a flood on their input keys from a peer; each keeps running, counts what it
dropped by kind, and still handles the valid message that follows."""

from __future__ import annotations

import io
import socket
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh
from nsl_gateway.core import GatewayConfig
from nsl_gateway.service import GatewayServiceConfig, run_gateway
from nsl_groundstation.app import GroundConfig
from nsl_groundstation.app import main as ground_main
from nsl_pssg.service import pssg_stage
from nsl_ranker.service import ranker_stage
from nsl_reasoner.service import reasoner_stage
from nsl_runtime import ZenohOptions, run_stage, zenoh_config
from nsl_schemas import Health, Keys, Proposal, decode, encode
from nsl_schemas.fuzz import seed_messages
from rich.console import Console

pytestmark = pytest.mark.timeout(120)
K = Keys("uav0")
SEEDS = seed_messages()


def _port(kind: int = socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False


def _edit(schema: str, **fields) -> bytes:
    """The seed's wire map with `a__b__0=v` set; an index into a column's array map turns that
    column into the list the sender would have sent for a value of another type."""
    wire = msgpack.unpackb(SEEDS[schema][0], raw=False)
    for k, v in fields.items():
        path = [int(p) if p.isdigit() else p for p in k.split("__")]
        parent, target = None, wire
        for p in path[:-1]:
            parent, target = target, target[p]
        if isinstance(target, dict) and set(target) == {"dtype", "shape", "data"}:
            items = np.frombuffer(target["data"], target["dtype"]).tolist()
            items[path[-1]] = v
            parent[path[-2]] = items
        else:
            target[path[-1]] = v
    return msgpack.packb(wire, use_bin_type=True)


def _overflow(schema: str, array: str) -> bytes:
    return _edit(schema, **{array: {"dtype": "|u1", "shape": [2**32, 2**32, 3], "data": b""}})


def _health(s: zenoh.Session, stage: str) -> Health | None:
    for reply in s.get(K.health(stage), timeout=2):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes())
    return None


def test_services_survive_hostile_messages_on_the_bus():
    endpoint = f"tcp/127.0.0.1:{_port()}"
    bus = zenoh.open(zenoh_config(ZenohOptions(listen=[endpoint])))  # the router every process connects to
    stop = threading.Event()
    threads: dict[str, threading.Thread] = {}
    ready: dict[str, threading.Event] = {}
    for name, stage in (("pssg", pssg_stage("uav0")), ("reasoner", reasoner_stage("uav0")),
                        ("ranker", ranker_stage("uav0"))):
        ready[name] = threading.Event()
        threads[name] = threading.Thread(target=run_stage, args=(stage, "uav0", ZenohOptions(connect=[endpoint]), stop,
                                                                 ready[name]), daemon=True)
    gw_cfg = GatewayServiceConfig(mavlink=f"udpout:127.0.0.1:{_port(socket.SOCK_DGRAM)}",
                                  gateway=GatewayConfig(required_stages=()), request_streams=False)
    ready["gateway"] = threading.Event()
    threads["gateway"] = threading.Thread(target=run_gateway, args=(gw_cfg, ZenohOptions(connect=[endpoint]), stop,
                                                                    ready["gateway"]), daemon=True)
    ground: dict = {}
    ready["ground"] = threading.Event()
    console = Console(file=io.StringIO(), width=160)
    threads["ground"] = threading.Thread(target=lambda: ground.setdefault("stats", ground_main(
        GroundConfig(headless=True, health_period_s=3600, raw=True), ZenohOptions(connect=[endpoint]), stop, console=console,
        ready=ready["ground"])), daemon=True)
    for t in threads.values():
        t.start()
    try:
        assert all(ev.wait(20) for ev in ready.values()), {n: ev.is_set() for n, ev in ready.items()}
        time.sleep(0.5)
        nan = float("nan")
        hostile = {
            K.labels: [_overflow("nsl.segmenter.labels", "labels"), _edit("nsl.segmenter.labels", altitude_m=nan)],
            K.graph: [_overflow("nsl.pssg.graph", "region_map"), _edit("nsl.pssg.graph", gsd_m=float("inf"))],
            K.assessment: [_overflow("nsl.reasoner.assessment", "graph__region_map"),
                           _edit("nsl.reasoner.assessment", verdicts__cols__hazard__0=nan)],
            K.proposal: [_edit("nsl.ranker.proposal", angle_x=nan), _edit("nsl.ranker.proposal", angle_y=float("inf")),
                         _overflow("nsl.ranker.proposal", "angle_x")],
            K.mission: [_edit("nsl.mission", target_px=[nan, 1.0])],
            K.frame: [_overflow("nsl.camera.frame", "image")],
        }
        for key, payloads in hostile.items():
            pub = bus.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)  # all of it arrives
            for raw in payloads + [b"\x00garbage", b"\x91" * 100_000] + [_overflow("nsl.camera.frame", "image")] * 100:
                pub.put(raw)
        sent = {"pssg": len(hostile[K.labels]), "reasoner": len(hostile[K.graph]),
                "ranker": len(hostile[K.assessment]), "gateway": len(hostile[K.proposal])}
        for name, n in sent.items():
            # Every payload arrived and was either refused (counted by kind) or superseded in the
            # drop-oldest queue while the stage was busy; none was processed.
            assert _wait(lambda n=n, name=name: (h := _health(bus, name)) is not None and h.received >= n + 102
                         and h.errors + h.dropped >= h.received), (name, _health(bus, name))
            assert threads[name].is_alive(), name
        # The valid message that follows is still handled.
        pub = bus.declare_publisher(K.proposal)
        assert _wait(lambda: pub.put(encode(Proposal(status="no_safe_site", mission="safe", frame_id=99,
                                                     produced_ns=time.time_ns(), stamp_ns=time.time_ns())))
                     or _health(bus, "gateway").processed >= 1)
        gw = _health(bus, "gateway")
        assert gw.error_kinds.get("decode", 0) >= 1 and not any(k.startswith("process:") for k in gw.error_kinds)
        for name in ("pssg", "reasoner", "ranker"):
            h = _health(bus, name)
            assert h.error_kinds.get("decode", 0) >= 1 and h.processed == 0, (name, h.error_kinds)
            assert not any(k.startswith(("process:", "unexpected:")) for k in h.error_kinds), h.error_kinds
        assert _health(bus, "ranker").error_kinds.get("mission:decode") == len(hostile[K.mission]) + 102  # no queue: each one
        assert all(t.is_alive() for t in threads.values())
    finally:
        stop.set()
        for t in threads.values():
            t.join(10)
        bus.close()
    st = ground["stats"]
    assert sum(st.malformed.values()) >= 6 * 3 and not st.errors
