"""The optional C accelerator of topkproofs computes exactly what the Python reference computes.

Random tags are built from random facts (with ties, exclusive sets and certain facts), then every
operation runs through both implementations on the same inputs; results must be identical tuples
(same clauses, same order, same float bits, same rule chains), WMC within 1e-12. Skipped when the
extension is not built (no C compiler): the package then runs the Python code these tests compare with.
"""

from __future__ import annotations

import random
from pathlib import Path

import pytest
from nsl_engine import provenance as P

pytestmark = pytest.mark.skipif(P._topk is None, reason="C accelerator not built")

VECTORS = Path(__file__).resolve().parent / "vectors"


def _pair(k: int, seed: int):
    c = P.TopKProofsProvenance(k, accelerated=True)
    py = P.TopKProofsProvenance(k, accelerated=False)
    py.fact_probs = c.fact_probs  # shared fact tables: same ids, same probabilities
    py.fact_group = c.fact_group
    rng = random.Random(seed)
    values = [0.5, 0.25, 0.9, 0.1, 0.75]  # repeated values make exact ties
    tags = [c.one()]
    for _ in range(14):
        p = rng.choice(values) if rng.random() < 0.5 else rng.random()
        g = rng.choice([None, None, 0, 1, 2])
        tags.append(c.tag_fact(p, g))
    return c, py, tags, rng


def _ops(c, py, tags, rng, steps: int = 150):
    for _ in range(steps):
        op = rng.choice(["mult", "add", "negate", "many", "rule", "mult", "minus"])
        a, b = rng.choice(tags), rng.choice(tags)
        if op == "mult":
            x, y = c.mult(a, b), P.TopKProofsProvenance.mult(py, a, b)
        elif op == "add":
            x, y = c.add(a, b), P.TopKProofsProvenance.add(py, a, b)
        elif op == "negate":
            x, y = c.negate(a), P.TopKProofsProvenance.negate(py, a)
        elif op == "minus":
            x, y = c.minus(a, b), P.Provenance.minus(py, a, b)
        elif op == "rule":
            rid = rng.randrange(5)
            x, y = c.with_rule(a, rid), P.TopKProofsProvenance.with_rule(py, a, rid)
        else:
            ts = [rng.choice(tags) for _ in range(rng.randint(1, 5))]
            rids = [rng.randrange(-1, 4) for _ in ts]
            x, y = c.add_many_rules(ts, rids), P.TopKProofsProvenance.add_many_rules(py, ts, rids)
        assert x == y, (op, a, b, x, y)
        assert type(x) is type(y) or (len(x) == 1 and not x[0][1] and not x[0][2])
        assert c.recover(x) == P.TopKProofsProvenance.recover(py, x)  # bit-identical WMC
        if x and len(tags) < 60:
            tags.append(x)


@pytest.mark.parametrize("k", [1, 2, 3, 5, 10])
@pytest.mark.parametrize("seed", range(4))
def test_c_and_python_agree(k, seed):
    c, py, tags, rng = _pair(k, seed)
    _ops(c, py, tags, rng)


@pytest.mark.parametrize("k", [1, 3, 10])
def test_landing_rules_same_assessment_with_and_without_the_accelerator(monkeypatch, k):
    """The shipped rules on synthetic PSSGs: the accelerated and the pure-Python paths give the same
    verdicts, bit for bit (probabilities, proof order, proof probabilities, rules and facts)."""
    from nsl_reasoner.bridge import Reasoner
    from nsl_reasoner.synthetic import synthetic_graph

    for n, seed in [(10, 0), (40, 3), (150, 7), (300, 11)]:
        graph = synthetic_graph(n, seed=seed)
        monkeypatch.setenv("NSL_REASONER_PURE", "1")
        pure = Reasoner(k=k).assess(graph)
        monkeypatch.delenv("NSL_REASONER_PURE")
        fast_reasoner = Reasoner(k=k)
        assert fast_reasoner.evaluate(graph).db.provenance.accelerated
        fast = fast_reasoner.assess(graph)
        assert len(pure.verdicts) == n
        assert any(v.hazard_proofs for v in pure.verdicts) and any(v.safe_proofs for v in pure.verdicts)
        for a, b in zip(pure.verdicts, fast.verdicts, strict=True):
            assert a == b, (n, seed, a.id)
            for pa, pb in zip(a.hazard_proofs + a.safe_proofs, b.hazard_proofs + b.safe_proofs, strict=True):
                assert pa.prob.hex() == pb.prob.hex()


def test_recover_numbers_facts_by_id_across_tags():
    """recover's scratch numbering table is clean between calls: the same tag gives the same bits
    before and after tags over other (and many more) facts, and as the Python WMC."""
    c = P.TopKProofsProvenance(10, accelerated=True)
    py = P.TopKProofsProvenance(10, accelerated=False)
    py.fact_probs, py.fact_group = c.fact_probs, c.fact_group
    rng = random.Random(11)
    facts = [c.tag_fact(rng.random(), None) for _ in range(4000)]
    small = c.add_many_rules([c.mult(facts[i], facts[i + 1]) for i in range(0, 8, 2)], [-1] * 4)
    before = c.recover(small)
    big = c.add_many_rules([c.mult(facts[i], c.negate(facts[i + 1500])) for i in range(2000, 2020)], [-1] * 20)
    assert c.recover(big) == P.TopKProofsProvenance.recover(py, big)
    assert c.recover(small) == before == P.TopKProofsProvenance.recover(py, small)


