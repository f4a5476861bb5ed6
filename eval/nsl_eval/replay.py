"""Deterministic replay (docs/DESIGN.md#evaluation): record a run's inputs and decisions, re-run the
inputs through the stage cores, report every decision that differs, bit for bit.

    rec = RecordingWriter(Path("run1"), vehicle="uav0")      # or: record_bus(zopts, "uav0", Path("run1"))
    record_pipeline(frames, rec)                             # in-process run: every frame, every stage
    rec.close()
    report = replay(Path("run1"))                            # ReplayReport: .differences, .ok
    report = replay(Path("run1"), rules="candidate.scl")     # what another rule set would have decided

A recording is a folder: `stream.msgpack` (one msgpack array per message, in arrival order:
`[recv_ns, key, payload, frame_id]`; `key` relative to `nsl/{v}/`; `payload` the codec's bytes as
they came, zlib-compressed when that is smaller, flagged by the first byte) and `manifest.json`
(vehicle, counts, bytes, whether it was cut at `max_bytes`). What is kept: camera frames,
telemetry, missions, the rule sets in force (`nsl/{v}/reasoner/rules`), assessments and proposals
with their bytes; for labels and graphs only the frame id (which frames the segmenter and the PSSG
processed: a distributed stage drops frames it is too slow for, and the replay must skip the
same ones or the PSSG's tracks and the ranker's window would differ).

Replay runs the in-process cores (`nsl_pipeline.Pipeline`'s segmenter, PSSG builder, reasoner and
ranker) on the recorded frames in order, stage by stage as the recording says each stage
processed them (for a bus recording the segmenter's output goes through the codec, as it does
between stage processes, so the wire's rounding of the posteriors is replayed too); each frame's reasoner is the rule set its recorded assessment names (or `rules=`,
a what-if), missions are applied in the order they arrived. Compared bit for bit: per region the
verdict's P(hazard), P(safe), P(landable) and the rules of its hazard proofs; per proposal the
status, region, touchdown point and score.

Guaranteed identical: the same frames through the same model with the same ONNX Runtime thread
count (1, the shipped default) on the same machine type, the same rule text, mission sequence and
ranker configuration. ONNX Runtime's CPU run of the shipped model was checked to give the same
bits in separate processes and at 1 and 2 intra-op threads (sil:7 frames, 240 x 320); the PSSG, reasoner and ranker are deterministic Python / numpy (no seeds, no clocks in decisions:
the only clock, `stamp_ns`, comes from the recording). Not covered: a different ORT build or CPU
instruction set (float reductions may round differently), or a ranker started with another
missions file (`replay(..., ranker_config=)` takes one).
"""

from __future__ import annotations

import json
import time
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
from nsl_schemas import Assessment, CameraFrame, Keys, Mission, Proposal, RuleSet, SchemaError, decode, encode

__all__ = ["FORMAT", "ReplayError", "RecordingWriter", "Recording", "Difference", "ReplayReport", "record_pipeline",
           "record_bus", "replay", "RECORDED", "IDS_ONLY"]

FORMAT = "nsl-replay/1"
STREAM, MANIFEST = "stream.msgpack", "manifest.json"
# Keys (relative to nsl/{v}/) kept with their bytes, and those kept as frame ids only.
RECORDED = ("camera/frame", "vehicle/telemetry", "mission", "reasoner/rules", "reasoner/assessment", "ranker/proposal")
IDS_ONLY = ("segmenter/labels", "pssg/graph")
_RAW, _ZLIB = b"\x00", b"\x01"
_COMPRESS_FROM = 4096  # bytes: smaller payloads are stored as they are


class ReplayError(ValueError):
    """A recording that cannot be read or replayed; the message names the file and what is wrong."""


def _pack(payload: bytes) -> bytes:
    if len(payload) >= _COMPRESS_FROM:
        z = zlib.compress(payload, 1)
        if len(z) < len(payload):
            return _ZLIB + z
    return _RAW + payload


