"""Options every command shares, so `--connect`, `--json`, `--scenario` ... mean one thing everywhere.

Conventions (also in `nsl --help`):
- `--json PATH` writes the command's result document to PATH; `--json -` writes it to stdout, and
  then everything meant for a person goes to stderr, so stdout stays one JSON document.
- `--scenario SUITE[:SEL]` picks simulator scenarios: SEL is comma-separated indices and inclusive
  ranges (`sil:7`, `sil:0-17`, `val:3,5,10-12`); without SEL, the whole suite.
"""

from __future__ import annotations

import json
import logging
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer

__all__ = ["Vehicle", "Mode", "Connect", "Listen", "ZenohConfigFile", "ZenohOverride", "LogLevel",
           "zenoh_options", "setup_logging", "fail", "parse_size", "JsonOut", "check_json_out", "write_json", "say",
           "Scenarios", "ScenarioOpt", "parse_scenarios"]

Vehicle = Annotated[str, typer.Option("--vehicle", help="Vehicle id: the {v} in nsl/{v}/...")]
Mode = Annotated[str, typer.Option("--mode", help="Zenoh mode: peer, client or router")]
Connect = Annotated[list[str] | None, typer.Option("--connect", "-e", help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")]
Listen = Annotated[list[str] | None, typer.Option("--listen", "-l", help="Zenoh endpoint to listen on (repeatable)")]
ZenohConfigFile = Annotated[Path | None, typer.Option("--zenoh-config", help="Zenoh JSON5 config file (e.g. one of `nsl secure provision`)")]
ZenohOverride = Annotated[list[str] | None, typer.Option("--cfg", help="Zenoh config override KEY:JSON5_VALUE (repeatable)")]
LogLevel = Annotated[str, typer.Option("--log-level", help="debug, info, warning, error")]


def fail(message: str, code: int = 2) -> typer.Exit:
    """Prints `error: message` to stderr and returns the Exit to raise."""
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code)


def setup_logging(level: str) -> None:
    numeric = getattr(logging, level.upper(), None)
    if not isinstance(numeric, int):
        raise fail(f"--log-level must be one of debug, info, warning, error; got {level!r}")
    logging.basicConfig(level=numeric, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def zenoh_options(mode: str, connect: list[str] | None, listen: list[str] | None,
                  config: Path | None, overrides: list[str] | None):
    from nsl_runtime import ZenohOptions

    if mode not in ("peer", "client", "router"):
        raise fail(f"--mode must be peer, client or router; got {mode!r}")
    return ZenohOptions(mode=mode, connect=list(connect or []), listen=list(listen or []),
                        config_file=config, overrides=list(overrides or []))


def parse_size(text: str, option: str = "--size") -> tuple[int, int]:
    """`HxW` in px (e.g. 480x640) -> (H, W); a bad value exits with a message naming the option."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise fail(f"{option} must be HxW in px, e.g. 480x640; got {text!r}") from None
    if h < 64 or w < 64:
        raise fail(f"{option} must be at least 64x64 px, got {text!r}")
    return h, w


JsonOut = Annotated[Path | None, typer.Option("--json", help="Write the result document (JSON) to PATH; '-' for stdout")]

# Beyond this a range is a typo, not a wish (the largest bounded suite has a few hundred scenarios).
_MAX_SELECTED = 100_000


def _is_stdout(path: Path | None) -> bool:
    return path is not None and str(path) == "-"


def check_json_out(path: Path | None) -> None:
    """Exits 2 before any work when `--json PATH` cannot be written (its folder is missing or read-only)."""
    import os

    if path is None or _is_stdout(path):
        return
    parent = path.resolve().parent
    if not parent.is_dir():
        raise fail(f"--json {path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise fail(f"--json {path}: not writable")


def write_json(doc: Any, path: Path | None, *, default: Callable[[Any], Any] | None = None, indent: int = 1) -> None:
    """The `--json PATH` convention: PATH, or stdout for `-`; nothing for None."""
    if path is None:
        return
    text = json.dumps(doc, indent=indent, default=default) + "\n"
    if _is_stdout(path):
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    try:
        path.write_text(text)
    except OSError as exc:
        raise fail(f"--json {path}: cannot write: {exc.strerror or exc}") from None


def say(json_out: Path | None) -> Callable[[str], None]:
    """Where text for a person goes: stdout, or stderr while `--json -` owns stdout."""
    err = _is_stdout(json_out)
    return lambda text: typer.echo(text, err=err)


@dataclass(frozen=True)
class Scenarios:
    """A scenario selection: `suite`, and `indices` in the order given (None: the whole suite)."""

    suite: str
    indices: tuple[int, ...] | None = None

    def __str__(self) -> str:
        return self.suite if self.indices is None else f"{self.suite}:{','.join(map(str, self.indices))}"


ScenarioOpt = Annotated[str, typer.Option("--scenario", help="SUITE[:SEL], SEL = indices and inclusive ranges, e.g. sil:7, sil:0-17, val:3,5,10-12")]


def parse_scenarios(text: str, *, single: bool = False, option: str = "--scenario") -> Scenarios:
    """`SUITE[:SEL]` -> Scenarios, checked against the simulator's suites (exit 2 naming the problem).

    single: exactly one scenario must be selected (a command that renders one scenario).
    """
    suite, sep, sel = text.strip().partition(":")
    suite = suite.strip()
    if not suite:
        raise fail(f"{option} must be SUITE[:SEL], e.g. sil:7 or sil:0-17; got {text!r}")
    indices: list[int] | None = None
    if sep:
        indices = []
        for item in sel.split(","):
            item = item.strip()
            lo, dash, hi = item.partition("-")
            try:
                a = int(lo)
                b = int(hi) if dash else a
            except ValueError:
                raise fail(f"{option} {text!r}: {item!r} is not an index or a range A-B") from None
            if b < a:
                raise fail(f"{option} {text!r}: range {item!r} runs backwards")
            if len(indices) + b - a + 1 > _MAX_SELECTED:
                raise fail(f"{option} {text!r}: more than {_MAX_SELECTED} scenarios selected")
            indices.extend(range(a, b + 1))
        indices = list(dict.fromkeys(indices))
    from nsl_sim import SUITES

    if suite not in SUITES:
        raise fail(f"{option}: unknown suite {suite!r}; known suites: {', '.join(SUITES)}")
    n = SUITES[suite]
    for i in indices or ():
        if i < 0 or (n is not None and i >= n):
            valid = f"0..{n - 1}" if n is not None else "0 or more"
            raise fail(f"{option}: index {i} is outside suite {suite!r} (valid: {valid})")
    if single and (indices is None or len(indices) != 1):
        raise fail(f"{option} must name one scenario, SUITE:INDEX (e.g. {suite}:0); got {text!r}")
    return Scenarios(suite, None if indices is None else tuple(indices))
