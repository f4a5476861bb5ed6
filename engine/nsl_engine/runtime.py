"""Bottom-up, semi-naive evaluation of a compiled program under one provenance.

Each stratum (a strongly connected component of the dependency graph) is evaluated in order.
A recursive stratum iterates to a fixpoint with Scallop's relation life cycle: new derivations land
in `to_add`; at the end of an iteration the recent tuples move to `stable`, and each new tuple
either merges into its stable copy (when the provenance says the merged tag is `saturated`) or
re-enters `recent` with the merged tag, so it is propagated again; after the first iteration only
the rule variants that read at least one `recent` atom run (the semi-naive delta rule). A
non-recursive stratum reaches the same result in one pass: every rule runs once over complete
inputs and the derivations are merged with the facts by `add`.

Each rule is planned as a left-deep join (atoms sharing bound variables first, constraints,
assignments and negations as soon as their variables are bound) and compiled to a Python function
of nested loops over hash indexes on the bound arguments, specialised per provenance family so
that `unit`, `minmaxprob` and `addmultprob` tags are plain values combined inline.
"""

from __future__ import annotations

import gc
import math
import time
from dataclasses import dataclass, field

from . import ast as A
from .compiler import (
    FLOAT_TYPES,
    INT_TYPES,
    AggSpec,
    BAssign,
    BAtom,
    BFilter,
    BNeg,
    BRule,
    CompiledProgram,
    Stratum,
    _expr_vars,
)
from .errors import BudgetExceededError, EvaluationError, IterationLimitError
from .provenance import Certain, Provenance, _topk

__all__ = ["Budget", "Database", "evaluate", "DEFAULT_ITER_LIMIT"]

DEFAULT_ITER_LIMIT = 5000


@dataclass
class Budget:
    """What one run may spend: `max_tuples` derived and stored tuples in all, `time_s` seconds.

    Checked after each rule application and each fixpoint iteration, so one rule's join runs to its
    end before a run stops; None = no bound. `check` raises BudgetExceededError naming the bound.
    """

    max_tuples: int | None = None
    time_s: float | None = None
    _deadline: float | None = None

    def start(self) -> None:
        self._deadline = None if self.time_s is None else time.monotonic() + self.time_s

    def check(self, tuples: int, where: str) -> None:
        if self.max_tuples is not None and tuples > self.max_tuples:
            raise BudgetExceededError(f"more than {self.max_tuples} tuples ({tuples}) while evaluating {where}")
        if self._deadline is not None and time.monotonic() > self._deadline:
            raise BudgetExceededError(f"over the time budget of {self.time_s:g} s while evaluating {where}")


def _stored(rels: dict, *more) -> int:
    return sum(len(r.data) for r in rels.values()) + sum(len(m) for m in more)


class _Drop(Exception):
    """An expression failed (e.g. division by zero): the binding yields nothing, as in Scallop."""


def _idiv(a, b):
    if b == 0:
        raise _Drop
    if isinstance(a, float) or isinstance(b, float):
        return a / b
    q = abs(a) // abs(b)
    return q if (a >= 0) == (b >= 0) else -q


def _imod(a, b):
    if b == 0:
        raise _Drop
    if isinstance(a, float) or isinstance(b, float):
        return math.fmod(a, b)
    r = abs(a) % abs(b)
    return r if a >= 0 else -r


def _cast(x, t: str):
    if t in INT_TYPES:
        return int(x)
    if t in FLOAT_TYPES:
        return float(x)
    if t == "bool":
        return bool(x)
    if t == "String":
        if isinstance(x, bool):
            return "true" if x else "false"
        return str(x)
    return x


_ENV = {"_idiv": _idiv, "_imod": _imod, "_cast": _cast, "_Drop": _Drop, "_Certain": Certain}


