"""Engine semantics beyond the reference vectors: provenances, exclusive sets, negation, aggregates,
recursion, arithmetic, errors with locations, output formats and proofs."""

from __future__ import annotations

import json

import pytest
from nsl_engine import (
    IterationLimitError,
    ReasonerError,
    ScallopSyntaxError,
    ScallopTypeError,
    StratificationError,
    UnknownRelationError,
    compile_program,
    format_prob,
    run,
    run_source,
)
from nsl_engine.provenance import wmc


def probs(src: str, rel: str, provenance: str = "topkproofs", k: int = 3) -> dict:
    return {d.tuple: d.prob for d in run_source(src, provenance, k).relation(rel, with_proofs=False)}


# ------------------------------------------------------------------ provenances


@pytest.mark.parametrize("provenance,expected", [
    ("unit", 1.0),
    ("minmaxprob", 0.5),  # max(0.5, min(0.4, 0.5)) ... max over derivations of min along them
    ("addmultprob", 0.7),  # 0.5 + 0.4 * 0.5
    ("topkproofs", 1 - (1 - 0.5) * (1 - 0.2)),  # exact WMC of {a} or {b, c}
])
def test_provenance_semantics(provenance, expected):
    src = "rel 0.5::a(1)  rel 0.4::b(1)  rel 0.5::c(1)  rel r(x) = a(x) or (b(x) and c(x))  query r"
    assert probs(src, "r", provenance)[(1,)] == pytest.approx(expected)


def test_topk_keeps_k_best_proofs():
    src = "rel 0.9::a(1)  rel 0.8::b(1)  rel 0.1::c(1)  rel r(x) = a(x) or b(x) or c(x)  query r"
    assert probs(src, "r", k=1)[(1,)] == pytest.approx(0.9)
    assert probs(src, "r", k=2)[(1,)] == pytest.approx(1 - 0.1 * 0.2)
    assert probs(src, "r", k=3)[(1,)] == pytest.approx(1 - 0.1 * 0.2 * 0.9)


def test_exclusive_facts_forbid_joint_proofs_but_count_independently():
    # a proof using two facts of one exclusive set is dropped; WMC still treats facts as independent
    src = "rel c = {0.6::(1, 2); 0.3::(1, 3)}  rel both(x) = c(x, 2), c(x, 3)  rel any(x) = c(x, _)  query both query any"
    res = run_source(src, "topkproofs", 3)
    assert res.relation("both") == []
    assert res.relation("any")[0].prob == pytest.approx(1 - 0.4 * 0.7)


def test_negation_of_missing_and_present_facts():
    src = "rel n = {1, 2}  rel 0.25::bad(1)  rel ok(x) = n(x), not bad(x)  query ok"
    assert probs(src, "ok") == {(1,): pytest.approx(0.75), (2,): 1.0}
    assert probs(src, "ok", "unit") == {(2,): 1.0}


def test_negation_of_a_certain_fact_removes_the_tuple():
    src = "rel n = {1}  rel bad(1)  rel ok(x) = n(x), ~bad(x)  query ok"
    for prov in ("unit", "minmaxprob", "addmultprob", "topkproofs"):
        assert probs(src, "ok", prov) == {}


def test_count_exists_min_max_sum_with_group_by():
    src = """
    rel item = {(1, 10), (1, 20), (2, 5)}
    rel n(g, c) = c := count(v: item(g, v))
    rel s(g, t) = t := sum(v: item(g, v))
    rel lo(g, m) = m := min(v: item(g, v))
    rel hi(g, m) = m := max(v: item(g, v))
    rel any() = exists(g: item(g, 20))
    rel none() = not exists(g: item(g, 99))
    query n query s query lo query hi query any query none
    """
    res = run_source(src, "unit")
    assert [d.tuple for d in res.relation("n")] == [(1, 2), (2, 1)]
    assert [d.tuple for d in res.relation("s")] == [(1, 30), (2, 5)]
    assert [d.tuple for d in res.relation("lo")] == [(1, 10), (2, 5)]
    assert [d.tuple for d in res.relation("hi")] == [(1, 20), (2, 5)]
    assert [d.tuple for d in res.relation("any")] == [()]
    assert [d.tuple for d in res.relation("none")] == [()]


def test_probabilistic_count_enumerates_worlds():
    src = "rel 0.5::a(1)  rel 0.5::a(2)  rel n(c) = c := count(x: a(x))  query n"
    assert probs(src, "n", "addmultprob") == {(0,): 0.25, (1,): 0.5, (2,): 0.25}


def test_explicit_group_by_includes_empty_groups():
    src = "rel region = {1, 2}  rel 0.8::near(1, 5)  rel n(r, c) = c := count(s: near(r, s) where r: region(r))  query n"
    assert probs(src, "n", "unit") == {(1, 1): 1.0, (2, 0): 1.0}


