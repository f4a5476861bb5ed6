"""Provenance semirings with Scallop's semantics: unit, minmaxprob, addmultprob, topkproofs(k).

A provenance turns input facts into tags and combines tags along derivations:
`add` (disjunction of derivations), `mult` (conjunction), `negate` (None drops the tuple, as under
`unit`), `saturated` (decides whether an updated tag re-enters semi-naive evaluation) and `recover`
(tag -> probability). The aggregators (`count`, `sum`, `min`, `max`, `exists`) are written once over
this interface, exactly as Scallop's foreign aggregates are.

`topkproofs` tags are DNF formulas: a tuple of clauses, each clause
`(prob, pos, neg, groups, rules)` with `pos` / `neg` frozensets of input-fact ids, `groups` the
exclusive-set ids of its positive facts and `rules` the rule ids that produced it (carried for
explanations only: it never takes part in equality, ordering or probability). Clauses built by the
C accelerator hold `_topk.ids` sets instead: one sorted id array each, equal to (and hashing as) the
frozenset of the same ids, so both paths' tags compare equal and either is a valid input.
"""

from __future__ import annotations

import hashlib
import itertools
import os
import warnings
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path

from .errors import EvaluationError

__all__ = [
    "Provenance",
    "UnitProvenance",
    "MinMaxProbProvenance",
    "AddMultProbProvenance",
    "TopKProofsProvenance",
    "make_provenance",
    "accelerator",
    "ACCELERATOR_STATUS",
    "PROVENANCES",
    "Clause",
]

Clause = tuple  # (prob: float, pos: frozenset[int], neg: frozenset[int], groups: frozenset[int], rules: tuple[int, ...])
_EMPTY: frozenset[int] = frozenset()
# Powerset aggregation is exponential, as in Scallop; past this many elements we refuse clearly.
MAX_POWERSET_ELEMENTS = 18