def _expr_src(e: A.Expr, slots: dict[str, int]) -> str:
    if isinstance(e, A.Var):
        return f"v{slots[e.name]}"
    if isinstance(e, A.Const):
        return repr(e.value)
    if isinstance(e, A.BinOp):
        a, b = _expr_src(e.a, slots), _expr_src(e.b, slots)
        if e.op == "/":
            return f"_idiv({a}, {b})"
        if e.op == "%":
            return f"_imod({a}, {b})"
        if e.op == "&&":
            return f"({a} and {b})"
        if e.op == "||":
            return f"({a} or {b})"
        if e.op == "^":
            return f"({a} != {b})"
        return f"({a} {e.op} {b})"
    if isinstance(e, A.UnOp):
        a = _expr_src(e.a, slots)
        return f"(not {a})" if e.op == "!" else f"(-{a})"
    if isinstance(e, A.Cast):
        return f"_cast({_expr_src(e.a, slots)}, {e.type_name!r})"
    if isinstance(e, A.IfThenElse):
        return f"({_expr_src(e.then, slots)} if {_expr_src(e.cond, slots)} else {_expr_src(e.other, slots)})"
    raise EvaluationError(f"unsupported expression {type(e).__name__}")


def _risky(src: str) -> bool:
    return "_idiv(" in src or "_imod(" in src or "_cast(" in src


# ------------------------------------------------------------------ relations


class _Final:
    """A relation computed by an earlier stratum: immutable, with lazily built indexes."""

    __slots__ = ("data", "indexes")

    def __init__(self, data: dict) -> None:
        self.data = data
        self.indexes: dict[tuple, dict] = {}

    def index(self, positions: tuple[int, ...]) -> dict:
        idx = self.indexes.get(positions)
        if idx is None:
            idx = {}
            if len(positions) == 1:
                p = positions[0]
                for item in self.data.items():
                    k = item[0][p]
                    lst = idx.get(k)
                    if lst is None:
                        idx[k] = [item]
                    else:
                        lst.append(item)
            else:
                for item in self.data.items():
                    t = item[0]
                    k = tuple([t[p] for p in positions])
                    lst = idx.get(k)
                    if lst is None:
                        idx[k] = [item]
                    else:
                        lst.append(item)
            self.indexes[positions] = idx
        return idx


def _key_of(t: tuple, positions: tuple):
    return t[positions[0]] if len(positions) == 1 else tuple([t[p] for p in positions])


class _Live:
    """A relation of the recursive stratum being evaluated: stable / recent / to_add, as in Scallop."""

    __slots__ = ("stable", "recent", "to_add")

    def __init__(self) -> None:
        self.stable: dict = {}
        self.recent: dict = {}
        self.to_add: list = []

    def changed(self, prov: Provenance) -> bool:
        if self.recent:
            self.stable.update(self.recent)
            self.recent = {}
        if self.to_add:
            merged: dict = {}
            add = prov.add
            for t, tag in self.to_add:
                old = merged.get(t)
                merged[t] = tag if old is None else add(old, tag)
            self.to_add = []
            stable = self.stable
            recent = self.recent
            saturated = prov.saturated
            for t, tag in merged.items():
                old = stable.get(t)
                if old is None:
                    recent[t] = tag
                else:
                    new = add(old, tag)
                    if saturated(old, new):
                        stable[t] = new
                    else:
                        del stable[t]
                        recent[t] = new
        return bool(self.recent)

    def view_items(self, view: int) -> list:
        if view == _RECENT:
            return list(self.recent.items())
        if view == _STABLE:
            return list(self.stable.items())
        return list(self.stable.items()) + list(self.recent.items())

    def view_index(self, view: int, positions: tuple) -> dict:
        idx: dict = {}
        for item in self.view_items(view):
            k = _key_of(item[0], positions)
            lst = idx.get(k)
            if lst is None:
                idx[k] = [item]
            else:
                lst.append(item)
        return idx


_FULL, _STABLE, _RECENT = 0, 1, 2

# ------------------------------------------------------------------ rule plans


@dataclass(slots=True)
class _AtomStep:
    kind: str  # scan | product | join
    rel: str
    positions: tuple  # join key positions in the atom
    key_src: str  # key expression over bound variables
    eq_checks: tuple  # ((pos_a, pos_b), ...) for variables repeated within the atom
    loads: tuple  # ((slot, pos), ...) new variables
    key_terms: tuple = ()  # the key as ((is_slot, slot or constant), ...), for the C executor


@dataclass(slots=True)
class _OtherStep:
    kind: str  # filter | assign | neg
    src: str  # expression source; for neg: the tuple expression
    slot: int = -1
    rel: str = ""
    # for the C executor: neg: the tuple as ((is_slot, slot or constant), ...); filter: a comparison of
    # two variables / constants as (op, term, term) with op Python's Py_LT..Py_GE code (else ())
    key_terms: tuple = ()


