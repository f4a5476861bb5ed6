"""The stage shell over a real Zenoh session on loopback: bad input is counted, health answers,
liveliness follows the stage, and a slow stage drops old frames instead of queueing them."""

from __future__ import annotations

import gc
import threading
import time

import numpy as np
import pytest
import zenoh
from nsl_runtime import LatestQueue, Stage, ZenohOptions, run_stage, zenoh_config
from nsl_runtime.stage import decode_paused
from nsl_schemas import CameraFrame, Health, Intrinsics, Keys, Mission, SchemaError, decode, encode

KEYS = Keys("uav0")


def _frame(i: int) -> CameraFrame:
    return CameraFrame(frame_id=i, image=np.full((2, 2, 3), i % 255, np.uint8),
                       intrinsics=Intrinsics(fx=1, fy=1, cx=1, cy=1, width=2, height=2))


def _mission_from(frame: CameraFrame, _ctx) -> Mission:
    return Mission(frame_id=frame.frame_id, mode="safe", target_px=(float(frame.image[0, 0, 0]), 0.0))


def _start(stage: Stage, endpoint: str):
    stop, ready = threading.Event(), threading.Event()
    result: dict = {}
    t = threading.Thread(target=lambda: result.setdefault("c", run_stage(stage, "uav0", ZenohOptions(listen=[endpoint]), stop, ready)), daemon=True)
    t.start()
    assert ready.wait(10), "stage did not come up"
    return stop, t, result


def _client(endpoint: str) -> zenoh.Session:
    return zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint])))


def _wait(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _health(session: zenoh.Session, stage: str) -> Health:
    for reply in session.get(KEYS.health(stage), timeout=5):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes())
    raise AssertionError("no health reply")


def test_stage_processes_counts_bad_input_and_keeps_serving(endpoint):
    stage = Stage("echo", KEYS.frame, KEYS.mission, (CameraFrame,), _mission_from, queue_len=8)
    stop, thread, _ = _start(stage, endpoint)
    got: list[Mission] = []
    with _client(endpoint) as s, s.declare_subscriber(KEYS.mission, lambda smp: got.append(decode(smp.payload.to_bytes()))):
        time.sleep(0.3)
        pub = s.declare_publisher(KEYS.frame)
        pub.put(encode(_frame(1)))
        pub.put(b"\x00garbage")  # undecodable
        pub.put(encode(Mission(mode="safe")))  # valid message, wrong schema for this key
        pub.put(encode(_frame(2)))
        assert _wait(lambda: len(got) == 2)
        assert [m.frame_id for m in got] == [1, 2]
        h = _health(s, "echo")
        assert (h.received, h.processed, h.errors) == (4, 2, 2)
        assert "nsl.mission" in h.last_error or "schema" in h.last_error
    stop.set()
    thread.join(5)


def test_liveliness_token_follows_the_stage(endpoint):
    stage = Stage("echo", KEYS.frame, KEYS.mission, (CameraFrame,), _mission_from)
    with _client(endpoint) as s:
        events: list[tuple[str, str]] = []
        with s.liveliness().declare_subscriber(KEYS.alive_all, lambda smp: events.append((str(smp.key_expr), "PUT" if smp.kind == zenoh.SampleKind.PUT else "DELETE"))):
            stop, thread, _ = _start(stage, endpoint)
            assert _wait(lambda: ("nsl/uav0/alive/echo", "PUT") in events)
            stop.set()
            thread.join(5)
            assert _wait(lambda: ("nsl/uav0/alive/echo", "DELETE") in events)


def test_slow_stage_drops_oldest_instead_of_queueing(endpoint):
    seen: list[int] = []

    def slow(frame: CameraFrame, ctx):
        seen.append(frame.frame_id)
        time.sleep(0.2)
        return None

    stop, thread, _ = _start(Stage("slow", KEYS.frame, None, (CameraFrame,), slow), endpoint)
    with _client(endpoint) as s:
        time.sleep(0.3)
        pub = s.declare_publisher(KEYS.frame, congestion_control=zenoh.CongestionControl.BLOCK)  # counted: none dropped at the sender
        for i in range(30):
            pub.put(encode(_frame(i)))
        assert _wait(lambda: _health(s, "slow").received == 30)
        time.sleep(0.5)
        h = _health(s, "slow")
        assert h.dropped > 20  # queue of one: almost everything was superseded while busy
        assert seen[-1] == 29  # the newest frame is always processed
        assert h.processed + h.dropped == 30
    stop.set()
    thread.join(5)


def test_latest_queue_table():
    q: LatestQueue[int] = LatestQueue(2)
    assert q.put(1) and q.put(2)
    assert not q.put(3)  # evicts 1
    assert q.dropped == 1 and len(q) == 2
    assert q.get(0) == 2 and q.get(0) == 3 and q.get(0.01) is None
    q.close()
    assert q.get(None) is None  # a closed queue never blocks


def test_a_stage_knows_whether_anyone_wants_a_key(endpoint):
    # The camera's thumbnails and the ranker's digests are made only while someone subscribes.
    got: dict = {}

    def setup(ctx, _stack):
        got["ctx"] = ctx

    stop, thread, _ = _start(Stage("echo", KEYS.frame, KEYS.mission, (CameraFrame,), _mission_from, setup=setup), endpoint)
    try:
        ctx = got["ctx"]
        assert not ctx.wants(KEYS.thumbnail) and not ctx.wants(KEYS.digest)
        with _client(endpoint) as s, s.declare_subscriber(KEYS.thumbnail, lambda smp: None):
            assert _wait(lambda: ctx.wants(KEYS.thumbnail))
            assert not ctx.wants(KEYS.digest)  # another key: nobody
        assert _wait(lambda: not ctx.wants(KEYS.thumbnail))  # the subscriber went with its session
        ctx.local[KEYS.digest] = [lambda msg: None]  # a co-located consumer (nsl_runtime.stagehost)
        assert ctx.wants(KEYS.digest)
    finally:
        stop.set()
        thread.join(5)


def test_the_loop_decodes_with_the_collector_paused_and_resumes_it(monkeypatch):
    seen: list[bool] = []
    real = decode

    def spy(raw):  # what the collector's state is while the codec runs
        seen.append(gc.isenabled())
        return real(raw)

    msg = Mission(frame_id=3, stamp_ns=4, mode="safe", target_px=(1.0, 2.0))
    monkeypatch.setattr("nsl_runtime.stage.decode", spy)
    assert gc.isenabled()
    assert decode_paused(encode(msg)).frame_id == 3
    with pytest.raises(SchemaError):
        decode_paused(b"\x00not msgpack")
    assert seen == [False, False] and gc.isenabled()
    gc.disable()  # paused by someone else (the reasoner's core): left as it was found
    try:
        decode_paused(encode(msg))
        assert not gc.isenabled()
    finally:
        gc.enable()
