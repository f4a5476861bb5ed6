"""`nsl rules stats --live`: rule statistics of a running system, from its Zenoh assessment stream.

Subscribes to `nsl/{vehicle}/reasoner/assessment` (`nsl_schemas.Keys`), decodes each message with
`nsl_schemas.decode` and adds it to a `RuleStats`; a payload that does not decode is counted and
skipped, as every receiver does (docs/DESIGN.md#messages). Runs until `duration_s`, `max_frames` or `stop`.
This is the thin Zenoh shell of the workbench; the statistics themselves are `stats.RuleStats`.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from .stats import RuleStats

__all__ = ["LiveResult", "collect_live"]


@dataclass
class LiveResult:
    stats: RuleStats
    received: int = 0
    errors: int = 0
    last_error: str = ""
    ended_by: str = ""


def collect_live(zopts, vehicle: str = "uav0", *, duration_s: float | None = 30.0, max_frames: int | None = None,
                 min_weight: float = 0.5, stop: threading.Event | None = None,
                 on_assessment: Callable | None = None, ready: threading.Event | None = None) -> LiveResult:
    """Collect rule statistics from the live stream. zopts: `nsl_runtime.ZenohOptions`.

    Raises ConnectionError when the Zenoh session cannot be opened.
    """
    import zenoh
    from nsl_runtime import zenoh_config
    from nsl_schemas import Keys, SchemaError, decode
    from nsl_schemas.messages import Assessment

    stop = stop or threading.Event()
    res = LiveResult(RuleStats(min_weight=min_weight))
    inbox: queue.Queue[bytes] = queue.Queue(maxsize=64)

    def on_sample(sample) -> None:
        try:
            inbox.put_nowait(sample.payload.to_bytes())
        except queue.Full:  # the statistics are not worth back-pressure on the stream
            res.errors += 1
            res.last_error = "inbox full: dropped an assessment"

    key = Keys(vehicle).assessment
    try:
        session = zenoh.open(zenoh_config(zopts))
    except Exception as exc:  # zenoh's own ZError for bad endpoints, ports in use
        raise ConnectionError(f"could not open the Zenoh session: {exc}") from None
    deadline = None if duration_s is None else time.monotonic() + duration_s
    try:
        sub = session.declare_subscriber(key, on_sample)
        if ready is not None:
            ready.set()
        while True:
            if stop.is_set():
                res.ended_by = "stop"
                break
            if deadline is not None and time.monotonic() >= deadline:
                res.ended_by = "duration"
                break
            if max_frames is not None and res.received >= max_frames:
                res.ended_by = "frames"
                break
            try:
                data = inbox.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                msg = decode(data)
            except SchemaError as e:
                res.errors += 1
                res.last_error = str(e)
                continue
            if not isinstance(msg, Assessment):
                res.errors += 1
                res.last_error = f"not an assessment on {key}: {type(msg).__name__}"
                continue
            res.received += 1
            res.stats.add(msg)
            if on_assessment is not None:
                on_assessment(msg)
        sub.undeclare()
    finally:
        session.close()
    return res
