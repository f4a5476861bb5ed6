"""Why / why-not (docs/DESIGN.md#ranking): the ranker's account of a region of its latest frame.

A real assessment (the in-process pipeline on sil:0, where the chosen plaza tile's proximity proofs
are discharged at pixel level) is fed to the real ranker stage over loopback Zenoh; the answers
come back through the codec to the client, `nsl site why`/`why-not` and the ground station's console.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time

import msgpack
import pytest
import zenoh
from nsl_groundstation.mission import MissionConsole
from nsl_ranker import Ranker
from nsl_ranker.service import UPSTREAM, ranker_stage
from nsl_ranker.why import why, why_not
from nsl_runtime import ZenohOptions, run_stage, zenoh_config
from nsl_runtime.ranker_client import RankerClientError, ask_why
from nsl_schemas import Keys, Proposal, decode, encode
from nsl_schemas.messages import Attitude, WhyAnswer

KEYS = Keys("uav0")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _ranked(p: Proposal) -> bool:
    """The ranker ranked the frame (rather than refusing it while an upstream token was not yet seen)."""
    return not any(r.endswith("is not alive: not proposing") for r in p.reasons)


@pytest.fixture(scope="module")
def sil0():
    """sil:0's three frames through the in-process pipeline: the assessments and the last proposal."""
    from nsl_pipeline import Pipeline
    from nsl_sim import render_scenario

    sc = render_scenario("sil", 0, 0, frames=3, size=(240, 320))
    pipe = Pipeline(perception="gt")
    res = [pipe.process(f.rgb, labels=f.labels, intrinsics=f.intrinsics, altitude_m=f.altitude_m,
                        attitude=Attitude(roll=f.roll, pitch=f.pitch, yaw=f.yaw), frame_id=i, stamp_ns=f.stamp_ns)
           for i, f in enumerate(sc.frames)]
    return [r.assessment for r in res], res[-1].proposal


def _chosen_and_runner_up(p: Proposal) -> tuple[int, int, int]:
    passed = [c.region_id for c in p.candidates if c.passed_gate]
    failed = [c.region_id for c in p.candidates if not c.passed_gate]
    return p.region_id, passed[1], failed[0]


def test_why_names_the_discharged_proofs_with_their_measured_clearance(sil0):
    assessments, proposal = sil0
    r = Ranker()
    for a in assessments:
        p = r.update(a)
    assert (p.status, p.region_id) == ("ok", proposal.region_id)
    a = why(r, p.region_id)
    assert a.found and a.verdict == "chosen" and a.chosen_id == p.region_id and a.frame_id == 2
    discharged = [c for c in a.hazard_proofs if c.status == "discharged"]
    assert discharged, a.lines
    for c in discharged:
        if c.neighbour is not None:  # a proximity proof: measured from the touchdown point
            assert c.clearance_m is not None and c.clearance_m >= c.required_m
            assert f"{c.clearance_m:.1f} m from" in c.how and f"{c.neighbour}" in c.how
            # The distance is the one the ranker measured: at least the clear disk's radius.
            assert c.clearance_m >= p.clearance_m - 1e-9
    assert a.hazard > 0.5 and a.own_hazard < 0.3  # the reasoner's region-level P vs what the gate read
    assert (a.frames_window, a.frames_present, a.gate_passed) == (3, 3, True)
    assert a.terms and sum(a.terms.values()) == pytest.approx(p.score)
    assert any("[discharged]" in line for line in a.lines) and any("checked at pixel level" in line for line in a.lines)


def test_why_not_says_which_term_or_test_the_region_loses_on(sil0):
    assessments, _ = sil0
    r = Ranker()
    for a in assessments:
        p = r.update(a)
    chosen, runner_up, rejected = _chosen_and_runner_up(p)
    a = why_not(r, runner_up)
    assert a.lines[0].startswith(f"why not region {runner_up} over region {chosen}")
    assert "it loses on" in a.lines[0] and a.score <= p.score
    b = why_not(r, rejected)
    assert "it is not a candidate" in b.lines[0] and b.failures and b.verdict not in ("chosen", "passed")
    assert why_not(r, chosen).lines[0].endswith("it is the chosen region")
    missing = why_not(r, 10**9)
    assert not missing.found and "is not in frame 2" in missing.lines[0]


@pytest.fixture
def ranker_with_frames(sil0):
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=run_stage, args=(ranker_stage("uav0"), "uav0", ZenohOptions(listen=[endpoint]), stop,
                                                     ready), daemon=True)
    thread.start()
    assert ready.wait(10)
    proposals: list[Proposal] = []
    with zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint]))) as s, \
            s.declare_subscriber(KEYS.proposal, lambda smp: proposals.append(decode(smp.payload.to_bytes()))):
        tokens = [s.liveliness().declare_token(KEYS.alive(st)) for st in UPSTREAM]
        pub = s.declare_publisher(KEYS.assessment)
        time.sleep(0.3)
        for a in sil0[0]:  # each until it was ranked (not answered "stage X is not alive" before the tokens arrived)
            assert _wait(lambda a=a: any(p.frame_id == a.frame_id and _ranked(p) for p in proposals)
                         or pub.put(encode(a)))
        yield endpoint, s, next(p for p in proposals if p.frame_id == 2 and _ranked(p))
        for t in tokens:
            t.undeclare()
    stop.set()
    thread.join(10)


