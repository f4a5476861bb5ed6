"""Large messages between two processes from Zenoh shared memory (`nsl_runtime.shm`), over real
sessions on tcp/127.0.0.1: a stage host in another process (shm_relay.py) relays a 0.9 MB camera
frame; the frame it publishes must arrive as a shared-memory payload, directly or through a router,
and as plain bytes (the same message) where shared memory is off on either side. The relay's session has Zenoh's own
transport_optimization off, so a payload that arrives shared came from the relay's pool."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from nsl_runtime import ZenohOptions, zenoh_config
from nsl_runtime.shm import ShmPool
from nsl_schemas import CameraFrame, Health, Intrinsics, Keys, decode, encode

KEYS = Keys("uav0")
RELAY = Path(__file__).with_name("shm_relay.py")
NO_IMPLICIT = "transport/shared_memory/transport_optimization/enabled:false"
SHM_OFF = "transport/shared_memory/enabled:false"


def _frame(i: int) -> CameraFrame:
    rng = np.random.default_rng(i)
    img = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    return CameraFrame(frame_id=i, stamp_ns=10 + i, image=img,
                       intrinsics=Intrinsics(fx=500, fy=500, cx=320, cy=240, width=640, height=480))


def _relay(endpoint: str, relay_cfg: list[str], my_cfg: list[str], router: bool = False
           ) -> tuple[list[tuple[bool, bytes]], dict]:
    """Sends frames to the relay process until three come back: [(arrived as SHM, bytes)], and the
    relay's pool counters. `router`: this process runs a router at `endpoint`, and the relay and
    this process's subscriber are its clients (the edge profile's shape)."""
    got: list[tuple[bool, bytes]] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        shared = sample.payload.as_shm() is not None
        with lock:
            got.append((shared, sample.payload.to_bytes()))  # a copy: no view outlives the sample

    with contextlib.ExitStack() as stack:
        if router:
            stack.enter_context(zenoh.open(zenoh_config(ZenohOptions(mode="router", listen=[endpoint], overrides=my_cfg))))
            opts = ZenohOptions(mode="client", connect=[endpoint], overrides=my_cfg)
        else:
            opts = ZenohOptions(listen=[endpoint], overrides=my_cfg)
        s = stack.enter_context(zenoh.open(zenoh_config(opts)))
        stack.enter_context(s.declare_subscriber(KEYS.labels, on_sample))
        relay_args = ["--client"] if router else []
        proc = subprocess.Popen([sys.executable, str(RELAY), *relay_args, endpoint, *relay_cfg], stdout=subprocess.PIPE,
                                text=True)
        try:
            pub = s.declare_publisher(KEYS.frame)
            end = time.monotonic() + 60
            i = 0
            while time.monotonic() < end and len(got) < 3:
                alive = [r for r in s.liveliness().get(KEYS.alive("relay"), timeout=1) if r.ok is not None]
                if alive:
                    pub.put(encode(_frame(i)))
                    i += 1
                time.sleep(0.2)
            assert len(got) >= 3, f"relay answered {len(got)} of {i} frames"
            # the stage's health says how its puts went out (Health.shm_puts)
            replies = [r.ok for r in s.get(KEYS.health("relay"), timeout=5) if r.ok is not None]
            assert replies, "no health reply from the relay"
            health = decode(replies[0].payload.to_bytes())
        finally:
            proc.terminate()
            out, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, out
    counts = json.loads(out.strip().splitlines()[-1])
    assert isinstance(health, Health) and set(health.shm_puts) == {"shared", "plain", "full"}
    assert all(health.shm_puts[k] <= counts[k] for k in health.shm_puts), (health.shm_puts, counts)
    assert sum(health.shm_puts.values()) >= len(got)
    return got, {**counts, "health": health.shm_puts}


def _check_frames(got: list[tuple[bool, bytes]]) -> None:
    for _shared, raw in got:
        msg = decode(raw)
        sent = _frame(msg.frame_id - 1)
        assert isinstance(msg, CameraFrame) and np.array_equal(msg.image, sent.image)


def test_a_large_message_crosses_processes_in_shared_memory(endpoint):
    got, counts = _relay(endpoint, [NO_IMPLICIT], [])
    _check_frames(got)
    assert all(shared for shared, _ in got)
    assert counts["enabled"] and counts["shared"] >= len(got) and counts["full"] == 0
    assert counts["health"]["shared"] >= len(got) and counts["health"]["plain"] == 0


def test_a_large_message_crosses_a_router_in_shared_memory(endpoint):
    got, counts = _relay(endpoint, [NO_IMPLICIT], [], router=True)
    _check_frames(got)
    assert all(shared for shared, _ in got) and counts["shared"] >= len(got)


def test_shared_memory_off_on_the_publisher_sends_plain_puts(endpoint):
    got, counts = _relay(endpoint, [SHM_OFF], [])
    _check_frames(got)
    assert not any(shared for shared, _ in got)
    assert not counts["enabled"] and counts["shared"] == 0 and counts["plain"] >= len(got)
    assert counts["health"]["shared"] == 0 and counts["health"]["plain"] >= len(got)


def test_a_subscriber_without_shared_memory_gets_the_same_bytes(endpoint):
    """As a subscriber on another host: the relay still puts from its pool, Zenoh sends the bytes."""
    got, counts = _relay(endpoint, [NO_IMPLICIT], [SHM_OFF])
    _check_frames(got)
    assert not any(shared for shared, _ in got)
    assert counts["shared"] >= len(got)


def test_the_pool_sends_small_payloads_plain_and_falls_back_when_full(endpoint):
    pool = ShmPool(pool_bytes=1 << 20, min_bytes=1024)
    got: list[tuple[bool, bytes]] = []
    with zenoh.open(zenoh_config(ZenohOptions(listen=[endpoint]))) as s, \
            s.declare_subscriber("nsl/test/shm", lambda smp: got.append((smp.payload.as_shm() is not None,
                                                                          smp.payload.to_bytes()))):
        pub = s.declare_publisher("nsl/test/shm")
        assert not pool.put(pub, b"x" * 100)  # below min_bytes
        assert pool.put(pub, b"y" * 300_000)
        end = time.monotonic() + 10
        while len(got) < 2 and time.monotonic() < end:
            time.sleep(0.02)
        time.sleep(0.2)  # the sample (and its buffer) is dropped once the callback returned
        provider = pool._get_provider()
        held = []  # every buffer taken, as by receivers that never let go
        while True:
            try:
                held.append(provider.alloc(100_000, zenoh.shm.GarbageCollect()))
            except zenoh.ZError:
                break
        assert not pool.put(pub, b"z" * 300_000) and pool.full == 1
        assert not pool.put(pub, b"w" * (2 << 20))  # larger than the pool
        end = time.monotonic() + 10
        while len(got) < 4 and time.monotonic() < end:
            time.sleep(0.02)
    assert (pool.shared, pool.plain) == (1, 3)
    assert [raw for _, raw in got] == [b"x" * 100, b"y" * 300_000, b"z" * 300_000, b"w" * (2 << 20)]
    assert got[1][0] and not got[2][0]


def test_pool_follows_the_session_config():
    assert ShmPool.for_config(zenoh_config(ZenohOptions())).enabled
    off = ShmPool.for_config(zenoh_config(ZenohOptions(overrides=[SHM_OFF])))
    assert not off.enabled
    sized = ShmPool.for_config(zenoh_config(ZenohOptions(overrides=[
        "transport/shared_memory/transport_optimization/pool_size:4194304",
        "transport/shared_memory/transport_optimization/message_size_threshold:65536"])))
    assert (sized.pool_bytes, sized.min_bytes) == (4 << 20, 65536)