_CMP_OPS = {"<": 0, "<=": 1, "==": 2, "!=": 3, ">": 4, ">=": 5}  # CPython's Py_LT ... Py_GE


def _cmp_terms(e: A.Expr, slots: dict[str, int]) -> tuple:
    """(op, term, term) when e compares two variables / constants, else ()."""
    if not (isinstance(e, A.BinOp) and e.op in _CMP_OPS):
        return ()
    terms = []
    for side in (e.a, e.b):
        if isinstance(side, A.Var):
            terms.append((True, slots[side.name]))
        elif isinstance(side, A.Const):
            terms.append((False, side.value))
        else:
            return ()
    return (_CMP_OPS[e.op], terms[0], terms[1])


@dataclass
class _Plan:
    rule: BRule
    steps: list
    head_src: str
    atoms: list[_AtomStep] = field(default_factory=list)
    negs: list[str] = field(default_factory=list)
    fns: dict = field(default_factory=dict)  # provenance family -> compiled function
    # the plan as plain data for the C executor of topkproofs (None: it has filters / assignments /
    # head expressions, which only the generated Python evaluates)
    c_spec: tuple | None = None

    def function(self, family: str, attach_rule: bool = False):
        """The compiled rule; `attach_rule` makes it tag each derivation with the rule id (topkproofs)."""
        key = (family, attach_rule)
        fn = self.fns.get(key)
        if fn is None:
            fn = self.fns[key] = _codegen(self, family, attach_rule)
        return fn


def _plan_rule(rule: BRule) -> _Plan:
    slots: dict[str, int] = {}
    steps: list = []
    atoms = [lit for lit in rule.body if isinstance(lit, BAtom)]
    pending = [lit for lit in rule.body if not isinstance(lit, BAtom)]
    remaining = list(atoms)
    plan = _Plan(rule, steps, "")

    def apply_ready() -> None:
        progress = True
        while progress:
            progress = False
            for lit in list(pending):
                if isinstance(lit, BAssign):
                    if lit.var in slots:
                        eq = A.BinOp("==", A.Var(lit.var, lit.loc), lit.expr, lit.loc)
                        steps.append(_OtherStep("filter", _expr_src(eq, slots), key_terms=_cmp_terms(eq, slots)))
                    elif _expr_vars(lit.expr) <= slots.keys():
                        src = _expr_src(lit.expr, slots)
                        slots[lit.var] = len(slots)
                        steps.append(_OtherStep("assign", src, slots[lit.var]))
                    else:
                        continue
                elif isinstance(lit, BFilter):
                    if not _expr_vars(lit.expr) <= slots.keys():
                        continue
                    steps.append(_OtherStep("filter", _expr_src(lit.expr, slots),
                                            key_terms=_cmp_terms(lit.expr, slots)))
                elif isinstance(lit, BNeg):
                    if not all(t[1] in slots for t in lit.terms if t[0] == "v"):
                        continue
                    parts = [f"v{slots[t[1]]}" if t[0] == "v" else repr(t[1]) for t in lit.terms]
                    terms = tuple((True, slots[t[1]]) if t[0] == "v" else (False, t[1]) for t in lit.terms)
                    steps.append(_OtherStep("neg", "(" + "".join(p + ", " for p in parts) + ")", rel=lit.rel,
                                            key_terms=terms))
                    plan.negs.append(lit.rel)
                pending.remove(lit)
                progress = True

    apply_ready()
    while remaining:
        # the first atom sharing a bound variable (avoids cross products), else body order
        choice = None
        if slots:
            for a in remaining:
                if any(t[0] == "v" and t[1] in slots for t in a.terms):
                    choice = a
                    break
        if choice is None:
            choice = remaining[0]
        remaining.remove(choice)
        key_pos, key_parts, eq_checks, loads, key_terms = [], [], [], [], []
        first_new: dict[str, int] = {}
        for p, t in enumerate(choice.terms):
            if t[0] == "c":
                key_pos.append(p)
                key_parts.append(repr(t[1]))
                key_terms.append((False, t[1]))
            elif t[1] in slots:
                key_pos.append(p)
                key_parts.append(f"v{slots[t[1]]}")
                key_terms.append((True, slots[t[1]]))
            elif t[1] in first_new:
                eq_checks.append((first_new[t[1]], p))
            else:
                first_new[t[1]] = p
                slots[t[1]] = len(slots)
                loads.append((slots[t[1]], p))
        if key_pos:
            key_src = key_parts[0] if len(key_parts) == 1 else "(" + "".join(k + ", " for k in key_parts) + ")"
            step = _AtomStep("join", choice.rel, tuple(key_pos), key_src, tuple(eq_checks), tuple(loads),
                             tuple(key_terms))
        else:
            first = not plan.atoms and not any(isinstance(s, _OtherStep) and s.kind == "assign" for s in steps)
            step = _AtomStep("scan" if first else "product", choice.rel, (), "", tuple(eq_checks), tuple(loads))
        steps.append(step)
        plan.atoms.append(step)
        apply_ready()
    if pending:
        raise EvaluationError(f"internal: a literal of rule `{rule.head}` can never be evaluated")
    plan.head_src = "(" + "".join(_expr_src(e, slots) + ", " for e in rule.head_args) + ")"
    plan.c_spec = _c_spec(plan, rule, slots)
    return plan


