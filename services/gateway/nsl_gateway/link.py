"""MAVLink I/O shell: a pymavlink connection speaking MAVLink 2 as a companion computer.

`MavlinkLink` owns the connection (pymavlink connection strings: ``udpout:HOST:PORT``,
``udpin:HOST:PORT``, ``tcp:HOST:PORT``, serial ``/dev/ttyACM0,57600``), optional MAVLink 2
signing and the counters of what came in. `GatewayLink` drives a `core.GatewayCore` with it:
HEARTBEAT at 1 Hz, LANDING_TARGET at the configured rate while forwarding, STATUSTEXT on every
state change, telemetry intake, TIMESYNC replies. Nothing the autopilot side sends can raise out of
`GatewayLink.step`: malformed, unsigned or unexpected traffic is counted and ignored.

pymavlink's wire types stop here: the core sees SI numbers and `LandingTarget` dataclasses.
"""

from __future__ import annotations

import hashlib
import logging
import math
import re
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

from nsl_schemas.messages import GatewayStatus, VehicleTelemetry
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .core import (
    MAV_AUTOPILOT_INVALID,
    MAV_COMP_ID_ONBOARD_COMPUTER,
    MAV_TYPE_ONBOARD_CONTROLLER,
    Decision,
    GatewayCore,
    LandingTarget,
    Ticker,
    autopilot_from_heartbeat,
    statustext_for,
)

__all__ = [
    "MavlinkUrlError",
    "SigningKeyError",
    "parse_mavlink_url",
    "parse_signing_key",
    "read_signing_key",
    "LinkCounters",
    "MavlinkLink",
    "GatewayLink",
    "TELEMETRY_MESSAGES",
]

log = logging.getLogger("nsl_gateway.link")

# What the gateway asks the autopilot to stream (SET_MESSAGE_INTERVAL) and reads.
TELEMETRY_MESSAGES: Final[tuple[str, ...]] = ("ATTITUDE", "GLOBAL_POSITION_INT", "LOCAL_POSITION_NED", "DISTANCE_SENSOR")
_TELEMETRY_IDS: Final = {
    "ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    "GLOBAL_POSITION_INT": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "LOCAL_POSITION_NED": mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "DISTANCE_SENSOR": mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR,
}
# The vehicle state every LANDING_TARGET repeat is re-projected from: asked for at twice the target
# rate at least, so that each repeat has a newer sample (and a new time_usec) than the one before.
_POSE_MESSAGES: Final = frozenset({"ATTITUDE", "LOCAL_POSITION_NED"})
_URL_RE: Final = re.compile(r"^(udpin|udpout|udp|udpbcast|tcp|tcpin):([^:]*):(\d{1,5})$")


class MavlinkUrlError(ValueError):
    """A connection string pymavlink would not understand."""


class SigningKeyError(ValueError):
    """A signing key file that cannot be read or is empty."""


def parse_mavlink_url(url: str) -> tuple[str, int | None]:
    """(device, baud) for a connection string; baud is None for network links.

    Accepts ``udpin:|udpout:|udp:|udpbcast:|tcp:|tcpin:HOST:PORT`` and serial ``DEVICE[,BAUD]``
    (``/dev/ttyACM0,57600``, ``COM3,115200``; default 57600 baud).
    """
    url = url.strip()
    m = _URL_RE.match(url)
    if m:
        port = int(m.group(3))
        if not 0 < port < 65536:
            raise MavlinkUrlError(f"MAVLink URL {url!r}: port {port} is out of range 1..65535")
        if m.group(1) in ("udpout", "tcp", "udpbcast") and not m.group(2):
            raise MavlinkUrlError(f"MAVLink URL {url!r}: {m.group(1)} needs a host, e.g. {m.group(1)}:127.0.0.1:{port}")
        return url, None
    if url.split(":", 1)[0] in ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin"):
        raise MavlinkUrlError(f"MAVLink URL {url!r}: expected SCHEME:HOST:PORT, e.g. udpout:127.0.0.1:14550")
    if url.startswith("/dev/") or re.match(r"^COM\d+", url, re.IGNORECASE):
        device, _, baud = url.partition(",")
        if not baud:
            return device, 57600
        if not baud.isdigit() or int(baud) <= 0:
            raise MavlinkUrlError(f"MAVLink URL {url!r}: baud rate {baud!r} is not a positive integer")
        return device, int(baud)
    raise MavlinkUrlError(
        f"MAVLink URL {url!r} not understood: use udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT "
        "or a serial device such as /dev/ttyACM0,57600")


