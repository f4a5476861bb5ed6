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