def _c_spec(plan: _Plan, rule: BRule, slots: dict[str, int]) -> tuple | None:
    """(n_slots, steps, head) for `_topk.run_rule`: steps are (0, is_join, key, eq_checks, loads) for
    atoms, (1, key) for negations and (2, op, term, term) for comparisons, keys and head as
    ((is_slot, slot or constant), ...)."""
    steps = []
    for step in plan.steps:
        if isinstance(step, _AtomStep):
            steps.append((0, step.kind == "join", step.key_terms, step.eq_checks, step.loads))
        elif step.kind == "neg":
            steps.append((1, step.key_terms))
        elif step.kind == "filter" and step.key_terms:
            steps.append((2, *step.key_terms))
        else:
            return None
    head = []
    for e in rule.head_args:
        if isinstance(e, A.Var):
            head.append((True, slots[e.name]))
        elif isinstance(e, A.Const):
            head.append((False, e.value))
        else:
            return None
    return (len(slots), tuple(steps), tuple(head))


def _codegen(plan: _Plan, family: str, attach_rule: bool = False):
    """Python source of one rule, for provenance family unit | minmax | addmult | topk.

    attach_rule=False (non-recursive strata): derivations go into the bucket dict `B` (third
    argument), head tuple -> merged tag (minmax: max, addmult: unclamped sum, unit: True; topk: one
    `(tag, rid)` pair or a list of them, merged later by `add_many_rules`). attach_rule=True
    (recursive strata): `(head, tag)` pairs are appended through `emit`, with the rule attached.
    """
    L: list[str] = ["def _rule(S, N, B, mult, minus, one, with_rule, rid):"]
    depth = 0
    ind = "    "
    acc: str | None = None  # current tag variable; None = `one`
    atom_i = neg_i = 0
    counter = 0

    def line(s: str) -> None:
        L.append(ind * (depth + 1) + s)

    def skip() -> str:
        return "continue" if depth else "return"

    def guarded(stmt: str, risky: bool) -> None:
        if risky:
            line("try:")
            L.append(ind * (depth + 2) + stmt)
            line("except (_Drop, ZeroDivisionError, OverflowError, ValueError, TypeError):")
            L.append(ind * (depth + 2) + skip())
        else:
            line(stmt)

    def combine(a: str | None, b: str) -> str:
        nonlocal counter
        if a is None:
            return b
        counter += 1
        name = f"a{counter}"
        if family == "unit":
            return "True"
        if family == "minmax":
            line(f"{name} = {a} if {a} <= {b} else {b}")
        elif family == "addmult":
            line(f"{name} = {a} * {b}")
        else:
            line(f"{name} = {b} if {a}.__class__ is _Certain else ({a} if {b}.__class__ is _Certain else mult({a}, {b}))")
        return name

    for step in plan.steps:
        if isinstance(step, _AtomStep):
            ai = atom_i
            atom_i += 1
            if step.kind == "join":
                line(f"for t{ai}, g{ai} in S[{ai}].get({step.key_src}, ()):")
            else:
                line(f"for t{ai}, g{ai} in S[{ai}]:")
            depth += 1
            for pa, pb in step.eq_checks:
                line(f"if t{ai}[{pa}] != t{ai}[{pb}]: continue")
            for slot, p in step.loads:
                line(f"v{slot} = t{ai}[{p}]")
            acc = combine(acc, f"g{ai}") if family != "unit" else "True"
        elif step.kind == "filter":
            if _risky(step.src):
                line("try:")
                L.append(ind * (depth + 2) + f"ok = {step.src}")
                line("except (_Drop, ZeroDivisionError, OverflowError, ValueError, TypeError):")
                L.append(ind * (depth + 2) + skip())
                line(f"if not ok: {skip()}")
            else:
                line(f"if not {step.src}: {skip()}")
        elif step.kind == "assign":
            guarded(f"v{step.slot} = {step.src}", _risky(step.src))
        else:  # neg
            ni = neg_i
            neg_i += 1
            line(f"n{ni} = N[{ni}].get({step.src})")
            if family == "unit":
                line(f"if n{ni} is not None: {skip()}")
            else:
                counter += 1
                name = f"a{counter}"
                base = acc if acc is not None else "one"
                line(f"if n{ni} is None:")
                L.append(ind * (depth + 2) + f"{name} = {base}")
                line("else:")
                if family == "minmax":
                    L.append(ind * (depth + 2) + f"{name} = 1.0 - n{ni}")
                    L.append(ind * (depth + 2) + f"{name} = {base} if {base} <= {name} else {name}")
                elif family == "addmult":
                    L.append(ind * (depth + 2) + f"{name} = {base} * (1.0 - n{ni})")
                else:
                    L.append(ind * (depth + 2) + f"{name} = minus({base}, n{ni})")
                acc = name
    head = plan.head_src
    guarded(f"h = {head}", _risky(head))
    tag = acc if acc is not None else ("True" if family == "unit" else "one")
    if attach_rule:
        if family == "topk":
            line(f"if not {tag}: {skip()}")
            line(f"B((h, with_rule({tag}, rid) if rid >= 0 else {tag}))")
        elif family in ("minmax", "addmult"):
            line(f"if {tag} <= 0.0: {skip()}")
            line(f"B((h, {tag}))")
        else:
            line("B((h, True))")
    elif family == "topk":
        line(f"if not {tag}: {skip()}")
        line("o = B.get(h)")
        line("if o is None:")
        L.append(ind * (depth + 2) + f"B[h] = ({tag}, rid)")
        line("elif o.__class__ is list:")
        L.append(ind * (depth + 2) + f"o.append(({tag}, rid))")
        line("else:")
        L.append(ind * (depth + 2) + f"B[h] = [o, ({tag}, rid)]")
    elif family == "minmax":
        line(f"if {tag} <= 0.0: {skip()}")
        line("o = B.get(h)")
        line(f"if o is None or {tag} > o:")
        L.append(ind * (depth + 2) + f"B[h] = {tag}")
    elif family == "addmult":
        line(f"if {tag} <= 0.0: {skip()}")
        line("o = B.get(h)")
        line(f"B[h] = {tag} if o is None else o + {tag}")
    else:
        line("B[h] = True")
    src = "\n".join(L) + "\n"
    env = dict(_ENV)
    exec(compile(src, f"<rule {plan.rule.head}#{plan.rule.rule_id}>", "exec"), env)  # noqa: S102 - our own source
    return env["_rule"]


