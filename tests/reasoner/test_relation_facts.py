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