def parse_signing_key(data: bytes) -> bytes:
    """The 32-byte MAVLink 2 secret key from a key file's contents.

    Accepted forms: 64 hex digits (the key itself); exactly 32 bytes that are not printable text (a
    raw key); otherwise a passphrase, hashed with SHA-256 as MAVProxy (``signing key PASS``) and
    Mission Planner do. Surrounding whitespace of text forms is ignored.
    """
    text: str | None
    try:
        text = data.decode("utf-8").strip()
    except UnicodeDecodeError:
        text = None
    if text is not None and re.fullmatch(r"[0-9a-fA-F]{64}", text):
        return bytes.fromhex(text)
    if len(data) == 32 and (text is None or not text.isprintable()):
        return bytes(data)
    if not text:
        raise SigningKeyError("signing key file is empty")
    return hashlib.sha256(text.encode("utf-8")).digest()


def read_signing_key(path: str | Path) -> bytes:
    """`parse_signing_key` of a file; SigningKeyError names the file on any problem."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as e:
        raise SigningKeyError(f"cannot read signing key file {p}: {e.strerror or e}") from e
    try:
        return parse_signing_key(data)
    except SigningKeyError as e:
        raise SigningKeyError(f"signing key file {p}: {e}") from e


@dataclass
class LinkCounters:
    """What crossed the link. `malformed` counts bytes pymavlink could not frame or check (bad
    prefix, length, CRC, flags); `rejected_unsigned` / `bad_signature` count what signing refused."""

    received: int = 0  # well-formed messages accepted
    sent: int = 0
    malformed: int = 0
    rejected_unsigned: int = 0
    bad_signature: int = 0
    unknown: int = 0  # well-framed messages of an id the dialect does not know
    ignored: int = 0  # well-formed but not for us (other systems, unhandled types)
    link_errors: int = 0  # OS-level receive / send failures
    last_error: str = ""

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class MavlinkLink:
    """One MAVLink 2 connection with the companion computer's identity.

    `signing_key` (32 bytes) signs everything sent; incoming unsigned or wrongly signed messages
    are then rejected. `allow_unsigned` lets unsigned ones through, never wrongly signed ones.
    """

    def __init__(self, url: str, *, source_system: int = 1, source_component: int = MAV_COMP_ID_ONBOARD_COMPUTER,
                 signing_key: bytes | None = None, allow_unsigned: bool = False) -> None:
        device, baud = parse_mavlink_url(url)
        if not 0 < source_system < 256 or not 0 < source_component < 256:
            raise ValueError(f"system / component ids must be 1..255, got {source_system} / {source_component}")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"a MAVLink 2 signing key has 32 bytes, got {len(signing_key)}")
        self.url = url
        self.counters = LinkCounters()
        kwargs: dict[str, Any] = dict(source_system=source_system, source_component=source_component)
        if baud is not None:
            kwargs.update(baud=baud, autoreconnect=True)
        elif device.startswith("tcp:"):
            kwargs.update(autoreconnect=True, retries=2)
        self.conn = mavutil.mavlink_connection(device, **kwargs)
        # Force MAVLink 2 with the ardupilotmega dialect regardless of MAVLINK20 / MAVLINK_DIALECT
        # in the environment: pymavlink otherwise starts in MAVLink 1 and cannot sign.
        self.conn.mav = mavlink2.MAVLink(self.conn, srcSystem=source_system, srcComponent=source_component)
        self.conn.mav.robust_parsing = True  # bad bytes become BAD_DATA messages, never exceptions
        self.conn.WIRE_PROTOCOL_VERSION = "2.0"
        self.conn.first_byte = False  # no protocol auto-switch on the first byte received
        self.mav: mavlink2.MAVLink = self.conn.mav
        self.signing = signing_key is not None
        self.allow_unsigned = allow_unsigned
        self._badsig_seen = 0
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True, allow_unsigned_callback=self._allow_unsigned)

    def _allow_unsigned(self, mav: Any, _msg_id: int) -> bool:
        # pymavlink asks this both for unsigned messages and for ones whose signature failed (it
        # has just counted those in badsig_count): only the former may pass
        bad = mav.signing.badsig_count
        was_bad, self._badsig_seen = bad != self._badsig_seen, bad
        return self.allow_unsigned and not was_bad

    # receive
    def _read(self) -> list[Any]:
        """The next batch of parsed messages (BAD_DATA included), [] when nothing is waiting."""
        if isinstance(self.conn, mavutil.mavudp):
            # One datagram holds whole packets: parse it alone and drop any tail, so a truncated
            # datagram cannot swallow the start of the next, good one (pymavlink would join them).
            data = self.conn.recv()
            if not data:
                return []
            msgs = self.mav.parse_buffer(bytearray(data)) or []
            if self.mav.buf_len() > 0:
                self.counters.malformed += 1
                self.counters.last_error = f"malformed: {self.mav.buf_len()} trailing bytes of a partial packet"
                self.mav.buf, self.mav.buf_index = bytearray(), 0
                self.mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
            for m in msgs:
                if m.get_type() != "BAD_DATA":
                    self.conn.post_message(m)  # pymavlink's per-system bookkeeping, signing link id
            return msgs
        msg = self.conn.recv_msg()
        return [] if msg is None else [msg]

    def poll(self, max_messages: int = 256) -> list[Any]:
        """Every message waiting, up to about `max_messages`; never raises for anything that arrives."""
        out: list[Any] = []
        seen = 0
        while seen < max_messages:
            try:
                batch = self._read()
            except Exception as e:  # noqa: BLE001 - socket / serial / parser failures on input must not stop the gateway
                self.counters.link_errors += 1
                self.counters.last_error = f"receive: {type(e).__name__}: {e}"
                break
            if not batch:
                break
            seen += len(batch)
            for msg in batch:
                self._classify(msg, out)
        return out

    def _classify(self, msg: Any, out: list[Any]) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason.lower():
                data = msg.data or b""
                if len(data) > 2 and data[0] == 0xFD and data[2] & mavlink2.MAVLINK_IFLAG_SIGNED:
                    self.counters.bad_signature += 1
                else:
                    self.counters.rejected_unsigned += 1
            else:
                self.counters.malformed += 1
                self.counters.last_error = f"malformed: {reason}"
            return
        if isinstance(msg, mavlink2.MAVLink_unknown):
            self.counters.unknown += 1
            return
        self.counters.received += 1
        out.append(msg)

    def wait(self, timeout_s: float) -> None:
        """Block up to `timeout_s` for incoming bytes."""
        try:
            self.conn.select(max(timeout_s, 0.0))
        except (OSError, ValueError):
            time.sleep(max(timeout_s, 0.0))

    # send
    def _send(self, what: str, fn: Callable[..., None], *args: Any) -> bool:
        try:
            fn(*args)
        except Exception as e:  # noqa: BLE001 - a dead link must not stop the loop; it is counted
            self.counters.link_errors += 1
            self.counters.last_error = f"send {what}: {type(e).__name__}: {e}"
            return False
        self.counters.sent += 1
        return True

    def heartbeat(self, mav_state: int) -> bool:
        """HEARTBEAT as MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID with `mav_state` (MAV_STATE)."""
        return self._send("HEARTBEAT", self.mav.heartbeat_send, MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID,
                          0, 0, mav_state, 3)

    def landing_target(self, t: LandingTarget) -> bool:
        return self._send("LANDING_TARGET", self.mav.landing_target_send, t.time_usec, t.target_num, t.frame,
                          t.angle_x, t.angle_y, t.distance, t.size_x, t.size_y, t.x, t.y, t.z, list(t.q),
                          t.type, t.position_valid)

    def statustext(self, severity: int, text: str) -> bool:
        return self._send("STATUSTEXT", self.mav.statustext_send, severity, text.encode("ascii", "replace")[:50])

    def timesync(self, tc1_ns: int, ts1_ns: int) -> bool:
        return self._send("TIMESYNC", self.mav.timesync_send, tc1_ns, ts1_ns)

    def set_message_interval(self, target_system: int, target_component: int, msg_id: int, interval_us: int) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511) by COMMAND_LONG."""
        return self._send("COMMAND_LONG", self.mav.command_long_send, target_system, target_component,
                          mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, float(msg_id), float(interval_us), 0, 0, 0, 0, 0)

    def local_address(self) -> tuple[str, int] | None:
        """The (host, port) this end's socket is bound to, for UDP / TCP links."""
        port = getattr(self.conn, "port", None)
        try:
            return port.getsockname() if port is not None and hasattr(port, "getsockname") else None
        except OSError:
            return None

    def close(self) -> None:
        try:
            self.conn.close()
        except Exception as e:  # noqa: BLE001 - closing a broken link is best effort
            log.debug("closing %s: %s", self.url, e)

    def __enter__(self) -> MavlinkLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class AutopilotId:
    system: int
    component: int
    autopilot: int  # MAV_AUTOPILOT
    last_heartbeat_ns: int


