"""Syntax tree of the Scallop subset (docs/DESIGN.md#reasoning). Every node carries `loc = (line, col)`, 1-based."""

from __future__ import annotations

from dataclasses import dataclass, field

Loc = tuple[int, int]

# ---------------------------------------------------------------- expressions


@dataclass(slots=True)
class Var:
    name: str
    loc: Loc


@dataclass(slots=True)
class Const:
    value: object
    family: str  # "int" | "float" | "str" | "bool" | "char"
    loc: Loc


@dataclass(slots=True)
class Wildcard:
    loc: Loc


@dataclass(slots=True)
class BinOp:
    op: str  # + - * / % == != < <= > >= && || ^
    a: Expr
    b: Expr
    loc: Loc


@dataclass(slots=True)
class UnOp:
    op: str  # - + !
    a: Expr
    loc: Loc


@dataclass(slots=True)
class Cast:
    a: Expr
    type_name: str
    loc: Loc


@dataclass(slots=True)
class IfThenElse:
    cond: Expr
    then: Expr
    other: Expr
    loc: Loc


@dataclass(slots=True)
class Call:
    name: str
    args: list[Expr]
    loc: Loc


Expr = Var | Const | Wildcard | BinOp | UnOp | Cast | IfThenElse | Call

# ---------------------------------------------------------------- formulas


@dataclass(slots=True)
class Atom:
    pred: str
    args: list[Expr]
    loc: Loc


@dataclass(slots=True)
class NegAtom:
    atom: Atom
    loc: Loc


@dataclass(slots=True)
class Conj:
    args: list[Formula]
    loc: Loc


@dataclass(slots=True)
class Disj:
    args: list[Formula]
    loc: Loc


@dataclass(slots=True)
class Implies:
    left: Formula
    right: Formula
    loc: Loc


@dataclass(slots=True)
class Constraint:
    expr: Expr
    loc: Loc


@dataclass(slots=True)
class Binding:
    name: str
    type_name: str | None
    loc: Loc


@dataclass(slots=True)
class Reduce:
    """`left := op[args](bindings: body where group_bindings: group_body)`."""

    left: list[str | None]  # None is a wildcard
    op: str
    args: list[str]
    bindings: list[Binding]
    body: Formula
    group_by: tuple[list[Binding], Formula] | None
    loc: Loc


@dataclass(slots=True)
class ExistsForall:
    """Sugar `exists(...)` / `not exists(...)` / `forall(...)` used as a formula."""

    op: str  # "exists" | "forall"
    bindings: list[Binding]
    body: Formula
    group_by: tuple[list[Binding], Formula] | None
    negated: bool
    loc: Loc


Formula = Atom | NegAtom | Conj | Disj | Implies | Constraint | Reduce | ExistsForall

# ---------------------------------------------------------------- items


@dataclass(slots=True)
class Attribute:
    name: str
    pos_args: list[object]
    kw_args: dict[str, object]
    loc: Loc


@dataclass(slots=True)
class ArgType:
    name: str | None
    type_name: str
    loc: Loc


@dataclass(slots=True)
class RelationType:
    name: str
    args: list[ArgType]
    loc: Loc


@dataclass(slots=True)
class TypeDecl:
    rel_types: list[RelationType]
    attrs: list[Attribute]
    loc: Loc


@dataclass(slots=True)
class AliasDecl:
    name: str
    type_name: str
    loc: Loc


@dataclass(slots=True)
class SetTuple:
    tag: float | bool | None
    values: list[Expr]
    loc: Loc


@dataclass(slots=True)
class SetDecl:
    name: str
    tuples: list[SetTuple]
    disjunction: bool
    attrs: list[Attribute]
    loc: Loc


@dataclass(slots=True)
class FactDecl:
    tag: float | bool | None
    atom: Atom
    attrs: list[Attribute]
    loc: Loc


@dataclass(slots=True)
class RuleDecl:
    tag: float | bool | None
    head: Atom
    body: Formula
    attrs: list[Attribute]
    loc: Loc
    name: str | None = None  # from `@name("...")` or a `// rule: name` comment


@dataclass(slots=True)
class QueryDecl:
    name: str
    atom: Atom | None
    loc: Loc


Item = TypeDecl | AliasDecl | SetDecl | FactDecl | RuleDecl | QueryDecl


@dataclass(slots=True)
class Program:
    items: list[Item] = field(default_factory=list)
