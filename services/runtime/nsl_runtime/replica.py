"""Replicas of one stage sharing its input stream, and the frame order every stage keeps
(docs/DESIGN.md#deployment).

**Replicas.** The same stateless stage (the segmenter) runs in several processes, on one board or
on several, each started with `--replica` (`replicate`). Besides the stage's own liveliness token
`nsl/{v}/alive/{stage}` (Zenoh counts tokens of one key: the stage stays alive while any replica
is), each replica declares `nsl/{v}/alive/{stage}/{id}` and follows the others' tokens. Of the n
replicas alive it has rank r in the sorted ids and takes frame k iff ``k mod n == r``: while the
membership holds, every frame is processed by exactly one replica. A replica's frames are chosen
from the envelope before they are queued, so its newest-only queue holds only frames it will
process. When a token disappears (session closed, process killed: at once, the TCP link drops; a
board that loses power: after the Zenoh lease) the others re-divide from the next frame they
receive. At a change of membership one frame may be taken twice (the second copy arrives late
downstream and is dropped) or not at all (like a frame the newest-only queue drops).

Only a stage without state across frames may be replicated (`REPLICABLE`): the PSSG's tracker and
the ranker's window must see one ordered stream, which `FrameOrder` gives them. A profile starts N
replicas under the supervisor with `replicas: N` (nsl_runtime.profiles), ids `numbered_replica_id`.

**Frame order.** Replicas finish out of order. `FrameOrder` (one per stage, checked by the stage
loop after decoding) drops an input when neither its frame id nor its capture stamp is newer than
the last input the stage took, and the stage counts it as `late` in its health. A camera that
restarts counts frame ids from 0 again but stamps them later, and a clock stepped back keeps
counting frame ids up, so neither is mistaken for late frames; a second copy of a frame is late;
an input without a capture stamp (0) is never late.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import re
import socket
import threading
from typing import TYPE_CHECKING

import zenoh

from .latest import LatestQueue

if TYPE_CHECKING:  # the stage loop imports FrameOrder from here
    from .stage import Stage, StageContext

__all__ = ["FrameOrder", "ReplicaSet", "replicate", "default_replica_id", "numbered_replica_id", "peek_frame_id",
           "REPLICA_ID_RE", "REPLICABLE", "NOT_REPLICABLE"]

log = logging.getLogger("nsl.replica")

# A replica id is one chunk of a key expression.
REPLICA_ID_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")
# The stages `nsl stage run STAGE --replica` starts: stateless, one queued input.
REPLICABLE = ("segmenter",)
# Why each other process of the pipeline definition runs once (what a profile's `replicas:` says).
NOT_REPLICABLE = {
    "camera": "it is the source of the stream, not a consumer of it",
    "pssg": "its tracker keeps regions across frames",
    "reasoner": "the rule set is hot-swapped by one query answer per vehicle",
    "ranker": "its window spans frames",
    "gateway": "one MAVLink link to the autopilot",
    "router": "it is not a stage",
    "ground": "it is not a stage",
}


class FrameOrder:
    """The newest input a stage has taken; `late(frame_id, stamp_ns)` says whether an input is older.

    Not thread-safe: only the stage's own loop calls it.
    """

    def __init__(self) -> None:
        self.last: tuple[int, int] | None = None  # (frame_id, stamp_ns) of the last input taken

    def late(self, frame_id: int, stamp_ns: int) -> bool:
        """True for an input newer than the last one taken in neither frame id nor capture stamp (the
        caller drops it); otherwise the input is taken and becomes the last."""
        if not stamp_ns:
            return False
        last = self.last
        if last is not None and frame_id <= last[0] and stamp_ns <= last[1]:
            return True
        self.last = (frame_id, stamp_ns)
        return False


class ReplicaSet:
    """The alive replicas of one stage as this replica sees them (thread-safe: Zenoh's threads update it)."""

    def __init__(self, me: str) -> None:
        if not REPLICA_ID_RE.match(me):
            raise ValueError(f"replica id {me!r} must match {REPLICA_ID_RE.pattern} (it is part of a key expression)")
        self.me = me
        self._alive: set[str] = {me}
        self._view: tuple[int, int] = (0, 1)  # (rank, n)
        self._lock = threading.Lock()

    def update(self, replica: str, alive: bool) -> tuple[int, int] | None:
        """Records a replica's token appearing or going; the new (rank, n) when it changed, else None.
        This replica itself always counts as alive."""
        with self._lock:
            if alive:
                self._alive.add(replica)
            elif replica != self.me:
                self._alive.discard(replica)
            ids = sorted(self._alive)
            view = (ids.index(self.me), len(ids))
            changed = view != self._view
            self._view = view
            return view if changed else None

    @property
    def view(self) -> tuple[int, int]:
        """(rank of this replica, number of replicas alive)."""
        with self._lock:
            return self._view

    @property
    def alive(self) -> tuple[str, ...]:
        with self._lock:
            return tuple(sorted(self._alive))

    def mine(self, frame_id: int) -> bool:
        """Whether this replica takes frame `frame_id`."""
        rank, n = self.view
        return frame_id % n == rank


def default_replica_id() -> str:
    """`{host}-{pid}`, reduced to a key chunk: unique across the boards and processes of one vehicle."""
    return f"{_host_chunk()}-{os.getpid()}"


def numbered_replica_id(index: int) -> str:
    """`{host}-r{index}`: the id of a profile's replica `index` (`replicas:`, nsl_runtime.profiles),
    the same across its restarts and apart from another board's replicas of the same profile."""
    return f"{_host_chunk()}-r{index}"


def _host_chunk() -> str:
    return re.sub(r"[^A-Za-z0-9_-]", "_", socket.gethostname())[:40] or "host"


def peek_frame_id(raw: bytes) -> int | None:
    """The envelope's frame id read from the head of an encoded message (nsl_schemas.codec writes a
    msgpack map with the envelope first) without decoding the rest; None when it cannot be read."""
    import msgpack

    try:
        unpacker = msgpack.Unpacker(io.BytesIO(raw), read_size=256, raw=False)
        for _ in range(min(unpacker.read_map_header(), 8)):
            key = unpacker.unpack()
            if key == "frame_id":
                value = unpacker.unpack()
                return value if type(value) is int else None
            unpacker.skip()
    except Exception:  # whatever the bytes are, the stage's decode judges them
        return None
    return None


def replicate(stage: Stage, replica: str | ReplicaSet | None = None) -> Stage:
    """`stage` as one replica of its kind: takes its share of the input (see the module doc).

    `replica`: this replica's id (default `default_replica_id()`), or a `ReplicaSet` to follow the
    membership from outside. The returned stage subscribes to `stage.input_key` itself and runs
    `stage`'s checks and core on its loop thread (as a `tick`), so the health, publishers and
    liveliness of `run_stage` stay as they are. Raises ValueError for a stage without an input or
    a bad id.
    """
    from .stage import Stage, handle_message

    if stage.input_key is None or stage.tick is not None:
        raise ValueError(f"stage {stage.name} has no input to share: only a stage with an input can be replicated")
    members = replica if isinstance(replica, ReplicaSet) else ReplicaSet(replica or default_replica_id())
    inbox: LatestQueue[bytes] = LatestQueue(stage.queue_len)
    input_key = stage.input_key

    def on_member(sample: zenoh.Sample) -> None:
        replica = str(sample.key_expr).rsplit("/", 1)[-1]
        view = members.update(replica, sample.kind == zenoh.SampleKind.PUT)
        if view is not None:
            log.info("%s replica %s: %d alive (%s), takes frames with id mod %d == %d",
                     stage.name, members.me, view[1], ", ".join(members.alive), view[1], view[0])

    def setup(ctx: StageContext, stack: contextlib.ExitStack) -> None:
        if stage.setup is not None:
            stage.setup(ctx, stack)
        prefix = ctx.keys.alive(stage.name)

        def on_sample(sample: zenoh.Sample) -> None:
            raw = sample.payload.to_bytes()
            frame_id = peek_frame_id(raw)
            if frame_id is not None and not members.mine(frame_id):
                return  # another replica's frame
            ctx.counters.on_received()
            if not inbox.put(raw):
                ctx.counters.on_dropped()

        stack.callback(inbox.close)
        stack.enter_context(ctx.session.liveliness().declare_subscriber(f"{prefix}/*", on_member, history=True))
        stack.enter_context(ctx.session.liveliness().declare_token(f"{prefix}/{members.me}"))
        stack.enter_context(ctx.session.declare_subscriber(input_key, on_sample))
        log.info("%s replica %s: sharing %s with the replicas under %s/*", stage.name, members.me, input_key, prefix)

    def tick(ctx: StageContext) -> bool:
        raw = inbox.get(timeout=0.1)
        if raw is not None:
            try:
                handle_message(stage, ctx, raw)
            except Exception as exc:  # as the stage loop: only the process ending stops a stage
                ctx.drop(f"unexpected:{type(exc).__name__}", f"{input_key}: {type(exc).__name__}: {exc}", exc)
        return True

    return Stage(name=stage.name, input_key=None, output_key=stage.output_key, accepts=stage.accepts,
                 process=stage.process, setup=setup, queue_len=stage.queue_len, tick=tick)
