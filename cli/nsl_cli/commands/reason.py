"""`nsl scallop run PROGRAM.scl`: run a Scallop program (docs/DESIGN.md#reasoning).

The output is what Scallop's `scli` prints, one `rel: {p::(a, b), ...}` line per relation (sorted
by name; tuples sorted); `--json PATH` (`-` for stdout, which then carries only the JSON) writes
`{"relations": {"name": [{"tuple": [..], "prob": p, "proofs": [...]}, ...]}}`. Relations printed
are those named by `query`, else all. A bad program is one line on stderr naming the file and
`line:col` where it applies, and exit status 2.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..options import JsonOut, check_json_out, fail, say, write_json

PROVENANCES = ("unit", "minmaxprob", "addmultprob", "topkproofs")


def reason(
    program: Annotated[Path, typer.Argument(help="Scallop program (.scl)")],
    provenance: Annotated[str, typer.Option("--provenance", "-p", help="unit, minmaxprob, addmultprob or topkproofs")] = "topkproofs",
    k: Annotated[int, typer.Option("--k", "-k", help="proofs kept per tuple under topkproofs")] = 3,
    json_out: JsonOut = None,
    backend: Annotated[str, typer.Option("--backend", help="ours (this engine) or scallopy (the reference, if installed)")] = "ours",
    explain: Annotated[bool, typer.Option("--explain", help="after the relations, print each tuple with its proofs")] = False,
    iter_limit: Annotated[int, typer.Option("--iter-limit", help="iterations a recursive stratum may take")] = 5000,
    max_tuples: Annotated[int, typer.Option("--max-tuples", help="tuples the run may hold in all")] = 10_000_000,
    time_limit: Annotated[float, typer.Option("--time-limit", help="seconds the run may take")] = 300.0,
) -> None:
    """Run a Scallop program and print its relations (like Scallop's scli)."""
    if provenance not in PROVENANCES:
        raise fail(f"--provenance must be one of {', '.join(PROVENANCES)}; got {provenance!r}")
    if k < 1:
        raise fail(f"--k must be at least 1; got {k}")
    if iter_limit < 1:
        raise fail(f"--iter-limit must be at least 1; got {iter_limit}")
    if max_tuples < 1 or not time_limit > 0:
        raise fail(f"--max-tuples and --time-limit must be positive; got {max_tuples}, {time_limit}")
    if backend not in ("ours", "scallopy"):
        raise fail(f"--backend must be ours or scallopy; got {backend!r}")
    check_json_out(json_out)
    if not program.exists():
        raise fail(f"{program}: no such file")
    if program.is_dir():
        raise fail(f"{program}: is a directory, not a Scallop program")
    try:
        source = program.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise fail(f"{program}: cannot read: {e}") from None

    from nsl_engine import ReasonerError

    try:
        if backend == "scallopy":
            from nsl_engine.scallopy_backend import available, run_scallopy

            if not available():
                raise fail("backend scallopy is not installed (pip install scallopy); use --backend ours")
            result = run_scallopy(source, provenance, k)
            write_json(result.to_json(), json_out, indent=None)
            if str(json_out) != "-":
                typer.echo(result.text(), nl=False)
            return
        from nsl_engine import Budget, compile_program, run

        result = run(compile_program(source), provenance, k, iter_limit=iter_limit,
                     budget=Budget(max_tuples=max_tuples, time_s=time_limit))
        write_json(result.to_json(), json_out, indent=None)
        echo = say(json_out)
        if str(json_out) != "-":
            typer.echo(result.text(), nl=False)
        if explain:
            for name in sorted(result.outputs):
                for d in result.relation(name):
                    echo(d.render())
    except ReasonerError as e:
        raise fail(e.format(str(program))) from None
    except typer.Exit:
        raise
    except RecursionError:
        raise fail(f"{program}: the program is too deeply nested to evaluate") from None
    except Exception as e:  # never a traceback for a user's program
        raise fail(f"{program}: internal error while running the program: {type(e).__name__}: {e}", 1) from None


def register(app: typer.Typer) -> None:
    scallop = typer.Typer(help="Scallop programs: run one with this engine (or the reference), like Scallop's scli.",
                          no_args_is_help=True)
    scallop.command("run")(reason)
    app.add_typer(scallop, name="scallop")