_FAMILY = {"unit": "unit", "minmaxprob": "minmax", "addmultprob": "addmult", "topkproofs": "topk"}


# ------------------------------------------------------------------ aggregation


def _aggregate(agg: AggSpec, rels: dict, prov: Provenance) -> list:
    body: _Final = rels[agg.body_rel]
    items = sorted(body.data.items(), key=lambda kv: kv[0])
    ng = agg.num_group

    def run(batch: list) -> list:
        op = agg.op
        if op == "count":
            return [((n,), t) for n, t in prov.agg_count(batch)]
        if op == "exists":
            return [((b,), t) for b, t in prov.agg_exists(batch)]
        if op == "sum":
            return [((s,), t) for s, t in prov.agg_sum(batch, agg.num_args)]
        res = prov.agg_min_max(batch, agg.num_args, op == "min")
        if agg.num_outputs == agg.num_bindings and agg.num_args:
            return [(tup[agg.num_args:], t) for tup, t in res]
        return res

    out = []
    if agg.group_rel is None:
        if ng == 0:
            return run(items)
        i = 0
        n = len(items)
        while i < n:
            key = items[i][0][:ng]
            j = i
            batch = []
            while j < n and items[j][0][:ng] == key:
                batch.append((items[j][0][ng:], items[j][1]))
                j += 1
            for tup, tag in run(batch):
                out.append((key + tup, tag))
            i = j
        return out
    groups: _Final = rels[agg.group_rel]
    by_key: dict = {}
    for t, tag in items:
        by_key.setdefault(t[:ng], []).append((t[ng:], tag))
    g_items = sorted(groups.data.items(), key=lambda kv: kv[0])
    i, n = 0, len(g_items)
    mult = prov.mult
    while i < n:
        key = g_items[i][0][:ng]
        j = i
        members = []
        while j < n and g_items[j][0][:ng] == key:
            members.append((g_items[j][0][ng:], g_items[j][1]))
            j += 1
        results = run(by_key.get(key, []))
        for other, gtag in members:
            for tup, tag in results:
                out.append((key + other + tup, mult(gtag, tag)))
        i = j
    return out


