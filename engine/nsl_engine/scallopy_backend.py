"""`--backend scallopy`: run a program through the reference implementation when it is installed.

scallopy is optional (it has no wheels for most platforms); `available()` says whether it can be
imported. The output has the same shape as this engine's (`relation -> [(prob, tuple)]`), without
proofs, so `nsl scallop run` prints either backend the same way.
"""

from __future__ import annotations

from . import ast as A
from .api import format_prob, format_tuple
from .errors import ReasonerError
from .parser import parse

__all__ = ["available", "run_scallopy", "ScallopyResult"]


def available() -> bool:
    try:
        import scallopy  # noqa: F401
    except Exception:
        return False
    return True


class ScallopyResult:
    """Queried relations as scallopy reported them: {name: [(prob, tuple)]} sorted by tuple."""

    def __init__(self, provenance: str, relations: dict[str, list[tuple[float, tuple]]]) -> None:
        self.provenance = provenance
        self.outputs = sorted(relations)
        self.relations = relations

    def text(self) -> str:
        lines = []
        for name in self.outputs:
            if self.provenance == "unit":
                items = [format_tuple(t) for _, t in self.relations[name]]
            else:
                items = [f"{format_prob(p)}::{format_tuple(t)}" for p, t in self.relations[name]]
            lines.append(f"{name}: {{{', '.join(items)}}}\n")
        return "".join(lines)

    def to_json(self) -> dict:
        return {"provenance": self.provenance, "backend": "scallopy",
                "relations": {n: [{"tuple": list(t), "prob": p, "proofs": []} for p, t in rows]
                              for n, rows in self.relations.items()}}


def run_scallopy(source: str, provenance: str = "topkproofs", k: int = 3) -> ScallopyResult:
    """Run `source` with scallopy; relations printed are the queried ones, else every relation."""
    try:
        import scallopy
    except Exception as e:
        raise ReasonerError(f"backend scallopy is not available: {e}") from None
    program = parse(source)  # our parser gives the query list and line:col syntax errors
    queries = [it.name for it in program.items if isinstance(it, A.QueryDecl)]
    try:
        ctx = scallopy.ScallopContext(provenance=provenance, k=k) if provenance == "topkproofs" else \
            scallopy.ScallopContext(provenance=provenance)
        ctx.add_program(source)
        ctx.run()
        names = queries or sorted(getattr(ctx, "relations", lambda: [])())
        rels: dict[str, list[tuple[float, tuple]]] = {}
        for name in names:
            rows = []
            for item in ctx.relation(name):
                if provenance == "unit":
                    rows.append((1.0, tuple(item)))
                else:
                    p, t = item
                    rows.append((float(p), tuple(t)))
            rels[name] = sorted(rows, key=lambda r: r[1])
    except Exception as e:
        raise ReasonerError(f"scallopy: {e}") from None
    return ScallopyResult(provenance, rels)
