"""`nsl secure provision`: credentials for a vehicle + ground pair (docs/SECURITY.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..options import Vehicle, fail

secure_app = typer.Typer(help="Credentials for the links that leave the vehicle (docs/SECURITY.md).",
                         no_args_is_help=True)


@secure_app.command("provision")
def provision(
    out: Annotated[Path | None, typer.Option(help="output directory (default: $NSL_SECRETS or ~/.config/nsl/secrets)")] = None,
    router_host: Annotated[list[str] | None, typer.Option("--router-host", help="address the router listens on and is reached at (repeatable; the first goes into the configs)")] = None,
    port: Annotated[int, typer.Option(help="the router's port")] = 7447,
    days: Annotated[int, typer.Option(min=1, help="certificate lifetime in days")] = 825,
    force: Annotated[bool, typer.Option(help="replace the credentials already in OUT")] = False,
    host: Annotated[list[str] | None, typer.Option("--host", help="STAGE,STAGE,...: one more stage host identity beyond the runs of adjacent stages issued anyway (repeatable)")] = None,
    vehicle: Vehicle = "uav0",
) -> None:
    """A CA, one certificate per stage, per stage host (its stages' rights, no more) and for the
    ground and router, their Zenoh configs (mutual TLS, access control) and a MAVLink 2 signing
    key; files 0600, directories 0700."""
    from nsl_runtime.provision import ProvisionError, default_secrets_dir
    from nsl_runtime.provision import provision as run

    target = out if out is not None else default_secrets_dir()
    try:
        result = run(target, vehicle=vehicle, router_hosts=router_host or ["127.0.0.1"], port=port, days=days,
                     force=force, stage_hosts=[_group(g) for g in host or []])
    except (ProvisionError, ValueError, OSError) as exc:
        raise fail(str(exc)) from None
    typer.echo(result.describe())
    typer.echo("next: copy vehicle/ to the drone and ground/ to the laptop (same path, or $NSL_SECRETS); "
               "set mavlink.key on the autopilot (docs/AUTOPILOTS.md#signing); keep ca/ offline")


@secure_app.command("host")
def host(
    stages: Annotated[list[str], typer.Argument(help="STAGE,STAGE,...: the stages of one host (`nsl stage host`), e.g. pssg,reasoner (several groups: several arguments)")],
    out: Annotated[Path | None, typer.Option(help="the provisioning (default: $NSL_SECRETS or ~/.config/nsl/secrets); needs its ca/")] = None,
    days: Annotated[int, typer.Option(min=1, help="certificate lifetime in days")] = 825,
) -> None:
    """Issue a stage host's identity from the CA of an existing provisioning: its stages' rights,
    no more; rewrites the routers' access control (restart the router to apply it)."""
    from nsl_runtime.provision import ProvisionError, add_hosts, default_secrets_dir

    target = out if out is not None else default_secrets_dir()
    try:
        result = add_hosts(target, [_group(g) for g in stages], days=days)
    except (ProvisionError, ValueError, OSError) as exc:
        raise fail(str(exc)) from None
    typer.echo(result.describe())
    typer.echo("next: copy the new host-*.pem/.key/.json5 and router.json5 to the drone (vehicle/), and ground/router.json5 "
               "where that router runs; restart the router")


def _group(text: str) -> list[str]:
    """`pssg,reasoner` (or `pssg+reasoner`, as a profile writes it) -> [pssg, reasoner]."""
    return [n.strip() for n in text.replace("+", ",").split(",") if n.strip()]


def register(app: typer.Typer) -> None:
    app.add_typer(secure_app, name="secure")
