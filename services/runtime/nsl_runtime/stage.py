"""The loop every pipeline stage runs: subscribe, keep only the newest input, process, publish.

Zenoh's receive thread only copies bytes into a `LatestQueue`; decoding and the stage's work run
on the stage's own thread, so a slow stage drops stale frames instead of stalling Zenoh or growing
memory. A message that fails to decode, has the wrong schema or vehicle, or makes the core (or
anything else on the message's path) raise is counted by kind, logged once per kind and then at
most every `health.LOG_PERIOD_S`, and dropped; the stage keeps serving whatever arrives.

Several stages may share one process and one session (`nsl_runtime.stagehost`): a stage's output
then reaches a co-located consumer's queue as the message object itself (no encode / decode), and
goes on the bus only while someone there subscribes to its key (docs/DESIGN.md#messages).
"""

from __future__ import annotations

import collections
import contextlib
import gc
import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import zenoh
from nsl_schemas import Health, Keys, Message, SchemaError, decode, encode

from .health import HealthCounters
from .latest import LatestQueue
from .replica import FrameOrder
from .shm import ShmPool
from .zconfig import ZenohOptions

__all__ = ["Stage", "StageContext", "run_stage", "serve", "handle_message", "decode_paused", "stop_on_signals",
           "RECENT_FRAMES"]

log = logging.getLogger("nsl.stage")


# Frames whose (frame_id, process ms) a stage's health answer carries (the bench's per-hop overhead).
RECENT_FRAMES = 256


@dataclass
class StageContext:
    """What a stage's hooks may touch: the open session, its keys and counters, and `publish`.

    `local[key]`: in-process consumers of `key` (co-located stages' queues), called with the
    message object before it goes on the bus. `recent`: (frame_id, start of `process`, its
    output's `produced_ns`) of the latest frames in ns, newest last: a hop's overhead is the start
    minus the upstream output's `produced_ns` (everything between two stages' cores). `shm`: the
    process's shared-memory pool for large puts (`nsl_runtime.shm`; None: every put plain).
    """

    session: zenoh.Session
    keys: Keys
    counters: HealthCounters
    stop: threading.Event
    publishers: dict[str, Any] = field(default_factory=dict)
    order: FrameOrder = field(default_factory=FrameOrder)  # drops late inputs (nsl_runtime.replica)
    local: dict[str, list[Callable[[Message], None]]] = field(default_factory=dict)
    recent: collections.deque[tuple[int, int, int]] = field(default_factory=lambda: collections.deque(maxlen=RECENT_FRAMES))
    shm: ShmPool | None = None

    def drop(self, kind: str, what: str, exc: BaseException | None = None) -> None:
        """Counts a dropped input of `kind` and logs it, rate-limited per kind (any thread).

        `exc`: the exception to log with its traceback (a failure in code, not in the input).
        """
        unlogged = self.counters.on_error(what, kind)
        if unlogged is not None:
            more = f" (+{unlogged} more of this kind since the last line)" if unlogged else ""
            log.error("%s: dropped input (%s)%s: %s", self.counters.stage, kind, more, what, exc_info=exc)

    def _publisher(self, key: str) -> Any:
        pub = self.publishers.get(key)
        if pub is None:
            pub = self.publishers[key] = self.session.declare_publisher(key)
        return pub

    def wants(self, key: str) -> bool:
        """Whether anyone would get a message put on `key` now: an in-process consumer, or a
        subscriber on the bus that matches it. A stage skips making an output nobody reads (the
        downlink's digest and thumbnail) by asking first."""
        return bool(self.local.get(key)) or self._publisher(key).matching_status.matching

    def publish(self, key: str, message: Message) -> None:
        """Hands `message` to the in-process consumers of `key`, then puts it on the bus.

        With in-process consumers the bus copy is encoded only while a subscriber matches the key
        (the ground station, another host): nobody else listening costs no encoding. A large
        message goes out from the process's shared-memory pool where there is one (`shm`).
        """
        if self.stop.is_set():  # shutting down: a callback must not put on a publisher being undeclared
            return
        consumers = self.local.get(key)
        pub = self._publisher(key)
        if consumers:
            for deliver in consumers:
                deliver(message)
            if not pub.matching_status.matching:
                return
        if self.shm is not None:
            self.shm.put(pub, encode(message))
        else:
            pub.put(encode(message))

    def health(self) -> Health:
        """The counters' snapshot with the latest frames' process times."""
        snap = self.counters.snapshot()
        snap.frame_times = list(self.recent)
        if self.shm is not None:
            snap.shm_puts = self.shm.counts()
        return snap


