"""The ground station's mission console: one command per line, the same client as `nsl mission`.

    set rescue 412,230          rescue, target picked at (412, 230) px in the latest frame
    set emergency ground 3,-2   emergency centre at N 3 m, E -2 m in the ranker's ground frame
    set safe | hold | resume | abort | show
    why 12 | why-not 12         the ranker's account of region 12 in its latest frame
    why chosen | why-not runner-up   the same for the latest proposal's choice / second candidate

Every change goes through `nsl_runtime.ranker_client` and waits for the ranker's acknowledgement,
so what the console prints is what the ranker now runs (docs/DESIGN.md#ranking). A bad line, a
ranker that does not answer or refuses, is one line of text: the console keeps reading.
"""

from __future__ import annotations

import contextlib
import math
import threading
from collections.abc import Callable, Iterable, Iterator

import zenoh
from nsl_runtime.ranker_client import RankerClientError, ask_why, change_state, mission_status, set_mission
from nsl_schemas import Keys, SchemaError, decode
from nsl_schemas.messages import Proposal

__all__ = ["MissionConsole", "HELP", "start_console", "status_lines"]

HELP = ("commands: set safe|emergency|rescue [X,Y | ground N,E] [frame F], hold, resume, abort, show, "
        "why REGION|chosen|runner-up, why-not REGION|chosen|runner-up, help, quit")
_STATES = {"hold": "hold", "resume": "active", "abort": "aborted"}


def _pair(text: str) -> tuple[float, float]:
    a, b = (float(v) for v in text.split(","))
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(text)
    return a, b


def status_lines(st) -> list[str]:
    """One line for a person about a MissionStatus: mode, state, seq, the target on the ground and in the latest frame."""
    m = st.mission
    line = f"ranker of {st.vehicle}: {m.mode} {m.state} (seq {m.seq})"
    if m.target_ground_m is not None:
        line += f", target N {m.target_ground_m[0]:+.1f} m E {m.target_ground_m[1]:+.1f} m"
        if st.target_px is not None:
            line += f" = ({st.target_px[0]:.0f}, {st.target_px[1]:.0f}) px in frame {st.latest_frame}"
    return [line]


class MissionConsole:
    """Turns console lines into ranker requests on `session` for `vehicle`; `handle` returns the answer lines."""

    def __init__(self, session: zenoh.Session, vehicle: str, timeout_s: float = 3.0,
                 latest: Callable[[], Proposal | None] | None = None) -> None:
        """`latest`: the newest proposal seen, for `chosen` / `runner-up` in place of a region id."""
        self.session, self.vehicle, self.timeout_s = session, vehicle, timeout_s
        self.latest = latest or (lambda: None)

    def _region(self, word: str) -> int:
        if word not in ("chosen", "runner-up"):
            return int(word)
        p = self.latest()
        ids = [c.region_id for c in p.candidates if c.passed_gate] if p is not None else []
        if p is not None and p.region_id is not None:
            ids = [p.region_id] + [i for i in ids if i != p.region_id]
        want = 0 if word == "chosen" else 1
        if len(ids) <= want:
            raise RankerClientError("reply", f"no {word} region in the latest proposal")
        return ids[want]

    def handle(self, line: str) -> list[str]:
        """One command line -> lines to show (never raises for a bad line or a silent ranker)."""
        words = line.split()
        if not words:
            return []
        verb, args = words[0].lower(), words[1:]
        try:
            if verb in ("help", "?"):
                return [HELP]
            if verb == "set":
                return self._set(args)
            if verb in _STATES and not args:
                return status_lines(change_state(self.session, self.vehicle, _STATES[verb], self.timeout_s))
            if verb == "show" and not args:
                return status_lines(mission_status(self.session, self.vehicle, self.timeout_s))
            if verb in ("why", "why-not") and len(args) == 1:
                answer = ask_why(self.session, self.vehicle, self._region(args[0]), verb.replace("-", "_"),
                                 self.timeout_s)
                return list(answer.lines)
        except RankerClientError as exc:
            return [f"error: {exc}"]
        except ValueError:
            pass
        return [f"error: cannot read {line.strip()[:80]!r}; {HELP}"]

    def _set(self, args: list[str]) -> list[str]:
        if not args or args[0] not in ("safe", "emergency", "rescue"):
            raise ValueError("mode")
        mode, rest = args[0], args[1:]
        px = ground = None
        frame = -1
        while rest:
            if rest[0] == "ground" and len(rest) >= 2:
                ground, rest = _pair(rest[1]), rest[2:]
            elif rest[0] == "frame" and len(rest) >= 2:
                frame, rest = int(rest[1]), rest[2:]
            else:
                px, rest = _pair(rest[0]), rest[1:]
        if mode == "safe" and (px or ground):
            return ["error: mission safe takes no target"]
        st = set_mission(self.session, self.vehicle, mode, target_px=px, target_ground_m=ground, frame_id=frame,
                         timeout_s=self.timeout_s)
        return status_lines(st)


@contextlib.contextmanager
def start_console(session: zenoh.Session, vehicle: str, lines: Iterable[str], write: Callable[[str], None],
                  stop: threading.Event | None = None, timeout_s: float = 3.0) -> Iterator[threading.Thread]:
    """Reads `lines` (e.g. sys.stdin) on a daemon thread until `quit`, their end or `stop`; each
    answer goes to `write`. Use as a context manager next to the ground station's session. It follows
    the vehicle's proposals itself, so `why chosen` / `why-not runner-up` name the latest ones."""
    latest: list[Proposal] = []

    def on_proposal(sample: zenoh.Sample) -> None:
        try:
            msg = decode(sample.payload.to_bytes())
        except SchemaError:
            return  # the ground station counts bad messages; the console only needs good ones
        if isinstance(msg, Proposal) and msg.vehicle == vehicle and msg.frame_id >= 0:
            latest[:] = [msg]

    console = MissionConsole(session, vehicle, timeout_s, lambda: latest[0] if latest else None)
    stop = stop or threading.Event()

    def loop() -> None:
        write(f"mission console for {vehicle}: {HELP}")
        for line in lines:
            if stop.is_set() or line.strip().lower() in ("quit", "exit"):
                break
            for out in console.handle(line):
                write(out)

    with session.declare_subscriber(Keys(vehicle).proposal, on_proposal):
        thread = threading.Thread(target=loop, name="nsl-mission-console", daemon=True)
        thread.start()
        yield thread
