"""`nsl stack up|demo|router`: several stages at once as supervised processes, and a Zenoh router."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..options import Connect, Listen, LogLevel, ZenohConfigFile, ZenohOverride, fail, setup_logging, zenoh_options

stack_app = typer.Typer(help="Several stages at once: a deployment profile, the demo, a Zenoh router.",
                        no_args_is_help=True)


@stack_app.command("up")
def up(
    profile: Annotated[str, typer.Option("--profile", "-p", help="all, edge, ground, or a profile YAML file")] = "all",
    only: Annotated[list[str] | None, typer.Option("--only", help="start only these stages (repeatable)")] = None,
    port_offset: Annotated[int | None, typer.Option(help="add this to every port of the profile (a second deployment on this host)")] = None,
    set_: Annotated[list[str] | None, typer.Option("--set", help="NAME=VALUE: a variable of the profile (its vars:), e.g. camera=0, vehicle_addr=10.0.0.5; also NSL_NAME in the environment (repeatable)")] = None,
    log_level: LogLevel = "info",
) -> None:
    """Start a profile's stages as separate processes; restart crashed ones; Ctrl-C stops all."""
    from nsl_runtime.profiles import ProfileError, load_profile, parse_sets
    from nsl_runtime.stage import stop_on_signals
    from nsl_runtime.supervisor import Supervisor

    setup_logging(log_level)
    from nsl_schemas.dataflow import pipeline

    unknown = sorted(set(only or ()) - set(pipeline().start_order))
    if unknown:
        raise fail(f"--only {unknown[0]}: no such stage; known: {', '.join(pipeline().start_order)}")
    try:
        prof = load_profile(profile, sets=parse_sets(set_))
        if port_offset is not None:
            prof.port_offset = port_offset
        specs = prof.children(only=set(only) if only else None)
    except ProfileError as exc:
        raise fail(str(exc)) from None
    if not specs:
        raise fail(f"profile {prof.name} has none of the stages {only}")
    typer.echo("\n".join(describe(prof, only)))
    sup = Supervisor(specs, on_event=lambda text: typer.echo(f"[up] {text}"))
    with stop_on_signals() as stop:
        stop_thread_bridge(stop, sup)
        raise typer.Exit(sup.run())


@stack_app.command("demo")
def demo(
    source: Annotated[str, typer.Option(help="camera source; default a simulated SIL scenario")] = "sim://sil/12",
    frames: Annotated[int, typer.Option(min=1, help="frames to run")] = 10,
    save: Annotated[Path, typer.Option(help="Rerun recording the ground station writes")] = Path("out/demo.rrd"),
    log_level: Annotated[str, typer.Option(help="log level of the stages")] = "warning",
) -> None:
    """Start every stage (profile `all`), feed FRAMES frames, record the ground station's view."""
    from nsl_runtime.profiles import ProfileError, load_profile
    from nsl_runtime.stage import stop_on_signals
    from nsl_runtime.supervisor import Supervisor

    setup_logging(log_level)
    try:
        save.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise fail(f"cannot create {save.parent}: {exc}") from None
    try:
        prof = load_profile("all")
    except ProfileError as exc:
        raise fail(str(exc)) from None
    if source.startswith("sim://") and "frames=" not in source:
        source += ("&" if "?" in source else "?") + f"frames={frames}"  # one scenario sequence of that length
    from nsl_schemas.dataflow import pipeline

    # The camera waits for every other stage of the dataflow that the profile starts.
    in_profile = {s.name for s in prof.stages}
    stages = [s for s in pipeline().stage_names if s != "camera" and s in in_profile]
    extra = {
        "camera": ["--source", source, "--lockstep", "--max-frames", str(frames), "--no-loop",
                   *[a for s in stages for a in ("--wait-for", s)], "--log-level", log_level],
        # --duration is the safety net should a source end early or a stage never come up.
        "ground": ["--save", str(save), "--headless", "--max-frames", str(frames), "--duration", str(120 + 30 * frames)],
    }
    for s in stages:
        extra[s] = ["--log-level", log_level]
    specs = prof.children(extra=extra)
    for spec in specs:
        if spec.name == "ground":
            spec.ends_run = True
    typer.echo(f"demo: {len(specs)} processes on loopback (profile all), {frames} frames from {source}")
    sup = Supervisor(specs, on_event=lambda text: typer.echo(f"[demo] {text}", err=True))
    with stop_on_signals() as stop:
        stop_thread_bridge(stop, sup)
        code = sup.run()
    if save.exists():
        typer.echo(f"recording: {save}  (open it with: rerun {save})")
    raise typer.Exit(code)