# ------------------------------------------------------------------ executable program


class _Executable:
    """Per-program cache: rule plans by stratum and the strata each set of outputs needs."""

    def __init__(self, program: CompiledProgram) -> None:
        self.program = program
        self.plans: list[list[_Plan]] = [[_plan_rule(r) for r in s.rules] for s in program.strata]
        self.facts_by_rel: dict[str, list] = {}
        for f in program.facts:
            self.facts_by_rel.setdefault(f.rel, []).append(f)
        self._needed: dict[frozenset, set[str]] = {}
        deps: dict[str, set[str]] = {}
        for rule in program.rules:
            s = deps.setdefault(rule.head, set())
            for lit in rule.body:
                if isinstance(lit, (BAtom, BNeg)):
                    s.add(lit.rel)
        for agg in program.aggs:
            s = deps.setdefault(agg.result_rel, set())
            s.add(agg.body_rel)
            if agg.group_rel:
                s.add(agg.group_rel)
        self.deps = deps

    def needed(self, roots: frozenset) -> set[str]:
        hit = self._needed.get(roots)
        if hit is None:
            seen: set[str] = set()
            stack = list(roots)
            while stack:
                r = stack.pop()
                if r in seen:
                    continue
                seen.add(r)
                stack.extend(self.deps.get(r, ()))
            hit = self._needed[roots] = seen
        return hit


def executable(program: CompiledProgram) -> _Executable:
    ex = program.cache.get("executable")
    if ex is None:
        ex = program.cache["executable"] = _Executable(program)
    return ex


# ------------------------------------------------------------------ database


@dataclass
class Database:
    """The result of a run: every relation's tuples and tags, plus what is needed to explain them."""

    program: CompiledProgram
    provenance: Provenance
    relations: dict[str, dict]  # name -> {tuple: tag}
    fact_rel: list[str]  # topkproofs fact id -> relation
    fact_values: list[tuple]  # topkproofs fact id -> tuple

    def tuples(self, name: str) -> list[tuple[tuple, object]]:
        """(tuple, tag) pairs of a relation, sorted by tuple."""
        data = self.relations.get(name, {})
        return sorted(data.items(), key=lambda kv: kv[0])

    def fact(self, fid: int) -> tuple[str, tuple]:
        return self.fact_rel[fid], self.fact_values[fid]


def evaluate(program: CompiledProgram, prov: Provenance, *, iter_limit: int = DEFAULT_ITER_LIMIT,
             needed: set[str] | None = None, facts: list | dict | None = None,
             track_rules: set[int] | None = None, budget: Budget | None = None) -> Database:
    """Run the strata in order. `needed` limits evaluation to what those relations depend on.

    facts: extra input facts (`FactSpec`-like: rel, values, prob, group) whose values already have
    their runtime types; `group` is any hashable naming a mutually exclusive set, None = independent.
    A dict {relation: [facts]} is taken as already grouped. track_rules: the rule ids whose names
    proofs record (None = all); leaving out rules nobody reads saves work under topkproofs.
    budget: bounds on tuples and time (BudgetExceededError when spent).
    """
    ex = executable(program)
    if budget is not None:
        budget.start()
    # Evaluation allocates millions of small acyclic tuples; the cyclic GC would rescan them again and
    # again (half the time at 1000 regions), so it is paused for the run.
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        return _evaluate(ex, program, prov, iter_limit, needed, facts, track_rules, budget)
    finally:
        if gc_was_enabled:
            gc.enable()


