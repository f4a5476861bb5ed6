"""The C accelerator's clause sets (`_topk.ids`) behave exactly as frozensets of the same ints.

Clauses built by the accelerator hold their pos / neg / groups sets as `ids` (one sorted array per
set); the pure-Python reference uses frozensets. Tags of both paths compare equal, hash alike
(so they deduplicate together in the reference's `seen` sets) and the reference's operations accept
either. Skipped when the extension is not built.
"""

from __future__ import annotations

import pickle
import random

import pytest
from nsl_engine import provenance as P

pytestmark = pytest.mark.skipif(P._topk is None, reason="C accelerator not built")


def _sets(seed: int, n: int = 300):
    rng = random.Random(seed)
    out = [[], [0], [1], [2**40], list(range(100))]
    for _ in range(n):
        hi = rng.choice([8, 100, 10**6, 2**62])
        out.append(rng.sample(range(hi), rng.randint(0, min(12, hi))))
    return out


def test_ids_equal_and_hash_as_frozensets():
    ids = P._topk.ids
    for s in _sets(1):
        a, f = ids(s), frozenset(s)
        assert a == f and f == a and not (a != f) and not (f != a)
        assert hash(a) == hash(f)
        assert len(a) == len(f) and bool(a) == bool(f)
        assert list(a) == sorted(f)  # iteration is ascending
        assert pickle.loads(pickle.dumps(a)) == f
        for x in list(f)[:3] + [max(f, default=0) + 1, -1, 1.0, "x", None]:
            assert (x in a) == (x in f)
    assert ids([2, 1, 2]) == frozenset({1, 2}) and ids() == frozenset() and ids() != frozenset({0})
    assert ids([1]) != {1, 2} and ids([1]) != [1] and ids([1]) != (1,)
    with pytest.raises(ValueError):
        ids([-1])
    with pytest.raises(TypeError):
        ids(["a"])


def test_ids_set_operations_as_frozensets():
    ids = P._topk.ids
    rng = random.Random(2)
    sets = _sets(2, 80)
    for _ in range(400):
        x, y = rng.choice(sets), rng.choice(sets)
        fx, fy = frozenset(x), frozenset(y)
        for a, b in [(ids(x), ids(y)), (ids(x), fy), (fx, ids(y))]:
            assert a | b == fx | fy and a & b == fx & fy and a - b == fx - fy
            assert a.isdisjoint(b) == fx.isdisjoint(fy)
        assert type(ids(x) | ids(y)) is ids  # both ids: an ids
        assert {(ids(x), ids(y)), (fx, fy)} == {(fx, fy)}  # one key in a set


def test_clauses_built_in_c_hold_ids_and_equal_the_reference():
    """mult / negate / add_many_rules in C build ids sets; the reference on the same inputs builds
    frozensets; the tags are equal either way, and the reference accepts the C tags as inputs."""
    c = P.TopKProofsProvenance(3, accelerated=True)
    py = P.TopKProofsProvenance(3, accelerated=False)
    py.fact_probs, py.fact_group = c.fact_probs, c.fact_group
    f = [c.tag_fact(p, g) for p, g in [(0.5, None), (0.25, 0), (0.9, 0), (0.1, None), (0.75, 1)]]
    prod = c.mult(c.add(f[0], f[1]), c.add(f[3], f[4]))
    assert all(type(cl[1]) is P._topk.ids for cl in prod)
    assert prod == P.TopKProofsProvenance.mult(py, P.TopKProofsProvenance.add(py, f[0], f[1]),
                                               P.TopKProofsProvenance.add(py, f[3], f[4]))
    neg = c.negate(prod)
    assert neg == P.TopKProofsProvenance.negate(py, prod)
    both = c.mult(prod, neg)
    assert both == P.TopKProofsProvenance.mult(py, prod, neg)
    assert c.recover(both) == P.TopKProofsProvenance.recover(py, both)
    assert c.add(prod, f[2]) == P.TopKProofsProvenance.add(py, prod, f[2])