@stack_app.command("show")
def show(
    vehicle: Annotated[str, typer.Option("--vehicle", help="Vehicle id the keys are shown for")] = "uav0",
    definition: Annotated[Path | None, typer.Option("--definition", help="Another pipeline definition to check and show")] = None,
) -> None:
    """The pipeline definition: stages in dataflow order with their keys, queues and liveliness needs."""
    from nsl_schemas.dataflow import DataflowError, load_dataflow

    try:
        flow = load_dataflow(definition)
        lines = [f"pipeline definition {flow.path}", f"start order: {' -> '.join(flow.start_order)}", ""]
        for st in flow.stages:
            inp = f"{st.input_key(vehicle)} (queue {st.queue})" if st.input else "-"
            lines.append(f"{st.name:<10} in  {inp}")
            lines.append(f"{'':<10} out {', '.join(st.output_keys(vehicle)) or '-'}")
            if st.reads:
                lines.append(f"{'':<10} reads {', '.join(st.read_keys(vehicle))}")
            if st.requires:
                lines.append(f"{'':<10} requires alive: {', '.join(st.requires)}")
            lines.append(f"{'':<10} started as: nsl {' '.join(st.run)}{'  (in-process core)' if st.inprocess else ''}")
        for p in flow.processes:
            lines.append(f"{p.name:<10} (process) started as: nsl {' '.join(p.run)}")
    except (DataflowError, ValueError) as exc:
        raise fail(str(exc)) from None
    typer.echo("\n".join(lines))


def describe(prof, only: list[str] | None = None) -> list[str]:
    """What `nsl stack up` prints first: the profile, its variables, how its links are protected,
    and where each stage runs (the router's line: every endpoint it listens on)."""
    lines = [f"profile {prof.name} ({prof.path}): vehicle {prof.vehicle}, zenoh {prof.mode}"
             + (f" via router {prof.endpoint(prof.router)}" if prof.mode == "client" else "")
             + (f", ports +{prof.port_offset}" if prof.port_offset else "")]
    for v in prof.variables:
        how = "default" if v.origin == "default" else f"from {v.origin}"
        lines.append(f"  var {v.name} = {v.value}  ({how}; --set {v.name}=... or {v.env})")
    lines.append(f"  security: {prof.security()}")
    for s in prof.stages:
        if only and s.name not in only:
            continue
        if s.name == "router":
            where = "listens on " + ", ".join(prof.router_endpoints())
        elif s.listen:
            where = f"listens on {prof.endpoint(s.listen)}"
        else:
            where = f"client of {prof.endpoint(prof.router)}" if prof.mode == "client" else "peer"
        lines.append(f"  {s.name:<10} {where}")
    return lines


def stop_thread_bridge(stop, sup) -> None:
    import threading

    threading.Thread(target=lambda: (stop.wait(), sup.stop.set()), daemon=True).start()


@stack_app.command("router")
def router(
    listen: Listen = None,
    connect: Connect = None,
    zenoh_config: ZenohConfigFile = None,
    cfg: ZenohOverride = None,
    log_level: LogLevel = "info",
) -> None:
    """Run a Zenoh router (Python API, mode "router"). For production use zenohd (deploy/README.md)."""
    from nsl_runtime import zenoh_config as build
    from nsl_runtime.stage import stop_on_signals
    from nsl_runtime.zconfig import endpoints, open_session, security_summary

    setup_logging(log_level)
    # Loopback unless told otherwise: a router on every interface must be asked for by address.
    default = [] if zenoh_config is not None else ["tcp/127.0.0.1:7447"]
    opts = zenoh_options("router", connect, listen or default, zenoh_config, cfg)
    try:
        conf = build(opts)
        session = open_session(conf)
    except ValueError as exc:
        raise fail(str(exc)) from None
    with stop_on_signals() as stop, session:
        typer.echo(f"zenoh router {session.zid()} listening on {', '.join(endpoints(conf, 'listen'))} "
                   f"({security_summary(conf)})")
        stop.wait()


def register(app: typer.Typer) -> None:
    app.add_typer(stack_app, name="stack")