class Provenance:
    name = "abstract"
    probabilistic = True
    tracks_proofs = False

    def __init__(self) -> None:
        self.fact_probs: list[float] = []
        self.fact_group: list[int] = []  # -1 when the fact is in no exclusive set

    # ---- facts
    def register_fact(self, prob: float | None, group: int | None) -> int:
        fid = len(self.fact_probs)
        self.fact_probs.append(1.0 if prob is None else float(prob))
        self.fact_group.append(-1 if group is None else group)
        return fid

    def tag_fact(self, prob: float | None, group: int | None):
        raise NotImplementedError

    def ingest(self, facts, name: str, group_ids: dict, track: bool, fact_rel: list, fact_values: list) -> list:
        """Input facts of one relation, `(relation, values, prob, group)` each -> [(values, tag)].

        `group` (any hashable) names a mutually exclusive set, numbered here in order of appearance;
        under topkproofs each tagged fact's id is recorded in fact_rel / fact_values for proofs.
        """
        if not self.probabilistic:
            return [(f[1], True) for f in facts]
        out = []
        tag_fact = self.tag_fact
        for f in facts:
            values, prob, group = f[1], f[2], f[3]
            if prob is not None and prob.__class__ is bool:
                prob = 1.0 if prob else 0.0
            if group is not None:
                gid = group_ids.get(group)
                if gid is None:
                    gid = group_ids[group] = len(group_ids)
                group = gid
            out.append((values, tag_fact(prob, group)))
            if track and prob is not None:
                fact_rel.append(name)
                fact_values.append(values)
        return out

    def ingest_relation(self, facts, name: str, group_ids: dict, track: bool, fact_rel: list,
                        fact_values: list) -> dict | list:
        """`ingest`, as a dict {values: tag} when no tuple repeats (the C accelerator), else the pairs."""
        return self.ingest(facts, name, group_ids, track, fact_rel, fact_values)

    # ---- semiring
    def zero(self):
        raise NotImplementedError

    def one(self):
        raise NotImplementedError

    def add(self, a, b):
        raise NotImplementedError

    def mult(self, a, b):
        raise NotImplementedError

    def negate(self, a):
        return None

    def minus(self, a, b):
        nb = self.negate(b)
        return None if nb is None else self.mult(a, nb)

    def saturated(self, old, new) -> bool:
        raise NotImplementedError

    def discard(self, t) -> bool:
        return False

    def recover(self, t) -> float:
        raise NotImplementedError

    def with_rule(self, t, rule_id: int):
        return t

    def add_many(self, tags: list):
        """Disjunction of several tags, equal to folding `add` over them in order."""
        acc = tags[0]
        add = self.add
        for t in tags[1:]:
            acc = add(acc, t)
        return acc

    def add_many_rules(self, tags: list, rids: list):
        """`add_many` of derivations, each tagged with the rule that produced it (topkproofs keeps the names)."""
        return self.add_many(tags)

    # ---- aggregators (Scallop's foreign aggregates, multi-world semantics)
    def _chosen_tag(self, tags: Sequence, chosen: set[int] | tuple[int, ...]):
        acc = self.one()
        for i, t in enumerate(tags):
            if i in chosen:
                acc = self.mult(acc, t)
            else:
                nt = self.negate(t)
                if nt is None:
                    return None
                acc = self.mult(acc, nt)
        return acc

    def _powerset(self, n: int, what: str):
        if n > MAX_POWERSET_ELEMENTS:
            raise EvaluationError(
                f"`{what}` over {n} elements under {self.name} enumerates 2^{n} worlds (Scallop does the same);"
                f" limit is {MAX_POWERSET_ELEMENTS}: aggregate over fewer tuples or use `unit`"
            )
        for size in range(n + 1):
            yield from itertools.combinations(range(n), size)

    def agg_count(self, batch: list[tuple]) -> list[tuple]:
        """batch: [(value_tuple, tag)] sorted by value -> [(count, tag)]."""
        if not batch:
            return [(0, self.one())]
        if not self.probabilistic:
            return [(len(batch), self.one())]
        tags = [t for _, t in batch]
        out = []
        for chosen in self._powerset(len(batch), "count"):
            tag = self._chosen_tag(tags, set(chosen))
            if tag is not None:
                out.append((len(chosen), tag))
        return out

    def agg_sum(self, batch: list[tuple], value_index: int) -> list[tuple]:
        if not self.probabilistic:
            return [(sum(v[value_index] for v, _ in batch), self.one())]
        tags = [t for _, t in batch]
        out = []
        for chosen in self._powerset(len(batch), "sum"):
            tag = self._chosen_tag(tags, set(chosen))
            if tag is not None:
                out.append((sum(batch[i][0][value_index] for i in chosen), tag))
        return out

    def agg_exists(self, batch: list[tuple]) -> list[tuple]:
        exists_tag = None
        not_exists = self.one()
        for _, t in batch:
            exists_tag = t if exists_tag is None else self.add(exists_tag, t)
            if not_exists is not None:
                nt = self.negate(t)
                not_exists = None if nt is None else self.mult(not_exists, nt)
        out = []
        if exists_tag is not None:
            out.append((True, exists_tag))
        if not_exists is not None:
            out.append((False, not_exists))
        return out

    def agg_min_max(self, batch: list[tuple], num_args: int, is_min: bool) -> list[tuple]:
        """batch: [(arg_and_value_tuple, tag)] -> [(arg_and_value_tuple, tag)] (Scallop's multi-world min/max)."""
        elems = sorted(batch, key=lambda e: e[0][num_args:])  # stable, as Rust's sort_by_key
        n = len(elems)
        strata = [0]
        cur = None
        for i, (tup, _) in enumerate(elems):
            key = tup[num_args:]
            if cur is None:
                cur = key
            elif key > cur:
                # Scallop compares with the first element of the batch, not the previous stratum.
                strata.append(i)
        out = []
        for si, start in enumerate(strata):
            end = strata[si + 1] if si + 1 < len(strata) else n
            rng = range(0, start) if is_min else range(end, n)
            false_tag = self.one()
            for j in rng:
                nt = self.negate(elems[j][1])
                if nt is None:
                    false_tag = None
                    break
                false_tag = self.mult(false_tag, nt)
            if false_tag is None:
                continue
            for j in range(start, end):
                out.append((elems[j][0], self.mult(false_tag, elems[j][1])))
        return out

    # ---- explanations
    def proofs(self, t) -> list[Clause]:
        return []


