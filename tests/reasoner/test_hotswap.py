"""Rule hot swap: the vetting core (`nsl_reasoner.hotswap`) and a real reasoner stage over loopback Zenoh.

A good rule set is taken (the next assessment carries its identity and its verdicts); one that
fails to compile, fails lint or fails a shipped fixture is refused with the reason and the old set
keeps running; oversized and garbage payloads are refused and counted in the stage's health.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest
import zenoh
from nsl_reasoner.bridge import Reasoner, load_rules, rules_identity
from nsl_reasoner.fixtures import DEFAULT_ATTRIBUTES, fixture_graph
from nsl_reasoner.hotswap import MAX_RULES_BYTES, RulesRefused, vet_isolated, vet_rules
from nsl_reasoner.service import MAX_QUERY_BYTES, reasoner_stage
from nsl_rulebench.deploy import send_rules
from nsl_runtime import ZenohOptions, run_stage, zenoh_config
from nsl_schemas import Assessment, Health, Keys, PssgGraph, RuleSet, RuleSetReply, decode, encode
from nsl_schemas.messages import Region
from nsl_schemas.taxonomy import CLASS_ID, NUM_CLASSES

KEYS = Keys("uav0")
TEXT, SHIPPED_ID = load_rules()
# min_area_m2 13 -> 14: passes every shipped fixture, and a 13.5 m2 lawn becomes too small
AREA14 = TEXT.replace("rel min_area_m2(13)", "rel min_area_m2(14)", 1)
assert AREA14 != TEXT


def _region(rid: int, cls: str, area: float) -> Region:
    post = [0.0] * NUM_CLASSES
    post[CLASS_ID[cls]] = 1.0
    return Region(id=rid, cls=CLASS_ID[cls], posterior=post, area_m2=area, centroid_px=(50.0, 50.0),
                  bbox_px=(0, 0, 1, 1), attributes=dict(DEFAULT_ATTRIBUTES), age=5)


def _graph(frame: int = 0) -> PssgGraph:
    g = fixture_graph([_region(1, "grass", 13.5), _region(2, "paved_area", 100.0)], [], frame_id=frame)
    g.vehicle = "uav0"
    return g


# ------------------------------------------------------------------------------------ the core

REFUSED = [
    # (case, name, text, kind, text in the reason)
    ("syntax error", "bad.scl", TEXT.replace("rel landable(x) =", "rel landable(x) = = ", 1), "compile",
     "bad.scl:"),
    ("unknown predicate", "typo.scl", TEXT.replace("grass(x) or gravel(x)", "grass(x) or gravle(x)", 1), "lint",
     "unknown-predicate"),
    ("hazard rule cut off from hazard", "cut.scl",
     TEXT.replace('@name("r_hazard_irregular")\nrel hazard(x)', '@name("r_hazard_irregular")\nrel hazard_irr(x)', 1),
     "lint", "hazard-unreachable"),
    ("no candidate at all: fixtures fail", "nocand.scl",
     TEXT.replace("rel min_candidate_pct(5)", "rel min_candidate_pct(101)", 1), "fixtures", "fixture clean_safe"),
    ("irregular shapes no longer a hazard: the irregular fixture fails", "noirr.scl",
     TEXT.replace('@name("r_hazard_irregular")\nrel hazard(x) = candidate(x), not is_regular_shape(x)\n', "", 1),
     "fixtures", "fixture irregular region 1"),
    ("a path, not a file name", "../landing.scl", TEXT, "name", "plain file name"),
    ("not a .scl file", "landing.txt", TEXT, "name", "plain file name"),
    ("a NUL byte", "nul.scl", TEXT + "\x00", "bytes", "U+0000"),
    ("an escape sequence", "esc.scl", "// \x1b[2J\n" + TEXT, "bytes", "esc.scl:1:4"),
    ("a lone surrogate", "sur.scl", TEXT + "\ud800", "bytes", "U+D800"),
    ("over the size limit", "big.scl", TEXT + "//" + "x" * MAX_RULES_BYTES, "size", "more than the"),
]


@pytest.mark.parametrize("name,text,kind,why", [c[1:] for c in REFUSED], ids=[c[0] for c in REFUSED])
def test_vet_refuses_with_the_kind_and_a_reason(name, text, kind, why):
    with pytest.raises(RulesRefused) as info:
        vet_rules(name, text)
    assert info.value.kind == kind, str(info.value)
    assert why in str(info.value)
    assert len(str(info.value)) <= 1000  # one readable line in the reply


def test_vet_takes_a_good_set_keeps_provenance_and_changes_the_verdict():
    old = Reasoner(k=2)
    vetted = vet_rules("area14.scl", AREA14, like=old)
    assert vetted.identity == rules_identity("area14.scl", AREA14) != SHIPPED_ID
    assert vetted.cases >= 20 and vetted.reasoner.k == 2 and vetted.reasoner.provenance == old.provenance
    before = {v.id: v for v in old.assess(_graph()).verdicts}
    after = {v.id: v for v in vetted.reasoner.assess(_graph()).verdicts}
    assert before[1].safe > 0.9 and after[1].safe == 0.0  # the 13.5 m2 lawn: now too small
    assert after[1].hazard_proofs[0].rules == ["r_hazard_small"]
    assert before[2].safe == pytest.approx(after[2].safe)  # the 100 m2 paving: unchanged


# lints clean and compiles, but its fixture runs derive a 4000 x 4000 cross product in one join
BOMB = TEXT.replace("query landable", "type n(x: i32)\nrel n(0)\nrel n(x + 1) = n(x), x < 4000\n"
                    "rel big(x, y) = n(x), n(y)\n@name(\"r_hazard_big\")\nrel hazard(x) = candidate(x), big(x, y)\n"
                    "query landable", 1)


@pytest.mark.parametrize("limits,why", [
    ({"max_mb": 300}, "over 300 MiB"),  # the address-space cap ends the child
    ({"timeout_s": 0.5, "max_mb": 4096}, "took more than 0.5 s"),  # the clock ends it first
])
def test_an_exploding_set_is_refused_by_the_isolated_vetting(limits, why):
    with pytest.raises(RulesRefused) as info:
        vet_isolated("bomb.scl", BOMB, **limits)
    assert info.value.kind == "budget" and why in str(info.value)


def test_the_isolated_vetting_gives_what_vet_rules_gives():
    like = Reasoner(k=2)
    a, b = vet_isolated("area14.scl", AREA14, like=like), vet_rules("area14.scl", AREA14, like=like)
    assert (a.identity, a.cases, a.warnings, a.reasoner.k) == (b.identity, b.cases, b.warnings, 2)
    assert [v.safe for v in a.reasoner.assess(_graph()).verdicts] == [v.safe for v in b.reasoner.assess(_graph()).verdicts]
    with pytest.raises(RulesRefused) as info:
        vet_isolated(*REFUSED[1][1:3])
    assert info.value.kind == "lint" and "unknown-predicate" in str(info.value)


def test_the_identity_is_the_content_hash():
    assert SHIPPED_ID.split("@")[1] == rules_identity("other.scl", TEXT).split("@")[1]
    assert rules_identity("landing.scl", TEXT + " ") != SHIPPED_ID


# ------------------------------------------------------------------------------ a real stage


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout: float = 15.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _raw_query(s: zenoh.Session, payload: bytes) -> RuleSetReply:
    for reply in s.get(KEYS.rules, payload=payload, timeout=10):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes())
    raise AssertionError("no reply to a rules query")


def _in_force(s: zenoh.Session) -> RuleSet:
    for reply in s.get(KEYS.rules_in_force, timeout=5):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes())
    raise AssertionError("no reply on the rule set in force")


def _health(s: zenoh.Session) -> Health:
    for reply in s.get(KEYS.health("reasoner"), timeout=5):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes())
    raise AssertionError("no health reply")


@pytest.fixture
def stage():
    """A real reasoner stage listening on loopback; yields its endpoint."""
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=run_stage, args=(reasoner_stage("uav0"), "uav0", ZenohOptions(listen=[endpoint]),
                                                      stop, ready), daemon=True)
    thread.start()
    assert ready.wait(15)
    yield endpoint
    stop.set()
    thread.join(10)
    assert not thread.is_alive()


def test_a_running_reasoner_takes_a_good_set_and_refuses_bad_ones(stage):
    ground = ZenohOptions(connect=[stage])
    assessments: list[Assessment] = []
    frame = [0]
    with zenoh.open(zenoh_config(ground)) as s, \
            s.declare_subscriber(KEYS.assessment, lambda smp: assessments.append(decode(smp.payload.to_bytes()))):
        pub = s.declare_publisher(KEYS.graph)
        time.sleep(0.3)

        def next_assessment() -> Assessment:
            """Publish a new frame until its assessment arrives (the stage keeps only the newest input)."""
            frame[0] += 1
            f = frame[0]

            def arrived() -> bool:
                if any(a.frame_id == f for a in assessments):
                    return True
                pub.put(encode(_graph(f)))
                return False

            assert _wait(arrived)
            return next(a for a in assessments if a.frame_id == f)

        first = next_assessment()
        assert first.rules == SHIPPED_ID and first.verdicts[0].safe > 0.9
        assert _in_force(s).text == TEXT

        # a good set: taken, the very next frame carries it and its verdicts
        res = send_rules(ground, "uav0", "area14.scl", AREA14)
        assert [r.accepted for r in res.replies] == [True], res
        new_id = rules_identity("area14.scl", AREA14)
        assert res.replies[0].rules == new_id and f"replaces {SHIPPED_ID}" in res.replies[0].reason
        swapped = next_assessment()
        assert swapped.rules == new_id and swapped.verdicts[0].safe == 0.0
        in_force = _in_force(s)  # what a recorder asks for: the text behind the identity
        assert (in_force.name, in_force.text) == ("area14.scl", AREA14)

        # bad sets, sent past the CLI's own check: refused with the reason, the set in force stays
        for _case, name, text, kind, why in REFUSED[:4]:  # compile, lint, lint, fixtures
            res = send_rules(ground, "uav0", name, text)
            assert len(res.replies) == 1 and not res.replies[0].accepted, res
            r = res.replies[0]
            assert (r.kind, r.rules) == (kind, new_id) and why in r.reason, r
            after = next_assessment()
            assert after.rules == new_id and after.verdicts[0].safe == 0.0

        # hostile payloads: too large, garbage, another message, another vehicle
        big = _raw_query(s, b"\x00" * (MAX_QUERY_BYTES + 1))
        assert (big.accepted, big.kind, big.rules) == (False, "size", new_id)
        junk = _raw_query(s, b"\xc1\xff not msgpack")
        assert (junk.accepted, junk.kind) == (False, "decode")
        empty = _raw_query(s, b"")
        assert (empty.accepted, empty.kind) == (False, "decode") and "no rule set" in empty.reason
        other = _raw_query(s, encode(first))
        assert (other.accepted, other.kind) == (False, "schema")
        foreign = _raw_query(s, encode(RuleSet(vehicle="uav7", name="landing.scl", text=TEXT)))
        assert (foreign.accepted, foreign.kind) == (False, "vehicle")
        h = _health(s)
        assert h.error_kinds == {"rules:compile": 1, "rules:lint": 2, "rules:fixtures": 1, "rules:size": 1,
                                 "rules:decode": 2, "rules:schema": 1, "rules:vehicle": 1}, h.error_kinds
        assert "refused a rule set" in h.last_error
        assert next_assessment().rules == new_id

        # and back to the shipped rules
        res = send_rules(ground, "uav0", "landing.scl", TEXT)
        assert res.accepted and res.replies[0].rules == SHIPPED_ID
        back = next_assessment()
        assert back.rules == SHIPPED_ID and back.verdicts[0].safe > 0.9


def test_nsl_rules_deploy_reports_each_answer_and_exits_by_outcome(stage, tmp_path):
    import json

    from nsl_cli.main import app
    from typer.testing import CliRunner

    good, bad = tmp_path / "area14.scl", tmp_path / "nocand.scl"
    good.write_text(AREA14)
    bad.write_text(REFUSED[3][2])
    run = lambda *a: CliRunner().invoke(app, ["rules", "deploy", *map(str, a), "--connect", stage])  # noqa: E731
    res = run(good, "--json", tmp_path / "d.json")
    assert res.exit_code == 0, res.output
    new_id = rules_identity("area14.scl", AREA14)
    assert f"took {new_id} (replaces {SHIPPED_ID})" in res.output
    doc = json.loads((tmp_path / "d.json").read_text())
    assert doc["identity"] == new_id and [r["accepted"] for r in doc["replies"]] == [True]
    # a set the reasoner would refuse is refused before it is sent
    res = run(bad)
    assert res.exit_code == 1 and "not sent: nocand.scl would be refused (fixtures)" in res.output
    # nobody listening: exit 2 with one line
    res = CliRunner().invoke(app, ["rules", "deploy", str(good), "--connect", f"tcp/127.0.0.1:{_free_port()}",
                                   "--timeout", "1"])
    assert res.exit_code == 2 and "no reasoner answered on nsl/uav0/rules" in res.output
    res = CliRunner().invoke(app, ["rules", "deploy", str(tmp_path / "missing.scl")])
    assert res.exit_code == 2 and "does not exist" in res.output
