"""The ground's client of the ranker: mission changes with their acknowledgement, and why / why-not.

One implementation for `nsl mission ...`, `nsl site why ...` and the ground station's console
(docs/DESIGN.md#ranking); it needs only Zenoh and the schemas, so the ground station can use it
without the ranker's own dependencies.

A change: query `nsl/{v}/ranker/mission` for what runs (no answer: no ranker), put a `Mission`
with the next sequence number on `nsl/{v}/mission`, and wait for the ranker's `MissionStatus`
naming that mission (published on `nsl/{v}/ranker/mission`; the status is also polled, in case the
acknowledgement was published before our subscription reached the ranker). Every failure raises
`RankerClientError` with a one-line message and a `kind`: `no_ranker`, `no_ack`, `refused`, `reply`.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import zenoh
from nsl_schemas import Keys, SchemaError, decode, encode
from nsl_schemas.messages import Mission, MissionStatus, WhyAnswer, now_ns

__all__ = ["RankerClientError", "mission_status", "send_mission", "set_mission", "change_state", "ask_why"]

DEFAULT_TIMEOUT_S = 3.0
_POLL_S = 0.5


class RankerClientError(Exception):
    """A ranker that did not answer, did not acknowledge, refused, or answered nonsense."""

    def __init__(self, kind: str, message: str) -> None:
        self.kind = kind
        super().__init__(message)


def _decoded(payload: bytes, cls: type, key: str, vehicle: str):
    try:
        msg = decode(payload)
    except SchemaError as exc:
        raise RankerClientError("reply", f"{key}: unreadable reply: {exc}") from None
    if not isinstance(msg, cls):
        raise RankerClientError("reply", f"{key}: expected {cls.SCHEMA}, got {getattr(msg, 'SCHEMA', '?')}")
    if msg.vehicle != vehicle:
        raise RankerClientError("reply", f"{key}: reply for vehicle {msg.vehicle!r}, asked {vehicle!r}")
    return msg


def _query(session: zenoh.Session, key: str, cls: type, vehicle: str, timeout_s: float, what: str):
    for reply in session.get(key, timeout=timeout_s):
        if reply.ok is not None:
            return _decoded(reply.ok.payload.to_bytes(), cls, key, vehicle)
    raise RankerClientError("no_ranker", f"no ranker answered on {key} within {timeout_s:g} s ({what}): "
                                         "is the ranker of this vehicle running and reachable?")


def mission_status(session: zenoh.Session, vehicle: str, timeout_s: float = DEFAULT_TIMEOUT_S) -> MissionStatus:
    """What the ranker runs now (its answer on `nsl/{v}/ranker/mission`)."""
    return _query(session, Keys(vehicle).mission_status, MissionStatus, vehicle, timeout_s, "mission status")


def send_mission(session: zenoh.Session, mission: Mission, timeout_s: float = DEFAULT_TIMEOUT_S) -> MissionStatus:
    """Puts `mission` (its seq set to the running one + 1) and returns the ranker's acknowledgement.

    Raises RankerClientError: `no_ranker` (no status answer), `no_ack` (nothing acknowledged this
    mission within `timeout_s`), `refused` (the ranker refused it; the message says why).
    """
    keys = Keys(mission.vehicle)
    current = mission_status(session, mission.vehicle, timeout_s)
    mission = dataclasses.replace(mission, seq=current.mission.seq + 1, produced_ns=now_ns())
    got: list[MissionStatus] = []
    done = threading.Event()

    def on_status(sample: zenoh.Sample) -> None:
        try:
            msg = _decoded(sample.payload.to_bytes(), MissionStatus, keys.mission_status, mission.vehicle)
        except RankerClientError:
            return  # not ours to judge here: keep waiting for our acknowledgement
        if msg.request_ns == mission.produced_ns and msg.request_seq == mission.seq:
            got.append(msg)
            done.set()

    with session.declare_subscriber(keys.mission_status, on_status):
        session.put(keys.mission, encode(mission))
        end = time.monotonic() + timeout_s
        while not done.wait(min(_POLL_S, max(0.0, end - time.monotonic()))):
            if time.monotonic() >= end:
                raise RankerClientError("no_ack", f"no acknowledgement of mission seq {mission.seq} on "
                                                  f"{keys.mission_status} within {timeout_s:g} s: the ranker may not "
                                                  "have received it")
            try:
                status = mission_status(session, mission.vehicle, _POLL_S)
            except RankerClientError:
                continue
            if status.mission.seq == mission.seq and status.mission.produced_ns == mission.produced_ns:
                got.append(status)  # taken; its acknowledgement passed before our subscription was in place
                break
    ack = got[0]
    if not ack.accepted:
        raise RankerClientError("refused", f"the ranker refused mission seq {mission.seq}: {ack.reason} "
                                           f"(still running {ack.mission.mode} {ack.mission.state}, seq {ack.mission.seq})")
    return ack


def set_mission(session: zenoh.Session, vehicle: str, mode: str, *, target_px: tuple[float, float] | None = None,
                target_ground_m: tuple[float, float] | None = None, frame_id: int = -1,
                timeout_s: float = DEFAULT_TIMEOUT_S) -> MissionStatus:
    """Switch to `mode` (safe, emergency, rescue), active, with an optional target.

    target_px: image px in frame `frame_id` (< 0: the latest frame the ranker ranked);
    target_ground_m: (north, east) m in the ranker's ground frame (`nsl mission show` prints it).
    """
    m = Mission(vehicle=vehicle, frame_id=frame_id, mode=mode, target_px=target_px,  # type: ignore[arg-type]
                target_ground_m=target_ground_m)
    return send_mission(session, m, timeout_s)


def change_state(session: zenoh.Session, vehicle: str, state: str,
                 timeout_s: float = DEFAULT_TIMEOUT_S) -> MissionStatus:
    """The running mission with `state` hold, aborted or active (resume); its target stays on the ground."""
    current = mission_status(session, vehicle, timeout_s).mission
    # The target travels as its ground point (already converted); a pixel would be read anew.
    px = None if current.target_ground_m is not None else current.target_px
    m = dataclasses.replace(current, vehicle=vehicle, state=state, frame_id=-1, target_px=px)
    return send_mission(session, m, timeout_s)


def ask_why(session: zenoh.Session, vehicle: str, region_id: int, question: str = "why",
            timeout_s: float = DEFAULT_TIMEOUT_S) -> WhyAnswer:
    """The ranker's `WhyAnswer` for `region_id` in its latest frame; question: why or why_not."""
    if question not in ("why", "why_not"):
        raise ValueError(f"question must be why or why_not, got {question!r}")
    key = f"{Keys(vehicle).why}?region={int(region_id)};question={question}"
    return _query(session, key, WhyAnswer, vehicle, timeout_s, question.replace("_", "-"))
