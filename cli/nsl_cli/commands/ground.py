"""`nsl ground view`: the ground station (Rerun viewer, recording, browser, or terminal view)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import typer

__all__ = ["register"]

ground_app = typer.Typer(help="The ground station: watch every vehicle's pipeline live, or record it.",
                         no_args_is_help=True)


def _has_display() -> bool:
    return sys.platform in ("darwin", "win32") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


@ground_app.command("view")
def ground(
    vehicle: str = typer.Option("all", "--vehicle", "-v", help="Vehicle id to watch, or 'all' (every nsl/*/**)."),
    connect: list[str] = typer.Option([], "--connect", "-e", help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)."),
    listen: list[str] = typer.Option([], "--listen", "-l", help="Zenoh endpoint to listen on (repeatable)."),
    mode: str = typer.Option("peer", "--mode", help="Zenoh mode: peer or client."),
    zenoh_config_file: Path | None = typer.Option(None, "--zenoh-config", help="Zenoh JSON5 config file."),
    cfg: list[str] = typer.Option([], "--cfg", help="Zenoh config override KEY:JSON5_VALUE (repeatable)."),
    multicast_scouting: bool = typer.Option(False, "--multicast-scouting/--no-multicast-scouting",
                                            help="Zenoh multicast scouting (off: it does not work on loopback)."),
    save: Path | None = typer.Option(None, "--save", help="Record to this .rrd file."),
    spawn: bool = typer.Option(False, "--spawn", help="Spawn the native Rerun viewer."),
    serve: bool = typer.Option(False, "--serve", help="Serve the data over gRPC and the web viewer over HTTP."),
    headless: bool = typer.Option(False, "--headless", help="Terminal view: one screen redrawn in place (mission, rules, "
                                  "gateway, stages, the decision, why here and why not the runners-up, changes; "
                                  "the fleet first, worst first); piped: one line per change."),
    raw: bool = typer.Option(False, "--raw", help="Subscribe to every stream (frames, labels, graphs, full assessments: "
                             "MB/s per vehicle) instead of the light downlink set (proposals, digests, thumbnails, status)."),
    mission: bool = typer.Option(False, "--mission", help="Mission console on stdin (set / hold / resume / abort / "
                                 "show / why / why-not, acknowledged by the ranker); needs --vehicle V."),
    max_frames: int | None = typer.Option(None, "--max-frames", min=1, help="End after proposals for N frames."),
    duration: float | None = typer.Option(None, "--duration", min=0.001, help="End after S seconds."),
    viewer_port: int = typer.Option(9876, "--viewer-port", help="gRPC port of the spawned viewer."),
    grpc_port: int = typer.Option(9877, "--grpc-port", help="gRPC port served with --serve."),
    web_port: int = typer.Option(9090, "--web-port", help="HTTP port of the web viewer with --serve."),
    bind: str = typer.Option("127.0.0.1", "--bind", help="Address the --serve gRPC server binds (0.0.0.0: other machines too)."),
    open_browser: bool = typer.Option(False, "--open-browser", help="With --serve: open the web viewer in a browser."),
    jpeg: int | None = typer.Option(None, "--jpeg", min=1, max=100, help="JPEG-compress camera images at this quality."),
    thumbnail: int | None = typer.Option(None, "--thumbnail", min=0, help="Thumbnail mode: images and segmentation at most PX wide "
                                         "(default with --serve/--spawn: 320; 0 for full size)."),
    max_rate: float | None = typer.Option(None, "--max-rate", min=0.0, help="At most HZ frames a second per vehicle to Rerun, "
                                          "the rest counted as thinned (default with --serve/--spawn: 2; 0: all)."),
    server_memory: str = typer.Option("256MiB", "--server-memory-limit", help="What the --serve gRPC server buffers for late viewers."),
    relation_floor: float = typer.Option(0.5, "--relation-floor", min=0.0, max=1.0, help="Draw PSSG relations with p >= this."),
    health_period: float = typer.Option(1.0, "--health-period", min=0.05, help="Seconds between health queries."),
    top_reasons: int = typer.Option(4, "--top-reasons", min=0, help="The proposal's reasons the terminal view shows "
                                    "until the ranker's why answer came."),
    strict: bool = typer.Option(False, "--strict", hidden=True, help="Raise on Rerun errors (tests)."),
    verbose: bool = typer.Option(False, "--verbose", help="Log at INFO level."),
) -> None:
    """Watch the pipeline of every vehicle (or one) live: camera, segmentation, PSSG, verdicts,
    proofs behind the chosen site, stage latencies. Without --save/--spawn/--serve/--headless it
    spawns the viewer when a display is available, else runs the terminal view."""
    import logging

    from nsl_groundstation.app import LIVE_MAX_RATE_HZ, LIVE_THUMBNAIL_PX, GroundConfig, main
    from nsl_groundstation.recorder import Outputs
    from nsl_groundstation.translate import TranslateConfig
    from nsl_runtime import ZenohOptions
    from nsl_runtime.stage import stop_on_signals

    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if mode not in ("peer", "client"):
        typer.echo(f"error: --mode must be peer or client, got {mode!r}", err=True)
        raise typer.Exit(2)
    if mission and vehicle == "all":
        typer.echo("error: --mission needs one vehicle: --vehicle V", err=True)
        raise typer.Exit(2)
    if save is not None and save.suffix != ".rrd":
        typer.echo(f"error: --save {save}: the recording file must end in .rrd", err=True)
        raise typer.Exit(2)
    if not (save or spawn or serve or headless):
        if _has_display():
            spawn = True
        else:
            headless = True
            typer.echo("no display found: running the terminal view (pass --save F.rrd, --serve or --spawn for Rerun)", err=True)
    if spawn and not _has_display():
        typer.echo("warning: --spawn without a display (DISPLAY / WAYLAND_DISPLAY unset): the viewer may not start; "
                   "--serve or --save work without one", err=True)
    zopts = ZenohOptions(mode=mode, connect=list(connect), listen=list(listen), config_file=zenoh_config_file,
                         multicast_scouting=multicast_scouting, overrides=list(cfg))
    try:
        config = GroundConfig(
            vehicle=vehicle,
            outputs=Outputs(save=save, spawn=spawn, viewer_port=viewer_port, serve=serve, grpc_port=grpc_port,
                            web_port=web_port, bind=bind, open_browser=open_browser, server_memory_limit=server_memory),
            headless=headless, raw=raw, mission_console=mission, max_frames=max_frames, duration_s=duration, health_period_s=health_period,
            strict=strict, top_reasons=top_reasons,
            # A live viewer stays within a second of live only at a bounded rate (docs/DESIGN.md#ground-station).
            max_rate_hz=max_rate if max_rate is not None else (LIVE_MAX_RATE_HZ if spawn or serve else None),
            translate=TranslateConfig(relation_floor=relation_floor, jpeg_quality=jpeg, thumbnail_width=(
                (thumbnail or None) if thumbnail is not None else (LIVE_THUMBNAIL_PX if spawn or serve else None))),
        )
        with stop_on_signals() as stop:
            main(config, zopts, stop)
    except (ValueError, OSError) as exc:
        typer.echo(f"error: nsl ground view: {exc}", err=True)
        raise typer.Exit(2) from None


def register(app: typer.Typer) -> None:
    app.add_typer(ground_app, name="ground")
