"""The pymavlink shell against independent pymavlink peers over real loopback UDP, a pty and TCP."""

from __future__ import annotations

import hashlib
import os
import socket
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from nsl_gateway.core import GatewayConfig, GatewayCore
from nsl_gateway.link import (
    GatewayLink,
    MavlinkLink,
    MavlinkUrlError,
    SigningKeyError,
    parse_mavlink_url,
    parse_signing_key,
    read_signing_key,
)
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from .conftest import Peer, free_port, make_proposal, wait_until

pytestmark = pytest.mark.timeout(60)


def gateway_udpin(**cfg: object) -> tuple[GatewayLink, Peer]:
    """A gateway listening on udpin and an autopilot peer sending to it."""
    port = free_port()
    key = cfg.pop("key", None)
    allow = bool(cfg.pop("allow_unsigned", False))
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", signing_key=key, allow_unsigned=allow)  # type: ignore[arg-type]
    cfg.setdefault("required_stages", ())
    gl = GatewayLink(GatewayCore(GatewayConfig(**cfg)), link)  # type: ignore[arg-type]
    return gl, Peer(("127.0.0.1", port))


def pump(gl: GatewayLink, peers: list[Peer], cond, what: str, timeout_s: float = 10.0) -> None:  # noqa: ANN001
    def turn() -> bool:
        gl.step(time.time_ns())
        for p in peers:
            p.drain()
        return bool(cond())
    wait_until(turn, timeout_s, what, step_s=0.005)


# -- connection strings and keys --------------------------------------------------------------------

@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpout:127.0.0.1:14550", ("udpout:127.0.0.1:14550", None)),
        ("udpin:0.0.0.0:14550", ("udpin:0.0.0.0:14550", None)),
        ("tcp:192.168.1.2:5760", ("tcp:192.168.1.2:5760", None)),
        ("/dev/ttyACM0,57600", ("/dev/ttyACM0", 57600)),
        ("/dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange,921600", ("/dev/serial/by-id/usb-Hex_ProfiCNC_CubeOrange", 921600)),
        ("/dev/ttyAMA0", ("/dev/ttyAMA0", 57600)),
        ("COM3,115200", ("COM3", 115200)),
    ],
)
def test_parse_mavlink_url(url: str, expected: tuple) -> None:
    assert parse_mavlink_url(url) == expected


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("udp:127.0.0.1", "SCHEME:HOST:PORT"),  # no port
        ("udpout:127.0.0.1:99999", "out of range"),
        ("udpout::14550", "needs a host"),
        ("/dev/ttyACM0,fast", "baud rate"),
        ("http://127.0.0.1:14550", "not understood"),
        ("14550", "not understood"),
    ],
)
def test_parse_mavlink_url_errors_say_what(url: str, match: str) -> None:
    with pytest.raises(MavlinkUrlError, match=match):
        parse_mavlink_url(url)


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (b"hunter2\n", hashlib.sha256(b"hunter2").digest()),  # passphrase, as MAVProxy's `signing key`
        (("ab" * 32 + "\n").encode(), bytes.fromhex("ab" * 32)),  # hex key
        (bytes(range(32)), bytes(range(32))),  # raw binary key
        (b"A" * 32, hashlib.sha256(b"A" * 32).digest()),  # 32 printable bytes are a passphrase
    ],
)
def test_parse_signing_key(data: bytes, expected: bytes) -> None:
    assert parse_signing_key(data) == expected


def test_signing_key_file_errors_name_the_file(tmp_path) -> None:  # noqa: ANN001
    with pytest.raises(SigningKeyError, match="cannot read signing key file .*missing"):
        read_signing_key(tmp_path / "missing")
    (tmp_path / "empty").write_text("  \n")
    with pytest.raises(SigningKeyError, match="empty"):
        read_signing_key(tmp_path / "empty")


# -- the companion computer's identity ----------------------------------------------------------------

