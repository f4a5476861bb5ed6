"""A Scallop-language engine with proof provenance (no NeuroSymLand imports: usable on its own).

Main entry points (all pure, no I/O):
- `compile_program(source, facts=(), types=None) -> CompiledProgram`
- `run(program, provenance="topkproofs", k=3) -> Result` / `run_source(source, ...)`
- `Result.relation(name) -> list[DerivedTuple]`, `.text()` (scli format), `.to_json()`
- `ScallopContext`: scallopy-compatible API (`nsl_engine.context`)
"""

from __future__ import annotations

from .api import (
    Derivation,
    DerivedTuple,
    FactRef,
    InputFact,
    Result,
    compile_program,
    format_prob,
    format_tuple,
    run,
    run_source,
)
from .errors import (
    BudgetExceededError,
    EvaluationError,
    IterationLimitError,
    ReasonerError,
    ScallopSyntaxError,
    ScallopTypeError,
    StratificationError,
    UnknownRelationError,
)
from .provenance import PROVENANCES
from .runtime import Budget

__all__ = [
    "compile_program",
    "run",
    "run_source",
    "Result",
    "DerivedTuple",
    "Derivation",
    "FactRef",
    "InputFact",
    "format_prob",
    "format_tuple",
    "PROVENANCES",
    "ReasonerError",
    "ScallopSyntaxError",
    "ScallopTypeError",
    "UnknownRelationError",
    "StratificationError",
    "IterationLimitError",
    "BudgetExceededError",
    "Budget",
    "EvaluationError",
    "ScallopContext",
]


def __getattr__(name: str):
    if name == "ScallopContext":
        from .context import ScallopContext

        return ScallopContext
    raise AttributeError(name)