def _evaluate(ex: _Executable, program: CompiledProgram, prov: Provenance, iter_limit: int,
              needed: set[str] | None, facts: list | dict | None, track_rules: set[int] | None,
              budget: Budget | None = None) -> Database:
    extra: dict[str, list] = {}
    if isinstance(facts, dict):
        extra = facts
    elif facts:
        for f in facts:
            lst = extra.get(f[0])
            if lst is None:
                extra[f[0]] = [f]
            else:
                lst.append(f)
    family = _FAMILY[prov.name]
    track = prov.tracks_proofs
    fact_rel: list[str] = []
    fact_values: list[tuple] = []
    group_ids: dict = {}
    rels: dict[str, _Final] = {}
    live_needed = ex.needed(frozenset(needed)) if needed is not None else None
    add = prov.add
    for si, stratum in enumerate(program.strata):
        if live_needed is not None and not any(r in live_needed for r in stratum.relations):
            continue
        plans = ex.plans[si]
        if not stratum.recursive:
            _run_flat(stratum, plans, ex, extra, prov, family, rels, group_ids, track, fact_rel, fact_values, add,
                      track_rules, budget)
        else:
            _run_recursive(stratum, plans, ex, extra, prov, family, rels, group_ids, track, fact_rel, fact_values,
                           iter_limit, track_rules, budget)
    return Database(program, prov, {n: r.data for n, r in rels.items()}, fact_rel, fact_values)


def _sources(plan: _Plan, rels: dict, scan_dicts: bool = False) -> tuple[list, list]:
    """The atoms' sources (join: an index; scan: the items, or with scan_dicts the relation's dict, which
    the C executor iterates itself) and the negated relations' dicts."""
    S = []
    for step in plan.atoms:
        rel = rels[step.rel]
        if step.kind == "join":
            S.append(rel.index(step.positions))
        else:
            S.append(rel.data if scan_dicts else rel.data.items())
    N = [rels[n].data for n in plan.negs]
    return S, N


def _rid(plan: _Plan, track_rules: set[int] | None) -> int:
    rid = plan.rule.rule_id
    return rid if track_rules is None or rid in track_rules else -1


def _input_data(name: str, ex: _Executable, extra: dict, prov: Provenance, group_ids: dict, track: bool,
                fact_rel: list, fact_values: list, add) -> dict:
    """A relation's input facts (the program's, then the run's) as {tuple: tag}, repeats merged by `add`."""
    data: dict = {}
    for src in (ex.facts_by_rel.get(name), extra.get(name)):
        if src:
            pairs = prov.ingest_relation(src, name, group_ids, track, fact_rel, fact_values)
            if pairs.__class__ is dict:  # no tuple repeats: dict(pairs) already
                if not data:
                    data = pairs
                    continue
                pairs = pairs.items()
            elif not data:
                data = dict(pairs)
                if len(data) == len(pairs):
                    continue
                data = {}  # duplicate facts: merge their tags in order
            for t, tag in pairs:
                old = data.get(t)
                data[t] = tag if old is None else add(old, tag)
    return data


