"""Errors the engine raises for bad programs: each one names what went wrong and where."""

from __future__ import annotations

__all__ = [
    "ReasonerError",
    "ScallopSyntaxError",
    "ScallopTypeError",
    "UnknownRelationError",
    "StratificationError",
    "IterationLimitError",
    "BudgetExceededError",
    "EvaluationError",
]


class ReasonerError(Exception):
    """Base class of every error about a program; `str(e)` is one line, `line:col: kind: message`.

    `line` / `col` are 1-based positions in the program text (None when the error has no single
    place, e.g. a stratification cycle or a runaway recursion).
    """

    kind = "error"

    def __init__(self, message: str, line: int | None = None, col: int | None = None) -> None:
        self.message = message
        self.line = line
        self.col = col
        super().__init__(self.format())

    def format(self, source_name: str | None = None) -> str:
        where = ""
        if self.line is not None:
            where = f"{self.line}:{self.col}: " if self.col is not None else f"{self.line}: "
        if source_name:
            where = f"{source_name}:{where}" if where else f"{source_name}: "
        return f"{where}{self.kind}: {self.message}"


class ScallopSyntaxError(ReasonerError):
    kind = "syntax error"


class ScallopTypeError(ReasonerError):
    kind = "type error"


class UnknownRelationError(ReasonerError):
    kind = "unknown relation"


class StratificationError(ReasonerError):
    kind = "stratification error"


class IterationLimitError(ReasonerError):
    kind = "iteration limit"


class BudgetExceededError(ReasonerError):
    """A run derived more tuples, or took longer, than its `runtime.Budget` allows."""

    kind = "budget exceeded"


class EvaluationError(ReasonerError):
    kind = "evaluation error"
