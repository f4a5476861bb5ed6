"""Replay of a real distributed run: every stage its own process on Zenoh over loopback (the supervisor
and a profile, as `nsl stack up` runs them), recorded off the bus by `record_bus` while a rule set is
hot-swapped in mid-run with `nsl_rulebench.deploy.send_rules`; the replay through the in-process
cores matches every assessment and proposal bit for bit, under both rule sets.
"""

from __future__ import annotations

import socket
import threading
import time
from pathlib import Path

import yaml
import zenoh
from nsl_eval.replay import record_bus, replay
from nsl_reasoner.bridge import load_rules, rules_identity
from nsl_rulebench.deploy import send_rules
from nsl_runtime import ZenohOptions, zenoh_config
from nsl_runtime.profiles import load_profile
from nsl_runtime.supervisor import Supervisor
from nsl_schemas import Keys, Proposal, decode

KEYS = Keys("uav0")
PIPELINE = ("segmenter", "pssg", "reasoner", "ranker")
N = 8
TEXT, SHIPPED_ID = load_rules()
AREA14 = TEXT.replace("rel min_area_m2(13)", "rel min_area_m2(14)", 1)


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _wait(cond, timeout: float, what: str, events: list[str]) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}; supervisor said: {events[-10:]}")


def test_a_distributed_run_with_a_hot_swap_replays_bit_for_bit(tmp_path: Path):
    ports = _free_ports(len(PIPELINE) + 1)
    endpoints = {name: f"tcp/127.0.0.1:{p}" for name, p in zip((*PIPELINE, "camera"), ports, strict=True)}
    stages = {name: {"listen": ep, "args": ["--log-level", "warning"]} for name, ep in endpoints.items()}
    stages["camera"]["args"] += ["--source", f"sim://sil/7?frames={N}&size=240x320", "--lockstep", "--max-frames",
                                 str(N), "--lockstep-timeout", "20"] + [a for s in (*PIPELINE, "recorder") for a in ("--wait-for", s)]
    path = tmp_path / "profile.yaml"
    path.write_text(yaml.safe_dump({"name": "test", "vehicle": "uav0", "mode": "peer", "stages": stages}))
    ground = ZenohOptions(connect=list(endpoints.values()))
    events: list[str] = []
    sup = Supervisor(load_profile(str(path)).children(), on_event=events.append, max_backoff_s=1.0)
    proposals: list[Proposal] = []
    stop, ready = threading.Event(), threading.Event()
    out: dict = {}
    recorder = threading.Thread(target=lambda: out.update(record_bus(ground, "uav0", tmp_path / "rec", stop=stop,
                                                                     ready=ready, token=KEYS.alive("recorder"))), daemon=True)
    with zenoh.open(zenoh_config(ground)) as s, \
            s.declare_subscriber(KEYS.proposal, lambda smp: proposals.append(decode(smp.payload.to_bytes()))):
        recorder.start()
        assert ready.wait(10)
        runner = threading.Thread(target=sup.run, daemon=True)
        runner.start()
        try:
            # waits end before pytest's 300 s timeout, so a stall fails with what the supervisor said
            _wait(lambda: len(proposals) >= 2, 120, "2 proposals", events)
            res = send_rules(ground, "uav0", "area14.scl", AREA14)
            assert res.accepted, res
            # the last frame's proposal: a frame lost on a busy machine does not stall the camera
            # (--lockstep-timeout) and the replay must match whatever the recording holds
            _wait(lambda: any(p.frame_id == N - 1 for p in proposals), 150, f"the proposal of frame {N - 1}", events)
            time.sleep(0.5)  # the last messages reach the recorder
        finally:
            stop.set()
            recorder.join(10)
            sup.stop.set()
            runner.join(30)
    assert out["records"]["camera/frame"] == N and not out["truncated"], out
    rules_seen = [p.rules for p in sorted(proposals, key=lambda p: p.frame_id) if p.frame_id >= 0]
    new_id = rules_identity("area14.scl", AREA14)
    # Proposal.rules follows the swap: the shipped set, then (unless the run ended first on a busy
    # machine) the new one from some frame on, never back
    assert rules_seen[0] == SHIPPED_ID and set(rules_seen) <= {SHIPPED_ID, new_id}
    assert rules_seen == sorted(rules_seen, key=lambda r: r == new_id)

    rep = replay(tmp_path / "rec")
    assert rep.ok, [d.format() for d in rep.differences]
    assert (rep.frames, rep.assessments, rep.proposals) == (N, N, N)
    assert rep.rules == list(dict.fromkeys(rules_seen))
