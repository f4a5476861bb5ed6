"""`nsl train segmenter`: train SegFormer-B0 on the simulator (needs the segmenter's `train` extra)."""

from __future__ import annotations

import typer

_HELP = (
    "Train the segmenter from scratch on the simulator's train suite (CPU). Options are those of "
    "`python -m nsl_segmenter.train --help` (e.g. --steps 3000 --resume). Runs in this environment "
    "when torch is installed, else in ./.venv-train when that exists."
)


def register(app: typer.Typer) -> None:
    group = typer.Typer(help="Train models.", no_args_is_help=True)

    @group.command(
        "segmenter",
        help=_HELP,
        context_settings={"allow_extra_args": True, "ignore_unknown_options": True, "help_option_names": []},
        add_help_option=False,
    )
    def segmenter(ctx: typer.Context) -> None:
        import importlib.util
        import subprocess
        import sys
        from pathlib import Path

        args = list(ctx.args)
        if importlib.util.find_spec("torch") is not None and importlib.util.find_spec("transformers") is not None:
            from nsl_segmenter.train import cli

            cli(args)
            return
        train_py = Path(__file__).resolve().parents[3] / ".venv-train" / "bin" / "python"
        if not train_py.exists():
            print(
                "nsl train segmenter: torch/transformers are not installed here and there is no "
                f"{train_py}; create it with: python3.11 -m venv .venv-train && "
                ".venv-train/bin/pip install -e schemas -e sim -e 'services/segmenter[train]'",
                file=sys.stderr,
            )
            raise typer.Exit(2)
        rc = subprocess.call([str(train_py), "-m", "nsl_segmenter.train", *args])
        if rc:
            raise typer.Exit(rc)

    app.add_typer(group, name="train")
