"""Mission control and why / why-not through the shipped router's mutual TLS and access control
(docs/SECURITY.md): the ground's identity sets the mission and asks why, the ranker's identity
acknowledges and answers; a vehicle identity cannot change the mission. Real processes: the edge
profile's router (`nsl stack router` with the provisioned config), the real ranker stage with the
ranker's certificate, the `nsl mission` CLI with the ground's."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from nsl_ranker.service import UPSTREAM, ranker_stage
from nsl_runtime.profiles import load_profile
from nsl_runtime.provision import provision
from nsl_runtime.ranker_client import RankerClientError, ask_why, mission_status, set_mission
from nsl_runtime.stage import run_stage
from nsl_runtime.zconfig import ZenohOptions, open_session, zenoh_config
from nsl_schemas import Keys, encode
from nsl_schemas.messages import Mission

pytestmark = [pytest.mark.timeout(180), pytest.mark.slow]
KEYS = Keys("uav0")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return False


def _opts(secrets: Path, endpoint: str, part: str, identity: str) -> ZenohOptions:
    return ZenohOptions(mode="client", connect=[endpoint], config_file=secrets / part / f"{identity}.json5")


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    from nsl_pipeline import Pipeline
    from nsl_schemas.messages import Attitude
    from nsl_sim import render_scenario

    secrets = tmp_path_factory.mktemp("bus") / "secrets"
    provision(secrets, vehicle="uav0", router_hosts=["127.0.0.1"])
    mp = pytest.MonkeyPatch()
    mp.setenv("NSL_SECRETS", str(secrets))
    port = _free_port()
    prof = load_profile("edge")
    prof.port_offset = port - 7447
    router = next(s.argv for s in prof.children() if s.name == "router")
    proc = subprocess.Popen(router, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stop, ready = threading.Event(), threading.Event()
    try:
        line = proc.stdout.readline()
        assert f"listening on tls/127.0.0.1:{port}" in line and "access control on" in line, line
        endpoint = f"tls/127.0.0.1:{port}"
        thread = threading.Thread(target=run_stage, args=(ranker_stage("uav0"), "uav0",
                                                          _opts(secrets, endpoint, "vehicle", "ranker"), stop, ready),
                                  daemon=True)
        thread.start()
        assert ready.wait(30)
        sc = render_scenario("sil", 0, 0, frames=1, size=(240, 320))
        f = sc.frames[0]
        a = Pipeline(perception="gt").process(f.rgb, labels=f.labels, intrinsics=f.intrinsics, altitude_m=f.altitude_m,
                                              attitude=Attitude(roll=f.roll, pitch=f.pitch, yaw=f.yaw), frame_id=0,
                                              stamp_ns=f.stamp_ns)
        # The upstream stages' tokens and the assessment, each under its own identity.
        with open_session(zenoh_config(_opts(secrets, endpoint, "vehicle", "reasoner"))) as reasoner:
            others = [open_session(zenoh_config(_opts(secrets, endpoint, "vehicle", s))) for s in UPSTREAM if s != "reasoner"]
            tokens = [s.liveliness().declare_token(KEYS.alive(n)) for s, n in
                      zip([*others, reasoner], [*[n for n in UPSTREAM if n != "reasoner"], "reasoner"], strict=True)]
            with open_session(zenoh_config(_opts(secrets, endpoint, "ground", "ground"))) as ground:
                assert _wait(lambda: (reasoner.put(KEYS.assessment, encode(a.assessment)),
                                      mission_status(ground, "uav0", 1.0).latest_frame == 0)[1])
                yield secrets, endpoint, ground, a.proposal
            for t in tokens:
                t.undeclare()
            for s in others:
                s.close()
    finally:
        stop.set()
        proc.terminate()
        proc.wait(10)
        mp.undo()


def test_the_ground_sets_the_mission_and_asks_why_through_the_access_control(secured):
    secrets, endpoint, ground, proposal = secured
    ack = set_mission(ground, "uav0", "rescue", target_px=(150.0, 110.0), timeout_s=5.0)
    assert ack.accepted and ack.mission.mode == "rescue" and ack.mission.target_ground_m is not None
    answer = ask_why(ground, "uav0", proposal.region_id, "why", timeout_s=5.0)
    assert answer.found and any(c.status == "discharged" for c in answer.hazard_proofs)
    res = subprocess.run([sys.executable, "-m", "nsl_cli.main", "mission", "hold", "--mode", "client", "--connect",
                          endpoint, "--zenoh-config", str(secrets / "ground" / "ground.json5")],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert f"mission rescue hold (seq {ack.mission.seq + 1})" in res.stdout


def test_a_vehicle_identity_cannot_change_the_mission(secured):
    secrets, endpoint, ground, _ = secured
    before = mission_status(ground, "uav0", 5.0).mission
    with open_session(zenoh_config(_opts(secrets, endpoint, "vehicle", "camera"))) as camera:
        camera.put(KEYS.mission, encode(Mission(vehicle="uav0", mode="emergency", seq=before.seq + 1)))
        # Through the client: it may read what runs, but the router drops its put, so nothing acknowledges.
        with pytest.raises(RankerClientError, match="no acknowledgement") as exc:
            set_mission(camera, "uav0", "emergency", timeout_s=2.0)
        assert exc.value.kind == "no_ack"
    time.sleep(0.5)
    assert mission_status(ground, "uav0", 5.0).mission == before  # nothing it put reached the ranker
