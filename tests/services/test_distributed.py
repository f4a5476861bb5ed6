"""The distributed pipeline: every stage its own process on Zenoh over loopback.

One run feeds 20 simulator frames in lockstep and checks the proposals against the in-process
pipeline on the same frames; a second run exercises the faults: a killed reasoner is restarted
and proposals resume, malformed messages on every key are counted while stages keep serving, and
a stopped stage leaves liveliness and the ranker stops proposing.
"""

from __future__ import annotations

import os
import signal
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
import zenoh
from nsl_runtime import ZenohOptions, zenoh_config
from nsl_runtime.profiles import load_profile
from nsl_runtime.supervisor import Supervisor
from nsl_schemas import Attitude, Health, Keys, Proposal, VehicleTelemetry, decode, encode

KEYS = Keys("uav0")
PIPELINE = ("segmenter", "pssg", "reasoner", "ranker")
SCENARIO = ("sil", 7)  # sports ground: the shipped model finds sites there
SIZE = (240, 320)


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


class Running:
    """A supervised profile plus a test session connected to every stage."""

    def __init__(self, tmp_path: Path, camera_args: list[str]) -> None:
        ports = _free_ports(len(PIPELINE) + 1)
        self.endpoints = {name: f"tcp/127.0.0.1:{p}" for name, p in zip((*PIPELINE, "camera"), ports, strict=True)}
        stages = {name: {"listen": ep, "args": ["--log-level", "warning"]} for name, ep in self.endpoints.items()}
        stages["camera"]["args"] += camera_args + [a for s in PIPELINE for a in ("--wait-for", s)]
        path = tmp_path / "profile.yaml"
        path.write_text(yaml.safe_dump({"name": "test", "vehicle": "uav0", "mode": "peer", "stages": stages}))
        self.events: list[str] = []
        self.sup = Supervisor(load_profile(str(path)).children(), on_event=self.events.append, max_backoff_s=1.0)
        self.proposals: list[Proposal] = []
        self.session = zenoh.open(zenoh_config(ZenohOptions(connect=list(self.endpoints.values()))))
        self.sub = self.session.declare_subscriber(KEYS.proposal, self._on_proposal)
        self.thread = threading.Thread(target=self.sup.run, daemon=True)
        self.thread.start()

    def _on_proposal(self, sample: zenoh.Sample) -> None:
        self.proposals.append(decode(sample.payload.to_bytes()))

    def wait(self, cond, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return
            time.sleep(0.05)
        raise AssertionError(f"timed out waiting for {what}; supervisor said: {self.events[-10:]}")

    def health(self, stage: str) -> Health:
        for reply in self.session.get(KEYS.health(stage), timeout=5):
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes())
        raise AssertionError(f"no health reply from {stage}")

    def alive(self) -> set[str]:
        return {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in self.session.liveliness().get(KEYS.alive_all, timeout=2)
                if r.ok is not None}

    def close(self) -> None:
        self.sup.stop.set()
        self.thread.join(30)
        self.sub.undeclare()
        self.session.close()


