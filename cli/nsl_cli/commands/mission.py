"""`nsl mission set|hold|resume|abort|show`: the running ranker's mission (docs/DESIGN.md#ranking).

Every change is put on `nsl/{v}/mission` and waits for the ranker's acknowledgement
(`nsl_runtime.ranker_client`, which the ground station's console calls too). Exit 1 when the
ranker refused the change (it says why; the old mission keeps running), 2 when no ranker answered
or acknowledged within `--timeout`, or for a bad option.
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
    say,
    write_json,
    zenoh_options,
)

__all__ = ["register", "parse_pair", "describe_status"]

Timeout = Annotated[float, typer.Option("--timeout", help="Seconds to wait for the ranker's answer")]


def parse_pair(text: str | None, option: str, what: str) -> tuple[float, float] | None:
    """`A,B` -> (A, B) floats (finite); a bad value exits 2 naming the option."""
    import math

    if text is None:
        return None
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise fail(f"{option} must be {what}, e.g. 412,230; got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise fail(f"{option} must be finite numbers, got {text!r}")
    return a, b


def describe_status(st) -> list[str]:
    """Lines for a person about a MissionStatus: what runs, where the target is, where the vehicle is."""
    m = st.mission
    lines = [f"{st.vehicle}: mission {m.mode} {m.state} (seq {m.seq})"
             + (f", latest frame {st.latest_frame}" if st.latest_frame is not None else ", no frame ranked yet")]
    if m.target_ground_m is not None:
        n, e = m.target_ground_m
        where = f"; in the latest frame at ({st.target_px[0]:.0f}, {st.target_px[1]:.0f}) px" if st.target_px else \
            "; not in the latest frame's view"
        picked = f" (picked at ({m.target_px[0]:.0f}, {m.target_px[1]:.0f}) px)" if m.target_px is not None else ""
        lines.append(f"  target on the ground: N {n:+.1f} m, E {e:+.1f} m{picked}{where}")
    elif m.target_px is not None:
        lines.append(f"  target ({m.target_px[0]:.0f}, {m.target_px[1]:.0f}) px: waits for its frame")
    if st.vehicle_ground_m is not None:
        lines.append(f"  vehicle's nadir: N {st.vehicle_ground_m[0]:+.1f} m, E {st.vehicle_ground_m[1]:+.1f} m "
                     "(ground frame: origin where the ranker's track started, from region tracks)")
    return lines


def _status_doc(st) -> dict:
    import dataclasses

    d = dataclasses.asdict(st)
    d["schema"] = st.SCHEMA
    return d


def _run(action, vehicle: str, timeout: float, zopts, json_out: Path | None) -> None:
    """Opens a session, runs `action(session)` -> MissionStatus, prints it; maps failures to exit codes."""
    from nsl_runtime.ranker_client import RankerClientError
    from nsl_runtime.zconfig import Unreachable, open_session, zenoh_config

    if timeout <= 0:
        raise fail(f"--timeout must be > 0, got {timeout}")
    check_json_out(json_out)
    out = say(json_out)
    try:
        conf = zenoh_config(zopts)
        with open_session(conf) as session:
            status = action(session)
    except (ValueError, Unreachable) as exc:
        raise fail(str(exc)) from None
    except RankerClientError as exc:
        write_json({"vehicle": vehicle, "error": exc.kind, "message": str(exc)}, json_out)
        raise fail(str(exc), 1 if exc.kind == "refused" else 2) from None
    for line in describe_status(status):
        out(line)
    write_json(_status_doc(status), json_out)


def register(app: typer.Typer) -> None:
    mission = typer.Typer(help="The running ranker's mission: set, hold, resume, abort, show (acknowledged by the ranker).",
                          no_args_is_help=True)

    @mission.command("set")
    def set_(
        mode: Annotated[str, typer.Argument(help="safe, emergency or rescue")],
        target_px: Annotated[str | None, typer.Option("--target-px", help="X,Y image px in the latest frame (or --frame): "
                                                      "the emergency centre or rescue target, fixed on the ground")] = None,
        target_ground: Annotated[str | None, typer.Option("--target-ground", help="N,E metres in the ranker's ground "
                                                          "frame (as `nsl mission show` prints it)")] = None,
        frame: Annotated[int, typer.Option("--frame", help="frame id the --target-px refers to (-1: the latest)")] = -1,
        vehicle: Vehicle = "uav0",
        timeout: Timeout = 3.0,
        mode_z: Mode = "peer",
        connect: Connect = None,
        listen: Listen = None,
        zenoh_config: ZenohConfigFile = None,
        cfg: ZenohOverride = None,
        json_out: JsonOut = None,
    ) -> None:
        """Switch the mission (active); a target picked on the image becomes a point on the ground."""
        from nsl_runtime.ranker_client import set_mission

        if mode not in ("safe", "emergency", "rescue"):
            raise fail(f"mission must be safe, emergency or rescue; got {mode!r}")
        px = parse_pair(target_px, "--target-px", "X,Y in image px")
        ground = parse_pair(target_ground, "--target-ground", "N,E in metres")
        if px is not None and ground is not None:
            raise fail("give --target-px or --target-ground, not both")
        if (px is not None or ground is not None) and mode == "safe":
            raise fail("mission safe takes no target (emergency: its centre; rescue: the target)")
        zopts = zenoh_options(mode_z, connect, listen, zenoh_config, cfg)
        _run(lambda s: set_mission(s, vehicle, mode, target_px=px, target_ground_m=ground, frame_id=frame,
                                   timeout_s=timeout), vehicle, timeout, zopts, json_out)

    def _state_command(name: str, state: str, doc: str) -> None:
        def command(
            vehicle: Vehicle = "uav0",
            timeout: Timeout = 3.0,
            mode_z: Mode = "peer",
            connect: Connect = None,
            listen: Listen = None,
            zenoh_config: ZenohConfigFile = None,
            cfg: ZenohOverride = None,
            json_out: JsonOut = None,
        ) -> None:
            from nsl_runtime.ranker_client import change_state

            zopts = zenoh_options(mode_z, connect, listen, zenoh_config, cfg)
            _run(lambda s: change_state(s, vehicle, state, timeout_s=timeout), vehicle, timeout, zopts, json_out)

        command.__doc__ = doc
        mission.command(name)(command)

    _state_command("hold", "hold", "Hold: the ranker keeps ranking, its proposals say hold and the gateway sends no target.")
    _state_command("resume", "active", "Resume the held (or aborted) mission, its target where it was on the ground.")
    _state_command("abort", "aborted", "Abort: no targets, nothing chosen, until a mission is set or resumed.")

    @mission.command("show")
    def show(
        vehicle: Vehicle = "uav0",
        timeout: Timeout = 3.0,
        mode_z: Mode = "peer",
        connect: Connect = None,
        listen: Listen = None,
        zenoh_config: ZenohConfigFile = None,
        cfg: ZenohOverride = None,
        json_out: JsonOut = None,
    ) -> None:
        """What the ranker runs: mission, state, seq, the target on the ground and in the latest frame."""
        from nsl_runtime.ranker_client import mission_status

        zopts = zenoh_options(mode_z, connect, listen, zenoh_config, cfg)
        _run(lambda s: mission_status(s, vehicle, timeout), vehicle, timeout, zopts, json_out)

    @mission.command("console")
    def console(
        vehicle: Vehicle = "uav0",
        timeout: Timeout = 3.0,
        mode_z: Mode = "peer",
        connect: Connect = None,
        listen: Listen = None,
        zenoh_config: ZenohConfigFile = None,
        cfg: ZenohOverride = None,
    ) -> None:
        """The ground station's mission console on stdin: set / hold / resume / abort / show / why / why-not,
        one command per line (`help` lists them), until `quit` or end of input."""
        import sys

        from nsl_groundstation.mission import start_console
        from nsl_runtime.zconfig import Unreachable, open_session
        from nsl_runtime.zconfig import zenoh_config as build

        if timeout <= 0:
            raise fail(f"--timeout must be > 0, got {timeout}")
        zopts = zenoh_options(mode_z, connect, listen, zenoh_config, cfg)
        try:
            with open_session(build(zopts)) as session, \
                    start_console(session, vehicle, sys.stdin, typer.echo, timeout_s=timeout) as thread:
                thread.join()
        except (ValueError, Unreachable) as exc:
            raise fail(str(exc)) from None

    app.add_typer(mission, name="mission")