def test_recursion_transitive_closure():
    src = "rel e = {(1, 2), (2, 3), (3, 4)}  rel p(a, b) = e(a, b) or (p(a, c) and e(c, b))  query p"
    assert set(probs(src, "p", "unit")) == {(1, 2), (1, 3), (1, 4), (2, 3), (2, 4), (3, 4)}
    # probabilistic recursion converges to the same fixpoint as the reference vectors check
    src = "rel e = {0.5::(1, 2), 0.5::(2, 1)}  rel p(a, b) = e(a, b) or (p(a, c) and e(c, b))  query p"
    assert probs(src, "p", "topkproofs")[(1, 1)] == pytest.approx(0.25)


def test_arithmetic_in_heads_and_bodies():
    src = """
    rel v = {(1, 7), (2, -7)}
    rel out(x, y / 2, y % 3, y * 2 + 1, -y) = v(x, y), y != 0
    rel big(x) = v(x, y), y + 1 > 3
    rel cast(x, y as f64) = v(x, y)
    query out query big query cast
    """
    res = run_source(src, "unit")
    # integer division and remainder truncate toward zero, as in Rust
    assert [d.tuple for d in res.relation("out")] == [(1, 3, 1, 15, -7), (2, -3, -1, -13, 7)]
    assert [d.tuple for d in res.relation("big")] == [(1,)]
    assert [d.tuple for d in res.relation("cast")] == [(1, 7.0), (2, -7.0)]


def test_division_by_zero_yields_nothing():
    assert probs("rel v = {0, 2}  rel q(10 / x) = v(x)  query q", "q", "unit") == {(5,): 1.0}


def test_strings_bools_and_output_text():
    src = 'rel name = {0.5::(1, "a b"), (2, "c")}  rel flag(x, x > 1) = name(x, _)  query name query flag'
    text = run_source(src, "topkproofs").text()
    assert text == 'flag: {0.5::(1, false), 1::(2, true)}\nname: {0.5::(1, "a b"), 1::(2, "c")}\n'
    assert run_source(src, "unit").text() == 'flag: {(1, false), (2, true)}\nname: {(1, "a b"), (2, "c")}\n'


@pytest.mark.parametrize("p,text", [(1.0, "1"), (0.5, "0.5"), (0.09999999999999998, "0.09999999999999998"),
                                    (1e-7, "0.0000001"), (0.0, "0")])
def test_probability_format_matches_rust_display(p, text):
    assert format_prob(p) == text


def test_all_relations_printed_without_queries():
    res = run_source("rel a(1)  rel b(x) = a(x)", "unit")
    assert res.text() == "a: {(1)}\nb: {(1)}\n"


def test_json_output_shape():
    src = "rel 0.9::near(1, 2)  rel 0.8::person(2)  rel hazard(x) = near(x, y), person(y)  query hazard"
    out = run_source(src, "topkproofs").to_json()
    json.dumps(out)
    (row,) = out["relations"]["hazard"]
    assert row["tuple"] == [1] and row["prob"] == pytest.approx(0.72)
    (proof,) = row["proofs"]
    assert proof["rules"] == ["hazard"]
    assert {(f["relation"], tuple(f["tuple"])) for f in proof["facts"]} == {("near", (1, 2)), ("person", (2,))}


def test_proof_rendering_names_rule_and_facts():
    src = """
    rel 0.91::near_to(12, 31)  rel 0.92::person(31)
    @name("r_hazard_near_person")
    rel hazard(x) = near_to(x, y), person(y)
    query hazard
    """
    (d,) = run_source(src, "topkproofs").relation("hazard")
    assert d.render() == "hazard(12) 0.84 because r_hazard_near_person: near_to(12, 31) 0.91, person(31) 0.92"


def test_rule_name_comment_convention_and_default_names():
    src = """
    rel 0.5::a(1)  rel 0.4::b(1)
    // rule: from_a
    rel r(x) = a(x)
    rel r(x) = b(x)
    query r
    """
    (d,) = run_source(src, "topkproofs").relation("r")
    assert [p.rules for p in d.proofs] == [("from_a",), ("r#1",)]


def test_negated_facts_in_proofs():
    src = "rel n = {1}  rel 0.2::bad(1)  rel ok(x) = n(x), not bad(x)  query ok"
    (d,) = run_source(src, "topkproofs").relation("ok")
    (proof,) = d.proofs
    assert proof.facts[0].negated and proof.facts[0].relation == "bad"
    assert "not bad(1) 0.80" in d.render()


