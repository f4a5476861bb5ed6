"""The terminal view (docs/DESIGN.md#ground-station) and the fleet overview, checked on their text.

The screen is rendered into a recording rich Console of 100 x 30: the mission and its seq, the
rule set and its change, the gateway, the decision, why here (the ranker's answer: gate, score
terms, clearance, every proof kept or discharged, a discharged one with its clearance in metres
from the neighbour it names), why not the runner-up, and nothing wider or taller than the
terminal. End to end, the real ranker stage ranks real assessments of the in-process pipeline
(sil:0) over loopback Zenoh and answers the ground station's why queries, on the light downlink
and on `--raw`; a mission change and a rule-set change show up on the screen.
"""

from __future__ import annotations

import dataclasses
import io
import itertools
import threading
import time

import pytest
import zenoh
from nsl_groundstation.app import GroundConfig, main
from nsl_groundstation.fleet import FleetOverview
from nsl_groundstation.headless import HeadlessView, why_lines
from nsl_runtime import ZenohOptions, zenoh_config
from nsl_schemas import Keys, decode, encode
from nsl_schemas.messages import Attitude, Candidate, GatewayStatus, Health, Proposal
from rich.console import Console

from .scene import GRASS, ROOF, frame_messages, side_messages, why_answer

WIDTH, HEIGHT = 100, 30


def _screen(view: HeadlessView, width: int = WIDTH, height: int = HEIGHT) -> list[str]:
    console = Console(record=True, width=width, height=height, file=io.StringIO(), color_system=None)
    console.print(view.render(width=width, height=height))
    return console.export_text().rstrip("\n").split("\n")


def _scene_view() -> tuple[HeadlessView, Proposal]:
    msgs = frame_messages(5)
    a, p = msgs[3], msgs[4]
    p = dataclasses.replace(p, mission_seq=2, rules="landing.scl@abcd1234", reasons=[
        *p.reasons, "also kept off: 3 m2 of slope or step the relief cue saw (nearest 1.2 m from the touchdown point)"],
        candidates=[*p.candidates, Candidate(region_id=ROOF, score=0.3, passed_gate=True,
                                              reasons=["score 0.30 = 0.25*safety 0.30"])])
    view = HeadlessView(Console(file=io.StringIO(), width=WIDTH), live=False)
    for stage in ("camera", "segmenter", "pssg"):
        view.fleet.on_alive("uav0", stage, True)
    view.fleet.on_message(p)
    view.on_assessment(a)
    view.on_proposal(dataclasses.replace(p, frame_id=4, rules=a.rules, mission_seq=1), None)
    view.on_proposal(p, None)
    gw = side_messages()[0]
    view.on_gateway(gw, None)
    view.fleet.on_message(gw)
    return view, p


def test_the_screen_shows_why_here_from_the_proposal_then_from_the_rankers_answer():
    view, p = _scene_view()
    lines = _screen(view)
    text = "\n".join(lines)
    assert lines[0].startswith("uav0  frame 5  mission safe #2  rules landing.scl@abcd1234")
    assert "gateway forwarding (3 targets)  stages 3/3 alive  proposal " in lines[1]
    assert "LAND on r12 (grass)  score 0.81  clearance 2.5 m  fwd +1.0 m right -0.5 m" in text
    # Before the ranker answered: the proposal's reasons and the assessment's proofs, said to be unchecked.
    assert "why here (the proposal's reasons; no answer from the ranker yet)" in text
    assert "- mission safe: region 12 (grass) chosen, score 0.81" in text
    assert "hazard(r12) 0.83 because r_hazard_near_person" in text and "no proof is marked discharged" in text
    assert "why not r7 (roof): score 0.30 = 0.25*safety 0.30" in text
    assert "RULE SET CHANGED at frame 5: landing.scl#abc -> landing.scl@abcd1234" in text
    assert "mission safe #1 -> safe #2 in force from frame 5" in text

    view.on_why(why_answer("uav0", 5, GRASS, "why"))
    lines = _screen(view)
    text = "\n".join(lines)
    assert "why here (the ranker's answer)" in text
    assert "seen in 5 of 5 frames, passed; P(hazard) 0.12 as a region, 0.00 its own after" in text
    assert "DISCHARGED hazard 0.83 via r_hazard_near_person: near_to(r12, r31) 0.91, person(r31) 0.92" in text
    assert "clear: 3.4 m from r31 (person), need 2.5 m (checked at pixel level)" in text
    assert "kept off   3 m2 of slope or step the relief cue saw" in text  # the relief, from the proposal
    assert "no proof is marked discharged" not in text
    assert len(lines) <= HEIGHT and max(len(line) for line in lines) <= WIDTH


