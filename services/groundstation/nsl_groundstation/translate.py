"""Pure translation core: decoded pipeline messages -> what to log to Rerun, where, and when.

Nothing here opens a network session or a recording: each function maps one message to a list
of `(entity_path, archetype)` pairs, and `Translator` adds the little cross-message state the
views need (the assessment behind a proposal, which series were already styled, the last frame
of each vehicle) and the times to log them at. `recorder.Recorder` does the logging.

Entity paths are per vehicle (`EntityPaths`): the camera image, segmentation and touchdown
overlay share `{v}/camera/...` so one 2D view shows them together (image px: x right, y down).

Timelines: `frame` (sequence, the envelope's `frame_id`) and `capture` (timestamp, the envelope's
`stamp_ns`). Messages that are not about one frame (health, telemetry, gateway status, mission)
are logged at the vehicle's newest frame and at their own stamp (or production time).
"""

from __future__ import annotations

import collections
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import rerun as rr
from nsl_schemas.messages import (
    Assessment,
    CameraFrame,
    GatewayStatus,
    Health,
    Message,
    Mission,
    Proposal,
    PssgGraph,
    RegionVerdict,
    SegmenterLabels,
    VehicleTelemetry,
)
from nsl_schemas.taxonomy import CLASSES, PALETTE

from .bounds import DistinctRecent
from .explain import chosen_site_proofs, class_name, region_label

__all__ = [
    "Entry",
    "Logged",
    "EntityPaths",
    "TranslateConfig",
    "DEFAULT_GRAPH_RELATIONS",
    "annotation_context",
    "static_entries",
    "vehicle_static_entries",
    "camera_frame",
    "segmenter_labels",
    "pssg_graph",
    "assessment",
    "proposal",
    "gateway_status",
    "vehicle_telemetry",
    "health",
    "mission",
    "liveliness",
    "warning",
    "verdict_color",
    "Translator",
]

Entry = tuple[str, rr.AsComponents]

# Relations drawn as graph edges by default. The spatial orderings (above/below/left/right) and
# far_from hold between almost every pair of regions and would hide the ones the rules use.
DEFAULT_GRAPH_RELATIONS: Final[frozenset[str]] = frozenset({"adjacent_to", "near_to", "contain", "on", "surrounded_by"})

HAZARD_RGB: Final[tuple[int, int, int]] = (220, 40, 40)
SAFE_RGB: Final[tuple[int, int, int]] = (40, 180, 70)
UNSURE_RGB: Final[tuple[int, int, int]] = (235, 170, 30)
TOUCHDOWN_RGB: Final[tuple[int, int, int]] = (0, 255, 120)
LATENCY_SERIES: Final[tuple[str, str]] = ("p50", "p95")
COUNT_SERIES: Final[tuple[str, str]] = ("dropped", "errors")
VERDICT_SERIES: Final[tuple[str, str]] = ("hazard", "safe")
ATTITUDE_SERIES: Final[tuple[str, str, str]] = ("roll", "pitch", "yaw")
FRAME_STAGES: Final[dict[type[Message], str]] = {
    CameraFrame: "camera", SegmenterLabels: "segmenter", PssgGraph: "pssg", Assessment: "reasoner", Proposal: "ranker",
}


class EntityPaths:
    """The entity paths of one vehicle; the blueprint builds its views from the same names."""

    def __init__(self, vehicle: str) -> None:
        v = vehicle
        self.vehicle = v
        self.root = v
        self.camera = f"{v}/camera"
        self.image = f"{v}/camera/image"
        self.segmentation = f"{v}/camera/segmentation"
        self.regions = f"{v}/camera/regions"
        self.touchdown = f"{v}/camera/touchdown"
        self.clearance = f"{v}/camera/clearance"
        self.chosen = f"{v}/camera/chosen"
        self.graph = f"{v}/pssg/graph"
        self.verdicts = f"{v}/verdicts"
        self.verdict_table = f"{v}/verdicts/table"
        self.proposal = f"{v}/proposal"
        # "decision" sorts before "proofs": the viewer lists same-time rows by entity path.
        self.reasons = f"{v}/proposal/decision"
        self.proofs = f"{v}/proposal/proofs"
        self.score = f"{v}/proposal/score"
        self.latency = f"{v}/latency"
        self.health = f"{v}/health"
        self.health_log = f"{v}/health/log"
        self.gateway = f"{v}/gateway"
        self.gateway_status = f"{v}/gateway/status"
        self.targets_sent = f"{v}/gateway/targets_sent"
        self.vehicle_state = f"{v}/vehicle"
        self.altitude = f"{v}/vehicle/altitude_m"
        self.attitude = f"{v}/vehicle/attitude_deg"
        self.position = f"{v}/vehicle/position"
        self.mission = f"{v}/mission"
        self.warnings = f"{v}/groundstation/warnings"

    def verdict(self, region_id: int) -> str:
        return f"{self.verdicts}/{region_label(region_id)}"

    def stage_latency(self, stage: str) -> str:
        """Health-reported p50 / p95 of one stage (ms)."""
        return f"{self.health}/{rr.escape_entity_path_part(stage)}/latency_ms"

    def stage_counts(self, stage: str) -> str:
        return f"{self.health}/{rr.escape_entity_path_part(stage)}/counts"

    def since_capture(self, stage: str) -> str:
        """Per frame: the stage's output time minus the frame's capture time (ms)."""
        return f"{self.latency}/{stage}/since_capture_ms"

    def compute(self, stage: str) -> str:
        """Per frame: the stage's own compute time as it reports it (ms)."""
        return f"{self.latency}/{stage}/compute_ms"


