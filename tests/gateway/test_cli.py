"""`nsl stage run gateway`: a short real run, and user errors that end in a message and exit 2, never a traceback."""

from __future__ import annotations

import socket
import subprocess
import sys

import pytest
from nsl_cli.main import app
from typer.testing import CliRunner

from .conftest import Peer, free_port

pytestmark = pytest.mark.timeout(60)
runner = CliRunner()


def test_short_run_sends_heartbeats_and_reports() -> None:
    gcs = Peer(None)  # listens where the gateway sends
    try:
        res = runner.invoke(app, ["stage", "run", "gateway", "--mavlink", f"udpout:127.0.0.1:{gcs.port}", "--require", "",
                                  "--duration", "1.2", "--listen", f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}",
                                  "--log-level", "warning"])
        assert res.exit_code == 0, res.output
        assert "gateway: holding (no_proposal" in res.output and "HEARTBEAT" in res.output
        gcs.drain()
        hbs = gcs.of_type("HEARTBEAT")
        assert hbs and hbs[0].type == 18 and hbs[0].get_srcComponent() == 191
        assert gcs.of_type("STATUSTEXT")[0].text == "NSL hold: no proposal received"
    finally:
        gcs.close()


def test_run_gateway_is_the_same_command() -> None:
    res = runner.invoke(app, ["stage", "run", "gateway", "--help"])
    assert res.exit_code == 0 and "--mavlink" in res.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--mavlink", "udp:nowhere"], "--mavlink: MAVLink URL 'udp:nowhere'"),
        (["--mavlink", "udpout:127.0.0.1:14550", "--autopilot", "inav"], "--autopilot must be"),
        (["--mavlink", "udpout:127.0.0.1:14550", "--signing-key", "/nonexistent/key"], "cannot read signing key file"),
        (["--mavlink", "udpout:127.0.0.1:14550", "--allow-unsigned"], "only makes sense with --signing-key"),
        (["--mavlink", "udpout:127.0.0.1:14550", "--require", "camera,lidar"], "unknown required stages"),
        (["--mavlink", "udpout:127.0.0.1:14550", "--ttl", "0"], "ttl_s must be positive"),
        (["--mavlink", "udpout:127.0.0.1:14550", "--sysid", "0"], "system / component ids must be 1..255"),
        (["--mavlink", "/dev/ttyACM0,57600"], "leaves this machine and no --signing-key was given"),
        (["--mavlink", "udpout:10.0.0.9:14550"], "leaves this machine and no --signing-key was given"),
        (["--mavlink", "udpout:127.0.0.1:14550", "--mode", "mesh"], "--mode must be"),
    ],
)
def test_user_errors_exit_2_with_a_message(args: list[str], message: str) -> None:
    res = runner.invoke(app, ["stage", "run", "gateway", *args])
    assert res.exit_code == 2, res.output
    assert message in res.output
    assert "Traceback" not in res.output


def test_a_missing_autopilot_port_is_waited_for_not_a_user_error() -> None:
    # exit 75 (EX_TEMPFAIL): the supervisor retries with back-off until the autopilot's port appears
    res = runner.invoke(app, ["stage", "run", "gateway", "--mavlink", "/dev/nonexistent-serial-port,57600",
                              "--insecure-no-signing"])
    assert res.exit_code == 75, res.output
    assert "--mavlink /dev/nonexistent-serial-port,57600: cannot open" in res.output
    assert "Traceback" not in res.output


def test_help_is_fast_and_does_not_import_pymavlink() -> None:
    code = "import sys; from nsl_cli.main import app; assert 'pymavlink' not in sys.modules and 'nsl_gateway' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True, timeout=30)
