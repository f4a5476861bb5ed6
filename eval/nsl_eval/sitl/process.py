"""SITL process control: finding the binary, a private network namespace, starting and stopping it.

SITL's TCP serial ports and its RC-input UDP port listen on every interface of the network
namespace it runs in. The harness therefore runs each flight in a network namespace of its own
(`unshare -rn`: a user namespace maps this user to root inside it, so no privilege is needed),
where only a loopback interface exists: nothing SITL opens is reachable from outside, and
flights side by side do not collide on ports. `isolated_command` builds that wrapper;
`bring_loopback_up` runs inside it.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import socket
import struct
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["SitlError", "ENV_BINARY", "DEFAULT_BINARY", "find_binary", "isolated_command", "bring_loopback_up",
           "SitlProcess", "SERIAL0_PORT", "SERIAL1_PORT"]

ENV_BINARY = "NSL_SITL_BINARY"
# Where the harness looks when neither --sitl-binary nor NSL_SITL_BINARY names one: ArduPilot's
# own build output (`build/sitl/bin/arducopter`) in a checkout at /work/sitl/ardupilot.
DEFAULT_BINARY = Path("/work/sitl/ardupilot/build/sitl/bin/arducopter")
SERIAL0_PORT = 5760  # SITL's first serial port: the harness's own control link
SERIAL1_PORT = 5762  # the second: the gateway, as on a companion computer's TELEM port


class SitlError(RuntimeError):
    """The closed loop cannot run: no binary, no namespace, SITL died, a flight step timed out."""


def find_binary(given: str | Path | None = None) -> Path:
    """The ArduCopter SITL binary: `given`, else $NSL_SITL_BINARY, else `DEFAULT_BINARY`.

    Raises SitlError naming where it looked when the file is missing or not executable.
    """
    if given is not None and str(given):
        where, p = "--sitl-binary", Path(given)
    elif os.environ.get(ENV_BINARY):
        where, p = f"${ENV_BINARY}", Path(os.environ[ENV_BINARY])
    else:
        where, p = "the default path", DEFAULT_BINARY
    if not p.is_file():
        raise SitlError(f"no ArduCopter SITL binary at {p} ({where}); build ArduPilot's `copter` target for board "
                        f"sitl (docs/AUTOPILOTS.md) and pass --sitl-binary PATH or set {ENV_BINARY}")
    if not os.access(p, os.X_OK):
        raise SitlError(f"ArduCopter SITL binary {p} ({where}) is not executable")
    return p.resolve()


def isolated_command(argv: list[str]) -> list[str]:
    """`argv` wrapped to run in a new user + network namespace (only loopback inside).

    Raises SitlError when `unshare` is missing or this kernel refuses unprivileged namespaces.
    """
    exe = shutil.which("unshare")
    if exe is None:
        raise SitlError("the closed loop runs SITL in a private network namespace and needs `unshare` (util-linux)")
    probe = subprocess.run([exe, "-rn", "true"], capture_output=True, text=True, timeout=10)
    if probe.returncode != 0:
        why = (probe.stderr.strip().splitlines() or ["refused"])[-1]
        raise SitlError(f"cannot create a private network namespace for SITL (unshare -rn: {why})")
    return [exe, "-rn", *argv]


def bring_loopback_up() -> None:
    """Sets `lo` up in the current network namespace (a fresh one starts with it down)."""
    siocgifflags, siocsifflags, iff_up = 0x8913, 0x8914, 0x1
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        req = struct.pack("16sh", b"lo", 0)
        flags = struct.unpack("16sh", fcntl.ioctl(s, siocgifflags, req)[:18])[1]
        if not flags & iff_up:
            fcntl.ioctl(s, siocsifflags, struct.pack("16sh", b"lo", flags | iff_up))


def _wait_port(port: int, proc: subprocess.Popen, timeout_s: float, log: Path) -> None:
    """Waits until SITL's console says it bound `port` (connecting to probe would take serial 0's one
    waited-for connection)."""
    deadline = time.monotonic() + timeout_s
    needle = f"bind port {port} ".encode()
    while time.monotonic() < deadline:
        with contextlib.suppress(OSError):
            if needle in log.read_bytes():
                time.sleep(0.3)  # it listens right after printing the line
                return
        if proc.poll() is not None:
            raise SitlError(f"SITL exited with code {proc.returncode} before listening on port {port}: "
                            f"{_tail(log)}")
        time.sleep(0.2)
    raise SitlError(f"SITL did not listen on 127.0.0.1:{port} within {timeout_s:.0f} s: {_tail(log)}")


def _tail(log: Path, n: int = 3) -> str:
    try:
        lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return "(no console output)"
    return " | ".join(lines[-n:]) or "(no console output)"


@dataclass
class SitlProcess:
    """One ArduCopter SITL run in `workdir` (its storage, logs/ and console.log go there).

    Serial 0 waits for the harness's connection on 127.0.0.1:5760 before the vehicle starts;
    serial 1 (5762) is the gateway's. speedup 1 is real time.
    """

    binary: Path
    workdir: Path
    home: str  # --home LAT,LON,ALT,HEADING
    param_file: Path
    speedup: float = 1.0
    model: str = "+"
    proc: subprocess.Popen | None = None

    @property
    def console(self) -> Path:
        return self.workdir / "console.log"

    def start(self, timeout_s: float = 60.0) -> None:
        """Starts SITL and returns once its first serial port listens; SitlError with its console's tail otherwise."""
        argv = [str(self.binary), "--model", self.model, "--speedup", f"{self.speedup:g}", "--home", self.home,
                "--defaults", str(self.param_file), "-w", "--serial0", "tcp:0:wait", "--serial1", "tcp:2"]
        with open(self.console, "wb") as out:
            self.proc = subprocess.Popen(argv, cwd=self.workdir, stdin=subprocess.DEVNULL, stdout=out,
                                         stderr=subprocess.STDOUT, start_new_session=True)
        _wait_port(SERIAL0_PORT, self.proc, timeout_s, self.console)

    def wait_port(self, port: int, timeout_s: float = 30.0) -> None:
        assert self.proc is not None
        _wait_port(port, self.proc, timeout_s, self.console)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def logs(self) -> list[Path]:
        """The dataflash logs SITL wrote, oldest first."""
        return sorted((self.workdir / "logs").glob("*.BIN"))

    def stop(self) -> int | None:
        """Stops SITL (SIGTERM, then SIGKILL after 5 s); its exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        return self.proc.returncode

    def __enter__(self) -> SitlProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