def test_heartbeat_identity_stream_requests_and_statustext() -> None:
    gl, ap = gateway_udpin()
    try:
        ap.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA)
        pump(gl, [ap], lambda: len(ap.of_type("HEARTBEAT")) >= 2 and ap.of_type("COMMAND_LONG"),
             "two gateway HEARTBEATs")
        hb = ap.of_type("HEARTBEAT")[0]
        assert (hb.type, hb.autopilot, hb.system_status, hb.mavlink_version) == (
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, mavlink2.MAV_STATE_STANDBY, 3)
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER)
        assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing
        # it asked the autopilot for the four telemetry messages at 10 Hz
        reqs = {(int(c.param1), int(c.param2)) for c in ap.of_type("COMMAND_LONG")
                if c.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL}
        # ATTITUDE and LOCAL_POSITION_NED at twice the target rate: each repeat re-projects from a newer sample
        assert reqs == {(mavlink2.MAVLINK_MSG_ID_ATTITUDE, 50000), (mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100000),
                        (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50000), (mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR, 100000)}
        assert gl.core.autopilot == "ardupilot"
        # a state change is announced with a STATUSTEXT
        gl.core.on_proposal(make_proposal(3, time.time_ns()), time.time_ns())
        pump(gl, [ap], lambda: ap.of_type("STATUSTEXT") and ap.of_type("LANDING_TARGET"), "STATUSTEXT + target")
        texts = [s.text for s in ap.of_type("STATUSTEXT")]
        assert texts[-1].startswith("NSL fwd: region 7") and ap.of_type("STATUSTEXT")[-1].severity == 6
    finally:
        gl.link.close()
        ap.close()


def _feed_telemetry(ap: Peer) -> None:
    m = ap.mav
    m.attitude_send(1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    m.distance_sensor_send(1000, 20, 4000, 2000, 0, 0, mavlink2.MAV_SENSOR_ROTATION_PITCH_270, 0)
    m.local_position_ned_send(1000, 5.0, -3.0, -20.0, 0.0, 0.0, 0.0)
    m.global_position_int_send(1000, int(47.3977 * 1e7), int(8.5456 * 1e7), 508_000, 20_000, 0, 0, 0, 0)


@pytest.mark.parametrize(
    ("autopilot", "frame", "xyz"),
    [
        (mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink2.MAV_FRAME_BODY_FRD, (0.0, 0.0, 20.0)),  # camera -> target, body FRD
        (mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_FRAME_LOCAL_NED, (5.0, -3.0, 0.0)),  # target in local NED
    ],
)
def test_landing_target_frame_follows_the_autopilots_heartbeat(autopilot: int, frame: int, xyz: tuple) -> None:
    gl, ap = gateway_udpin()
    try:
        ap.heartbeat(autopilot=autopilot)
        _feed_telemetry(ap)
        pump(gl, [ap], lambda: gl.core.telemetry.altitude_now(time.time_ns()) is not None, "telemetry intake")
        now = time.time_ns()
        gl.core.on_proposal(make_proposal(9, now, angle_x=0.0, angle_y=0.0, size_rad=(0.2, 0.1)), now)
        pump(gl, [ap], lambda: len(ap.of_type("LANDING_TARGET")) >= 3, "three LANDING_TARGETs")
        lt = ap.of_type("LANDING_TARGET")[-1]
        assert (lt.frame, lt.position_valid, lt.type) == (frame, 1, mavlink2.LANDING_TARGET_TYPE_VISION_OTHER)
        assert (lt.x, lt.y, lt.z) == pytest.approx(xyz, abs=1e-4)
        assert (lt.angle_x, lt.angle_y, lt.distance) == pytest.approx((0.0, 0.0, 20.0))
        assert (lt.size_x, lt.size_y) == pytest.approx((0.2, 0.1))
        assert list(lt.q) == [1.0, 0.0, 0.0, 0.0]
        # re-projected from the newest ATTITUDE / LOCAL_POSITION_NED: stamped with their arrival, after the capture
        pose = gl.core.telemetry.pose_now(time.time_ns())
        assert pose is not None and lt.time_usec == pose[2] // 1000 > (now - 50_000_000) // 1000
    finally:
        gl.link.close()
        ap.close()


def test_telemetry_is_taken_from_the_autopilot_only() -> None:
    gl, ap = gateway_udpin()
    other = Peer(ap.dest, sysid=2, compid=1)  # another vehicle on the same network
    try:
        ap.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_PX4)
        pump(gl, [ap], lambda: gl.autopilot_id is not None, "autopilot detection")
        other.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA)
        other.mav.attitude_send(1000, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0)
        ignored = gl.link.counters.ignored
        pump(gl, [ap], lambda: gl.link.counters.ignored >= ignored + 2, "the intruder's messages ignored")
        assert gl.core.telemetry.attitude_now(time.time_ns()) is None
        assert gl.core.autopilot == "px4" and gl.autopilot_id.system == 1  # type: ignore[union-attr]
        ap.mav.attitude_send(1000, 0.1, -0.05, 2.0, 0.0, 0.0, 0.0)
        pump(gl, [ap], lambda: gl.core.telemetry.attitude_now(time.time_ns()) is not None, "own attitude")
        a = gl.core.telemetry.attitude_now(time.time_ns())
        assert (a.roll, a.pitch, a.yaw) == pytest.approx((0.1, -0.05, 2.0))  # type: ignore[union-attr]
    finally:
        gl.link.close()
        ap.close()
        other.close()