def test_why_over_zenoh_matches_the_core_and_bad_queries_are_answered_and_counted(ranker_with_frames):
    _, s, p = ranker_with_frames
    chosen, runner_up, _ = _chosen_and_runner_up(p)
    a = ask_why(s, "uav0", chosen)
    assert isinstance(a, WhyAnswer) and a.found and a.verdict == "chosen"
    assert any(c.status == "discharged" and c.clearance_m is not None for c in a.hazard_proofs)
    b = ask_why(s, "uav0", runner_up, "why_not")
    assert b.question == "why_not" and f"over region {chosen}" in b.lines[0]
    # A hostile selector: answered with a one-line refusal, counted, and the ranker keeps serving.
    replies = [decode(r.ok.payload.to_bytes()) for r in s.get(f"{KEYS.why}?region=1e999;question=x", timeout=5) if r.ok]
    assert replies and not replies[0].found and replies[0].lines[0].startswith("bad query")
    health = [decode(r.ok.payload.to_bytes()) for r in s.get(KEYS.health("ranker"), timeout=5) if r.ok][0]
    assert health.error_kinds.get("why:query") == 1
    assert ask_why(s, "uav0", chosen).found


def test_a_hostile_why_reply_is_refused_by_the_client():
    """The client decodes the answer with the codec: a reply with a NaN clearance is an error, not data."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    good = WhyAnswer(question="why", region_id=3, found=True, clearance_m=1.0)
    wire = msgpack.unpackb(encode(good), raw=False)
    wire["clearance_m"] = float("nan")
    evil = msgpack.packb(wire, use_bin_type=True)
    with zenoh.open(zenoh_config(ZenohOptions(listen=[endpoint]))) as srv, \
            srv.declare_queryable(KEYS.why, lambda q: q.reply(KEYS.why, evil)), \
            zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint]))) as cli:
        time.sleep(0.3)
        with pytest.raises(RankerClientError, match="unreadable reply") as exc:
            ask_why(cli, "uav0", 3)
    assert exc.value.kind == "reply"


def test_cli_site_why_and_the_ground_console(ranker_with_frames):
    endpoint, s, p = ranker_with_frames
    chosen, runner_up, _ = _chosen_and_runner_up(p)
    res = subprocess.run([sys.executable, "-m", "nsl_cli.main", "site", "why-not", str(runner_up), "--connect", endpoint,
                          "--json", "-"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["schema"] == "nsl.ranker.why" and doc["region_id"] == runner_up and doc["chosen_id"] == chosen
    assert res.stderr.startswith(f"why not region {runner_up} over region {chosen}")
    res = subprocess.run([sys.executable, "-m", "nsl_cli.main", "site", "why", "999999", "--connect", endpoint],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "is not in frame 2" in res.stdout
    console = MissionConsole(s, "uav0", latest=lambda: p)
    assert any("[discharged]" in line for line in console.handle(f"why {chosen}"))
    assert console.handle("why-not runner-up")[0].startswith(f"why not region {runner_up} over region {chosen}")
    assert MissionConsole(s, "uav0").handle("why chosen")[0] == "error: no chosen region in the latest proposal"
    out = console.handle("set rescue 150,110")
    assert out[0].startswith("ranker of uav0: rescue active (seq 2), target N ")
    assert console.handle("hold")[0].startswith("ranker of uav0: rescue hold (seq 3)")
    assert console.handle("set safe 1,2") == ["error: mission safe takes no target"]
    assert console.handle("fly away")[0].startswith("error: cannot read 'fly away'")


def test_the_ground_station_view_takes_mission_commands_on_stdin(ranker_with_frames):
    endpoint, _, p = ranker_with_frames
    res = subprocess.run([sys.executable, "-m", "nsl_cli.main", "ground", "view", "--headless", "--vehicle", "uav0",
                          "--mission", "--connect", endpoint, "--duration", "8"],
                         input=f"show\nwhy {p.region_id}\nset rescue 150,110\nhold\n", capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    out = res.stdout
    assert "[frame F]" in out  # the console's help, printed as text (not as rich markup)
    assert "mission console for uav0" in out and "ranker of uav0: safe active (seq 1)" in out
    assert f"region {p.region_id} (" in out and "CHOSEN" in out and "[discharged]" in out
    assert "ranker of uav0: rescue active (seq 2)" in out and "ranker of uav0: rescue hold (seq 3)" in out
    res = subprocess.run([sys.executable, "-m", "nsl_cli.main", "ground", "view", "--headless", "--mission"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "--mission needs one vehicle" in res.stderr
