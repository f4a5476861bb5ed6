"""PSSG relations -> facts from the graph's columns, against the per-relation loop it replaced."""

from __future__ import annotations

import numpy as np
import pytest
from nsl_reasoner.bridge import _relation_facts
from nsl_schemas.messages import RelationTable
from nsl_schemas.vocab import RELATIONS


def reference(table: RelationTable, names, deterministic, floor, threshold, negated):
    out = {n: [] for n in names}
    seen = set()
    for rel in table:
        lst = out.get(rel.name)
        if lst is None:
            continue
        key = (rel.name, rel.a, rel.b)
        if key in seen:
            continue
        seen.add(key)
        if deterministic:
            if rel.p >= threshold:
                lst.append((rel.name, (rel.a, rel.b), None, None))
        elif rel.p >= floor or rel.name in negated:
            lst.append((rel.name, (rel.a, rel.b), rel.p, None))
    return out


@pytest.mark.parametrize("seed", range(12))
def test_same_facts_in_the_same_order(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(0, 400))
    table = RelationTable(code=rng.integers(0, len(RELATIONS), m).astype(np.uint8), a=rng.integers(0, 12, m),
                          b=rng.integers(0, 12, m), p=np.round(rng.random(m), 2))  # many duplicate pairs and p ties
    names = ["near_to", "contain", "surrounded_by"] if seed % 2 else list(RELATIONS)
    negated = {"contain"} if seed % 3 else set()
    det = seed % 4 == 0
    got = {n: [] for n in names}
    _relation_facts(table, got, det, 0.05, 0.5, negated)
    want = reference(table, names, det, 0.05, 0.5, negated)
    assert got == want
    for facts in got.values():
        assert all(type(f[1][0]) is int and (f[2] is None or type(f[2]) is float) for f in facts)


@pytest.mark.parametrize("deterministic", [False, True])
def test_region_facts_are_plain_python_values(deterministic):
    """PSSG -> facts gives Python ints and floats (never numpy scalars), also for numpy-typed ids,
    posteriors and areas and missing attributes; a relation pair listed twice keeps its first copy."""
    from nsl_reasoner import bridge as B
    from nsl_reasoner.synthetic import synthetic_graph
    from nsl_schemas.messages import Relation

    graph = synthetic_graph(60, seed=5)
    for i, reg in enumerate(graph.regions):
        reg.posterior = list(np.asarray(reg.posterior, dtype=np.float32 if i % 2 else np.float64))
        reg.id = np.int64(reg.id)
        reg.area_m2 = np.float32(reg.area_m2) if i % 3 else int(reg.area_m2)
        if i % 4 == 0:
            reg.attributes.pop("is_moving", None)
            reg.attributes.pop("is_flat_surface", None)
    rels = list(graph.relations)
    again = [Relation(name=r.name, a=r.a, b=r.b, p=1.0 - r.p) for r in rels[:5]]
    graph.relations = RelationTable.from_relations(rels + again + [rels[0]])
    reasoner = B.Reasoner(provenance="unit" if deterministic else "topkproofs", deterministic=deterministic)
    facts = B.grouped_facts(graph, reasoner.program, deterministic=deterministic, info=reasoner._info)
    assert facts["region"] and facts["near_to"]
    for name, rows in facts.items():
        for rel, values, p, _group in rows:
            assert rel == name and all(type(v) is int for v in values), (name, values)
            assert (p is None) if deterministic else (p is None or type(p) is float), (name, p)
    first = {(r.name, r.a, r.b): r.p for r in reversed(rels)}  # the first copy of each pair wins
    if not deterministic:
        for rel, (a, b), p, _ in facts["near_to"]:
            assert p == first[(rel, a, b)]