class UnitProvenance(Provenance):
    """Plain Datalog (the DetFOL ablation): every tuple is simply true."""

    name = "unit"
    probabilistic = False

    def tag_fact(self, prob, group):
        return True

    def zero(self):
        return True

    def one(self):
        return True

    def add(self, a, b):
        return True

    def mult(self, a, b):
        return True

    def saturated(self, old, new) -> bool:
        return True

    def recover(self, t) -> float:
        return 1.0


class MinMaxProbProvenance(Provenance):
    name = "minmaxprob"

    def tag_fact(self, prob, group):
        return 1.0 if prob is None else float(prob)

    def zero(self):
        return 0.0

    def one(self):
        return 1.0

    def add(self, a, b):
        return a if a >= b else b

    def add_many(self, tags: list):
        return max(tags)

    def add_many_rules(self, tags: list, rids: list):
        return max(tags)

    def mult(self, a, b):
        return a if a <= b else b

    def negate(self, a):
        return 1.0 - a

    def saturated(self, old, new) -> bool:
        return old == new

    def discard(self, t) -> bool:
        return t <= 0.0

    def recover(self, t) -> float:
        return t


class AddMultProbProvenance(Provenance):
    name = "addmultprob"

    def tag_fact(self, prob, group):
        return 1.0 if prob is None else float(prob)

    def zero(self):
        return 0.0

    def one(self):
        return 1.0

    def add(self, a, b):
        s = a + b
        return s if s < 1.0 else 1.0

    def add_many(self, tags: list):
        acc = tags[0]
        for t in tags[1:]:
            acc += t
            if acc >= 1.0:
                return 1.0
        return acc

    def add_many_rules(self, tags: list, rids: list):
        return self.add_many(tags)

    def mult(self, a, b):
        return a * b

    def negate(self, a):
        return 1.0 - a

    def saturated(self, old, new) -> bool:
        return True

    def discard(self, t) -> bool:
        return t <= 0.0

    def recover(self, t) -> float:
        return t


# ------------------------------------------------------------------ top-k proofs

_ONE_CLAUSE: Clause = (1.0, _EMPTY, _EMPTY, _EMPTY, ())


class Certain(tuple):
    """A top-k tag that is exactly one empty (fact-free) proof: `one`, possibly with the rule chain that
    derived it. Joins skip multiplying by it (exact for the probabilities; the chain of a certain
    sub-derivation is then not repeated in the proofs it joins)."""

    __slots__ = ()

# Clause probabilities are products computed incrementally (p1 * p2), which can differ from Scallop's
# fold over fact-id-sorted literals in the last ulp. Orderings only differ where two clauses tie, so
# whenever two probabilities of one list are this close we recompute them exactly and sort again.
_TIE_RTOL = 1e-9


class _RustMaxHeap:
    """std::collections::BinaryHeap's exact push/pop order, so ties break as in Scallop."""

    __slots__ = ("data",)

    def __init__(self) -> None:
        self.data: list = []

    def push(self, item) -> None:
        data = self.data
        data.append(item)
        pos = len(data) - 1
        elem = item
        while pos > 0:
            parent = (pos - 1) // 2
            if elem[0] <= data[parent][0]:
                break
            data[pos] = data[parent]
            pos = parent
        data[pos] = elem

    def pop(self):
        data = self.data
        if not data:
            return None
        last = data.pop()
        if not data:
            return last
        top = data[0]
        data[0] = last
        # sift_down_to_bottom then sift_up, as in Rust
        end = len(data)
        pos = 0
        elem = data[0]
        child = 1
        while child <= end - 2:
            if data[child][0] <= data[child + 1][0]:
                child += 1
            data[pos] = data[child]
            pos = child
            child = 2 * pos + 1
        if child == end - 1:
            data[pos] = data[child]
            pos = child
        while pos > 0:
            parent = (pos - 1) // 2
            if elem[0] <= data[parent][0]:
                break
            data[pos] = data[parent]
            pos = parent
        data[pos] = elem
        return top