@dataclass(frozen=True)
class TranslateConfig:
    """What to draw. `relation_floor`: relations below this probability get no graph edge."""

    relation_floor: float = 0.5
    graph_relations: frozenset[str] = DEFAULT_GRAPH_RELATIONS
    jpeg_quality: int | None = None  # None: raw RGB (lossless, ~1 MB per 640x480 frame)
    proofs_per_verdict: int = 3
    node_radius: float = 8.0
    chosen_node_radius: float = 14.0
    graph_width: float = 800.0  # graph node positions: image centroids scaled to this width
    assessments_kept: int = 16  # per vehicle, to find the assessment behind a proposal


@dataclass
class Logged:
    """A message's entries with the times to log them at (`frame_id` None: no frame timeline)."""

    frame_id: int | None
    stamp_ns: int
    entries: list[Entry] = field(default_factory=list)
    static: list[Entry] = field(default_factory=list)


# -- static context -------------------------------------------------------------------------------


def annotation_context() -> rr.AnnotationContext:
    """The taxonomy's classes as Rerun class descriptions (id, name, colour)."""
    return rr.AnnotationContext([rr.AnnotationInfo(id=c.id, label=c.name, color=c.color) for c in CLASSES])


def static_entries() -> list[Entry]:
    """Logged once, static, at the root: every vehicle's segmentation and boxes use these colours."""
    return [("/", annotation_context())]


def vehicle_static_entries(vehicle: str, stages: Iterable[str] = ()) -> list[Entry]:
    """Series styling for a vehicle's plots (static)."""
    p = EntityPaths(vehicle)
    out: list[Entry] = [
        (p.attitude, rr.SeriesLines(names=list(ATTITUDE_SERIES))),
        (p.score, rr.SeriesLines(names=["score"], colors=[TOUCHDOWN_RGB])),
    ]
    for stage in stages:
        out += stage_static_entries(vehicle, stage)
    return out


def stage_static_entries(vehicle: str, stage: str) -> list[Entry]:
    p = EntityPaths(vehicle)
    return [
        (p.stage_latency(stage), rr.SeriesLines(names=[f"{stage} {s}" for s in LATENCY_SERIES])),
        (p.stage_counts(stage), rr.SeriesLines(names=[f"{stage} {s}" for s in COUNT_SERIES])),
    ]


def region_static_entries(vehicle: str, region_id: int) -> list[Entry]:
    names = [f"{region_label(region_id)} {s}" for s in VERDICT_SERIES]
    return [(EntityPaths(vehicle).verdict(region_id), rr.SeriesLines(names=names, colors=[HAZARD_RGB, SAFE_RGB]))]


# -- one function per message ---------------------------------------------------------------------


def _since_capture_ms(msg: Message) -> float | None:
    if msg.stamp_ns <= 0 or msg.produced_ns <= 0:
        return None
    return (msg.produced_ns - msg.stamp_ns) / 1e6


def _latency_entries(msg: Message, stage: str, compute_ms: float | None) -> list[Entry]:
    p = EntityPaths(msg.vehicle)
    out: list[Entry] = []
    since = _since_capture_ms(msg)
    if since is not None:
        out.append((p.since_capture(stage), rr.Scalars(since)))
    if compute_ms is not None and compute_ms > 0:
        out.append((p.compute(stage), rr.Scalars(compute_ms)))
    return out


