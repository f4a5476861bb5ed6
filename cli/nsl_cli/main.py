"""Root of the `nsl` command: `nsl NOUN VERB [OPTIONS]`, one noun per module in `nsl_cli.commands`."""

from __future__ import annotations

import importlib
import pkgutil
import sys

import typer

from . import commands

GRAMMAR = """NeuroSymLand: neuro-symbolic landing-site assessment for drones.

Every command is `nsl NOUN VERB [OPTIONS]`:

  stage run STAGE          one stage as a Zenoh service
  stack up|demo|router|show  stages together, the demo, a router, the dataflow
  ground view              the ground station (Rerun or terminal view)
  site assess IMAGE...     the in-process pipeline on your own images
  site why|why-not REGION  the running ranker's account of a region
  mission set|hold|resume|abort|show|console   the running ranker's mission
  scallop run PROGRAM      a Scallop program, like Scallop's scli
  rules check|test|eval|stats|prompt|import   the offline rule workbench
  pssg build|render        scene graphs from a label map or a simulation
  sim render|preview       simulated scenarios with ground truth
  eval sil|sweep|blame|report   the SIL evaluation
  sitl fly|suite           closed-loop landings with ArduCopter SITL
  bench run                per-stage latency, throughput and memory
  model train|export       train the segmenter, export and quantize it

Shared options: `--json PATH` writes the result document (`-`: stdout; text
for a person then goes to stderr). `--scenario SUITE[:SEL]` picks simulator
scenarios (sil:7, sil:0-17, val:3,5,10-12; no SEL: the whole suite).
User errors exit 2 with one line on stderr.
"""

app = typer.Typer(
    name="nsl",
    help=GRAMMAR,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def register_nouns(root: typer.Typer, modules) -> None:
    """Calls each module's `register(root)`, which must add exactly one `nsl NOUN` group and no bare
    command: the one way commands are registered (a programming error otherwise)."""
    for module in modules:
        groups, cmds = len(root.registered_groups), len(root.registered_commands)
        module.register(root)
        if len(root.registered_groups) != groups + 1 or len(root.registered_commands) != cmds:
            raise RuntimeError(f"{module.__name__}.register must add one `nsl NOUN` group and no bare command")


def _command_modules():
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if not info.name.startswith("_"):
            yield importlib.import_module(f"{commands.__name__}.{info.name}")


register_nouns(app, _command_modules())


def main() -> None:
    try:
        app()
    except Exception as exc:
        # A router or peer that is not up yet: one line and EX_TEMPFAIL, which `nsl stack up` waits
        # on quietly, rather than a traceback that it would count as a crash.
        zconfig = sys.modules.get("nsl_runtime.zconfig")
        if zconfig is None or not isinstance(exc, zconfig.Unreachable):
            raise
        from nsl_runtime.supervisor import UNAVAILABLE

        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(UNAVAILABLE) from None


if __name__ == "__main__":
    main()
