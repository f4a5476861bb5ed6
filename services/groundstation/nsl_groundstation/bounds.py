"""What keeps the ground station's memory bounded whatever is published (docs/DESIGN.md#ground-station).

Everything the ground station remembers is keyed by something a peer chooses: key expressions,
vehicle ids, stage names, frame ids. Each such table is capped here, and what does not fit is
counted instead of stored, so a peer flooding distinct keys costs a counter, not memory.
"""

from __future__ import annotations

import collections
import threading
from collections.abc import Hashable

from nsl_schemas.keys import STAGES, Keys

__all__ = ["OTHER_KEYS", "BoundedCounter", "KeyAdmission", "DistinctRecent", "RateGate"]

OTHER_KEYS = "(other keys)"


class BoundedCounter(collections.Counter):
    """A Counter of at most `max_keys` keys; further keys are counted under `OTHER_KEYS`."""

    def __init__(self, max_keys: int = 64) -> None:
        super().__init__()
        self.max_keys = max_keys

    def __missing__(self, key: Hashable) -> int:
        # `c[new] += n` once full reads and then writes OTHER_KEYS' count.
        if len(self) >= self.max_keys:
            return dict.get(self, OTHER_KEYS, 0)
        return 0

    def __setitem__(self, key: Hashable, value: int) -> None:
        if key not in self and len(self) >= self.max_keys:
            key = OTHER_KEYS
        super().__setitem__(key, value)

    def add(self, key: Hashable, n: int = 1) -> int:
        """Counts `key` (or OTHER_KEYS once full); returns the new count of where it was counted."""
        if key not in self and len(self) >= self.max_keys:
            key = OTHER_KEYS
        self[key] += n
        return self[key]


class KeyAdmission:
    """Which keys the ground station keeps state for (thread-safe: called on Zenoh's threads).

    Vehicles are admitted first come, at most `max_vehicles` (only `vehicle` when one is named);
    an admitted vehicle's own keys (`Keys`, and health / liveliness of the pipeline's `STAGES`)
    always pass, and at most `max_extra_keys` other keys of it (other stage names) do. `admit`
    returns "" for an admitted key, else why not ("vehicles" or "keys": which cap was full).
    """

    def __init__(self, vehicle: str | None = None, *, max_vehicles: int = 16, max_extra_keys: int = 16) -> None:
        self.only = vehicle
        self.max_vehicles, self.max_extra_keys = max_vehicles, max_extra_keys
        self._known: dict[str, frozenset[str]] = {}  # vehicle -> its own keys
        self._extra: dict[str, set[str]] = {}  # vehicle -> admitted other keys
        self._lock = threading.Lock()
        self.refused: collections.Counter[str] = collections.Counter()  # by reason

    @staticmethod
    def _own_keys(vehicle: str) -> frozenset[str]:
        k = Keys(vehicle)
        own = {k.frame, k.labels, k.graph, k.assessment, k.proposal, k.gateway_status, k.telemetry, k.mission,
               k.digest, k.thumbnail, k.why}
        own |= {k.health(s) for s in STAGES} | {k.alive(s) for s in STAGES}
        return frozenset(own)

    def admit(self, vehicle: str, key: str) -> str:
        with self._lock:
            own = self._known.get(vehicle)
            if own is None:
                if (self.only is not None and vehicle != self.only) or len(self._known) >= self.max_vehicles:
                    self.refused["vehicles"] += 1
                    return "vehicles"
                try:
                    own = self._known[vehicle] = self._own_keys(vehicle)
                except ValueError:  # not a vehicle id at all
                    self.refused["vehicles"] += 1
                    return "vehicles"
                self._extra[vehicle] = set()
            if key in own:
                return ""
            extra = self._extra[vehicle]
            if key in extra:
                return ""
            if len(extra) >= self.max_extra_keys:
                self.refused["keys"] += 1
                return "keys"
            extra.add(key)
            return ""


class DistinctRecent:
    """Counts distinct items while remembering only the newest `window` of them.

    The ground station counts distinct (vehicle, frame id) pairs for hours; an item seen again
    after `window` newer ones is counted again, which for frame ids (increasing) never happens.
    """

    def __init__(self, window: int = 4096) -> None:
        self._recent: collections.OrderedDict[Hashable, None] = collections.OrderedDict()
        self.window = window
        self.count = 0

    def add(self, item: Hashable) -> bool:
        """True when `item` is new (counted), False when it is among the recent ones."""
        if item in self._recent:
            self._recent.move_to_end(item)
            return False
        self._recent[item] = None
        if len(self._recent) > self.window:
            self._recent.popitem(last=False)
        self.count += 1
        return True

    def __contains__(self, item: Hashable) -> bool:
        return item in self._recent

    def __len__(self) -> int:
        return self.count

    def __iter__(self):
        return iter(self._recent)


class RateGate:
    """What keeps a live viewer within a second of live: at most `max_hz` of each stream per vehicle.

    Two kinds of decisions, per vehicle, so a proposal is never shown with another frame's graph:
    `admit_frame(vehicle, frame_id, now)` decides once per frame, on its first message (graph,
    assessment, digest or proposal), and every later message of that frame follows the decision;
    `admit_stream(vehicle, stream, now)` limits an independent stream (images, labels, telemetry,
    gateway status) on its own. `max_hz` None or 0: everything passes. What is held back is
    counted (`thinned`, by stream), never queued: the viewer gets the newest data, never a backlog.
    """

    def __init__(self, max_hz: float | None, *, window: int = 64) -> None:
        if max_hz is not None and max_hz < 0:
            raise ValueError(f"max_hz must be >= 0, got {max_hz}")
        self.period = 1.0 / max_hz if max_hz else 0.0
        self.window = window
        self._last: dict[tuple[str, str], float] = {}
        self._frames: dict[str, collections.OrderedDict[int, bool]] = {}
        self.thinned: BoundedCounter = BoundedCounter(32)

    def _due(self, key: tuple[str, str], now: float) -> bool:
        last = self._last.get(key)
        if last is not None and now - last < self.period:
            return False
        self._last[key] = now
        return True

    def admit_frame(self, vehicle: str, frame_id: int, now: float) -> bool:
        if not self.period:
            return True
        seen = self._frames.setdefault(vehicle, collections.OrderedDict())
        decided = seen.get(frame_id)
        if decided is None:
            decided = seen[frame_id] = self._due((vehicle, "frame"), now)
            while len(seen) > self.window:
                seen.popitem(last=False)
        if not decided:
            self.thinned.add("frame")
        return decided

    def admit_stream(self, vehicle: str, stream: str, now: float) -> bool:
        if not self.period or self._due((vehicle, stream), now):
            return True
        self.thinned.add(stream)
        return False
