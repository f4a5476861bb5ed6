"""`nsl stage run STAGE`: one pipeline stage as its own process on Zenoh (what `nsl stack up` starts)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..options import (
    Connect,
    Listen,
    LogLevel,
    Mode,
    Vehicle,
    ZenohConfigFile,
    ZenohOverride,
    fail,
    setup_logging,
    zenoh_options,
)

stage_app = typer.Typer(help="One pipeline stage as its own process on Zenoh.", no_args_is_help=True)
run_app = typer.Typer(help="Run one pipeline stage as a Zenoh service (Ctrl-C stops it).", no_args_is_help=True)
stage_app.add_typer(run_app, name="run")


def _serve(stage_factory, vehicle: str, zopts, log_level: str, replica: str | None = None) -> None:
    """`replica`: run as one replica of the stage ('' = default id), sharing its input (nsl_runtime.replica)."""
    from nsl_runtime import run_stage
    from nsl_runtime.stage import stop_on_signals

    setup_logging(log_level)
    try:
        stage = stage_factory()
    except (ValueError, FileNotFoundError) as exc:  # bad config / missing model / bad rule file
        raise fail(str(exc)) from None
    except Exception as exc:  # building a stage only reads its inputs: a restart would fail the same way
        raise fail(f"cannot set up the stage: {type(exc).__name__}: {exc}") from None
    _wire(stage, vehicle)
    if replica is not None:
        from nsl_runtime.replica import replicate

        try:
            stage = replicate(stage, replica or None)
        except ValueError as exc:
            raise fail(f"--replica-id: {exc}") from None
    with stop_on_signals() as stop:
        try:
            run_stage(stage, vehicle, zopts, stop)
        except ValueError as exc:  # bad zenoh config
            raise fail(str(exc)) from None


@run_app.command("camera")
def camera(
    source: Annotated[str, typer.Option(help="sim://SUITE/INDEX[?run=R], image folder, image/video file, frames file (.npz, as nsl bench run renders), or camera index")] = "sim://sil/0",
    fps: Annotated[float, typer.Option(help="frames per second (0 = as fast as possible)")] = 5.0,
    lockstep: Annotated[bool, typer.Option(help="send the next frame once the ranker answered the last")] = False,
    loop: Annotated[bool, typer.Option(help="restart the source at its end")] = False,
    max_frames: Annotated[int | None, typer.Option(help="stop after this many frames")] = None,
    hfov: Annotated[float, typer.Option(help="horizontal field of view (deg) for uncalibrated sources")] = 78.0,
    altitude: Annotated[float | None, typer.Option(help="altitude above ground (m) if no telemetry")] = None,
    wait_for: Annotated[list[str] | None, typer.Option(help="stage whose liveliness to await before sending (repeatable)")] = None,
    lockstep_timeout: Annotated[float, typer.Option(help="with --lockstep, send the next frame anyway after this many seconds (0 = never)")] = 30.0,
    thumbnail_hz: Annotated[float, typer.Option(min=0.0, help="at most this many JPEG thumbnails a second on nsl/{v}/camera/thumbnail, the ground link's light stream (0 = none)")] = 5.0,
    vehicle: Vehicle = "uav0", mode: Mode = "peer", connect: Connect = None, listen: Listen = None,
    zenoh_config: ZenohConfigFile = None, cfg: ZenohOverride = None, log_level: LogLevel = "info",
) -> None:
    """Publish frames on nsl/{v}/camera/frame."""
    from nsl_camera.service import CameraConfig, camera_stage

    conf = CameraConfig(source=source, fps=fps, lockstep=lockstep, loop=loop, max_frames=max_frames,
                        hfov_deg=hfov, altitude_m=altitude, wait_for=list(wait_for or []),
                        lockstep_timeout_s=lockstep_timeout, thumbnail_hz=thumbnail_hz)
    if not source.startswith("sim://"):  # a sim source is checked when the scenario renders
        _validate_source(source)
    _serve(lambda: camera_stage(conf), vehicle, zenoh_options(mode, connect, listen, zenoh_config, cfg), log_level)


@run_app.command("segmenter")
def segmenter(
    model: Annotated[str | None, typer.Option(help="ONNX model (default: the shipped INT8 SegFormer-B0)")] = None,
    threads: Annotated[int, typer.Option(min=1, help="ONNX Runtime intra-op threads")] = 1,
    replica: Annotated[bool, typer.Option("--replica", help="one of several segmenters sharing the frames (each frame to one)")] = False,
    replica_id: Annotated[str | None, typer.Option(help="with --replica, this replica's id (default HOST-PID)")] = None,
    vehicle: Vehicle = "uav0", mode: Mode = "peer", connect: Connect = None, listen: Listen = None,
    zenoh_config: ZenohConfigFile = None, cfg: ZenohOverride = None, log_level: LogLevel = "info",
) -> None:
    """Segment frames: camera/frame -> segmenter/labels."""
    from nsl_segmenter.service import segmenter_stage

    if replica_id is not None and not replica:
        raise fail("--replica-id only makes sense with --replica")
    _serve(lambda: segmenter_stage(vehicle, model, threads), vehicle,
           zenoh_options(mode, connect, listen, zenoh_config, cfg), log_level, replica=(replica_id or "") if replica else None)


@run_app.command("pssg")
def pssg(
    vehicle: Vehicle = "uav0", mode: Mode = "peer", connect: Connect = None, listen: Listen = None,
    zenoh_config: ZenohConfigFile = None, cfg: ZenohOverride = None, log_level: LogLevel = "info",
) -> None:
    """Build scene graphs: segmenter/labels -> pssg/graph."""
    from nsl_pssg.service import pssg_stage

    _serve(lambda: pssg_stage(vehicle), vehicle, zenoh_options(mode, connect, listen, zenoh_config, cfg), log_level)


@run_app.command("reasoner")
def reasoner(
    rules: Annotated[str | None, typer.Option(help="Scallop rule file (default: the shipped landing.scl)")] = None,
    provenance: Annotated[str, typer.Option(help="unit, minmaxprob, addmultprob or topkproofs")] = "topkproofs",
    k: Annotated[int, typer.Option(min=1, help="proofs kept per tuple under topkproofs")] = 3,
    vehicle: Vehicle = "uav0", mode: Mode = "peer", connect: Connect = None, listen: Listen = None,
    zenoh_config: ZenohConfigFile = None, cfg: ZenohOverride = None, log_level: LogLevel = "info",
) -> None:
    """Infer hazard / safe with proofs: pssg/graph -> reasoner/assessment."""
    from nsl_engine.errors import ReasonerError
    from nsl_reasoner.bridge import Reasoner
    from nsl_reasoner.service import reasoner_stage

    def build():
        kwargs = {"provenance": provenance, "k": k}
        if rules:
            kwargs["rules"] = rules
        try:
            return reasoner_stage(vehicle, Reasoner(**kwargs))
        except ReasonerError as exc:
            raise ValueError(f"--rules {rules or 'landing.scl'}: {exc}") from None

    _serve(build, vehicle, zenoh_options(mode, connect, listen, zenoh_config, cfg), log_level)


@run_app.command("ranker")
def ranker(
    missions: Annotated[str | None, typer.Option(help="missions YAML (default: the shipped missions.yaml)")] = None,
    mission: Annotated[str | None, typer.Option(help="initial mission: safe, emergency or rescue")] = None,
    downlink: Annotated[bool, typer.Option("--downlink/--no-downlink", help="publish each frame's digest on nsl/{v}/ranker/digest (the ground link's light stream)")] = True,
    vehicle: Vehicle = "uav0", mode: Mode = "peer", connect: Connect = None, listen: Listen = None,
    zenoh_config: ZenohConfigFile = None, cfg: ZenohOverride = None, log_level: LogLevel = "info",
) -> None:
    """Validate over frames and pick a touchdown point: reasoner/assessment -> ranker/proposal."""
    from nsl_ranker import RankerConfig
    from nsl_ranker.service import ranker_stage

    _serve(lambda: ranker_stage(vehicle, RankerConfig.load(missions) if missions else None, mission, downlink=downlink), vehicle,
           zenoh_options(mode, connect, listen, zenoh_config, cfg), log_level)


@stage_app.command("host")
def host(
    stages: Annotated[str, typer.Argument(help="comma-separated stages for this process, from the pipeline definition's in-process ones (segmenter, pssg, ...; each with its defaults)")],
    vehicle: Vehicle = "uav0", mode: Mode = "peer", connect: Connect = None, listen: Listen = None,
    zenoh_config: ZenohConfigFile = None, cfg: ZenohOverride = None, log_level: LogLevel = "info",
) -> None:
    """Several stages in one process over one Zenoh session: in-process delivery between them, the same keys for everyone else."""
    from nsl_schemas.dataflow import pipeline

    hostable = pipeline().inprocess  # the stage cores nsl_pipeline composes: each builds from its defaults
    names = [n.strip() for n in stages.split(",") if n.strip()]
    unknown = [n for n in names if n not in hostable]
    if not names or unknown:
        raise fail(f"stage host: {unknown[0] if unknown else stages!r} is not a stage it can host; choose from {', '.join(hostable)}")
    if len(set(names)) != len(names):
        raise fail(f"stage host: a stage is named twice in {stages!r}")

    def factory(name: str):
        if name == "segmenter":
            from nsl_segmenter.service import segmenter_stage

            return segmenter_stage(vehicle)
        if name == "pssg":
            from nsl_pssg.service import pssg_stage

            return pssg_stage(vehicle)
        if name == "reasoner":
            from nsl_reasoner.service import reasoner_stage

            return reasoner_stage(vehicle)
        if name == "ranker":
            from nsl_ranker.service import ranker_stage

            return ranker_stage(vehicle)
        raise ValueError(f"no stage host factory for the in-process stage {name!r} (add one here)")

    from nsl_runtime.stage import stop_on_signals
    from nsl_runtime.stagehost import run_host

    setup_logging(log_level)
    built = []
    for name in names:
        try:
            built.append(factory(name))
        except (ValueError, FileNotFoundError) as exc:
            raise fail(f"stage {name}: {exc}") from None
        except Exception as exc:  # building a stage only reads its inputs: a restart would fail the same way
            raise fail(f"stage {name}: cannot set up the stage: {type(exc).__name__}: {exc}") from None
        _wire(built[-1], vehicle)
    zopts = zenoh_options(mode, connect, listen, zenoh_config, cfg)
    with stop_on_signals() as stop:
        try:
            run_host(built, vehicle, zopts, stop)
        except ValueError as exc:  # bad zenoh config
            raise fail(str(exc)) from None


def _required_by_gateway() -> str:
    from nsl_schemas.dataflow import pipeline

    return ",".join(pipeline().requires("gateway"))


@run_app.command("gateway")
def gateway(
    mavlink: Annotated[str, typer.Option("--mavlink", help="pymavlink connection: udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT or /dev/ttyACM0,57600")],
    autopilot: Annotated[str, typer.Option(help="LANDING_TARGET frame convention: auto (from the autopilot's HEARTBEAT), px4 or ardupilot")] = "auto",
    rate: Annotated[float, typer.Option(help="LANDING_TARGET rate (Hz) while a valid proposal exists")] = 10.0,
    ttl: Annotated[float, typer.Option(help="never forward a proposal longer than this after it was produced (s)")] = 1.0,
    max_clock_skew: Annotated[float, typer.Option(help="refuse a proposal stamped more than this ahead of the gateway's clock (s)")] = 0.5,
    require: Annotated[str | None, typer.Option(help="comma-separated stages whose liveliness is required ('' for none; default: the pipeline definition's)")] = None,
    sysid: Annotated[int, typer.Option(help="MAVLink system id (normally the autopilot's)")] = 1,
    compid: Annotated[int, typer.Option(help="MAVLink component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)")] = 191,
    signing_key: Annotated[Path | None, typer.Option(help="MAVLink 2 signing key file: 64 hex digits, 32 raw bytes, or a passphrase (as MAVProxy's 'signing key')")] = None,
    allow_unsigned: Annotated[bool, typer.Option(help="with --signing-key, still accept unsigned incoming messages")] = False,
    insecure_no_signing: Annotated[bool, typer.Option("--insecure-no-signing", help="run unsigned on a link that leaves this machine (logged as INSECURE)")] = False,
    telemetry_rate: Annotated[float, typer.Option(help="max rate (Hz) of nsl/{v}/vehicle/telemetry, also requested from the autopilot")] = 10.0,
    request_streams: Annotated[bool, typer.Option(help="ask the autopilot (SET_MESSAGE_INTERVAL) for the telemetry it needs")] = True,
    duration: Annotated[float | None, typer.Option(help="stop after this many seconds (smoke runs)")] = None,
    vehicle: Vehicle = "uav0", mode: Mode = "peer", connect: Connect = None, listen: Listen = None,
    zenoh_config: ZenohConfigFile = None, cfg: ZenohOverride = None, log_level: LogLevel = "info",
) -> None:
    """Forward landing proposals to the autopilot as LANDING_TARGET; publish nsl/{v}/gateway/status and telemetry."""
    from nsl_gateway.core import GatewayConfig
    from nsl_gateway.link import MavlinkUrlError, parse_mavlink_url
    from nsl_gateway.service import GatewayServiceConfig, open_link, run_gateway
    from nsl_gateway.signing import signing_policy
    from nsl_runtime.stage import stop_on_signals

    setup_logging(log_level)
    if autopilot not in ("auto", "px4", "ardupilot"):
        raise fail(f"--autopilot must be auto, px4 or ardupilot; got {autopilot!r}")
    try:
        parse_mavlink_url(mavlink)
    except MavlinkUrlError as exc:
        raise fail(f"--mavlink: {exc}") from None
    if allow_unsigned and signing_key is None:
        raise fail("--allow-unsigned only makes sense with --signing-key")
    try:  # signed whenever a key is given; no key beyond loopback only with --insecure-no-signing
        key = signing_policy(mavlink, signing_key, insecure_no_signing).key
    except ValueError as exc:
        raise fail(str(exc)) from None
    if require is None:
        require = _required_by_gateway()
    stages = tuple(s.strip() for s in require.split(",") if s.strip())
    try:
        gcfg = GatewayConfig(vehicle=vehicle, ttl_s=ttl, target_rate_hz=rate, required_stages=stages,
                             autopilot=autopilot, max_clock_skew_s=max_clock_skew)  # type: ignore[arg-type]
        conf = GatewayServiceConfig(mavlink=mavlink, gateway=gcfg, source_system=sysid, source_component=compid,
                                    signing_key=key, allow_unsigned=allow_unsigned, telemetry_rate_hz=telemetry_rate,
                                    request_streams=request_streams, duration_s=duration)
        if not telemetry_rate > 0:
            raise ValueError(f"--telemetry-rate must be positive, got {telemetry_rate}")
    except ValueError as exc:
        raise fail(str(exc)) from None
    zopts = zenoh_options(mode, connect, listen, zenoh_config, cfg)
    # A serial device or TCP autopilot that is not there (yet) exits UNAVAILABLE: the supervisor waits for it.
    device = parse_mavlink_url(mavlink)[1] is not None or mavlink.strip().startswith("tcp:")
    try:
        link = open_link(conf)
    except ValueError as exc:
        raise fail(f"--mavlink {mavlink}: cannot open: {exc}") from None
    except OSError as exc:
        raise fail(f"--mavlink {mavlink}: cannot open: {exc}", _unavailable() if device else 2) from None
    except Exception as exc:  # pyserial's SerialException and friends are not all OSErrors
        raise fail(f"--mavlink {mavlink}: cannot open: {type(exc).__name__}: {exc}",
                   _unavailable() if device else 2) from None
    with stop_on_signals() as stop:
        try:
            summary = run_gateway(conf, zopts, stop, link=link)
        except ValueError as exc:  # bad zenoh config
            raise fail(str(exc)) from None
    c = summary.link
    typer.echo(f"gateway: {summary.state} ({summary.reason}); autopilot {summary.autopilot}; "
               f"sent {summary.targets_sent} LANDING_TARGET, {summary.heartbeats_sent} HEARTBEAT, "
               f"{summary.statustexts_sent} STATUSTEXT; received {c.received}, malformed {c.malformed}, "
               f"unsigned rejected {c.rejected_unsigned}, bad signature {c.bad_signature}, ignored {c.ignored}")


def _wire(stage, vehicle: str) -> None:
    """Holds the stage's code to the pipeline definition and takes its queue length from there."""
    from nsl_schemas.dataflow import pipeline

    flow = pipeline()
    d = flow.stage(stage.name)
    if stage.input_key is not None:
        want_in, want_out = d.input_key(vehicle), d.output_keys(vehicle)
        if stage.input_key != want_in or (stage.output_key is not None and stage.output_key not in want_out):
            raise fail(f"stage {stage.name} reads {stage.input_key} and writes {stage.output_key}, but {flow.path} "
                       f"says {want_in} -> {', '.join(want_out)}", 1)
        stage.queue_len = d.queue


def _validate_source(source: str) -> None:
    from nsl_camera import SourceError, open_source

    try:
        open_source(source)
    except SourceError as exc:
        # A camera index or device that is not there (yet) exits UNAVAILABLE: the supervisor waits for it.
        device = source.isdigit() or source.startswith("/dev/")
        raise fail(str(exc), _unavailable() if device else 2) from None


def _unavailable() -> int:
    from nsl_runtime.supervisor import UNAVAILABLE

    return UNAVAILABLE


def register(app: typer.Typer) -> None:
    app.add_typer(stage_app, name="stage")