def camera_frame(msg: CameraFrame, cfg: TranslateConfig = TranslateConfig()) -> list[Entry]:
    """The RGB frame (H, W, 3) uint8 at `{v}/camera/image`, JPEG-compressed when configured."""
    p = EntityPaths(msg.vehicle)
    image = rr.Image(msg.image)
    archetype: rr.AsComponents = image.compress(jpeg_quality=cfg.jpeg_quality) if cfg.jpeg_quality else image
    return [(p.image, archetype), *_latency_entries(msg, "camera", None)]


def segmenter_labels(msg: SegmenterLabels, cfg: TranslateConfig = TranslateConfig()) -> list[Entry]:
    """The (H, W) uint8 class map as a segmentation image; colours come from the annotation context."""
    p = EntityPaths(msg.vehicle)
    return [(p.segmentation, rr.SegmentationImage(msg.labels)), *_latency_entries(msg, "segmenter", msg.inference_ms)]


def verdict_color(v: RegionVerdict) -> tuple[int, int, int]:
    """Red when P(hazard) >= 0.5, green when P(safe) >= 0.5, amber when the reasoner is unsure."""
    if v.hazard >= 0.5:
        return HAZARD_RGB
    if v.safe >= 0.5:
        return SAFE_RGB
    return UNSURE_RGB


def pssg_graph(msg: PssgGraph, cfg: TranslateConfig = TranslateConfig(), *,
               verdicts: Sequence[RegionVerdict] | None = None, chosen: int | None = None,
               vehicle: str | None = None) -> list[Entry]:
    """The PSSG as a graph at `{v}/pssg/graph`, plus the regions' boxes on the camera image.

    Nodes are regions (id `r{id}`, label `r{id} {class}`) placed at their image centroid, scaled
    so the image is `cfg.graph_width` wide (labels have a fixed size), coloured by class, or by verdict when `verdicts` are given; the `chosen` region is drawn
    larger. Edges are the relations in `cfg.graph_relations` with p >= `cfg.relation_floor`,
    one undirected edge per region pair.
    """
    p = EntityPaths(vehicle or msg.vehicle)
    by_id = {v.id: v for v in verdicts or ()}
    ids = [region_label(r.id) for r in msg.regions]
    known = {r.id for r in msg.regions}
    colors = []
    for r in msg.regions:
        v = by_id.get(r.id)
        colors.append(verdict_color(v) if v is not None else tuple(int(c) for c in PALETTE[r.cls % len(PALETTE)]))
    radii = [cfg.chosen_node_radius if r.id == chosen else cfg.node_radius for r in msg.regions]
    scale = cfg.graph_width / max(1, msg.intrinsics.width)
    nodes = rr.GraphNodes(
        ids,
        labels=[f"{region_label(r.id)} {class_name(r.cls)}" for r in msg.regions],
        positions=[(float(r.centroid_px[0]) * scale, float(r.centroid_px[1]) * scale) for r in msg.regions],
        colors=colors,
        radii=radii,
        show_labels=True,
    )
    pairs: dict[tuple[int, int], float] = {}
    for rel in msg.relations:
        if rel.name not in cfg.graph_relations or rel.p < cfg.relation_floor or rel.a == rel.b:
            continue
        if rel.a not in known or rel.b not in known:
            continue
        key = (min(rel.a, rel.b), max(rel.a, rel.b))
        pairs[key] = max(pairs.get(key, 0.0), rel.p)
    edges = rr.GraphEdges([(region_label(a), region_label(b)) for a, b in sorted(pairs)], graph_type="undirected")
    out: list[Entry] = [(p.graph, nodes), (p.graph, edges)]
    if verdicts is None:  # the boxes are drawn once per graph, not again per verdict
        boxes = np.array([r.bbox_px for r in msg.regions], dtype=np.float32).reshape(-1, 4)
        # White outlines: in the class colour they would vanish into their own segment.
        out.append((p.regions, rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYXY,
                                          class_ids=[r.cls for r in msg.regions], colors=[(255, 255, 255)],
                                          labels=[f"{region_label(r.id)} {class_name(r.cls)}" for r in msg.regions],
                                          show_labels=True)))
        out += _latency_entries(msg, "pssg", msg.build_ms)
    return out


