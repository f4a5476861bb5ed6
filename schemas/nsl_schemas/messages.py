"""Typed messages, one per row of docs/DESIGN.md#messages.

Every message is a keyword-only dataclass: the envelope fields of `Message` plus its body. The
declarations here ARE the wire contract: `codec.decode` validates incoming maps against them.
Bump `VERSION` (the schema major) on any change an old receiver could misread; adding a field
with a default is backward compatible and needs no bump.

Frames: pixel coordinates are image coordinates (x right, y down, origin top-left, px); bearings
are radians in the camera frame (angle_x positive right, angle_y positive down, as MAVLink
LANDING_TARGET); metric offsets are metres in body FRD (x forward, y right) unless a field says
otherwise.

Bounds: `Annotated[..., Bound(...)]` on a field is what `decode` enforces for it (sizes in px,
counts in items); every float must be finite. The limits are the module constants below.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field
from typing import Annotated, ClassVar, Literal

import numpy as np

from .codec import Bound, register
from .taxonomy import NUM_CLASSES
from .vocab import RELATIONS

__all__ = [
    "Message",
    "Intrinsics",
    "Attitude",
    "CameraFrame",
    "SegmenterLabels",
    "Region",
    "Relation",
    "RelationTable",
    "PssgGraph",
    "Fact",
    "Proof",
    "RegionVerdict",
    "Assessment",
    "Candidate",
    "Proposal",
    "GatewayStatus",
    "VehicleTelemetry",
    "Mission",
    "MissionStatus",
    "ProofCheck",
    "WhyAnswer",
    "RuleSet",
    "RuleSetReply",
    "Health",
    "FrameThumbnail",
    "AssessmentDigest",
    "jpeg_size",
    "MESSAGE_TYPES",
    "MAX_IMAGE_SIDE",
    "MAX_REGIONS",
    "MAX_RELATIONS",
    "MAX_PROOFS",
    "MAX_FACTS",
    "MAX_TEXT",
    "MAX_METRES",
    "POSTERIOR_ATOL",
    "MAX_RULE_TEXT",
    "now_ns",
]

MAX_IMAGE_SIDE = 8192  # px, any image-grid dimension (frames, labels, posteriors, region maps)
MAX_REGIONS = 65535  # a region map is uint16 with 0 = no region
MAX_RELATIONS = 1_000_000
MAX_PROOFS = 256  # per verdict and tag (top-k proofs keep k of them)
MAX_FACTS = 1024  # input facts of one proof
MAX_TEXT = 4096  # characters of any string (reasons, errors, rule-set ids)
_ID_TEXT = 64  # vehicle ids, stage names, model names
_SIDE = MAX_IMAGE_SIDE
_NAMED_FLOATS = 64  # entries of attribute / descriptor / weight maps

_Image = Annotated[np.ndarray, Bound(max_shape=(_SIDE, _SIDE, 3))]
_Grid = Annotated[np.ndarray, Bound(max_shape=(_SIDE, _SIDE))]
_ShortText = Annotated[str, Bound(max_len=_ID_TEXT)]
# Heights and distances in m: 100 km bounds any flight (a value of 1e300 m overflowed the PSSG's area maths).
MAX_METRES = 1e5
POSTERIOR_ATOL = 1.0 / 65535  # SegmenterLabels.posteriors travel as uint16 steps: half a step + float32 rounding
_Metres = Annotated[float, Bound(max_abs=MAX_METRES)]
_Reasons = Annotated[list[str], Bound(max_len=256)]


def now_ns() -> int:
    return time.time_ns()


def _require(cond: bool, what: str) -> None:
    if not cond:
        raise ValueError(what)


def _require_array(arr: np.ndarray, name: str, ndim: int, dtypes: tuple[str, ...]) -> None:
    _require(isinstance(arr, np.ndarray), f"{name} must be a numpy array")
    _require(arr.ndim == ndim, f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    _require(arr.dtype.kind + str(arr.dtype.itemsize) in dtypes or arr.dtype.name in dtypes,
             f"{name} dtype must be one of {dtypes}, got {arr.dtype}")


# A relief cell at or above this P(not flat) counts as a slope or step: the ranker keeps the touchdown
# disk off it and the PSSG's overlay hatches it (one threshold, so the picture matches the decision).
RELIEF_NOT_FLAT_P: float = 0.5


def _require_relief(relief: np.ndarray, grid: tuple[int, ...], grid_name: str) -> None:
    """A relief cue: (h, w) float16/float32 probabilities in [0, 1] on the `grid` shape."""
    _require_array(relief, "relief", 2, ("f2", "f4"))
    _require(relief.shape == grid, f"relief shape {relief.shape} differs from {grid_name} {grid}")
    _require(bool(np.all((relief >= 0) & (relief <= 1))), "relief must hold probabilities in [0, 1] (no NaN)")


@dataclass(kw_only=True)
class Message:
    """Envelope (docs/DESIGN.md#messages). `stamp_ns` is the capture time of the frame this message derives from."""

    SCHEMA: ClassVar[str] = ""
    VERSION: ClassVar[int] = 1

    vehicle: _ShortText = "uav0"
    frame_id: int = 0
    stamp_ns: int = 0
    produced_ns: int = field(default_factory=now_ns)


@dataclass(kw_only=True)
class Intrinsics:
    """Pinhole intrinsics in px for the frame's resolution."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        _require(self.fx > 0 and self.fy > 0, f"focal lengths must be positive, got fx={self.fx} fy={self.fy}")
        _require(0 < self.width <= MAX_IMAGE_SIDE and 0 < self.height <= MAX_IMAGE_SIDE,
                 f"size must be 1..{MAX_IMAGE_SIDE} px a side, got {self.width}x{self.height}")

    def scaled(self, width: int, height: int) -> Intrinsics:
        sx, sy = width / self.width, height / self.height
        return Intrinsics(fx=self.fx * sx, fy=self.fy * sy, cx=self.cx * sx, cy=self.cy * sy, width=width, height=height)

    @classmethod
    def for_size(cls, height: int, width: int, hfov_rad: float = float(np.deg2rad(73.7))) -> Intrinsics:
        """Square pixels, principal point at the image centre, horizontal FOV `hfov_rad` (the simulator's camera)."""
        f = (width / 2.0) / np.tan(hfov_rad / 2.0)
        return cls(fx=float(f), fy=float(f), cx=(width - 1) / 2.0, cy=(height - 1) / 2.0, width=int(width), height=int(height))

    def matrix(self) -> np.ndarray:
        """(3, 3) float64 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(kw_only=True)
class Attitude:
    """Vehicle attitude in radians (roll, pitch, yaw; NED / FRD conventions)."""

    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


@register
@dataclass(kw_only=True)
class CameraFrame(Message):
    SCHEMA: ClassVar[str] = "nsl.camera.frame"

    image: _Image  # (H, W, 3) uint8 RGB
    intrinsics: Intrinsics
    altitude_m: _Metres | None = None  # above ground level, when known
    attitude: Attitude | None = None
    # The vehicle's (north, east) m in the autopilot's local frame (its estimator's LOCAL_POSITION_NED)
    # when the frame was taken: the ranker's ground track follows it instead of visual odometry.
    position_m: tuple[float, float] | None = None
    source: Annotated[str, Bound(max_len=1024)] = ""

    def __post_init__(self) -> None:
        _require_array(self.image, "image", 3, ("u1",))
        _require(self.image.shape[2] == 3, f"image must be (H, W, 3) RGB, got shape {self.image.shape}")
        _require(self.image.shape[:2] == (self.intrinsics.height, self.intrinsics.width),
                 f"image shape {self.image.shape[:2]} does not match intrinsics {self.intrinsics.height}x{self.intrinsics.width}")


@register
@dataclass(kw_only=True)
class SegmenterLabels(Message):
    SCHEMA: ClassVar[str] = "nsl.segmenter.labels"
    # 2: confidence may be None (the segmenter stage sends none: no consumer reads it, the PSSG
    # takes its own from the posteriors; it was 0.3 of the 1.1 MB of a 480 x 640 labels message)
    VERSION: ClassVar[int] = 2

    labels: _Grid  # (H, W) uint8 class ids at frame resolution
    confidence: Annotated[np.ndarray | None, Bound(max_shape=(_SIDE, _SIDE))] = None  # (H, W) uint8, max posterior * 255
    # (C, h, w) float32 (or float16) class posteriors at reduced resolution. They travel as uint16
    # (p * 65535, half of float32's bytes) and decode as float32 within POSTERIOR_ATOL; the PSSG
    # (their one consumer) decides the same on sil:0-17 (docs/RESULTS.md#data-plane).
    posteriors: Annotated[np.ndarray, Bound(max_shape=(NUM_CLASSES, _SIDE, _SIDE), finite=True, unit_wire="u2")]
    intrinsics: Intrinsics
    altitude_m: _Metres | None = None
    attitude: Attitude | None = None
    # The vehicle's (north, east) m in the autopilot's local frame (its estimator's LOCAL_POSITION_NED)
    # (CameraFrame.position_m, passed on)
    position_m: tuple[float, float] | None = None
    inference_ms: float = 0.0
    model: Annotated[str, Bound(max_len=256)] = ""
    # (h, w) float16/float32 P(not flat) in [0, 1] on the posteriors' grid: slope > 10 deg or a step
    # > 0.1 m near the pixel (nsl_sim.relief.not_flat_mask is its definition); None = no relief cue.
    relief: Annotated[np.ndarray | None, Bound(max_shape=(_SIDE, _SIDE))] = None

    def __post_init__(self) -> None:
        _require_array(self.labels, "labels", 2, ("u1",))
        _require(not self.labels.size or int(self.labels.max()) < NUM_CLASSES,
                 f"labels must be class ids below {NUM_CLASSES}, got {int(self.labels.max()) if self.labels.size else 0}")
        if self.confidence is not None:
            _require_array(self.confidence, "confidence", 2, ("u1",))
            _require(self.confidence.shape == self.labels.shape,
                     f"confidence shape {self.confidence.shape} differs from labels {self.labels.shape}")
        _require_array(self.posteriors, "posteriors", 3, ("f2", "f4"))
        _require(self.posteriors.shape[0] == NUM_CLASSES,
                 f"posteriors must have {NUM_CLASSES} channels, got {self.posteriors.shape[0]}")
        if self.relief is not None:
            _require_relief(self.relief, self.posteriors.shape[1:], "the posteriors' grid")


@dataclass(kw_only=True)
class Region:
    """One PSSG node. `posterior` has NUM_CLASSES entries summing to ~1."""

    id: int  # tracking id, stable across frames
    cls: int  # argmax class id
    posterior: Annotated[list[float], Bound(max_len=NUM_CLASSES)]
    area_m2: float
    centroid_px: tuple[float, float]  # (x, y) image px (whatever the region map's grid)
    bbox_px: tuple[int, int, int, int]  # (x0, y0, x1, y1) image px, exclusive end
    # attribute name (vocab.ATTRIBUTES) -> probability
    attributes: Annotated[dict[str, float], Bound(max_len=_NAMED_FLOATS)]
    # solidity, rectangularity, ...
    descriptors: Annotated[dict[str, float], Bound(max_len=_NAMED_FLOATS)] = field(default_factory=dict)
    age: int = 1  # frames this track has existed

    def __post_init__(self) -> None:
        # The texts are only formatted on failure: a graph builds (and a receiver decodes) ~100 a frame.
        if len(self.posterior) != NUM_CLASSES:
            raise ValueError(f"region {self.id} posterior must have {NUM_CLASSES} entries, got {len(self.posterior)}")
        if not 0 <= self.cls < NUM_CLASSES:
            raise ValueError(f"region {self.id} class id must be in [0, {NUM_CLASSES - 1}], got {self.cls}")


@dataclass(kw_only=True)
class Relation:
    name: _ShortText  # vocab.RELATIONS
    a: int  # region id
    b: int  # region id
    p: float


_REL_CODE = {name: i for i, name in enumerate(RELATIONS)}


@dataclass(kw_only=True, eq=False)
class RelationTable:
    """A graph's relations as columns: row i is RELATIONS[code[i]](a[i], b[i]) with probability p[i].

    A frame holds thousands of relations; as four arrays they cost one array each to build, send
    and decode, where a list cost an object (and a msgpack map) per relation. Iterating, indexing
    and `==` against a list of `Relation` work as on a list; `from_relations` builds one from such a list.
    """

    code: Annotated[np.ndarray, Bound(max_shape=(MAX_RELATIONS,))]  # (M,) uint8: index into vocab.RELATIONS
    a: Annotated[np.ndarray, Bound(max_shape=(MAX_RELATIONS,))]  # (M,) int64 region id
    b: Annotated[np.ndarray, Bound(max_shape=(MAX_RELATIONS,))]  # (M,) int64 region id
    p: Annotated[np.ndarray, Bound(max_shape=(MAX_RELATIONS,))]  # (M,) float64 in [0, 1]

    def __post_init__(self) -> None:
        # The texts are only formatted on failure (every graph built or decoded checks these).
        cols = {"code": self.code, "a": self.a, "b": self.b, "p": self.p}
        for name, arr in cols.items():
            if not (isinstance(arr, np.ndarray) and arr.ndim == 1):
                raise ValueError(f"relations.{name} must be a 1-D array, got {getattr(arr, 'shape', type(arr).__name__)}")
        n = self.code.shape[0]
        if not all(arr.shape[0] == n for arr in cols.values()):
            raise ValueError(f"relations columns differ in length: {', '.join(f'{k} {v.shape[0]}' for k, v in cols.items())}")
        for name in ("code", "a", "b"):
            arr = cols[name]
            if not (arr.dtype.kind in "iu" or n == 0):
                raise ValueError(f"relations.{name} must hold integers, got {arr.dtype}")
        if not (self.p.dtype.kind == "f" or n == 0):
            raise ValueError(f"relations.p must hold floats, got {self.p.dtype}")
        if n:
            bad = np.flatnonzero((self.code < 0) | (self.code >= len(RELATIONS)))
            _require(bad.size == 0, f"relations.code[{bad[0] if bad.size else 0}] is not a relation of vocab.RELATIONS")
            bad = np.flatnonzero(~((self.p >= 0.0) & (self.p <= 1.0)))
            _require(bad.size == 0, f"relations.p[{bad[0] if bad.size else 0}] must be a probability in [0, 1]")
        self.code = self.code.astype(np.uint8, copy=False)
        self.a = self.a.astype(np.int64, copy=False)
        self.b = self.b.astype(np.int64, copy=False)
        self.p = self.p.astype(np.float64, copy=False)

    @classmethod
    def empty(cls) -> RelationTable:
        z = np.zeros(0, np.int64)
        return cls(code=np.zeros(0, np.uint8), a=z, b=z, p=np.zeros(0))

    @classmethod
    def from_relations(cls, relations) -> RelationTable:
        """From an iterable of `Relation` (ValueError naming the first unknown relation name)."""
        rels = list(relations)
        unknown = [r.name for r in rels if r.name not in _REL_CODE]
        if unknown:
            raise ValueError(f"unknown relation {unknown[0]!r} (not in vocab.RELATIONS)")
        return cls(code=np.asarray([_REL_CODE[r.name] for r in rels], np.uint8).reshape(len(rels)),
                   a=np.asarray([int(r.a) for r in rels], np.int64).reshape(len(rels)),
                   b=np.asarray([int(r.b) for r in rels], np.int64).reshape(len(rels)),
                   p=np.asarray([float(r.p) for r in rels], np.float64).reshape(len(rels)))

    @property
    def names(self) -> list[str]:
        return [RELATIONS[c] for c in self.code.tolist()]

    def __len__(self) -> int:
        return int(self.code.shape[0])

    def __iter__(self):
        for name, a, b, p in zip(self.names, self.a.tolist(), self.b.tolist(), self.p.tolist(), strict=True):
            yield Relation(name=name, a=a, b=b, p=p)

    def __getitem__(self, i):
        if isinstance(i, slice):
            return RelationTable(code=self.code[i], a=self.a[i], b=self.b[i], p=self.p[i])
        return Relation(name=RELATIONS[int(self.code[i])], a=int(self.a[i]), b=int(self.b[i]), p=float(self.p[i]))

    def __eq__(self, other: object) -> bool:
        if isinstance(other, RelationTable):
            return all(np.array_equal(getattr(self, k), getattr(other, k)) for k in ("code", "a", "b", "p"))
        if isinstance(other, (list, tuple)):
            return list(self) == list(other)
        return NotImplemented

    def __repr__(self) -> str:
        return f"RelationTable({len(self)} relations)"


@register
@dataclass(kw_only=True)
class PssgGraph(Message):
    SCHEMA: ClassVar[str] = "nsl.pssg.graph"
    # 2: relations as columns (RelationTable), was a list of maps; 3: regions as a column table
    VERSION: ClassVar[int] = 3

    regions: Annotated[list[Region], Bound(max_len=MAX_REGIONS, columns=True)]
    relations: RelationTable  # a list of Relation is accepted and converted
    # (h, w) uint16: 0 = no region, else index into `regions` + 1. The image grid or an integer
    # fraction of it (the PSSG's work grid: h = height / s); scale = w / intrinsics.width.
    region_map: _Grid
    intrinsics: Intrinsics
    gsd_m: _Metres  # metres per pixel at the image centre
    altitude_m: _Metres | None = None
    attitude: Attitude | None = None
    # The vehicle's (north, east) m in the autopilot's local frame (its estimator's LOCAL_POSITION_NED)
    # (CameraFrame.position_m, passed on)
    position_m: tuple[float, float] | None = None
    build_ms: float = 0.0
    # (h, w) float16/float32 P(not flat) in [0, 1] on the region map's grid (the relief cue the
    # PSSG was given, see SegmenterLabels.relief); None = no relief cue.
    relief: Annotated[np.ndarray | None, Bound(max_shape=(_SIDE, _SIDE))] = None

    def __post_init__(self) -> None:
        if not isinstance(self.relations, RelationTable):
            self.relations = RelationTable.from_relations(self.relations)
        _require_array(self.region_map, "region_map", 2, ("u2",))
        _require(self.gsd_m > 0, f"gsd_m must be positive, got {self.gsd_m}")
        # A map value past the regions would index outside them in every consumer (the fuzz found it).
        top = int(self.region_map.max()) if self.region_map.size else 0
        _require(top <= len(self.regions), f"region_map refers to region {top} of {len(self.regions)}")
        if self.relief is not None:
            _require_relief(self.relief, self.region_map.shape, "region_map")


@dataclass(kw_only=True)
class Fact:
    """An input fact a proof used, e.g. near_to(12, 31) with p = 0.91."""

    pred: _ShortText
    args: Annotated[list[int | float | str | bool], Bound(max_len=16)]
    p: float
    negated: bool = False


@dataclass(kw_only=True)
class Proof:
    prob: float
    rules: Annotated[list[str], Bound(max_len=256)]  # names of the rules that fired, outermost first
    facts: Annotated[list[Fact], Bound(max_len=MAX_FACTS)]


@dataclass(kw_only=True)
class RegionVerdict:
    id: int
    hazard: float
    safe: float
    landable: float
    hazard_proofs: Annotated[list[Proof], Bound(max_len=MAX_PROOFS)] = field(default_factory=list)
    safe_proofs: Annotated[list[Proof], Bound(max_len=MAX_PROOFS)] = field(default_factory=list)


@register
@dataclass(kw_only=True)
class Assessment(Message):
    SCHEMA: ClassVar[str] = "nsl.reasoner.assessment"
    # 2: its graph's relations as columns; 3: verdicts (their proofs and facts) and the graph's regions as column tables
    VERSION: ClassVar[int] = 3

    verdicts: Annotated[list[RegionVerdict], Bound(max_len=MAX_REGIONS, columns=True)]
    graph: PssgGraph  # the graph it was computed from, so the ranker needs one subscription
    provenance: _ShortText = "topkproofs"
    k: int = 3
    rules: str = ""  # rule-set identity (file name and content hash)
    reason_ms: float = 0.0


@dataclass(kw_only=True)
class Candidate:
    region_id: int
    score: float
    passed_gate: bool
    reasons: _Reasons = field(default_factory=list)


@register
@dataclass(kw_only=True)
class Proposal(Message):
    SCHEMA: ClassVar[str] = "nsl.ranker.proposal"

    # hold / aborted: the operator's hold or abort (docs/DESIGN.md#ranking); no bearing, not forwarded
    status: Literal["ok", "no_safe_site", "hold", "aborted"]
    mission: _ShortText
    region_id: int | None = None
    touchdown_px: tuple[float, float] | None = None  # (x, y) image px
    angle_x: float | None = None  # rad, positive right of the optical axis
    angle_y: float | None = None  # rad, positive below the optical axis
    offset_m: tuple[float, float] | None = None  # ground offset (forward, right) in metres, body FRD
    distance_m: float | None = None  # slant distance to the touchdown point
    size_rad: tuple[float, float] | None = None  # angular size of the clear disk (x, y)
    clearance_m: float | None = None
    score: float = 0.0
    valid_until_ns: int = 0
    reasons: _Reasons = field(default_factory=list)
    candidates: Annotated[list[Candidate], Bound(max_len=MAX_REGIONS)] = field(default_factory=list)
    mission_seq: int = 0  # sequence number of the mission it was ranked under (Mission.seq)
    target_px: tuple[float, float] | None = None  # the mission's target re-projected into this frame (image px)
    rules: str = ""  # the rule-set identity of the assessment it was ranked from (Assessment.rules)

    def __post_init__(self) -> None:
        if self.status == "ok":
            _require(self.region_id is not None and self.touchdown_px is not None,
                     "an 'ok' proposal needs region_id and touchdown_px")


@register
@dataclass(kw_only=True)
class GatewayStatus(Message):
    SCHEMA: ClassVar[str] = "nsl.gateway.status"

    state: _ShortText  # e.g. "forwarding", "holding"
    reason: str
    forwarding: bool
    autopilot: _ShortText = "unknown"  # "px4", "ardupilot", "unknown"
    link: str = ""
    targets_sent: int = 0
    last_proposal_frame: int | None = None
    rejected: dict[str, int] = field(default_factory=dict)  # proposals refused since start, by reason
    last_rejected: str = ""  # what the last refused proposal was refused for


@register
@dataclass(kw_only=True)
class VehicleTelemetry(Message):
    SCHEMA: ClassVar[str] = "nsl.vehicle.telemetry"

    altitude_m: _Metres | None = None  # above ground (rangefinder, else relative altitude)
    attitude: Attitude | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    alt_msl_m: _Metres | None = None
    relative_alt_m: _Metres | None = None
    local_ned_m: tuple[float, float, float] | None = None
    rangefinder_m: _Metres | None = None


@register
@dataclass(kw_only=True)
class Mission(Message):
    SCHEMA: ClassVar[str] = "nsl.mission"

    mode: Literal["safe", "emergency", "rescue"]
    # Emergency centre / rescue target in the image of frame `frame_id` (< 0: the latest frame the
    # ranker ranked); the ranker converts it once into `target_ground_m` and tracks that point.
    target_px: tuple[float, float] | None = None
    # overrides of the config's weights
    weights: Annotated[dict[str, float], Bound(max_len=_NAMED_FLOATS)] = field(default_factory=dict)
    seq: int = 0  # the sender's sequence number, > the running one (0: the ranker numbers it)
    state: Literal["active", "hold", "aborted"] = "active"  # hold: rank but send no target; aborted: no targets
    # (north, east) m in the ranker's ground frame (nsl_ranker.target: fixed on the ground, origin
    # where its track started); set by the ranker from target_px, or given directly.
    target_ground_m: tuple[_Metres, _Metres] | None = None


@register
@dataclass(kw_only=True)
class MissionStatus(Message):
    """What the ranker runs, on `nsl/{v}/ranker/mission`: put after every mission it received (the
    acknowledgement, `request_*` naming that mission) and the answer to a query there."""

    SCHEMA: ClassVar[str] = "nsl.ranker.mission"

    mission: Mission  # the mission in force (its seq, state, target_ground_m)
    accepted: bool = True  # the request was taken (False: refused, `reason` says why; the old one runs)
    request_seq: int = 0  # seq of the mission this acknowledges, as sent (0 for a query's answer)
    request_ns: int = 0  # that mission's produced_ns, so a sender finds its own acknowledgement
    reason: str = ""
    target_px: tuple[float, float] | None = None  # the target in the latest frame, image px
    vehicle_ground_m: tuple[_Metres, _Metres] | None = None  # (north, east) m of the nadir, same frame
    latest_frame: int | None = None  # frame id of the latest frame ranked


@dataclass(kw_only=True)
class ProofCheck:
    """One proof of a why answer and what the ranker made of it."""

    text: str  # `0.84 via r_hazard_near_person: near_to(12, 31) 0.91, person(31) 0.93`
    prob: float
    rules: Annotated[list[str], Bound(max_len=256)]
    # kept: counts against the region; discharged: checked at pixel level instead; safe: a safe proof
    status: Literal["kept", "discharged", "safe"]
    how: str = ""  # for discharged: how it was checked, in words
    neighbour: int | None = None  # the region a discharged proximity proof is about
    clearance_m: float | None = None  # measured distance from the touchdown point to that neighbour
    required_m: float | None = None  # what the disk test needs (min_clearance_m, + moving margin)


@register
@dataclass(kw_only=True)
class WhyAnswer(Message):
    """The ranker's answer on `nsl/{v}/ranker/why` for one region of the latest frame (docs/DESIGN.md#ranking)."""

    SCHEMA: ClassVar[str] = "nsl.ranker.why"

    question: Literal["why", "why_not"]
    region_id: int
    found: bool  # the region is in the latest frame
    mission: _ShortText = ""
    mission_seq: int = 0
    cls: _ShortText = ""  # class name
    verdict: _ShortText = ""  # chosen, passed, or the first failure's kind (hazardous, too_small, ...)
    chosen_id: int | None = None
    hazard: float | None = None  # the reasoner's P(hazard), P(safe), P(landable)
    safe: float | None = None
    landable: float | None = None
    own_hazard: float | None = None  # what the gate reads after discharging
    hazard_proofs: Annotated[list[ProofCheck], Bound(max_len=MAX_PROOFS)] = field(default_factory=list)
    safe_proofs: Annotated[list[ProofCheck], Bound(max_len=MAX_PROOFS)] = field(default_factory=list)
    frames_window: int = 0  # the gate: window frames, frames the region was in, passed or not
    frames_present: int = 0
    gate_passed: bool = False
    failures: _Reasons = field(default_factory=list)
    clearance_m: float | None = None
    max_clearance_m: float | None = None
    score: float = 0.0
    terms: Annotated[dict[str, float], Bound(max_len=_NAMED_FLOATS)] = field(default_factory=dict)  # w_k * b_k
    features: Annotated[dict[str, float], Bound(max_len=_NAMED_FLOATS)] = field(default_factory=dict)  # b_k
    lines: _Reasons = field(default_factory=list)  # the answer in words, most important first


# Characters of a rule set sent to the reasoners (the shipped landing.scl is about 4.5 k).
MAX_RULE_TEXT = 256 * 1024


@register
@dataclass(kw_only=True)
class RuleSet(Message):
    """A rule set for the running reasoners: the payload of a query on `nsl/{v}/rules` (`nsl rules deploy`)."""

    SCHEMA: ClassVar[str] = "nsl.rules.set"

    name: _ShortText  # the file name, e.g. "landing.scl" (the first half of the rule-set identity)
    text: Annotated[str, Bound(max_len=MAX_RULE_TEXT)]  # the Scallop-language source


@register
@dataclass(kw_only=True)
class RuleSetReply(Message):
    """A reasoner's answer to a `RuleSet` query: taken, or refused with the reason (the old set keeps running)."""

    SCHEMA: ClassVar[str] = "nsl.rules.reply"

    accepted: bool
    rules: str  # the rule-set identity in force after this query (`name@sha256[:8]`)
    offered: str = ""  # the identity of the offered set ("" when it could not be read)
    kind: _ShortText = ""  # why it was refused: size, bytes, name, compile, lint, fixtures, decode, ...
    reason: str = ""  # one line naming what failed and where (file:line:col, fixture and region)


@register
@dataclass(kw_only=True)
class Health(Message):
    SCHEMA: ClassVar[str] = "nsl.health"

    stage: _ShortText
    received: int
    processed: int
    dropped: int
    errors: int
    late: int = 0  # inputs older than the last one taken (replicas upstream finished out of order)
    latency_ms_p50: float | None = None
    latency_ms_p95: float | None = None
    uptime_s: float = 0.0
    last_error: str = ""
    error_kinds: dict[str, int] = field(default_factory=dict)  # errors by kind ("decode", "process:ValueError", ...)
    # the process's shared-memory pool (nsl_runtime.shm; one for all stages of a host): large puts
    # sent from it ("shared"), as plain bytes ("plain"), plain because every buffer was held ("full");
    # empty where the stage has no pool
    shm_puts: dict[str, int] = field(default_factory=dict)
    # (frame_id, its core's start, its output's produced_ns), ns, of its latest frames, oldest first:
    # the start minus the upstream output's produced_ns is the hop's overhead (nsl_eval.bench_zenoh)
    frame_times: Annotated[list[tuple[int, int, int]], Bound(max_len=256)] = field(default_factory=list)


# -- the ground link's light stream (docs/DESIGN.md#deployment) -----------------------------------
MAX_THUMBNAIL_SIDE = 1024  # px, either side of a thumbnail
MAX_THUMBNAIL_BYTES = 256 * 1024  # a 160 x 120 JPEG is about 5 kB
MAX_ZLIB_BYTES = 16 * 2**20  # a compressed region map (the map itself is bounded by MAX_IMAGE_SIDE)
_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) px from a JPEG's start-of-frame header; ValueError naming what is wrong.

    Reads only marker headers (no pixel decoding), so hostile bytes cost at most one pass.
    """
    _require(data[:2] == b"\xff\xd8", "jpeg must start with the JPEG start-of-image marker FF D8")
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise ValueError(f"jpeg: no marker at byte {i} (got {data[i]:#04x})")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            i += 2
            continue
        _require(marker not in (0xD9, 0xDA), "jpeg: no start-of-frame header before the image data")
        length = int.from_bytes(data[i + 2:i + 4], "big")
        _require(length >= 2 and i + 2 + length <= n, f"jpeg: segment {marker:#04x} at byte {i} runs past the end")
        if marker in _SOF:
            _require(length >= 7, f"jpeg: start-of-frame segment at byte {i} is too short")
            height = int.from_bytes(data[i + 5:i + 7], "big")
            width = int.from_bytes(data[i + 7:i + 9], "big")
            return width, height
        i += 2 + length
    raise ValueError("jpeg: no start-of-frame header")


@register
@dataclass(kw_only=True)
class FrameThumbnail(Message):
    """A small JPEG of one camera frame, what the ground link carries instead of the frame.

    `jpeg` decodes to `width` x `height` px RGB (checked against its header, not decoded here);
    the frame it was made from was `frame_width` x `frame_height` px, so an overlay point in frame
    px (x, y) lands at (x * width / frame_width, y * height / frame_height) on the thumbnail.
    """

    SCHEMA: ClassVar[str] = "nsl.camera.thumbnail"

    jpeg: Annotated[bytes, Bound(max_len=MAX_THUMBNAIL_BYTES)]
    width: int
    height: int
    frame_width: int
    frame_height: int
    altitude_m: _Metres | None = None

    def __post_init__(self) -> None:
        _require(0 < self.width <= MAX_THUMBNAIL_SIDE and 0 < self.height <= MAX_THUMBNAIL_SIDE,
                 f"thumbnail size must be 1..{MAX_THUMBNAIL_SIDE} px a side, got {self.width}x{self.height}")
        _require(0 < self.frame_width <= MAX_IMAGE_SIDE and 0 < self.frame_height <= MAX_IMAGE_SIDE,
                 f"frame size must be 1..{MAX_IMAGE_SIDE} px a side, got {self.frame_width}x{self.frame_height}")
        _require(isinstance(self.jpeg, bytes), "jpeg must be bytes")
        size = jpeg_size(self.jpeg)
        _require(size == (self.width, self.height),
                 f"jpeg header says {size[0]}x{size[1]} px, the message {self.width}x{self.height}")


_Column = Annotated[np.ndarray, Bound(max_shape=(MAX_REGIONS,))]


@register
@dataclass(kw_only=True)
class AssessmentDigest(Message):
    """One frame's assessment as the ground link carries it by default (`nsl_runtime.downlink`).

    Row i of the (N,) columns is region i, whose pixels hold i + 1 in the region map. The map
    travels zlib-compressed (`map_shape` (h, w) uint16, the PSSG's work grid: scale =
    w / intrinsics.width); `region_map` is it inflated (checked on construction, so a hostile map
    fails `decode`). Proofs travel only in `verdicts`, for the regions the frame's proposal names;
    `relations` only among those. Not sent: posteriors, attributes, relief, the other relations.
    """

    SCHEMA: ClassVar[str] = "nsl.ranker.digest"

    intrinsics: Intrinsics
    gsd_m: _Metres
    altitude_m: _Metres | None = None
    region_id: _Column  # (N,) int64 tracking ids
    cls: _Column  # (N,) uint8 class ids
    area_m2: _Column  # (N,) float32
    centroid_px: Annotated[np.ndarray, Bound(max_shape=(MAX_REGIONS, 2))]  # (N, 2) float32 (x, y) image px
    bbox_px: Annotated[np.ndarray, Bound(max_shape=(MAX_REGIONS, 4))]  # (N, 4) int32 (x0, y0, x1, y1) image px
    hazard: _Column  # (N,) float32 P(hazard)
    safe: _Column  # (N,) float32 P(safe)
    landable: _Column  # (N,) float32 P(landable)
    map_shape: tuple[int, int]
    region_map_zlib: Annotated[bytes, Bound(max_len=MAX_ZLIB_BYTES)]
    verdicts: Annotated[list[RegionVerdict], Bound(max_len=MAX_REGIONS)] = field(default_factory=list)
    relations: RelationTable = field(default_factory=RelationTable.empty)
    provenance: _ShortText = "topkproofs"
    k: int = 3
    rules: str = ""
    reason_ms: float = 0.0
    build_ms: float = 0.0

    def __post_init__(self) -> None:
        n = None
        for name, dtypes, ndim in (("region_id", ("i8",), 1), ("cls", ("u1",), 1), ("area_m2", ("f4",), 1),
                                   ("centroid_px", ("f4",), 2), ("bbox_px", ("i4",), 2), ("hazard", ("f4",), 1),
                                   ("safe", ("f4",), 1), ("landable", ("f4",), 1)):
            arr = getattr(self, name)
            _require_array(arr, name, ndim, dtypes)
            n = arr.shape[0] if n is None else n
            _require(arr.shape[0] == n, f"{name} has {arr.shape[0]} rows, region_id {n}")
        _require(self.centroid_px.shape[1:] == (2,), f"centroid_px must be (N, 2), got {self.centroid_px.shape}")
        _require(self.bbox_px.shape[1:] == (4,), f"bbox_px must be (N, 4), got {self.bbox_px.shape}")
        _require(not self.cls.size or int(self.cls.max()) < NUM_CLASSES, f"cls must be class ids below {NUM_CLASSES}")
        for name in ("hazard", "safe", "landable"):
            p = getattr(self, name)
            _require(bool(np.all((p >= 0) & (p <= 1))), f"{name} must hold probabilities in [0, 1] (no NaN)")
        _require(bool(np.all(np.isfinite(self.area_m2))) and bool(np.all(np.isfinite(self.centroid_px))),
                 "area_m2 and centroid_px must be finite")
        _require(self.gsd_m > 0, f"gsd_m must be positive, got {self.gsd_m}")
        h, w = self.map_shape
        _require(0 <= h <= MAX_IMAGE_SIDE and 0 <= w <= MAX_IMAGE_SIDE,
                 f"map_shape must be 0..{MAX_IMAGE_SIDE} a side, got {self.map_shape}")
        want = h * w * 2
        inflate = zlib.decompressobj()
        try:  # at most the declared map's size is ever inflated: a zlib bomb stops there
            raw = inflate.decompress(self.region_map_zlib, want)
        except zlib.error as exc:
            raise ValueError(f"region_map_zlib is not zlib data: {exc}") from None
        if len(raw) != want or not inflate.eof:
            got = (f"more than {want}" if inflate.unconsumed_tail or (len(raw) == want and not inflate.eof)
                   else f"{len(raw)}" + ("" if inflate.eof else ", truncated"))
            raise ValueError(f"region_map_zlib must inflate to exactly {want} bytes ({h}x{w} uint16), got {got}")
        region_map = np.frombuffer(raw, dtype="<u2").reshape(h, w)
        top = int(region_map.max()) if region_map.size else 0
        _require(top <= n, f"region_map refers to region {top} of {n}")
        self._region_map = region_map  # not a field: never sent, rebuilt by every receiver
        if not isinstance(self.relations, RelationTable):
            self.relations = RelationTable.from_relations(self.relations)

    @property
    def region_map(self) -> np.ndarray:
        """(h, w) uint16, read-only: 0 = no region, else row index + 1."""
        return self._region_map


MESSAGE_TYPES: tuple[type[Message], ...] = (
    CameraFrame,
    SegmenterLabels,
    PssgGraph,
    Assessment,
    Proposal,
    GatewayStatus,
    VehicleTelemetry,
    Mission,
    MissionStatus,
    WhyAnswer,
    RuleSet,
    RuleSetReply,
    Health,
    FrameThumbnail,
    AssessmentDigest,
)