def test_compiled_program_runs_with_run_time_facts():
    from nsl_engine import InputFact

    prog = compile_program("type a(x: i32)  rel b(x) = a(x)  query b")
    res = run(prog, "minmaxprob", facts=[InputFact("a", (3,), 0.4)])
    assert res.probabilities("b") == {(3,): 0.4}
    with pytest.raises(ReasonerError, match="not a i32"):
        run(prog, "minmaxprob", facts=[InputFact("a", ("x",), 0.4)])
    with pytest.raises(ReasonerError, match="does not declare"):
        run(prog, "minmaxprob", facts=[InputFact("zz", (1,), 0.4)])


# ------------------------------------------------------------------ bad programs


@pytest.mark.parametrize("src,error,where,needle", [
    # syntax
    ("rel a(1)\nrel b(x) = a(x) and\n", ScallopSyntaxError, (3, 1), "expected a value"),
    ("rel a(1\n", ScallopSyntaxError, (2, 1), "expected `)`"),
    ("rel a(1) $\n", ScallopSyntaxError, (1, 10), "expected `type`, `rel` or `query`"),
    ('rel a("x)\n', ScallopSyntaxError, (1, 7), "unterminated string"),
    ("rel a = {0.5::(1); 0.5::(2), (3)}", ScallopSyntaxError, (1, 10), "mixes"),
    ("query", ScallopSyntaxError, (1, 6), "relation name"),
    ("rel b(x) = count(x)", UnknownRelationError, (1, 12), "`count`"),
    ("rel b(x) = n := bogus(y: a(y))", ScallopSyntaxError, (1, 12), "unknown aggregator"),
    # relations, arity, types
    ("rel a(1)\nrel b(x) = a(x), c(x)\n", UnknownRelationError, (2, 18), "`c`"),
    ("rel a(1)\nrel a(1, 2)\n", ScallopTypeError, (2, 5), "arity mismatch"),
    ("type a(x: i32)\nrel a(\"s\")\n", ScallopTypeError, (2, 7), "type mismatch"),
    ("type a(x: i32)\ntype b(x: String)\nrel c(x) = a(x), b(x)\n", ScallopTypeError, (3, 18), "String"),
    ("type a(x: nonsense)\n", ScallopTypeError, (1, 8), "unknown type"),
    ("rel a(1)\nquery zz\n", UnknownRelationError, (2, 1), "`zz`"),
    # boundness
    ("rel a(1)\nrel b(x, y) = a(x)\n", ScallopSyntaxError, (2, 10), "not bound"),
    ("rel a(1)\nrel b(x) = a(x), not c(y)\nrel c(1)\n", ScallopSyntaxError, (2, 18), "not bound"),
])
def test_bad_programs_report_kind_and_location(src, error, where, needle):
    with pytest.raises(error) as info:
        compile_program(src)
    e = info.value
    assert (e.line, e.col) == where, str(e)
    assert needle in str(e)
    assert str(e).startswith(f"{where[0]}:{where[1]}: ")


def test_unstratifiable_negation_names_the_cycle():
    with pytest.raises(StratificationError) as info:
        compile_program("rel a(1)\nrel p(x) = a(x), not q(x)\nrel q(x) = a(x), not p(x)\n")
    msg = str(info.value)
    assert "p -> q -> p" in msg and "negation" in msg


def test_aggregation_cycle_names_the_relations():
    with pytest.raises(StratificationError) as info:
        compile_program("rel a(1)\nrel n(c) = c := count(x: m(x))\nrel m(x) = a(x), n(x)\n")
    assert "aggregation" in str(info.value) and "`n" in str(info.value)


def test_runaway_recursion_hits_the_iteration_limit():
    prog = compile_program("rel nat(0)\nrel nat(n + 1) = nat(n)\nquery nat\n")
    with pytest.raises(IterationLimitError, match="`nat`"):
        run(prog, "unit", iter_limit=200)


def test_powerset_aggregation_is_refused_beyond_its_limit():
    src = "rel a = {" + ", ".join(f"0.5::({i})" for i in range(30)) + "}  rel n(c) = c := count(x: a(x))  query n"
    with pytest.raises(ReasonerError, match="2\\^30"):
        run_source(src, "minmaxprob")


# ------------------------------------------------------------------ WMC


def test_wmc_against_enumeration():
    import itertools
    import random

    rng = random.Random(5)
    pr = [rng.random() for _ in range(9)]
    for _ in range(60):
        clauses = []
        for _ in range(rng.randint(1, 8)):
            fs = rng.sample(range(9), rng.randint(1, 3))
            pos = frozenset(f for f in fs if rng.random() < 0.7)
            clauses.append((pos, frozenset(fs) - pos))
        total = 0.0
        for bits in itertools.product((0, 1), repeat=9):
            if any(all(bits[f] for f in p) and not any(bits[f] for f in n) for p, n in clauses):
                w = 1.0
                for f in range(9):
                    w *= pr[f] if bits[f] else 1 - pr[f]
                total += w
        assert wmc(clauses, pr) == pytest.approx(total, abs=1e-12)
