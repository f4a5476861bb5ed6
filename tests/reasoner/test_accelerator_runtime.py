"""C accelerator paths of the runtime that are not tag operations: they must change nothing.

Skipped when the extension is not built (the pure-Python runtime is then the only path).
"""

from __future__ import annotations

import pytest
from nsl_reasoner import provenance as P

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
    from nsl_reasoner import Fact, compile_program, run

    src = """
    type a(x: i32), b(x: i32)
    rel a = {0.5::(1), 0.25::(1), 0.75::(2)}
    rel b(x) = a(x)
    query a
    query b
    """
    facts = [Fact("a", (1,), 0.5), Fact("a", (3,), 0.1), Fact("a", (3,), 0.2), Fact("a", (2,))]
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

    from nsl_reasoner import Fact, compile_program, run
    from nsl_reasoner.runtime import executable

    prog = compile_program(_CMP_RULES)
    plans = [p for ps in executable(prog).plans for p in ps]
    assert all(p.c_spec is not None for p in plans)  # every rule runs in C under topkproofs
    rng = random.Random(k)
    for _ in range(5):
        facts = [Fact("a", (x, rng.randrange(10)), rng.choice([0.5, 0.25, rng.random()])) for x in range(8)]
        facts += [Fact("b", (x,), rng.random()) for x in range(8) if rng.random() < 0.6]
        facts += [Fact("s", (x, rng.choice("abc")), rng.random()) for x in range(8)]
        facts += [Fact("w", (x, rng.random()), rng.random()) for x in range(8)]
        facts += [Fact("lim", (rng.randrange(3, 7),))]
        monkeypatch.setenv("NSL_REASONER_PURE", "1")
        pure = run(prog, "topkproofs", k, facts=facts)
        monkeypatch.delenv("NSL_REASONER_PURE")
        fast = run(prog, "topkproofs", k, facts=facts)
        assert fast.db.provenance.accelerated
        for name, rel in pure.db.relations.items():
            got = fast.db.relations[name]
            assert list(rel.items()) == list(got.items()), name
            assert all(type(t) is type(got[h]) for h, t in rel.items())