def _verdict_table(msg: Assessment) -> str:
    classes = {r.id: r.cls for r in msg.graph.regions}
    rows = sorted(msg.verdicts, key=lambda v: (-v.hazard, v.id))
    lines = [f"**frame {msg.frame_id}**, {len(rows)} regions, provenance `{msg.provenance}` k={msg.k}"
             + (f", rules `{msg.rules}`" if msg.rules else ""), "",
             "| region | class | P(hazard) | P(safe) | P(landable) |", "|---|---|---|---|---|"]
    for v in rows:
        cls = class_name(classes[v.id]) if v.id in classes else "?"
        lines.append(f"| {region_label(v.id)} | {cls} | {v.hazard:.2f} | {v.safe:.2f} | {v.landable:.2f} |")
    return "\n".join(lines)


def assessment(msg: Assessment, cfg: TranslateConfig = TranslateConfig(), *, chosen: int | None = None) -> list[Entry]:
    """Per-region hazard / safe probabilities (one two-series plot per region), a table of all
    verdicts, and the graph re-coloured by verdict."""
    p = EntityPaths(msg.vehicle)
    out: list[Entry] = [(p.verdict(v.id), rr.Scalars([v.hazard, v.safe])) for v in msg.verdicts]
    out.append((p.verdict_table, rr.TextDocument(_verdict_table(msg), media_type=rr.MediaType.MARKDOWN)))
    out += pssg_graph(msg.graph, cfg, verdicts=msg.verdicts, chosen=chosen, vehicle=msg.vehicle)
    out += _latency_entries(msg, "reasoner", msg.reason_ms)
    return out


def _circle(center: tuple[float, float], radius: float, n: int = 48) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * math.pi, n + 1)
    return np.stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)], axis=1).astype(np.float32)


def proposal(msg: Proposal, cfg: TranslateConfig = TranslateConfig(), *, source: Assessment | None = None) -> list[Entry]:
    """The touchdown point, clearance circle and chosen region's box on the camera image, the
    proposal's reasons and the proofs behind it as text logs, and its score.

    `source` is the assessment of the same frame; without it the proofs, the chosen box and the
    clearance circle (which needs the graph's ground sample distance) are left out.
    """
    p = EntityPaths(msg.vehicle)
    out: list[Entry] = []
    region = None
    if source is not None and msg.region_id is not None:
        region = next((r for r in source.graph.regions if r.id == msg.region_id), None)
    if msg.status == "ok" and msg.touchdown_px is not None:
        x, y = float(msg.touchdown_px[0]), float(msg.touchdown_px[1])
        label = f"touchdown {region_label(msg.region_id)} score {msg.score:.2f}" if msg.region_id is not None else "touchdown"
        out.append((p.touchdown, rr.Points2D([(x, y)], radii=rr.Radius.ui_points(7.0), colors=[TOUCHDOWN_RGB], labels=[label], show_labels=True)))
        if msg.clearance_m is not None and source is not None and msg.clearance_m > 0:
            r_px = msg.clearance_m / source.graph.gsd_m
            out.append((p.clearance, rr.LineStrips2D([_circle((x, y), r_px)], colors=[TOUCHDOWN_RGB], radii=rr.Radius.ui_points(1.5))))
        else:
            out.append((p.clearance, rr.Clear(recursive=False)))
        if region is not None:
            x0, y0, x1, y1 = region.bbox_px
            out.append((p.chosen, rr.Boxes2D(array=[[x0, y0, x1, y1]], array_format=rr.Box2DFormat.XYXY,
                                             colors=[TOUCHDOWN_RGB], labels=[f"{region_label(region.id)} {class_name(region.cls)}"])))
        else:
            out.append((p.chosen, rr.Clear(recursive=False)))
        out.append((p.score, rr.Scalars(msg.score)))
        where = f"region {region_label(msg.region_id)}" + (f" ({class_name(region.cls)})" if region is not None else "")
        summary = f"frame {msg.frame_id} [{msg.mission}]: land on {where} at ({x:.0f}, {y:.0f}) px, score {msg.score:.2f}"
        if msg.clearance_m is not None:
            summary += f", clearance {msg.clearance_m:.1f} m"
        level = rr.TextLogLevel.INFO
    else:
        out += [(p.touchdown, rr.Clear(recursive=False)), (p.clearance, rr.Clear(recursive=False)),
                (p.chosen, rr.Clear(recursive=False))]
        summary = f"frame {msg.frame_id} [{msg.mission}]: no safe site"
        level = rr.TextLogLevel.WARN
    out.append((p.reasons, rr.TextLog(summary, level=level)))
    out += [(p.reasons, rr.TextLog(r, level=level)) for r in msg.reasons]
    for line in chosen_site_proofs(msg, source, k=cfg.proofs_per_verdict):
        proof_level = rr.TextLogLevel.INFO if line.kind == "safe" else rr.TextLogLevel.WARN
        out.append((p.proofs, rr.TextLog(line.text, level=proof_level)))
    out += _latency_entries(msg, "ranker", None)
    return out


