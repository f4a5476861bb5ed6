"""`nsl scallop run` (docs/DESIGN.md#reasoning): scli-style text, --json, and one-line errors without tracebacks."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from nsl_cli.main import app
from typer.testing import CliRunner

VECTORS = Path(__file__).resolve().parent / "vectors"


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


def _write(tmp_path: Path, text: str, name: str = "p.scl") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_text_output_matches_the_reference_interpreter(runner):
    expected = json.loads((VECTORS / "syntax_tour.expected.json").read_text())
    unit = next(e for e in expected if e["provenance"] == "unit")
    res = runner.invoke(app, ["scallop", "run", str(VECTORS / "syntax_tour.scl"), "--provenance", "unit"])
    assert res.exit_code == 0, res.output
    assert res.stdout == unit["text"]


def test_probabilistic_text_parses_back_to_the_reference(runner):
    expected = json.loads((VECTORS / "v1_000.expected.json").read_text())
    want = next(e for e in expected if e["provenance"] == "topkproofs")
    res = runner.invoke(app, ["scallop", "run", str(VECTORS / "v1_000.scl"), "--k", "3"])
    assert res.exit_code == 0, res.output
    got_lines, want_lines = res.stdout.splitlines(), want["text"].splitlines()
    assert [ln.split(":")[0] for ln in got_lines] == [ln.split(":")[0] for ln in want_lines]
    for g, w in zip(got_lines, want_lines, strict=True):
        gp = [float(x.split("::")[0]) for x in g.split("{")[1].rstrip("}").split(", ") if "::" in x]
        wp = [float(x.split("::")[0]) for x in w.split("{")[1].rstrip("}").split(", ") if "::" in x]
        assert gp == pytest.approx(wp, abs=1e-9)


def test_json_output(runner):
    res = runner.invoke(app, ["scallop", "run", str(VECTORS / "v1_000.scl"), "--json", "-", "-p", "topkproofs", "-k", "1"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert set(out["relations"]) == {"hazard", "safe", "landable", "r_hazard_adjacent_to_water", "any_safe"}
    row = out["relations"]["hazard"][0]
    assert set(row) == {"tuple", "prob", "proofs"} and row["proofs"][0]["facts"]


def test_explain_prints_proofs(runner, tmp_path):
    p = _write(tmp_path, "rel 0.9::near(1, 2)  rel 0.8::person(2)\n@name(\"r_near\")\nrel h(x) = near(x, y), person(y)\nquery h\n")
    res = runner.invoke(app, ["scallop", "run", str(p), "--explain"])
    assert res.exit_code == 0, res.output
    assert "h(1) 0.72 because r_near: near(1, 2) 0.90, person(2) 0.80" in res.stdout


@pytest.mark.parametrize("text,needle", [
    ("rel a(1)\nrel b(x) = a(x) and\n", ":3:1: syntax error"),
    ("rel a(1)\nrel b(x) = a(x), c(x)\n", ":2:18: unknown relation: `c`"),
    ("rel a(1)\nrel a(1, 2)\n", ":2:5: type error: arity mismatch"),
    ("type a(x: i32)\nrel a(\"s\")\n", ":2:7: type error: type mismatch"),
    ("rel a(1)\nrel p(x) = a(x), not q(x)\nrel q(x) = a(x), not p(x)\n", "stratification error: cannot stratify: the cycle"),
    ("rel nat(0)\nrel nat(n + 1) = nat(n)\nquery nat\n", "iteration limit: recursion over `nat`"),
])
def test_bad_programs_fail_cleanly(runner, tmp_path, text, needle):
    p = _write(tmp_path, text)
    res = runner.invoke(app, ["scallop", "run", str(p), "--iter-limit", "100"])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {p}") and needle in lines[0], lines


@pytest.mark.parametrize("args,needle", [
    (["/nonexistent/p.scl"], "no such file"),
    (["{tmp}", ], "is a directory"),
    (["{file}", "--provenance", "bogus"], "--provenance must be one of"),
    (["{file}", "--k", "0"], "--k must be at least 1"),
    (["{file}", "--backend", "nope"], "--backend must be"),
])
def test_bad_arguments_fail_cleanly(runner, tmp_path, args, needle):
    f = _write(tmp_path, "rel a(1)\n")
    args = [a.replace("{tmp}", str(tmp_path)).replace("{file}", str(f)) for a in args]
    res = runner.invoke(app, ["scallop", "run", *args])
    assert res.exit_code == 2, res.output
    assert needle in res.output and "Traceback" not in res.output


def test_scallopy_backend_absent_or_equal(runner):
    from nsl_engine.scallopy_backend import available

    res = runner.invoke(app, ["scallop", "run", str(VECTORS / "v1_003.scl"), "--backend", "scallopy", "-p", "unit"])
    if not available():
        assert res.exit_code == 2 and "not installed" in res.output
    else:
        ours = runner.invoke(app, ["scallop", "run", str(VECTORS / "v1_003.scl"), "-p", "unit"])
        assert res.stdout == ours.stdout
