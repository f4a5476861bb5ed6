"""`nsl site why REGION` and `nsl site why-not REGION`: ask the running ranker (docs/DESIGN.md#ranking).

The answer is the ranker's `WhyAnswer` for the latest frame it ranked, decoded (and so checked)
by the codec: the region's verdict, its proofs and which were discharged and how, the gate over
the window, the score terms and, for why-not, what it loses against the chosen region. It is
printed for a person (`nsl_groundstation.headless.why_lines`: wrapped to the terminal, one
labelled row per test, every proof marked SAFE, KEPT or DISCHARGED with the clearance in metres);
`--json PATH` writes the answer's fields for a program (`-`: stdout, the text then goes to
stderr). Exit 2 when no ranker answers or the region is not in the latest frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .options import (
    Connect,
    JsonOut,
    Listen,
    Mode,
    Vehicle,
    ZenohConfigFile,
    ZenohOverride,
    check_json_out,
    fail,
    say,
    write_json,
    zenoh_options,
)

__all__ = ["why", "why_not"]

Region = Annotated[int, typer.Argument(help="region id (as the proposal's candidates and the ground station show it)")]
Timeout = Annotated[float, typer.Option("--timeout", help="Seconds to wait for the ranker's answer")]


def _ask(question: str, region: int, vehicle: str, timeout: float, zopts, json_out: Path | None) -> None:
    import dataclasses

    from nsl_runtime.ranker_client import RankerClientError, ask_why
    from nsl_runtime.zconfig import Unreachable, open_session, zenoh_config

    if timeout <= 0:
        raise fail(f"--timeout must be > 0, got {timeout}")
    check_json_out(json_out)
    out = say(json_out)
    try:
        with open_session(zenoh_config(zopts)) as session:
            answer = ask_why(session, vehicle, region, question, timeout)
    except (ValueError, Unreachable, RankerClientError) as exc:
        raise fail(str(exc)) from None
    import shutil

    from nsl_groundstation.headless import why_lines

    width = min(120, max(60, shutil.get_terminal_size((100, 24)).columns))
    for line in why_lines(answer, width):
        out(line.plain.rstrip())
    doc = dataclasses.asdict(answer)
    doc["schema"] = answer.SCHEMA
    write_json(doc, json_out)
    if not answer.found:
        raise typer.Exit(2)


def why(
    region: Region,
    vehicle: Vehicle = "uav0",
    timeout: Timeout = 3.0,
    mode: Mode = "peer",
    connect: Connect = None,
    listen: Listen = None,
    zenoh_config: ZenohConfigFile = None,
    cfg: ZenohOverride = None,
    json_out: JsonOut = None,
) -> None:
    """Why the running ranker judged REGION as it did in its latest frame: verdict, proofs (kept or
    discharged, with the measured clearance), the gate over the window, the mission's score terms."""
    _ask("why", region, vehicle, timeout, zenoh_options(mode, connect, listen, zenoh_config, cfg), json_out)


def why_not(
    region: Region,
    vehicle: Vehicle = "uav0",
    timeout: Timeout = 3.0,
    mode: Mode = "peer",
    connect: Connect = None,
    listen: Listen = None,
    zenoh_config: ZenohConfigFile = None,
    cfg: ZenohOverride = None,
    json_out: JsonOut = None,
) -> None:
    """Why the running ranker did not choose REGION over the chosen one (the test, proof or score
    term it loses on), then the whole `why` answer."""
    _ask("why_not", region, vehicle, timeout, zenoh_options(mode, connect, listen, zenoh_config, cfg), json_out)
