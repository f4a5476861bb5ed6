"""The fleet: 10 simulated vehicles at 2 Hz (real messages of the recorded pipeline, each vehicle its own
Zenoh client with liveliness and health) through one router into one ground station for a few
seconds: every vehicle is on the overview with its health and latest decision, latency and backlog
are recorded, the backlog stays within the inbox's rings; the ground link's bytes per key are
measured. No timing is asserted."""

from __future__ import annotations

import io
import time

import pytest
from nsl_eval.bench_fleet import LIGHT_BUDGET_KBPS, bandwidth, fleet, table
from nsl_groundstation.fleet import FLEET_ENTITY, FleetOverview
from nsl_schemas import Keys
from nsl_schemas.keys import STAGES
from nsl_schemas.messages import GatewayStatus, Health, Proposal
from rich.console import Console
from typer.testing import CliRunner


def test_ten_vehicles_reach_one_ground_station_and_its_overview(rec):
    doc = fleet(rec, vehicles=10, rate=2.0, duration_s=5.0, ground_process=False, log=lambda m: None)
    assert doc["all_vehicles_on_overview"] and len(doc["per_vehicle"]) == 10
    for v, row in doc["per_vehicle"].items():
        assert 0 < row["shown"] <= row["sent"], v
        assert row["decision"].startswith(("LAND r", "NO SAFE SITE")), v
        assert row["health"] in ("ok", "?"), v  # every stage alive, no errors reported
    assert doc["shown_proposals"] <= doc["sent_proposals"] and doc["sent_proposals"] >= 10 * 8
    lat = doc["latency"]
    assert lat["n"] == doc["shown_proposals"] and lat["p50_ms"] is not None and lat["p95_ms"] >= lat["p50_ms"]
    # The backlog is sampled through the run and bounded by the inbox: at most one ring per admitted
    # key (10 vehicles x (light keys + 6 stages' health and liveliness)), each of bounded depth.
    bl = doc["backlog"]
    assert bl["samples"] >= 5 and len(doc["backlog_series"]) == bl["samples"]
    assert bl["peak"] <= 10 * (6 * 4 + 2 * len(STAGES)) * 256
    g = doc["ground"]
    assert g["malformed"] == 0 and g["errors"] == 0 and g["received"]["nsl.ranker.digest"] > 0
    assert "Fleet: 10 vehicles" in table({"fleet": doc})


def test_bytes_per_key_are_measured_and_the_default_set_is_light(rec):
    doc = bandwidth(rec, rate=5.0, seconds=2.0)
    k = Keys("uav0")
    assert set(doc["default"]) == {*k.downlink()[:5], "<health replies>"}  # no mission was put
    assert {k.frame, k.labels, k.graph, k.assessment} <= set(doc["raw"]) and set(doc["default"]) <= set(doc["raw"])
    # Sizes, not rates: the light set's messages of one frame fit the per-vehicle budget at 5 Hz.
    per_frame = sum(v["mean_bytes"] for key, v in doc["default"].items() if key != "<health replies>")
    assert per_frame * 5 < LIGHT_BUDGET_KBPS * 1000
    assert doc["raw"][k.frame]["mean_bytes"] > 10 * doc["default"][k.thumbnail]["mean_bytes"]
    assert "| **per vehicle** |" in table({"bandwidth": doc})


def _health(v: str, stage: str, errors: int) -> Health:
    return Health(vehicle=v, stage=stage, received=5, processed=5, dropped=0, errors=errors)


def test_the_overview_has_a_row_per_vehicle_with_stage_health_and_decision():
    f = FleetOverview(max_vehicles=3)
    f.on_alive("uav0", "segmenter", True)
    f.on_message(_health("uav0", "segmenter", 0))
    f.on_message(_health("uav0", "segmenter", 2))  # errors rose since the last report
    f.on_alive("uav0", "pssg", True)
    f.on_alive("uav1", "ranker", False)
    now = time.time_ns()
    f.on_message(Proposal(vehicle="uav0", frame_id=4, status="ok", mission="safe", region_id=7, touchdown_px=(1.0, 2.0),
                          score=0.75, produced_ns=now - 20_000_000), shown_ns=now)
    f.on_message(Proposal(vehicle="uav1", frame_id=-1, status="no_safe_site", mission="safe"))  # "stage lost"
    f.on_message(GatewayStatus(vehicle="uav1", state="holding", reason="stage lost", forwarding=False))
    for v in ("uav2", "uav3"):
        f.on_alive(v, "camera", True)
    assert list(f.rows) == ["uav0", "uav1", "uav2"] and f.refused == 1
    r0, r1 = f.rows["uav0"], f.rows["uav1"]
    assert r0.health_text() == "segmenter errors, pssg ok" and r0.worst() == "errors"
    assert r0.decision_text() == "LAND r7 score 0.75" and r0.proposals == 1
    assert r1.worst() == "down" and r1.decision_text() == "NO SAFE SITE" and r1.gateway == "holding"
    assert f.latency_summary() == {"n": 1, "p50_ms": 20.0, "p95_ms": 20.0, "max_ms": 20.0}  # only frame proposals
    f.sample_backlog(3, now=100.0)
    f.sample_backlog(9, now=100.1)  # within the period: only the peak moves
    f.sample_backlog(1, now=100.6)
    assert list(f.backlog) == [(0.0, 3), (0.6, 1)] and f.backlog_peak == 9
    console = Console(file=io.StringIO(), width=200)
    console.print(f.table())
    text = console.file.getvalue()
    assert all(v in text for v in ("uav0", "uav1", "uav2")) and "LAND r7 score 0.75" in text and "down" in text
    [(path, doc)] = f.entries()
    assert path == FLEET_ENTITY and "| uav1 | down |" in f.markdown()
    assert f.summary()["vehicles"]["uav0"]["decision"] == "LAND r7 score 0.75"


@pytest.mark.parametrize("args,words", [
    (["sim", "--vehicles", "0"], "--vehicles"),
    (["sim", "--listen", "tcp/10.0.0.1:7447"], "tcp/127.0.0.1:PORT"),
    (["sim", "--save", "x.txt"], ".rrd"),
    (["bandwidth", "--perception", "lidar", "--seconds", "1"], "--perception"),
])
def test_fleet_cli_refuses_bad_arguments(args, words):
    from nsl_cli.main import app

    res = CliRunner().invoke(app, ["fleet", *args])
    assert res.exit_code == 2 and words in res.output, res.output
