"""A secured stage host and segmenter replicas through the real router (TLS + access control) on loopback.

One `nsl stack up` of the shipped edge profile, three variables away from its default layout
(`--set hosts=pssg+reasoner+ranker --set replicas=2 --set cpus=0,1`; `--only router --only
segmenter --only pssg`: the camera is played here, the gateway left out): the router with the
provisioned access control, two segmenter replicas with the segmenter's identity, each pinned to
its core, and one `nsl stage host` process holding
pssg, reasoner and ranker with its host identity (`nsl-uav0-host-pssg-reasoner-ranker`). The test
sends frames with the camera's identity and watches with the ground's: each frame is segmented by
one replica and ranked by the host; a replica that is killed is restarted by the supervisor and
takes its share again; and the host's identity is refused wherever none of its stages may write.
No timing is asserted: frames go one at a time, the next once the last one's proposal came.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import psutil
import pytest
import zenoh
from nsl_runtime.provision import provision
from nsl_runtime.replica import numbered_replica_id
from nsl_runtime.zconfig import Unreachable, ZenohOptions, open_session, zenoh_config
from nsl_schemas import CameraFrame, Health, Intrinsics, Keys, decode, encode
from nsl_schemas.messages import Mission, Proposal

pytestmark = [pytest.mark.timeout(420), pytest.mark.slow]
KEYS = Keys("uav0")
K = Intrinsics(fx=100.0, fy=100.0, cx=32.0, cy=24.0, width=64, height=48)
HOST = "host-pssg-reasoner-ranker"
R0, R1 = numbered_replica_id(0), numbered_replica_id(1)
# Each replica pinned to a core of its own where there are two (`--set cpus=A,B`, under taskset).
CORES = (sorted(os.sched_getaffinity(0)) * 2)[:2]
FORGED = b"forged by the host"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(cond: Callable[[], bool], timeout_s: float, what: str, step_s: float = 0.05) -> None:
    """Hang guard, not a performance bound."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(step_s)


