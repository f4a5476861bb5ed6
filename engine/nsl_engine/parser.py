"""Lexer and recursive-descent parser for the Scallop subset (docs/DESIGN.md#reasoning).

The grammar follows Scallop's `grammar.lalrpop` (types, `rel` sets / facts / rules with `=` or `:-`,
`query`, attributes, `and` `,` `or` `not` `~` `implies`, comparisons and arithmetic, aggregates
`v := op[args](bindings: body where g: group)` and the `exists` / `not exists` sugar). It is a little
more lenient than Scallop where that costs nothing (e.g. `,` may be mixed with `and` / `or`).
Every error is a `ScallopSyntaxError` carrying `line:col` of the offending token.
"""

from __future__ import annotations

import re

from . import ast as A
from .errors import ScallopSyntaxError

__all__ = ["parse", "parse_rule", "tokenize"]

KEYWORDS = frozenset(
    {
        "and", "or", "not", "implies", "where", "if", "then", "else", "exists", "forall",
        "true", "false", "import", "type", "const", "relation", "rel", "query", "as",
    }
)
TYPE_NAMES = frozenset(
    {
        "i8", "i16", "i32", "i64", "i128", "isize", "u8", "u16", "u32", "u64", "u128", "usize",
        "f32", "f64", "char", "bool", "&str", "String", "Rc<String>", "DateTime", "Duration",
    }
)
_SYMBOLS = [
    ":-", ":=", "::", "<:", "/\\", "\\/", "=>", "&&", "||", "==", "!=", ">=", "<=",
    "=", "(", ")", "[", "]", "{", "}", ";", ":", ",", "|", ".", "$", "@", "~", "^",
    ">", "<", "+", "-", "*", "/", "%", "!", "?",
]
_TOKEN_RE = re.compile(
    r"""
    (?P<ws>[ \t\r\n]+)
  | (?P<lcomment>//[^\n]*)
  | (?P<bcomment>/\*.*?\*/)
  | (?P<float>\d+\.\d+(?:[eE][-+]?\d+)?|\d+[eE][-+]?\d+)
  | (?P<int>\d+)
  | (?P<string>"(?:[^"\\\n]|\\.)*")
  | (?P<char>'(?:[^'\\\n]|\\.)')
  | (?P<name>[A-Za-z_][A-Za-z_0-9]*)
  | (?P<amp>&str\b)
  | (?P<sym>"""
    + "|".join(re.escape(s) for s in _SYMBOLS)
    + r""")
    """,
    re.VERBOSE | re.DOTALL,
)
_RULE_COMMENT_RE = re.compile(r"^//\s*rule:\s*([A-Za-z_][A-Za-z_0-9]*)\s*$")
_ESCAPES = {"n": "\n", "t": "\t", "\\": "\\", '"': '"', "'": "'", "r": "\r", "0": "\0"}


class Token:
    __slots__ = ("kind", "text", "line", "col")

    def __init__(self, kind: str, text: str, line: int, col: int) -> None:
        self.kind = kind  # name | kw | int | float | string | char | sym | eof
        self.text = text
        self.line = line
        self.col = col

    def __repr__(self) -> str:
        return f"Token({self.kind}, {self.text!r}, {self.line}:{self.col})"


def _unescape(body: str) -> str:
    out = []
    i = 0
    while i < len(body):
        c = body[i]
        if c == "\\" and i + 1 < len(body):
            out.append(_ESCAPES.get(body[i + 1], body[i + 1]))
            i += 2
        else:
            out.append(c)
            i += 1
    return "".join(out)