# Rules whose last product run_rule leaves to finalize (a Deferred) in every situation that makes it
# special: products that are empty (two facts of one exclusive set, a fact and its own negation), so
# the derivation is never emitted; fact-free clauses with rule chains on either side; one derivation
# whose product is one fact-free clause (with_rule makes it a Certain); exact ties (0.5, 0.25); a
# rule with a filter (generated Python, plain tags in the same bucket); an aggregate; negations.
_DEFERRED_RULES = """
type a(x: i32), b(x: i32), c(x: i32, y: i32), region(x: i32)
rel m(x) = region(x)
rel m(x) = b(x)
rel pairs(x, y) = a(x), a(y)
rel d(x) = b(x)
rel nb(x) = b(x), not d(x)
rel nb(x) = a(x), not d(x)
rel q(x) = m(x), b(x)
rel q(x) = b(x), m(x)
rel mm(x) = m(x), m(x)
rel h(x) = c(x, y), b(y)
rel h(x) = c(x, y), a(y)
rel h(x) = c(x, y), not b(y)
rel h(x) = pairs(x, y), b(y)
rel h(x) = a(x), x > 1, b(x)
rel h(x) = mm(x), q(x)
rel s(x) = m(x), not h(x)
rel s(x) = q(x), not nb(x)
rel nc(n) = n := count(x: b(x))
rel t(x, n) = nc(n), a(x)
query pairs
query nb
query q
query mm
query h
query s
query t
"""


def _deferred_facts(seed: int) -> list:
    from nsl_engine import InputFact

    rng = random.Random(seed)
    vals = [0.5, 0.25, 0.9, 0.1, 0.75]

    def p() -> float:
        return rng.choice(vals) if rng.random() < 0.6 else rng.random()

    facts = [InputFact("region", (x,)) for x in range(6) if rng.random() < 0.7]
    facts += [InputFact("a", (x,), p(), ("g", x % 2)) for x in range(6) if rng.random() < 0.8]
    facts += [InputFact("b", (x,), p()) for x in range(5) if rng.random() < 0.8]
    facts += [InputFact("c", (x, y), p()) for x in range(6) for y in range(6) if rng.random() < 0.3]
    return facts


@pytest.mark.parametrize("k", [1, 2, 3, 10])
@pytest.mark.parametrize("seed", range(6))
def test_deferred_products_same_relations_as_python(monkeypatch, k, seed):
    """Every relation of the run, C vs pure Python: the same tuples in the same order (so empty
    products were not emitted), equal tags of the same type (Certain or not), bit-identical clause
    probabilities, also with only some rules (or none) tracked."""
    from nsl_engine import compile_program, run

    prog = compile_program(_DEFERRED_RULES)
    facts = _deferred_facts(seed)
    for track in (None, {0, 3, 5, 9, 12}, set()):
        monkeypatch.setenv("NSL_REASONER_PURE", "1")
        pure = run(prog, "topkproofs", k, facts=facts, track_rules=track)
        monkeypatch.delenv("NSL_REASONER_PURE")
        fast = run(prog, "topkproofs", k, facts=facts, track_rules=track)
        assert fast.db.provenance.accelerated and not pure.db.provenance.accelerated
        assert list(pure.db.relations) == list(fast.db.relations)
        for name, rel in pure.db.relations.items():
            other = fast.db.relations[name]
            assert list(rel) == list(other), name
            for tup, tag in rel.items():
                got = other[tup]
                assert tag == got and type(tag) is type(got), (name, tup, tag, got)
                assert [c[0].hex() for c in tag] == [c[0].hex() for c in got]
                assert pure.db.provenance.recover(tag) == fast.db.provenance.recover(got)


def test_deferred_rules_cover_the_special_cases():
    """The rule set above really produces what the test is meant to cover (checked on the pure path)."""
    from nsl_engine import compile_program, run

    prog = compile_program(_DEFERRED_RULES)
    seen = set()
    for seed in range(6):
        facts = _deferred_facts(seed)
        res = run(prog, "topkproofs", 1, facts=facts)
        rels = res.db.relations
        a = [f.values[0] for f in facts if f.relation == "a"]
        if any((x, y) not in rels["pairs"] for x in a for y in a if x % 2 == y % 2 and x != y):
            seen.add("exclusive-set conflict")
        if not rels["nb"] or any(t not in rels["nb"] for t in rels["d"]):
            seen.add("contradiction")
        if any(isinstance(t, P.Certain) for t in rels["mm"].values()):
            seen.add("certain")
        if any(not isinstance(t, P.Certain) and (x,) in rels["q"] and any(not c[1] and not c[2] and c[4] for c in t)
               for (x,), t in rels["m"].items()):
            seen.add("fact-free clause with rules")  # q's products merge it with b's clauses
    assert seen == {"exclusive-set conflict", "contradiction", "certain", "fact-free clause with rules"}
