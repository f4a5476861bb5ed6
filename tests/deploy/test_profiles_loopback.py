"""The shipped edge and ground profiles, unedited, as two `nsl stack up` runs on loopback.

As on two machines, they differ from the shipped files by one address: the vehicle's, 127.0.0.2
here (also loopback), given to both through NSL_VEHICLE_ADDR and to `nsl secure provision
--router-host`. The edge run starts the router on board (its stages reach it at 127.0.0.1, the
ground station at 127.0.0.2), a simulated camera and the gateway on a UDP autopilot port, which a
pymavlink endpoint here plays with the provisioned signing key (so what it decodes was signed by
the vehicle). The ground run is started first: it must wait for the vehicle's router, not
crash-loop. Then a proposal reaches the ground station, a LANDING_TARGET leaves the gateway, and
SIGINT stops both runs and every process they started.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from nsl_gateway.link import read_signing_key
from nsl_runtime.provision import provision

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]
VEHICLE_ADDR = "127.0.0.2"


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class Autopilot:
    """The autopilot's end of the gateway's UDP link: pymavlink's MAVLink 2 parser with the
    signing key, which drops unsigned or wrongly signed messages; it answers with heartbeats."""

    def __init__(self, key: bytes) -> None:
        from pymavlink.dialects.v20 import common as mavlink2

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.dest: tuple[str, int] | None = None
        self.mav = mavlink2.MAVLink(self, srcSystem=1, srcComponent=1)
        self.mav.robust_parsing = True
        self.mav.signing.secret_key = key
        self.mav.signing.sign_outgoing = True
        self.mav.signing.link_id = 1
        self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        self.received: list = []

    def write(self, buf: bytes) -> None:  # pymavlink's "file" protocol
        if self.dest is not None:
            self.sock.sendto(bytes(buf), self.dest)

    def pump(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                break
            self.dest = self.dest or addr
            self.received += [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        if self.dest is not None:
            self.mav.heartbeat_send(2, 3, 0, 0, 4, 3)  # MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA

    def targets(self) -> list:
        return [m for m in self.received if m.get_type() == "LANDING_TARGET"]


def _stack_up(profile: str, sets: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    argv = [sys.executable, "-m", "nsl_cli.main", "stack", "up", "--profile", profile, "--log-level", "warning"]
    argv += [w for s in sets for w in ("--set", s)]
    return subprocess.Popen(argv, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT)


def _cmdline(proc: psutil.Process) -> str:
    try:
        return " ".join(proc.cmdline())
    except psutil.Error:
        return f"pid {proc.pid}"


def _alive(proc: psutil.Process) -> bool:
    try:
        return proc.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def test_edge_and_ground_profiles_run_unedited_on_loopback(tmp_path: Path) -> None:
    secrets = tmp_path / "secrets"
    provision(secrets, router_hosts=[VEHICLE_ADDR])
    autopilot = Autopilot(read_signing_key(secrets / "vehicle" / "mavlink.key"))
    port = _free_port("127.0.0.1")  # the router's; the shipped 7447 may be taken on this host
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY") and not k.startswith("NSL_")}
    env.update(NSL_SECRETS=str(secrets), NSL_VEHICLE_ADDR=VEHICLE_ADDR)  # the one address, both profiles
    edge_log, ground_log = tmp_path / "edge.log", tmp_path / "ground.log"
    ground = _stack_up("ground", [f"port={port}"], env, ground_log)
    edge = _stack_up("edge", [f"port={port}", f"mavlink=udpout:127.0.0.1:{autopilot.port}"], env, edge_log)
    runs = [ground, edge]
    try:
        deadline = time.monotonic() + 150  # hang guard on a loaded machine, not a performance bound
        proposal = None
        while time.monotonic() < deadline and not (proposal and autopilot.targets()):
            autopilot.pump()
            proposal = proposal or re.search(r"uav0 frame \d+ \[[^]]+\] (LAND on|NO SAFE SITE)", ground_log.read_text())
            assert all(r.poll() is None for r in runs), edge_log.read_text()[-3000:] + ground_log.read_text()[-3000:]
            time.sleep(0.1)
        edge_text, ground_text = edge_log.read_text(), ground_log.read_text()
        assert proposal, f"no proposal reached the ground station:\n{ground_text[-3000:]}\n{edge_text[-3000:]}"
        target = autopilot.targets()[0]
        assert target._signed and target.get_srcComponent() == 191  # the vehicle's key; the onboard computer
    finally:
        started = {c: _cmdline(c) for r in runs if r.poll() is None for c in psutil.Process(r.pid).children(recursive=True)}
        for r in runs:
            if r.poll() is None:
                r.send_signal(signal.SIGINT)
        codes = []
        for r in runs:
            try:
                codes.append(r.wait(30))
            except subprocess.TimeoutExpired:
                r.kill()
                codes.append(None)
        autopilot.sock.close()
    edge_text, ground_text = edge_log.read_text(), ground_log.read_text()
    assert codes == [0, 0], f"exit codes {codes}\n{edge_text[-2000:]}\n{ground_text[-2000:]}"
    # The router line says what it listens on: loopback for the stages, the vehicle's address.
    assert f"router     listens on tls/127.0.0.1:{port}, tls/{VEHICLE_ADDR}:{port}" in edge_text
    assert f"ground     client of tls/{VEHICLE_ADDR}:{port}" in ground_text
    assert f"var vehicle_addr = {VEHICLE_ADDR}  (from NSL_VEHICLE_ADDR" in ground_text
    # Started before the vehicle, the ground station waited for its router: said once at most, no loop.
    for text in (edge_text, ground_text):
        assert "Traceback" not in text and "CRITICAL" not in text and "configuration error" not in text
    assert ground_text.count("ground: unavailable") <= 1
    # Stopped cleanly: every process either run had started is gone.
    names = {w for line in started.values() for w in ("router", "camera", "gateway", "ground") if w in line}
    assert names == {"router", "camera", "gateway", "ground"}, names
    assert [line for c, line in started.items() if _alive(c)] == []