def tokenize(src: str) -> tuple[list[Token], dict[int, str]]:
    """Source -> tokens (ending with an `eof` token) and `{line: rule_name}` from `// rule: name` comments."""
    toks: list[Token] = []
    rule_comments: dict[int, str] = {}
    pos, line, line_start, n = 0, 1, 0, len(src)
    while pos < n:
        m = _TOKEN_RE.match(src, pos)
        col = pos - line_start + 1
        if m is None:
            if src.startswith("/*", pos):
                raise ScallopSyntaxError("unterminated block comment", line, col)
            if src[pos] in "\"'":
                raise ScallopSyntaxError("unterminated string literal", line, col)
            raise ScallopSyntaxError(f"unexpected character {src[pos]!r}", line, col)
        kind = m.lastgroup
        text = m.group()
        if kind == "lcomment":
            rm = _RULE_COMMENT_RE.match(text.strip())
            if rm:
                rule_comments[line] = rm.group(1)
        elif kind not in ("ws", "bcomment"):
            if kind == "name" and text in KEYWORDS:
                kind = "kw"
            elif kind == "amp":
                kind = "name"
            toks.append(Token(kind, text, line, col))
        nl = text.count("\n")
        if nl:
            line += nl
            line_start = pos + text.rfind("\n") + 1
        pos = m.end()
    toks.append(Token("eof", "", line, pos - line_start + 1))
    return toks, rule_comments


class _Backtrack(Exception):
    pass


