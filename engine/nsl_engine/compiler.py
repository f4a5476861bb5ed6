"""Front end: syntax tree -> checked, lowered, stratified program.

Lowering follows Scallop's front-to-back compilation:
- a rule body is put in disjunctive normal form; each conjunct becomes one back rule;
- an aggregation `v := op[args](bindings: body where g: group)` becomes a hidden body relation
  (`group vars ++ args ++ bindings`), an aggregate node producing a hidden result relation, and an
  atom over that result; implicit group-by variables are the body-bound variables that occur in the
  rule head (sorted by name, as Scallop's BTreeSet orders them);
- `exists(...)` / `not exists(...)` become an `exists` aggregation plus `b == true/false`;
- expressions in atom arguments become fresh variables plus a constraint or an assignment.
Relations are then typed (declared types win; the rest is inferred by unification; integer
literals default to i32) and stratified by strongly connected components of the dependency graph,
refusing any cycle through negation or aggregation.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import NamedTuple

from . import ast as A
from .errors import (
    ReasonerError,
    ScallopSyntaxError,
    ScallopTypeError,
    StratificationError,
    UnknownRelationError,
)

__all__ = [
    "RelInfo",
    "BAtom",
    "BNeg",
    "BFilter",
    "BAssign",
    "BRule",
    "AggSpec",
    "FactSpec",
    "Stratum",
    "CompiledProgram",
    "compile_items",
    "INT_TYPES",
    "FLOAT_TYPES",
    "STR_TYPES",
    "normalize_type",
]

INT_TYPES = frozenset({"i8", "i16", "i32", "i64", "i128", "isize", "u8", "u16", "u32", "u64", "u128", "usize"})
FLOAT_TYPES = frozenset({"f32", "f64"})
STR_TYPES = frozenset({"String", "&str", "Rc<String>"})
KNOWN_TYPES = INT_TYPES | FLOAT_TYPES | STR_TYPES | {"bool", "char"}
_FAMILY_OF = {**{t: "int" for t in INT_TYPES}, **{t: "float" for t in FLOAT_TYPES},
              **{t: "str" for t in STR_TYPES}, "bool": "bool", "char": "char"}
_DEFAULT_OF_FAMILY = {"int": "i32", "float": "f32", "str": "String", "bool": "bool", "char": "char", "num": "i32"}
AGGREGATORS = ("count", "sum", "min", "max", "exists")


def normalize_type(name: str) -> str:
    return "String" if name in STR_TYPES else name


# ------------------------------------------------------------------ back IR


@dataclass(slots=True)
class RelInfo:
    name: str
    arity: int
    types: list[str]
    hidden: bool = False
    loc: A.Loc | None = None


@dataclass(slots=True)
class BAtom:
    rel: str
    terms: list[tuple]  # ("v", name) | ("c", value)
    loc: A.Loc


@dataclass(slots=True)
class BNeg:
    rel: str
    terms: list[tuple]
    loc: A.Loc


@dataclass(slots=True)
class BFilter:
    expr: A.Expr
    loc: A.Loc


@dataclass(slots=True)
class BAssign:
    var: str
    expr: A.Expr
    loc: A.Loc


@dataclass(slots=True)
class BRule:
    head: str
    head_args: list[A.Expr]
    body: list
    rule_id: int
    loc: A.Loc
    var_types: dict[str, str] = field(default_factory=dict)


@dataclass(slots=True)
class AggSpec:
    """An aggregation node: reads `body_rel` (and `group_rel`), writes `result_rel`.

    body_rel tuples are `group vars ++ arg vars ++ binding vars`; result_rel tuples are
    `group vars [++ other group-by vars] ++ outputs`.
    """

    op: str
    result_rel: str
    body_rel: str
    num_group: int
    num_args: int
    num_bindings: int
    num_outputs: int
    group_rel: str | None
    num_joined: int
    loc: A.Loc


class FactSpec(NamedTuple):
    """An input fact: relation, values, probability (None = certain), exclusive-set id, source location."""

    rel: str
    values: tuple
    prob: float | bool | None
    group: object
    loc: A.Loc | None


@dataclass(slots=True)
class Stratum:
    relations: list[str]
    rules: list[BRule]
    aggs: list[AggSpec]
    recursive: bool


@dataclass
class CompiledProgram:
    relations: dict[str, RelInfo]
    facts: list[FactSpec]
    rules: list[BRule]
    aggs: list[AggSpec]
    strata: list[Stratum]
    outputs: list[str]
    rule_names: list[str]
    rule_locs: list[A.Loc | None]
    rule_explicit: list[bool] = field(default_factory=list)  # named by @name / `// rule:` (not defaulted)
    cache: dict = field(default_factory=dict, repr=False, compare=False)  # runtime plans, see runtime.executable


# ------------------------------------------------------------------ types


class _TV:
    """A type variable of the unifier (union-find node)."""

    __slots__ = ("parent", "concrete", "family", "loc", "what")

    def __init__(self, concrete: str | None = None, family: str | None = None, loc=None, what: str = "") -> None:
        self.parent: _TV | None = None
        self.concrete = concrete
        self.family = family
        self.loc = loc
        self.what = what

    def find(self) -> _TV:
        r = self
        while r.parent is not None:
            r = r.parent
        node = self
        while node.parent is not None and node.parent is not r:
            nxt = node.parent
            node.parent = r
            node = nxt
        return r

    def describe(self) -> str:
        r = self.find()
        if r.concrete:
            return r.concrete
        return {"int": "an integer", "float": "a float", "str": "a string", "bool": "a boolean",
                "char": "a char", "num": "a number"}.get(r.family or "", "an unknown type")


def _family_meet(f1: str | None, f2: str | None) -> str | None | bool:
    """Combine two literal families; False when incompatible."""
    if f1 is None:
        return f2
    if f2 is None or f1 == f2:
        return f1
    pair = {f1, f2}
    if pair == {"int", "float"}:
        return "float"
    if pair == {"num", "int"}:
        return "int"
    if pair == {"num", "float"}:
        return "float"
    return False


def _concrete_accepts(concrete: str, family: str) -> bool:
    fam = _FAMILY_OF[concrete]
    if family == fam:
        return True
    if family == "int" and fam == "float":
        return True  # integer literals may be floats
    if family == "num" and fam in ("int", "float"):
        return True
    return False


def _unify(a: _TV, b: _TV, loc) -> None:
    ra, rb = a.find(), b.find()
    if ra is rb:
        return

    def desc(r: _TV, what: str) -> str:
        return f"{what} is {r.describe()}" if what else r.describe()

    if ra.concrete and rb.concrete and ra.concrete != rb.concrete:
        raise ScallopTypeError(f"type mismatch: {desc(ra, a.what)} but {desc(rb, b.what)}", *(loc or (None, None)))
    concrete = ra.concrete or rb.concrete
    fam = _family_meet(ra.family, rb.family)
    if fam is False or (concrete and fam and not _concrete_accepts(concrete, fam)):  # type: ignore[arg-type]
        raise ScallopTypeError(f"type mismatch: {desc(ra, a.what)} but {desc(rb, b.what)}", *(loc or (None, None)))
    rb.parent = ra
    ra.concrete = concrete
    ra.family = fam if not concrete else _FAMILY_OF[concrete]
    if not ra.what:
        ra.what = rb.what


def _final_type(tv: _TV) -> str:
    r = tv.find()
    if r.concrete:
        return r.concrete
    return _DEFAULT_OF_FAMILY.get(r.family or "", "i32")


# ------------------------------------------------------------------ compiler


class _Compiler:
    def __init__(self) -> None:
        self.aliases: dict[str, str] = {}
        self.declared: dict[str, tuple[list[str], A.Loc]] = {}
        self.arity: dict[str, tuple[int, A.Loc]] = {}
        self.hidden: set[str] = set()
        self.facts: list[FactSpec] = []
        self.rules: list[BRule] = []
        self.aggs: list[AggSpec] = []
        self.outputs: list[str] = []
        self.output_locs: dict[str, A.Loc] = {}
        self.rule_names: list[str] = []
        self.rule_explicit: list[bool] = []
        self.rule_heads: list[str] = []
        self.rule_locs: list[A.Loc | None] = []
        self.group_counter = 0
        self.fresh_counter = 0
        self.rule_defined: set[str] = set()
        self.fact_defined: set[str] = set()
        self.col_tv: dict[str, list[_TV]] = {}
        self.rule_var_tvs: list[dict[str, _TV]] = []
        self.const_checks: list[tuple[_TV, object, str, A.Loc]] = []

    # ---- helpers
    def fresh(self, base: str = "t") -> str:
        self.fresh_counter += 1
        return f"{base}#{self.fresh_counter}"

    def resolve_type(self, name: str, loc: A.Loc) -> str:
        seen = set()
        while name in self.aliases and name not in seen:
            seen.add(name)
            name = self.aliases[name]
        if name not in KNOWN_TYPES:
            raise ScallopTypeError(f"unknown type `{name}`", *loc)
        return normalize_type(name)

    def use_relation(self, name: str, arity: int, loc: A.Loc) -> None:
        known = self.arity.get(name)
        if known is None:
            self.arity[name] = (arity, loc)
            return
        if known[0] != arity:
            where = f" (line {known[1][0]})" if known[1] else ""
            raise ScallopTypeError(
                f"arity mismatch: `{name}` is used with {arity} argument{'s' if arity != 1 else ''} here but has"
                f" {known[0]} elsewhere{where}", *loc)

    # ---- items
    def add_items(self, items: Iterable[A.Item]) -> None:
        items = list(items)
        for it in items:
            if isinstance(it, A.AliasDecl):
                self.aliases[it.name] = it.type_name
        for it in items:
            if isinstance(it, A.TypeDecl):
                for rt in it.rel_types:
                    types = [self.resolve_type(a.type_name, a.loc) for a in rt.args]
                    if rt.name in self.declared and self.declared[rt.name][0] != types:
                        raise ScallopTypeError(f"relation `{rt.name}` is declared twice with different types", *rt.loc)
                    self.declared[rt.name] = (types, rt.loc)
                    self.use_relation(rt.name, len(types), rt.loc)
        for it in items:
            if isinstance(it, A.SetDecl):
                group = None
                if it.disjunction:
                    group = self.group_counter
                    self.group_counter += 1
                for tup in it.tuples:
                    values = tuple(self.const_value(v) for v in tup.values)
                    self.use_relation(it.name, len(values), tup.loc)
                    self.facts.append(FactSpec(it.name, values, tup.tag, group, tup.loc))
                self.fact_defined.add(it.name)
            elif isinstance(it, A.FactDecl):
                values = tuple(self.const_value(v) for v in it.atom.args)
                self.use_relation(it.atom.pred, len(values), it.atom.loc)
                self.facts.append(FactSpec(it.atom.pred, values, it.tag, None, it.atom.loc))
                self.fact_defined.add(it.atom.pred)
            elif isinstance(it, A.RuleDecl):
                self.add_rule_decl(it)
            elif isinstance(it, A.QueryDecl):
                if it.atom is not None:
                    raise ScallopSyntaxError("`query` takes a relation name; atom queries are not supported", *it.loc)
                if it.name not in self.outputs:
                    self.outputs.append(it.name)
                    self.output_locs[it.name] = it.loc

    def const_value(self, e: A.Expr):
        """Fold a constant expression in a fact; returns (value, family)."""
        if isinstance(e, A.Const):
            return (e.value, e.family, e.loc)
        if isinstance(e, A.UnOp) and e.op == "-":
            v = self.const_value(e.a)
            if v[1] in ("int", "float"):
                return (-v[0], v[1], e.loc)
        if isinstance(e, A.BinOp) and e.op in ("+", "-", "*"):
            a, b = self.const_value(e.a), self.const_value(e.b)
            if a[1] in ("int", "float") and b[1] in ("int", "float"):
                fam = "float" if "float" in (a[1], b[1]) else "int"
                val = {"+": a[0] + b[0], "-": a[0] - b[0], "*": a[0] * b[0]}[e.op]
                return (val, fam, e.loc)
        loc = getattr(e, "loc", (None, None))
        raise ScallopSyntaxError("fact arguments must be constants", *loc)

    # ---- rules
    def add_rule_decl(self, rd: A.RuleDecl) -> None:
        head = rd.head
        rule_id = len(self.rule_names)
        self.rule_names.append(rd.name or "")
        self.rule_explicit.append(rd.name is not None)
        self.rule_heads.append(head.pred)
        self.rule_locs.append(rd.loc)
        self.use_relation(head.pred, len(head.args), head.loc)
        self.rule_defined.add(head.pred)
        extra: list = []
        if rd.tag is not None:
            tag_rel = f"{head.pred}#tag#{rule_id}"
            self.hidden.add(tag_rel)
            self.use_relation(tag_rel, 0, rd.loc)
            self.facts.append(FactSpec(tag_rel, (), rd.tag, None, rd.loc))
            self.fact_defined.add(tag_rel)
            extra.append(BAtom(tag_rel, [], rd.loc))
        head_vars = _expr_vars_list(head.args)
        self.lower_rule(head.pred, head.args, rd.body, head_vars, rule_id, extra, rd.loc)

    def lower_rule(self, head_rel: str, head_args: list[A.Expr], body: A.Formula, head_vars: set[str],
                   rule_id: int, extra: list, loc: A.Loc) -> None:
        for conj in _dnf(body):
            lits = list(extra)
            for f in conj:
                lits.extend(self.lower_literal(f, head_rel, head_vars, rule_id))
            lits = _assignments(lits)
            self.rules.append(BRule(head_rel, list(head_args), lits, rule_id, loc))

    def atom_terms(self, atom: A.Atom, negated: bool) -> tuple[list[tuple], list]:
        terms: list[tuple] = []
        extra: list = []
        for arg in atom.args:
            if isinstance(arg, A.Var):
                terms.append(("v", arg.name))
            elif isinstance(arg, A.Wildcard):
                if negated:
                    raise ScallopSyntaxError("wildcard `_` is not allowed in a negated atom", *arg.loc)
                terms.append(("v", self.fresh("_")))
            elif isinstance(arg, A.Const):
                terms.append(("c", (arg.value, arg.family, arg.loc)))
            else:
                v = self.fresh("e")
                terms.append(("v", v))
                loc = getattr(arg, "loc", atom.loc)
                if negated:
                    extra.append(BAssign(v, arg, loc))
                else:
                    extra.append(BFilter(A.BinOp("==", A.Var(v, loc), arg, loc), loc))
        return terms, extra

    def lower_literal(self, f, head_rel: str, head_vars: set[str], rule_id: int) -> list:
        if isinstance(f, A.Atom):
            self.use_relation(f.pred, len(f.args), f.loc)
            terms, extra = self.atom_terms(f, False)
            return [BAtom(f.pred, terms, f.loc)] + extra
        if isinstance(f, A.NegAtom):
            self.use_relation(f.atom.pred, len(f.atom.args), f.atom.loc)
            terms, extra = self.atom_terms(f.atom, True)
            return extra + [BNeg(f.atom.pred, terms, f.loc)]
        if isinstance(f, A.Constraint):
            return [BFilter(f.expr, f.loc)]
        if isinstance(f, A.ExistsForall):
            if f.op == "forall":
                raise ScallopSyntaxError("`forall` is not supported; write `not exists(...)` of the counterexample",
                                         *f.loc)
            b = self.fresh("b")
            red = A.Reduce([b], "exists", [], f.bindings, f.body, f.group_by, f.loc)
            goal = A.Const(not f.negated, "bool", f.loc)
            return self.lower_reduce(red, head_rel, head_vars | {b}, rule_id) + [
                BFilter(A.BinOp("==", A.Var(b, f.loc), goal, f.loc), f.loc)]
        if isinstance(f, A.Reduce):
            return self.lower_reduce(f, head_rel, head_vars, rule_id)
        if isinstance(f, A.Implies):
            raise ScallopSyntaxError("`implies` is only meaningful inside `forall`, which is not supported", *f.loc)
        raise ScallopSyntaxError(f"unsupported formula {type(f).__name__}", *getattr(f, "loc", (None, None)))

    def lower_reduce(self, r: A.Reduce, head_rel: str, head_vars: set[str], rule_id: int) -> list:
        op = r.op
        if op not in AGGREGATORS:
            raise ScallopSyntaxError(f"unknown aggregator `{op}`; supported: {', '.join(AGGREGATORS)}", *r.loc)
        if not r.bindings and op != "exists":
            raise ScallopSyntaxError(f"`{op}` needs binding variables, e.g. `n := {op}(x: body(x))`", *r.loc)
        if r.args and op not in ("min", "max", "sum"):
            raise ScallopSyntaxError(f"`{op}` takes no `[...]` arguments", *r.loc)
        bindings = [b.name for b in r.bindings]
        args = list(r.args)
        body_bound = _bound_vars(r.body)
        for v in bindings + args:
            if v not in body_bound:
                raise ScallopSyntaxError(f"variable `{v}` of the aggregation is not bound by its body", *r.loc)
        group_vars: list[str]
        other_vars: list[str] = []
        group_rel = None
        n = len(self.aggs)
        base = f"{head_rel}#agg#{n}"
        if r.group_by is not None:
            gb_bindings, gb_formula = r.group_by
            gb_bound = _bound_vars(gb_formula)
            joined = sorted(gb_bound & body_bound)
            other_vars = sorted(gb_bound - set(joined))
            group_vars = joined
            group_rel = f"{base}#groupby"
            self.hidden.add(group_rel)
            gvars = joined + other_vars
            self.use_relation(group_rel, len(gvars), r.loc)
            self.rule_defined.add(group_rel)
            self.lower_rule(group_rel, [A.Var(v, r.loc) for v in gvars], gb_formula, set(gvars), -1, [], r.loc)
        else:
            group_vars = sorted(v for v in body_bound if v in head_vars and v not in bindings and v not in args)
        body_rel = f"{base}#body"
        self.hidden.add(body_rel)
        body_vars = group_vars + args + bindings
        self.use_relation(body_rel, len(body_vars), r.loc)
        self.rule_defined.add(body_rel)
        self.lower_rule(body_rel, [A.Var(v, r.loc) for v in body_vars], r.body, set(body_vars), -1, [], r.loc)
        if op in ("count", "exists", "sum"):
            num_outputs = 1
        else:
            num_outputs = len(bindings) + len(args)
        left = list(r.left)
        if op in ("min", "max") and args and len(left) == len(bindings):
            num_outputs = len(bindings)  # `m := max[a](x: ...)` keeps only the value
        if len(left) != num_outputs:
            raise ScallopSyntaxError(
                f"`{op}` produces {num_outputs} value{'s' if num_outputs != 1 else ''} but {len(left)}"
                f" variable{'s are' if len(left) != 1 else ' is'} assigned", *r.loc)
        result_rel = base
        self.hidden.add(result_rel)
        left_names = [v if v is not None else self.fresh("_") for v in left]
        out_terms = [("v", v) for v in group_vars + other_vars + left_names]
        self.use_relation(result_rel, len(out_terms), r.loc)
        self.rule_defined.add(result_rel)
        self.aggs.append(AggSpec(op, result_rel, body_rel, len(group_vars), len(args), len(bindings), num_outputs,
                                 group_rel, len(group_vars), r.loc))
        return [BAtom(result_rel, out_terms, r.loc)]

    def name_rules(self) -> None:
        """Unnamed rules are called after their head relation, `head#i` when it has several."""
        unnamed: dict[str, list[int]] = {}
        for i, (name, head) in enumerate(zip(self.rule_names, self.rule_heads, strict=True)):
            if not name:
                unnamed.setdefault(head, []).append(i)
        for head, ids in unnamed.items():
            total = sum(1 for h in self.rule_heads if h == head)
            for j, i in enumerate(ids):
                self.rule_names[i] = head if total == 1 else f"{head}#{j + 1}"

    # ---- checks
    def check_relations(self) -> None:
        known = set(self.declared) | self.rule_defined | self.fact_defined
        for rule in self.rules:
            for lit in rule.body:
                if isinstance(lit, (BAtom, BNeg)) and lit.rel not in known:
                    raise UnknownRelationError(
                        f"`{lit.rel}` has no type declaration, facts or rules", *lit.loc)
        for name in self.outputs:
            if name not in known:
                raise UnknownRelationError(f"query of `{name}`, which has no type declaration, facts or rules",
                                           *self.output_locs[name])

    def infer_types(self) -> dict[str, list[str]]:
        for rel, (arity, _) in self.arity.items():
            declared = self.declared.get(rel)
            cols = []
            for i in range(arity):
                concrete = declared[0][i] if declared else None
                cols.append(_TV(concrete, _FAMILY_OF.get(concrete) if concrete else None, None,
                                f"argument {i + 1} of `{rel}`"))
            self.col_tv[rel] = cols
        for fact in self.facts:
            for i, (value, family, loc) in enumerate(fact.values):
                tv = _TV(None, family, loc, f"constant {_show(value, family)}")
                _unify(self.col_tv[fact.rel][i], tv, loc)
        for rule in self.rules:
            self.infer_rule(rule)
        for agg in self.aggs:
            self.infer_agg(agg)
        return {rel: [_final_type(tv) for tv in cols] for rel, cols in self.col_tv.items()}

    def infer_agg(self, agg: AggSpec) -> None:
        body = self.col_tv[agg.body_rel]
        res = self.col_tv[agg.result_rel]
        ng = agg.num_group
        n_other = len(res) - agg.num_outputs - ng
        for i in range(ng):
            _unify(res[i], body[i], agg.loc)
        if agg.group_rel is not None:
            grp = self.col_tv[agg.group_rel]
            for i in range(ng):
                _unify(grp[i], body[i], agg.loc)
            for j in range(n_other):
                _unify(res[ng + j], grp[ng + j], agg.loc)
        out = res[ng + n_other:]
        vals = body[ng:]
        if agg.op == "count":
            _unify(out[0], _TV("usize", "int", agg.loc, "the result of `count`"), agg.loc)
        elif agg.op == "exists":
            _unify(out[0], _TV("bool", "bool", agg.loc, "the result of `exists`"), agg.loc)
        elif agg.op == "sum":
            if agg.num_bindings != 1:
                raise ScallopTypeError("`sum` takes exactly one binding variable", *agg.loc)
            v = vals[agg.num_args]
            _unify(v, _TV(None, "num", agg.loc, "the summed value"), agg.loc)
            _unify(out[0], v, agg.loc)
        else:
            src = vals if len(out) == len(vals) else vals[agg.num_args:]
            for o, s in zip(out, src, strict=False):
                _unify(o, s, agg.loc)

    def infer_rule(self, rule: BRule) -> None:
        vtv: dict[str, _TV] = {}

        def var(name: str, loc) -> _TV:
            tv = vtv.get(name)
            if tv is None:
                tv = vtv[name] = _TV(None, None, loc, f"variable `{name.split('#')[0]}`")
            return tv

        def term_tv(t: tuple) -> _TV:
            if t[0] == "v":
                return var(t[1], None)
            value, family, loc = t[1]
            return _TV(None, family, loc, f"constant {_show(value, family)}")

        def expr_tv(e: A.Expr) -> _TV:
            if isinstance(e, A.Var):
                return var(e.name, e.loc)
            if isinstance(e, A.Const):
                return _TV(None, e.family, e.loc, f"constant {_show(e.value, e.family)}")
            if isinstance(e, A.Wildcard):
                raise ScallopSyntaxError("wildcard `_` cannot be used as a value", *e.loc)
            if isinstance(e, A.BinOp):
                a, b = expr_tv(e.a), expr_tv(e.b)
                if e.op in ("+", "-", "*", "/", "%"):
                    _unify(a, b, e.loc)
                    fam = a.find().family
                    if e.op == "+" and fam == "str":
                        return a
                    _unify(a, _TV(None, "num", e.loc, f"operand of `{e.op}`"), e.loc)
                    return a
                if e.op in ("==", "!=", "<", "<=", ">", ">="):
                    _unify(a, b, e.loc)
                    return _TV("bool", "bool", e.loc, f"result of `{e.op}`")
                booltv = _TV("bool", "bool", e.loc, f"operand of `{e.op}`")
                _unify(a, booltv, e.loc)
                _unify(b, booltv, e.loc)
                return booltv
            if isinstance(e, A.UnOp):
                a = expr_tv(e.a)
                if e.op == "!":
                    _unify(a, _TV("bool", "bool", e.loc, "operand of `!`"), e.loc)
                else:
                    _unify(a, _TV(None, "num", e.loc, f"operand of `{e.op}`"), e.loc)
                return a
            if isinstance(e, A.Cast):
                expr_tv(e.a)
                t = self.resolve_type(e.type_name, e.loc)
                return _TV(t, _FAMILY_OF[t], e.loc, f"`as {t}`")
            if isinstance(e, A.IfThenElse):
                _unify(expr_tv(e.cond), _TV("bool", "bool", e.loc, "condition"), e.loc)
                a, b = expr_tv(e.then), expr_tv(e.other)
                _unify(a, b, e.loc)
                return a
            if isinstance(e, A.Call):
                raise ScallopSyntaxError(f"foreign function `${e.name}` is not supported", *e.loc)
            raise ScallopSyntaxError("unsupported expression", *getattr(e, "loc", (None, None)))

        for lit in rule.body:
            if isinstance(lit, (BAtom, BNeg)):
                cols = self.col_tv[lit.rel]
                for i, t in enumerate(lit.terms):
                    loc = t[1][2] if t[0] == "c" else lit.loc
                    _unify(cols[i], term_tv(t), loc)
            elif isinstance(lit, BFilter):
                tv = expr_tv(lit.expr)
                _unify(tv, _TV("bool", "bool", lit.loc, "constraint"), lit.loc)
            elif isinstance(lit, BAssign):
                _unify(var(lit.var, lit.loc), expr_tv(lit.expr), lit.loc)
        head_cols = self.col_tv[rule.head]
        for i, e in enumerate(rule.head_args):
            _unify(head_cols[i], expr_tv(e), getattr(e, "loc", rule.loc))
        self.rule_var_tvs.append(vtv)

    def check_boundness(self, rule: BRule) -> None:
        bound: set[str] = set()
        for lit in rule.body:
            if isinstance(lit, BAtom):
                bound.update(t[1] for t in lit.terms if t[0] == "v")
        changed = True
        assigns = [lit for lit in rule.body if isinstance(lit, BAssign)]
        while changed:
            changed = False
            for a in assigns:
                if a.var not in bound and _expr_vars(a.expr) <= bound:
                    bound.add(a.var)
                    changed = True
        for lit in rule.body:
            if isinstance(lit, BNeg):
                for t in lit.terms:
                    if t[0] == "v" and t[1] not in bound:
                        raise ScallopSyntaxError(
                            f"variable `{t[1]}` in a negated atom is not bound by a positive atom", *lit.loc)
            elif isinstance(lit, BFilter):
                for v in _expr_vars(lit.expr):
                    if v not in bound:
                        raise ScallopSyntaxError(f"variable `{v.split('#')[0]}` in a constraint is not bound",
                                                 *lit.loc)
            elif isinstance(lit, BAssign):
                for v in _expr_vars(lit.expr):
                    if v not in bound:
                        raise ScallopSyntaxError(f"variable `{v.split('#')[0]}` is not bound", *lit.loc)
        for e in rule.head_args:
            for v in _expr_vars([e]) if not isinstance(e, list) else set():
                if v not in bound:
                    raise ScallopSyntaxError(f"variable `{v}` in the head of `{rule.head}` is not bound by the body",
                                             *getattr(e, "loc", rule.loc))
            if isinstance(e, A.Wildcard):
                raise ScallopSyntaxError("wildcard `_` cannot appear in a rule head", *e.loc)

    # ---- stratification
    def stratify(self, relations: dict[str, RelInfo]) -> list[Stratum]:
        names = list(relations)
        index = {n: i for i, n in enumerate(names)}
        edges: list[list[tuple[int, str]]] = [[] for _ in names]  # head -> (dep, kind)
        for rule in self.rules:
            h = index[rule.head]
            for lit in rule.body:
                if isinstance(lit, BAtom):
                    edges[h].append((index[lit.rel], "positive"))
                elif isinstance(lit, BNeg):
                    edges[h].append((index[lit.rel], "negation"))
        for agg in self.aggs:
            h = index[agg.result_rel]
            edges[h].append((index[agg.body_rel], "aggregation"))
            if agg.group_rel:
                edges[h].append((index[agg.group_rel], "aggregation"))
        comps = _tarjan(len(names), [[d for d, _ in es] for es in edges])  # dependencies first
        for comp in comps:
            members = set(comp)
            for v in comp:
                for d, kind in edges[v]:
                    if kind != "positive" and d in members:
                        cycle = _find_cycle(v, d, members, edges)
                        shown = [self.display_name(names[i]) for i in cycle]
                        raise StratificationError(
                            f"cannot stratify: the cycle {' -> '.join(shown)} goes through {kind}"
                            f" (`{self.display_name(names[v])}` depends on `{self.display_name(names[d])}` by"
                            f" {kind})")
        strata = []
        rules_by_head: dict[str, list[BRule]] = {}
        for rule in self.rules:
            rules_by_head.setdefault(rule.head, []).append(rule)
        aggs_by_result = {a.result_rel: a for a in self.aggs}
        for comp in comps:
            rels = sorted(names[v] for v in comp)
            recursive = len(comp) > 1 or any(d == comp[0] for d, _ in edges[comp[0]])
            rules = [r for n in rels for r in rules_by_head.get(n, [])]
            aggs = [aggs_by_result[n] for n in rels if n in aggs_by_result]
            strata.append(Stratum(rels, rules, aggs, recursive))
        return strata

    def display_name(self, rel: str) -> str:
        if "#" in rel:
            return rel.split("#")[0] + " (aggregation)"
        return rel


def _show(value, family) -> str:
    if family == "str":
        return f'"{value}"'
    if family == "bool":
        return "true" if value else "false"
    return str(value)


def _expr_vars_list(exprs: list[A.Expr]) -> set[str]:
    return _expr_vars(exprs)


def _expr_vars(e) -> set[str]:
    out: set[str] = set()
    stack = list(e) if isinstance(e, list) else [e]
    while stack:
        x = stack.pop()
        if isinstance(x, A.Var):
            out.add(x.name)
        elif isinstance(x, A.BinOp):
            stack += [x.a, x.b]
        elif isinstance(x, A.UnOp):
            stack.append(x.a)
        elif isinstance(x, A.Cast):
            stack.append(x.a)
        elif isinstance(x, A.IfThenElse):
            stack += [x.cond, x.then, x.other]
        elif isinstance(x, A.Call):
            stack += x.args
    return out


def _bound_vars(f: A.Formula) -> set[str]:
    """Variables a formula binds: those of its positive atoms, aggregation outputs and `v == expr` assignments."""
    out: set[str] = set()
    if isinstance(f, A.Atom):
        for a in f.args:
            if isinstance(a, A.Var):
                out.add(a.name)
    elif isinstance(f, (A.Conj, A.Disj)):
        for g in f.args:
            out |= _bound_vars(g)
        if isinstance(f, A.Conj):
            for g in f.args:
                if isinstance(g, A.Constraint) and isinstance(g.expr, A.BinOp) and g.expr.op == "==":
                    for side in (g.expr.a, g.expr.b):
                        if isinstance(side, A.Var):
                            out.add(side.name)
    elif isinstance(f, A.Reduce):
        out |= {v for v in f.left if v}
        out |= _bound_vars(f.body) - {b.name for b in f.bindings} - set(f.args)
    elif isinstance(f, A.Constraint):
        if isinstance(f.expr, A.BinOp) and f.expr.op == "==":
            for side in (f.expr.a, f.expr.b):
                if isinstance(side, A.Var):
                    out.add(side.name)
    return out


def _dnf(f: A.Formula) -> list[list]:
    if isinstance(f, A.Conj):
        result: list[list] = [[]]
        for g in f.args:
            parts = _dnf(g)
            result = [r + p for r in result for p in parts]
        return result
    if isinstance(f, A.Disj):
        out: list[list] = []
        for g in f.args:
            out.extend(_dnf(g))
        return out
    return [[f]]


def _assignments(lits: list) -> list:
    """Turn `v == expr` constraints whose `v` no positive atom binds into assignments."""
    bound: set[str] = set()
    for lit in lits:
        if isinstance(lit, BAtom):
            bound.update(t[1] for t in lit.terms if t[0] == "v")
    out = []
    pending = []
    for lit in lits:
        if isinstance(lit, BFilter) and isinstance(lit.expr, A.BinOp) and lit.expr.op == "==":
            pending.append(lit)
        else:
            out.append(lit)
    changed = True
    while changed and pending:
        changed = False
        rest = []
        for lit in pending:
            a, b = lit.expr.a, lit.expr.b
            if isinstance(a, A.Var) and a.name not in bound and _expr_vars(b) <= bound:
                out.append(BAssign(a.name, b, lit.loc))
                bound.add(a.name)
                changed = True
            elif isinstance(b, A.Var) and b.name not in bound and _expr_vars(a) <= bound:
                out.append(BAssign(b.name, a, lit.loc))
                bound.add(b.name)
                changed = True
            else:
                rest.append(lit)
        pending = rest
    return out + pending


def _tarjan(n: int, adj: list[list[int]]) -> list[list[int]]:
    """Strongly connected components, each emitted after every component it depends on."""
    index = [0] * n
    low = [0] * n
    on = [False] * n
    seen = [False] * n
    stack: list[int] = []
    comps: list[list[int]] = []
    counter = 1
    for root in range(n):
        if seen[root]:
            continue
        work = [(root, 0)]
        while work:
            v, pi = work.pop()
            if pi == 0:
                seen[v] = True
                index[v] = low[v] = counter
                counter += 1
                stack.append(v)
                on[v] = True
            recurse = False
            children = adj[v]
            while pi < len(children):
                w = children[pi]
                pi += 1
                if not seen[w]:
                    work.append((v, pi))
                    work.append((w, 0))
                    recurse = True
                    break
                if on[w]:
                    low[v] = min(low[v], index[w])
            if recurse:
                continue
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on[w] = False
                    comp.append(w)
                    if w == v:
                        break
                comps.append(sorted(comp))
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[v])
    return comps


def _find_cycle(src: int, dst: int, members: set[int], edges) -> list[int]:
    """A cycle src -> dst -> ... -> src inside one component, for the error message."""
    if src == dst:
        return [src, src]
    prev = {dst: None}
    queue = [dst]
    while queue:
        v = queue.pop(0)
        if v == src:
            break
        for d, _ in edges[v]:
            if d in members and d not in prev:
                prev[d] = v
                queue.append(d)
    path = [src]
    v = src
    while v is not None and v != dst:
        v = prev.get(v)
        if v is None:
            break
        path.append(v)
    path.reverse()
    return [src] + path


def compile_items(items: Iterable[A.Item], extra_types: dict[str, list[str]] | None = None,
                  extra_facts: list[FactSpec] | None = None, group_offset: int = 0) -> CompiledProgram:
    """Check and lower a program; raises a ReasonerError subclass with a location on any problem."""
    c = _Compiler()
    c.group_counter = group_offset
    if extra_types:
        for rel, types in extra_types.items():
            c.declared[rel] = ([normalize_type(t) for t in types], None)  # type: ignore[assignment]
            c.use_relation(rel, len(types), None)  # type: ignore[arg-type]
    c.add_items(items)
    for fact in extra_facts or []:
        c.use_relation(fact.rel, len(fact.values), fact.loc or (None, None))  # type: ignore[arg-type]
        c.facts.append(fact)
        c.fact_defined.add(fact.rel)
    c.name_rules()
    c.check_relations()
    for rule in c.rules:
        c.check_boundness(rule)
    types = c.infer_types()
    relations = {
        rel: RelInfo(rel, arity, types[rel], rel in c.hidden, loc) for rel, (arity, loc) in c.arity.items()
    }
    for rule, vtv in zip(c.rules, c.rule_var_tvs, strict=True):
        rule.var_types = {v: _final_type(tv) for v, tv in vtv.items()}
    facts = []
    for f in c.facts:
        facts.append(FactSpec(f.rel, tuple(_convert(v, fam, t, loc) for (v, fam, loc), t in
                                           zip(f.values, relations[f.rel].types, strict=True)), f.prob, f.group, f.loc))
    for rule in c.rules:
        for lit in rule.body:
            if isinstance(lit, (BAtom, BNeg)):
                cols = relations[lit.rel].types
                lit.terms = [t if t[0] == "v" else ("c", _convert(t[1][0], t[1][1], cols[i], t[1][2]))
                             for i, t in enumerate(lit.terms)]
    strata = c.stratify(relations)
    outputs = c.outputs or sorted(r for r in relations if r not in c.hidden)
    return CompiledProgram(relations, facts, c.rules, c.aggs, strata, outputs, c.rule_names, c.rule_locs,
                           c.rule_explicit)


def _convert(value, family: str, type_name: str, loc):
    """A literal as a runtime value of its column's type."""
    fam = _FAMILY_OF.get(type_name)
    if fam == "float":
        return float(value)
    if fam == "int":
        if family != "int":
            raise ScallopTypeError(f"expected {type_name}, found {_show(value, family)}", *(loc or (None, None)))
        if type_name.startswith("u") and value < 0:
            raise ScallopTypeError(f"{value} is negative but the column is {type_name}", *(loc or (None, None)))
        return int(value)
    return value


__all__ += ["ReasonerError"]