def _chain(r1, r2):
    """Rule-id chains: () empty, (rid, chain) a rule applied after chain, (chain, chain) a conjunction."""
    if not r1:
        return r2
    if not r2 or r1 is r2:
        return r1
    return (r1, r2)


def flatten_rules(chain) -> list[int]:
    """Rule ids of a chain in derivation order (innermost first), each once."""
    out: list[int] = []

    def walk(node) -> None:
        while node:
            a, b = node
            if a.__class__ is int:
                walk(b)
                if a not in out:
                    out.append(a)
                return
            walk(a)
            node = b

    walk(chain)
    return out


class TopKProofsProvenance(Provenance):
    """Scallop's `topkproofs`: tags are DNFs of at most k proofs; probability = exact WMC of the proofs."""

    name = "topkproofs"
    tracks_proofs = True

    def __init__(self, k: int = 3, *, accelerated: bool | None = None) -> None:
        """accelerated: use the C module `_topk` (None = when it is built and NSL_REASONER_PURE is unset)."""
        super().__init__()
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.k = k
        self._zero: tuple = ()
        self._one: tuple = Certain((_ONE_CLAUSE,))
        if accelerated is None:
            accelerated = accelerator() is not None
        if accelerated and _topk is None:
            raise RuntimeError("the C accelerator nsl_engine._topk is not built")
        self.accelerated = bool(accelerated)
        if self.accelerated:
            # same operations, same results; the Python methods below stay the reference
            probs, groups = self.fact_probs, self.fact_group
            self.mult = partial(_topk.mult, k, probs, groups)
            self.add = partial(_topk.add, k, probs)
            self.add_many_rules = partial(_topk.add_many_rules, k, probs)
            self.with_rule = _topk.with_rule
            self.negate = partial(_topk.negate, k, probs, groups)
            self.minus = partial(_topk.minus, k, probs, groups)
            self._c_recover = partial(_topk.recover, probs)
            self.finalize = partial(_topk.finalize, k, probs, groups)
            self._c_ingest = partial(_topk.ingest, probs, groups)

    # ---- clause helpers
    def clause_prob(self, pos: frozenset, neg: frozenset) -> float:
        """Fold over literals sorted by fact id, exactly as Scallop's `clause_probability`."""
        probs = self.fact_probs
        p = 1.0
        if not neg:
            for f in sorted(pos):
                p *= probs[f]
            return p
        for f in sorted(pos | neg):
            p *= probs[f] if f in pos else 1.0 - probs[f]
        return p

    def tag_fact(self, prob, group):
        if prob is None:  # untagged facts are `one` and get no id, as in Scallop
            return self._one
        fid = len(self.fact_probs)
        p = float(prob)
        self.fact_probs.append(p)
        if group is None:
            self.fact_group.append(-1)
            return ((p, frozenset((fid,)), _EMPTY, _EMPTY, ()),)
        self.fact_group.append(group)
        return ((p, frozenset((fid,)), _EMPTY, frozenset((group,)), ()),)

    def zero(self):
        return self._zero

    def one(self):
        return self._one

    def finalize(self, buckets: dict) -> None:
        """A non-recursive stratum's derivations in place: each `(tag, rid)` pair or list of pairs
        becomes its merged tag (`with_rule` for one derivation, `add_many_rules` for several)."""
        with_rule, add_many_rules = self.with_rule, self.add_many_rules
        for t, o in buckets.items():
            if o.__class__ is list:
                buckets[t] = add_many_rules([x[0] for x in o], [x[1] for x in o])
            else:
                buckets[t] = o[0] if o[1] < 0 else with_rule(o[0], o[1])

    def ingest_relation(self, facts, name: str, group_ids: dict, track: bool, fact_rel: list,
                        fact_values: list) -> dict | list:
        if self.accelerated:
            return self._c_ingest(group_ids, self._one, facts, name, fact_rel, fact_values, True)
        return self.ingest(facts, name, group_ids, track, fact_rel, fact_values)

    def ingest(self, facts, name: str, group_ids: dict, track: bool, fact_rel: list, fact_values: list) -> list:
        if self.accelerated:
            return self._c_ingest(group_ids, self._one, facts, name, fact_rel, fact_values)
        out = []
        append = out.append
        probs = self.fact_probs
        groups = self.fact_group
        one = self._one
        for f in facts:
            values, prob, group = f[1], f[2], f[3]
            if prob is None:
                append((values, one))
                continue
            if prob.__class__ is bool:
                prob = 1.0 if prob else 0.0
            fid = len(probs)
            probs.append(prob)
            if group is None:
                groups.append(-1)
                append((values, ((prob, frozenset((fid,)), _EMPTY, _EMPTY, ()),)))
            else:
                gid = group_ids.get(group)
                if gid is None:
                    gid = group_ids[group] = len(group_ids)
                groups.append(gid)
                append((values, ((prob, frozenset((fid,)), _EMPTY, frozenset((gid,)), ()),)))
            fact_rel.append(name)
            fact_values.append(values)
        return out

    def _sort_truncate(self, clauses: list) -> tuple:
        k = self.k
        if len(clauses) > 1:
            order = sorted(clauses, key=_neg_prob)  # stable, like Rust's sort_by
            prev = order[0][0]
            for c in order[1:]:
                p = c[0]
                if prev - p <= _TIE_RTOL * prev:
                    exact = [(self.clause_prob(c[1], c[2]),) + c[1:] for c in clauses]
                    order = sorted(exact, key=_neg_prob)
                    break
                prev = p
            clauses = order
        if len(clauses) > k:
            return tuple(clauses[:k])
        return tuple(clauses)

    def add(self, a, b):
        if not b and len(a) == 1:
            return a
        if not a and len(b) == 1:
            return b
        out = []
        seen = set()
        for c in a:
            key = (c[1], c[2])
            if key not in seen:
                seen.add(key)
                out.append(c)
        for c in b:
            key = (c[1], c[2])
            if key not in seen:
                seen.add(key)
                out.append(c)
        return self._sort_truncate(out)

    def add_many(self, tags: list):
        """One dedup + sort + truncate over all clauses: the same clauses, in the same order, as folding
        `add` pairwise (a clause cut by an intermediate truncation has k better ones before it)."""
        if len(tags) == 1:
            return tags[0]
        out = []
        seen = set()
        for t in tags:
            for c in t:
                key = (c[1], c[2])
                if key not in seen:
                    seen.add(key)
                    out.append(c)
        return self._sort_truncate(out)

    def add_many_rules(self, tags: list, rids: list):
        """`add_many` of derivations by rule `rids[i]`; the rule id is attached to surviving proofs only."""
        if len(tags) == 1:
            t = tags[0]
            rid = rids[0]
            if rid < 0:
                return t
            return self.with_rule(t, rid)
        out = []
        seen = set()
        for t, rid in zip(tags, rids, strict=True):
            for c in t:
                key = (c[1], c[2])
                if key not in seen:
                    seen.add(key)
                    out.append((c, rid))
        k = self.k
        if len(out) > 1:
            order = sorted(out, key=_neg_prob_pair)
            prev = order[0][0][0]
            for item in order[1:]:
                p = item[0][0]
                if prev - p <= _TIE_RTOL * prev:
                    exact = [((self.clause_prob(c[1], c[2]),) + c[1:], rid) for c, rid in out]
                    order = sorted(exact, key=_neg_prob_pair)
                    break
                prev = p
            out = order[:k]
        res = []
        for c, rid in out:
            if rid >= 0:
                c = (c[0], c[1], c[2], c[3], (rid, c[4]))
            res.append(c)
        return tuple(res)

    def _merge(self, c1: Clause, c2: Clause):
        """Conjunction of two clauses; None when contradictory or using two facts of one exclusive set."""
        p1, pos1, neg1, g1, r1 = c1
        p2, pos2, neg2, g2, r2 = c2
        if not pos1 and not neg1:
            return c2 if not r1 else (p2, pos2, neg2, g2, _chain(r1, r2))
        if not pos2 and not neg2:
            return c1 if not r2 else (p1, pos1, neg1, g1, _chain(r1, r2))
        if neg2 and not pos1.isdisjoint(neg2):
            return None
        if neg1 and not pos2.isdisjoint(neg1):
            return None
        if g1 and g2:
            g = g1 | g2
            if len(g) < len(g1) + len(g2):
                common = pos1 & pos2
                groups = self.fact_group
                shared = sum(1 for f in common if groups[f] >= 0)
                if len(g) < len(g1) + len(g2) - shared:
                    return None
        else:
            g = g1 or g2
        if pos1.isdisjoint(pos2) and (not neg1 or not neg2 or neg1.isdisjoint(neg2)):
            pos = pos1 | pos2
            neg = (neg1 | neg2) if (neg1 and neg2) else (neg1 or neg2)
            return (p1 * p2, pos, neg, g, _chain(r1, r2))
        pos = pos1 | pos2
        neg = (neg1 | neg2) if (neg1 and neg2) else (neg1 or neg2)
        return (self.clause_prob(pos, neg), pos, neg, g, _chain(r1, r2))

    def mult(self, a, b):
        if not a or not b:
            return self._zero
        merge = self._merge
        if len(a) == 1 and len(b) == 1:
            c = merge(a[0], b[0])
            return self._zero if c is None else (c,)
        out = []
        seen = set()
        for c1 in a:
            for c2 in b:
                c = merge(c1, c2)
                if c is None:
                    continue
                key = (c[1], c[2])
                if key not in seen:
                    seen.add(key)
                    out.append(c)
        return self._sort_truncate(out)

    def negate(self, t):
        # CNF: each proof negated literal by literal
        cnf = []
        probs = self.fact_probs
        for c in t:
            lits = [(f, False) for f in c[1]] + [(f, True) for f in c[2]]
            lits.sort(key=lambda lit: lit[0])  # literals are kept sorted by fact id
            # then by literal probability, most probable first (stable)
            lits.sort(key=lambda lit: -(probs[lit[0]] if lit[1] else 1.0 - probs[lit[0]]))
            cnf.append(lits)
        return self._cnf2dnf_k(cnf, self.k)

    def _cnf2dnf_k(self, cnf: list[list[tuple[int, bool]]], k: int) -> tuple:
        if not cnf:
            return self._one
        if any(not c for c in cnf):
            return self._zero
        probs = self.fact_probs
        groups = self.fact_group
        n = len(cnf)
        if n == 1:
            # one proof negated: each literal alone, in order (distinct, so no duplicates)
            out = []
            for f, sign in cnf[0][:k]:
                if sign:
                    g = groups[f]
                    out.append((probs[f], frozenset((f,)), _EMPTY, frozenset((g,)) if g >= 0 else _EMPTY, ()))
                else:
                    out.append((1.0 - probs[f], _EMPTY, frozenset((f,)), _EMPTY, ()))
            return tuple(out)
        lens = [len(c) for c in cnf]

        def make(indices: tuple):
            pos = set()
            neg = set()
            for j in range(n):
                ij = indices[j]
                if ij >= lens[j]:
                    return None
                f, sign = cnf[j][ij]
                (pos if sign else neg).add(f)
            valid = pos.isdisjoint(neg)
            # probability folded over the literals sorted by (fact id, sign), deduplicated
            p = 1.0
            for f in sorted(pos | neg):
                if f in pos:
                    p *= probs[f]
                if f in neg:
                    p *= 1.0 - probs[f]
            return (p, indices, pos, neg, valid)

        heap = _RustMaxHeap()
        visited = set()
        result = []
        heap.push(make((0,) * n))
        while len(result) < k:
            elem = heap.pop()
            if elem is None:
                break
            p, indices, pos, neg, valid = elem
            if indices in visited:
                continue
            visited.add(indices)
            if valid:
                gl = [groups[f] for f in pos if groups[f] >= 0]
                g = frozenset(gl)
                if len(g) == len(gl):
                    result.append((p, frozenset(pos), frozenset(neg) if neg else _EMPTY, g, ()))
            for i in range(n):
                nxt = indices[:i] + (indices[i] + 1,) + indices[i + 1:]
                e = make(nxt)
                if e is not None:
                    heap.push(e)
        return tuple(result)

    def saturated(self, old, new) -> bool:
        if len(old) != len(new):
            return False
        for c1, c2 in zip(old, new, strict=True):
            if c1[1] != c2[1] or c1[2] != c2[2]:
                return False
        return True

    def discard(self, t) -> bool:
        return not t

    def with_rule(self, t, rule_id: int):
        if len(t) == 1:
            c = t[0]
            if not c[1] and not c[2]:
                return Certain(((1.0, _EMPTY, _EMPTY, _EMPTY, (rule_id, c[4])),))
            return ((c[0], c[1], c[2], c[3], (rule_id, c[4])),)
        return tuple([(c[0], c[1], c[2], c[3], (rule_id, c[4])) for c in t])

    def recover(self, t) -> float:
        if self.accelerated:
            r = self._c_recover(t)
            if r is not None:
                return r
        n = len(t)
        if n == 0:
            return 0.0
        if n == 1:
            c = t[0]
            return self.clause_prob(c[1], c[2])
        return wmc([(c[1], c[2]) for c in t], self.fact_probs)

    def proofs(self, t) -> list[Clause]:
        return list(t)


