"""C accelerator paths of the runtime that are not tag operations: they must change nothing.

Skipped when the extension is not built (the pure-Python runtime is then the only path).
"""

from __future__ import annotations

import pytest
from nsl_engine import provenance as P

pytestmark = pytest.mark.skipif(P._topk is None, reason="C accelerator not built")


def _facts(rel, rows):
    return [(rel, values, prob, group) for values, prob, group in rows]


@pytest.mark.parametrize("rows", [
    [((1,), 0.5, None), ((2,), None, None), ((3,), 0.25, "g"), ((4,), 0.75, "g")],
    [((1,), 0.5, None), ((1,), 0.25, None), ((2,), 0.9, None)],                   # a repeat: pairs
    [((1,), None, None), ((2,), 0.5, None), ((1,), None, None), ((1,), 0.3, "h")],  # certain repeats
    [((5, 6), 0.5, "g"), ((6, 5), 0.5, "g"), ((5, 6), 0.5, "g")],                   # last one repeats
    [],
])
def test_ingest_relation_is_dict_of_pairs_unless_a_tuple_repeats(rows):
    """ingest_relation in C: a dict equal to dict(ingest(...)) when no tuple repeats, else exactly
    ingest's pairs; the fact tables are filled the same way as by the Python ingest."""
    c = P.TopKProofsProvenance(3, accelerated=True)
    py = P.TopKProofsProvenance(3, accelerated=False)
    facts = _facts("a", rows)
    got_c, tabs_c = c.ingest_relation(facts, "a", {}, True, [], []), (c.fact_probs, c.fact_group)
    fr, fv = [], []
    pairs = py.ingest(facts, "a", {}, True, fr, fv)
    keys = [v for v, _ in pairs]
    if len(set(keys)) == len(keys):
        assert got_c.__class__ is dict and list(got_c.items()) == pairs
    else:
        assert got_c == pairs
    assert tabs_c == (py.fact_probs, py.fact_group)


def test_repeated_facts_same_relations_with_and_without_the_accelerator(monkeypatch):
    from nsl_engine import InputFact, compile_program, run

    src = """
    type a(x: i32), b(x: i32)
    rel a = {0.5::(1), 0.25::(1), 0.75::(2)}
    rel b(x) = a(x)
    query a
    query b
    """
    facts = [InputFact("a", (1,), 0.5), InputFact("a", (3,), 0.1), InputFact("a", (3,), 0.2), InputFact("a", (2,))]
    prog = compile_program(src)
    monkeypatch.setenv("NSL_REASONER_PURE", "1")
    pure = run(prog, "topkproofs", 3, facts=facts)
    monkeypatch.delenv("NSL_REASONER_PURE")
    fast = run(prog, "topkproofs", 3, facts=facts)
    assert fast.db.provenance.accelerated
    for name in ("a", "b"):
        assert list(pure.db.relations[name].items()) == list(fast.db.relations[name].items())


_CMP_RULES = """
type a(x: i32, v: i32), b(x: i32), s(x: i32, name: String), w(x: i32, f: f32), lim(m: i32)
rel lt(x) = a(x, v), lim(m), v < m
rel le(x) = a(x, v), lim(m), v <= m, b(x)
rel eq(x, y) = a(x, v), a(y, u), v == u
rel ne(x) = a(x, v), b(x), v != 2
rel gt(x) = a(x, v), not b(x), v > 1
rel ge(x) = b(x), a(x, v), v >= 3, v < 9
rel c3(x) = a(x, v), 3 < v
rel st(x) = s(x, n), n != "b", b(x)
rel fl(x) = w(x, f), f >= 0.5, b(x)
rel same(x) = a(x, v), v == x
query lt
query le
query eq
query ne
query gt
query ge
query c3
query st
query fl
query same
"""


@pytest.mark.parametrize("k", [1, 3])
def test_comparisons_in_c_rules_same_relations_as_python(monkeypatch, k):
    """Rules whose comparisons of variables / constants run in the C executor (ints, strings,
    floats; before and after the last product, which is then left to finalize) give what the
    generated Python gives."""
    import random

    from nsl_engine import InputFact, compile_program, run
    from nsl_engine.runtime import executable

    prog = compile_program(_CMP_RULES)
    plans = [p for ps in executable(prog).plans for p in ps]
    assert all(p.c_spec is not None for p in plans)  # every rule runs in C under topkproofs
    rng = random.Random(k)
    for _ in range(5):
        facts = [InputFact("a", (x, rng.randrange(10)), rng.choice([0.5, 0.25, rng.random()])) for x in range(8)]
        facts += [InputFact("b", (x,), rng.random()) for x in range(8) if rng.random() < 0.6]
        facts += [InputFact("s", (x, rng.choice("abc")), rng.random()) for x in range(8)]
        facts += [InputFact("w", (x, rng.random()), rng.random()) for x in range(8)]
        facts += [InputFact("lim", (rng.randrange(3, 7),))]
        monkeypatch.setenv("NSL_REASONER_PURE", "1")
        pure = run(prog, "topkproofs", k, facts=facts)
        monkeypatch.delenv("NSL_REASONER_PURE")
        fast = run(prog, "topkproofs", k, facts=facts)
        assert fast.db.provenance.accelerated
        for name, rel in pure.db.relations.items():
            got = fast.db.relations[name]
            assert list(rel.items()) == list(got.items()), name
            assert all(type(t) is type(got[h]) for h, t in rel.items())