def test_a_small_terminal_gets_a_cut_screen_that_says_so():
    view, _ = _scene_view()
    view.on_why(why_answer("uav0", 5, GRASS, "why"))
    lines = _screen(view, width=70, height=12)
    assert len(lines) == 12 and max(len(line) for line in lines) <= 70
    assert lines[0].startswith("uav0  frame 5") and "LAND on r12 (grass)" in lines[2]
    text = "\n".join(lines)
    assert "DISCHARGED hazard" in text and "more line(s): nsl site why 12" in text  # why here before the changes
    assert "why not r7 (roof)" in text and "gateway forwarding: proposal valid" in lines[-1]  # the newest change


def test_piped_output_is_one_line_per_change_not_per_proposal():
    console = Console(file=io.StringIO(), width=WIDTH)
    view = HeadlessView(console, live=False, top_reasons=1)
    msgs = frame_messages(1)
    for frame in range(1, 6):  # the same decision five times
        view.on_proposal(dataclasses.replace(msgs[4], frame_id=frame), dataclasses.replace(msgs[3], frame_id=frame))
    view.on_proposal(Proposal(vehicle="uav0", frame_id=6, status="no_safe_site", mission="safe",
                              reasons=["no safe site under mission safe: all 3 regions rejected"]), None)
    view.on_alive("uav0", "segmenter", False)
    out = console.file.getvalue()
    assert out.count("LAND on r12 (grass)") == 1 and out.count("uav0 frame 6 [safe] NO SAFE SITE") == 1
    assert "uav0/segmenter went away" in out and "1 more reason(s)" in out
    view.close()  # the screen once more, and the stage health table
    assert "NO SAFE SITE" in console.file.getvalue().split("ground station")[-1]


def test_why_lines_read_for_a_person():
    a = why_answer("uav0", 5, GRASS, "why")
    a = dataclasses.replace(a, terms={"safety": 0.41, "flatness": 0.2, "size": 0.0}, score=0.61,
                            lines=["region 12 (grass) in frame 5, mission safe (seq 2): CHOSEN",
                                   "  reasoner: P(hazard) 0.12 (the ranker's own wording, rebuilt below)"])
    text = [line.plain for line in why_lines(a, 80)]
    assert text[0] == "region 12 (grass) in frame 5, mission safe (seq 2): CHOSEN"
    assert text[1].startswith("  reasoner   P(hazard) 0.12 as a region, 0.00 its own after discharging")
    assert "  score      0.61 = safety 0.41 + flatness 0.20" in text  # the zero term left out
    # Without the frame's classes the neighbour is named in the ranker's words.
    joined = " ".join(t.strip() for t in text)
    assert "DISCHARGED hazard 0.83 via r_hazard_near_person: near_to(12, 31)" in joined
    assert "the touchdown point is 3.4 m from person 31 (need 2.5 m)" in joined
    assert max(len(t) for t in text) <= 80
    missing = dataclasses.replace(a, found=False, lines=["region 99 is not in frame 5 (3 regions: 7..31)"])
    assert [line.plain for line in why_lines(missing)] == ["region 99 is not in frame 5 (3 regions: 7..31)"]


