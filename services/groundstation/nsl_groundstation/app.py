"""The ground station's Zenoh shell: subscribe to every vehicle, hand samples to one worker, show them.

Zenoh's threads only copy bytes into an `Inbox` (one drop-oldest ring per key); the worker (the
thread that calls `main`) decodes, translates and logs to Rerun and / or prints the terminal
view. Every `health_period_s` it queries each stage's health queryable, and it follows the
stages' liveliness tokens. A payload that does not decode, carries the wrong schema for its key
or names another vehicle than its key is counted and shown as a warning; a Rerun failure is
counted and warned about (raised with `strict=True`); neither stops the ground station, nor does
anything else a message makes the worker raise (counted under `errors`).

Memory stays bounded whatever peers publish (`bounds`): keys the ground station does not show are
only counted, vehicles and per-vehicle keys are admitted up to a cap (the rest counted as
refused), and every table keyed by peer-chosen names is capped.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import logging
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from nsl_runtime import ZenohOptions, zenoh_config
from nsl_runtime.downlink import assessment_of
from nsl_runtime.zconfig import Unreachable, open_session
from nsl_schemas import SchemaError, decode
from nsl_schemas.keys import ALL_VEHICLES, Keys, downlink_selectors, vehicle_of
from nsl_schemas.messages import (
    Assessment,
    AssessmentDigest,
    CameraFrame,
    FrameThumbnail,
    GatewayStatus,
    Health,
    Message,
    Mission,
    Proposal,
    PssgGraph,
    SegmenterLabels,
    VehicleTelemetry,
    WhyAnswer,
)
from rich.console import Console

from . import translate as tr
from .blueprint import blueprint
from .bounds import BoundedCounter, DistinctRecent, KeyAdmission, RateGate
from .explain import focus_of
from .fleet import FleetOverview
from .headless import HeadlessView
from .inbox import Inbox, Item
from .recorder import Outputs, Recorder, RenderError

__all__ = ["GroundConfig", "GroundStats", "expected_type", "main", "LIVE_MAX_RATE_HZ", "LIVE_THUMBNAIL_PX"]

log = logging.getLogger("nsl.ground")

ALL = "all"
# Live viewing defaults (`nsl ground view --serve / --spawn`): frames a second per vehicle, image width.
LIVE_MAX_RATE_HZ = 2.0
LIVE_THUMBNAIL_PX = 320


@dataclass
class GroundConfig:
    """How the ground station runs. `vehicle`: one vehicle id, or "all" (every `nsl/*/**`)."""

    vehicle: str = ALL
    outputs: Outputs = field(default_factory=Outputs)
    headless: bool = False
    max_frames: int | None = None  # end after proposals for this many frames (see `drain_s`)
    duration_s: float | None = None  # end after this many seconds
    # Once `max_frames` camera frames were seen, wait at most this long for their proposals.
    drain_s: float = 10.0
    health_period_s: float = 1.0
    health_timeout_s: float = 0.5
    strict: bool = False  # raise on Rerun errors (tests); never in the field
    translate: tr.TranslateConfig = field(default_factory=tr.TranslateConfig)
    frame_depth: int = 4  # ring per image-sized key (frames, labels, graphs, assessments)
    event_depth: int = 256  # ring per small-message key (proposals, status, health, liveliness)
    top_reasons: int = 4
    table_period_s: float = 10.0
    recording_id: str | None = None
    max_vehicles: int = 16  # with vehicle="all": later vehicles are counted as refused, not shown
    max_extra_keys: int = 16  # per vehicle, keys beyond its own (health of other stage names, ...)
    # Subscribe to every key (frames, labels, graphs, full assessments: MB/s per vehicle) instead of
    # the light downlink set (keys.downlink_selectors: proposals, digests, thumbnails, status).
    raw: bool = False
    # Read mission / why commands from stdin for `vehicle` (nsl_groundstation.mission, `--mission`).
    mission_console: bool = False
    # Live viewing (docs/DESIGN.md#ground-station): per vehicle, at most this many frames a second
    # reach Rerun (images, graphs, proposals; each stream on its own), the rest are counted as
    # thinned. None or 0: every message (a recording for later).
    max_rate_hz: float | None = None
    # Ask the ranker why (the chosen site) and why not (the runners-up) at most this often per
    # vehicle (s); None: never (the why document then shows the assessment's proofs).
    why_period_s: float | None = 1.0
    why_timeout_s: float = 1.0

    def __post_init__(self) -> None:
        if self.vehicle != ALL:
            Keys(self.vehicle)  # raises ValueError naming the bad id
        if self.max_frames is not None and self.max_frames < 1:
            raise ValueError(f"max_frames must be >= 1, got {self.max_frames}")
        if self.duration_s is not None and self.duration_s <= 0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")
        if self.max_rate_hz is not None and self.max_rate_hz < 0:
            raise ValueError(f"max_rate_hz must be >= 0, got {self.max_rate_hz}")


@dataclass
class GroundStats:
    received: collections.Counter[str] = field(default_factory=collections.Counter)  # by schema
    malformed: BoundedCounter = field(default_factory=BoundedCounter)  # by key (64 keys, then "(other keys)")
    ignored: BoundedCounter = field(default_factory=BoundedCounter)  # keys we do not show
    refused: collections.Counter[str] = field(default_factory=collections.Counter)  # over a cap, by cap
    errors: BoundedCounter = field(default_factory=lambda: BoundedCounter(32))  # worker failures, by kind
    dropped: int = 0
    thinned: collections.Counter[str] = field(default_factory=collections.Counter)  # held back by max_rate_hz, by stream
    why_asked: int = 0  # why / why-not queries sent to rankers
    inbox_peak_keys: int = 0  # most keys queued at once
    render_errors: int = 0
    health_replies: int = 0
    proposals: int = 0  # distinct (vehicle, frame) with a proposal
    frames: int = 0  # distinct (vehicle, frame) with a camera frame
    vehicles: list[str] = field(default_factory=list)
    saved: Path | None = None
    fleet: FleetOverview | None = None  # per-vehicle overview, latency and backlog
    elapsed_s: float = 0.0
    ended_by: str = ""

    def summary(self) -> list[str]:
        kinds = ", ".join(f"{schema.removeprefix('nsl.')} {n}" for schema, n in sorted(self.received.items()))
        lines = [
            f"ground station: {self.elapsed_s:.1f} s, vehicles {', '.join(self.vehicles) or '(none)'}, "
            f"{self.frames} frame(s), {self.proposals} proposal(s), {sum(self.received.values())} message(s) "
            f"({kinds or 'none'})",
            f"  malformed {sum(self.malformed.values())}, dropped (newest kept) {self.dropped}, "
            f"Rerun errors {self.render_errors}, health replies {self.health_replies}; ended by {self.ended_by or 'stop'}",
        ]
        if self.thinned or self.why_asked:
            thin = ", ".join(f"{stream} {n}" for stream, n in sorted(self.thinned.items()))
            lines.append(f"  thinned for the live view {sum(self.thinned.values())} ({thin or 'none'}); "
                         f"why / why-not queries {self.why_asked}")
        if self.refused or self.errors:
            caps = ", ".join(f"{n} over the {cap} cap" for cap, n in sorted(self.refused.items()))
            errs = ", ".join(f"{kind} {n}" for kind, n in sorted(self.errors.items()))
            lines.append(f"  refused {sum(self.refused.values())} ({caps or 'none'}); "
                         f"worker errors {sum(self.errors.values())} ({errs or 'none'})")
        for key, n in sorted(self.malformed.items()):
            lines.append(f"  malformed on {key}: {n}")
        if self.saved is not None:
            lines.append(f"recording saved to {self.saved}; open it with: rerun {self.saved}")
        return lines


# Keys whose ring holds a few messages (frame_depth): images, and the downlink's per-frame digest and thumbnail.
_FRAME_ATTRS = ("frame", "labels", "graph", "assessment", "digest", "thumbnail")


def expected_type(key: str) -> type[Message] | None:
    """The message type a key carries (docs/DESIGN.md#messages), None for a key the ground station does not show.

    Raises ValueError for a key outside `nsl/{vehicle}/` or with an invalid vehicle id.
    """
    k = Keys(vehicle_of(key))
    table: dict[str, type[Message]] = {
        k.frame: CameraFrame, k.labels: SegmenterLabels, k.graph: PssgGraph, k.assessment: Assessment,
        k.proposal: Proposal, k.gateway_status: GatewayStatus, k.telemetry: VehicleTelemetry, k.mission: Mission,
        k.digest: AssessmentDigest, k.thumbnail: FrameThumbnail, k.why: WhyAnswer,
    }
    if key in table:
        return table[key]
    if key.endswith("/health") and key.count("/") == 3:
        return Health
    return None


def _is_frame_key(key: str) -> bool:
    try:
        k = Keys(vehicle_of(key))
    except ValueError:
        return False
    return key in {getattr(k, a) for a in _FRAME_ATTRS}


class _Worker:
    """Everything that runs on the worker thread: decode, translate, log, print, count."""

    def __init__(self, cfg: GroundConfig, recorder: Recorder | None, view: HeadlessView | None, inbox: Inbox,
                 ask_why: Callable[[str, int, str], None] | None = None) -> None:
        self.cfg, self.recorder, self.view, self.inbox = cfg, recorder, view, inbox
        # The light downlink carries no labels: the segmentation is drawn from the digest's region map.
        self.translator = tr.Translator(dataclasses.replace(
            cfg.translate, region_segmentation=cfg.translate.region_segmentation or not cfg.raw))
        self.gate = RateGate(cfg.max_rate_hz)
        self.ask_why = ask_why  # (vehicle, region id, "why" | "why_not"): a query whose reply comes back as an Item
        self._why_at: dict[str, tuple[float, int | None]] = {}  # per vehicle: when asked, about which chosen site
        self.stats = GroundStats(saved=cfg.outputs.save)
        self._frames = DistinctRecent()  # (vehicle, frame id)
        self._proposals = DistinctRecent()
        self._ignored_lock = threading.Lock()  # `ignored` is also counted on Zenoh's threads
        self._assessments: collections.OrderedDict[tuple[str, int], Assessment] = collections.OrderedDict()
        self._gateway: dict[str, GatewayStatus] = {}
        self._blueprint_vehicles: list[str] = [] if cfg.vehicle == ALL else [cfg.vehicle]
        self.frames_done_at: float | None = None
        self.fleet = view.fleet if view is not None else FleetOverview()  # the terminal view shows it

    # -- bookkeeping ------------------------------------------------------------------------------

    def _warn(self, vehicle: str | None, text: str, n: int) -> None:
        if not (n <= 3 or n % 100 == 0):  # the first few and then every 100th, per key: a flood stays readable
            return
        log.warning("ground station: %s", text)
        if self.view is not None:
            self.view.on_warning(text)
        if self.recorder is not None:
            self._log(self.translator.event(vehicle, tr.warning(vehicle, text), time.time_ns()))

    def _malformed(self, key: str, vehicle: str | None, what: str) -> None:
        n = self.stats.malformed.add(key)
        self._warn(vehicle, f"malformed message on {key} ({n} so far): {what}", n)

    def count_ignored(self, key: str) -> None:
        with self._ignored_lock:
            self.stats.ignored.add(key)

    def _log(self, logged: tr.Logged) -> None:
        assert self.recorder is not None
        self.recorder.log(logged)
        vehicles = self.translator.vehicles
        if vehicles and not set(vehicles) <= set(self._blueprint_vehicles):
            self._blueprint_vehicles = sorted(set(self._blueprint_vehicles) | set(vehicles))
            self.recorder.send_blueprint(blueprint(self._blueprint_vehicles))

    @property
    def done(self) -> str:
        n = self.cfg.max_frames
        if n is None:
            return ""
        if len(self._proposals) >= n:
            return f"{n} proposal(s)"
        if self.frames_done_at is not None and time.monotonic() - self.frames_done_at > self.cfg.drain_s:
            return f"{n} frame(s), then {self.cfg.drain_s:.0f} s without all their proposals"
        return ""

    # -- one item ---------------------------------------------------------------------------------

    def handle(self, item: Item) -> None:
        """Shows one item; whatever it makes fail is counted and warned about, never raised (but RenderError)."""
        try:
            self._handle(item)
        except RenderError:
            raise
        except Exception as exc:  # the worker must outlive any message
            kind = type(exc).__name__
            n = self.stats.errors.add(kind)
            if n == 1:
                log.exception("ground station: failed on a message on %s", item.key)
            self._warn(None, f"failed on a message on {item.key} ({kind} {n} so far): {exc}", n)

    def _handle(self, item: Item) -> None:
        if item.kind in ("alive", "gone"):
            self._alive(item)
            return
        try:
            vehicle: str | None = vehicle_of(item.key)
            expected = expected_type(item.key)
        except ValueError as exc:
            self._malformed(item.key, None, str(exc))
            return
        if expected is None:
            self.count_ignored(item.key)
            return
        try:
            msg = decode(item.payload)
        except SchemaError as exc:
            self._malformed(item.key, vehicle, str(exc))
            return
        if not isinstance(msg, expected):
            self._malformed(item.key, vehicle, f"schema {msg.SCHEMA} where {expected.SCHEMA} belongs")
            return
        if msg.vehicle != vehicle:
            self._malformed(item.key, vehicle, f"message for vehicle {msg.vehicle!r} on {vehicle!r}'s key")
            return
        self.stats.received[msg.SCHEMA] += 1
        if item.kind == "health":
            self.stats.health_replies += 1
        self._show(msg)

    def _show(self, msg: Message) -> None:
        key = (msg.vehicle, msg.frame_id)
        if isinstance(msg, AssessmentDigest):  # the light stream's assessment: shown as one
            msg = assessment_of(msg)
        if isinstance(msg, (CameraFrame, FrameThumbnail)) and key not in self._frames:
            self._frames.add(key)
            if self.cfg.max_frames is not None and len(self._frames) >= self.cfg.max_frames and self.frames_done_at is None:
                self.frames_done_at = time.monotonic()
        elif isinstance(msg, Assessment):
            self._assessments[key] = msg
            while len(self._assessments) > self.cfg.translate.assessments_kept * 4:
                self._assessments.popitem(last=False)
            if self.view is not None:
                self.view.on_assessment(msg)
        if self.recorder is not None and self._live(msg):
            try:
                self._log(self.translator.translate(msg))
            except RenderError:
                raise
            except Exception as exc:  # translating odd-but-valid data must not stop the station
                self.recorder.fail(f"could not translate {msg.SCHEMA} frame {msg.frame_id}: {type(exc).__name__}: {exc}", exc)
        if isinstance(msg, Proposal):
            self._proposals.add(key)
            self._maybe_ask_why(msg)
            if self.view is not None:
                self.view.on_proposal(msg, self._assessments.get(key))
        elif isinstance(msg, Health) and self.view is not None:
            self.view.on_health(msg)
        elif isinstance(msg, WhyAnswer) and self.view is not None:
            self.view.on_why(msg)
        elif isinstance(msg, GatewayStatus):
            if self.view is not None:
                self.view.on_gateway(msg, self._gateway.get(msg.vehicle))
            self._gateway[msg.vehicle] = msg
        self.fleet.on_message(msg)  # after showing it: a proposal's latency ends here

    _STREAMS: dict[type[Message], str] = {CameraFrame: "image", FrameThumbnail: "image", SegmenterLabels: "labels",
                                          VehicleTelemetry: "telemetry", GatewayStatus: "gateway"}

    def _live(self, msg: Message) -> bool:
        """Whether `msg` goes to Rerun under `max_rate_hz` (the terminal view and counts see everything)."""
        now = time.monotonic()
        stream = self._STREAMS.get(type(msg))
        if stream is not None:
            return self.gate.admit_stream(msg.vehicle, stream, now)
        if isinstance(msg, (PssgGraph, Assessment, Proposal)):
            return self.gate.admit_frame(msg.vehicle, msg.frame_id, now)
        return True  # health, missions, why answers: a few a second by construction

    def _maybe_ask_why(self, msg: Proposal) -> None:
        """Asks the ranker about the chosen site (why) and the runners-up (why not), at most every
        `why_period_s`, and at once when the chosen site changed (a new decision is explained without
        waiting; runners-up that come and go wait for the period)."""
        period = self.cfg.why_period_s
        if self.ask_why is None or (self.recorder is None and self.view is None) or period is None or msg.frame_id < 0:
            return
        focus = (self.translator.focus_for(msg.vehicle) if self.recorder is not None
                 else focus_of(msg, self._assessments.get((msg.vehicle, msg.frame_id))))
        asks = ([(focus.chosen, "why")] if focus.chosen is not None else [])
        asks += [(rid, "why_not") for rid in focus.runners_up + focus.rejected]
        now = time.monotonic()
        last_at, last_chosen = self._why_at.get(msg.vehicle, (-1e9, None))
        if now - last_at < period and focus.chosen == last_chosen:
            return
        self._why_at[msg.vehicle] = (now, focus.chosen)
        for rid, question in asks:
            self.ask_why(msg.vehicle, rid, question)
            self.stats.why_asked += 1

    def _alive(self, item: Item) -> None:
        parts = item.key.split("/")
        if len(parts) != 4 or parts[0] != "nsl" or parts[2] != "alive":
            self.count_ignored(item.key)
            return
        vehicle, stage, alive = parts[1], parts[3], item.kind == "alive"
        self.fleet.on_alive(vehicle, stage, alive)
        if self.view is not None:
            self.view.on_alive(vehicle, stage, alive)
        if self.recorder is not None:
            self._log(self.translator.event(vehicle, tr.liveliness(vehicle, stage, alive), time.time_ns()))

    def show_fleet(self) -> None:
        """The fleet overview to Rerun (`fleet.FLEET_ENTITY`); the terminal view shows it on its own screen."""
        if self.recorder is not None and self.fleet.rows:
            self.recorder.log(tr.Logged(frame_id=None, stamp_ns=time.time_ns(), entries=self.fleet.entries()))

    def finish(self, elapsed_s: float, ended_by: str) -> GroundStats:
        s = self.stats
        s.frames, s.proposals = len(self._frames), len(self._proposals)
        s.vehicles = sorted({v for v, _ in self._frames} | {v for v, _ in self._proposals} | set(self.translator.vehicles))
        s.dropped = sum(self.inbox.dropped.values())
        s.thinned.update(self.gate.thinned)
        s.inbox_peak_keys = self.inbox.peak_keys
        s.render_errors = self.recorder.errors if self.recorder is not None else 0
        s.elapsed_s, s.ended_by = elapsed_s, ended_by
        s.fleet = self.fleet
        return s


def _selectors(vehicle: str, raw: bool = True) -> tuple[tuple[str, ...], str, str]:
    """(subscriptions, health query, liveliness) key expressions; `raw`: every key, else the downlink set."""
    if vehicle == ALL:
        return (ALL_VEHICLES,) if raw else downlink_selectors(), "nsl/*/*/health", "nsl/*/alive/*"
    k = Keys(vehicle)
    return (f"{k.root}/**",) if raw else k.downlink(), f"{k.root}/*/health", k.alive_all


def main(
    cfg: GroundConfig,
    zopts: ZenohOptions,
    stop: threading.Event | None = None,
    *,
    console: Console | None = None,
    ready: threading.Event | None = None,
) -> GroundStats:
    """Runs the ground station until `stop`, `cfg.duration_s` or `cfg.max_frames`; returns its counts.

    Prints where the data goes at the start and a summary (with how to open the recording) at the end
    to `console` (stdout by default). Raises ValueError for a bad Zenoh config, Unreachable when no
    connect endpoint answers, ConnectionError when the Zenoh session cannot be opened otherwise,
    OSError for a `--save` path that cannot be written.
    """
    stop = stop or threading.Event()
    # Piped (e.g. under `make demo`) rich would assume 80 columns and squeeze the health table.
    console = console or Console(highlight=False, soft_wrap=True, width=None if sys.stdout.isatty() else 160)
    conf = zenoh_config(zopts)
    sub_keys, health_key, alive_key = _selectors(cfg.vehicle, cfg.raw)
    inbox = Inbox(lambda key: cfg.frame_depth if _is_frame_key(key) else cfg.event_depth)
    admission = KeyAdmission(None if cfg.vehicle == ALL else cfg.vehicle, max_vehicles=cfg.max_vehicles,
                             max_extra_keys=cfg.max_extra_keys)
    recorder = None
    if cfg.outputs.any:
        initial = [cfg.vehicle] if cfg.vehicle != ALL else []
        recorder = Recorder.open(cfg.outputs, blueprint(initial), strict=cfg.strict, recording_id=cfg.recording_id)
        for line in recorder.info:
            console.print(line)
    view = (HeadlessView(console, top_reasons=cfg.top_reasons, table_period_s=cfg.table_period_s,
                         max_vehicles=cfg.max_vehicles) if cfg.headless else None)
    sessions: list[zenoh.Session] = []  # the session, once open: why queries are sent on it

    def ask_why(vehicle: str, region_id: int, question: str) -> None:
        if sessions:
            sessions[0].get(f"{Keys(vehicle).why}?region={int(region_id)};question={question}", on_why,
                            timeout=cfg.why_timeout_s)

    worker = _Worker(cfg, recorder, view, inbox, ask_why)

    def admitted(key: str, alive: bool = False) -> bool:
        """Whether a key may take a ring in the inbox (Zenoh's threads: counting only, no decoding)."""
        parts = key.split("/")
        try:
            shown = (len(parts) == 4 and parts[2] == "alive") if alive else expected_type(key) is not None
        except ValueError:  # not under nsl/{vehicle}/, or not a vehicle id: the worker says so, once per key
            shown = True
        if not shown:
            worker.count_ignored(key)
            return False
        return not admission.admit(parts[1] if len(parts) > 1 else "", key)

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if admitted(key):
            inbox.put(Item("sample", key, sample.payload.to_bytes()))

    def on_reply(reply: zenoh.Reply) -> None:
        if reply.ok is not None and admitted(key := str(reply.ok.key_expr)):
            inbox.put(Item("health", key, reply.ok.payload.to_bytes()))

    def on_why(reply: zenoh.Reply) -> None:
        if reply.ok is not None and admitted(key := str(reply.ok.key_expr)):
            inbox.put(Item("why", key, reply.ok.payload.to_bytes()))

    def on_alive(sample: zenoh.Sample) -> None:
        kind = "alive" if sample.kind == zenoh.SampleKind.PUT else "gone"
        if admitted(key := str(sample.key_expr), alive=True):
            inbox.put(Item(kind, key))

    t0 = time.monotonic()
    deadline = t0 + cfg.duration_s if cfg.duration_s is not None else None
    ended_by = ""
    try:
        with contextlib.ExitStack() as stack:
            try:
                session = stack.enter_context(open_session(conf))
            except Unreachable:
                raise  # the vehicle's router is not up yet: `nsl` exits UNAVAILABLE, `nsl stack up` waits
            except Exception as exc:  # zenoh raises its own ZError (bad endpoint, port in use, ...)
                raise ConnectionError(f"could not open the Zenoh session (mode {zopts.mode}, connect {zopts.connect}, "
                                      f"listen {zopts.listen}): {exc}") from None
            sessions.append(session)
            for sub_key in sub_keys:
                stack.enter_context(session.declare_subscriber(sub_key, on_sample))
            stack.enter_context(session.liveliness().declare_subscriber(alive_key, on_alive, history=True))
            what = "every vehicle" if cfg.vehicle == ALL else f"vehicle {cfg.vehicle}"
            console.print(f"ground station: watching {what} on {', '.join(sub_keys)}"
                          + ("" if cfg.raw else " (the light downlink set; --raw for every stream)"))
            if cfg.mission_console:  # the operator's console (docs/DESIGN.md#ranking), on the same session
                from .mission import start_console

                stack.enter_context(start_console(session, cfg.vehicle, sys.stdin,
                                                  lambda text: console.print(text, markup=False, highlight=False), stop))
            if ready is not None:
                ready.set()
            next_poll = next_fleet = time.monotonic()
            while True:
                now = time.monotonic()
                if stop.is_set():
                    ended_by = "stop"
                    break
                if deadline is not None and now >= deadline:
                    ended_by = f"{cfg.duration_s:g} s"
                    break
                ended_by = worker.done
                if ended_by:
                    break
                if now >= next_poll:
                    session.get(health_key, on_reply, timeout=cfg.health_timeout_s)
                    next_poll = now + cfg.health_period_s
                item = inbox.get(timeout=0.05)
                if item is not None:
                    worker.handle(item)
                worker.fleet.sample_backlog(len(inbox))
                if view is not None:
                    view.tick()  # redraws the terminal screen (rate-limited by the view)
                if now >= next_fleet:  # the overview to Rerun every second
                    worker.show_fleet()
                    next_fleet = now + 1.0
            # What already arrived, or is still arriving (a large frame sent before the last proposal
            # can land after it), is shown before leaving, so a recording ends complete: drain until
            # the inbox has stayed empty for a moment, 2 s at most.
            drain_until = time.monotonic() + 2.0
            quiet_since = time.monotonic()
            while time.monotonic() < drain_until and time.monotonic() - quiet_since < 0.25:
                item = inbox.get(timeout=0.05)
                if item is not None:
                    worker.handle(item)
                    quiet_since = time.monotonic()
        inbox.close()
    finally:
        if view is not None:
            view.close()  # the last screen stays (piped: printed once more, with the stage health table)
        if recorder is not None:
            recorder.close()
    stats = worker.finish(time.monotonic() - t0, ended_by)
    stats.refused.update(admission.refused)
    for line in stats.summary():
        console.print(line)
    return stats