def gateway_status(msg: GatewayStatus, previous: GatewayStatus | None = None) -> list[Entry]:
    """A text log line when the gateway's state or reason changes; `targets_sent` as a series."""
    p = EntityPaths(msg.vehicle)
    out: list[Entry] = [(p.targets_sent, rr.Scalars(float(msg.targets_sent)))]
    changed = previous is None or (previous.state, previous.reason, previous.forwarding) != (msg.state, msg.reason, msg.forwarding)
    if changed:
        text = f"{msg.state} ({'forwarding' if msg.forwarding else 'not forwarding'}) to {msg.autopilot}: {msg.reason}"
        if msg.link:
            text += f" [{msg.link}]"
        out.append((p.gateway_status, rr.TextLog(text, level=rr.TextLogLevel.INFO if msg.forwarding else rr.TextLogLevel.WARN)))
    return out


def vehicle_telemetry(msg: VehicleTelemetry) -> list[Entry]:
    """Altitude (m), attitude (deg) and, when known, the position on a map."""
    p = EntityPaths(msg.vehicle)
    out: list[Entry] = []
    if msg.altitude_m is not None:
        out.append((p.altitude, rr.Scalars(float(msg.altitude_m))))
    if msg.attitude is not None:
        a = msg.attitude
        out.append((p.attitude, rr.Scalars([math.degrees(a.roll), math.degrees(a.pitch), math.degrees(a.yaw)])))
    if msg.lat_deg is not None and msg.lon_deg is not None:
        out.append((p.position, rr.GeoPoints(lat_lon=[(msg.lat_deg, msg.lon_deg)], radii=rr.Radius.ui_points(6.0))))
    return out


def health(msg: Health, previous: Health | None = None) -> list[Entry]:
    """A stage's latency percentiles (ms) and drop / error counts as series; a warning line when
    its error count grew."""
    p = EntityPaths(msg.vehicle)
    out: list[Entry] = []
    if msg.latency_ms_p50 is not None and msg.latency_ms_p95 is not None:
        out.append((p.stage_latency(msg.stage), rr.Scalars([msg.latency_ms_p50, msg.latency_ms_p95])))
    out.append((p.stage_counts(msg.stage), rr.Scalars([float(msg.dropped), float(msg.errors)])))
    if msg.errors > (previous.errors if previous is not None else 0):
        grew = msg.errors - (previous.errors if previous is not None else 0)
        text = f"{msg.stage}: {grew} new error(s), {msg.errors} in all" + (f"; last: {msg.last_error}" if msg.last_error else "")
        out.append((p.health_log, rr.TextLog(text, level=rr.TextLogLevel.WARN)))
    return out


def mission(msg: Mission) -> list[Entry]:
    p = EntityPaths(msg.vehicle)
    text = f"mission {msg.mode}"
    if msg.target_px is not None:
        text += f", target ({msg.target_px[0]:.0f}, {msg.target_px[1]:.0f}) px"
    if msg.weights:
        text += ", weights " + ", ".join(f"{k}={v:g}" for k, v in sorted(msg.weights.items()))
    return [(p.mission, rr.TextLog(text, level=rr.TextLogLevel.INFO))]


def liveliness(vehicle: str, stage: str, alive: bool) -> list[Entry]:
    """A line in the vehicle's health log when a stage's liveliness token appears or goes away."""
    text = f"{stage} is alive" if alive else f"{stage} went away (liveliness token dropped)"
    return [(EntityPaths(vehicle).health_log, rr.TextLog(text, level=rr.TextLogLevel.INFO if alive else rr.TextLogLevel.WARN))]


def warning(vehicle: str | None, text: str) -> list[Entry]:
    """A ground-station warning (malformed input, ...) under the vehicle, or at the root when unknown."""
    path = EntityPaths(vehicle).warnings if vehicle else "groundstation/warnings"
    return [(path, rr.TextLog(text, level=rr.TextLogLevel.WARN))]


