"""A real stage loop on loopback Zenoh under hostile input: it survives every message, counts each
by kind and logs each kind once (then rate-limited)."""

from __future__ import annotations

import logging
import threading

import msgpack
import pytest
import zenoh
from nsl_runtime import HealthCounters, Stage, ZenohOptions, run_stage
from nsl_schemas import CameraFrame, Keys, Mission, Proposal, encode

from .test_stage import _client, _frame, _health, _start, _wait

KEYS = Keys("uav0")


def _until_answered(pub, got: list, frame_id: int) -> bool:
    """Puts a valid frame until the stage's answer arrives (our subscription may reach it late)."""

    def answered() -> bool:
        if not got:
            pub.put(encode(_frame(frame_id)))
        return bool(got)

    return _wait(answered)


def _overflow_frame() -> bytes:
    """The issue's message: an image shape whose int64 product wraps to 0, and no data."""
    wire = msgpack.unpackb(encode(_frame(1)), raw=False)
    wire["image"] = {"dtype": "|u1", "shape": [2**32, 2**32, 3], "data": b""}
    return msgpack.packb(wire, use_bin_type=True)


def _nan_proposal() -> bytes:
    wire = msgpack.unpackb(encode(Proposal(status="ok", mission="safe", region_id=1, touchdown_px=(1.0, 2.0))), raw=False)
    wire["angle_x"] = float("nan")
    return msgpack.packb(wire, use_bin_type=True)


class _Boom(Exception):
    """Not a ValueError: the loop must catch whatever the core raises."""


def _fragile(frame: CameraFrame, _ctx) -> Mission:
    if frame.frame_id == 13:
        raise _Boom("frame 13 always fails")
    if frame.frame_id == 14:
        raise KeyError("a core bug")
    return Mission(frame_id=frame.frame_id, mode="safe")


def test_stage_survives_hostile_messages_and_counts_them_by_kind(endpoint, caplog):
    caplog.set_level(logging.ERROR, logger="nsl.stage")
    stage = Stage("fragile", KEYS.frame, KEYS.mission, (CameraFrame, Proposal), _fragile, queue_len=512)
    stop, thread, _ = _start(stage, endpoint)
    got: list[int] = []
    with _client(endpoint) as s, s.declare_subscriber(KEYS.mission, lambda smp: got.append(1)):
        pub = s.declare_publisher(KEYS.frame, congestion_control=zenoh.CongestionControl.BLOCK)  # counted: none dropped at the sender
        hostile = [_overflow_frame()] * 50 + [_nan_proposal()] * 50 + [encode(_frame(13))] * 20 + [encode(_frame(14))]
        for raw in hostile:
            pub.put(raw)
        assert _until_answered(pub, got, 2)
        assert thread.is_alive()
        h = _health(s, "fragile")
        assert h.errors == len(hostile)
        assert h.error_kinds == {"decode": 100, "process:_Boom": 20, "process:KeyError": 1}
        assert h.processed >= 1
    stop.set()
    thread.join(5)
    lines = [r for r in caplog.records if r.name == "nsl.stage" and "dropped input" in r.getMessage()]
    # One line per kind while the period has not passed (a slow run may add one line per 10 s).
    assert 3 <= len(lines) < 3 + 10
    assert any(r.exc_info and r.exc_info[0] is _Boom for r in lines)  # code failures carry their traceback


def test_error_kinds_are_bounded_and_logging_rate_limited():
    c = HealthCounters("s", "uav0", log_period_s=3600)
    logged = [c.on_error(f"e{i}", kind=f"kind{i}") for i in range(100)]
    # The first of each kind is logged; kinds past the cap all count (and log) as "other".
    assert logged == [0] * 33 + [None] * 67
    assert len(c.error_kinds) == 33 and c.error_kinds["other"] == 68
    assert [c.on_error("again", kind="kind0") for _ in range(5)] == [None] * 5
    assert c.errors == 105 and c.snapshot().error_kinds["kind0"] == 6
    c.on_error("x" * 100_000)
    assert len(c.last_error) == 1000  # Health bounds its strings: a huge error text is cut, not refused


def test_error_log_reports_the_suppressed_count_once_the_period_passed():
    c = HealthCounters("s", "uav0", log_period_s=0.0)
    assert c.on_error("a", "k") == 0
    assert c.on_error("a", "k") == 0  # period 0: every error logs, none suppressed
    slow = HealthCounters("s", "uav0", log_period_s=3600)
    slow.on_error("a", "k")
    for _ in range(7):
        slow.on_error("a", "k")
    slow._unlogged["k"] = (slow._unlogged["k"][0] - 7200, slow._unlogged["k"][1])  # the period passed
    assert slow.on_error("a", "k") == 7


@pytest.mark.parametrize("payload", [b"", b"\xc1", b"\x91" * 100_000, msgpack.packb({"schema": "x" * 10**6, "v": 1})],
                         ids=["empty", "reserved byte", "deep nesting", "1 MB schema name"])
def test_stage_keeps_serving_after_each_payload(endpoint, payload):
    stage = Stage("echo", KEYS.frame, KEYS.mission, (CameraFrame,), _fragile, queue_len=8)
    stop, thread, _ = _start(stage, endpoint)
    got: list[int] = []
    with _client(endpoint) as s, s.declare_subscriber(KEYS.mission, lambda smp: got.append(1)):
        pub = s.declare_publisher(KEYS.frame)
        pub.put(payload)
        assert _until_answered(pub, got, 3)
        assert _health(s, "echo").error_kinds == {"decode": 1}
    stop.set()
    thread.join(5)


def test_run_stage_returns_counters_of_a_source_stage(endpoint):
    ticks = {"n": 0}

    def tick(_ctx) -> bool:
        ticks["n"] += 1
        return ticks["n"] < 3

    c = run_stage(Stage("src", None, None, (), lambda m, c: None, tick=tick), "uav0", ZenohOptions(listen=[endpoint]),
                  threading.Event())
    assert ticks["n"] == 3 and c.errors == 0