def _neg_prob(c: Clause) -> float:
    return -c[0]


def _neg_prob_pair(item) -> float:
    return -item[0][0]


def wmc(clauses: list[tuple[frozenset, frozenset]], probs: Sequence[float]) -> float:
    """Exact weighted model count of a DNF whose variables are independent facts.

    clauses: [(positive fact ids, negative fact ids)]; probs[f] = P(fact f). The facts are renumbered
    0..m-1 so that clauses become pairs of bit masks; then Shannon expansion on the most frequent
    fact with memoised sub-formulas, and inclusion-exclusion once three or fewer clauses remain.
    The C accelerator's `recover` performs the same floating-point operations in the same order.
    """
    # facts numbered by ascending id: the result depends on the clauses only, not on set iteration order
    fids: set[int] = set()
    for pos, neg in clauses:
        fids.update(pos)
        fids.update(neg)
    ids = {f: i for i, f in enumerate(sorted(fids))}
    cl = set()
    for pos, neg in clauses:
        pm = nm = 0
        for f in pos:
            pm |= 1 << ids[f]
        for f in neg:
            nm |= 1 << ids[f]
        if pm & nm:
            continue
        if not pm and not nm:
            return 1.0
        cl.add((pm, nm))
    if not cl:
        return 0.0
    pr = [0.0] * len(ids)
    for f, i in ids.items():
        pr[i] = probs[f]
    return _shannon(tuple(sorted(cl)), pr, {})