def test_twenty_frames_match_the_in_process_pipeline(tmp_path):
    from nsl_pipeline import Pipeline
    from nsl_sim import render_scenario

    n = 20
    suite, index = SCENARIO
    run = Running(tmp_path, ["--source", f"sim://{suite}/{index}?frames={n}&size={SIZE[0]}x{SIZE[1]}", "--lockstep",
                             "--max-frames", str(n), "--lockstep-timeout", "0"])
    # The gateway's telemetry (attitude and local position): the camera stamps them on every frame
    # (a position only beside the autopilot's heading), and they ride the labels and the graph to the
    # ranker's ground track.
    where = (12.5, -3.25, -30.0)
    heading = Attitude(roll=0.01, pitch=-0.02, yaw=2.6)
    graphs: list = []
    sub_g = run.session.declare_subscriber(KEYS.graph, lambda smp: graphs.append(decode(smp.payload.to_bytes())))
    stop = threading.Event()

    def telemetry() -> None:
        while not stop.wait(0.05):
            run.session.put(KEYS.telemetry, encode(VehicleTelemetry(vehicle="uav0", stamp_ns=time.time_ns(),
                                                                    attitude=heading, local_ned_m=where)))

    pub = threading.Thread(target=telemetry, daemon=True)
    pub.start()
    try:
        run.wait(lambda: len(run.proposals) >= n, 900, f"{n} proposals")
    finally:
        stop.set()
        pub.join(5)
        sub_g.undeclare()
        run.close()
    got = run.proposals[:n]
    assert [p.frame_id for p in got] == list(range(n))  # in order, none dropped
    assert graphs and all(g.position_m == where[:2] and g.attitude == heading for g in graphs), \
        {(g.position_m, g.attitude) for g in graphs}

    scenario = render_scenario(suite=suite, index=index, run=0, frames=n, size=SIZE)
    pipe = Pipeline(perception="model")
    # Same inputs as the camera sent: pixels, pose and the capture stamps (speeds and the window use them).
    expected = [pipe.process(f.rgb, intrinsics=f.intrinsics, altitude_m=f.altitude_m, frame_id=i,
                             attitude=heading, stamp_ns=got[i].stamp_ns, position_m=where[:2]).proposal
                for i, f in enumerate(scenario.frames)]
    for a, b in zip(got, expected, strict=True):
        assert (a.status, a.region_id) == (b.status, b.region_id), f"frame {a.frame_id}"
        if a.status == "ok":
            np.testing.assert_allclose(a.touchdown_px, b.touchdown_px)
            # The posteriors cross the wire as uint16 steps (SegmenterLabels, POSTERIOR_ATOL = 1.5e-5):
            # the same decisions, scores within a few 1e-6.
            assert a.score == pytest.approx(b.score, abs=1e-4)
    assert any(p.status == "ok" for p in got)


def test_faults_restart_malformed_input_and_lost_liveliness(tmp_path):
    run = Running(tmp_path, ["--source", f"sim://sil/3?frames=5&size={SIZE[0]}x{SIZE[1]}", "--fps", "4", "--loop"])
    try:
        run.wait(lambda: len(run.proposals) >= 3, 180, "first proposals")

        # 1. kill the reasoner hard: the supervisor restarts it and proposals resume
        old = run.sup.pid("reasoner")
        os.kill(old, signal.SIGKILL)
        run.wait(lambda: run.sup.pid("reasoner") not in (None, old), 30, "reasoner restart")
        seen = len(run.proposals)
        run.wait(lambda: len(run.proposals) >= seen + 3, 120, "proposals after the restart")
        assert any("reasoner exited" in e for e in run.events)

        # 2. garbage on every input key: counted, logged, and the stages keep serving
        # A stage keeps only the newest input, so a live frame may supersede the garbage (counted as
        # dropped); keep sending until each stage has decoded one and counted the error.
        inputs = {"segmenter": KEYS.frame, "pssg": KEYS.labels, "reasoner": KEYS.graph, "ranker": KEYS.assessment}

        def garbage_counted() -> bool:
            pending = [s for s in PIPELINE if run.health(s).errors < 1]
            for s in pending:
                run.session.put(inputs[s], b"\x93not a message")
            return not pending

        run.session.put(KEYS.mission, b"\x93not a message")
        run.wait(garbage_counted, 60, "errors counted on every stage")
        seen = len(run.proposals)
        run.wait(lambda: len(run.proposals) >= seen + 2, 60, "proposals after malformed input")
        assert "msgpack" in run.health("segmenter").last_error

        # 3. stop the PSSG cleanly: it leaves liveliness and the ranker stops proposing
        assert "pssg" in run.alive()
        os.kill(run.sup.pid("pssg"), signal.SIGTERM)
        run.wait(lambda: "pssg" not in run.alive(), 30, "pssg to leave liveliness")
        run.wait(lambda: any(p.status == "no_safe_site" and any("pssg" in r for r in p.reasons) for p in run.proposals),
                 30, "the ranker's no-safe-site answer")
        time.sleep(1.0)
        settled = len(run.proposals)
        time.sleep(2.0)
        assert len(run.proposals) == settled  # nothing new without a PSSG
        assert run.proposals[-1].status == "no_safe_site"
    finally:
        run.close()