def test_the_fleet_puts_a_problem_at_the_top_and_flags_a_vehicle_gone_quiet():
    f = FleetOverview(quiet_after_s=5.0)
    now = time.monotonic()
    for v in ("uav0", "uav1", "uav2", "uav3"):
        f.on_alive(v, "camera", True)
        f.on_alive(v, "ranker", True)
        f.on_message(Proposal(vehicle=v, frame_id=1, status="ok", mission="safe", region_id=4, touchdown_px=(1.0, 2.0), score=0.7,
                              produced_ns=time.time_ns()))
    f.on_alive("uav2", "ranker", False)
    f.rows["uav3"].decided_mono = now - 60.0  # its last proposal a minute ago
    f.on_message(Health(vehicle="uav1", stage="camera", received=1, processed=1, dropped=0, errors=0))
    f.on_message(Health(vehicle="uav1", stage="camera", received=2, processed=1, dropped=0, errors=3))
    f.on_message(GatewayStatus(vehicle="uav0", state="forwarding", reason="", forwarding=True))
    assert [r.vehicle for r in f.order(now)] == ["uav2", "uav3", "uav1", "uav0"]
    assert [f.rows[v].status(now) for v in ("uav2", "uav3", "uav1", "uav0")] == ["down", "quiet", "errors", "ok"]
    assert f.rows["uav2"].stages_text() == "1/2 alive, lost ranker"
    lines = [line.plain for line in f.lines(WIDTH, now)]
    assert lines[0] == "fleet: 4 vehicle(s), 3 need attention"
    assert lines[1].split() == ["vehicle", "status", "age", "s", "latest", "decision", "gateway", "stages"]
    assert lines[2].startswith("uav2    down      0.0 LAND r4 score 0.70") and lines[2].endswith("1/2 alive, lost ranker")
    assert lines[3].startswith("uav3    quiet    60.0 LAND r4 score 0.70")
    assert lines[5].startswith("uav0    ok        0.0 LAND r4 score 0.70     forwarding  2/2 alive")
    assert max(len(line) for line in lines) <= WIDTH
    short = [line.plain for line in f.lines(WIDTH, now, limit=2)]
    assert short[-1] == "... 2 more vehicle(s), all of them no worse"
    doc = f.summary()
    assert doc["order"][:2] == ["uav2", "uav3"] and doc["vehicles"]["uav3"]["quiet"]
    assert doc["vehicles"]["uav2"]["alive"] == "1/2 alive, lost ranker"
    # Several vehicles on the terminal view: the fleet first, then the top vehicle's details.
    view = HeadlessView(Console(file=io.StringIO(), width=WIDTH), live=False, fleet=f)
    screen = _screen(view)
    assert screen[0] == "fleet: 4 vehicle(s), 3 need attention" and screen[2].startswith("uav2")
    assert any(line.startswith("uav2  frame") or line.startswith("uav2") for line in screen[6:])
    assert len(screen) <= HEIGHT


def test_nsl_fleet_sim_prints_the_worst_vehicle_first():
    from nsl_cli.commands.fleet import vehicle_rows

    row = {"sent": 10, "shown": 10, "health": "ok", "decision": "LAND r4 score 0.70", "status": "ok",
           "alive": "6/6 alive", "age_s": 0.4, "quiet": False}
    doc = {"per_vehicle": {"uav0": row, "uav1": {**row, "status": "quiet", "quiet": True, "age_s": 9.0},
                           "uav2": {**row, "status": "down", "alive": "5/6 alive, lost pssg"}},
           "order": ["uav2", "uav1", "uav0"]}
    lines = vehicle_rows(doc)
    assert lines[0] == "! uav2: down, 10/10 proposals shown, stages 5/6 alive, lost pssg, latest LAND r4 score 0.70 (0.4 s old at the end)"
    assert lines[1].startswith("! uav1: quiet") and lines[1].endswith("(GONE QUIET)")
    assert lines[2].startswith("  uav0: ok")


def test_live_mode_redraws_in_place():
    """On a terminal the view is a rich Live display: the screen is redrawn with cursor moves."""
    buf = io.StringIO()
    console = Console(file=buf, width=WIDTH, height=HEIGHT, force_terminal=True, color_system=None)
    view = HeadlessView(console, refresh_hz=0)  # a terminal: live by default; every tick redraws
    assert view.live
    msgs = frame_messages(1)
    for frame in range(1, 4):
        view.on_proposal(dataclasses.replace(msgs[4], frame_id=frame), msgs[3])
        view.tick()
    view.close()
    out = buf.getvalue()
    assert "\x1b[2K" in out or "\x1b[1A" in out  # lines erased / cursor moved up: redrawn, not appended
    assert out.count("why here") >= 3  # one screen per redraw, the last one current
    assert out.rsplit("uav0  frame", 1)[1].startswith(" 3")


# -- end to end: the real ranker stage, real pipeline messages, real Zenoh -----------------------------


@pytest.fixture(scope="module")
def sil0():
    """sil:0's three frames through the in-process pipeline (ground-truth perception): the assessments."""
    from nsl_pipeline import Pipeline
    from nsl_sim import render_scenario

    sc = render_scenario("sil", 0, 0, frames=3, size=(240, 320))
    pipe = Pipeline(perception="gt")
    return [pipe.process(f.rgb, labels=f.labels, intrinsics=f.intrinsics, altitude_m=f.altitude_m,
                         attitude=Attitude(roll=f.roll, pitch=f.pitch, yaw=f.yaw), frame_id=i,
                         stamp_ns=f.stamp_ns).assessment for i, f in enumerate(sc.frames)]


