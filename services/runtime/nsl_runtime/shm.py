"""Large puts from a Zenoh shared-memory buffer (docs/DESIGN.md#messages).

Between two sessions on one host Zenoh hands a shared-memory buffer over as a reference: the
receiver maps the publisher's segment and reads the bytes there, nothing crosses the socket but a
descriptor. Zenoh's own `transport_optimization` does the same for a plain put by copying the
payload into a pool of its own inside `put`; `ShmPool.put` instead copies the encoded message once
into a buffer it allocates and puts that, which takes the copy and the pool bookkeeping off Zenoh's
put path. Where the buffer cannot be shared (a subscriber on another host, or one whose session has
`transport/shared_memory/enabled` false) Zenoh sends its bytes as a plain payload: the receiver gets
the same bytes either way, so a decoder treats them as it treats any bytes off the bus.

Used for payloads of at least the config's `message_size_threshold` (3 KiB by default), from a
pool of its `pool_size` (16 MiB), created on the first such put. Everything else, a session
with shared memory off, a pool that cannot be created (no /dev/shm) or is full (receivers still
hold every buffer), goes out as the plain put, counted (`plain`, `full`).

A receiver must not keep a view of a shared-memory payload past its callback (the publisher reuses
the buffer once every receiver dropped it): `nsl_runtime.stagehost` copies it (`to_bytes`).
"""

from __future__ import annotations

import json
import logging
import threading
from typing import Any

import zenoh

__all__ = ["ShmPool", "DEFAULT_POOL_BYTES", "DEFAULT_MIN_BYTES"]

log = logging.getLogger("nsl.zenoh")

DEFAULT_POOL_BYTES = 16 << 20  # Zenoh 1.10's default transport_optimization pool_size
DEFAULT_MIN_BYTES = 3072  # ... and its message_size_threshold


def _conf_value(conf: zenoh.Config, key: str) -> Any:
    try:
        return json.loads(conf.get_json(key))
    except Exception:  # a key this Zenoh version does not know
        return None


class ShmPool:
    """One process's shared-memory pool for large puts; thread-safe (stages of a host share it).

    `enabled`: False sends every put plain. `pool_bytes`: the pool's size in bytes; `min_bytes`:
    the smallest payload sent from it. Counters (puts since creation): `shared` from the pool,
    `plain` as plain bytes, `full` those of them sent plain because no buffer was free.
    """

    def __init__(self, enabled: bool = True, pool_bytes: int = DEFAULT_POOL_BYTES,
                 min_bytes: int = DEFAULT_MIN_BYTES) -> None:
        self.enabled = enabled and hasattr(zenoh, "shm")
        self.pool_bytes = int(pool_bytes)
        self.min_bytes = max(1, int(min_bytes))
        self.shared = self.plain = self.full = 0
        self._provider: Any = None
        self._lock = threading.Lock()
        self._counts_lock = threading.Lock()

    @classmethod
    def for_config(cls, conf: zenoh.Config) -> ShmPool:
        """The pool a session opened with `conf` should use: off where the config turns shared
        memory off (`transport/shared_memory/enabled`), sized by its transport_optimization."""
        enabled = _conf_value(conf, "transport/shared_memory/enabled")
        pool = _conf_value(conf, "transport/shared_memory/transport_optimization/pool_size")
        least = _conf_value(conf, "transport/shared_memory/transport_optimization/message_size_threshold")
        return cls(enabled=enabled is not False,
                   pool_bytes=pool if isinstance(pool, int) and pool > 0 else DEFAULT_POOL_BYTES,
                   min_bytes=least if isinstance(least, int) and least > 0 else DEFAULT_MIN_BYTES)

    def _get_provider(self) -> Any:
        if self._provider is None:
            with self._lock:
                if self._provider is None and self.enabled:
                    try:
                        self._provider = zenoh.shm.ShmProvider.default_backend(self.pool_bytes)
                    except Exception as exc:  # no /dev/shm, or too small for the pool: plain puts from now on
                        self.enabled = False
                        log.warning("zenoh shared memory unavailable (%s: %s); large messages go out as plain puts",
                                    type(exc).__name__, exc)
        return self._provider

    def put(self, publisher: Any, data: bytes) -> bool:
        """Puts `data` on `publisher` from a shared-memory buffer when it is large enough and one is
        free, else as plain bytes; True when it went from shared memory."""
        buf = None
        if self.enabled and self.min_bytes <= len(data) <= self.pool_bytes:
            provider = self._get_provider()
            if provider is not None:
                try:
                    buf = provider.alloc(len(data), zenoh.shm.GarbageCollect())
                except zenoh.ZError:  # every buffer still held by a receiver: never block the stage
                    self._count("full")
        if buf is None:
            self._count("plain")
            publisher.put(data)
            return False
        buf[0:len(data)] = data
        publisher.put(buf)
        self._count("shared")
        return True

    def counts(self) -> dict[str, int]:
        """{"shared", "plain", "full"}: the puts so far (`Health.shm_puts`)."""
        with self._counts_lock:
            return {"shared": self.shared, "plain": self.plain, "full": self.full}

    def _count(self, what: str) -> None:
        with self._counts_lock:  # stages of a host publish from their own threads
            setattr(self, what, getattr(self, what) + 1)