def test_timesync_requests_are_answered_with_our_clock() -> None:
    gl, ap = gateway_udpin()
    try:
        ap.heartbeat()
        ap.mav.timesync_send(0, 123456789)
        before = time.time_ns()
        pump(gl, [ap], lambda: ap.of_type("TIMESYNC"), "TIMESYNC reply")
        ts = ap.of_type("TIMESYNC")[0]
        assert ts.ts1 == 123456789 and before <= ts.tc1 <= time.time_ns()
    finally:
        gl.link.close()
        ap.close()


# -- malformed and unexpected traffic -------------------------------------------------------------

def _valid_attitude_bytes(sysid: int = 1) -> bytes:
    enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return bytes(enc.attitude_encode(1000, 0.2, 0.1, 0.0, 0.0, 0.0, 0.0).pack(enc))


def _bad_datagrams() -> list[tuple[str, bytes, str]]:
    """(what, bytes, the counter it must raise); each is followed by a good packet in the test."""
    good = _valid_attitude_bytes()
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    bad_flags = bytearray(good)
    bad_flags[2] = 0x80  # unknown incompat flag
    enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    unknown = bytearray(enc.heartbeat_encode(2, 3, 0, 0, 4, 3).pack(enc))
    unknown[7:10] = (0xEE, 0xEE, 0x00)  # a message id no dialect has
    bad_len = bytearray(good)
    bad_len[1] = 3  # claims a 3-byte payload
    return [
        ("garbage", b"\x00\x01\x02hello mavlink\xff" * 4, "malformed"),
        ("truncated", good[: len(good) // 2], "malformed"),
        ("bad crc", bytes(bad_crc), "malformed"),
        ("bad incompat flags", bytes(bad_flags), "malformed"),
        ("bad length", bytes(bad_len), "malformed"),
        ("lone magic bytes", b"\xfd\xfe\xfd", "malformed"),
        ("oversized noise", bytes(range(256)) * 16, "malformed"),
        ("unknown message id", bytes(unknown), "unknown"),
        ("command for another system", bytes(enc.command_long_encode(42, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(enc)), "ignored"),
    ]


@pytest.mark.parametrize(("what", "data", "counter"), _bad_datagrams(), ids=[d[0] for d in _bad_datagrams()])
def test_malformed_traffic_is_counted_and_ignored(what: str, data: bytes, counter: str) -> None:
    gl, ap = gateway_udpin()
    try:
        ap.heartbeat()
        pump(gl, [ap], lambda: gl.autopilot_id is not None, "autopilot detection")
        c = gl.link.counters
        before = c.as_dict()
        ap.raw(data)
        ap.raw(_valid_attitude_bytes())  # a good packet right behind the bad one still counts
        pump(gl, [ap], lambda: gl.core.telemetry.attitude_now(time.time_ns()) is not None, f"the ATTITUDE after {what}")
        assert getattr(c, counter) > before[counter], (what, c)
        assert c.link_errors == 0
        a = gl.core.telemetry.attitude_now(time.time_ns())
        assert (a.roll, a.pitch) == pytest.approx((0.2, 0.1))  # type: ignore[union-attr]
    finally:
        gl.link.close()
        ap.close()


def test_unexpected_values_are_ignored_and_the_gateway_keeps_speaking() -> None:
    gl, ap = gateway_udpin()
    try:
        ap.heartbeat()
        pump(gl, [ap], lambda: gl.autopilot_id is not None, "autopilot detection")
        ap.raw(b"")
        ap.mav.attitude_send(1000, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0)  # NaN attitude
        ap.mav.distance_sensor_send(1000, 20, 4000, 1500, 0, 0, 0, 0)  # a forward-facing rangefinder
        ap.mav.global_position_int_send(1000, 0, 0, 0, -5000, 0, 0, 0, 0)  # no fix, below home
        n = len(ap.of_type("HEARTBEAT"))
        pump(gl, [ap], lambda: len(ap.of_type("HEARTBEAT")) > n, "a HEARTBEAT after the junk")
        now = time.time_ns()
        m = gl.core.telemetry.message("uav0", now)
        assert (m.attitude, m.altitude_m, m.rangefinder_m, m.lat_deg) == (None, None, None, None)
        assert m.relative_alt_m == -5.0
    finally:
        gl.link.close()
        ap.close()


@pytest.fixture(scope="module")
def fuzz_gateway():  # noqa: ANN201 - one gateway for all examples: sockets per example are wasteful
    gl, ap = gateway_udpin()
    yield gl, ap
    gl.link.close()
    ap.close()


@settings(max_examples=150, deadline=None)
@given(chunks=st.lists(st.binary(min_size=0, max_size=300), min_size=1, max_size=4))
def test_fuzzed_datagrams_never_raise(fuzz_gateway, chunks: list[bytes]) -> None:  # noqa: ANN001
    gl, ap = fuzz_gateway
    for c in chunks:
        ap.raw(b"\xfd" + c if c[:1] == b"\x01" else c)  # bias towards MAVLink 2 starts
    for _ in range(3):
        gl.step(time.time_ns())
    c = gl.link.counters
    assert c.link_errors == 0
    assert min(c.received, c.malformed, c.unknown, c.ignored) >= 0


# -- signing ----------------------------------------------------------------------------------------

KEY = hashlib.sha256(b"correct horse").digest()


@pytest.mark.parametrize("allow_unsigned", [False, True])
def test_signed_link_accepts_signed_and_rejects_unsigned(allow_unsigned: bool) -> None:
    gl, _ = gateway_udpin(key=KEY, allow_unsigned=allow_unsigned)
    dest = ("127.0.0.1", int(gl.link.url.rsplit(":", 1)[1]))
    intruder = Peer(dest, sysid=1, compid=1)  # unsigned, claiming to be the autopilot
    forger = Peer(dest, sysid=1, compid=1, key=hashlib.sha256(b"wrong").digest())
    ap = Peer(dest, sysid=1, compid=1, key=KEY)
    try:
        intruder.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_PX4)
        intruder.mav.attitude_send(1000, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        forger.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_PX4)
        c = gl.link.counters
        if allow_unsigned:
            pump(gl, [], lambda: gl.autopilot_id is not None and c.bad_signature >= 1, "unsigned accepted, forged refused")
            assert c.rejected_unsigned == 0 and gl.core.autopilot == "px4"
        else:
            pump(gl, [], lambda: c.rejected_unsigned >= 2 and c.bad_signature >= 1, "unsigned and forged refused")
            assert gl.autopilot_id is None and gl.core.telemetry.attitude_now(time.time_ns()) is None
        ap.heartbeat(autopilot=mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA)
        if not allow_unsigned:
            pump(gl, [ap], lambda: gl.core.autopilot == "ardupilot", "the signed autopilot accepted")
        # what the gateway sends is signed with the key: the keyed peer (unsigned refused) decodes it
        pump(gl, [ap, intruder], lambda: ap.of_type("HEARTBEAT"), "a signed gateway HEARTBEAT")
        hb = ap.of_type("HEARTBEAT")[0]
        assert hb.get_signed() and ap.mav.signing.goodsig_count >= 1
    finally:
        gl.link.close()
        for p in (intruder, forger, ap):
            p.close()


# -- other transports ---------------------------------------------------------------------------------

def test_serial_link_over_a_pty() -> None:
    master, slave = os.openpty()
    try:
        link = MavlinkLink(f"{os.ttyname(slave)},57600")
        gl = GatewayLink(GatewayCore(GatewayConfig(required_stages=())), link)
        os.set_blocking(master, False)
        dec = mavlink2.MAVLink(None)
        dec.robust_parsing = True
        enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        os.write(master, enc.heartbeat_encode(2, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 4, 3).pack(enc))
        got: list = []

        def turn() -> bool:
            gl.step(time.time_ns())
            try:
                got.extend(m for m in (dec.parse_buffer(os.read(master, 4096)) or []) if m.get_type() != "BAD_DATA")
            except BlockingIOError:
                pass
            return any(m.get_type() == "HEARTBEAT" for m in got) and gl.core.autopilot == "px4"

        wait_until(turn, 10, "HEARTBEAT over the pty and PX4 detected")
        hb = next(m for m in got if m.get_type() == "HEARTBEAT")
        assert (hb.type, hb.get_srcComponent()) == (mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, 191)
        link.close()
    finally:
        os.close(master)
        os.close(slave)


def test_tcp_link() -> None:
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    try:
        link = MavlinkLink(f"tcp:127.0.0.1:{port}")
        conn, _ = server.accept()
        conn.settimeout(5)
        gl = GatewayLink(GatewayCore(GatewayConfig(required_stages=())), link)
        gl.step(time.time_ns())
        dec = mavlink2.MAVLink(None)
        msgs = dec.parse_buffer(conn.recv(4096)) or []
        assert any(m.get_type() == "HEARTBEAT" and m.type == 18 for m in msgs), msgs
        conn.close()
        link.close()
    finally:
        server.close()


def test_link_rejects_bad_ids_and_keys() -> None:
    with pytest.raises(ValueError, match="1..255"):
        MavlinkLink(f"udpout:127.0.0.1:{free_port()}", source_system=0)
    with pytest.raises(ValueError, match="32 bytes"):
        MavlinkLink(f"udpout:127.0.0.1:{free_port()}", signing_key=b"short")