def _unpack(data: bytes, where: str) -> bytes:
    if data[:1] == _ZLIB:
        try:
            return zlib.decompress(data[1:])
        except zlib.error as e:
            raise ReplayError(f"{where}: corrupt compressed payload: {e}") from None
    if data[:1] == _RAW:
        return data[1:]
    raise ReplayError(f"{where}: unknown payload flag {data[:1]!r}")


class RecordingWriter:
    """Appends messages to a recording folder, at most `max_bytes` on disk (then it stops, `truncated`)."""

    def __init__(self, folder: Path, *, vehicle: str = "uav0", max_bytes: int = 512 * 2**20,
                 source: str = "bus") -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.vehicle = Keys(vehicle).vehicle
        self.max_bytes = max_bytes
        self.source = source
        self.bytes = 0
        self.truncated = False
        self.counts: dict[str, int] = {}
        self.started_ns = time.time_ns()
        self._f = open(self.folder / STREAM, "wb")  # noqa: SIM115 (closed in close())
        self._closed = False

    def write(self, key: str, payload: bytes | None, *, frame_id: int | None = None,
              recv_ns: int | None = None) -> bool:
        """One message under `key` (relative to nsl/{v}/); payload None = its frame id only. False once full."""
        if self._closed or self.truncated:
            return False
        rec = msgpack.packb([recv_ns if recv_ns is not None else time.time_ns(), key,
                             None if payload is None else _pack(payload), frame_id], use_bin_type=True)
        if self.bytes + len(rec) > self.max_bytes:
            self.truncated = True
            return False
        self._f.write(rec)
        self.bytes += len(rec)
        self.counts[key] = self.counts.get(key, 0) + 1
        return True

    def message(self, key: str, msg: Any) -> bool:
        """A typed message, encoded by the codec (what a stage would have put)."""
        return self.write(key, encode(msg), frame_id=msg.frame_id)

    def close(self) -> dict:
        if not self._closed:
            self._f.close()
            self._closed = True
        manifest = {"format": FORMAT, "vehicle": self.vehicle, "source": self.source, "started_ns": self.started_ns,
                    "bytes": self.bytes, "max_bytes": self.max_bytes, "truncated": self.truncated,
                    "records": self.counts}
        (self.folder / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
        return manifest

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class Record:
    recv_ns: int
    key: str
    payload: bytes | None
    frame_id: int | None


class Recording:
    """A recording folder, read back: the manifest and the records in arrival order."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        mpath = self.folder / MANIFEST
        if not mpath.is_file():
            raise ReplayError(f"{self.folder}: not a recording (no {MANIFEST})")
        try:
            self.manifest = json.loads(mpath.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ReplayError(f"{mpath}: not JSON: {e}") from None
        if not isinstance(self.manifest, dict) or self.manifest.get("format") != FORMAT:
            raise ReplayError(f"{mpath}: format is {self.manifest.get('format') if isinstance(self.manifest, dict) else '?'!r},"
                              f" this replay reads {FORMAT!r}")
        self.vehicle = str(self.manifest.get("vehicle", "uav0"))

    def records(self) -> Iterator[Record]:
        spath = self.folder / STREAM
        try:
            f = open(spath, "rb")  # noqa: SIM115
        except OSError as e:
            raise ReplayError(f"{spath}: cannot read: {e.strerror or e}") from None
        with f:
            unpacker = msgpack.Unpacker(f, raw=False, max_buffer_size=512 * 2**20)
            n = 0
            try:
                for item in unpacker:
                    n += 1
                    if (not isinstance(item, list) or len(item) != 4 or not isinstance(item[1], str)
                            or not isinstance(item[0], int)):
                        raise ReplayError(f"{spath}: record {n} is not [recv_ns, key, payload, frame_id]")
                    payload = None if item[2] is None else _unpack(item[2], f"{spath}: record {n}")
                    yield Record(item[0], item[1], payload, item[3])
            except (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, ValueError) as e:
                if isinstance(e, ReplayError):
                    raise
                raise ReplayError(f"{spath}: unreadable after record {n}: {e}") from None
            size = spath.stat().st_size
            if unpacker.tell() != size:  # the unpacker waits for the rest of a cut record instead of failing
                raise ReplayError(f"{spath}: {size - unpacker.tell()} bytes after record {n} are not a whole record"
                                  " (cut or damaged)")


# ------------------------------------------------------------------------------------ recording


def record_pipeline(frames: Iterable[CameraFrame], writer: RecordingWriter, pipe: Any = None, *,
                    events: dict[int, Callable[[Any], Any]] | None = None) -> list[Any]:
    """Run `frames` through an in-process `nsl_pipeline.Pipeline` (model perception) and record all of it.

    events: {frame index: fn(pipe)} run before that frame (e.g. a mission change); whatever message
    fn returns (a Mission, a RuleSet) is recorded under its key, as the bus would have carried it.
    Returns the FrameResults. Every frame passes every stage, so the ids of labels and graphs are
    written for each.
    """
    from nsl_pipeline import Pipeline

    pipe = pipe if pipe is not None else Pipeline(perception="model", vehicle=writer.vehicle)
    if pipe.reasoner.source:
        writer.message("reasoner/rules", RuleSet(vehicle=writer.vehicle, name=pipe.reasoner.rules_id.rsplit("@", 1)[0],
                                                 text=pipe.reasoner.source))
    out = []
    for i, frame in enumerate(frames):
        if events and i in events:
            msg = events[i](pipe)
            if isinstance(msg, Mission):
                writer.message("mission", msg)
            elif isinstance(msg, RuleSet):
                writer.message("reasoner/rules", msg)
        writer.message("camera/frame", frame)
        res = pipe.process(frame.image, intrinsics=frame.intrinsics, altitude_m=frame.altitude_m,
                           attitude=frame.attitude, stamp_ns=frame.stamp_ns, frame_id=frame.frame_id)
        writer.write("segmenter/labels", None, frame_id=frame.frame_id)
        writer.write("pssg/graph", None, frame_id=frame.frame_id)
        writer.message("reasoner/assessment", res.assessment)
        writer.message("ranker/proposal", res.proposal)
        out.append(res)
    return out


def _frame_id(payload: bytes) -> int | None:
    try:
        wire = msgpack.unpackb(payload, raw=False)
    except Exception:  # msgpack raises several unrelated types for bad input
        return None
    fid = wire.get("frame_id") if isinstance(wire, dict) else None
    return fid if isinstance(fid, int) else None


def record_bus(zopts: Any, vehicle: str, folder: Path, *, duration_s: float | None = None,
               max_frames: int | None = None, max_bytes: int = 512 * 2**20, stop: Any = None,
               ready: Any = None, token: str | None = None) -> dict:
    """Subscribe to a running system's `nsl/{v}/**` and record it until `stop`, `duration_s`, `max_frames`
    camera frames, or `max_bytes`. Starts with the reasoner's rule set in force (a query). Returns the manifest.

    token: a liveliness key to declare once subscribed (a camera started with `--wait-for NAME`
    then sends nothing before the recorder can see it: `Keys(v).alive(NAME)`).

    Zenoh's threads only queue the bytes; one thread writes. Raises ConnectionError when the
    session cannot be opened.
    """
    import queue
    import threading

    import zenoh
    from nsl_runtime import zenoh_config

    keys = Keys(vehicle)
    stop = stop or threading.Event()
    inbox: queue.Queue[tuple[int, str, bytes]] = queue.Queue(maxsize=256)
    wanted = set(RECORDED) | set(IDS_ONLY)
    dropped = [0]
    prefix = keys.root + "/"

    def on_sample(sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        rel = key[len(prefix):] if key.startswith(prefix) else ""
        if rel not in wanted:
            return
        try:
            inbox.put_nowait((time.time_ns(), rel, sample.payload.to_bytes()))
        except queue.Full:  # the recording is cut short rather than the bus slowed down
            dropped[0] += 1

    try:
        session = zenoh.open(zenoh_config(zopts))
    except Exception as exc:  # zenoh's own ZError for bad endpoints, ports in use
        raise ConnectionError(f"could not open the Zenoh session: {exc}") from None
    writer = RecordingWriter(folder, vehicle=vehicle, max_bytes=max_bytes, source="bus")
    frames = 0
    deadline = None if duration_s is None else time.monotonic() + duration_s
    try:
        with session.declare_subscriber(f"{keys.root}/**", on_sample):
            for reply in session.get(keys.rules_in_force, timeout=2.0):
                if reply.ok is not None:
                    writer.write("reasoner/rules", reply.ok.payload.to_bytes())
                    break
            if token is not None:
                _held = session.liveliness().declare_token(token)  # noqa: F841 (held until the session closes)
            if ready is not None:
                ready.set()
            while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
                try:
                    recv_ns, rel, payload = inbox.get(timeout=0.05)
                except queue.Empty:
                    continue
                if rel in IDS_ONLY:
                    ok = writer.write(rel, None, frame_id=_frame_id(payload), recv_ns=recv_ns)
                else:
                    ok = writer.write(rel, payload, frame_id=_frame_id(payload) if rel != "camera/frame" else None,
                                      recv_ns=recv_ns)
                if not ok:
                    break
                if rel == "camera/frame":
                    frames += 1
                    if max_frames is not None and frames >= max_frames:
                        break
    finally:
        session.close()
    manifest = writer.close()
    manifest["dropped"] = dropped[0]
    (Path(folder) / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n", encoding="utf-8")
    return manifest


# ------------------------------------------------------------------------------------ replaying


@dataclass(frozen=True)
class Difference:
    """One decision that differs. what: region (a verdict), regions (the set of ids), proposal, missing."""

    frame_id: int
    what: str
    region: int | None
    field: str
    recorded: Any
    replayed: Any

    def format(self) -> str:
        where = f"frame {self.frame_id}" + (f" region {self.region}" if self.region is not None else "")
        return f"{where}: {self.what} {self.field}: recorded {self.recorded!r}, replayed {self.replayed!r}"

    def to_json(self) -> dict:
        return {"frame_id": self.frame_id, "what": self.what, "region": self.region, "field": self.field,
                "recorded": self.recorded, "replayed": self.replayed}


@dataclass
class ReplayReport:
    recording: str
    frames: int = 0  # camera frames replayed
    skipped: int = 0  # camera frames no stage processed live (dropped by the segmenter's queue)
    assessments: int = 0  # compared
    proposals: int = 0
    rules: list[str] = field(default_factory=list)  # rule-set identities the replay ran
    differences: list[Difference] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.differences

    @property
    def differing_frames(self) -> list[int]:
        return sorted({d.frame_id for d in self.differences})

    def summary(self) -> str:
        head = (f"{self.recording}: replayed {self.frames} frames ({self.skipped} skipped as live), compared"
                f" {self.assessments} assessments and {self.proposals} proposals under {', '.join(self.rules) or '-'}")
        if self.ok:
            return head + ": 0 differences, bit for bit"
        regions = sorted({d.region for d in self.differences if d.region is not None})
        return (head + f": {len(self.differences)} difference(s) in {len(self.differing_frames)} frame(s)"
                f" (frames {', '.join(map(str, self.differing_frames[:12]))}{' ...' if len(self.differing_frames) > 12 else ''};"
                f" regions {', '.join(map(str, regions[:20]))}{' ...' if len(regions) > 20 else ''})")

    def to_json(self) -> dict:
        return {"recording": self.recording, "ok": self.ok, "frames": self.frames, "skipped": self.skipped,
                "assessments": self.assessments, "proposals": self.proposals, "rules": self.rules,
                "differing_frames": self.differing_frames, "differences": [d.to_json() for d in self.differences],
                "notes": self.notes}


def _decode(rec: Record, cls: type, where: str) -> Any:
    try:
        msg = decode(rec.payload)
    except SchemaError as e:
        raise ReplayError(f"{where}: a {rec.key} record does not decode: {e}") from None
    if not isinstance(msg, cls):
        raise ReplayError(f"{where}: a {rec.key} record holds {msg.SCHEMA}, not {cls.SCHEMA}")
    return msg


def _compare_assessment(rec: Assessment, new: Assessment, out: list[Difference]) -> None:
    f = rec.frame_id
    a, b = {v.id: v for v in rec.verdicts}, {v.id: v for v in new.verdicts}
    if set(a) != set(b):
        out.append(Difference(f, "regions", None, "ids", sorted(set(a) - set(b)), sorted(set(b) - set(a))))
    for rid in sorted(set(a) & set(b)):
        x, y = a[rid], b[rid]
        for name in ("hazard", "safe", "landable"):
            if getattr(x, name) != getattr(y, name):  # bit for bit: no tolerance
                out.append(Difference(f, "region", rid, name, getattr(x, name), getattr(y, name)))
        rx, ry = [p.rules for p in x.hazard_proofs], [p.rules for p in y.hazard_proofs]
        if rx != ry:
            out.append(Difference(f, "region", rid, "hazard proofs", rx, ry))


def _compare_proposal(rec: Proposal, new: Proposal, out: list[Difference]) -> None:
    f = rec.frame_id
    for name in ("status", "region_id", "touchdown_px", "score"):
        x, y = getattr(rec, name), getattr(new, name)
        if isinstance(x, list | tuple) and isinstance(y, list | tuple):
            x, y = tuple(x), tuple(y)
        if x != y:
            out.append(Difference(f, "proposal", rec.region_id if name != "region_id" else None, name, x, y))


def replay(folder: Path, *, rules: str | Path | None = None, ranker_config: Any = None, pipe: Any = None,
           hosted: bool = False, progress: Callable[[int], None] | None = None) -> ReplayReport:
    """Re-run a recording's inputs through the cores; every decision that differs, bit for bit.

    rules: a rule file to use for every frame instead of the recorded rule sets (a what-if).
    pipe: a `nsl_pipeline.Pipeline` (model perception) whose segmenter, PSSG and ranker settings and
    reasoner settings to use (its loaded model is reused; its tracks, window and mission are not).
    hosted: the live segmenter and PSSG shared a process (`nsl stage host`), which hands the labels
    over as an object, without the wire's rounding. Raises ReplayError for an unreadable recording
    or one whose rule set is unknown.
    """
    from nsl_engine.api import compile_program
    from nsl_engine.errors import ReasonerError
    from nsl_pipeline import Pipeline
    from nsl_reasoner.bridge import Reasoner, load_rules, rules_identity
    from nsl_reasoner.hotswap import RulesRefused, vet_rules

    rec = Recording(folder)
    report = ReplayReport(str(folder))
    records = list(rec.records())
    seen = {k: {r.frame_id for r in records if r.key == k} for k in IDS_ONLY}
    assessments: dict[int, Assessment] = {}
    proposals: dict[int, Proposal] = {}
    texts: dict[str, tuple[str, str]] = {}  # identity -> (name, text)
    shipped_text, shipped_id = load_rules()
    texts[shipped_id] = ("landing.scl", shipped_text)
    first_mission: str | None = None
    for i, r in enumerate(records):
        where = f"{rec.folder}: record {i + 1}"
        if r.key == "reasoner/assessment":
            a = _decode(r, Assessment, where)
            assessments.setdefault(a.frame_id, a)
        elif r.key == "ranker/proposal":
            p = _decode(r, Proposal, where)
            if p.frame_id >= 0:
                proposals.setdefault(p.frame_id, p)
                first_mission = first_mission or p.mission
        elif r.key == "reasoner/rules":
            rs = _decode(r, RuleSet, where)
            texts[rules_identity(rs.name, rs.text)] = (rs.name, rs.text)
    frames_live = bool(seen["segmenter/labels"]) or rec.manifest.get("source") == "inprocess"
    # A fresh PSSG tracker (its ids start over) and ranker window, as a stack started with its
    # recording has; the segmenter's loaded model and the reasoner may be reused.
    from nsl_pssg import PssgBuilder

    base = pipe if pipe is not None else Pipeline(perception="model", vehicle=rec.vehicle)
    pipe = Pipeline(perception="model", vehicle=rec.vehicle, segmenter=base.segmenter,
                    pssg=PssgBuilder(base.pssg.config), reasoner=base.reasoner,
                    ranker_config=ranker_config if ranker_config is not None else base.ranker.config,
                    mission=first_mission or "safe")
    like = pipe.reasoner
    reasoners: dict[str, Reasoner] = {}

    def reasoner_for(identity: str) -> Reasoner:
        if identity not in reasoners:
            if identity not in texts:
                raise ReplayError(f"{rec.folder}: an assessment names rule set {identity!r}, whose text the recording"
                                  " does not hold (it was not put on nsl/{v}/reasoner/rules); pass it with rules=")
            name, text = texts[identity]
            try:
                reasoners[identity] = vet_rules(name, text, like=like, fixtures=[]).reasoner
            except RulesRefused as e:
                raise ReplayError(f"{rec.folder}: recorded rule set {identity}: {e}") from None
        return reasoners[identity]

    override = None
    if rules is not None:
        try:
            text, ident = load_rules(rules)
            program = compile_program(text)
        except ReasonerError as e:
            raise ReplayError(f"rules {rules}: {e}") from None
        override = Reasoner(program=program, rules_id=ident, source=text, provenance=like.provenance,
                            k=like.k, deterministic=like.deterministic, config=like.config)
    graphs_live = bool(seen["pssg/graph"])
    on_bus = rec.manifest.get("source") != "inprocess"
    if on_bus:
        from nsl_pssg.service import pssg_stage
        from nsl_segmenter.service import to_message

        pssg_process = pssg_stage(rec.vehicle, pipe.pssg).process
        model_name = Path(str(getattr(pipe.segmenter, "model_path", "default"))).name
    for i, r in enumerate(records):
        where = f"{rec.folder}: record {i + 1}"
        if r.key == "mission":
            pipe.set_mission(_decode(r, Mission, where))
            continue
        if r.key == "ranker/proposal" and r.payload is not None and _decode(r, Proposal, where).frame_id < 0:
            pipe.ranker.reset()  # the ranker cleared its window (an upstream stage lost liveliness)
            continue
        if r.key != "camera/frame":
            continue
        frame = _decode(r, CameraFrame, where)
        fid = frame.frame_id
        if frames_live and fid not in seen["segmenter/labels"]:
            report.skipped += 1
            continue
        report.frames += 1
        seg = pipe.segmenter.segment(frame.image)
        if graphs_live and fid not in seen["pssg/graph"]:
            continue
        if on_bus:  # what the PSSG service receives: the segmenter's message, through the codec unless hosted
            msg = to_message(frame, seg, model_name)
            graph = pssg_process(msg if hosted else decode(encode(msg)), None)
        else:  # exactly what nsl_pipeline.Pipeline.process does
            graph = pipe.pssg.build(seg.labels, seg.posteriors, frame.altitude_m / frame.intrinsics.fx, frame.intrinsics,
                                    altitude_m=frame.altitude_m, attitude=frame.attitude, frame_id=fid,
                                    stamp_ns=frame.stamp_ns, vehicle=frame.vehicle, relief=getattr(seg, "relief", None))
        recorded = assessments.get(fid)
        if recorded is None:
            continue
        core = override or reasoner_for(recorded.rules)
        if core.rules_id not in report.rules:
            report.rules.append(core.rules_id)
        new = core.assess(graph)
        report.assessments += 1
        _compare_assessment(recorded, new, report.differences)
        rp = proposals.get(fid)
        if rp is None:
            continue
        if any("is not alive: not proposing" in s for s in rp.reasons):
            continue  # the ranker did not rank this one (see nsl_ranker.service)
        newp = pipe.ranker.update(new)
        report.proposals += 1
        _compare_proposal(rp, newp, report.differences)
        if progress is not None:
            progress(report.frames)
    if rec.manifest.get("truncated"):
        report.notes.append(f"the recording was cut at {rec.manifest.get('max_bytes')} bytes")
    if not report.assessments:
        report.notes.append("no recorded assessment matched a replayed frame: nothing was compared")
    return report