def _wait(cond, timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("raw", [False, True], ids=["light", "raw"])
def test_the_terminal_view_over_zenoh_with_the_real_ranker(sil0, endpoint, raw):
    from nsl_ranker.service import UPSTREAM, ranker_stage
    from nsl_runtime import run_stage
    from nsl_runtime.ranker_client import set_mission

    keys = Keys("uav0")
    stop, ranker_ready = threading.Event(), threading.Event()
    ranker = threading.Thread(target=run_stage, args=(ranker_stage("uav0"), "uav0", ZenohOptions(listen=[endpoint]),
                                                      stop, ranker_ready), daemon=True)
    ranker.start()
    assert ranker_ready.wait(20)
    console = Console(file=io.StringIO(), width=WIDTH, height=HEIGHT)
    ground_ready, ground_stop, result = threading.Event(), threading.Event(), {}
    cfg = GroundConfig(vehicle="uav0", headless=True, raw=raw, health_period_s=3600, table_period_s=3600,
                       why_period_s=0.2)
    ground = threading.Thread(target=lambda: result.setdefault("stats", main(
        cfg, ZenohOptions(mode="client", connect=[endpoint]), ground_stop, console=console, ready=ground_ready)),
        daemon=True)
    ground.start()
    proposals: list[Proposal] = []
    try:
        assert ground_ready.wait(20)
        with zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint]))) as s, \
                s.declare_subscriber(keys.proposal, lambda smp: proposals.append(decode(smp.payload.to_bytes()))):
            tokens = [s.liveliness().declare_token(keys.alive(st)) for st in UPSTREAM]
            pub = s.declare_publisher(keys.assessment)

            def ranked(a) -> bool:  # each frame until the ranker ranked it (its upstream's tokens arrived)
                return any(p.frame_id == a.frame_id and not any("is not alive" in r for r in p.reasons)
                           for p in proposals)

            def offer(a) -> bool:
                # Each resend 1 ns later: the ranker drops an input no newer than the last it took
                # (`replica.FrameOrder`), so a frame taken before the tokens arrived would never count.
                tries = itertools.count()
                return _wait(lambda: ranked(a) or pub.put(encode(dataclasses.replace(a, stamp_ns=a.stamp_ns
                                                                                      + next(tries)))))

            for a in sil0:
                assert offer(a)
            chosen = next(p for p in reversed(proposals) if p.frame_id == 2).region_id
            assert chosen is not None
            # Piped, the first answers about the new decision are printed: the chosen site's, a runner-up's.
            assert _wait(lambda: f"uav0 why here, r{chosen} (" in console.file.getvalue()), console.file.getvalue()
            assert _wait(lambda: "uav0 why not r" in console.file.getvalue()), console.file.getvalue()
            # The operator switches the mission; the deployed rule set changes (a new identity).
            set_mission(s, "uav0", "emergency")
            later = dataclasses.replace(sil0[-1], frame_id=3, rules="landing.scl@0badc0de")
            assert offer(later)
            assert _wait(lambda: "in force from frame 3" in console.file.getvalue())
            last = next(p for p in reversed(proposals) if p.frame_id == 3)
            assert last.status == "ok" and last.region_id is not None
            if last.region_id != chosen:  # a new decision: its answers are printed anew
                assert _wait(lambda: f"uav0 why here, r{last.region_id} (" in console.file.getvalue()), \
                    console.file.getvalue()
            ground_stop.set()  # before the tokens go: the last screen shows the vehicle whole
            ground.join(30)
            for t in tokens:
                t.undeclare()
    finally:
        ground_stop.set()
        ground.join(30)
        stop.set()
        ranker.join(10)
    assert not ground.is_alive() and "stats" in result
    out = console.file.getvalue()
    screen = out.split("─ ground station ─")[-1]  # the last screen, printed at the end
    assert "uav0  frame 3  mission emergency #2  rules landing.scl@0badc0de" in screen
    assert f"LAND on r{last.region_id}" in screen and "why here (the ranker's answer" in screen
    assert "DISCHARGED hazard" in screen and "clear: " in screen and " m from r" in screen
    assert "why not r" in screen  # the runner-up, with what it loses on (printed below when its answer came)
    assert "score " in out.split("uav0 why not r", 1)[1].split("\n", 1)[0]
    assert "RULE SET CHANGED at frame 3:" in screen and "-> landing.scl@0badc0de" in screen
    assert "mission safe #1 -> emergency #2 in force from frame 3" in screen
    # Piped, the decision was printed once per change, not once per proposal.
    assert out.count("LAND on r") <= 4
    stats = result["stats"]
    assert stats.why_asked >= 1 and stats.received["nsl.ranker.why"] >= 1 and not stats.errors
