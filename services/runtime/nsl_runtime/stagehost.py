"""Several stages in one process over one Zenoh session (`nsl stage host pssg,reasoner,ranker`).

Each stage keeps what it has alone (docs/DESIGN.md#deployment): its own loop thread and newest-only
queue, health counters and queryable, liveliness token, publishers and `setup` resources. What
changes is delivery between co-located stages: a stage whose input key another stage of the host
produces is not subscribed to that key on the bus; the producer hands it the message object
itself (no encode, no decode: the schema and vehicle checks still run). Every output still goes on
the bus under the same key for everyone else (the ground station, another host), encoded only
while someone subscribes (`StageContext.publish`), a large one from the process's shared-memory
pool (`nsl_runtime.shm`). One stage is `run_stage`'s case.

A co-located consumer sees the producer's object: stages never mutate a message they received
(the in-process pipeline shares them the same way).

A stage process runs with Python's thread switch interval at `SWITCH_INTERVAL_S` (1 ms; CPython's
default is 5 ms): an input off the bus needs the GIL twice, in Zenoh's callback and in the stage
thread it wakes, and each waits up to the interval while another thread of the process runs Python
(a co-located stage, the reasoner's rules worker), so with the default a hop into a busy host
could wait about 10 ms (docs/DESIGN.md#deployment).
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
from collections.abc import Iterator, Sequence

import zenoh
from nsl_schemas import Keys, Message, encode

from .health import HealthCounters
from .latest import LatestQueue
from .shm import ShmPool
from .stage import Stage, StageContext, serve
from .zconfig import ZenohOptions, open_session, zenoh_config

__all__ = ["run_host", "HostError", "SWITCH_INTERVAL_S", "SWITCH_INTERVAL_ENV", "switch_interval_s", "switch_interval"]

log = logging.getLogger("nsl.stage")

SWITCH_INTERVAL_S = 0.001  # s; sys.setswitchinterval for a stage process
SWITCH_INTERVAL_ENV = "NSL_SWITCH_INTERVAL_MS"  # milliseconds, overrides SWITCH_INTERVAL_S
_MAX_SWITCH_INTERVAL_S = 1.0


class HostError(ValueError):
    """Stages that cannot share a host (two of one name, two producers of one key)."""


def _check(stages: Sequence[Stage]) -> None:
    if not stages:
        raise HostError("a stage host needs at least one stage")
    names = [s.name for s in stages]
    if len(set(names)) != len(names):
        raise HostError(f"stage host: a stage named twice in {names}")
    outputs = [s.output_key for s in stages if s.output_key]
    if len(set(outputs)) != len(outputs):
        raise HostError(f"stage host: two stages publish one key in {outputs}")


def switch_interval_s(environ: dict[str, str] | None = None) -> float:
    """The switch interval a stage process runs with, in s: `SWITCH_INTERVAL_ENV` (ms) where it is
    set, else `SWITCH_INTERVAL_S`. Raises ValueError naming the variable for a value that is not a
    number of milliseconds in (0, 1000]."""
    text = (os.environ if environ is None else environ).get(SWITCH_INTERVAL_ENV, "").strip()
    if not text:
        return SWITCH_INTERVAL_S
    try:
        value = float(text) / 1e3
    except ValueError:
        value = float("nan")
    if not 0.0 < value <= _MAX_SWITCH_INTERVAL_S:  # also false for nan
        raise ValueError(f"{SWITCH_INTERVAL_ENV}={text!r}: must be a number of milliseconds in (0, 1000]")
    return value


class _SwitchInterval:
    """sys.setswitchinterval for as long as any stage host of the process runs (tests run several
    in one process): the first to start saves the process's interval, the last to end restores it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._users = 0
        self._saved = sys.getswitchinterval()

    @contextlib.contextmanager
    def __call__(self, seconds: float) -> Iterator[None]:
        with self._lock:
            if self._users == 0:
                self._saved = sys.getswitchinterval()
            self._users += 1
            sys.setswitchinterval(seconds)
        try:
            yield
        finally:
            with self._lock:
                self._users -= 1
                if self._users == 0:
                    sys.setswitchinterval(self._saved)


switch_interval = _SwitchInterval()


