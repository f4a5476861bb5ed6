"""Fixtures for the gateway tests: free loopback ports, proposals, an independent MAVLink peer.

The independent ground station is MAVProxy 1.8 from its own virtualenv (`.venv-mavproxy`, made by
`make install-mavproxy`), because it drags in opencv-python and vtk that must stay out of the
runtime venv. Tests that need it skip, saying so, when that venv is absent. Other peers are plain
pymavlink endpoints built here, never the gateway's own link code.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from nsl_schemas.messages import Proposal

REPO = Path(__file__).resolve().parents[2]
MAVPROXY_VENV = Path(os.environ.get("NSL_MAVPROXY_VENV", REPO / ".venv-mavproxy"))
MAVPROXY = MAVPROXY_VENV / "bin" / "mavproxy.py"
MAVLOGDUMP = MAVPROXY_VENV / "bin" / "mavlogdump.py"


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(cond: Callable[[], bool], timeout_s: float, what: str, step_s: float = 0.01) -> None:
    """Hang guard, not a performance bound: fails naming `what` if `cond` never holds."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(step_s)


def make_proposal(frame_id: int, produced_ns: int, *, status: str = "ok", angle_x: float | None = 0.05,
                  angle_y: float | None = -0.03, vehicle: str = "uav0", valid_until_ns: int = 0,
                  stamp_ns: int | None = None, distance_m: float | None = 20.0,
                  size_rad: tuple[float, float] | None = (0.1, 0.08)) -> Proposal:
    """A proposal captured 50 ms before it was produced (never before the clock's zero) unless `stamp_ns` says."""
    if stamp_ns is None:
        stamp_ns = max(0, produced_ns - 50_000_000)
    if status == "ok":
        return Proposal(vehicle=vehicle, frame_id=frame_id, produced_ns=produced_ns,
                        stamp_ns=stamp_ns,
                        status="ok", mission="safe", region_id=7, touchdown_px=(320.0, 240.0), angle_x=angle_x,
                        angle_y=angle_y, distance_m=distance_m, size_rad=size_rad, score=0.9,
                        valid_until_ns=valid_until_ns)
    return Proposal(vehicle=vehicle, frame_id=frame_id, produced_ns=produced_ns,
                    stamp_ns=stamp_ns,
                    status="no_safe_site", mission="safe", valid_until_ns=valid_until_ns)


@dataclass
class MavProxy:
    """One headless MAVProxy listening on udpin:127.0.0.1:port, logging to `tlog`."""

    port: int
    state_dir: Path
    proc: subprocess.Popen | None = None
    out_path: Path = field(init=False)

    def __post_init__(self) -> None:
        self.out_path = self.state_dir / "mavproxy.out"

    @property
    def tlog(self) -> Path:
        return self.state_dir / "x.tlog"

    def start(self, *, signing_passphrase: str | None = None) -> MavProxy:
        cmds = ["set flushlogs 1"]  # every packet reaches the tlog even if MAVProxy is killed
        if signing_passphrase is not None:
            if any(c.isspace() or c == ";" for c in signing_passphrase):
                raise ValueError("MAVProxy splits --cmd on ';' and words: use a passphrase without either")
            cmds += [f"signing key {signing_passphrase}", "set allow_unsigned 0"]
        argv = [str(MAVPROXY_VENV / "bin" / "python"), str(MAVPROXY), f"--master=udpin:127.0.0.1:{self.port}",
                "--non-interactive", "--mav20", f"--state-basedir={self.state_dir}", f"--logfile={self.tlog}",
                "--default-modules=log,signing", f"--cmd={';'.join(cmds)}"]
        self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=self.out_path.open("wb"),
                                     stderr=subprocess.STDOUT, start_new_session=True)
        return self

    def output(self) -> str:
        return self.out_path.read_text(errors="replace") if self.out_path.exists() else ""

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5)

    def decode(self) -> list[dict]:
        """The tlog through mavlogdump.py: [{"type", "t" (MAVProxy receive time, s), "src", "data"}]."""
        out = subprocess.run([str(MAVPROXY_VENV / "bin" / "python"), str(MAVLOGDUMP), "--format", "json",
                              "--show-source", str(self.tlog)], capture_output=True, text=True, timeout=60, check=True)
        rows = []
        for line in out.stdout.splitlines():
            line = line.strip()
            if not line.startswith("{"):
                continue
            j = json.loads(line)
            meta = j["meta"]
            rows.append({"type": meta["type"], "t": meta["timestamp"],
                         "src": (meta.get("srcSystem"), meta.get("srcComponent")), "data": j["data"]})
        return rows


@pytest.fixture
def mavproxy(tmp_path: Path) -> Iterator[Callable[..., MavProxy]]:
    """Factory starting MAVProxy instances; each is stopped at the end of the test."""
    if not MAVPROXY.exists():
        pytest.skip(f"MAVProxy test venv absent ({MAVPROXY} not found): run `make install-mavproxy`")
    started: list[MavProxy] = []

    def start(**kw: object) -> MavProxy:
        d = tmp_path / f"mavproxy{len(started)}"
        d.mkdir()
        mp = MavProxy(port=free_port(), state_dir=d).start(**kw)  # type: ignore[arg-type]
        started.append(mp)
        return mp

    yield start
    for mp in started:
        mp.stop()


class Peer:
    """A MAVLink endpoint made of a raw UDP socket and pymavlink's MAVLink 2 codec, nothing of ours.

    It plays the autopilot (or an intruder): `send_*` builds messages with its own ids, `raw`
    sends arbitrary bytes, `drain` parses whatever the gateway sent back.
    """

    def __init__(self, dest: tuple[str, int] | None = None, *, sysid: int = 1, compid: int = 1,
                 key: bytes | None = None, bind_port: int = 0) -> None:
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        self.m = mavlink2
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", bind_port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.dest = dest
        self.mav = mavlink2.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.received: list = []
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 7
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)

    def write(self, buf: bytes) -> None:  # pymavlink's "file" protocol
        self.raw(bytes(buf))

    def raw(self, data: bytes) -> None:
        assert self.dest is not None, "peer has no destination yet"
        self.sock.sendto(data, self.dest)

    def heartbeat(self, autopilot: int = 3, mav_type: int = 2) -> None:
        self.mav.heartbeat_send(mav_type, autopilot, 0, 0, 4, 3)

    def drain(self) -> list:
        got = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                break
            if self.dest is None:
                self.dest = addr
            msgs = self.mav.parse_buffer(data) or []
            got += [m for m in msgs if m.get_type() != "BAD_DATA"]
        self.received += got
        return got

    def of_type(self, mtype: str) -> list:
        return [m for m in self.received if m.get_type() == mtype]

    def close(self) -> None:
        self.sock.close()
