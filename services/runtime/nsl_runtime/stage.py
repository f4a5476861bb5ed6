"""The loop every pipeline stage runs: subscribe, keep only the newest input, process, publish.

Zenoh's receive thread only copies bytes into a `LatestQueue`; decoding and the stage's work run
on the stage's own thread, so a slow stage drops stale frames instead of stalling Zenoh or growing
memory. A message that fails to decode, has the wrong schema or vehicle, or makes the core (or
anything else on the message's path) raise is counted by kind, logged once per kind and then at
most every `health.LOG_PERIOD_S`, and dropped; the stage keeps serving whatever arrives.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import zenoh
from nsl_schemas import Keys, Message, SchemaError, decode, encode

from .health import HealthCounters
from .latest import LatestQueue
from .zconfig import ZenohOptions, open_session, zenoh_config

__all__ = ["Stage", "StageContext", "run_stage", "handle_message", "stop_on_signals"]

log = logging.getLogger("nsl.stage")


@dataclass
class StageContext:
    """What a stage's hooks may touch: the open session, its keys and counters, and `publish`."""

    session: zenoh.Session
    keys: Keys
    counters: HealthCounters
    stop: threading.Event
    publishers: dict[str, Any] = field(default_factory=dict)

    def drop(self, kind: str, what: str, exc: BaseException | None = None) -> None:
        """Counts a dropped input of `kind` and logs it, rate-limited per kind (any thread).

        `exc`: the exception to log with its traceback (a failure in code, not in the input).
        """
        unlogged = self.counters.on_error(what, kind)
        if unlogged is not None:
            more = f" (+{unlogged} more of this kind since the last line)" if unlogged else ""
            log.error("%s: dropped input (%s)%s: %s", self.counters.stage, kind, more, what, exc_info=exc)

    def publish(self, key: str, message: Message) -> None:
        pub = self.publishers.get(key)
        if pub is None:
            pub = self.publishers[key] = self.session.declare_publisher(key)
        pub.put(encode(message))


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


def _sample_bytes(sample: zenoh.Sample) -> bytes:
    return sample.payload.to_bytes()


def run_stage(
    stage: Stage,
    vehicle: str,
    zopts: ZenohOptions,
    stop: threading.Event | None = None,
    ready: threading.Event | None = None,
) -> HealthCounters:
    """Runs `stage` until `stop` is set (or, for a source, until `tick` returns False)."""
    stop = stop or threading.Event()
    keys = Keys(vehicle)
    counters = HealthCounters(stage.name, vehicle)
    inbox: LatestQueue[bytes] = LatestQueue(stage.queue_len)
    conf = zenoh_config(zopts)

    def on_sample(sample: zenoh.Sample) -> None:
        counters.on_received()
        if not inbox.put(_sample_bytes(sample)):
            counters.on_dropped()

    def on_health(query: zenoh.Query) -> None:
        query.reply(keys.health(stage.name), encode(counters.snapshot()))

    with contextlib.ExitStack() as stack:
        session = stack.enter_context(open_session(conf))
        ctx = StageContext(session=session, keys=keys, counters=counters, stop=stop)
        stack.enter_context(session.declare_queryable(keys.health(stage.name), on_health))
        if stage.output_key:
            ctx.publishers[stage.output_key] = stack.enter_context(session.declare_publisher(stage.output_key))
        if stage.setup is not None:
            stage.setup(ctx, stack)
        if stage.input_key:
            stack.enter_context(session.declare_subscriber(stage.input_key, on_sample))
        # Declared last: a stage is "alive" only once it can actually serve.
        stack.enter_context(session.liveliness().declare_token(keys.alive(stage.name)))
        log.info("%s serving on %s -> %s", stage.name, stage.input_key, stage.output_key)
        if ready is not None:
            ready.set()
        try:
            if stage.tick is not None:
                while not stop.is_set() and stage.tick(ctx):
                    pass
            else:
                _serve(stage, ctx, inbox)
        finally:
            inbox.close()
    return counters


def _serve(stage: Stage, ctx: StageContext, inbox: LatestQueue[bytes]) -> None:
    while not ctx.stop.is_set():
        raw = inbox.get(timeout=0.1)
        if raw is None:
            continue
        try:
            handle_message(stage, ctx, raw)
        except Exception as exc:  # anything a message can trigger; only the process ending stops the loop
            ctx.drop(f"unexpected:{type(exc).__name__}", f"{stage.input_key}: {type(exc).__name__}: {exc}", exc)


def handle_message(stage: Stage, ctx: StageContext, raw: bytes) -> None:
    """One turn of the loop: decode `raw`, check schema and vehicle, process, publish; a failure is dropped
    and counted by kind (decode, schema, vehicle, process:<exception>). Raises only on a bug of its own."""
    t0 = time.perf_counter()
    try:
        msg = decode(raw)
    except SchemaError as exc:
        ctx.drop("decode", f"{stage.input_key}: {exc}")
        return
    if not isinstance(msg, stage.accepts):
        ctx.drop("schema", f"{stage.input_key}: schema {msg.SCHEMA} is not one of {[c.SCHEMA for c in stage.accepts]}")
        return
    if msg.vehicle != ctx.keys.vehicle:
        ctx.drop("vehicle", f"{stage.input_key}: message for vehicle {msg.vehicle!r} on {ctx.keys.vehicle!r}'s key")
        return
    try:
        out = stage.process(msg, ctx)
    except Exception as exc:  # the core failed on this input; the stage must keep serving
        ctx.drop(f"process:{type(exc).__name__}", f"frame {msg.frame_id}: {type(exc).__name__}: {exc}", exc)
        return
    if out is not None and stage.output_key:
        ctx.publish(stage.output_key, out)
    ctx.counters.on_processed((time.perf_counter() - t0) * 1e3)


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
