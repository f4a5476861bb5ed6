"""`nsl rules prompt` from a real eval report, and `nsl rules import` of LLM answers (good and bad)."""

from __future__ import annotations

from nsl_rulebench.importer import extract_code
from nsl_schemas.taxonomy import CLASS_NAMES
from nsl_schemas.vocab import ATTRIBUTES, RELATIONS

from .conftest import invoke, variant


def test_prompt_holds_schema_rules_failures_feedback(eval_run, tmp_path):
    _, doc, report, _ = eval_run
    out = tmp_path / "PROMPT.md"
    fb = tmp_path / "fb.txt"
    fb.write_text("Never give up a landing because of the candidate threshold alone.")
    res = invoke("rules", "prompt", "--failures", report, "--feedback-file", fb, "--out", out)
    assert res.exit_code == 0, res.output
    assert "1 failure case(s) of the candidate rule set no_candidates.scl@" in res.output
    md = out.read_text()
    for name in (*CLASS_NAMES, *ATTRIBUTES, *RELATIONS, "area_m2", "landable_pct"):
        assert name in md
    assert "rel min_candidate_pct(101)" in md  # the candidate's library, in full
    assert "### Case 1: scenario val#0 run 0" in md and "did NOT land" in md
    assert "PSSG facts of these regions" in md and "::landable_pct(" not in md and "landable_pct(" in md
    assert "Never give up a landing" in md
    assert "single fenced code block" in md and "r_hazard_<what>" in md
    # the baseline landed: its prompt says so and has no case
    res = invoke("rules", "prompt", "--failures", report, "--role", "baseline", "--feedback", "ok", "--out", out)
    assert res.exit_code == 0 and "0 failure case(s)" in res.output and "(none on this run)" in out.read_text()


def test_prompt_usage_errors(tmp_path, eval_run):
    _, _, report, _ = eval_run
    notjson = tmp_path / "x.json"
    notjson.write_text("[1, 2")
    assert invoke("rules", "prompt", "--failures", notjson, "--out", tmp_path / "p.md").exit_code == 2
    res = invoke("rules", "prompt", "--failures", report, "--feedback", "a", "--feedback-file", report,
                 "--out", tmp_path / "p.md")
    assert res.exit_code == 2 and "not both" in res.output


ANSWER = """Here is the refined rule file.

```scallop
{code}
```

It adds a rule for gravel near water.
"""


def test_import_accepts_a_fenced_answer(landing_text, tmp_path):
    code = variant(landing_text, "rel min_area_m2(13) ", "// changed: a wider margin for gusts\nrel min_area_m2(15) ")
    draft = tmp_path / "gusts.md"
    draft.write_text(ANSWER.format(code=code))
    out = tmp_path / "cand.scl"
    res = invoke("rules", "import", draft, "--out", out)
    assert res.exit_code == 0, res.output
    assert "rule tests 23/23 passed" in res.output and f"--candidate {out}" in res.output
    text = out.read_text()
    assert text.startswith("// Imported by `nsl rules import` from gusts.md") and "rel min_area_m2(15)" in text
    assert "```" not in text and "Here is" not in text
    assert invoke("rules", "check", out).exit_code == 0
    again = invoke("rules", "import", draft, "--out", out)
    assert again.exit_code == 2 and "--force" in again.output


def test_import_refuses_a_broken_draft(landing_text, tmp_path):
    code = landing_text + '@name("r_hazard_gravel_pit")\nrel hazard(x) = candidate(x), gravel(x), is_deep(x)\n'
    draft = tmp_path / "pit.md"
    draft.write_text(ANSWER.format(code=code))
    out = tmp_path / "pit.scl"
    res = invoke("rules", "import", draft, "--out", out)
    assert res.exit_code == 1 and not out.exists()
    lines = ANSWER.format(code=code).splitlines()
    n = next(i for i, t in enumerate(lines, 1) if "is_deep" in t)  # positions refer to the draft file
    assert f"pit.md:{n}:" in res.output and "unknown predicate `is_deep`" in res.output
    assert "refused: 1 error(s)" in res.output


def test_import_refuses_a_draft_that_fails_the_rule_tests(landing_text, tmp_path):
    code = variant(landing_text, "rel water_like(y) = water(y) or pool(y)", "rel water_like(y) = water(y)")
    draft = tmp_path / "nopool.scl"
    draft.write_text(code)
    res = invoke("rules", "import", draft, "--out", tmp_path / "nopool_cand.scl")
    assert res.exit_code == 1
    assert "test near_water region 3: `r_hazard_near_water` must fire" in res.output
    assert "refused: 1 of 23 rule test case(s) failed" in res.output


def test_import_refuses_ambiguous_or_empty_answers(tmp_path, landing_text):
    two = tmp_path / "two.md"
    two.write_text(f"```\n{landing_text}\n```\nor\n```scallop\n{landing_text}\n```\n")
    res = invoke("rules", "import", two, "--out", tmp_path / "two.scl")
    assert res.exit_code == 1 and "2 code blocks" in res.output
    empty = tmp_path / "empty.md"
    empty.write_text("   \n")
    assert "the draft is empty" in invoke("rules", "import", empty, "--out", tmp_path / "e.scl").output
    unclosed = tmp_path / "open.md"
    unclosed.write_text("```scallop\nrel a(1)\n")
    assert "never closed" in invoke("rules", "import", unclosed, "--out", tmp_path / "o.scl").output
    prose = tmp_path / "prose.scl"
    prose.write_text("Sure! Here are the rules:\nrel a(1)\n")
    res = invoke("rules", "import", prose, "--out", tmp_path / "p.scl")
    assert res.exit_code == 1 and "prose.scl:1:" in res.output and "syntax-error" in res.output


def test_extract_code_offsets():
    code, offset, how = extract_code("intro\n~~~scl\nrel a(1)\n~~~\n")
    assert code == "rel a(1)\n" and offset == 2 and "lines 3-3" in how


def test_worked_example_of_docs_rules(tmp_path):
    """docs/RULES.md's refinement: the failure as a fixture fails on landing.scl; the first answer is
    refused, the second imported, and its candidate passes the shipped tests and the new fixture."""
    from .conftest import DATA

    ex = DATA / "worked_example"
    fx = ex / "gravel_texture.yaml"
    shipped = invoke("rules", "test", fx)
    assert shipped.exit_code == 1 and "`r_hazard_rough` must not fire" in shipped.output
    first = invoke("rules", "import", ex / "answer1.md", "--out", tmp_path / "g.scl")
    assert first.exit_code == 1 and "unknown predicate `is_gravel`" in first.output
    assert "did you mean `gravel`?" in first.output
    second = invoke("rules", "import", ex / "answer2.md", "--out", tmp_path / "g.scl")
    assert second.exit_code == 0, second.output
    from nsl_reasoner.fixtures import shipped_fixture_dir

    both = invoke("rules", "test", "--rules", tmp_path / "g.scl", shipped_fixture_dir(), fx)
    assert both.exit_code == 0 and "24/24 cases passed" in both.output
