"""The shipped edge + ground deployment on one machine, attacked over loopback (docs/SECURITY.md).

Real processes from the shipped profiles: the edge profile's router (`nsl stack router` with the
provisioned router.json5: mutual TLS, access control) and its gateway (its autopilot port pointed
at a pymavlink endpoint here holding the provisioned signing key). Clients without credentials,
with a foreign certificate, or with a certificate of the wrong identity then try to read nsl/**
and to get a proposal or a mission through. Each refusal has a positive control: the rightful
identity does get through.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh
from nsl_gateway.link import read_signing_key
from nsl_runtime.profiles import load_profile
from nsl_runtime.provision import provision
from nsl_runtime.zconfig import ZenohOptions, open_session, zenoh_config
from nsl_schemas import Keys, decode, encode
from nsl_schemas.messages import Mission, Proposal

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]
KEYS = Keys("uav0")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(cond: Callable[[], bool], timeout_s: float, what: str, step_s: float = 0.02) -> None:
    """Hang guard, not a performance bound."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(step_s)


class Peer:
    """The autopilot: a UDP socket and pymavlink's MAVLink 2 codec holding the signing key, which
    makes its parser refuse unsigned or wrongly signed messages."""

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

    def heartbeat(self, autopilot: int) -> None:
        self.mav.heartbeat_send(2, autopilot, 0, 0, 4, 3)

    def drain(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                return
            self.dest = self.dest or addr
            self.received += [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]

    def of_type(self, mtype: str) -> list:
        return [m for m in self.received if m.get_type() == mtype]

    def close(self) -> None:
        self.sock.close()


@dataclass
class Deployment:
    secrets: Path
    endpoint: str  # the router's tls/127.0.0.1:PORT
    autopilot: Peer
    procs: list[subprocess.Popen]

    def session(self, part: str, identity: str) -> zenoh.Session:
        """A client with one provisioned identity's config (`part` is vehicle or ground)."""
        conf = zenoh_config(ZenohOptions(mode="client", connect=[self.endpoint],
                                         config_file=self.secrets / part / f"{identity}.json5"))
        return open_session(conf)

    def pump_autopilot(self) -> None:
        """The autopilot's side of the link: read what the gateway sent, answer with a signed heartbeat."""
        self.autopilot.drain()
        if self.autopilot.dest is not None:
            self.autopilot.heartbeat(autopilot=12)  # MAV_AUTOPILOT_PX4

    def targets(self) -> list:
        return self.autopilot.of_type("LANDING_TARGET")


def _spec(profile: str, name: str, offset: int) -> list[str]:
    prof = load_profile(profile)
    prof.port_offset = offset
    return next(s.argv for s in prof.children() if s.name == name)


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Deployment]:
    root = tmp_path_factory.mktemp("bus")
    secrets = root / "secrets"
    provision(secrets, vehicle="uav0", router_hosts=["127.0.0.1"])
    mp = pytest.MonkeyPatch()
    mp.setenv("NSL_SECRETS", str(secrets))
    port = free_port()  # a TCP port that is free now; the profiles' 7447 may be taken on this host
    offset = port - 7447
    key = read_signing_key(secrets / "vehicle" / "mavlink.key")
    autopilot = Peer(key)
    router = _spec("edge", "router", offset)
    gateway = _spec("edge", "gateway", offset)
    i = gateway.index("--mavlink")
    gateway[i + 1] = f"udpout:127.0.0.1:{autopilot.port}"  # the autopilot played here
    gateway += ["--require", "ranker", "--log-level", "warning"]
    procs: list[subprocess.Popen] = []
    try:
        procs.append(subprocess.Popen(router, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True))
        line = procs[0].stdout.readline()
        assert f"listening on tls/127.0.0.1:{port}" in line and "mutual TLS, access control on" in line, line
        procs.append(subprocess.Popen(gateway, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        dep = Deployment(secrets, f"tls/127.0.0.1:{port}", autopilot, procs)
        wait_until(lambda: (dep.pump_autopilot(), dep.autopilot.dest is not None)[1], 60, "the gateway's first message")
        yield dep
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        autopilot.close()
        mp.undo()


def _proposal(frame_id: int) -> bytes:
    now = time.time_ns()
    return encode(Proposal(vehicle="uav0", frame_id=frame_id, stamp_ns=now - 50_000_000, produced_ns=now, status="ok",
                           mission="safe", region_id=7, touchdown_px=(320.0, 240.0), angle_x=0.05, angle_y=-0.03,
                           distance_m=20.0, size_rad=(0.1, 0.08), score=0.9))


def _inject(session: zenoh.Session, seconds: float, dep: Deployment) -> None:
    """What an attacker that got a session does: the ranker's liveliness token, then proposals."""
    token = session.liveliness().declare_token(KEYS.alive("ranker"))
    try:
        end, fid = time.monotonic() + seconds, 0
        while time.monotonic() < end:
            fid += 1
            session.put(KEYS.proposal, _proposal(fid))
            dep.pump_autopilot()
            time.sleep(0.05)
    finally:
        token.undeclare()


def _foreign_cert(tmp: Path) -> tuple[Path, Path, Path]:
    """A self-made CA and a certificate claiming to be the ranker: not signed by the pair's CA."""
    provision(tmp, router_hosts=["127.0.0.1"])
    return tmp / "vehicle" / "ca.pem", tmp / "vehicle" / "ranker.pem", tmp / "vehicle" / "ranker.key"


def test_clients_without_credentials_can_neither_read_nor_propose(deployment: Deployment, tmp_path: Path) -> None:
    dep = deployment
    port = dep.endpoint.rsplit(":", 1)[1]
    observer = dep.session("ground", "ground")  # sees whatever reaches nsl/**
    seen: list[str] = []
    observer.declare_subscriber("nsl/**", lambda s: seen.append(str(s.key_expr)))
    f_ca, f_cert, f_key = _foreign_cert(tmp_path / "foreign")
    attackers = {
        "plain tcp": {"connect/endpoints": [f"tcp/127.0.0.1:{port}"]},
        "tls, no client certificate": {"connect/endpoints": [dep.endpoint],
                                       "transport/link/tls/root_ca_certificate": str(dep.secrets / "vehicle" / "ca.pem")},
        "tls, no client certificate, server not verified": {
            "connect/endpoints": [dep.endpoint],
            "transport/link/tls/root_ca_certificate": str(f_ca), "transport/link/tls/verify_name_on_connect": False},
        "tls, ranker certificate of another CA": {
            "connect/endpoints": [dep.endpoint], "transport/link/tls/root_ca_certificate": str(dep.secrets / "vehicle" / "ca.pem"),
            "transport/link/tls/connect_certificate": str(f_cert), "transport/link/tls/connect_private_key": str(f_key),
            "transport/link/tls/enable_mtls": True},
    }
    refused: dict[str, str] = {}
    for name, settings in attackers.items():
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("scouting/multicast/enabled", "false")
        for k, v in settings.items():
            conf.insert_json5(k, json.dumps(v))
        got: list[str] = []
        try:
            s = zenoh.open(conf)
        except zenoh.ZError as exc:
            refused[name] = str(exc).split(" at ")[0]
            continue
        with s:  # had it connected: it must still read nothing and get nothing through
            s.declare_subscriber("nsl/**", lambda smp, got=got: got.append(str(smp.key_expr)))
            _inject(s, 1.0, dep)
        assert got == [], f"{name} read {got[:3]}"
    assert set(refused) == set(attackers), f"connected: {set(attackers) - set(refused)}"
    for _ in range(20):
        dep.pump_autopilot()
        time.sleep(0.05)
    assert dep.targets() == []
    assert KEYS.proposal not in seen and KEYS.alive("ranker") not in seen
    observer.close()


def test_only_the_ranker_identity_gets_a_proposal_to_the_autopilot(deployment: Deployment) -> None:
    dep = deployment
    before = len(dep.targets())
    for part, identity in (("ground", "ground"), ("vehicle", "camera"), ("vehicle", "gateway")):
        with dep.session(part, identity) as s:  # authenticated, but not the ranker
            _inject(s, 1.5, dep)
        assert len(dep.targets()) == before, f"{identity}'s proposals reached the autopilot"
    # The positive control: the ranker's certificate, same messages.
    with dep.session("vehicle", "ranker") as s:
        token = s.liveliness().declare_token(KEYS.alive("ranker"))
        fid = [0]

        def turn() -> bool:
            fid[0] += 1
            s.put(KEYS.proposal, _proposal(fid[0]))
            dep.pump_autopilot()
            return len(dep.targets()) >= before + 3

        wait_until(turn, 30, "LANDING_TARGETs from the ranker's proposals", step_s=0.05)
        token.undeclare()
    # MAVLink 2 signing on by default in the edge profile: the autopilot's keyed parser accepted
    # them, and each carries a signature.
    assert all(getattr(m, "_signed", False) for m in dep.targets())


def test_only_the_ground_identity_puts_a_mission(deployment: Deployment) -> None:
    dep = deployment
    got: list[Mission] = []
    with dep.session("vehicle", "ranker") as ranker:  # the mission's consumer
        ranker.declare_subscriber(KEYS.mission, lambda s: got.append(decode(s.payload.to_bytes())))
        time.sleep(0.5)
        for identity in ("camera", "gateway", "segmenter"):
            with dep.session("vehicle", identity) as s:
                for _ in range(5):
                    s.put(KEYS.mission, encode(Mission(vehicle="uav0", mode="emergency", target_px=(10.0, 10.0))))
                    time.sleep(0.05)
        time.sleep(0.5)
        assert got == [], "a vehicle identity put a mission"
        with dep.session("ground", "ground") as ground:
            wait_until(lambda: (ground.put(KEYS.mission, encode(Mission(vehicle="uav0", mode="rescue",
                                                                        target_px=(5.0, 5.0)))), bool(got))[1],
                       20, "the ground's mission at the ranker", step_s=0.1)
    assert {m.mode for m in got} == {"rescue"}


def test_the_ground_cannot_write_vehicle_keys(deployment: Deployment) -> None:
    dep = deployment
    seen: list[bytes] = []
    with dep.session("vehicle", "reasoner") as reader:
        reader.declare_subscriber(f"{KEYS.root}/**", lambda s: seen.append(s.payload.to_bytes()))
        time.sleep(0.5)
        with dep.session("ground", "ground") as ground:
            for key in (KEYS.frame, KEYS.graph, KEYS.assessment, KEYS.telemetry, KEYS.gateway_status):
                ground.put(key, b"forged by the ground")
        with dep.session("vehicle", "pssg") as pssg:  # positive control: its own key
            wait_until(lambda: (pssg.put(KEYS.graph, b"pssg's graph"), b"pssg's graph" in seen)[1], 20,
                       "pssg's own key at a reader", step_s=0.1)
    assert b"forged by the ground" not in seen


def test_router_refuses_to_start_on_every_interface(tmp_path: Path) -> None:
    res = subprocess.run([sys.executable, "-m", "nsl_cli.main", "stack", "router", "--listen", "tcp/0.0.0.0:7999"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "leaves this machine" in res.stderr and "Traceback" not in res.stderr


def test_the_real_ground_station_works_under_the_access_control(deployment: Deployment) -> None:
    """The rules must not break the operator: with the ground's identity the ground station sees
    the gateway's liveliness and gets its health replies through the router."""
    dep = deployment
    res = subprocess.run([sys.executable, "-m", "nsl_cli.main", "ground", "view", "--headless", "--vehicle", "uav0",
                          "--mode", "client", "--connect", dep.endpoint,
                          "--zenoh-config", str(dep.secrets / "ground" / "ground.json5"), "--duration", "4"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "uav0/gateway is alive" in res.stdout
    replies = int(res.stdout.split("health replies ")[1].split(";")[0].split()[0])
    assert replies > 0


def test_only_the_ground_deploys_rules_and_only_the_reasoner_answers(deployment: Deployment) -> None:
    """`nsl rules deploy` under the access control: a real reasoner stage with the reasoner's
    identity answers the ground's rule set; a vehicle identity's deploy gets no answer, and a
    vehicle identity cannot pose as the reasoner on `nsl/{v}/rules`."""
    import threading

    from nsl_reasoner.bridge import load_rules
    from nsl_reasoner.service import reasoner_stage
    from nsl_rulebench.deploy import send_rules
    from nsl_runtime import run_stage
    from nsl_schemas import RuleSetReply

    dep = deployment
    text, shipped = load_rules()
    stricter = text.replace("rel min_area_m2(13)", "rel min_area_m2(20)", 1)

    def opts(part: str, identity: str) -> ZenohOptions:
        return ZenohOptions(mode="client", connect=[dep.endpoint], config_file=dep.secrets / part / f"{identity}.json5")

    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=run_stage, args=(reasoner_stage("uav0"), "uav0", opts("vehicle", "reasoner"),
                                                      stop, ready), daemon=True)
    thread.start()
    try:
        assert ready.wait(20)
        forged = encode(RuleSetReply(vehicle="uav0", accepted=True, rules="forged.scl@00000000"))
        with dep.session("vehicle", "camera") as camera:
            camera.declare_queryable(KEYS.rules, lambda q: q.reply(KEYS.rules, forged))
            time.sleep(0.5)
            res = send_rules(opts("vehicle", "gateway"), "uav0", "stricter.scl", stricter, timeout_s=3)
            assert res.replies == [] and res.errors == [], "a vehicle identity deployed rules"
            ground = opts("ground", "ground")
            wait_until(lambda: bool(send_rules(ground, "uav0", "landing.scl", text, timeout_s=3).replies), 20,
                       "the reasoner's answer to the ground", step_s=0.2)
            res = send_rules(ground, "uav0", "stricter.scl", stricter, timeout_s=5)
        assert [(r.accepted, r.rules) for r in res.replies] == [(True, res.replies[0].offered)], res
        assert res.replies[0].rules.startswith("stricter.scl@") and "forged" not in res.replies[0].rules
    finally:
        stop.set()
        thread.join(10)
