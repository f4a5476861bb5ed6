"""`nsl rules check`: parse, type-check and stratify a rule file, then lint it against the PSSG vocabulary.

    report = check_source(text, "candidate.scl")
    report.ok            # no errors
    print(report.format())   # candidate.scl:12:40: error[unknown-predicate]: ...

Errors (the file cannot be deployed):
- syntax / type / stratification errors of the engine (`nsl_engine.parser`, `compiler`);
- `unknown-predicate`: a predicate that is not a PSSG class, attribute or relation, not a certain
  bridge input (region, area_m2, landable_pct) and that no rule, fact or `type` declares;
- `undeclared-input`: a PSSG predicate used without its `type` declaration (the bridge could not feed it);
- `input-signature`: a PSSG predicate declared or used with the wrong arity or a non-integer column;
- `never-fires`: a rule whose every body alternative needs a relation that can never hold a tuple
  (nothing produces it, no fact feeds it, and the bridge does not provide it);
- `hazard-unreachable`: a hazard rule (`r_hazard*`) that `hazard` does not depend on, so it never
  changes a verdict;
- `missing-output`: no `hazard`, `safe` or `landable` relation of one region id (the bridge needs them).
Warnings:
- `inline-threshold`: a numeric literal in a comparison instead of a named fact such as `rel min_area_m2(13)`;
- `always-true-negation`: `not p(..)` of a relation that can never hold a tuple;
- `unnamed-hazard-proof`: a rule for `hazard` that reads facts directly, so its proofs name `hazard`;
- `dead-rule`: a named rule `r_*` that neither `hazard` nor `safe` depends on;
- `safe-ignores-hazard`: `safe` does not depend on `hazard`.
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field

from nsl_engine import ast as A
from nsl_engine.api import compile_program
from nsl_engine.compiler import INT_TYPES, BAtom, BNeg, CompiledProgram
from nsl_engine.errors import ReasonerError
from nsl_engine.parser import parse

from .vocabulary import INPUTS

__all__ = ["Diagnostic", "CheckReport", "check_source", "check_file", "OUTPUT_RELATIONS", "hazard_rule_names",
           "LINT_ERRORS"]

OUTPUT_RELATIONS = ("hazard", "safe", "landable")
HAZARD_PREFIX = "r_hazard"
_COMPARISONS = frozenset({"<", "<=", ">", ">=", "==", "!="})
# The error codes of the lint itself (the module docstring); every other error is the engine's
# (syntax, type, stratification: the file does not compile).
LINT_ERRORS = frozenset({"unreadable", "unknown-predicate", "undeclared-input", "input-signature", "never-fires",
                         "hazard-unreachable", "missing-output"})


@dataclass(frozen=True)
class Diagnostic:
    severity: str  # "error" | "warning"
    code: str
    message: str
    line: int | None = None
    col: int | None = None

    def format(self, source_name: str = "<source>") -> str:
        where = source_name
        if self.line is not None:
            where += f":{self.line}" + (f":{self.col}" if self.col is not None else "")
        return f"{where}: {self.severity}[{self.code}]: {self.message}"

    def to_json(self) -> dict:
        return {"severity": self.severity, "code": self.code, "message": self.message, "line": self.line,
                "col": self.col}


@dataclass
class CheckReport:
    """Result of checking one rule file. `program` is the compiled program when it compiled."""

    source_name: str
    diagnostics: list[Diagnostic] = field(default_factory=list)
    program: CompiledProgram | None = None
    rule_names: list[str] = field(default_factory=list)  # named rules (r_*), in file order

    @property
    def errors(self) -> list[Diagnostic]:
        return [d for d in self.diagnostics if d.severity == "error"]

    @property
    def warnings(self) -> list[Diagnostic]:
        return [d for d in self.diagnostics if d.severity == "warning"]

    @property
    def ok(self) -> bool:
        return not self.errors

    def format(self) -> str:
        lines = [d.format(self.source_name) for d in sorted(self.diagnostics, key=_order)]
        ne, nw = len(self.errors), len(self.warnings)
        summary = f"{self.source_name}: {ne} error{'s' if ne != 1 else ''}, {nw} warning{'s' if nw != 1 else ''}"
        if self.ok and self.program is not None:
            n = len({r.rule_id for r in self.program.rules if r.rule_id >= 0})
            summary += f"; {n} rules, named: {', '.join(self.rule_names) or '(none)'}"
        return "\n".join(lines + [summary])

    def to_json(self) -> dict:
        return {"file": self.source_name, "ok": self.ok, "errors": [d.to_json() for d in self.errors],
                "warnings": [d.to_json() for d in self.warnings], "rules": self.rule_names}


def _order(d: Diagnostic) -> tuple:
    return (d.line if d.line is not None else 0, d.col or 0, d.severity != "error", d.code)


def hazard_rule_names(program: CompiledProgram) -> list[str]:
    """Names of the rules that produce hazard proofs (`r_hazard*`), in file order, without repeats."""
    return list(dict.fromkeys(n for n in program.rule_names if n.startswith(HAZARD_PREFIX)))


def check_file(path, display_name: str | None = None) -> CheckReport:
    """Read and check a rule file; an unreadable file is one error."""
    from pathlib import Path

    p = Path(path)
    name = display_name or str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        return CheckReport(name, [Diagnostic("error", "unreadable", f"cannot read the file: {getattr(e, 'strerror', None) or e}")])
    return check_source(text, name)


def check_source(text: str, source_name: str = "<source>") -> CheckReport:
    """Every check of the module docstring on program text."""
    report = CheckReport(source_name)
    diags = report.diagnostics
    try:
        prog_ast = parse(text)
    except ReasonerError as e:
        diags.append(_engine_diag(e))
        return report
    usage = _Usage(prog_ast)
    diags += usage.vocabulary_diagnostics()
    if report.errors:
        return report  # the compiler would stop at the first of these with a less helpful message
    try:
        program = compile_program(prog_ast.items)
    except ReasonerError as e:
        diags.append(_engine_diag(e))
        return report
    report.program = program
    report.rule_names = list(dict.fromkeys(n for n in program.rule_names if n.startswith("r_")))
    diags += _output_diagnostics(program)
    diags += _firing_diagnostics(program)
    diags += _reachability_diagnostics(program)
    diags += usage.threshold_diagnostics()
    return report


def _engine_diag(e: ReasonerError) -> Diagnostic:
    code = e.kind.replace(" ", "-")
    return Diagnostic("error", code, e.message, e.line, e.col)


# ------------------------------------------------------------------ syntax-level walk


class _Usage:
    """Where every predicate is declared, defined and used, from the syntax tree."""

    def __init__(self, prog: A.Program) -> None:
        self.declared: dict[str, tuple[list[str], A.Loc]] = {}
        self.defined: dict[str, A.Loc] = {}  # rule heads and facts
        self.uses: list[tuple[str, int, A.Loc]] = []  # (pred, arity, loc) in bodies and queries
        self.constraints: list[A.Constraint] = []
        aliases = {it.name: it.type_name for it in prog.items if isinstance(it, A.AliasDecl)}
        for it in prog.items:
            if isinstance(it, A.TypeDecl):
                for rt in it.rel_types:
                    types = [_resolve(aliases, a.type_name) for a in rt.args]
                    self.declared.setdefault(rt.name, (types, rt.loc))
            elif isinstance(it, A.FactDecl):
                self.defined.setdefault(it.atom.pred, it.atom.loc)
                self._arity_use(it.atom)
            elif isinstance(it, A.SetDecl):
                self.defined.setdefault(it.name, it.loc)
            elif isinstance(it, A.RuleDecl):
                self.defined.setdefault(it.head.pred, it.head.loc)
                self._arity_use(it.head)
                self._walk(it.body)
            elif isinstance(it, A.QueryDecl):
                self.uses.append((it.name, -1, it.loc))

    def _arity_use(self, atom: A.Atom) -> None:
        self.uses.append((atom.pred, len(atom.args), atom.loc))

    def _walk(self, f) -> None:
        if isinstance(f, A.Atom):
            self.uses.append((f.pred, len(f.args), f.loc))
        elif isinstance(f, A.NegAtom):
            self._walk(f.atom)
        elif isinstance(f, (A.Conj, A.Disj)):
            for g in f.args:
                self._walk(g)
        elif isinstance(f, A.Implies):
            self._walk(f.left)
            self._walk(f.right)
        elif isinstance(f, A.Constraint):
            self.constraints.append(f)
        elif isinstance(f, (A.Reduce, A.ExistsForall)):
            self._walk(f.body)
            if f.group_by is not None:
                self._walk(f.group_by[1])

    def vocabulary_diagnostics(self) -> list[Diagnostic]:
        out: list[Diagnostic] = []
        known = set(self.declared) | set(self.defined)
        reported: set[str] = set()
        for pred, arity, loc in self.uses:
            inp = INPUTS.get(pred)
            if pred not in known:
                if pred in reported:
                    continue
                reported.add(pred)
                if inp is not None:
                    cols = "r: i32" if inp.arity == 1 else "a: i32, b: i32"
                    out.append(Diagnostic("error", "undeclared-input",
                                          f"`{pred}` is a PSSG {inp.kind} but has no `type` declaration, so the bridge"
                                          f" cannot feed it; add `type {pred}({cols})`", *loc))
                else:
                    out.append(Diagnostic("error", "unknown-predicate",
                                          f"unknown predicate `{pred}`: not a PSSG class, attribute or relation, and no"
                                          f" rule, fact or `type` declares it{_suggest(pred, known)}", *loc))
                continue
            if inp is not None and arity >= 0 and arity != inp.arity and pred not in self.defined:
                out.append(Diagnostic("error", "input-signature",
                                      f"`{pred}` is a PSSG {inp.kind} of {inp.arity} argument"
                                      f"{'s' if inp.arity != 1 else ''} (`{inp.form}`), used here with {arity}", *loc))
        for pred, (types, loc) in self.declared.items():
            inp = INPUTS.get(pred)
            if inp is None or pred in self.defined:
                continue
            if len(types) != inp.arity:
                out.append(Diagnostic("error", "input-signature",
                                      f"`{pred}` is declared with {len(types)} column{'s' if len(types) != 1 else ''}"
                                      f" but the bridge feeds `{inp.form}`", *loc))
            elif any(t not in INT_TYPES for t in types):
                out.append(Diagnostic("error", "input-signature",
                                      f"`{pred}` is declared as ({', '.join(types)}) but the bridge feeds integer region"
                                      f" ids and values: declare it with i32 columns", *loc))
        return out

    def threshold_diagnostics(self) -> list[Diagnostic]:
        out = []
        for c in self.constraints:
            for const in _threshold_literals(c.expr):
                out.append(Diagnostic(
                    "warning", "inline-threshold",
                    f"inline threshold `{const.value}` in a comparison: name it as a fact (e.g. `rel min_area_m2"
                    f"({const.value})`) and join it, so `nsl rules eval` can vary it and proofs show it", *const.loc))
        return out


def _resolve(aliases: dict[str, str], name: str) -> str:
    seen = set()
    while name in aliases and name not in seen:
        seen.add(name)
        name = aliases[name]
    return name


def _suggest(name: str, known: set[str]) -> str:
    pool = sorted(set(INPUTS) | known)
    close = difflib.get_close_matches(name, pool, n=3, cutoff=0.6)
    if not close:
        parts = [p for p in pool if name in p or (len(p) > 3 and p in name)]
        close = parts[:3]
    return f"; did you mean {' or '.join(f'`{c}`' for c in close)}?" if close else ""


def _threshold_literals(e) -> list[A.Const]:
    """Numeric literals (other than 0) on either side of a comparison inside `e`."""
    found: list[A.Const] = []

    def consts(x) -> list[A.Const]:
        if isinstance(x, A.Const):
            return [x] if x.family in ("int", "float") and x.value != 0 else []
        if isinstance(x, A.BinOp):
            return consts(x.a) + consts(x.b)
        if isinstance(x, (A.UnOp, A.Cast)):
            return consts(x.a)
        if isinstance(x, A.IfThenElse):
            return consts(x.cond) + consts(x.then) + consts(x.other)
        return []

    def walk(x) -> None:
        if isinstance(x, A.BinOp):
            if x.op in _COMPARISONS:
                found.extend(consts(x.a) + consts(x.b))
            else:
                walk(x.a)
                walk(x.b)
        elif isinstance(x, A.UnOp):
            walk(x.a)

    walk(e)
    return found


# ------------------------------------------------------------------ program-level checks


def _output_diagnostics(program: CompiledProgram) -> list[Diagnostic]:
    out = []
    for name in OUTPUT_RELATIONS:
        info = program.relations.get(name)
        if info is None:
            out.append(Diagnostic("error", "missing-output",
                                  f"no `{name}` relation: the bridge reads hazard(r), safe(r) and landable(r) for every"
                                  f" region"))
        elif info.arity != 1 or info.types[0] not in INT_TYPES:
            out.append(Diagnostic("error", "missing-output",
                                  f"`{name}` must have one integer column (a region id), it has ({', '.join(info.types)})",
                                  *(info.loc or (None, None))))
    return out


def _bridge_fed(program: CompiledProgram) -> set[str]:
    """Relations the bridge fills for this program (mirrors `bridge._ProgramInfo`)."""
    fed = set()
    for name, info in program.relations.items():
        inp = INPUTS.get(name)
        if inp is not None and info.arity == inp.arity:
            fed.add(name)
    return fed


def _nonempty(program: CompiledProgram) -> set[str]:
    """Relations that can hold a tuple for some graph: a least fixpoint over rules and aggregations."""
    ok = {f.rel for f in program.facts} | _bridge_fed(program)
    changed = True
    while changed:
        changed = False
        for r in program.rules:
            if r.head not in ok and all(lit.rel in ok for lit in r.body if isinstance(lit, BAtom)):
                ok.add(r.head)
                changed = True
        for a in program.aggs:
            if a.result_rel in ok:
                continue
            groups_ok = a.group_rel is None or a.group_rel in ok
            total = a.op in ("count", "exists", "sum") and a.num_group == 0 and groups_ok
            if (a.body_rel in ok and groups_ok) or total:
                ok.add(a.result_rel)
                changed = True
    return ok


def _display(rel: str) -> str:
    return rel.split("#")[0] + " (aggregation)" if "#" in rel else rel


def _firing_diagnostics(program: CompiledProgram) -> list[Diagnostic]:
    ok = _nonempty(program)
    out: list[Diagnostic] = []
    by_rule: dict[int, list] = {}
    for r in program.rules:
        if r.rule_id >= 0:
            by_rule.setdefault(r.rule_id, []).append(r)
    for rid, bodies in sorted(by_rule.items()):
        dead = [next((lit for lit in b.body if isinstance(lit, BAtom) and lit.rel not in ok), None) for b in bodies]
        name = program.rule_names[rid]
        if all(d is not None for d in dead):
            lit = dead[0]
            out.append(Diagnostic("error", "never-fires",
                                  f"rule `{name}` can never fire: `{_display(lit.rel)}` never holds a tuple (no fact"
                                  f" feeds it, no rule that can fire produces it, and the PSSG does not provide it)"
                                  f"{_suggest(lit.rel, set()) if lit.rel not in INPUTS else ''}",
                                  *lit.loc))
        for b in bodies:
            for lit in b.body:
                if isinstance(lit, BNeg) and lit.rel not in ok:
                    out.append(Diagnostic("warning", "always-true-negation",
                                          f"`not {lit.rel}(..)` in rule `{name}` is always true: `{lit.rel}` never"
                                          f" holds a tuple", *lit.loc))
    return _dedupe(out)


def _dedupe(diags: list[Diagnostic]) -> list[Diagnostic]:
    return list(dict.fromkeys(diags))


def _dependencies(program: CompiledProgram) -> dict[str, set[str]]:
    deps: dict[str, set[str]] = {}
    for r in program.rules:
        s = deps.setdefault(r.head, set())
        for lit in r.body:
            if isinstance(lit, (BAtom, BNeg)):
                s.add(lit.rel)
    for a in program.aggs:
        s = deps.setdefault(a.result_rel, set())
        s.add(a.body_rel)
        if a.group_rel:
            s.add(a.group_rel)
    return deps


def _closure(deps: dict[str, set[str]], root: str) -> set[str]:
    seen = {root}
    stack = [root]
    while stack:
        for d in deps.get(stack.pop(), ()):
            if d not in seen:
                seen.add(d)
                stack.append(d)
    return seen


def _reachability_diagnostics(program: CompiledProgram) -> list[Diagnostic]:
    rels = program.relations
    if "hazard" not in rels or "safe" not in rels:
        return []
    deps = _dependencies(program)
    from_hazard = _closure(deps, "hazard")
    from_safe = _closure(deps, "safe")
    out: list[Diagnostic] = []
    heads = {r.rule_id: r.head for r in program.rules if r.rule_id >= 0}
    for rid, name in enumerate(program.rule_names):
        head = heads.get(rid)
        if head is None:
            continue
        loc = program.rule_locs[rid] or (None, None)
        is_hazard_rule = name.startswith(HAZARD_PREFIX) or head.startswith(HAZARD_PREFIX)
        if is_hazard_rule and head != "hazard" and head not in from_hazard:
            out.append(Diagnostic("error", "hazard-unreachable",
                                  f"hazard rule `{name}` is not reachable from `hazard`: no verdict can depend on it;"
                                  f" use it in a `hazard` rule (`rel hazard(x) = {head}(x)`), or write it as a rule of"
                                  f" `hazard` under `@name(\"{name}\")`", *loc))
        elif name.startswith("r_") and head not in from_hazard and head not in from_safe:
            out.append(Diagnostic("warning", "dead-rule",
                                  f"named rule `{name}` is used by neither `hazard` nor `safe`", *loc))
    for r in program.rules:
        if r.head == "hazard" and r.rule_id >= 0 and not program.rule_names[r.rule_id].startswith("r_"):
            direct = [lit.rel for lit in r.body if isinstance(lit, (BAtom, BNeg)) and not lit.rel.startswith("r_")]
            if direct:
                out.append(Diagnostic("warning", "unnamed-hazard-proof",
                                      f"this `hazard` rule reads `{direct[0]}` directly, so its proofs name `hazard`"
                                      f" rather than a rule: put `@name(\"r_hazard_...\")` before it",
                                      *(program.rule_locs[r.rule_id] or (None, None))))
    if "hazard" not in from_safe:
        out.append(Diagnostic("warning", "safe-ignores-hazard", "`safe` does not depend on `hazard`",
                              *(rels["safe"].loc or (None, None))))
    return _dedupe(out)
