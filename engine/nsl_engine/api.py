"""Public entry points: compile a Scallop program, run it, read probabilities and proofs.

    >>> prog = compile_program('rel 0.9::a(1)  rel b(x) = a(x)  query b')
    >>> res = run(prog, "topkproofs", k=3)
    >>> res.text()
    'b: {0.9::(1)}\\n'

`Result.relation(name)` gives `DerivedTuple`s (tuple, prob, proofs); under `topkproofs` each proof
names the rules that produced it and the input facts it used (`Derivation.render()` prints it for a
person, e.g. "hazard(12) 0.83 because r_hazard_near_person: near_to(12, 31) 0.91, person(31) 0.92").
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from decimal import Decimal
from typing import NamedTuple

from . import ast as A
from .compiler import CompiledProgram, FactSpec, compile_items
from .errors import ReasonerError
from .parser import parse
from .provenance import flatten_rules, make_provenance
from .runtime import DEFAULT_ITER_LIMIT, Budget, Database, evaluate

__all__ = [
    "compile_program",
    "run",
    "run_source",
    "Result",
    "DerivedTuple",
    "Derivation",
    "FactRef",
    "format_prob",
    "format_value",
    "format_tuple",
    "InputFact",
]


class InputFact(NamedTuple):
    """An input fact given from Python (a caller's bridge, ScallopContext): `prob::relation(values)`.

    `group` puts facts in a mutually exclusive set (any hashable id other than an int); None =
    independent. `prob` None = a certain fact.
    """

    relation: str
    values: tuple
    prob: float | None = None
    group: object = None


def compile_program(source: str | Sequence[A.Item], facts: Iterable[InputFact] = (),
                    types: dict[str, list[str]] | None = None) -> CompiledProgram:
    """Parse (when given text) and compile; raises ReasonerError (with line:col where it applies)."""
    items = parse(source).items if isinstance(source, str) else list(source)
    extra = []
    groups: dict = {}
    for f in facts:
        g = None
        if f.group is not None:
            g = groups.setdefault(f.group, 1_000_000 + len(groups))
        extra.append(FactSpec(f.relation, tuple((v, _family(v), None) for v in f.values), f.prob, g, None))
    return compile_items(items, types, extra)


def _family(v) -> str:
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int):
        return "int"
    if isinstance(v, float):
        return "float"
    if isinstance(v, str):
        return "str"
    raise ReasonerError(f"unsupported fact value {v!r} ({type(v).__name__})")


def run(program: CompiledProgram, provenance: str = "topkproofs", k: int = 3, *,
        iter_limit: int = DEFAULT_ITER_LIMIT, outputs: Sequence[str] | None = None,
        facts: Iterable[InputFact] | dict = (), check: bool = True, track_rules: set[int] | None = None,
        budget: Budget | None = None) -> Result:
    """Evaluate a compiled program. Only what `outputs` (default: the program's queries) needs is computed.

    facts: input facts added to this run only (the program is not recompiled); their relations must
    be declared in the program and their values must match the declared types. check=False skips
    that validation for callers that build well-typed facts themselves (the PSSG bridge), which may
    then also pass {relation: [(relation, values, prob, group)]}. track_rules: ids of the rules whose
    names proofs record (None = every rule). budget: tuple / time bounds of this run
    (`runtime.Budget`; BudgetExceededError when spent).
    """
    prov = make_provenance(provenance, k)
    wanted = list(outputs) if outputs is not None else list(program.outputs)
    for name in wanted:
        if name not in program.relations:
            raise ReasonerError(f"no relation `{name}` in the program")
    if check:
        extra = check_facts(program, itertools.chain.from_iterable(facts.values()) if isinstance(facts, dict) else facts)
    else:
        extra = facts if isinstance(facts, dict) else list(facts)
    db = evaluate(program, prov, iter_limit=iter_limit, needed=set(wanted), facts=extra, track_rules=track_rules,
                  budget=budget)
    return Result(db, wanted)


_PY_TYPE_OK = {
    "int": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "float": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "str": lambda v: isinstance(v, str),
    "bool": lambda v: isinstance(v, bool),
    "char": lambda v: isinstance(v, str) and len(v) == 1,
}


def check_facts(program: CompiledProgram, facts: Iterable[InputFact]) -> list[FactSpec]:
    """Type-check run-time facts against the program's relation types -> FactSpecs for the runtime."""
    from .compiler import _FAMILY_OF

    out: list[FactSpec] = []
    rels = program.relations
    checkers: dict[str, list] = {}
    for f in facts:
        chk = checkers.get(f.relation)
        if chk is None:
            info = rels.get(f.relation)
            if info is None or info.hidden:
                raise ReasonerError(f"fact for `{f.relation}`, which the program does not declare")
            chk = checkers[f.relation] = [(_PY_TYPE_OK[_FAMILY_OF[t]], t) for t in info.types]
        values = f.values
        if len(values) != len(chk):
            raise ReasonerError(f"fact {f.relation}{tuple(values)!r} has {len(values)} values; `{f.relation}` takes"
                                f" {len(chk)}")
        for v, (ok, t) in zip(values, chk, strict=True):
            if not ok(v):
                raise ReasonerError(f"fact {f.relation}{tuple(values)!r}: {v!r} is not a {t}")
        if any(t in ("f32", "f64") for _, t in chk):
            values = tuple(float(v) if t in ("f32", "f64") else v for v, (_, t) in zip(values, chk, strict=True))
        p = f.prob
        if p is not None and not (0.0 <= p <= 1.0):
            raise ReasonerError(f"fact {f.relation}{tuple(values)!r}: probability {p} is outside [0, 1]")
        g = f.group
        if g is not None and isinstance(g, int):
            g = ("ext", g)  # keep clear of the program's own exclusive-set numbers
        out.append(FactSpec(f.relation, tuple(values), p, g, None))
    return out


def run_source(source: str, provenance: str = "topkproofs", k: int = 3, *, facts: Iterable[InputFact] = (),
               iter_limit: int = DEFAULT_ITER_LIMIT) -> Result:
    """Parse, compile and run program text in one call."""
    return run(compile_program(source, facts), provenance, k, iter_limit=iter_limit)


# ------------------------------------------------------------------ formatting


def format_prob(p: float) -> str:
    """A probability as Rust's f64 Display prints it (shortest round-trip, never an exponent)."""
    if p == int(p):
        return str(int(p))
    r = repr(p)
    if "e" in r or "E" in r:
        return format(Decimal(r), "f")
    return r


def format_value(v, type_name: str | None = None) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, float):
        return format_prob(v) if v != int(v) else f"{int(v)}"
    return str(v)


def format_tuple(t: tuple) -> str:
    return "(" + ", ".join(format_value(v) for v in t) + ")"


@dataclass(frozen=True, slots=True)
class FactRef:
    """One input fact a proof uses; `negated` when the proof needs it to be false."""

    relation: str
    tuple: tuple
    prob: float
    negated: bool
    fact_id: int

    def render(self) -> str:
        atom = f"{self.relation}({', '.join(format_value(v) for v in self.tuple)})"
        p = 1.0 - self.prob if self.negated else self.prob
        return f"{'not ' if self.negated else ''}{atom} {p:.2f}"

    def to_json(self) -> dict:
        return {"relation": self.relation, "tuple": list(self.tuple), "prob": self.prob, "negated": self.negated,
                "fact_id": self.fact_id}


@dataclass(frozen=True, slots=True)
class Derivation:
    """One proof of a derived tuple: a conjunction of input facts, with the rules that fired.

    rules: the explicitly named rules (`@name` / `// rule:`) among those that fired, outermost first,
    or every rule that fired when none is named; chain: every rule that fired, outermost first.
    """

    prob: float
    rules: tuple[str, ...]
    facts: tuple[FactRef, ...]
    chain: tuple[str, ...] = ()

    def render(self) -> str:
        rules = ", ".join(self.rules) if self.rules else "input fact"
        facts = ", ".join(f.render() for f in self.facts) if self.facts else "certain facts only"
        return f"{rules}: {facts}"

    def to_json(self) -> dict:
        return {"prob": self.prob, "rules": list(self.rules), "chain": list(self.chain),
                "facts": [f.to_json() for f in self.facts], "text": self.render()}


@dataclass(frozen=True, slots=True)
class DerivedTuple:
    relation: str
    tuple: tuple
    prob: float
    proofs: tuple[Derivation, ...] = field(default=())

    def render(self) -> str:
        """'hazard(12) 0.83 because r_hazard_near_person: near_to(12, 31) 0.91, person(31) 0.92'."""
        head = f"{self.relation}({', '.join(format_value(v) for v in self.tuple)}) {self.prob:.2f}"
        if not self.proofs:
            return head
        return head + " because " + "; or ".join(p.render() for p in self.proofs)

    def to_json(self) -> dict:
        return {"tuple": list(self.tuple), "prob": self.prob, "proofs": [p.to_json() for p in self.proofs]}


class Result:
    """Outputs of one run. Relations are read lazily; probabilities are recovered on demand."""

    def __init__(self, db: Database, outputs: list[str]) -> None:
        self.db = db
        self.outputs = outputs
        self.provenance = db.provenance.name
        self._cache: dict[str, list[DerivedTuple]] = {}

    def relation(self, name: str, *, with_proofs: bool = True) -> list[DerivedTuple]:
        """Tuples of a relation sorted by tuple, each with its probability (1.0 under unit) and proofs."""
        if name not in self.db.program.relations:
            raise ReasonerError(f"no relation `{name}` in the program")
        key = name if with_proofs else name + "\0"
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        prov = self.db.provenance
        out = []
        for t, tag in self.db.tuples(name):
            proofs = self._proofs(tag) if with_proofs else ()
            out.append(DerivedTuple(name, t, prov.recover(tag), proofs))
        self._cache[key] = out
        return out

    def probabilities(self, name: str) -> dict[tuple, float]:
        """{tuple: probability} of a relation, without building proofs."""
        prov = self.db.provenance
        return {t: prov.recover(tag) for t, tag in self.db.tuples(name)}

    def _proofs(self, tag) -> tuple[Derivation, ...]:
        prov = self.db.provenance
        if not prov.tracks_proofs:
            return ()
        names = self.db.program.rule_names
        explicit = self.db.program.rule_explicit or [False] * len(names)
        fact = self.db.fact
        probs = prov.fact_probs
        proofs = []
        for clause in prov.proofs(tag):
            p, pos, neg, _g, rules = clause
            facts = []
            for fid in sorted(pos | neg):
                rel, tup = fact(fid)
                facts.append(FactRef(rel, tup, probs[fid], fid in neg, fid))
            chain = []
            named = []
            for rid in reversed(flatten_rules(rules)):
                n = names[rid]
                if n not in chain:
                    chain.append(n)
                    if explicit[rid]:
                        named.append(n)
            proofs.append(Derivation(p, tuple(named or chain), tuple(facts), tuple(chain)))
        return tuple(proofs)

    def text(self, relations: Sequence[str] | None = None) -> str:
        """Scallop's `scli` output: one `rel: {p::(a, b), ...}` line per relation, sorted by name."""
        names = sorted(relations if relations is not None else self.outputs)
        lines = []
        unit = not self.db.provenance.probabilistic
        prov = self.db.provenance
        for name in names:
            items = []
            for t, tag in self.db.tuples(name):
                if unit:
                    items.append(format_tuple(t))
                else:
                    items.append(f"{format_prob(prov.recover(tag))}::{format_tuple(t)}")
            lines.append(f"{name}: {{{', '.join(items)}}}\n")
        return "".join(lines)

    def to_json(self, relations: Sequence[str] | None = None) -> dict:
        """As JSON: {"relations": {"name": [{"tuple": [..], "prob": p, "proofs": [...]}, ...]}}."""
        names = relations if relations is not None else self.outputs
        return {"provenance": self.provenance,
                "relations": {n: [d.to_json() for d in self.relation(n)] for n in names}}

    def explain(self, name: str, values: tuple) -> str:
        for d in self.relation(name):
            if d.tuple == tuple(values):
                return d.render()
        return f"{name}{format_tuple(tuple(values))} is not derived"
