"""Replicas of a stage over real Zenoh sessions on loopback (nsl_runtime.replica).

Two real segmenter replicas (ONNX Runtime, the shipped model) share one frame stream: each frame
is segmented by exactly one of them while both are alive, and when one closes its session the
survivor takes every frame from the next one on. Downstream, the real PSSG stage drops a frame
older than the last it took and counts it as `late`, so its tracker sees one ordered stream.
No timing is asserted: frames go one at a time (the next once the last was answered).
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zenoh
from nsl_pssg.posteriors import from_labels
from nsl_runtime import ZenohOptions, run_stage, zenoh_config
from nsl_runtime.replica import FrameOrder, ReplicaSet, peek_frame_id, replicate
from nsl_schemas import CameraFrame, Health, Intrinsics, Keys, PssgGraph, SegmenterLabels, decode, encode

from .conftest import free_port

KEYS = Keys("uav0")
K = Intrinsics(fx=100.0, fy=100.0, cx=32.0, cy=24.0, width=64, height=48)


def _wait(cond, timeout: float = 20.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _run(stage, listen: str, connect: list[str]):
    stop, ready = threading.Event(), threading.Event()
    t = threading.Thread(target=run_stage, args=(stage, "uav0", ZenohOptions(listen=[listen], connect=connect), stop, ready),
                         daemon=True)
    t.start()
    assert ready.wait(30), f"{stage.name} did not come up"
    return stop, t


def _healths(session: zenoh.Session, stage: str) -> list[Health]:
    """Every answer to the stage's health query (each replica answers for itself)."""
    replies = session.get(KEYS.health(stage), timeout=5, target=zenoh.QueryTarget.ALL,
                          consolidation=zenoh.ConsolidationMode.NONE)
    return [decode(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]


def _health(session: zenoh.Session, stage: str) -> Health:
    got = _healths(session, stage)
    assert got, f"no health reply from {stage}"
    return got[0]


def _replicas(session: zenoh.Session, stage: str) -> set[str]:
    prefix = KEYS.alive(stage)
    return {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in session.liveliness().get(f"{prefix}/*", timeout=2)
            if r.ok is not None}


# ------------------------------------------------------------------------------ pure parts
def test_frame_order_drops_older_inputs_but_not_a_restarted_camera():
    o = FrameOrder()
    assert [o.late(f, s) for f, s in [(1, 10), (3, 30), (2, 20), (3, 30), (4, 40)]] == [False, False, True, True, False]
    assert not o.late(0, 50)  # the camera restarted: ids from 0, stamps later
    assert not o.late(1, 45)  # the clock stepped back: ids still count up
    assert not o.late(7, 0) and not o.late(7, 0)  # no capture stamp: cannot tell, never late


def test_replica_set_divides_frames_by_rank_among_the_alive():
    a, b = ReplicaSet("a"), ReplicaSet("b")
    assert [a.mine(i) for i in range(3)] == [True, True, True]  # alone: every frame
    assert a.update("b", True) == (0, 2) and b.update("a", True) == (1, 2)
    assert a.update("b", True) is None  # no change
    ids = range(10)
    mine_a = {i for i in ids if a.mine(i)}
    mine_b = {i for i in ids if b.mine(i)}
    assert mine_a.isdisjoint(mine_b) and mine_a | mine_b == set(ids)
    assert a.update("b", False) == (0, 1) and all(a.mine(i) for i in ids)
    assert b.update("b", False) is None  # a replica never loses itself
    with pytest.raises(ValueError, match="replica id"):
        ReplicaSet("a/b")


def test_peek_reads_the_frame_id_from_the_envelope_only():
    frame = CameraFrame(frame_id=41, stamp_ns=5, image=np.zeros((48, 64, 3), np.uint8), intrinsics=K)
    assert peek_frame_id(encode(frame)) == 41
    assert peek_frame_id(b"\x93\x01") is None and peek_frame_id(b"") is None


def test_a_stage_without_input_cannot_be_replicated():
    from nsl_runtime import Stage

    with pytest.raises(ValueError, match="no input"):
        replicate(Stage("camera", None, KEYS.frame, (), lambda m, c: None, tick=lambda c: False))


# ------------------------------------------------------------------------------ over Zenoh
def _image(i: int) -> np.ndarray:
    img = np.zeros((48, 64, 3), np.uint8)
    img[:, : 8 + i % 40] = (40, 140, 40)  # a stripe of another width each frame
    return img


def test_two_segmenter_replicas_share_the_frames_and_the_survivor_takes_all():
    from nsl_segmenter.service import segmenter_stage

    ports = [free_port() for _ in range(3)]
    eps = [f"tcp/127.0.0.1:{p}" for p in ports]
    sets = {"r0": ReplicaSet("r0"), "r1": ReplicaSet("r1")}
    got: dict[int, list[str]] = {}  # frame_id -> the model name of each labels message
    lock = threading.Lock()
    answered = threading.Condition(lock)

    def on_labels(sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes())
        with answered:
            got.setdefault(msg.frame_id, []).append(msg.model)
            answered.notify_all()

    # Each replica tags its output through the model name, so the test sees who took which frame.
    def tagged(name: str):
        stage = segmenter_stage("uav0")
        inner = stage.process

        def process(frame, ctx):
            out = inner(frame, ctx)
            out.model = name
            return out

        stage.process = process
        return replicate(stage, sets[name])

    stops = {}
    with zenoh.open(zenoh_config(ZenohOptions(listen=[eps[2]]))) as s, s.declare_subscriber(KEYS.labels, on_labels):
        stops["r0"] = _run(tagged("r0"), eps[0], [eps[2]])
        stops["r1"] = _run(tagged("r1"), eps[1], [eps[0], eps[2]])
        assert _wait(lambda: sets["r0"].view == (0, 2) and sets["r1"].view == (1, 2)), "replicas did not see each other"
        pub = s.declare_publisher(KEYS.frame)
        assert _wait(lambda: pub.matching_status.matching)
        lost: list[int] = []

        def send(i: int) -> None:
            frame = CameraFrame(frame_id=i, stamp_ns=time.time_ns(), image=_image(i), intrinsics=K, altitude_m=30.0)
            pub.put(encode(frame))
            with answered:
                if not answered.wait_for(lambda: i in got, timeout=20):
                    lost.append(i)

        for i in range(8):
            send(i)
        assert not lost, f"frames {lost} were taken by no replica"
        with lock:
            both = {i: list(v) for i, v in got.items()}
        assert all(len(v) == 1 for v in both.values()), f"a frame segmented twice: {both}"
        taken = {name: {i for i, v in both.items() if v == [name]} for name in sets}
        assert taken["r0"] == {0, 2, 4, 6} and taken["r1"] == {1, 3, 5, 7}
        assert _wait(lambda: sorted(h.processed for h in _healths(s, "segmenter")) == [4, 4])

        # r1 goes (its session closes, its liveliness with it); r0 takes every frame from the next on.
        stop1, t1 = stops.pop("r1")
        stop1.set()
        t1.join(20)
        assert not t1.is_alive()
        assert _wait(lambda: sets["r0"].view == (0, 1)), "the survivor did not see the replica go"
        assert _replicas(s, "segmenter") == {"r0"}
        assert "segmenter" in {str(r.ok.key_expr).rsplit("/", 1)[-1]
                               for r in s.liveliness().get(KEYS.alive_all, timeout=2) if r.ok is not None}
        for i in range(8, 14):
            send(i)
        assert not lost, f"frames {lost} lost after the survivor took over"
        with lock:
            after = {i: list(got[i]) for i in range(8, 14)}
        assert after == {i: ["r0"] for i in range(8, 14)}
        for stop, t in stops.values():
            stop.set()
            t.join(20)


def _labels(i: int, stamp: int) -> SegmenterLabels:
    lab = np.full((48, 64), 3, np.uint8)
    lab[:, 32:] = 7
    return SegmenterLabels(frame_id=i, stamp_ns=stamp, labels=lab, confidence=np.full((48, 64), 255, np.uint8),
                           posteriors=from_labels(lab), intrinsics=K, altitude_m=30.0)


def test_pssg_downstream_of_replicas_drops_late_frames_and_keeps_its_tracks():
    from nsl_pssg.service import pssg_stage

    ep = f"tcp/127.0.0.1:{free_port()}"
    ep_client = f"tcp/127.0.0.1:{free_port()}"
    graphs: list[PssgGraph] = []
    with zenoh.open(zenoh_config(ZenohOptions(listen=[ep_client]))) as s, \
            s.declare_subscriber(KEYS.graph, lambda smp: graphs.append(decode(smp.payload.to_bytes()))):
        stop, t = _run(pssg_stage("uav0"), ep, [ep_client])
        pub = s.declare_publisher(KEYS.labels)
        assert _wait(lambda: pub.matching_status.matching)
        t0 = time.time_ns()
        # Two replicas' outputs interleaved: 2 overtakes 1, 5 overtakes 4, and 3 arrives twice.
        order = [0, 2, 1, 3, 3, 5, 4, 6]
        for n, i in enumerate(order):
            pub.put(encode(_labels(i, t0 + i * 200_000_000)))
            assert _wait(lambda n=n: _health(s, "pssg").processed + _health(s, "pssg").late >= n + 1), f"input {n} unseen"
        h = _health(s, "pssg")
        stop.set()
        t.join(20)
    assert h.late == 3 and h.processed == 5 and h.errors == 0
    ids = [g.frame_id for g in graphs]
    assert ids == [0, 2, 3, 5, 6]
    stamps = [g.stamp_ns for g in graphs]
    assert stamps == sorted(stamps)
    # The tracker saw one ordered stream: the same two regions keep their track ids throughout.
    tracks = [sorted(r.id for r in g.regions) for g in graphs]
    assert all(t == tracks[0] for t in tracks) and len(tracks[0]) == 2


@pytest.mark.slow
def test_a_killed_replica_process_is_absorbed_by_the_other(tmp_path):
    """`nsl stage run segmenter --replica` twice as real processes; SIGKILL one: its link drops, its
    token goes, and the survivor takes every frame after that."""
    import signal
    import subprocess
    import sys

    eps = [f"tcp/127.0.0.1:{free_port()}" for _ in range(3)]

    def start(i: int) -> subprocess.Popen:
        others = [w for e in eps if e != eps[i] for w in ("--connect", e)]
        argv = [sys.executable, "-m", "nsl_cli.main", "stage", "run", "segmenter", "--replica", "--replica-id", f"p{i}",
                "--listen", eps[i], *others, "--log-level", "info"]
        return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=open(tmp_path / f"p{i}.log", "wb"))

    def log(i: int) -> str:
        return (tmp_path / f"p{i}.log").read_text(errors="replace")

    got: dict[int, int] = {}
    cond = threading.Condition()

    def on_labels(sample: zenoh.Sample) -> None:
        msg = decode(sample.payload.to_bytes())
        with cond:
            got[msg.frame_id] = got.get(msg.frame_id, 0) + 1
            cond.notify_all()

    procs = [start(0), start(1)]
    try:
        with zenoh.open(zenoh_config(ZenohOptions(listen=[eps[2]], connect=eps[:2]))) as s, \
                s.declare_subscriber(KEYS.labels, on_labels):
            # Each replica logs the membership it sees: wait until both see both.
            assert _wait(lambda: all("2 alive (p0, p1)" in log(i) for i in (0, 1)), 60), "replicas did not see each other"
            pub = s.declare_publisher(KEYS.frame)
            assert _wait(lambda: pub.matching_status.matching)

            def send(i: int) -> bool:
                pub.put(encode(CameraFrame(frame_id=i, stamp_ns=time.time_ns(), image=_image(i), intrinsics=K,
                                           altitude_m=30.0)))
                with cond:
                    return cond.wait_for(lambda: i in got, timeout=20)

            assert all(send(i) for i in range(4)), f"a frame was taken by no replica: {got}"
            assert _wait(lambda: sorted(h.processed for h in _healths(s, "segmenter")) == [2, 2])
            procs[1].send_signal(signal.SIGKILL)
            procs[1].wait(20)
            assert _wait(lambda: _replicas(s, "segmenter") == {"p0"}), "the killed replica's token stayed"
            assert _wait(lambda: "1 alive (p0)" in log(0)), "the survivor did not see the replica go"
            answered = [send(i) for i in range(4, 10)]
            assert all(answered), f"frames after the loss went unanswered: {answered}"
            assert all(got[i] == 1 for i in got), f"a frame segmented twice: {got}"
            # p1 had taken 2 (a stage counts a frame once its output is out: wait for the count)
            assert _wait(lambda: [h.processed for h in _healths(s, "segmenter")] == [len(got) - 2])
    finally:
        for p in procs:
            if p.poll() is None:
                p.terminate()
                p.wait(20)