@dataclass
class Stage:
    """A stage's wiring. `process(msg, ctx)` is the core call: input message in, output out (or None).

    `setup(ctx, stack)` may declare extra Zenoh resources (queryables, liveliness subscribers),
    entering them into `stack` so leaving the stage closes them.
    """

    name: str
    input_key: str | None
    output_key: str | None
    accepts: tuple[type[Message], ...]
    process: Callable[[Message, StageContext], Message | None]
    setup: Callable[[StageContext, contextlib.ExitStack], None] | None = None
    queue_len: int = 1
    # A source stage (camera) has no input: `tick(ctx)` is called in a loop instead of `process`.
    tick: Callable[[StageContext], bool] | None = None


def run_stage(
    stage: Stage,
    vehicle: str,
    zopts: ZenohOptions,
    stop: threading.Event | None = None,
    ready: threading.Event | None = None,
) -> HealthCounters:
    """Runs `stage` until `stop` is set (or, for a source, until `tick` returns False)."""
    from .stagehost import run_host

    return run_host([stage], vehicle, zopts, stop, ready)[stage.name]


def serve(stage: Stage, ctx: StageContext, inbox: LatestQueue[bytes | Message]) -> None:
    """The stage's loop: the newest input from `inbox` through `handle_message` until `ctx.stop`."""
    while not ctx.stop.is_set():
        raw = inbox.get(timeout=0.1)
        if raw is None:
            continue
        try:
            handle_message(stage, ctx, raw)
        except Exception as exc:  # anything a message can trigger; only the process ending stops the loop
            ctx.drop(f"unexpected:{type(exc).__name__}", f"{stage.input_key}: {type(exc).__name__}: {exc}", exc)


def handle_message(stage: Stage, ctx: StageContext, raw: bytes | Message) -> None:
    """One turn of the loop: decode `raw` (bytes from the bus; a co-located stage's message object
    skips this), check schema and vehicle, process, publish; a failure is dropped and counted by
    kind (decode, schema, vehicle, process:<exception>). Raises only on a bug of its own."""
    t0 = time.perf_counter()
    if isinstance(raw, Message):
        msg = raw
    else:
        try:
            msg = decode_paused(raw)
        except SchemaError as exc:
            ctx.drop("decode", f"{stage.input_key}: {exc}")
            return
    if not isinstance(msg, stage.accepts):
        ctx.drop("schema", f"{stage.input_key}: schema {msg.SCHEMA} is not one of {[c.SCHEMA for c in stage.accepts]}")
        return
    if msg.vehicle != ctx.keys.vehicle:
        ctx.drop("vehicle", f"{stage.input_key}: message for vehicle {msg.vehicle!r} on {ctx.keys.vehicle!r}'s key")
        return
    if ctx.order.late(msg.frame_id, msg.stamp_ns):  # older than the last input taken: replicas upstream
        ctx.counters.on_late()
        return
    started_ns = time.time_ns()  # the clock of produced_ns
    try:
        out = stage.process(msg, ctx)
    except Exception as exc:  # the core failed on this input; the stage must keep serving
        ctx.drop(f"process:{type(exc).__name__}", f"frame {msg.frame_id}: {type(exc).__name__}: {exc}", exc)
        return
    ended_ns = out.produced_ns if out is not None else time.time_ns()
    ctx.recent.append((msg.frame_id, started_ns, ended_ns))
    if out is not None and stage.output_key:
        ctx.publish(stage.output_key, out)
    ctx.counters.on_processed((time.perf_counter() - t0) * 1e3)


def decode_paused(raw: bytes) -> Message:
    """`decode` with Python's cyclic garbage collector paused: a message off the bus is up to about
    ten thousand small acyclic objects (an Assessment's regions, verdicts, proofs and facts), and
    the collections their allocation triggers would scan them, and in time the whole heap, while
    they are being built (nsl_reasoner.bridge pauses it around its core for the same reason).
    Nothing here makes a cycle, so nothing waits for the collector. The collector is per process:
    in a stage host only the thread that found it on turns it back on, perhaps while another
    thread's decode still runs (which then runs with it on: slower, never wrong)."""
    paused = gc.isenabled()
    if paused:
        gc.disable()
    try:
        return decode(raw)
    finally:
        if paused:
            gc.enable()


@contextlib.contextmanager
def stop_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT / SIGTERM while the block runs (main thread only)."""
    stop = threading.Event()

    def handler(signum: int, _frame: object) -> None:
        stop.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)