class GatewayLink:
    """The gateway without Zenoh: a `GatewayCore` driven over a `MavlinkLink` by `step(now_ns)`.

    `on_status(GatewayStatus)` is called on every state change and with each HEARTBEAT (1 Hz);
    `on_telemetry(VehicleTelemetry)` at most `telemetry_rate_hz` times a second when new telemetry
    arrived. It asks the autopilot for its telemetry at `telemetry_rate_hz`, and for ATTITUDE and
    LOCAL_POSITION_NED at twice the target rate at least (each repeat is re-projected from them).
    Call `step` often (every 10 ms is plenty); it never blocks.
    """

    def __init__(self, core: GatewayCore, link: MavlinkLink, *,
                 on_status: Callable[[GatewayStatus], None] | None = None,
                 on_telemetry: Callable[[VehicleTelemetry], None] | None = None,
                 telemetry_rate_hz: float = 10.0, request_streams: bool = True,
                 clock: Callable[[], int] = time.time_ns) -> None:
        self.core = core
        self.link = link
        self.on_status = on_status
        self.on_telemetry = on_telemetry
        self.request_streams = request_streams
        self.clock = clock  # TIMESYNC replies must use the clock LANDING_TARGET.time_usec comes from
        self._hb = Ticker(core.config.heartbeat_rate_hz)
        self._lt = Ticker(core.config.target_rate_hz)
        self._tm = Ticker(telemetry_rate_hz)
        self._telemetry_seen = 0
        self.autopilot_id: AutopilotId | None = None
        self.targets_sent = 0
        self.heartbeats_sent = 0
        self.statustexts_sent = 0
        self.decision: Decision | None = None

    # incoming
    def _handle(self, msg: Any, now_ns: int) -> None:
        mtype = msg.get_type()
        src_sys, src_comp = msg.get_srcSystem(), msg.get_srcComponent()
        if mtype == "HEARTBEAT":
            kind = autopilot_from_heartbeat(int(msg.autopilot))
            if kind is None:  # a GCS, a camera, another companion: not the autopilot
                return
            ap = self.autopilot_id
            if ap is None or (ap.system, ap.component) == (src_sys, src_comp):
                first = ap is None
                self.autopilot_id = AutopilotId(src_sys, src_comp, int(msg.autopilot), now_ns)
                self.core.on_autopilot(kind)
                if first:
                    log.info("autopilot %s at %d/%d on %s", kind, src_sys, src_comp, self.link.url)
                    self._request_streams()
            else:
                self.link.counters.ignored += 1
            return
        if mtype == "TIMESYNC":
            if int(msg.tc1) == 0:  # a request: answer with our clock so the autopilot can map time_usec
                self.link.timesync(self.clock(), int(msg.ts1))
            return
        ap = self.autopilot_id
        if mtype not in _TELEMETRY_IDS or ap is None or src_sys != ap.system or src_comp != ap.component:
            self.link.counters.ignored += 1
            return
        t = self.core.telemetry
        if mtype == "ATTITUDE":
            t.attitude(float(msg.roll), float(msg.pitch), float(msg.yaw), now_ns)
        elif mtype == "GLOBAL_POSITION_INT":
            has_fix = not (msg.lat == 0 and msg.lon == 0)
            t.global_position(msg.lat * 1e-7 if has_fix else None, msg.lon * 1e-7 if has_fix else None,
                              msg.alt * 1e-3, msg.relative_alt * 1e-3, now_ns)
        elif mtype == "LOCAL_POSITION_NED":
            t.local_position(float(msg.x), float(msg.y), float(msg.z), now_ns)
        elif mtype == "DISTANCE_SENSOR":
            t.distance_sensor(msg.current_distance * 0.01, msg.min_distance * 0.01, msg.max_distance * 0.01,
                              int(msg.orientation), now_ns, signal_quality=int(getattr(msg, "signal_quality", 0) or 0))

    def _request_streams(self) -> None:
        ap = self.autopilot_id
        if not self.request_streams or ap is None:
            return
        rate = self._tm.rate_hz if self._tm.rate_hz > 0 and math.isfinite(self._tm.rate_hz) else 10.0
        pose_rate = max(rate, 2.0 * self.core.config.target_rate_hz)
        for name in TELEMETRY_MESSAGES:
            hz = pose_rate if name in _POSE_MESSAGES else rate
            self.link.set_message_interval(ap.system, ap.component, _TELEMETRY_IDS[name], int(1e6 / hz))

    # the loop body
    def step(self, now_ns: int) -> Decision:
        """Read what arrived, decide, and send what is due at `now_ns`."""
        for msg in self.link.poll():
            try:
                self._handle(msg, now_ns)
            except Exception as e:  # noqa: BLE001 - a message with absurd field values is counted, not fatal
                self.link.counters.malformed += 1
                self.link.counters.last_error = f"handling {msg.get_type()}: {type(e).__name__}: {e}"
        core = self.core
        d = core.decide(now_ns)
        self.decision = d
        if core.changed(d):
            severity, text = statustext_for(d)
            if self.link.statustext(severity, text):
                self.statustexts_sent += 1
            log.info("%s: %s", d.state, d.reason)
            if d.forwarding:
                self._lt.reset(now_ns)  # the first target goes out at once
            self._emit_status(d, now_ns)
        if self._hb.due(now_ns):
            if self.link.heartbeat(d.mav_state):
                self.heartbeats_sent += 1
            self._emit_status(d, now_ns)
        if d.forwarding and self._lt.due(now_ns):
            target = core.landing_target(d, now_ns)
            if target is not None and self.link.landing_target(target):
                self.targets_sent += 1
        if self.on_telemetry is not None and core.telemetry.updates != self._telemetry_seen and self._tm.due(now_ns):
            self._telemetry_seen = core.telemetry.updates
            self.on_telemetry(core.telemetry.message(core.config.vehicle, now_ns))
        return d

    def next_deadline_ns(self) -> int | None:
        """The earliest time something is scheduled to be sent (for the caller's sleep)."""
        cands = [t.next_ns() for t in (self._hb, self._lt) if t.next_ns() is not None]
        return min(cands) if cands else None  # type: ignore[type-var]

    def _emit_status(self, d: Decision, now_ns: int) -> None:
        if self.on_status is not None:
            self.on_status(self.core.status(d, now_ns, link=self.link.url, targets_sent=self.targets_sent))
