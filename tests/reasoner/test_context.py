"""The scallopy-compatible ScallopContext, and the scallopy backend where scallopy is installed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from nsl_engine import ReasonerError, ScallopContext, run_source
from nsl_engine.scallopy_backend import available, run_scallopy

VECTORS = Path(__file__).resolve().parent / "vectors"
PATH_RULE = "path(a, c) = edge(a, c) or (path(a, b) and edge(b, c))"


def test_probabilistic_context_returns_prob_tuple_pairs():
    ctx = ScallopContext(provenance="topkproofs", k=3)
    ctx.add_relation("edge", (int, int))
    ctx.add_facts("edge", [(0.9, (0, 1)), (0.8, (1, 2)), (0.5, (0, 2))])
    ctx.add_rule(PATH_RULE)
    ctx.run()
    got = ctx.relation("path")
    assert [t for _, t in got] == [(0, 1), (0, 2), (1, 2)]
    assert got[1][0] == pytest.approx(1 - 0.5 * (1 - 0.72))
    assert ctx.relations() == ["edge", "path"]
    assert ctx.has_relation("edge") and not ctx.has_relation("nope")


def test_unit_context_returns_plain_tuples():
    ctx = ScallopContext()
    ctx.add_relation("edge", (int, int))
    ctx.add_facts("edge", [(0, 1), (1, 2)])
    ctx.add_rule(PATH_RULE)
    ctx.run()
    assert ctx.relation("path") == [(0, 1), (0, 2), (1, 2)]


def test_disjunctions_make_facts_exclusive():
    ctx = ScallopContext(provenance="topkproofs", k=3)
    ctx.add_relation("digit", (int, int))
    ctx.add_facts("digit", [(0.6, (0, 1)), (0.4, (0, 2)), (0.7, (1, 1)), (0.3, (1, 2))], disjunctions=[[0, 1], [2, 3]])
    ctx.add_rule("two(a) = digit(0, a), digit(0, b), a != b")  # needs two digits of one exclusive set
    ctx.add_rule("sum(a + b) = digit(0, a), digit(1, b)")
    ctx.run()
    assert ctx.relation("two") == []
    assert dict((t, p) for p, t in ctx.relation("sum")) == pytest.approx({(2,): 0.42, (3,): 0.6 * 0.3 + 0.4 * 0.7
                                                                          - 0.6 * 0.3 * 0.4 * 0.7, (4,): 0.12})


def test_python_types_and_type_names():
    ctx = ScallopContext(provenance="minmaxprob")
    ctx.add_relation("name", (int, str))
    ctx.add_relation("score", "f32")
    ctx.add_facts("name", [(0.5, (1, "a"))])
    ctx.add_facts("score", [(1.0, (2.5,))])
    ctx.run()
    assert ctx.relation("name") == [(0.5, (1, "a"))]
    assert ctx.relation("score") == [(1.0, (2.5,))]
    with pytest.raises(ReasonerError):
        ctx.add_relation("bad", (list,))


def test_tagged_rule_and_program():
    ctx = ScallopContext(provenance="addmultprob")
    ctx.add_program("rel 0.5::a(1)")
    ctx.add_rule("b(x) = a(x)", tag=0.5)
    ctx.run()
    assert ctx.relation("b") == [(0.25, (1,))]


def test_context_matches_program_text():
    src = (VECTORS / "v1_006.scl").read_text()
    for prov in ("unit", "minmaxprob", "addmultprob", "topkproofs"):
        ctx = ScallopContext(provenance=prov, k=3)
        ctx.add_program(src)
        ctx.run()
        ref = run_source(src, prov, 3)
        want = [(d.prob, d.tuple) for d in ref.relation("safe", with_proofs=False)]
        got = ctx.relation("safe")
        if prov == "unit":
            assert got == [t for _, t in want]
        else:
            assert got == want


@pytest.mark.skipif(not available(), reason="scallopy is not installed")
@pytest.mark.parametrize("scl", sorted(VECTORS.glob("*.scl"))[:10], ids=lambda p: p.stem)
@pytest.mark.parametrize("provenance,k", [("unit", 3), ("minmaxprob", 3), ("addmultprob", 3), ("topkproofs", 3)])
def test_scallopy_backend_agrees_with_ours(scl, provenance, k):
    src = scl.read_text()
    theirs = run_scallopy(src, provenance, k)
    ours = run_source(src, provenance, k)
    for rel, rows in theirs.relations.items():
        got = {d.tuple: d.prob for d in ours.relation(rel, with_proofs=False)}
        assert set(got) == {t for _, t in rows}
        for p, t in rows:
            assert got[t] == pytest.approx(p, abs=1e-9)
    json.dumps(theirs.to_json())


def test_scallopy_backend_reports_its_absence():
    if available():
        pytest.skip("scallopy is installed")
    with pytest.raises(ReasonerError, match="not available"):
        run_scallopy("rel a(1)", "unit")
