"""`nsl fleet sim|bandwidth`: simulated vehicles into one ground station, and what the ground link carries."""

from __future__ import annotations

from typing import Annotated

import typer

from ..options import JsonOut, check_json_out, fail, say, write_json

__all__ = ["register", "vehicle_rows"]

fleet_app = typer.Typer(help="Simulated vehicles through one Zenoh router: the fleet overview and the ground link.",
                        no_args_is_help=True)

Perception = Annotated[str, typer.Option("--perception", help="How the recorded frames were segmented: model (the INT8 segmenter) or gt")]
Frames = Annotated[int, typer.Option("--frames", min=1, max=50, help="Pipeline frames recorded once and replayed")]
Endpoint = Annotated[str | None, typer.Option("--listen", help="The router's endpoint, tcp/127.0.0.1:PORT (default: a free port)")]


def _recording(frames: int, perception: str, log):
    from nsl_eval.bench_fleet import record

    if perception not in ("model", "gt"):
        raise fail(f"--perception must be model or gt, got {perception!r}")
    log(f"recording {frames} frame(s) through the in-process pipeline ({perception} perception) ...")
    return record(frames, perception=perception)


def _check_endpoint(endpoint: str | None) -> None:
    if endpoint is not None and not endpoint.startswith("tcp/127.0.0.1:"):
        raise fail(f"--listen must be tcp/127.0.0.1:PORT (the simulation stays on loopback), got {endpoint!r}")


@fleet_app.command("sim")
def sim(
    vehicles: Annotated[int, typer.Option("--vehicles", min=1, max=64, help="Simulated vehicles")] = 10,
    rate: Annotated[float, typer.Option("--rate", min=0.1, max=50.0, help="Proposals per second per vehicle")] = 2.0,
    minutes: Annotated[float, typer.Option("--minutes", min=0.01, help="Length of the run")] = 10.0,
    frames: Frames = 5, perception: Perception = "model", listen: Endpoint = None,
    save: Annotated[str | None, typer.Option("--save", help="Also record the ground station's Rerun view to this .rrd")] = None,
    show: Annotated[bool, typer.Option("--show", help="Show the ground station's terminal view (the fleet overview, "
                                       "worst vehicle first, and its details) while it runs")] = False,
    json_out: JsonOut = None,
) -> None:
    """N vehicles (each its own Zenoh client with every stage's liveliness and health) publish the light
    stream at RATE Hz through one router into one ground station (its own process, terminal view);
    prints the fleet overview's proposal-to-display latency p50 / p95, the backlog and every vehicle's
    row, the worst first (down, gone quiet, errors, no site, holding, ok)."""
    check_json_out(json_out)
    _check_endpoint(listen)
    if save is not None and not save.endswith(".rrd"):
        raise fail(f"--save {save}: the recording file must end in .rrd")
    from nsl_eval.bench_fleet import fleet, table

    out = say(json_out)
    rec = _recording(frames, perception, lambda m: typer.echo(m, err=True))
    try:
        doc = fleet(rec, vehicles=vehicles, rate=rate, duration_s=minutes * 60.0, endpoint=listen, save=save,
                    show=show, log=lambda m: typer.echo(m, err=True))
    except RuntimeError as exc:
        raise fail(f"nsl fleet sim: {exc}", 1) from None
    out(table({"fleet": doc}))
    for line in vehicle_rows(doc):
        out(line)
    write_json(doc, json_out)


def vehicle_rows(doc: dict) -> list[str]:
    """One line per vehicle of a `nsl fleet sim` document, worst status first, a problem flagged `!`."""
    rows = doc["per_vehicle"]
    order = [v for v in doc.get("order", []) if v in rows] + [v for v in rows if v not in doc.get("order", [])]
    out = []
    for v in order:
        r = rows[v]
        status = r.get("status") or r.get("health") or "?"
        age = f" ({r['age_s']:.1f} s old at the end)" if r.get("age_s") is not None else ""
        out.append(f"{'!' if status not in ('ok', '?') else ' '} {v}: {status}, {r['shown']}/{r['sent']} proposals "
                   f"shown, stages {r.get('alive') or r.get('health')}, latest {r['decision']}{age}"
                   + (" (GONE QUIET)" if r.get("quiet") else ""))
    return out


@fleet_app.command("bandwidth")
def bandwidth(
    rate: Annotated[float, typer.Option("--rate", min=0.1, max=50.0, help="Frames per second of the vehicle")] = 5.0,
    seconds: Annotated[float, typer.Option("--seconds", min=1.0, help="Length of the measurement")] = 10.0,
    frames: Frames = 5, perception: Perception = "model", listen: Endpoint = None, json_out: JsonOut = None,
) -> None:
    """One simulated vehicle publishes every stream at RATE Hz; bytes per second per key as the ground
    station's default subscription (the light set) and `nsl ground view --raw` receive them."""
    check_json_out(json_out)
    _check_endpoint(listen)
    from nsl_eval.bench_fleet import bandwidth as measure
    from nsl_eval.bench_fleet import table

    rec = _recording(frames, perception, lambda m: typer.echo(m, err=True))
    doc = measure(rec, rate=rate, seconds=seconds, endpoint=listen)
    say(json_out)(table({"bandwidth": doc}))
    write_json(doc, json_out)


def register(app: typer.Typer) -> None:
    app.add_typer(fleet_app, name="fleet")