def _conj_prob(pm: int, nm: int, pr: list[float]) -> float:
    p = 1.0
    while pm:
        b = pm & -pm
        p *= pr[b.bit_length() - 1]
        pm ^= b
    while nm:
        b = nm & -nm
        p *= 1.0 - pr[b.bit_length() - 1]
        nm ^= b
    return p


def _shannon(cl: tuple, pr: list[float], memo: dict) -> float:
    n = len(cl)
    if n == 1:
        return _conj_prob(cl[0][0], cl[0][1], pr)
    hit = memo.get(cl)
    if hit is not None:
        return hit
    if n <= 3:
        total = 0.0
        for mask in range(1, 1 << n):
            pm = nm = 0
            bits = 0
            for i in range(n):
                if mask >> i & 1:
                    bits += 1
                    pm |= cl[i][0]
                    nm |= cl[i][1]
            if pm & nm:
                continue
            q = _conj_prob(pm, nm, pr)
            total += q if bits & 1 else -q
        memo[cl] = total
        return total
    counts: dict[int, int] = {}
    for pm, nm in cl:
        m = pm | nm
        while m:
            b = m & -m
            counts[b] = counts.get(b, 0) + 1
            m ^= b
    v = max(counts, key=counts.__getitem__)
    p = pr[v.bit_length() - 1]
    hi, lo = set(), set()
    hi_true = lo_true = False
    nv = ~v
    for pm, nm in cl:
        if pm & v:
            pm2 = pm & nv
            if not pm2 and not nm:
                hi_true = True
            elif not hi_true:
                hi.add((pm2, nm))
        elif nm & v:
            nm2 = nm & nv
            if not pm and not nm2:
                lo_true = True
            elif not lo_true:
                lo.add((pm, nm2))
        else:
            if not hi_true:
                hi.add((pm, nm))
            if not lo_true:
                lo.add((pm, nm))
    w_hi = 1.0 if hi_true else (_shannon(tuple(sorted(hi)), pr, memo) if hi else 0.0)
    w_lo = 1.0 if lo_true else (_shannon(tuple(sorted(lo)), pr, memo) if lo else 0.0)
    r = p * w_hi + (1.0 - p) * w_lo
    memo[cl] = r
    return r


