"""The ground station over real Zenoh on loopback: publish every schema on its key, record to .rrd,
read the recording back; malformed payloads are counted, not fatal; the terminal view prints the
proposal's reasons; the `nsl ground view` command runs and rejects bad arguments."""

from __future__ import annotations

import io
import threading
import time

import pytest
import zenoh
from nsl_groundstation.app import GroundConfig, GroundStats, main
from nsl_groundstation.recorder import Outputs
from nsl_runtime import ZenohOptions, zenoh_config
from nsl_schemas import Keys, encode
from nsl_schemas.messages import Message, Mission
from rich.console import Console
from typer.testing import CliRunner

from .conftest import free_port
from .rrd import blueprint_count, read_rrd, texts
from .scene import SAFE_REASON, frame_messages, side_messages

HAZARD_PROOF = "hazard(r12) 0.83 because r_hazard_near_person: near_to(r12, r31) 0.91, person(r31) 0.92"


def _wait(cond, timeout=10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _key(k: Keys, msg: Message) -> str:
    from nsl_schemas.messages import (
        Assessment,
        CameraFrame,
        GatewayStatus,
        Proposal,
        PssgGraph,
        SegmenterLabels,
        VehicleTelemetry,
    )

    return {CameraFrame: k.frame, SegmenterLabels: k.labels, PssgGraph: k.graph, Assessment: k.assessment,
            Proposal: k.proposal, GatewayStatus: k.gateway_status, VehicleTelemetry: k.telemetry,
            Mission: k.mission}[type(msg)]


class Ground:
    """The ground station running on a thread, listening on `endpoint`."""

    def __init__(self, cfg: GroundConfig, endpoint: str, console: Console | None = None) -> None:
        self.stop, self.ready = threading.Event(), threading.Event()
        self.result: dict[str, GroundStats | BaseException] = {}

        def run() -> None:
            try:
                self.result["stats"] = main(cfg, ZenohOptions(listen=[endpoint]), self.stop, console=console, ready=self.ready)
            except BaseException as exc:  # surfaced by `join`
                self.result["error"] = exc

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()
        assert self.ready.wait(10), f"ground station did not come up: {self.result}"

    def join(self, timeout: float = 30.0) -> GroundStats:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "ground station did not end by itself"
        if "error" in self.result:
            raise self.result["error"]
        return self.result["stats"]


class Vehicle:
    """A client session playing the pipeline: publishers on every key, a health queryable, liveliness."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint])))
        self.pubs: dict[str, zenoh.Publisher] = {}
        self.queries = 0
        self.tokens: list = []
        self.queryables: list = []

    def serve_health(self, vehicle: str, health) -> None:
        def on_query(query: zenoh.Query) -> None:
            self.queries += 1
            query.reply(Keys(vehicle).health(health.stage), encode(health))

        self.queryables.append(self.session.declare_queryable(Keys(vehicle).health(health.stage), on_query))
        self.tokens.append(self.session.liveliness().declare_token(Keys(vehicle).alive(health.stage)))

    def put(self, key: str, payload: bytes) -> None:
        pub = self.pubs.get(key)
        if pub is None:
            # BLOCK: under load Zenoh's default (drop after 1 ms queued) can lose a camera frame at
            # the sender, and this test counts every message.
            pub = self.pubs[key] = self.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
            assert _wait(lambda: pub.matching_status.matching), f"no subscriber for {key}"
        pub.put(payload)

    def publish(self, msg: Message) -> None:
        self.put(_key(Keys(msg.vehicle), msg), encode(msg))

    def close(self) -> None:
        for r in self.queryables + self.tokens + list(self.pubs.values()):
            r.undeclare()
        self.session.close()


def test_records_every_schema_counts_malformed_and_reads_back(endpoint, tmp_path):
    out = tmp_path / "ground.rrd"
    cfg = GroundConfig(outputs=Outputs(save=out), max_frames=4, health_period_s=0.1, strict=True, raw=True)
    console = Console(file=io.StringIO(), width=200)
    ground = Ground(cfg, endpoint, console)
    vehicle = Vehicle(endpoint)
    try:
        side = side_messages("uav0")
        health = side[-1]
        vehicle.serve_health("uav0", health)
        for msg in side[:-1]:
            vehicle.publish(msg)
        k = Keys("uav0")
        vehicle.put(k.frame, b"\x00garbage")  # undecodable
        vehicle.put(k.proposal, encode(Mission(mode="safe")))  # valid message, wrong schema for the key
        vehicle.put(k.graph, encode(frame_messages(0, "uav1")[2]))  # uav1's graph on uav0's key
        for frame_id in range(3):
            msgs = frame_messages(frame_id, "uav0")
            for msg in msgs[:-1]:
                vehicle.publish(msg)
            if frame_id == 2:  # the last proposal ends the run: let a health poll land first
                assert _wait(lambda: vehicle.queries >= 1)
            vehicle.publish(msgs[-1])
        for msg in frame_messages(0, "uav1"):  # a second vehicle appears on nsl/*/**
            vehicle.publish(msg)
        stats = ground.join()
    finally:
        vehicle.close()

    assert stats.ended_by == "4 proposal(s)"
    assert stats.proposals == 4 and stats.frames == 4 and stats.vehicles == ["uav0", "uav1"]
    assert dict(stats.malformed) == {k.frame: 1, k.proposal: 1, k.graph: 1}
    assert stats.health_replies >= 1 and stats.render_errors == 0
    assert f"open it with: rerun {out}" in console.file.getvalue()

    e = read_rrd(out)
    for v in ("uav0", "uav1"):
        assert e[f"/{v}/camera/image"]["Image:buffer"], v
        assert e[f"/{v}/camera/segmentation"]["SegmentationImage:buffer"], v
        assert e[f"/{v}/pssg/graph"]["GraphNodes:node_ids"][0] == ["r12", "r31", "r7"]
        assert e[f"/{v}/pssg/graph"]["GraphEdges:edges"]
        assert e[f"/{v}/camera/touchdown"]["Points2D:positions"]
        assert HAZARD_PROOF in texts(e, f"/{v}/proposal/proofs")
        assert SAFE_REASON in texts(e, f"/{v}/proposal/decision")
        assert e[f"/{v}/verdicts/r12"]["Scalars:scalars"]
        assert e[f"/{v}/latency/segmenter/since_capture_ms"]["Scalars:scalars"]
    assert e["/"]["AnnotationContext:context"]  # static class colours, once
    assert len(e["/"]["AnnotationContext:context"]) == 1
    assert e["/uav0/health/segmenter/latency_ms"]["Scalars:scalars"][0] == [12.0, 20.0]
    assert any("segmenter is alive" in t for t in texts(e, "/uav0/health/log"))
    assert e["/uav0/vehicle/altitude_m"]["Scalars:scalars"] and texts(e, "/uav0/gateway/status")
    warnings = texts(e, "/uav0/groundstation/warnings")
    assert len(warnings) == 3 and all("malformed message on nsl/uav0/" in w for w in warnings)
    assert blueprint_count(out) >= 2  # a new layout was sent when uav1 appeared


def test_headless_prints_the_proposal_reasons_and_stage_health(endpoint):
    console = Console(file=io.StringIO(), width=250)
    cfg = GroundConfig(vehicle="uav0", headless=True, max_frames=1, health_period_s=0.1, table_period_s=3600, raw=True)
    ground = Ground(cfg, endpoint, console)
    vehicle = Vehicle(endpoint)
    try:
        vehicle.serve_health("uav0", side_messages("uav0")[-1])
        msgs = frame_messages(7, "uav0")
        for msg in msgs[:-1]:
            vehicle.publish(msg)
        assert _wait(lambda: vehicle.queries >= 1)
        vehicle.publish(msgs[-1])
        stats = ground.join()
    finally:
        vehicle.close()
    text = console.file.getvalue()
    assert stats.proposals == 1
    assert "uav0 frame 7 [safe] LAND on r12 (grass)" in text
    assert f"- {SAFE_REASON}" in text
    assert "proof      " + HAZARD_PROOF in text  # on the screen printed at the end
    assert text.count("LAND on r12 (grass)") == 2  # once as the decision changed, once on that screen
    assert "stage health" in text and "segmenter" in text  # the table, printed at the end
    assert "uav0/segmenter is alive" in text


def test_duration_ends_an_idle_station_and_only_its_vehicle_is_watched(endpoint):
    ground = Ground(GroundConfig(vehicle="uav3", duration_s=1.0), endpoint, Console(file=io.StringIO()))
    vehicle = Vehicle(endpoint)
    try:
        time.sleep(0.3)
        vehicle.session.put(Keys("uav0").frame, encode(frame_messages(0, "uav0")[0]))  # another vehicle: unseen
        stats = ground.join()
    finally:
        vehicle.close()
    assert stats.ended_by == "1 s" and sum(stats.received.values()) == 0


def test_nsl_ground_command(endpoint, tmp_path):
    from nsl_cli.main import app

    runner = CliRunner()
    out = tmp_path / "cli.rrd"
    res = runner.invoke(app, ["ground", "view", "--listen", endpoint, "--save", str(out), "--duration", "0.5"])
    assert res.exit_code == 0, res.output
    assert f"rerun {out}" in res.output and out.stat().st_size > 0

    # No output asked for and no display: the terminal view, said so.
    quiet = runner.invoke(app, ["ground", "view", "--listen", f"tcp/127.0.0.1:{free_port()}", "--duration", "0.3"],
                          env={"DISPLAY": "", "WAYLAND_DISPLAY": ""})
    assert quiet.exit_code == 0 and "no display found: running the terminal view" in quiet.output

    bad = runner.invoke(app, ["ground", "view", "--vehicle", "uav/0", "--headless", "--duration", "0.1"])
    assert bad.exit_code == 2 and "vehicle id" in bad.output
    bad = runner.invoke(app, ["ground", "view", "--save", str(tmp_path / "x.txt"), "--duration", "0.1"])
    assert bad.exit_code == 2 and ".rrd" in bad.output
    bad = runner.invoke(app, ["ground", "view", "--cfg", "nonsense", "--headless", "--duration", "0.1"])
    assert bad.exit_code == 2 and "KEY:VALUE" in bad.output


@pytest.mark.parametrize("n", [0, -1])
def test_config_rejects_bad_budgets(n):
    with pytest.raises(ValueError, match="max_frames"):
        GroundConfig(max_frames=n)
