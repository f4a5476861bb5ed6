"""`nsl sitl`: closed-loop flights with ArduCopter SITL (nsl_eval.sitl, docs/AUTOPILOTS.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..options import JsonOut, check_json_out, fail, parse_scenarios, parse_size, say, write_json

__all__ = ["register"]

# the last default lives in nsl_eval.sitl.process.DEFAULT_BINARY only (importing it would load the harness)
Binary = Annotated[str | None, typer.Option("--sitl-binary", help="ArduCopter SITL binary (default: $NSL_SITL_BINARY, "
                                                                     "else the harness's build path, see docs/AUTOPILOTS.md)")]
Run = Annotated[int, typer.Option("--run", help="Scenario run (lighting, noise and moving agents variant)")]
Perception = Annotated[str, typer.Option("--perception", help="model: the INT8 segmenter; gt: the simulator's labels")]
Size = Annotated[str, typer.Option("--size", help="Rendered camera frame size HxW in px")]
Validity = Annotated[float, typer.Option("--validity", help="Proposal validity and gateway TTL, s (1.0 as shipped; "
                                                              "raise it when the pipeline's period is longer)")]
Lag = Annotated[float, typer.Option("--lag", help="PLND_LAG, s")]
Speedup = Annotated[float, typer.Option("--speedup", help="SITL speedup (1 = real time)")]
Rate = Annotated[float, typer.Option("--rate", help="Gateway LANDING_TARGET rate, Hz")]
Settle = Annotated[float, typer.Option("--settle", help="Hover over the approach point this long before LAND, s")]
Timeout = Annotated[float, typer.Option("--timeout", help="Longest descent from LAND to touchdown, s")]
NoOpenLoop = Annotated[bool, typer.Option("--no-open-loop", help="Skip the open-loop SIL verdict of the same scenario")]
GatewayHold = Annotated[float | None, typer.Option("--gateway-hold", help="The gateway holds the point it steers to "
                                                                   "while each proposal proves this many metres clear "
                                                                   "there (off as shipped)")]
Missions = Annotated[Path | None, typer.Option("--missions", help="Ranker config (YAML) merged over the shipped "
                                                                 "missions.yaml")]
OpenLoopDoc = Annotated[Path | None, typer.Option("--open-loop", help="Read the open-loop verdicts from this `nsl eval "
                                                                    "sil` result (same suite, perception, size) "
                                                                    "instead of evaluating each scenario again")]


def _configs(scenario: str, run: int, binary: str | None, perception: str, size: str, validity: float, lag: float,
             speedup: float, rate: float, settle: float, timeout: float, no_open_loop: bool, *, single: bool,
             open_loop_doc: Path | None = None, missions: Path | None = None, gateway_hold: float | None = None):
    from nsl_eval.sitl import FlightConfig, SitlError, find_binary

    sel = parse_scenarios(scenario, single=single)
    if sel.indices is None:
        from nsl_sim import SUITES

        indices: tuple[int, ...] = tuple(range(int(SUITES[sel.suite] or 0)))
    else:
        indices = sel.indices
    hw = parse_size(size)
    if run < 0:
        raise fail(f"--run must be >= 0, got {run}")
    try:
        path = find_binary(binary)
    except SitlError as exc:
        raise fail(str(exc)) from None
    configs = [FlightConfig(suite=sel.suite, index=i, run=run, binary=str(path), perception=perception, size=hw,
                            validity_s=validity, lag_s=lag, speedup=speedup, target_rate_hz=rate, settle_s=settle,
                            timeout_s=timeout, open_loop=not no_open_loop,
                            open_loop_doc=str(open_loop_doc.resolve()) if open_loop_doc else None,
                            missions=str(missions.resolve()) if missions else None,
                            gateway_hold_m=gateway_hold) for i in indices]
    if missions is not None and not missions.is_file():
        raise fail(f"--missions {missions}: no such file")
    if open_loop_doc is not None and not open_loop_doc.is_file():
        raise fail(f"--open-loop {open_loop_doc}: no such file")
    for c in configs[:1]:
        try:
            c.validate()
        except ValueError as exc:
            raise fail(str(exc)) from None
    return configs


def _writable(path: Path | None, option: str) -> None:
    if path is None:
        return
    parent = path.resolve().parent
    if not parent.is_dir():
        raise fail(f"{option} {path}: folder {parent} does not exist")


def register(app: typer.Typer) -> None:
    group = typer.Typer(help="Closed loop with ArduCopter SITL: the pipeline and the gateway land a simulated copter.",
                        no_args_is_help=True)
    app.add_typer(group, name="sitl")

    @group.command("fly")
    def fly_cmd(scenario: Annotated[str, typer.Option("--scenario", help="SUITE:INDEX, e.g. sil:7")] = "sil:7",
                run: Run = 0, sitl_binary: Binary = None, perception: Perception = "model", size: Size = "480x640",
                validity: Validity = 1.0, lag: Lag = 0.03, speedup: Speedup = 1.0, rate: Rate = 10.0,
                settle: Settle = 3.0, timeout: Timeout = 300.0, no_open_loop: NoOpenLoop = False,
                missions: Missions = None, gateway_hold: GatewayHold = None,
                keep: Annotated[Path | None, typer.Option("--keep", help="Keep SITL's folder (dataflash log, "
                                                                         "console) here")] = None,
                plot: Annotated[Path | None, typer.Option("--plot", help="Write the track plot (PNG) here")] = None,
                json_out: JsonOut = None) -> None:
        """One flight: take off, fly the scenario's approach, LAND on the pipeline's proposal; touchdown, safe, error."""
        check_json_out(json_out)
        _writable(plot, "--plot")
        (cfg,) = _configs(scenario, run, sitl_binary, perception, size, validity, lag, speedup, rate, settle, timeout,
                          no_open_loop, single=True, missions=missions,
                          gateway_hold=gateway_hold)
        import dataclasses

        from nsl_eval.sitl import SitlError, fly
        from nsl_eval.sitl.report import summarize, table

        cfg = dataclasses.replace(cfg, plot=str(plot.resolve()) if plot else None,
                                  keep_dir=str(keep.resolve()) if keep else None)
        try:
            doc = fly(cfg)
        except SitlError as exc:
            raise fail(f"flight failed: {exc}", code=1) from None
        say(json_out)(table(summarize([doc])))
        write_json(doc, json_out)

    @group.command("suite")
    def suite_cmd(scenario: Annotated[str, typer.Option("--scenario", help="SUITE[:SEL], e.g. sil:0-17 (2 per "
                                                                           "family)")] = "sil:0-17",
                  run: Run = 0, sitl_binary: Binary = None, perception: Perception = "model", size: Size = "480x640",
                  validity: Validity = 1.0, lag: Lag = 0.03, speedup: Speedup = 1.0, rate: Rate = 10.0,
                  settle: Settle = 3.0, timeout: Timeout = 300.0, no_open_loop: NoOpenLoop = False,
                  open_loop: OpenLoopDoc = None, missions: Missions = None, gateway_hold: GatewayHold = None,
                  plots: Annotated[Path | None, typer.Option("--plots", help="Write each flight's track plot into "
                                                                             "this folder")] = None,
                  workers: Annotated[int, typer.Option("--workers", help="Flights at a time (each has its own SITL "
                                                                         "and network namespace)")] = 1,
                  json_out: JsonOut = None) -> None:
        """Flights one after another: the closed-loop table (safe touchdowns, error to proposal, time to land)."""
        check_json_out(json_out)
        if not 1 <= workers <= 8:
            raise fail(f"--workers must be 1..8, got {workers}")
        if plots is not None and not plots.is_dir():
            raise fail(f"--plots {plots}: not a folder")
        configs = _configs(scenario, run, sitl_binary, perception, size, validity, lag, speedup, rate, settle, timeout,
                           no_open_loop, single=False, open_loop_doc=open_loop, missions=missions,
                           gateway_hold=gateway_hold)
        import dataclasses

        from nsl_eval.sitl import fly_suite
        from nsl_eval.sitl.report import table

        if plots is not None:
            configs = [dataclasses.replace(c, plot=str((plots / f"{c.suite}_{c.index:03d}_r{c.run}.png").resolve()))
                       for c in configs]
        out = say(json_out)
        done: list[dict] = []

        def progress(r: dict) -> None:
            done.append(r)
            if json_out is not None and str(json_out) != "-":
                from nsl_eval.sitl.report import summarize

                # the flights so far, so an interrupted suite still leaves its document
                write_json({**summarize(done), "partial": True}, json_out)
            if "error" in r:
                out(f"{r['suite']}:{r['scenario']} failed: {r['error']}")
            else:
                out(f"{r['suite']}:{r['scenario']} {r['family']}: safe {r['safe']}, error {r['error_to_proposal_m']} m, "
                    f"land {r['time_to_land_s']} s")

        doc = fly_suite(configs, progress=progress, workers=workers)
        out(table(doc))
        write_json(doc, json_out)
        if doc["summary"]["flown"] == 0:
            raise typer.Exit(1)
