"""`nsl replay`: record a run's inputs and decisions, re-run them through the cores, report what differs.

    nsl replay record DIR [--duration S] [--frames N] [--connect E]   # subscribe to a running stack (Ctrl-C ends)
    nsl replay record DIR --scenario sil:0 [--frames N]               # an in-process run of a scenario
    nsl replay run DIR [--rules FILE] [--json PATH]                   # 0 differences, or each one

`run` exits 0 when every decision is the same bit for bit, 1 when any differs, 2 for a usage error
(no such recording, a damaged one). Logic: `nsl_eval.replay` (docs/DESIGN.md#evaluation).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..options import (
    Connect,
    JsonOut,
    Listen,
    Mode,
    Vehicle,
    ZenohConfigFile,
    ZenohOverride,
    check_json_out,
    fail,
    parse_scenarios,
    parse_size,
    say,
    write_json,
    zenoh_options,
)

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    group = typer.Typer(help="Deterministic replay: record a run, re-run it through the cores, report every decision"
                             " that differs.", no_args_is_help=True)

    @group.command("record")
    def record(
        folder: Annotated[Path, typer.Argument(help="Recording folder to create (stream.msgpack + manifest.json)")],
        scenario: Annotated[str | None, typer.Option("--scenario", help="Record an in-process run of one simulator"
                                                     " scenario, SUITE:INDEX (e.g. sil:0), instead of the bus")] = None,
        frames: Annotated[int | None, typer.Option("--frames", min=1, help="Camera frames to record (default: until"
                                                   " Ctrl-C; --scenario: 5)")] = None,
        duration: Annotated[float | None, typer.Option("--duration", min=0.001, help="Bus: seconds to record")] = None,
        size: Annotated[str, typer.Option("--size", help="--scenario: frame size HxW in px")] = "480x640",
        max_mb: Annotated[float, typer.Option("--max-mb", min=1.0, help="Stop recording at this size (MiB)")] = 512.0,
        force: Annotated[bool, typer.Option("--force", help="Overwrite an existing recording")] = False,
        vehicle: Vehicle = "uav0",
        mode: Mode = "peer",
        connect: Connect = None,
        listen: Listen = None,
        zenoh_config: ZenohConfigFile = None,
        cfg: ZenohOverride = None,
    ) -> None:
        """Record camera frames, telemetry, missions, rule sets, assessments and proposals (codec bytes, bounded)."""
        from nsl_eval.replay import MANIFEST, RecordingWriter, record_bus, record_pipeline

        if (folder / MANIFEST).exists() and not force:
            raise fail(f"{folder} already holds a recording; pass --force to overwrite it")
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise fail(f"cannot create {folder}: {e.strerror or e}") from None
        max_bytes = int(max_mb * 2**20)
        if scenario is not None:
            sel = parse_scenarios(scenario, single=True)
            h, w = parse_size(size)
            import nsl_sim
            from nsl_schemas import CameraFrame
            from nsl_schemas.messages import Attitude

            sc = nsl_sim.render_scenario(suite=sel.suite, index=sel.indices[0], run=0, frames=frames or 5, size=(h, w))
            msgs = [CameraFrame(vehicle=vehicle, frame_id=k, stamp_ns=k * 200_000_000, image=f.rgb,
                                intrinsics=f.intrinsics, altitude_m=float(f.altitude_m),
                                attitude=Attitude(roll=float(f.roll), pitch=float(f.pitch), yaw=float(f.yaw)),
                                source=f"{sel}/frame{k}") for k, f in enumerate(sc.frames)]
            with RecordingWriter(folder, vehicle=vehicle, max_bytes=max_bytes, source="inprocess") as wr:
                results = record_pipeline(msgs, wr)
            man = wr.close()
            last = results[-1].proposal if results else None
            typer.echo(f"recorded {len(results)} frames of {sel} in process to {folder} ({man['bytes']} bytes);"
                       f" last proposal: {last.status if last else '-'}"
                       + (f" region {last.region_id}" if last is not None and last.region_id is not None else ""))
            return
        from nsl_runtime.stage import stop_on_signals

        zopts = zenoh_options(mode, connect, listen, zenoh_config, cfg)
        typer.echo(f"recording nsl/{vehicle}/** to {folder}" + (f" for {duration:g} s" if duration else "")
                   + (f", {frames} frames" if frames else "") + "; Ctrl-C (or SIGTERM) ends it", err=True)
        with stop_on_signals() as stop:  # a stopped recorder still writes its manifest
            try:
                man = record_bus(zopts, vehicle, folder, duration_s=duration, max_frames=frames, max_bytes=max_bytes,
                                 stop=stop)
            except (ConnectionError, ValueError) as e:
                raise fail(str(e)) from None
        counts = ", ".join(f"{k} {v}" for k, v in sorted(man["records"].items())) or "nothing"
        dropped = f", {man['dropped']} dropped" if man.get("dropped") else ""
        typer.echo(f"recorded {counts} ({man['bytes']} bytes{', cut at --max-mb' if man['truncated'] else ''}"
                   f"{dropped}) to {folder}")
        if not man["records"].get("camera/frame"):
            raise fail(f"no camera frame arrived on nsl/{vehicle}/camera/frame (is the stack running, and are"
                       " --connect / --listen right?)")

    @group.command("run")
    def run(
        recording: Annotated[Path, typer.Argument(help="Recording folder (`nsl replay record`)")],
        rules: Annotated[Path | None, typer.Option("--rules", help="Run this rule file on every frame instead of the"
                                                   " recorded rule sets (a what-if)")] = None,
        missions: Annotated[Path | None, typer.Option("--missions", help="Ranker YAML the live ranker ran with"
                                                      " (default: the shipped missions.yaml)")] = None,
        show: Annotated[int, typer.Option("--show", min=0, help="Differences to print (all are in --json)")] = 20,
        hosted: Annotated[bool, typer.Option("--hosted", help="The live segmenter and PSSG ran in one process"
                                             " (`nsl stage host`): labels passed without the wire")] = False,
        json_out: JsonOut = None,
    ) -> None:
        """Re-run RECORDING's inputs through the cores; print every decision that differs (exit 1 if any)."""
        from nsl_eval.replay import ReplayError, replay

        check_json_out(json_out)
        out = say(json_out)
        if not recording.is_dir():
            raise fail(f"recording {recording} is not a folder")
        for p, what in ((rules, "--rules"), (missions, "--missions")):
            if p is not None and not p.is_file():
                raise fail(f"{what} {p} does not exist")
        ranker_config = None
        if missions is not None:
            from nsl_ranker import ConfigError, RankerConfig

            try:
                ranker_config = RankerConfig.load(missions)
            except (ConfigError, OSError) as e:
                raise fail(f"--missions {missions}: {e}") from None
        try:
            rep = replay(recording, rules=rules, ranker_config=ranker_config, hosted=hosted)
        except ReplayError as e:
            raise fail(str(e)) from None
        # the proposals first: a changed landing decision matters more than the verdicts behind it
        for d in sorted(rep.differences, key=lambda d: (d.what != "proposal", d.frame_id))[:show]:
            out(f"  {d.format()}")
        if len(rep.differences) > show:
            out(f"  ... {len(rep.differences) - show} more (all in --json)")
        for n in rep.notes:
            out(f"note: {n}")
        out(rep.summary())
        write_json(rep.to_json(), json_out)
        if not rep.ok:
            raise typer.Exit(1)

    app.add_typer(group, name="replay")
