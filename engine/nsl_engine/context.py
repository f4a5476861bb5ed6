"""A `ScallopContext` that mirrors scallopy's, so code written for scallopy runs on this engine.

    ctx = ScallopContext(provenance="topkproofs", k=3)
    ctx.add_relation("edge", (int, int))
    ctx.add_facts("edge", [(0.9, (0, 1)), (0.8, (1, 2))])
    ctx.add_rule("path(a, c) = edge(a, c) or path(a, b) and edge(b, c)")
    ctx.run()
    ctx.relation("path")   # [(0.9, (0, 1)), (0.72, (0, 2)), (0.8, (1, 2))]

As in scallopy: under `unit` facts are plain tuples and `relation` returns plain tuples; under the
probabilistic provenances facts are `(prob, tuple)` and `relation` returns `(prob, tuple)` pairs,
sorted by tuple. `disjunctions` in `add_facts` lists groups of indices into the added facts that are
mutually exclusive. Types may be Python types (int -> i32, float -> f32, str -> String, bool) or
Scallop type names ("i32", "usize", ...).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from . import ast as A
from .api import InputFact, Result, compile_program, run
from .compiler import KNOWN_TYPES, normalize_type
from .errors import ReasonerError
from .parser import parse, parse_rule
from .provenance import PROVENANCES
from .runtime import DEFAULT_ITER_LIMIT

__all__ = ["ScallopContext"]

_PY_TYPES = {int: "i32", float: "f32", str: "String", bool: "bool"}


def _type_name(t) -> str:
    if isinstance(t, str):
        name = normalize_type(t)
        if name not in KNOWN_TYPES:
            raise ReasonerError(f"unknown type {t!r}")
        return name
    if t in _PY_TYPES:
        return _PY_TYPES[t]
    raise ReasonerError(f"unsupported relation type {t!r}; use int, float, str, bool or a Scallop type name")


class ScallopContext:
    """scallopy-compatible context: collect relations, facts and rules; `run`; read `relation`s."""

    def __init__(self, provenance: str = "unit", k: int = 3, *, iter_limit: int = DEFAULT_ITER_LIMIT) -> None:
        if provenance not in PROVENANCES:
            raise ReasonerError(f"unknown provenance {provenance!r}; known: {', '.join(PROVENANCES)}")
        self.provenance = provenance
        self.k = k
        self.iter_limit = iter_limit
        self._items: list[A.Item] = []
        self._types: dict[str, list[str]] = {}
        self._facts: list[InputFact] = []
        self._groups = 0
        self._result: Result | None = None

    # ---- building
    def add_relation(self, relation_name: str, relation_types, **_ignored) -> None:
        """Declare a relation: `relation_types` is one type or a tuple of types."""
        if not isinstance(relation_types, (tuple, list)):
            relation_types = (relation_types,)
        self._types[relation_name] = [_type_name(t) for t in relation_types]
        self._result = None

    def add_facts(self, relation: str, elems: Iterable, disjunctions: Sequence[Sequence[int]] | None = None) -> None:
        """Facts for `relation`: tuples under `unit`, `(prob, tuple)` under probabilistic provenances."""
        elems = list(elems)
        group_of: dict[int, object] = {}
        for group in disjunctions or ():
            self._groups += 1
            gid = ("disjunction", self._groups)
            for i in group:
                if not 0 <= i < len(elems):
                    raise ReasonerError(f"disjunction index {i} is out of range for {len(elems)} facts")
                group_of[i] = gid
        probabilistic = self.provenance != "unit"
        for i, e in enumerate(elems):
            prob = None
            tup = e
            if (
                isinstance(e, tuple)
                and len(e) == 2
                and isinstance(e[1], tuple)
                and isinstance(e[0], (int, float))
                and not isinstance(e[0], bool)
            ):
                prob, tup = float(e[0]), e[1]
            elif not isinstance(e, tuple):
                tup = (e,)
            if not probabilistic:
                prob = None
            self._facts.append(InputFact(relation, tuple(tup), prob, group_of.get(i)))
        self._result = None

    def add_rule(self, rule: str, tag: float | None = None) -> None:
        """A rule without the `rel` keyword, e.g. `path(a, c) = edge(a, b), path(b, c)`."""
        rd = parse_rule(rule)
        if tag is not None:
            rd.tag = tag
        self._items.append(rd)
        self._result = None

    def add_program(self, program: str) -> None:
        """Any Scallop program text (types, facts, rules, queries)."""
        self._items.extend(parse(program).items)
        self._result = None

    def set_iter_limit(self, k: int) -> None:
        self.iter_limit = k
        self._result = None

    # ---- running
    def run(self) -> None:
        program = compile_program(self._items, self._facts, self._types)
        outputs = sorted(n for n, r in program.relations.items() if not r.hidden)
        self._result = run(program, self.provenance, self.k, iter_limit=self.iter_limit, outputs=outputs)

    def _require_result(self) -> Result:
        if self._result is None:
            self.run()
        assert self._result is not None
        return self._result

    def relation(self, relation: str) -> list:
        """Tuples of a relation sorted by tuple: `(prob, tuple)` pairs, or plain tuples under `unit`."""
        res = self._require_result()
        if relation not in res.db.program.relations:
            raise ReasonerError(f"unknown relation `{relation}`")
        prov = res.db.provenance
        if self.provenance == "unit":
            return [t for t, _ in res.db.tuples(relation)]
        return [(prov.recover(tag), t) for t, tag in res.db.tuples(relation)]

    def has_relation(self, relation: str) -> bool:
        if self._result is not None:
            return relation in self._result.db.program.relations
        return relation in self._types or any(
            getattr(it, "name", None) == relation or getattr(getattr(it, "head", None), "pred", None) == relation
            for it in self._items) or any(f.relation == relation for f in self._facts)

    def relations(self) -> list[str]:
        res = self._require_result()
        return sorted(n for n, r in res.db.program.relations.items() if not r.hidden)

    def result(self) -> Result:
        """The full run result (probabilities, proofs, text / JSON output) of this engine."""
        return self._require_result()
