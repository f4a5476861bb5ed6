"""The handoff between Zenoh's receive threads and the ground station's worker.

One drop-oldest ring per key expression, popped in arrival order across keys: a burst of camera
frames can only push out older camera frames, never the proposals or health replies, and the
worker still sees an assessment before the proposal made from it. `put` never blocks.
At most `max_keys` keys hold a ring at once (the ground station admits far fewer: `bounds`); an
item for one more key is dropped and counted under `bounds.OTHER_KEYS`.
"""

from __future__ import annotations

import collections
import itertools
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from .bounds import OTHER_KEYS, BoundedCounter

__all__ = ["Item", "Inbox"]

Kind = Literal["sample", "health", "why", "alive", "gone"]


@dataclass(frozen=True)
class Item:
    kind: Kind  # a subscribed sample, a health or why reply, a liveliness PUT ("alive") or DELETE ("gone")
    key: str
    payload: bytes = b""


class Inbox:
    """Bounded per-key rings; `depth(key)` gives each key's ring size (>= 1)."""

    def __init__(self, depth: Callable[[str], int], max_keys: int = 1024) -> None:
        self._depth = depth
        self.max_keys = max_keys
        self._rings: dict[str, collections.deque[tuple[int, Item]]] = {}
        self._seq = itertools.count()
        self._cond = threading.Condition()
        self._size = 0
        self._closed = False
        self.dropped = BoundedCounter()  # by key
        self.peak_keys = 0  # most keys holding a ring at once

    def put(self, item: Item) -> bool:
        """Queues `item`; returns False when the oldest item of its key was dropped for it."""
        with self._cond:
            ring = self._rings.get(item.key)
            if ring is None:
                if len(self._rings) >= self.max_keys:
                    self.dropped.add(OTHER_KEYS)
                    return False
                ring = self._rings[item.key] = collections.deque()
                self.peak_keys = max(self.peak_keys, len(self._rings))
            evicted = len(ring) >= max(1, self._depth(item.key))
            if evicted:
                ring.popleft()
                self.dropped.add(item.key)
                self._size -= 1
            ring.append((next(self._seq), item))
            self._size += 1
            self._cond.notify()
            return not evicted

    def get(self, timeout: float | None = None) -> Item | None:
        """The oldest queued item over all keys, or None after `timeout` s / once closed and empty."""
        with self._cond:
            if self._size == 0 and not self._closed:
                self._cond.wait(timeout)
            if self._size == 0:
                return None
            key = min((k for k, r in self._rings.items() if r), key=lambda k: self._rings[k][0][0])
            ring = self._rings[key]
            _, item = ring.popleft()
            if not ring:
                del self._rings[key]
            self._size -= 1
            return item

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    def __len__(self) -> int:
        with self._cond:
            return self._size