PROVENANCES: dict[str, Callable[..., Provenance]] = {
    "unit": lambda k=3: UnitProvenance(),
    "minmaxprob": lambda k=3: MinMaxProbProvenance(),
    "addmultprob": lambda k=3: AddMultProbProvenance(),
    "topkproofs": lambda k=3: TopKProofsProvenance(k),
}


def make_provenance(name: str, k: int = 3) -> Provenance:
    """Provenance by Scallop name (`unit`, `minmaxprob`, `addmultprob`, `topkproofs`)."""
    try:
        return PROVENANCES[name](k)
    except KeyError:
        raise ValueError(f"unknown provenance {name!r}; known: {', '.join(PROVENANCES)}") from None


def _load_accelerator() -> tuple[object | None, str]:
    """(the C module or None, why not): the optional accelerator, refused when its source changed.

    setup.py records the SHA-256 of `_topk.c` in the module; when the source next to it no longer
    has that hash the module is stale (built from other code) and the Python path runs instead,
    with one RuntimeWarning (the test suite turns it into an error). Without a source file (an
    installed wheel) the module is trusted.
    """
    try:
        from . import _topk as module
    except ImportError as exc:
        return None, f"not built ({exc})"
    source = Path(__file__).with_name("_topk.c")
    if source.is_file():
        built = getattr(module, "SOURCE_SHA256", "")
        have = hashlib.sha256(source.read_bytes()).hexdigest()
        if built != have:
            why = (f"nsl_engine._topk is stale: built from a _topk.c with SHA-256 {built[:12] or '(none recorded)'},"
                   f" the source is {have[:12]}; rebuild it (make install, or python setup.py build_ext --inplace"
                   " in engine/)")
            warnings.warn(why + "; using the pure-Python path", RuntimeWarning, stacklevel=3)
            return None, why
    module.init(Certain, _EMPTY)
    return module, "built"


_topk, ACCELERATOR_STATUS = _load_accelerator()


def accelerator():
    """The C accelerator module when it is built (and not stale) and NSL_REASONER_PURE is unset, else None.

    The one place that decides between the C and the pure-Python paths (read at each call, so a
    test can switch it with the environment variable)."""
    return _topk if _topk is not None and not os.environ.get("NSL_REASONER_PURE") else None
