"""`nsl rules check`: the shipped rules are clean; each kind of mistake is an error at file:line:col."""

from __future__ import annotations

import re

from nsl_reasoner.lint import check_source

from .conftest import invoke, variant


def codes(report) -> set[str]:
    return {d.code for d in report.diagnostics}


def test_shipped_rules_are_clean(landing_text, tmp_path):
    p = tmp_path / "landing.scl"
    p.write_text(landing_text)
    res = invoke("rules", "check", p)
    assert res.exit_code == 0, res.output
    assert "0 errors, 0 warnings" in res.output and "r_hazard_near_person" in res.output


def test_broken_candidate_is_refused_with_locations(landing_text, tmp_path):
    text = landing_text + '\n@name("r_hazard_typo")\nrel hazard(x) = candidate(x), near(x, y), person(y)\n'
    p = tmp_path / "typo.scl"
    p.write_text(text)
    res = invoke("rules", "check", p)
    assert res.exit_code == 1
    line = next(i for i, t in enumerate(text.splitlines(), 1) if "near(x, y)" in t)
    col = text.splitlines()[line - 1].index("near(x, y)") + 1
    assert f"typo.scl:{line}:{col}: error[unknown-predicate]: unknown predicate `near`" in res.output
    assert "did you mean `near_to`?" in res.output


def test_dead_and_unreachable_hazard_rules(landing_text, tmp_path):
    text = landing_text + (
        "\ntype is_flat(r: i32)\n"
        '@name("r_hazard_bumpy")\n'
        "rel hazard(x) = candidate(x), is_flat(x)\n"
        "rel r_hazard_tiny(x) = candidate(x), area_m2(x, a), a < 20\n")
    p = tmp_path / "dead.scl"
    p.write_text(text)
    res = invoke("rules", "check", p)
    assert res.exit_code == 1
    out = res.output
    lines = text.splitlines()
    bumpy = next(i for i, t in enumerate(lines, 1) if "is_flat(x)" in t)
    tiny = next(i for i, t in enumerate(lines, 1) if t.startswith("rel r_hazard_tiny"))
    col = lines[bumpy - 1].index("is_flat(x)") + 1
    assert f"dead.scl:{bumpy}:{col}: error[never-fires]: rule `r_hazard_bumpy` can never fire: `is_flat`" in out
    assert "did you mean `is_flat_surface`?" in out
    assert f"dead.scl:{tiny}:1: error[hazard-unreachable]: hazard rule `r_hazard_tiny` is not reachable" in out
    assert re.search(rf"dead.scl:{tiny}:\d+: warning\[inline-threshold\]: inline threshold `20`", out)
    assert "2 errors, 1 warning" in out


def test_engine_errors_carry_positions():
    syntax = check_source("rel a(x) = b(x\nquery a", "s.scl")
    assert not syntax.ok and syntax.errors[0].code == "syntax-error" and syntax.errors[0].line is not None
    strat = check_source("type grass(r: i32)\nrel p(x) = grass(x), not q(x)\nrel q(x) = grass(x), not p(x)\n"
                         "rel hazard(x) = p(x)\nrel safe(x) = q(x)\nrel landable(x) = grass(x)", "t.scl")
    assert [d.code for d in strat.errors] == ["stratification-error"]
    assert "cycle" in strat.errors[0].message


def test_vocabulary_signatures():
    r = check_source("type person(a: i32, b: i32)\ntype grass(r: String)\nrel hazard(x) = person(x, x)\n"
                     "rel safe(x) = grass(x)\nrel landable(x) = grass(x)", "sig.scl")
    msgs = [d.format("sig.scl") for d in r.errors]
    assert any(m.startswith("sig.scl:1:") and "input-signature" in m and "`p::person(r)`" in m for m in msgs)
    assert any(m.startswith("sig.scl:2:") and "integer" in m for m in msgs)
    undeclared = check_source("rel hazard(x) = car(x)\nrel safe(x) = hazard(x)\nrel landable(x) = hazard(x)")
    assert codes(undeclared) == {"undeclared-input"} and "type car(r: i32)" in undeclared.errors[0].message


def test_missing_outputs_and_warnings():
    r = check_source("type grass(r: i32)\nrel r_hazard_x(x) = grass(x)\nrel hazard(x) = r_hazard_x(x)")
    assert {d.message.split(":")[0] for d in r.errors if d.code == "missing-output"} == {
        "no `safe` relation", "no `landable` relation"}
    w = check_source("type grass(r: i32)\ntype person(r: i32)\nrel hazard(x) = grass(x), person(x)\n"
                     "rel safe(x) = grass(x)\nrel landable(x) = grass(x)\nrel r_unused(x) = grass(x)")
    assert w.ok and codes(w) == {"unnamed-hazard-proof", "safe-ignores-hazard", "dead-rule"}


def test_strict_and_usage_errors(landing_text, tmp_path):
    p = tmp_path / "warn.scl"
    p.write_text(variant(landing_text, "a < m", "a < 13"))
    assert invoke("rules", "check", p).exit_code == 0
    assert invoke("rules", "check", "--strict", p).exit_code == 1
    missing = invoke("rules", "check", tmp_path / "nope.scl")
    assert missing.exit_code == 2 and "does not exist" in missing.output