_MANY_PROOFS_RULES = """
type region(r: i32), near_to(a: i32, b: i32), grass(r: i32), is_flat_surface(r: i32)
rel hazard(x) = region(x), near_to(x, y)
rel landable(x) = region(x), grass(x)
rel safe(x) = landable(x), not hazard(x), is_flat_surface(x)
query hazard
query safe
query landable
"""


@pytest.mark.parametrize("rules", ["landing", "many_proofs", "binary_hazard"])
def test_verdicts_same_with_and_without_the_accelerator(monkeypatch, rules):
    """Proof messages built in C: regions without tuples (0, no proofs), numpy ids, a hazard tag of
    more than 60 proofs and a non-unary hazard relation; the same verdicts bit for bit as the
    pure-Python path."""
    import numpy as np
    from nsl_engine import compile_program
    from nsl_reasoner.bridge import Reasoner
    from nsl_reasoner.synthetic import synthetic_graph
    from nsl_schemas.messages import Relation, RelationTable

    graph = synthetic_graph(80, seed=4)
    for i, reg in enumerate(graph.regions):
        if i % 3 == 0:
            reg.id = np.int64(reg.id)
    k = 3
    if rules == "landing":
        make = lambda: Reasoner(k=k)  # noqa: E731
    else:
        src = _MANY_PROOFS_RULES
        if rules == "binary_hazard":
            src = src.replace("type region(r: i32)", "type region(r: i32), hazard(a: i32, b: i32)")
            src = src.replace("rel hazard(x) = region(x), near_to(x, y)", "rel hazard(x, y) = region(x), near_to(x, y)")
            src = src.replace("not hazard(x)", "not hazard(x, x)")
        prog = compile_program(src)
        k = 80
        rels = [Relation(name="near_to", a=1, b=b, p=0.01 + 0.9 * (b % 7) / 7) for b in range(2, 78)]
        graph.relations = RelationTable.from_relations(rels + [Relation(name="near_to", a=5, b=6, p=0.5)])
        make = lambda: Reasoner(program=prog, k=k)  # noqa: E731
    monkeypatch.setenv("NSL_REASONER_PURE", "1")
    pure = make().assess(graph)
    monkeypatch.delenv("NSL_REASONER_PURE")
    fast = make().assess(graph)
    assert len(pure.verdicts) == len(fast.verdicts) == 80
    for a, b in zip(pure.verdicts, fast.verdicts, strict=True):
        assert a == b
        assert type(a.id) is type(b.id) is int
        assert [a.hazard.hex(), a.safe.hex(), a.landable.hex()] == [b.hazard.hex(), b.safe.hex(), b.landable.hex()]
    assert any(v.hazard == 0.0 and not v.hazard_proofs for v in fast.verdicts)
    if rules == "many_proofs":
        assert len(fast.verdicts[0].hazard_proofs) > 60


@pytest.mark.parametrize("seed", range(4))
def test_weighted_model_count_bit_identical_on_wide_dnfs(seed):
    """recover in C (Shannon expansion: pivot = the fact in most clauses, the first met among equals)
    gives the Python count's bits on DNFs of up to 60 clauses over up to 64 facts, with many ties
    in the fact counts and negative literals."""
    import random

    rng = random.Random(seed)
    c = P.TopKProofsProvenance(60, accelerated=True)
    probs = [rng.choice([0.5, 0.25, 0.9, rng.random()]) for _ in range(64)]
    c.fact_probs.extend(probs)
    c.fact_group.extend([-1] * 64)
    ids = P._topk.ids
    for _ in range(15):
        nf = rng.randint(4, 64)
        facts = rng.sample(range(64), nf)
        tag = []
        for _ in range(rng.randint(2, 60 if nf < 24 else 24)):
            lits = rng.sample(facts, rng.randint(1, min(6, nf)))
            cut = rng.randint(0, len(lits))
            tag.append((0.5, ids(lits[:cut]), ids(lits[cut:]), ids(), ()))
        tag = tuple(tag)
        expected = P.wmc([(cl[1], cl[2]) for cl in tag], probs)
        assert c.recover(tag).hex() == expected.hex()


@pytest.mark.parametrize("k", [1, 5, 20])
def test_negation_of_wide_tags_same_as_python(k):
    """negate in C on tags of 1 to 24 clauses (beyond its on-stack buffers: more than 16 clauses,
    more than 64 literals), positive facts shared between clauses and in exclusive sets, negative
    literals: the same tag as the Python cnf2dnf_k. (Negative literals use facts of their own: a
    fact positive in one proof and negative in another can make the search exponential, in both.)"""
    import random

    rng = random.Random(k)
    c = P.TopKProofsProvenance(k, accelerated=True)
    py = P.TopKProofsProvenance(k, accelerated=False)
    py.fact_probs, py.fact_group = c.fact_probs, c.fact_group
    for f in range(200):
        c.fact_probs.append(rng.choice([0.5, 0.25, rng.random()]))
        c.fact_group.append(rng.choice([-1, -1, f % 7]) if f < 40 else -1)
    ids = P._topk.ids
    for _ in range(20):
        clauses, fresh = [], iter(range(40, 200))
        for _ in range(rng.randint(1, 24)):
            pos = rng.sample(range(40), rng.randint(1, 4))
            neg = [next(fresh) for _ in range(rng.choice([0, 0, 1]))]
            groups = sorted({c.fact_group[f] for f in pos if c.fact_group[f] >= 0})
            clauses.append((0.5, ids(pos), ids(neg), ids(groups), ()))
        tag = tuple(clauses)
        assert c.negate(tag) == P.TopKProofsProvenance.negate(py, tag)
