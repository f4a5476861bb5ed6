"""Where the Rerun data goes (file, spawned viewer, served to a browser) and logging that never
takes the ground station down.

A failure inside Rerun (bad data for an archetype, a sink that went away) is counted, warned about
once in a while, and the message is skipped; with `strict=True` (tests) it raises instead, and
Rerun's own strict mode is switched on so misuse of its API raises too.
"""

from __future__ import annotations

import logging
import shutil
import sys
import urllib.parse
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .translate import Entry, Logged

__all__ = ["Outputs", "Recorder", "RenderError", "APP_ID"]

log = logging.getLogger("nsl.ground")

APP_ID = "nsl_groundstation"
FRAME_TIMELINE = "frame"
CAPTURE_TIMELINE = "capture"


def _viewer_executable() -> str | None:
    """The `rerun` viewer: on PATH, else the one pip installed beside this interpreter (an
    un-activated venv's `bin/`), else None and Rerun reports that it is missing."""
    found = shutil.which("rerun")
    if found:
        return found
    beside = Path(sys.executable).parent / "rerun"
    return str(beside) if beside.is_file() else None


class RenderError(RuntimeError):
    """Raised in strict mode when logging to Rerun failed."""


@dataclass
class Outputs:
    """Rerun sinks. Any combination; none at all means no recording (e.g. headless only)."""

    save: Path | None = None
    spawn: bool = False
    viewer_port: int = 9876  # the spawned native viewer's gRPC port
    serve: bool = False
    grpc_port: int = 9877  # the served gRPC port the web viewer connects to
    web_port: int = 9090
    bind: str = "127.0.0.1"
    open_browser: bool = False
    # What the served gRPC server buffers for viewers that connect late; the oldest data goes
    # first beyond it, and a late viewer gets the newest first (it is live at once).
    server_memory_limit: str = "256MiB"

    @property
    def any(self) -> bool:
        return self.save is not None or self.spawn or self.serve

    @property
    def live(self) -> bool:
        """A viewer watches as it happens (spawned or served), so the logging rate must be bounded."""
        return self.spawn or self.serve


class Recorder:
    """A RecordingStream with the ground station's sinks and fault-tolerant logging."""

    def __init__(self, rec: rr.RecordingStream, *, strict: bool = False) -> None:
        self.rec = rec
        self.strict = strict
        self.errors = 0
        self.last_error = ""
        self.logged = 0
        self.info: list[str] = []
        if strict:
            rr.set_strict_mode(True)

    @classmethod
    def open(cls, outputs: Outputs, blueprint: rrb.Blueprint, *, strict: bool = False,
             recording_id: str | None = None) -> Recorder:
        """Opens the sinks; a sink that cannot be opened is reported in `info` (raises in strict mode),
        except `--save` to an unwritable place, which raises OSError (the user asked for a file)."""
        rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        self = cls(rec, strict=strict)
        sinks: list[object] = []
        if outputs.save is not None:
            path = Path(outputs.save)
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "wb"):  # fail now, naming the file, rather than deep inside the sink
                pass
            sinks.append(rr.FileSink(str(path)))
            self.info.append(f"recording to {path}")
        if outputs.spawn:
            try:
                rr.spawn(port=outputs.viewer_port, connect=False, recording=rec, executable_path=_viewer_executable())
                sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{outputs.viewer_port}/proxy"))
                self.info.append(f"spawned the Rerun viewer (gRPC port {outputs.viewer_port})")
            except Exception as exc:  # no `rerun` executable, no display, ...
                self.fail(f"could not spawn the Rerun viewer: {exc}")
        server_uri = None
        if outputs.serve:
            try:
                server = rr.GrpcServerSink(bind_ip=outputs.bind, port=outputs.grpc_port,
                                           server_memory_limit=outputs.server_memory_limit, newest_first=True)
                server_uri = server.uri
                sinks.append(server)
            except Exception as exc:
                self.fail(f"could not serve gRPC on {outputs.bind}:{outputs.grpc_port}: {exc}")
        if sinks:
            try:
                rec.set_sinks(*sinks, default_blueprint=blueprint)
            except Exception as exc:
                self.fail(f"could not open the Rerun sinks: {exc}")
        if server_uri is not None:
            try:
                rr.serve_web_viewer(web_port=outputs.web_port, open_browser=outputs.open_browser, connect_to=server_uri)
                url = f"http://127.0.0.1:{outputs.web_port}/?url={urllib.parse.quote(server_uri, safe='')}"
                self.info.append(f"web viewer: open {url} (native: rerun {server_uri})")
            except Exception as exc:
                self.fail(f"could not serve the web viewer on port {outputs.web_port}: {exc}")
        self.send_blueprint(blueprint)
        return self

    def fail(self, what: str, exc: BaseException | None = None) -> None:
        self.errors += 1
        self.last_error = what
        if self.strict:
            raise RenderError(what) from exc
        if self.errors <= 5 or self.errors % 100 == 0:
            log.warning("ground station: %s (the pipeline is unaffected; %d Rerun error(s) so far)", what, self.errors)

    def send_blueprint(self, blueprint: rrb.Blueprint) -> None:
        try:
            self.rec.send_blueprint(blueprint, make_active=True, make_default=True)
        except Exception as exc:
            self.fail(f"could not send the blueprint: {exc}", exc)

    def log_entries(self, entries: list[Entry], *, static: bool = False) -> None:
        for path, archetype in entries:
            self._log_one(path, archetype, static)

    def _log_one(self, path: str, archetype: rr.AsComponents, static: bool) -> None:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always", rr.error_utils.RerunWarning)
                self.rec.log(path, archetype, static=static)
            rerun_warnings = [w for w in caught if issubclass(w.category, rr.error_utils.RerunWarning)]
            if rerun_warnings:
                self.fail(f"{path}: {rerun_warnings[0].message}")
            else:
                self.logged += 1
        except RenderError:
            raise
        except Exception as exc:
            self.fail(f"{path}: {type(exc).__name__}: {exc}", exc)

    def log(self, logged: Logged) -> None:
        """Logs the static entries, then the rest at the message's frame and capture time."""
        self.log_entries(logged.static, static=True)
        try:
            self.rec.reset_time()
            if logged.frame_id is not None:
                self.rec.set_time(FRAME_TIMELINE, sequence=int(logged.frame_id))
            if logged.stamp_ns > 0:
                self.rec.set_time(CAPTURE_TIMELINE, timestamp=np.datetime64(int(logged.stamp_ns), "ns"))
        except Exception as exc:
            self.fail(f"could not set the time: {exc}", exc)
            return
        self.log_entries(logged.entries)

    def close(self) -> None:
        try:
            self.rec.flush(timeout_sec=5.0)
            self.rec.disconnect()
        except Exception as exc:
            self.fail(f"could not flush the recording: {exc}", exc)