def test_replica_options_refuse_misuse_with_one_line():
    from nsl_cli.main import app
    from typer.testing import CliRunner

    res = CliRunner().invoke(app, ["stage", "run", "segmenter", "--replica-id", "r0"])
    assert res.exit_code == 2 and "--replica-id only makes sense with --replica" in res.output
    res = CliRunner().invoke(app, ["stage", "run", "segmenter", "--replica", "--replica-id", "a/b"])
    assert res.exit_code == 2 and "replica id 'a/b' must match" in res.output and "Traceback" not in res.output


def test_ranker_window_survives_an_interleaved_stream():
    """Assessments arrive as two replicas upstream would interleave them (3 before 2): the ranker
    drops 2 as late, so its multi-frame window is never restarted by a capture stamp going back."""
    from nsl_pssg import PssgBuilder
    from nsl_ranker.service import UPSTREAM, ranker_stage
    from nsl_reasoner.bridge import Reasoner

    builder, reasoner = PssgBuilder(), Reasoner()
    t0 = time.time_ns()
    assessments = {}
    for i in range(5):
        lab = _labels(i, t0 + i * 200_000_000)
        graph = builder.build(lab.labels, lab.posteriors, None, K, altitude_m=30.0, frame_id=i, stamp_ns=lab.stamp_ns,
                              vehicle="uav0")
        assessments[i] = reasoner.assess(graph)
    ep, ep_client = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    proposals: dict[int, list[str]] = {}
    with zenoh.open(zenoh_config(ZenohOptions(listen=[ep_client]))) as s:
        tokens = [s.liveliness().declare_token(KEYS.alive(u)) for u in UPSTREAM]  # the pipeline is whole
        sub = s.declare_subscriber(KEYS.proposal, lambda smp: (m := decode(smp.payload.to_bytes())).frame_id >= 0
                                   and proposals.setdefault(m.frame_id, list(m.reasons)))
        stop, t = _run(ranker_stage("uav0"), ep, [ep_client])
        pub = s.declare_publisher(KEYS.assessment)
        assert _wait(lambda: pub.matching_status.matching)
        for n, i in enumerate([0, 1, 3, 2, 4]):
            pub.put(encode(assessments[i]))
            assert _wait(lambda n=n: (lambda h: h.processed + h.late)(_health(s, "ranker")) >= n + 1), f"input {n} unseen"
        assert _wait(lambda: 4 in proposals)
        h = _health(s, "ranker")
        stop.set()
        t.join(20)
        sub.undeclare()
        for tok in tokens:
            tok.undeclare()
    text = " ".join(proposals[4])
    assert "validated over 4 of 5 window frames" in text and "window restarted" not in text
    assert h.late == 1 and h.processed == 4 and sorted(proposals) == [0, 1, 3, 4]
