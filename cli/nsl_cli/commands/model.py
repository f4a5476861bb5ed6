"""`nsl model train|export`: train the segmenter on the simulator, export and quantize it (the `train` extra)."""

from __future__ import annotations

import typer

_HELP = (
    "Options are those of the segmenter's {what} script (`nsl model {verb} --help` shows them). "
    "Runs in this environment when torch is installed, else in ./.venv-train when that exists."
)

model_app = typer.Typer(help="The segmenter model: train it (CPU, hours) and export / quantize it to ONNX.",
                        no_args_is_help=True)
_PASS_THROUGH = {"allow_extra_args": True, "ignore_unknown_options": True, "help_option_names": []}


def _run(module: str, verb: str, args: list[str]) -> None:
    """`python -m nsl_segmenter.<module> ARGS` here when torch is importable, else in ./.venv-train."""
    import importlib
    import importlib.util
    import subprocess
    from pathlib import Path

    if importlib.util.find_spec("torch") is not None and importlib.util.find_spec("transformers") is not None:
        importlib.import_module(f"nsl_segmenter.{module}").cli(args)
        return
    train_py = Path.cwd() / ".venv-train" / "bin" / "python"
    if not train_py.exists():
        typer.echo(
            f"error: nsl model {verb}: torch/transformers are not installed here and there is no {train_py}; "
            "create it with `make install-train` (or: python3.11 -m venv .venv-train && "
            ".venv-train/bin/pip install -e schemas -e sim -e 'services/segmenter[train]')",
            err=True,
        )
        raise typer.Exit(2)
    rc = subprocess.call([str(train_py), "-m", f"nsl_segmenter.{module}", *args])
    if rc:
        raise typer.Exit(rc)


@model_app.command("train", help="Train SegFormer-B0 from scratch on the simulator's train suite (CPU). "
                   + _HELP.format(what="training", verb="train"),
                   context_settings=_PASS_THROUGH, add_help_option=False)
def train(ctx: typer.Context) -> None:
    _run("train", "train", list(ctx.args))


@model_app.command("export", help="Export the trained checkpoint to ONNX (FP32) and quantize it to the shipped INT8 model. "
                   + _HELP.format(what="export", verb="export"),
                   context_settings=_PASS_THROUGH, add_help_option=False)
def export(ctx: typer.Context) -> None:
    _run("export", "export", list(ctx.args))


def register(app: typer.Typer) -> None:
    app.add_typer(model_app, name="model")
