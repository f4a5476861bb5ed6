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
import dataclasses
import importlib.util
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Final

import numpy as np
import rerun as rr
from nsl_schemas.messages import (
    Assessment,
    CameraFrame,
    FrameThumbnail,
    GatewayStatus,
    Health,
    Message,
    Mission,
    Proposal,
    PssgGraph,
    RegionVerdict,
    SegmenterLabels,
    VehicleTelemetry,
    WhyAnswer,
)
from nsl_schemas.taxonomy import CLASSES, PALETTE

from .bounds import DistinctRecent
from .explain import (
    Focus,
    chosen_site_proofs,
    class_name,
    focus_of,
    format_proof,
    md_escape,
    region_label,
    why_markdown,
)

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
    "frame_thumbnail",
    "segmenter_labels",
    "region_segmentation",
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
    "role_color",
    "LEGEND",
    "legend",
    "why_document",
    "Translator",
]

Entry = tuple[str, rr.AsComponents]

# Relations drawn as graph edges by default. The spatial orderings (above/below/left/right) and
# far_from hold between almost every pair of regions and would hide the ones the rules use.
DEFAULT_GRAPH_RELATIONS: Final[frozenset[str]] = frozenset({"adjacent_to", "near_to", "contain", "on", "surrounded_by"})

# Verdict colours (the graph's nodes and the camera's region boxes): the ranker's roles first, then
# the reasoner's verdict. Unsure is a quiet grey so the few regions that matter stand out.
HAZARD_RGB: Final[tuple[int, int, int]] = (230, 30, 30)
SAFE_RGB: Final[tuple[int, int, int]] = (30, 150, 60)
UNSURE_RGB: Final[tuple[int, int, int]] = (128, 128, 128)
TOUCHDOWN_RGB: Final[tuple[int, int, int]] = (0, 255, 120)
CHOSEN_RGB: Final[tuple[int, int, int]] = TOUCHDOWN_RGB
RUNNER_UP_RGB: Final[tuple[int, int, int]] = (40, 140, 255)
REJECTED_RGB: Final[tuple[int, int, int]] = (255, 150, 0)
TARGET_RGB: Final[tuple[int, int, int]] = (255, 0, 255)
LEGEND: Final[tuple[tuple[str, tuple[int, int, int]], ...]] = (
    ("chosen site", CHOSEN_RGB),
    ("runner-up (passed the gate)", RUNNER_UP_RGB),
    ("rejected candidate", REJECTED_RGB),
    ("hazard: P(hazard) >= 0.5", HAZARD_RGB),
    ("safe: P(safe) >= 0.5", SAFE_RGB),
    ("unsure", UNSURE_RGB),
)
LATENCY_SERIES: Final[tuple[str, str]] = ("p50", "p95")
COUNT_SERIES: Final[tuple[str, str]] = ("dropped", "errors")
VERDICT_SERIES: Final[tuple[str, str]] = ("hazard", "safe")
ATTITUDE_SERIES: Final[tuple[str, str, str]] = ("roll", "pitch", "yaw")
FRAME_STAGES: Final[dict[type[Message], str]] = {
    CameraFrame: "camera", FrameThumbnail: "camera", SegmenterLabels: "segmenter", PssgGraph: "pssg", Assessment: "reasoner", Proposal: "ranker",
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
        self.focus = f"{v}/camera/focus"  # labelled boxes: candidates and the hazards near them
        self.target = f"{v}/camera/target"  # the mission's target (emergency centre, rescue point)
        self.graph = f"{v}/pssg/graph"
        self.graph_focus = f"{v}/pssg/focus"  # the labelled nodes, drawn over the graph's
        self.legend = f"{v}/legend"
        self.verdicts = f"{v}/verdicts"
        self.verdict_table = f"{v}/verdicts/table"
        self.proposal = f"{v}/proposal"
        # "decision" sorts before "proofs": the viewer lists same-time rows by entity path.
        self.reasons = f"{v}/proposal/decision"
        self.proofs = f"{v}/proposal/proofs"
        self.why = f"{v}/proposal/why"  # markdown: mission, rules, why here and why not the runners-up
        self.score = f"{v}/proposal/score"
        self.events = f"{v}/events"  # mission and rule-set changes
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
    # Thumbnail mode (live viewing): images and segmentation at most this wide (px), strided down
    # (the overlays follow), images JPEG-compressed when Pillow is there; None: full resolution.
    thumbnail_width: int | None = None
    # Draw the segmentation from the assessment's region map (the light downlink has no labels).
    region_segmentation: bool = False
    runners_up: int = 2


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


# Rerun's Image.compress needs Pillow (the `jpeg` extra); without it thumbnails stay raw.
_HAVE_PIL: Final[bool] = importlib.util.find_spec("PIL") is not None
THUMBNAIL_JPEG_QUALITY: Final[int] = 75


def _stride(width: int, cfg: TranslateConfig) -> int:
    """The integer step that brings `width` px down to at most `cfg.thumbnail_width` (1: full size)."""
    if cfg.thumbnail_width is None or width <= cfg.thumbnail_width:
        return 1
    return math.ceil(width / cfg.thumbnail_width)


def display_scale(frame_width: int, cfg: TranslateConfig) -> float:
    """Shown px per frame px: 1 at full size, 1 / stride in thumbnail mode. Overlays (boxes,
    touchdown, circles, targets: frame px in the messages) are drawn multiplied by it."""
    return 1.0 / _stride(frame_width, cfg)


def camera_frame(msg: CameraFrame, cfg: TranslateConfig = TranslateConfig()) -> list[Entry]:
    """The RGB frame (H, W, 3) uint8 at `{v}/camera/image` (strided to a thumbnail in thumbnail
    mode, JPEG-compressed when configured), with the transform that draws it at frame px."""
    p = EntityPaths(msg.vehicle)
    k = _stride(msg.image.shape[1], cfg)
    image = rr.Image(msg.image[::k, ::k] if k > 1 else msg.image)
    quality = cfg.jpeg_quality
    if quality is None and cfg.thumbnail_width is not None and _HAVE_PIL:
        quality = THUMBNAIL_JPEG_QUALITY  # a 320 px thumbnail: ~15 kB as JPEG, 230 kB raw
    archetype: rr.AsComponents = image.compress(jpeg_quality=quality) if quality else image
    return [(p.image, archetype), *_latency_entries(msg, "camera", None)]


def frame_thumbnail(msg: FrameThumbnail) -> list[Entry]:
    """The downlink's JPEG thumbnail at `{v}/camera/image` (overlays follow at `width / frame_width`)."""
    p = EntityPaths(msg.vehicle)
    return [(p.image, rr.EncodedImage(contents=msg.jpeg, media_type="image/jpeg")),
            *_latency_entries(msg, "camera", None)]


def segmenter_labels(msg: SegmenterLabels, cfg: TranslateConfig = TranslateConfig()) -> list[Entry]:
    """The (H, W) uint8 class map as a segmentation image; colours come from the annotation context."""
    p = EntityPaths(msg.vehicle)
    k = _stride(msg.labels.shape[1], cfg)
    labels = msg.labels[::k, ::k] if k > 1 else msg.labels
    return [(p.segmentation, rr.SegmentationImage(labels)),
            *_latency_entries(msg, "segmenter", msg.inference_ms)]


def region_segmentation(graph: PssgGraph, vehicle: str | None = None, scale: float = 1.0) -> list[Entry]:
    """The class map rebuilt from the graph's region map (h, w) uint16 on the PSSG's work grid
    (0: no region, i + 1: region i), resampled to the shown image (frame px * `scale`): the light
    downlink carries no labels."""
    p = EntityPaths(vehicle or graph.vehicle)
    rmap = np.asarray(graph.region_map)
    if rmap.ndim != 2 or rmap.size == 0:
        return []
    lut = np.zeros(len(graph.regions) + 1, np.uint8)
    lut[1:] = [r.cls for r in graph.regions]
    h = max(1, round(graph.intrinsics.height * scale))
    w = max(1, round(graph.intrinsics.width * scale))
    ys = np.minimum(np.arange(h) * rmap.shape[0] // h, rmap.shape[0] - 1)
    xs = np.minimum(np.arange(w) * rmap.shape[1] // w, rmap.shape[1] - 1)
    labels = lut[np.minimum(rmap[ys[:, None], xs[None, :]], len(graph.regions))]
    return [(p.segmentation, rr.SegmentationImage(labels))]


def verdict_color(v: RegionVerdict) -> tuple[int, int, int]:
    """Red when P(hazard) >= 0.5, green when P(safe) >= 0.5, grey when the reasoner is unsure."""
    if v.hazard >= 0.5:
        return HAZARD_RGB
    if v.safe >= 0.5:
        return SAFE_RGB
    return UNSURE_RGB


def role_color(region_id: int, focus: Focus, v: RegionVerdict | None) -> tuple[int, int, int]:
    """The legend's colour of a region: chosen, runner-up, rejected candidate, else its verdict."""
    if region_id == focus.chosen:
        return CHOSEN_RGB
    if region_id in focus.runners_up:
        return RUNNER_UP_RGB
    if region_id in focus.rejected:
        return REJECTED_RGB
    return verdict_color(v) if v is not None else UNSURE_RGB


LEGEND_COLUMNS: Final[int] = 3


def legend_position(i: int) -> tuple[float, float]:
    """Where legend entry `i` sits in the legend view (3 columns; 300 x 40 units per entry)."""
    return (300.0 * (i % LEGEND_COLUMNS), 40.0 * (i // LEGEND_COLUMNS))


def legend(vehicle: str) -> list[Entry]:
    """The colour legend (static): one labelled dot per `LEGEND` entry, in its own small 2D view."""
    p = EntityPaths(vehicle)
    return [(p.legend, rr.Points2D([legend_position(i) for i in range(len(LEGEND))], colors=[c for _, c in LEGEND],
                                   labels=[name for name, _ in LEGEND], radii=rr.Radius.ui_points(7.0),
                                   show_labels=True))]


def _focus_label(region_id: int, cls: int, focus: Focus) -> str:
    role = ("chosen" if region_id == focus.chosen else "runner-up" if region_id in focus.runners_up
            else "rejected" if region_id in focus.rejected else "hazard")
    return f"{region_label(region_id)} {class_name(cls)} ({role})"


def pssg_graph(msg: PssgGraph, cfg: TranslateConfig = TranslateConfig(), *,
               verdicts: Sequence[RegionVerdict] | None = None, chosen: int | None = None,
               vehicle: str | None = None, focus: Focus | None = None, scale: float = 1.0) -> list[Entry]:
    """The PSSG as a graph at `{v}/pssg/graph`, plus the regions' boxes on the camera image
    (frame px * `scale`, the shown image's px).

    Nodes are regions (id `r{id}`) placed at their image centroid, scaled so the image is
    `cfg.graph_width` wide, drawn as unlabelled dots: coloured by class, by verdict when `verdicts`
    are given, and by role (`role_color`, the `LEGEND`) when a `focus` is given too. Only the
    focus regions get a label, on `{v}/pssg/focus` (a second node set drawn over the first), and
    a labelled box on the camera (`{v}/camera/focus`); the `chosen` region is drawn larger. Edges
    are the relations in `cfg.graph_relations` with p >= `cfg.relation_floor`, one undirected edge
    per region pair.
    """
    p = EntityPaths(vehicle or msg.vehicle)
    focus = focus or Focus(chosen=chosen)
    by_id = {v.id: v for v in verdicts or ()}
    ids = [region_label(r.id) for r in msg.regions]
    known = {r.id for r in msg.regions}
    colors = []
    for r in msg.regions:
        if verdicts is None:
            colors.append(tuple(int(c) for c in PALETTE[r.cls % len(PALETTE)]))
        else:
            colors.append(role_color(r.id, focus, by_id.get(r.id)))
    radii = [cfg.chosen_node_radius if r.id == focus.chosen else cfg.node_radius for r in msg.regions]
    to_graph = cfg.graph_width / max(1, msg.intrinsics.width)
    positions = [(float(r.centroid_px[0]) * to_graph, float(r.centroid_px[1]) * to_graph) for r in msg.regions]
    nodes = rr.GraphNodes(ids, positions=positions, colors=colors, radii=radii, show_labels=False)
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
    shown = [(i, r) for i, r in enumerate(msg.regions) if r.id in focus.ids]
    if verdicts is not None:
        if shown:
            out.append((p.graph_focus, rr.GraphNodes(
                [f"{region_label(r.id)} label" for _, r in shown], positions=[positions[i] for i, _ in shown],
                colors=[colors[i] for i, _ in shown], labels=[_focus_label(r.id, r.cls, focus) for _, r in shown],
                show_labels=True)))
        else:
            out.append((p.graph_focus, rr.Clear(recursive=False)))
    boxes = np.array([r.bbox_px for r in msg.regions], dtype=np.float32).reshape(-1, 4) * np.float32(scale)
    # Every region as a thin unlabelled outline (white before the verdicts, then its colour).
    out.append((p.regions, rr.Boxes2D(array=boxes, array_format=rr.Box2DFormat.XYXY,
                                      colors=[(255, 255, 255)] if verdicts is None else colors,
                                      radii=rr.Radius.ui_points(0.75))))
    if shown:
        out.append((p.focus, rr.Boxes2D(array=boxes[[i for i, _ in shown]], array_format=rr.Box2DFormat.XYXY,
                                        colors=[colors[i] for i, _ in shown], radii=rr.Radius.ui_points(2.0),
                                        labels=[_focus_label(r.id, r.cls, focus) for _, r in shown], show_labels=True)))
    elif verdicts is not None:
        out.append((p.focus, rr.Clear(recursive=False)))
    if verdicts is None:
        out += _latency_entries(msg, "pssg", msg.build_ms)
    return out


def _verdict_table(msg: Assessment, focus: Focus | None = None) -> str:
    classes = {r.id: r.cls for r in msg.graph.regions}
    focus = focus or Focus()
    rows = sorted(msg.verdicts, key=lambda v: (v.id not in focus.ids, -v.hazard, v.id))
    lines = [f"**frame {msg.frame_id}**, {len(rows)} regions, provenance `{msg.provenance}` k={msg.k}"
             + (f", rules `{msg.rules}`" if msg.rules else ""), "",
             "| region | class | role | P(hazard) | P(safe) | P(landable) |", "|---|---|---|---|---|---|"]
    for v in rows:
        cls = class_name(classes[v.id]) if v.id in classes else "?"
        role = _focus_label(v.id, classes.get(v.id, -1), focus).rsplit("(", 1)[1].rstrip(")") if v.id in focus.ids else ""
        lines.append(f"| {region_label(v.id)} | {cls} | {role} | {v.hazard:.2f} | {v.safe:.2f} | {v.landable:.2f} |")
    return "\n".join(lines)


def assessment(msg: Assessment, cfg: TranslateConfig = TranslateConfig(), *, chosen: int | None = None,
               focus: Focus | None = None, latency: bool = True, scale: float | None = None) -> list[Entry]:
    """A table of all verdicts (focus regions first) and the graph coloured by verdict (by role
    once the proposal's `focus` is known); the segmentation from the region map when configured;
    the reasoner's latency unless `latency` is False (a redraw). `scale`: shown px per frame px
    (default: `display_scale` of the config)."""
    p = EntityPaths(msg.vehicle)
    scale = display_scale(msg.graph.intrinsics.width, cfg) if scale is None else scale
    out: list[Entry] = [(p.verdict_table, rr.TextDocument(_verdict_table(msg, focus), media_type=rr.MediaType.MARKDOWN))]
    out += pssg_graph(msg.graph, cfg, verdicts=msg.verdicts, chosen=chosen, vehicle=msg.vehicle, focus=focus, scale=scale)
    if cfg.region_segmentation:
        out += region_segmentation(msg.graph, msg.vehicle, scale)
    if latency:
        out += _latency_entries(msg, "reasoner", msg.reason_ms)
    return out


def _circle(center: tuple[float, float], radius: float, n: int = 48) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * math.pi, n + 1)
    return np.stack([center[0] + radius * np.cos(t), center[1] + radius * np.sin(t)], axis=1).astype(np.float32)


def _mission_text(msg: Proposal) -> str:
    seq = f" #{msg.mission_seq}" if msg.mission_seq else ""
    return f"mission **{msg.mission}**{seq}"


def why_document(msg: Proposal, source: Assessment | None, focus: Focus, answers: dict[int, WhyAnswer],
                 *, rules_changed_at: int | None = None, k: int = 3) -> str:
    """The proposal as one markdown document (wrapped by the viewer, nothing cut): the active
    mission and rule set, the decision, the ranker's reasons, and for the chosen site and each
    runner-up the ranker's why / why-not answer (`answers`, by region id: its proofs, which were
    discharged and the clearance in metres); without an answer, the proofs from `source`."""
    classes = {r.id: r.cls for r in source.graph.regions} if source is not None else {}
    rules = msg.rules or (source.rules if source is not None else "")
    head = f"### frame {msg.frame_id} · {_mission_text(msg)}"
    if msg.target_px is not None:
        head += f" · target ({msg.target_px[0]:.0f}, {msg.target_px[1]:.0f}) px"
    lines = [head, f"rules `{rules or '?'}`" + (f" (**changed** at frame {rules_changed_at})" if rules_changed_at is not None else ""), ""]
    if msg.status == "ok" and msg.region_id is not None:
        where = region_label(msg.region_id) + (f" ({class_name(classes[msg.region_id])})" if msg.region_id in classes else "")
        decision = f"**LAND on {where}**, score {msg.score:.2f}"
        if msg.clearance_m is not None:
            decision += f", clearance {msg.clearance_m:.1f} m"
        lines.append(decision)
    else:
        lines.append("**NO SAFE SITE**")
    lines += ["", "#### the ranker's reasons"] + [f"- {md_escape(r)}" for r in msg.reasons]

    def site(rid: int, title: str, question: str) -> None:
        name = region_label(rid) + (f" ({class_name(classes[rid])})" if rid in classes else "")
        lines.extend(["", f"#### {title}: {name}"])
        a = answers.get(rid)
        if a is not None and a.question in (question, "why_not"):
            if a.frame_id != msg.frame_id:
                lines.append(f"_the ranker's answer for frame {a.frame_id}_")
            lines.extend(why_markdown(a))
            return
        cand = next((c for c in msg.candidates if c.region_id == rid), None)
        if cand is not None:
            lines.extend(f"- {md_escape(r)}" for r in cand.reasons)
        v = next((x for x in source.verdicts if x.id == rid), None) if source is not None else None
        if v is None:
            return
        region_ids = set(classes)
        lines.append(f"- reasoner: P(hazard) {v.hazard:.2f}, P(safe) {v.safe:.2f} (region level; "
                     "no why answer from the ranker yet, so no proof is marked discharged)")
        for pr in v.safe_proofs[:k]:
            lines.append(f"- **SAFE** proof {md_escape(format_proof('safe', rid, pr, region_ids))}")
        for pr in v.hazard_proofs[:k]:
            lines.append(f"- **HAZARD** proof {md_escape(format_proof('hazard', rid, pr, region_ids))}")

    if focus.chosen is not None:
        site(focus.chosen, "why here", "why")
    for rid in focus.runners_up:
        site(rid, "why not", "why_not")
    for rid in focus.rejected:
        site(rid, "rejected", "why_not")
    return "\n".join(lines)


def proposal(msg: Proposal, cfg: TranslateConfig = TranslateConfig(), *, source: Assessment | None = None,
             answers: dict[int, WhyAnswer] | None = None, rules_changed_at: int | None = None,
             logs: bool = True, scale: float = 1.0) -> list[Entry]:
    """The touchdown point, clearance circle and chosen region's box on the camera image, the
    mission's target, the why document, the decision and proofs as text logs, the score, and the
    P(hazard) / P(safe) series of the chosen site and runners-up.

    `source` is the assessment of the same frame; without it the proofs, the chosen box and the
    clearance circle (which needs the graph's ground sample distance) are left out. `logs` False:
    only what is redrawn when the assessment arrives after its proposal (no text logs, score or latency).
    `scale`: shown px per frame px (the overlay follows a thumbnail).
    """
    p = EntityPaths(msg.vehicle)
    out: list[Entry] = []
    region = None
    if source is not None and msg.region_id is not None:
        region = next((r for r in source.graph.regions if r.id == msg.region_id), None)
    focus = focus_of(msg, source, runners_up=cfg.runners_up)
    if msg.target_px is not None:
        tx, ty = msg.target_px
        out.append((p.target, rr.Points2D([(tx * scale, ty * scale)], colors=[TARGET_RGB], radii=rr.Radius.ui_points(9.0),
                                          labels=[f"{msg.mission} target"], show_labels=True)))
    else:
        out.append((p.target, rr.Clear(recursive=False)))
    if msg.status == "ok" and msg.touchdown_px is not None:
        x, y = float(msg.touchdown_px[0]), float(msg.touchdown_px[1])
        sx, sy = x * scale, y * scale
        label = f"touchdown {region_label(msg.region_id)} score {msg.score:.2f}" if msg.region_id is not None else "touchdown"
        out.append((p.touchdown, rr.Points2D([(sx, sy)], radii=rr.Radius.ui_points(7.0), colors=[TOUCHDOWN_RGB], labels=[label], show_labels=True)))
        if msg.clearance_m is not None and source is not None and msg.clearance_m > 0:
            r_px = msg.clearance_m / source.graph.gsd_m * scale
            out.append((p.clearance, rr.LineStrips2D([_circle((sx, sy), r_px)], colors=[TOUCHDOWN_RGB], radii=rr.Radius.ui_points(1.5))))
        else:
            out.append((p.clearance, rr.Clear(recursive=False)))
        if region is not None:
            x0, y0, x1, y1 = region.bbox_px
            out.append((p.chosen, rr.Boxes2D(array=[[x0 * scale, y0 * scale, x1 * scale, y1 * scale]],
                                             array_format=rr.Box2DFormat.XYXY,
                                             colors=[TOUCHDOWN_RGB], radii=rr.Radius.ui_points(2.5))))
        else:
            out.append((p.chosen, rr.Clear(recursive=False)))
        if logs:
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
    answers = answers or {}
    if logs:
        out.append((p.reasons, rr.TextLog(summary, level=level)))
        out += [(p.reasons, rr.TextLog(r, level=level)) for r in msg.reasons]
    chosen_answer = answers.get(msg.region_id) if msg.region_id is not None else None
    if logs and chosen_answer is not None and chosen_answer.found:
        for c in chosen_answer.hazard_proofs:  # the ranker's own account: discharged ones are no warning
            text = f"hazard [{c.status}] {c.text}" + (f" -- {c.how}" if c.how else "")
            out.append((p.proofs, rr.TextLog(text, level=rr.TextLogLevel.WARN if c.status == "kept" else rr.TextLogLevel.INFO)))
    elif logs:
        for line in chosen_site_proofs(msg, source, k=cfg.proofs_per_verdict):
            proof_level = rr.TextLogLevel.INFO if line.kind == "safe" else rr.TextLogLevel.WARN
            out.append((p.proofs, rr.TextLog(line.text, level=proof_level)))
    out.append((p.why, rr.TextDocument(why_document(msg, source, focus, answers, rules_changed_at=rules_changed_at,
                                                    k=cfg.proofs_per_verdict), media_type=rr.MediaType.MARKDOWN)))
    if source is not None:
        verdicts = {v.id: v for v in source.verdicts}
        for rid in ((focus.chosen,) if focus.chosen is not None else ()) + focus.runners_up:
            if rid in verdicts:
                out.append((p.verdict(rid), rr.Scalars([verdicts[rid].hazard, verdicts[rid].safe])))
    if logs:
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
    """A mission command seen on `nsl/{v}/mission` (what the ground asked; the ranker's answer is
    the mission the next proposals carry)."""
    p = EntityPaths(msg.vehicle)
    text = f"mission {msg.mode} asked" + (f" (seq {msg.seq})" if msg.seq else "") + (f", {msg.state}" if msg.state != "active" else "")
    if msg.target_px is not None:
        text += f", target ({msg.target_px[0]:.0f}, {msg.target_px[1]:.0f}) px"
    if msg.target_ground_m is not None:
        text += f", target ({msg.target_ground_m[0]:.1f} N, {msg.target_ground_m[1]:.1f} E) m"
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

WHY_KEPT: Final[int] = 16  # why answers kept per vehicle (the latest per region)
WHY_MAX_AGE_FRAMES: Final[int] = 30  # an older answer is not shown next to a proposal


@dataclass
class _VehicleState:
    last_frame: int | None = None
    assessments: collections.OrderedDict[int, Assessment] = field(default_factory=collections.OrderedDict)
    gateway: GatewayStatus | None = None
    health: dict[str, Health] = field(default_factory=dict)
    # Region ids are tracking ids and only grow: remember the newest styled ones, restyle an old one.
    styled_regions: DistinctRecent = field(default_factory=DistinctRecent)
    why: collections.OrderedDict[int, WhyAnswer] = field(default_factory=collections.OrderedDict)
    last_proposal: Proposal | None = None
    rules: str = ""  # the rule-set identity of the latest assessment / proposal
    rules_changed_at: int | None = None  # frame at which it last changed (None: never, since start)
    mission: tuple[str, int] | None = None  # (mode, seq) of the latest proposal
    thumbnail_scale: float | None = None  # shown px per frame px of the downlink's thumbnails


class Translator:
    """Stateful front of the translation functions: one `translate(msg)` for every message type.

    Keeps, per vehicle, the last `cfg.assessments_kept` assessments (so a proposal finds the proofs
    and graph of its frame), the latest why answer per region, the last gateway status and health
    per stage (to log only changes), the rule set and mission in force (to mark their changes on
    `{v}/events`), and which series were styled. Returns `Logged` with the static entries to log first.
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

    def focus_for(self, vehicle: str) -> Focus:
        """The focus (chosen site, runners-up) of the vehicle's latest proposal: what to ask the ranker about."""
        st = self._vehicles.get(vehicle)
        if st is None or st.last_proposal is None:
            return Focus()
        return focus_of(st.last_proposal, st.assessments.get(st.last_proposal.frame_id), runners_up=self.cfg.runners_up)

    def _state(self, vehicle: str, static: list[Entry]) -> _VehicleState:
        if not self._static_sent:
            static += static_entries()
            self._static_sent = True
        st = self._vehicles.get(vehicle)
        if st is None:
            st = self._vehicles[vehicle] = _VehicleState()
            static += vehicle_static_entries(vehicle) + legend(vehicle)
        return st

    def event(self, vehicle: str | None, entries: list[Entry], stamp_ns: int) -> Logged:
        """Entries that are about no message (liveliness, warnings), at the vehicle's newest frame."""
        static: list[Entry] = []
        frame = self._state(vehicle, static).last_frame if vehicle else None
        if vehicle is None and not self._static_sent:
            static += static_entries()
            self._static_sent = True
        return Logged(frame_id=frame, stamp_ns=stamp_ns, entries=entries, static=static)

    def _rules_seen(self, st: _VehicleState, vehicle: str, rules: str, frame_id: int) -> list[Entry]:
        """A WARN line on `{v}/events` when the rule-set identity changes (not for the first one seen)."""
        if not rules or rules == st.rules:
            return []
        old, st.rules = st.rules, rules
        if not old:
            return [(EntityPaths(vehicle).events, rr.TextLog(f"rule set {rules} (frame {frame_id})", level=rr.TextLogLevel.INFO))]
        st.rules_changed_at = frame_id
        return [(EntityPaths(vehicle).events,
                 rr.TextLog(f"RULE SET CHANGED at frame {frame_id}: {old} -> {rules}", level=rr.TextLogLevel.WARN))]

    def _mission_seen(self, st: _VehicleState, msg: Proposal) -> list[Entry]:
        now = (msg.mission, msg.mission_seq)
        if now == st.mission:
            return []
        old, st.mission = st.mission, now
        text = f"mission {msg.mission} (seq {msg.mission_seq}) in force from frame {msg.frame_id}"
        if old is not None:
            text += f", was {old[0]} (seq {old[1]})"
        return [(EntityPaths(msg.vehicle).events, rr.TextLog(text, level=rr.TextLogLevel.INFO if old is None else rr.TextLogLevel.WARN))]

    def _answers(self, st: _VehicleState, frame_id: int) -> dict[int, WhyAnswer]:
        return {rid: a for rid, a in st.why.items() if frame_id - a.frame_id <= WHY_MAX_AGE_FRAMES}

    def _scale(self, st: _VehicleState, frame_width: int | None) -> float:
        """Shown px per frame px: the thumbnails' own ratio, else the config's (1 at full size)."""
        if st.thumbnail_scale is not None:
            return st.thumbnail_scale
        return display_scale(frame_width, self.cfg) if frame_width else 1.0

    def _proposal(self, st: _VehicleState, msg: Proposal, static: list[Entry], *, logs: bool = True) -> list[Entry]:
        cfg = self.cfg
        source = st.assessments.get(msg.frame_id)
        scale = self._scale(st, source.graph.intrinsics.width if source is not None else None)
        entries = self._rules_seen(st, msg.vehicle, msg.rules, msg.frame_id) + self._mission_seen(st, msg)
        entries += proposal(msg, cfg, source=source, answers=self._answers(st, msg.frame_id),
                            rules_changed_at=st.rules_changed_at, logs=logs, scale=scale)
        focus = focus_of(msg, source, runners_up=cfg.runners_up)
        for rid in ((focus.chosen,) if focus.chosen is not None else ()) + focus.runners_up:
            if rid not in st.styled_regions:
                st.styled_regions.add(rid)
                static += region_static_entries(msg.vehicle, rid)
        if source is not None:  # the graph, boxes and table again, coloured by role, focus labelled
            entries += assessment(source, dataclasses.replace(cfg, region_segmentation=False), focus=focus, latency=False,
                                  scale=scale)
        return entries

    def translate(self, msg: Message) -> Logged:
        """Raises TypeError for a message type the ground station does not show."""
        static: list[Entry] = []
        st = self._state(msg.vehicle, static)
        if type(msg) in FRAME_STAGES:
            frame: int | None = msg.frame_id
            st.last_frame = msg.frame_id if st.last_frame is None else max(st.last_frame, msg.frame_id)
        else:
            frame = st.last_frame
        stamp = msg.stamp_ns or msg.produced_ns
        cfg = self.cfg
        if isinstance(msg, CameraFrame):
            entries = camera_frame(msg, cfg)
        elif isinstance(msg, FrameThumbnail):
            st.thumbnail_scale = msg.width / msg.frame_width
            entries = frame_thumbnail(msg)
        elif isinstance(msg, SegmenterLabels):
            entries = segmenter_labels(msg, cfg)
        elif isinstance(msg, PssgGraph):
            entries = pssg_graph(msg, cfg, scale=self._scale(st, msg.intrinsics.width))
        elif isinstance(msg, Assessment):
            st.assessments[msg.frame_id] = msg
            while len(st.assessments) > cfg.assessments_kept:
                st.assessments.popitem(last=False)
            entries = self._rules_seen(st, msg.vehicle, msg.rules, msg.frame_id)
            entries += assessment(msg, cfg, scale=self._scale(st, msg.graph.intrinsics.width))
            last = st.last_proposal
            if last is not None and last.frame_id == msg.frame_id:
                # The downlink sends the digest after its proposal: redraw the proposal with it.
                entries += self._proposal(st, last, static, logs=False)
        elif isinstance(msg, Proposal):
            entries = self._proposal(st, msg, static)
            st.last_proposal = msg
        elif isinstance(msg, WhyAnswer):
            return self._why(st, msg, static)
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

    def _why(self, st: _VehicleState, msg: WhyAnswer, static: list[Entry]) -> Logged:
        """Keeps the answer and redraws the why document of the latest proposal with it."""
        if msg.found:
            st.why[msg.region_id] = msg
            st.why.move_to_end(msg.region_id)
            while len(st.why) > WHY_KEPT:
                st.why.popitem(last=False)
        last = st.last_proposal
        if last is None:
            return Logged(frame_id=st.last_frame, stamp_ns=msg.produced_ns, static=static)
        source = st.assessments.get(last.frame_id)
        focus = focus_of(last, source, runners_up=self.cfg.runners_up)
        doc = why_document(last, source, focus, self._answers(st, last.frame_id), rules_changed_at=st.rules_changed_at,
                           k=self.cfg.proofs_per_verdict)
        entries: list[Entry] = [(EntityPaths(msg.vehicle).why, rr.TextDocument(doc, media_type=rr.MediaType.MARKDOWN))]
        return Logged(frame_id=last.frame_id, stamp_ns=last.stamp_ns or last.produced_ns, entries=entries, static=static)