@dataclass
class Stack:
    proc: subprocess.Popen
    log: Path
    secrets: Path
    endpoint: str
    observer: zenoh.Session  # the ground's identity: it may read every key of the vehicle
    seen: list[tuple[str, bytes]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    next_frame: int = 0

    def session(self, identity: str, part: str = "vehicle") -> zenoh.Session:
        conf = zenoh_config(ZenohOptions(mode="client", connect=[self.endpoint],
                                         config_file=self.secrets / part / f"{identity}.json5"))
        return open_session(conf)

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def on_sample(self, sample: zenoh.Sample) -> None:
        with self.lock:
            self.seen.append((str(sample.key_expr), sample.payload.to_bytes()))

    def of_key(self, key: str) -> list:
        with self.lock:
            raws = [raw for k, raw in self.seen if k == key]
        return [decode(raw) for raw in raws]

    def tokens(self, selector: str) -> set[str]:
        return {str(r.ok.key_expr) for r in self.observer.liveliness().get(selector, timeout=2) if r.ok is not None}

    def healths(self, stage: str) -> list[Health]:
        """Every answer to the stage's health query (each replica answers for itself)."""
        replies = self.observer.get(KEYS.health(stage), timeout=5, target=zenoh.QueryTarget.ALL,
                                    consolidation=zenoh.ConsolidationMode.NONE)
        return [decode(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]

    def replica_pid(self, replica: str) -> int | None:
        """The pid of the process the supervisor runs for `replica` (None between a death and its restart)."""
        for p in psutil.Process(self.proc.pid).children(recursive=True):
            try:
                cmd = p.cmdline()
                if p.status() == psutil.STATUS_ZOMBIE:
                    continue
            except psutil.Error:
                continue
            if "--replica-id" in cmd and cmd[cmd.index("--replica-id") + 1] == replica:
                return p.pid
        return None

    def run_frames(self, camera: zenoh.Publisher, n: int) -> list[int]:
        """Sends `n` frames one at a time, each once the last one's proposal came; their ids."""
        ids = []
        for _ in range(n):
            i, self.next_frame = self.next_frame, self.next_frame + 1
            img = np.zeros((48, 64, 3), np.uint8)
            img[:, : 8 + 3 * i % 40] = (40, 140, 40)  # a stripe of another width each frame
            camera.put(encode(CameraFrame(frame_id=i, stamp_ns=time.time_ns(), image=img, intrinsics=K, altitude_m=30.0)))
            wait_until(lambda i=i: any(p.frame_id == i for p in self.of_key(KEYS.proposal)), 120,
                       f"the proposal for frame {i}")
            ids.append(i)
        return ids

    def labels_per_frame(self, ids: list[int]) -> dict[int, int]:
        labels = [m.frame_id for m in self.of_key(KEYS.labels)]
        return {i: labels.count(i) for i in ids}


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    root = tmp_path_factory.mktemp("hosts")
    secrets = root / "secrets"
    provision(secrets, vehicle="uav0", router_hosts=["127.0.0.1"])
    port = _free_port()  # the profile's 7447 may be taken on this host
    env = {**os.environ, "NSL_SECRETS": str(secrets)}
    log = root / "stack.log"
    argv = [sys.executable, "-m", "nsl_cli.main", "stack", "up", "--profile", "edge",
            "--set", "hosts=pssg+reasoner+ranker", "--set", "replicas=2", "--set", f"cpus={CORES[0]},{CORES[1]}",
            "--only", "router", "--only", "segmenter", "--only", "pssg", "--port-offset", str(port - 7447)]
    proc = subprocess.Popen(argv, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT)
    endpoint = f"tls/127.0.0.1:{port}"
    observer = None
    try:
        deadline = time.monotonic() + 60
        while observer is None:  # the router comes up first
            try:
                observer = open_session(zenoh_config(ZenohOptions(mode="client", connect=[endpoint],
                                                                  config_file=secrets / "ground" / "ground.json5")))
            except Unreachable:
                assert proc.poll() is None, log.read_text()
                assert time.monotonic() < deadline, f"no router on {endpoint}:\n{log.read_text()}"
                time.sleep(0.2)
        st = Stack(proc, log, secrets, endpoint, observer)
        observer.declare_subscriber(f"{KEYS.root}/**", st.on_sample)
        wait_until(lambda: {KEYS.alive(s) for s in ("segmenter", "pssg", "reasoner", "ranker")} <= st.tokens(KEYS.alive_all)
                   and len(st.tokens(f"{KEYS.alive('segmenter')}/*")) == 2, 180,
                   "the liveliness of both replicas and the host's three stages")
        # Each replica logs the membership it sees: both must see both before the division holds.
        both = f"2 alive ({', '.join(sorted([R0, R1]))})"
        wait_until(lambda: all(f"segmenter replica {r}: {both}" in st.text() for r in (R0, R1)), 60,
                   "the replicas to see each other")
        yield st
    finally:
        if observer is not None:
            observer.close()
        proc.send_signal(signal.SIGINT)  # as Ctrl-C: the supervisor stops every stage it started
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_the_stack_runs_the_host_with_its_identity(stack: Stack) -> None:
    text = stack.text()
    assert f"identity {HOST}" in text  # what `nsl stack up` prints for the hosted stages
    host = re.search(r"started pssg\+reasoner\+ranker \(pid \d+\): (.*)", text)
    assert host is not None and f"{HOST}.json5" in host.group(1), text


def test_each_replica_runs_on_its_core(stack: Stack) -> None:
    for replica, core in ((R0, CORES[0]), (R1, CORES[1])):
        pid = stack.replica_pid(replica)
        assert pid is not None and psutil.Process(pid).cpu_affinity() == [core], (replica, core)


def test_replicas_and_the_host_run_the_pipeline_under_the_access_control(stack: Stack) -> None:
    with stack.session("camera") as camera:
        pub = camera.declare_publisher(KEYS.frame)
        wait_until(lambda: pub.matching_status.matching, 30, "a subscriber of the frames")
        ids = stack.run_frames(pub, 6)
        # Each frame segmented once, by one replica or the other, and every one ranked by the host.
        assert stack.labels_per_frame(ids) == {i: 1 for i in ids}
        wait_until(lambda: sorted(h.processed for h in stack.healths("segmenter")) == [3, 3], 30,
                   "each replica's count of three frames")
        assert {p.frame_id for p in stack.of_key(KEYS.proposal)} >= set(ids)
        assert all(isinstance(p, Proposal) and p.vehicle == "uav0" for p in stack.of_key(KEYS.proposal))
        # The ranker in the host serves the ground's mission through the router (its ranker rights).
        from nsl_runtime.ranker_client import set_mission

        status = set_mission(stack.observer, "uav0", "emergency", timeout_s=20)
        assert status.accepted and status.mission.mode == "emergency"
        stack.run_frames(pub, 1)
        assert stack.of_key(KEYS.proposal)[-1].mission == "emergency"


def test_a_killed_replica_is_restarted_by_the_supervisor_and_takes_its_share_again(stack: Stack) -> None:
    old = stack.replica_pid(R1)
    assert old is not None, stack.text()
    os.kill(old, signal.SIGKILL)
    wait_until(lambda: re.search(r"segmenter-r1 exited with -9; restarting", stack.text()) is not None, 60,
               "the supervisor's restart of the killed replica")
    # Its link dropped with it: the survivor sees it go before the next frame is sent to it alone.
    wait_until(lambda: f"segmenter replica {R0}: 1 alive ({R0})" in stack.text(), 60, "the survivor to see the loss")
    with stack.session("camera") as camera:
        pub = camera.declare_publisher(KEYS.frame)
        wait_until(lambda: pub.matching_status.matching, 30, "a subscriber of the frames")
        ids = stack.run_frames(pub, 2)  # meanwhile the survivor takes every frame
        assert all(n >= 1 for n in stack.labels_per_frame(ids).values())
        wait_until(lambda: stack.replica_pid(R1) not in (None, old) and len(stack.tokens(f"{KEYS.alive('segmenter')}/*")) == 2,
                   180, "the restarted replica's token")
        both = f"2 alive ({', '.join(sorted([R0, R1]))})"
        wait_until(lambda: all(stack.text().count(f"segmenter replica {r}: {both}") >= 2 for r in (R0, R1)), 60,
                   "both replicas to see each other again")
        assert psutil.Process(stack.replica_pid(R1)).cpu_affinity() == [CORES[1]]  # restarted as it was started
        ids = stack.run_frames(pub, 4)
        assert stack.labels_per_frame(ids) == {i: 1 for i in ids}
        # The new process answers for itself: two of the four frames are its own.
        wait_until(lambda: min(h.processed for h in stack.healths("segmenter")) == 2, 30,
                   "the restarted replica's two frames")


def test_the_host_identity_is_refused_outside_its_stages_rules(stack: Stack) -> None:
    """With the host's own credentials: nothing under another stage's keys, no command, no token of a
    stage it does not hold; its own stages' keys do get through (the positive control)."""
    with stack.session(HOST) as host:
        for key in (KEYS.frame, KEYS.labels, KEYS.gateway_status, KEYS.telemetry, KEYS.mission):
            host.put(key, FORGED)
        host.put(KEYS.mission, encode(Mission(vehicle="uav0", mode="rescue", target_px=(5.0, 5.0))))
        tokens = [host.liveliness().declare_token(k) for k in
                  (KEYS.alive("gateway"), KEYS.alive("camera"), f"{KEYS.alive('segmenter')}/forged")]
        answers = [r for r in host.get(KEYS.mission, timeout=3) if r.ok is not None]  # querying a command key
        probe = b"the host's own pssg key"
        wait_until(lambda: (host.put(KEYS.graph, probe), any(raw == probe for _, raw in stack.seen))[1], 30,
                   "the host's put on its own pssg key at the ground")
        assert answers == [], "the host identity queried the mission"
        forged = [k for k, raw in stack.seen if raw == FORGED]
        assert forged == [], f"the router let the host identity write {forged}"
        alive = stack.tokens(f"{KEYS.root}/alive/**")
        assert not {KEYS.alive("gateway"), KEYS.alive("camera"), f"{KEYS.alive('segmenter')}/forged"} & alive, alive
        assert all(m.mode != "rescue" for m in stack.of_key(KEYS.mission)), "the host identity put a mission"
        for t in tokens:
            t.undeclare()
    # The ground identity does get the mission query answered (by the ranker in the host).
    assert [r for r in stack.observer.get(KEYS.mission, timeout=10) if r.ok is not None]