def _run_flat(stratum: Stratum, plans: list[_Plan], ex: _Executable, extra: dict, prov: Provenance, family: str,
              rels: dict, group_ids: dict, track: bool, fact_rel: list, fact_values: list, add,
              track_rules: set[int] | None, budget: Budget | None = None) -> None:
    """A non-recursive stratum: one pass, then facts `add` derivations (Scallop's result, exactly)."""
    if not plans and not stratum.aggs and len(stratum.relations) == 1:
        # input facts only (most strata of a rule set over a scene graph)
        name = stratum.relations[0]
        rels[name] = _Final(_input_data(name, ex, extra, prov, group_ids, track, fact_rel, fact_values, add))
        return
    mult, minus, one, with_rule = prov.mult, prov.minus, prov.one(), prov.with_rule
    buckets: dict[str, dict] = {name: {} for name in stratum.relations}
    c_rule = _topk.run_rule if family == "topk" and getattr(prov, "accelerated", False) else None
    for plan in plans:
        c_plan = c_rule is not None and plan.c_spec is not None
        S, N = _sources(plan, rels, c_plan)
        if c_plan:
            # the same loop as the generated function, in the C accelerator
            c_rule(prov.k, prov.fact_probs, prov.fact_group, plan.c_spec, S, N, buckets[plan.rule.head], one,
                   _rid(plan, track_rules))
        else:
            plan.function(family)(S, N, buckets[plan.rule.head], mult, minus, one, with_rule, _rid(plan, track_rules))
        if budget is not None:
            budget.check(_stored(rels, *buckets.values()), f"a rule for `{plan.rule.head}`")
    if stratum.aggs:
        discard = prov.discard
        for agg in stratum.aggs:
            b = buckets[agg.result_rel]
            for h, tag in _aggregate(agg, rels, prov):
                if discard(tag):
                    continue
                if family == "unit":
                    b[h] = True
                elif family == "minmax":
                    if h not in b or tag > b[h]:
                        b[h] = tag
                elif family == "addmult":
                    b[h] = tag if h not in b else b[h] + tag
                else:
                    o = b.get(h)
                    if o is None:
                        b[h] = (tag, -1)
                    elif o.__class__ is list:
                        o.append((tag, -1))
                    else:
                        b[h] = [o, (tag, -1)]
    for name in stratum.relations:
        data = _input_data(name, ex, extra, prov, group_ids, track, fact_rel, fact_values, add)
        derived = buckets[name]
        if derived:
            if family == "topk":
                prov.finalize(derived)
            elif family == "addmult":
                for t, v in derived.items():
                    if v > 1.0:
                        derived[t] = 1.0
            if not data:
                data = derived
            else:
                for t, tag in derived.items():
                    old = data.get(t)
                    data[t] = tag if old is None else add(old, tag)
        rels[name] = _Final(data)


def _run_recursive(stratum: Stratum, plans: list[_Plan], ex: _Executable, extra: dict, prov: Provenance,
                   family: str, rels: dict, group_ids: dict, track: bool, fact_rel: list, fact_values: list,
                   iter_limit: int, track_rules: set[int] | None, budget: Budget | None = None) -> None:
    live = {name: _Live() for name in stratum.relations}
    for name in stratum.relations:
        for src in (ex.facts_by_rel.get(name), extra.get(name)):
            if src:
                live[name].to_add.extend(prov.ingest(src, name, group_ids, track, fact_rel, fact_values))
    mult, minus, one, with_rule = prov.mult, prov.minus, prov.one(), prov.with_rule
    fns = [plan.function(family, attach_rule=True) for plan in plans]
    live_pos = [[i for i, a in enumerate(plan.atoms) if a.rel in live] for plan in plans]
    iteration = 0
    while True:
        changed = False
        for r in live.values():
            if r.changed(prov):
                changed = True
        if not changed and iteration > 0:
            break
        if iteration >= iter_limit:
            rec = ", ".join(f"`{n}`" for n in stratum.relations if "#" not in n) or "an aggregation"
            raise IterationLimitError(
                f"recursion over {rec} did not converge within {iter_limit} iterations"
                " (runaway recursion, e.g. a rule that keeps producing new numbers?)")
        for plan, fn, lpos in zip(plans, fns, live_pos, strict=True):
            target = live[plan.rule.head].to_add.append
            if iteration == 0:
                variants = [{}]
            else:
                if not lpos:
                    continue
                variants = [{p: (_STABLE if j < k else _RECENT if j == k else _FULL) for j, p in enumerate(lpos)}
                            for k in range(len(lpos))]
            for views in variants:
                S = []
                for i, step in enumerate(plan.atoms):
                    rel = live.get(step.rel)
                    if rel is None:
                        fin = rels[step.rel]
                        S.append(fin.index(step.positions) if step.kind == "join" else list(fin.data.items()))
                    else:
                        view = views.get(i, _FULL)
                        S.append(rel.view_index(view, step.positions) if step.kind == "join" else rel.view_items(view))
                N = [rels[n].data for n in plan.negs]
                fn(S, N, target, mult, minus, one, with_rule, _rid(plan, track_rules))
                if budget is not None:
                    budget.check(_stored(rels) + sum(len(r.stable) + len(r.to_add) for r in live.values()),
                                 f"a rule for `{plan.rule.head}` (iteration {iteration})")
        if iteration == 0:
            discard = prov.discard
            for agg in stratum.aggs:
                target = live[agg.result_rel].to_add
                target.extend((t, tag) for t, tag in _aggregate(agg, rels, prov) if not discard(tag))
        iteration += 1
    for name, r in live.items():
        rels[name] = _Final(r.stable)
