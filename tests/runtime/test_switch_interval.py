"""A stage process serves with Python's thread switch interval at `SWITCH_INTERVAL_S` (or
`NSL_SWITCH_INTERVAL_MS`), read back from inside a stage's core while it handles a real message off a
Zenoh session on loopback; the process's own interval comes back when the last host ends."""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest
import zenoh
from nsl_runtime import Stage, ZenohOptions, zenoh_config
from nsl_runtime.stagehost import SWITCH_INTERVAL_ENV, SWITCH_INTERVAL_S, run_host, switch_interval_s
from nsl_schemas import CameraFrame, Intrinsics, Keys, Mission, encode

KEYS = Keys("uav0")
OWN = 0.004  # the test process's interval before a host starts (not Python's default, not the host's)


@pytest.fixture
def own_interval():
    saved = sys.getswitchinterval()
    sys.setswitchinterval(OWN)
    yield
    sys.setswitchinterval(saved)


def _frame(i: int) -> bytes:
    return encode(CameraFrame(frame_id=i, stamp_ns=i + 1, image=np.zeros((2, 2, 3), np.uint8),
                              intrinsics=Intrinsics(fx=1, fy=1, cx=1, cy=1, width=2, height=2)))


def _serve_one(endpoint: str, **kw) -> list[float]:
    """Starts a one-stage host, puts frames on its input until its core ran once, stops it; the
    switch intervals its core saw."""
    seen: list[float] = []

    def core(frame: CameraFrame, _ctx) -> Mission:
        seen.append(sys.getswitchinterval())
        return Mission(frame_id=frame.frame_id, stamp_ns=frame.stamp_ns, mode="safe", target_px=(1.0, 2.0))

    stop, ready = threading.Event(), threading.Event()
    stage = Stage("probe", KEYS.frame, KEYS.labels, (CameraFrame,), core)
    th = threading.Thread(target=run_host, args=([stage], "uav0", ZenohOptions(listen=[endpoint]), stop, ready), kwargs=kw,
                          daemon=True)
    th.start()
    try:
        assert ready.wait(10)
        with zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint]))) as s:
            pub = s.declare_publisher(KEYS.frame)
            end = time.monotonic() + 10
            i = 0
            while not seen and time.monotonic() < end:
                pub.put(_frame(i))
                i += 1
                time.sleep(0.05)
    finally:
        stop.set()
        th.join(10)
    assert not th.is_alive()
    return seen


def test_a_stage_serves_with_the_short_switch_interval_and_restores_the_process_one(endpoint, own_interval, monkeypatch):
    monkeypatch.delenv(SWITCH_INTERVAL_ENV, raising=False)
    seen = _serve_one(endpoint)
    assert seen and set(seen) == {SWITCH_INTERVAL_S}
    assert SWITCH_INTERVAL_S < 0.005  # shorter than CPython's default, or the setting is pointless
    assert sys.getswitchinterval() == OWN


def test_the_environment_and_the_argument_set_it(endpoint, own_interval, monkeypatch):
    monkeypatch.setenv(SWITCH_INTERVAL_ENV, "2.5")
    assert switch_interval_s() == 0.0025
    assert set(_serve_one(endpoint)) == {0.0025}
    assert set(_serve_one(endpoint, switch_s=0.003)) == {0.003}  # the argument wins over the environment
    assert sys.getswitchinterval() == OWN


@pytest.mark.parametrize("bad", ["fast", "0", "-1", "5000", "nan"])
def test_a_bad_environment_value_is_a_one_line_error_naming_the_variable(bad, own_interval, monkeypatch):
    monkeypatch.setenv(SWITCH_INTERVAL_ENV, bad)
    with pytest.raises(ValueError, match=rf"^{SWITCH_INTERVAL_ENV}={bad!r}: must be a number of milliseconds in \(0, 1000\]$"):
        switch_interval_s()
    stage = Stage("probe", KEYS.frame, KEYS.labels, (CameraFrame,), lambda m, c: None)
    with pytest.raises(ValueError, match=SWITCH_INTERVAL_ENV):  # before any session opens
        run_host([stage], "uav0", ZenohOptions())
    assert sys.getswitchinterval() == OWN


def test_two_hosts_in_one_process_restore_only_when_the_last_ends(endpoint, own_interval, monkeypatch):
    monkeypatch.delenv(SWITCH_INTERVAL_ENV, raising=False)
    stop, ready = threading.Event(), threading.Event()
    other = Stage("other", KEYS.graph, KEYS.assessment, (Mission,), lambda m, c: None)
    th = threading.Thread(target=run_host, args=([other], "uav0", ZenohOptions(), stop, ready), daemon=True)
    th.start()
    try:
        assert ready.wait(10)
        assert set(_serve_one(endpoint)) == {SWITCH_INTERVAL_S}
        assert sys.getswitchinterval() == SWITCH_INTERVAL_S  # the other host still runs
    finally:
        stop.set()
        th.join(10)
    assert sys.getswitchinterval() == OWN
