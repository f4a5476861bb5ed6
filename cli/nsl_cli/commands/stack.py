"""`nsl up` (start a deployment profile as supervised processes) and `nsl router`."""

from __future__ import annotations

from typing import Annotated

import typer

from ..options import Connect, Listen, LogLevel, ZenohConfigFile, ZenohOverride, fail, setup_logging, zenoh_options


def up(
    profile: Annotated[str, typer.Option("--profile", "-p", help="all, edge, ground, or a profile YAML file")] = "all",
    only: Annotated[list[str] | None, typer.Option("--only", help="start only these stages (repeatable)")] = None,
    log_level: LogLevel = "info",
) -> None:
    """Start a profile's stages as separate processes; restart crashed ones; Ctrl-C stops all."""
    from nsl_runtime.profiles import ProfileError, load_profile
    from nsl_runtime.stage import stop_on_signals
    from nsl_runtime.supervisor import Supervisor

    setup_logging(log_level)
    try:
        prof = load_profile(profile)
        specs = prof.children(only=set(only) if only else None)
    except ProfileError as exc:
        raise fail(str(exc)) from None
    if not specs:
        raise fail(f"profile {prof.name} has none of the stages {only}")
    typer.echo(f"profile {prof.name} ({prof.path}): vehicle {prof.vehicle}, zenoh {prof.mode}"
               + (f" via router {prof.router}" if prof.mode == "client" else ""))
    for s in prof.stages:
        if only and s.name not in only:
            continue
        where = s.listen or (f"client of {prof.router}" if prof.mode == "client" else "peer")
        typer.echo(f"  {s.name:<10} {where}")
    sup = Supervisor(specs, on_event=lambda text: typer.echo(f"[up] {text}"))
    with stop_on_signals() as stop:
        stop_thread_bridge(stop, sup)
        raise typer.Exit(sup.run())


def stop_thread_bridge(stop, sup) -> None:
    import threading

    threading.Thread(target=lambda: (stop.wait(), sup.stop.set()), daemon=True).start()


def router(
    listen: Listen = None,
    connect: Connect = None,
    zenoh_config: ZenohConfigFile = None,
    cfg: ZenohOverride = None,
    log_level: LogLevel = "info",
) -> None:
    """Run a Zenoh router (Python API, mode "router"). For production use zenohd (deploy/README.md)."""
    import zenoh
    from nsl_runtime import zenoh_config as build
    from nsl_runtime.stage import stop_on_signals

    setup_logging(log_level)
    opts = zenoh_options("router", connect, listen or ["tcp/0.0.0.0:7447"], zenoh_config, cfg)
    try:
        conf = build(opts)
    except ValueError as exc:
        raise fail(str(exc)) from None
    with stop_on_signals() as stop, zenoh.open(conf) as session:
        typer.echo(f"zenoh router {session.zid()} listening on {', '.join(opts.listen)}")
        stop.wait()


def register(app: typer.Typer) -> None:
    app.command("up")(up)
    app.command("router")(router)