class Parser:
    def __init__(self, src: str) -> None:
        self.toks, self.rule_comments = tokenize(src)
        self.i = 0

    # ------------------------------------------------------------ helpers
    @property
    def tok(self) -> Token:
        return self.toks[self.i]

    def peek(self, k: int = 1) -> Token:
        return self.toks[min(self.i + k, len(self.toks) - 1)]

    def at(self, text: str, kinds: tuple[str, ...] = ("sym", "kw")) -> bool:
        t = self.tok
        return t.kind in kinds and t.text == text

    def accept(self, text: str) -> Token | None:
        if self.at(text):
            t = self.tok
            self.i += 1
            return t
        return None

    def error(self, msg: str, tok: Token | None = None) -> ScallopSyntaxError:
        t = tok or self.tok
        found = "end of input" if t.kind == "eof" else f"`{t.text}`"
        return ScallopSyntaxError(f"{msg}, found {found}", t.line, t.col)

    def expect(self, text: str, what: str | None = None) -> Token:
        t = self.accept(text)
        if t is None:
            raise self.error(f"expected {what or '`' + text + '`'}")
        return t

    def ident(self, what: str = "a name") -> Token:
        t = self.tok
        if t.kind != "name":
            raise self.error(f"expected {what}")
        self.i += 1
        return t

    @staticmethod
    def loc(t: Token) -> A.Loc:
        return (t.line, t.col)

    # ------------------------------------------------------------ items
    def program(self) -> A.Program:
        prog = A.Program()
        while self.tok.kind != "eof":
            prog.items.extend(self.item())
        return prog

    def attributes(self) -> list[A.Attribute]:
        attrs = []
        while self.at("@"):
            at = self.tok
            self.i += 1
            name = self.ident("an attribute name").text
            pos_args: list[object] = []
            kw_args: dict[str, object] = {}
            if self.accept("("):
                while not self.at(")"):
                    if self.tok.kind == "name" and self.peek().kind == "sym" and self.peek().text == "=":
                        key = self.ident().text
                        self.i += 1
                        kw_args[key] = self.constant().value
                    else:
                        pos_args.append(self.constant().value)
                    if not self.accept(","):
                        break
                self.expect(")")
            attrs.append(A.Attribute(name, pos_args, kw_args, self.loc(at)))
        return attrs

    def item(self) -> list[A.Item]:
        attrs = self.attributes()
        t = self.tok
        if self.at("type"):
            return [self.type_decl(attrs)]
        if self.at("rel") or self.at("relation"):
            return [self.relation_decl(attrs)]
        if self.at("query"):
            self.i += 1
            name_tok = self.ident("a relation name after `query`")
            atom = None
            if self.at("("):
                self.i -= 1
                atom = self.atom()
            return [A.QueryDecl(name_tok.text, atom, self.loc(t))]
        if self.at("import"):
            raise ScallopSyntaxError("`import` is not supported; pass every file's text in one program", t.line, t.col)
        if self.at("const"):
            raise ScallopSyntaxError(
                "`const` declarations are not supported; put thresholds in facts, e.g. `rel min_area(400)`", t.line, t.col
            )
        raise self.error("expected `type`, `rel` or `query`")

    def type_name(self) -> str:
        t = self.tok
        if t.kind == "name":
            self.i += 1
            return t.text
        raise self.error("expected a type")

    def type_decl(self, attrs: list[A.Attribute]) -> A.Item:
        start = self.expect("type")
        name = self.ident("a relation or type name")
        if self.accept("=") or self.accept("<:"):
            if self.tok.kind == "name" and self.peek().kind == "sym" and self.peek().text == "|":
                raise self.error("enum types are not supported")
            return A.AliasDecl(name.text, self.type_name(), self.loc(start))
        rel_types = []
        while True:
            self.expect("(", "`(` after the relation name")
            args = []
            while not self.at(")"):
                at = self.tok
                if self.tok.kind == "name" and self.peek().kind == "sym" and self.peek().text == ":":
                    arg_name = self.ident().text
                    self.i += 1
                    args.append(A.ArgType(arg_name, self.type_name(), self.loc(at)))
                else:
                    args.append(A.ArgType(None, self.type_name(), self.loc(at)))
                if not self.accept(","):
                    break
            self.expect(")", "`)` or `,` in the type declaration")
            rel_types.append(A.RelationType(name.text, args, self.loc(name)))
            if not self.accept(","):
                break
            if self.tok.kind != "name":
                break
            name = self.ident()
        return A.TypeDecl(rel_types, attrs, self.loc(start))

    def tag(self) -> float | bool | None:
        """A `p::` prefix, if there is one (consumes it)."""
        t = self.tok
        neg = False
        j = self.i
        if t.kind == "sym" and t.text == "-" and self.peek().kind in ("int", "float"):
            neg, j = True, j + 1
        tt = self.toks[j]
        nxt = self.toks[min(j + 1, len(self.toks) - 1)]
        if nxt.kind == "sym" and nxt.text == "::":
            if tt.kind in ("int", "float"):
                self.i = j + 2
                v = float(tt.text)
                return -v if neg else v
            if tt.kind == "kw" and tt.text in ("true", "false"):
                self.i = j + 2
                return tt.text == "true"
            raise self.error("expected a probability before `::`", tt)
        return None

    def relation_decl(self, attrs: list[A.Attribute]) -> A.Item:
        start = self.tok
        self.i += 1
        rule_name = None
        for a in attrs:
            if a.name == "name":
                if len(a.pos_args) != 1 or not isinstance(a.pos_args[0], str):
                    raise ScallopSyntaxError('`@name` takes one string, e.g. @name("r_hazard_near_person")', *a.loc)
                rule_name = a.pos_args[0]
        if rule_name is None:
            for ln in (start.line - 1, start.line):
                if ln in self.rule_comments:
                    rule_name = self.rule_comments[ln]
        # `rel name = {...}`
        if (
            self.tok.kind == "name"
            and self.peek().kind == "sym"
            and self.peek().text in ("=", ":-")
            and self.peek(2).kind == "sym"
            and self.peek(2).text == "{"
        ):
            name = self.ident()
            self.i += 1
            tuples, disj = self.constant_set()
            return A.SetDecl(name.text, tuples, disj, attrs, self.loc(start))
        tag = self.tag()
        head = self.atom()
        if self.accept("=") or self.accept(":-"):
            body = self.formula()
            return A.RuleDecl(tag, head, body, attrs, self.loc(start), rule_name)
        return A.FactDecl(tag, head, attrs, self.loc(start))

    def constant_set(self) -> tuple[list[A.SetTuple], bool]:
        self.expect("{")
        tuples: list[A.SetTuple] = []
        seps: set[str] = set()
        while not self.at("}"):
            t = self.tok
            tag = self.tag()
            if self.accept("("):
                values = []
                while not self.at(")"):
                    values.append(self.expr())
                    if not self.accept(","):
                        break
                self.expect(")", "`)` or `,` in the tuple")
            else:
                values = [self.expr()]
            tuples.append(A.SetTuple(tag, values, self.loc(t)))
            sep = self.accept(",") or self.accept(";")
            if sep is None:
                break
            seps.add(sep.text)
        self.expect("}", "`}`, `,` or `;` in the set")
        if len(seps) > 1:
            raise ScallopSyntaxError("a set mixes `,` and `;`: use `;` for mutually exclusive facts, `,` otherwise",
                                     *tuples[0].loc)
        return tuples, seps == {";"} and len(tuples) >= 2

    # ------------------------------------------------------------ formulas
    def atom(self) -> A.Atom:
        name = self.ident("a relation name")
        self.expect("(", f"`(` after `{name.text}`")
        args = []
        while not self.at(")"):
            args.append(self.expr())
            if not self.accept(","):
                break
        self.expect(")", "`)` or `,` in the argument list")
        return A.Atom(name.text, args, self.loc(name))

    def formula(self) -> A.Formula:
        first = self.tok
        parts = [self.implies()]
        while self.accept(","):
            parts.append(self.implies())
        return parts[0] if len(parts) == 1 else A.Conj(parts, self.loc(first))

    def implies(self) -> A.Formula:
        first = self.tok
        left = self.disjunction()
        if self.accept("=>") or self.accept("implies"):
            right = self.disjunction()
            return A.Implies(left, right, self.loc(first))
        return left

    def disjunction(self) -> A.Formula:
        first = self.tok
        parts = [self.conjunction()]
        while self.accept("or") or self.accept("\\/"):
            parts.append(self.conjunction())
        return parts[0] if len(parts) == 1 else A.Disj(parts, self.loc(first))

    def conjunction(self) -> A.Formula:
        first = self.tok
        parts = [self.unary_formula()]
        while self.accept("and") or self.accept("/\\"):
            parts.append(self.unary_formula())
        return parts[0] if len(parts) == 1 else A.Conj(parts, self.loc(first))

    def unary_formula(self) -> A.Formula:
        t = self.tok
        if self.accept("not") or self.accept("~"):
            if self.at("exists") or self.at("forall"):
                ef = self.exists_forall()
                ef.negated = not ef.negated
                ef.loc = self.loc(t)
                return ef
            if self.tok.kind == "name" and self.peek().kind == "sym" and self.peek().text == "(":
                return A.NegAtom(self.atom(), self.loc(t))
            raise self.error("`not` / `~` must be followed by an atom or `exists(...)`")
        return self.unit_formula()

    def bindings(self) -> list[A.Binding]:
        out = []
        while True:
            t = self.tok
            if self.accept("("):
                name = self.ident("a variable").text
                self.expect(":")
                out.append(A.Binding(name, self.type_name(), self.loc(t)))
                self.expect(")")
            else:
                out.append(A.Binding(self.ident("a variable").text, None, self.loc(t)))
            if not self.accept(","):
                return out

    def _has_binding_colon(self) -> bool:
        """After `op(`: is there a `vars:` prefix? (`count(x: ...)` vs `exists(a(x))`)."""
        j = self.i
        while True:
            t = self.toks[j]
            if t.kind == "sym" and t.text == "(":
                # `(x: T)` typed binding
                if self.toks[j + 1].kind == "name" and self.toks[j + 2].text == ":":
                    j += 3
                    while self.toks[j].kind == "name":
                        j += 1
                    if self.toks[j].text != ")":
                        return False
                    j += 1
                else:
                    return False
            elif t.kind == "name":
                j += 1
            else:
                return False
            t = self.toks[j]
            if t.kind == "sym" and t.text == ":":
                return True
            if t.kind == "sym" and t.text == ",":
                j += 1
                continue
            return False

    def reduce_tail(self):
        """`(bindings: body where g: group)` after the operator."""
        self.expect("(", "`(` after the aggregator")
        bindings: list[A.Binding] = []
        if self._has_binding_colon():
            bindings = self.bindings()
            self.expect(":")
        body = self.formula()
        group_by = None
        if self.accept("where"):
            gb = self.bindings()
            self.expect(":", "`:` after the group-by variables")
            group_by = (gb, self.formula())
        self.expect(")", "`)` closing the aggregation")
        return bindings, body, group_by

    def exists_forall(self) -> A.ExistsForall:
        t = self.tok
        self.i += 1
        bindings, body, group_by = self.reduce_tail()
        return A.ExistsForall(t.text, bindings, body, group_by, False, self.loc(t))

    def reduce_after_left(self, left: list[str | None], start: Token) -> A.Reduce:
        op_tok = self.tok
        if op_tok.kind == "kw" and op_tok.text in ("exists", "forall"):
            op = op_tok.text
            self.i += 1
        elif op_tok.kind == "name":
            op = op_tok.text
            self.i += 1
        else:
            raise self.error("expected an aggregator (count, sum, min, max, exists)")
        args: list[str] = []
        if self.accept("["):
            while not self.at("]"):
                args.append(self.ident("a variable").text)
                if not self.accept(","):
                    break
            self.expect("]")
        bindings, body, group_by = self.reduce_tail()
        return A.Reduce(left, op, args, bindings, body, group_by, self.loc(start))

    def unit_formula(self) -> A.Formula:
        t = self.tok
        if self.at("exists") or self.at("forall"):
            return self.exists_forall()
        if t.kind == "name":
            nxt = self.peek()
            if nxt.kind == "sym" and nxt.text in (":=", "=") and t.text not in KEYWORDS:
                self.i += 2
                return self.reduce_after_left([t.text], t)
            if nxt.kind == "sym" and nxt.text == "(":
                atom = self.atom()
                if self.tok.kind == "sym" and self.tok.text in ("==", "!=", "<", "<=", ">", ">=", "+", "-", "*", "/"):
                    raise self.error("an atom cannot be used as a value")
                return atom
        if t.kind == "sym" and t.text == "(":
            save = self.i
            # `(a, b) := op(...)`
            try:
                self.i += 1
                names: list[str | None] = []
                while True:
                    n = self.tok
                    if n.kind == "name":
                        names.append(None if n.text == "_" else n.text)
                        self.i += 1
                    else:
                        raise _Backtrack
                    if not self.accept(","):
                        break
                if not self.accept(")") or not (self.accept(":=") or self.accept("=")):
                    raise _Backtrack
                return self.reduce_after_left(names, t)
            except _Backtrack:
                self.i = save
            # `( formula )`
            try:
                self.i += 1
                f = self.formula()
                if not self.accept(")"):
                    raise _Backtrack
                if self.tok.kind == "sym" and self.tok.text in (
                    "==", "!=", "<", "<=", ">", ">=", "+", "-", "*", "/", "%", "&&", "||", "^", "?",
                ) or self.at("as"):
                    raise _Backtrack
                return f
            except (_Backtrack, ScallopSyntaxError):
                self.i = save
        e = self.expr()
        return A.Constraint(e, self.loc(t))

    # ------------------------------------------------------------ expressions
    def expr(self) -> A.Expr:
        t = self.tok
        if self.accept("if"):
            c = self.and_or()
            self.expect("then")
            a = self.expr()
            self.expect("else")
            b = self.expr()
            return A.IfThenElse(c, a, b, self.loc(t))
        c = self.and_or()
        if self.accept("?"):
            a = self.expr()
            self.expect(":")
            b = self.expr()
            return A.IfThenElse(c, a, b, self.loc(t))
        return c

    def and_or(self) -> A.Expr:
        left = self.comparison()
        while self.tok.kind == "sym" and self.tok.text in ("&&", "||", "^"):
            op = self.tok
            self.i += 1
            left = A.BinOp(op.text, left, self.comparison(), self.loc(op))
        return left

    def comparison(self) -> A.Expr:
        left = self.add_sub()
        if self.tok.kind == "sym" and self.tok.text in ("==", "!=", "<", "<=", ">", ">="):
            op = self.tok
            self.i += 1
            left = A.BinOp(op.text, left, self.add_sub(), self.loc(op))
        return left

    def add_sub(self) -> A.Expr:
        left = self.mul_div()
        while self.tok.kind == "sym" and self.tok.text in ("+", "-"):
            op = self.tok
            self.i += 1
            left = A.BinOp(op.text, left, self.mul_div(), self.loc(op))
        return left

    def mul_div(self) -> A.Expr:
        left = self.unary_expr()
        while self.tok.kind == "sym" and self.tok.text in ("*", "/", "%"):
            op = self.tok
            self.i += 1
            left = A.BinOp(op.text, left, self.unary_expr(), self.loc(op))
        return left

    def unary_expr(self) -> A.Expr:
        t = self.tok
        if t.kind == "sym" and t.text in ("-", "+", "!"):
            self.i += 1
            inner = self.unary_expr()
            if t.text == "-" and isinstance(inner, A.Const) and inner.family in ("int", "float"):
                return A.Const(-inner.value, inner.family, self.loc(t))  # type: ignore[operator]
            if t.text == "+":
                return inner
            return A.UnOp(t.text, inner, self.loc(t))
        e = self.unit_expr()
        while self.accept("as"):
            e = A.Cast(e, self.type_name(), self.loc(t))
        return e

    def constant(self) -> A.Const:
        t = self.tok
        neg = False
        if t.kind == "sym" and t.text == "-":
            neg = True
            self.i += 1
            t = self.tok
        if t.kind == "int":
            self.i += 1
            return A.Const(-int(t.text) if neg else int(t.text), "int", self.loc(t))
        if t.kind == "float":
            self.i += 1
            return A.Const(-float(t.text) if neg else float(t.text), "float", self.loc(t))
        if neg:
            raise self.error("expected a number after `-`")
        if t.kind == "string":
            self.i += 1
            return A.Const(_unescape(t.text[1:-1]), "str", self.loc(t))
        if t.kind == "char":
            self.i += 1
            return A.Const(_unescape(t.text[1:-1]), "char", self.loc(t))
        if t.kind == "kw" and t.text in ("true", "false"):
            self.i += 1
            return A.Const(t.text == "true", "bool", self.loc(t))
        raise self.error("expected a constant")

    def unit_expr(self) -> A.Expr:
        t = self.tok
        if t.kind in ("int", "float", "string", "char") or (t.kind == "kw" and t.text in ("true", "false")):
            return self.constant()
        if t.kind == "name":
            self.i += 1
            if t.text == "_":
                return A.Wildcard(self.loc(t))
            if self.at("("):
                raise self.error(f"`{t.text}(...)` looks like an atom where a value is expected")
            return A.Var(t.text, self.loc(t))
        if self.accept("$"):
            name = self.ident("a function name")
            self.expect("(")
            args = []
            while not self.at(")"):
                args.append(self.expr())
                if not self.accept(","):
                    break
            self.expect(")")
            return A.Call(name.text, args, self.loc(t))
        if self.accept("("):
            e = self.expr()
            self.expect(")", "`)` closing the expression")
            return e
        raise self.error("expected a value (variable, constant or `(`)")


def parse(src: str) -> A.Program:
    """Parse a whole program; raises ScallopSyntaxError with line:col."""
    return Parser(src).program()


def parse_rule(src: str) -> A.RuleDecl:
    """Parse one rule without the `rel` keyword, as scallopy's `add_rule("path(a, c) = ...")` takes it."""
    p = Parser(src)
    start = p.tok
    attrs = p.attributes()
    tag = p.tag()
    head = p.atom()
    if not (p.accept("=") or p.accept(":-")):
        raise p.error("expected `=` or `:-` after the rule head")
    body = p.formula()
    if p.tok.kind != "eof":
        raise p.error("unexpected text after the rule")
    name = None
    for a in attrs:
        if a.name == "name" and a.pos_args and isinstance(a.pos_args[0], str):
            name = a.pos_args[0]
    return A.RuleDecl(tag, head, body, attrs, Parser.loc(start), name)