# -- cross-message state --------------------------------------------------------------------------


@dataclass
class _VehicleState:
    last_frame: int | None = None
    assessments: collections.OrderedDict[int, Assessment] = field(default_factory=collections.OrderedDict)
    gateway: GatewayStatus | None = None
    health: dict[str, Health] = field(default_factory=dict)
    # Region ids are tracking ids and only grow: remember the newest styled ones, restyle an old one.
    styled_regions: DistinctRecent = field(default_factory=DistinctRecent)


class Translator:
    """Stateful front of the translation functions: one `translate(msg)` for every message type.

    Keeps, per vehicle, the last `cfg.assessments_kept` assessments (so a proposal finds the proofs
    and graph of its frame), the last gateway status and health per stage (to log only changes),
    and which series were styled. Returns `Logged` with the static entries to log first.
    """

    def __init__(self, cfg: TranslateConfig = TranslateConfig()) -> None:
        self.cfg = cfg
        self._vehicles: dict[str, _VehicleState] = {}
        self._static_sent = False

    @property
    def vehicles(self) -> list[str]:
        return list(self._vehicles)

    def assessment_for(self, vehicle: str, frame_id: int) -> Assessment | None:
        st = self._vehicles.get(vehicle)
        return None if st is None else st.assessments.get(frame_id)

    def _state(self, vehicle: str, static: list[Entry]) -> _VehicleState:
        if not self._static_sent:
            static += static_entries()
            self._static_sent = True
        st = self._vehicles.get(vehicle)
        if st is None:
            st = self._vehicles[vehicle] = _VehicleState()
            static += vehicle_static_entries(vehicle)
        return st

    def event(self, vehicle: str | None, entries: list[Entry], stamp_ns: int) -> Logged:
        """Entries that are about no message (liveliness, warnings), at the vehicle's newest frame."""
        static: list[Entry] = []
        frame = self._state(vehicle, static).last_frame if vehicle else None
        if vehicle is None and not self._static_sent:
            static += static_entries()
            self._static_sent = True
        return Logged(frame_id=frame, stamp_ns=stamp_ns, entries=entries, static=static)

    def translate(self, msg: Message) -> Logged:
        """Raises TypeError for a message type the ground station does not show."""
        static: list[Entry] = []
        st = self._state(msg.vehicle, static)
        if type(msg) in FRAME_STAGES:
            frame: int | None = msg.frame_id
            st.last_frame = msg.frame_id if st.last_frame is None else max(st.last_frame, msg.frame_id)
            stamp = msg.stamp_ns or msg.produced_ns
        else:
            frame = st.last_frame
            stamp = msg.stamp_ns or msg.produced_ns
        cfg = self.cfg
        if isinstance(msg, CameraFrame):
            entries = camera_frame(msg, cfg)
        elif isinstance(msg, SegmenterLabels):
            entries = segmenter_labels(msg, cfg)
        elif isinstance(msg, PssgGraph):
            entries = pssg_graph(msg, cfg)
        elif isinstance(msg, Assessment):
            st.assessments[msg.frame_id] = msg
            while len(st.assessments) > cfg.assessments_kept:
                st.assessments.popitem(last=False)
            for v in msg.verdicts:
                if v.id not in st.styled_regions:
                    st.styled_regions.add(v.id)
                    static += region_static_entries(msg.vehicle, v.id)
            entries = assessment(msg, cfg)
        elif isinstance(msg, Proposal):
            source = st.assessments.get(msg.frame_id)
            entries = proposal(msg, cfg, source=source)
            if source is not None and msg.status == "ok":  # highlight the chosen node
                entries += pssg_graph(source.graph, cfg, verdicts=source.verdicts, chosen=msg.region_id, vehicle=msg.vehicle)
        elif isinstance(msg, GatewayStatus):
            entries = gateway_status(msg, st.gateway)
            st.gateway = msg
        elif isinstance(msg, VehicleTelemetry):
            entries = vehicle_telemetry(msg)
        elif isinstance(msg, Health):
            if msg.stage not in st.health:
                static += stage_static_entries(msg.vehicle, msg.stage)
            entries = health(msg, st.health.get(msg.stage))
            st.health[msg.stage] = msg
        elif isinstance(msg, Mission):
            entries = mission(msg)
        else:
            raise TypeError(f"the ground station does not show {type(msg).__name__} ({msg.SCHEMA})")
        return Logged(frame_id=frame, stamp_ns=stamp, entries=entries, static=static)