def run_host(
    stages: Sequence[Stage],
    vehicle: str,
    zopts: ZenohOptions,
    stop: threading.Event | None = None,
    ready: threading.Event | None = None,
    switch_s: float | None = None,
) -> dict[str, HealthCounters]:
    """Runs `stages` on one session until `stop` is set or every stage's loop has ended (a source
    ends when its `tick` returns False); returns each stage's counters by name.

    `switch_s`: Python's thread switch interval while it runs, in s (None: `switch_interval_s()`);
    the process's own is restored when the last host of the process ends. A stage loop that raises
    stops the others, and the exception is raised here once all ended. Raises ValueError for a bad
    Zenoh configuration or `SWITCH_INTERVAL_ENV` value.
    """
    _check(stages)
    switch = switch_interval_s() if switch_s is None else switch_s
    if not 0.0 < switch <= _MAX_SWITCH_INTERVAL_S:
        raise ValueError(f"stage host: switch interval {switch!r} s must be in (0, {_MAX_SWITCH_INTERVAL_S:g}]")
    stop = stop or threading.Event()
    keys = Keys(vehicle)
    conf = zenoh_config(zopts)
    produced = {s.output_key: s.name for s in stages if s.output_key}
    counters = {s.name: HealthCounters(s.name, vehicle) for s in stages}
    inboxes: dict[str, LatestQueue[bytes | Message]] = {s.name: LatestQueue(s.queue_len) for s in stages}
    failures: list[BaseException] = []

    shm = ShmPool.for_config(conf)  # one pool for the process's large puts (nsl_runtime.shm)
    with contextlib.ExitStack() as stack:
        stack.enter_context(switch_interval(switch))
        session = stack.enter_context(open_session(conf))
        ctxs = {s.name: StageContext(session=session, keys=keys, counters=counters[s.name], stop=stop, shm=shm)
                for s in stages}
        for s in stages:
            ctx = ctxs[s.name]
            stack.enter_context(session.declare_queryable(keys.health(s.name), _health_reply(keys, s.name, ctx)))
            if s.output_key:
                ctx.publishers[s.output_key] = stack.enter_context(session.declare_publisher(s.output_key))
            if s.setup is not None:
                s.setup(ctx, stack)
        for s in stages:
            if not s.input_key:
                continue
            if s.input_key in produced:  # co-located producer: the object, not the bus
                ctxs[produced[s.input_key]].local.setdefault(s.input_key, []).append(
                    _enqueue(inboxes[s.name], counters[s.name]))
            else:
                stack.enter_context(session.declare_subscriber(s.input_key, _on_sample(inboxes[s.name], counters[s.name])))
        # Declared last: a stage is "alive" only once it can actually serve.
        for s in stages:
            stack.enter_context(session.liveliness().declare_token(keys.alive(s.name)))
            log.info("%s serving on %s -> %s%s", s.name, s.input_key, s.output_key,
                     f" (in-process from {produced[s.input_key]})" if s.input_key in produced else "")
        if ready is not None:
            ready.set()

        def loop(s: Stage) -> None:
            ctx = ctxs[s.name]
            try:
                if s.tick is not None:
                    while not stop.is_set() and s.tick(ctx):
                        pass
                else:
                    serve(s, ctx, inboxes[s.name])
            except BaseException as exc:  # re-raised by run_host; the other stages stop with it
                failures.append(exc)
                stop.set()
            finally:
                inboxes[s.name].close()

        if len(stages) == 1:
            loop(stages[0])
        else:
            threads = [threading.Thread(target=loop, args=(s,), name=f"nsl-{s.name}", daemon=True) for s in stages]
            for t in threads:
                t.start()
            for t in threads:
                while t.is_alive():
                    t.join(0.5)
    if failures:
        raise failures[0]
    return counters


def _on_sample(inbox: LatestQueue[bytes | Message], counters: HealthCounters):
    def on_sample(sample: zenoh.Sample) -> None:
        counters.on_received()
        if not inbox.put(sample.payload.to_bytes()):
            counters.on_dropped()

    return on_sample


def _enqueue(inbox: LatestQueue[bytes | Message], counters: HealthCounters):
    def deliver(message: Message) -> None:
        counters.on_received()
        if not inbox.put(message):
            counters.on_dropped()

    return deliver


def _health_reply(keys: Keys, name: str, ctx: StageContext):
    def on_health(query: zenoh.Query) -> None:
        query.reply(keys.health(name), encode(ctx.health()))

    return on_health
