"""The ranker core: gate (Eq. 1), mission ranking (Eq. 2), touchdown point, proposal with reasons.

    ranker = Ranker(RankerConfig.load(path), mission="safe")
    for assessment in assessments:          # one per frame, oldest first
        proposal = ranker.update(assessment)
    ranker.set_mission(Mission(mode="rescue", target_px=(412.0, 230.0)))  # any time

C_m(v) = I_T(v) * sum_k w_mk * b_mk(v), with the weights normalised to sum 1 so scores lie in [0, 1].
Features b_k, each in [0, 1], higher is better:
  area       min(1, A / area_ref_m2)                       A: region area (m2)
  clearance  min(1, r / clearance_ref_m)                   r: clear disk radius at the touchdown point (m)
  safety     mean P(safe) over the window (`localised` hazards: P(landable) * (1 - own hazard))
  centre     exp(-d / distance_ref_m)                      d: touchdown to the mission centre (m)
  rescue     exp(-d / distance_ref_m)                      d: touchdown to the target footprint's edge (m)
  manoeuvre  exp(-d / manoeuvre_ref_m)                     d: touchdown to the current nadir point (m)
A region also needs a clear disk of `min_clearance_m` (the footprint test) to pass.
Pure: no I/O besides reading the config in `RankerConfig.load`.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter
from dataclasses import dataclass, field

import cv2
import numpy as np
from nsl_schemas.messages import Assessment, Candidate, Mission, Proposal, RegionVerdict
from nsl_schemas.taxonomy import CLASS_NAMES, DYNAMIC, LANDABLE

from .config import FEATURES, ConfigError, MissionConfig, RankerConfig
from .explain import format_proof
from .geometry import (
    Clearance,
    bearing,
    cell_bias_px,
    crop_clearance,
    disk_mask,
    ground_offset,
    map_boxes,
    map_frame,
    nadir_px,
    region_clearance,
    relief_mask,
    to_image,
    to_map,
)
from .mission import MissionRejected, check_mission
from .target import GroundTrack
from .validation import KINDS, Failure, GateResult, Window, observe

__all__ = ["Ranker", "RegionEvaluation", "Evaluation", "HOLD_TOLERATES"]

# What a held point's surface may fail and still stand (`Ranker._held_site`): from a descending
# camera the same surface comes back under new region ids, and the image edge cuts it smaller;
# the rescue footprint's standoff is in the hold's own disk test (keep_off) already.
HOLD_TOLERATES = frozenset({"unvalidated", "too_small", "footprint"})

_KIND_TEXT = {
    "no_verdict": "without a verdict",
    "hazardous": "hazardous in a window frame",
    "not_landable": "not a landable surface",
    "not_safe": "not safe enough",
    "unvalidated": "not tracked across the window",
    "jitter": "jittering",
    "too_small": "too small for the touchdown disk",
    "footprint": "too close to the rescue target",
}


@dataclass
class RegionEvaluation:
    """Everything the ranker decided about one region of the newest frame (map px)."""

    region_id: int
    cls: int
    gate: GateResult
    failures: list[Failure] = field(default_factory=list)  # gate failures plus the footprint test
    clearance_m: float | None = None  # at the touchdown point
    max_clearance_m: float | None = None
    touchdown_px: tuple[float, float] | None = None  # region-map px
    features: dict[str, float] = field(default_factory=dict)
    score: float = 0.0
    held: bool = False  # touchdown_px is the committed point carried on the ground (`Ranker._held_site`)

    @property
    def passed(self) -> bool:
        return not self.failures


@dataclass
class Evaluation:
    """The newest frame's decision, for drawing and debugging (region-map px)."""

    frame_id: int
    mission: str
    regions: dict[int, RegionEvaluation]
    chosen: int | None
    window_frames: int
    nadir_px: tuple[float, float]
    target_px: tuple[float, float] | None
    footprint: np.ndarray | None  # (H, W) bool rescue target footprint, region-map resolution
    scale: float  # region-map px per image px
    gsd_m: float  # metres per region-map px
    remembered: np.ndarray | None = None  # (H, W) uint8 class ids of earlier frames' hazards, kept off too
    relief: np.ndarray | None = None  # (H, W) bool cells the relief cue calls not flat, kept off too
    # The proposal steers to the held point out of view (`Ranker._unseen_proposal`): its region id
    # when it last stood, and its image px now (off the image); `chosen` is then None.
    held_unseen: tuple[int, tuple[float, float]] | None = None


def _steering(td_img: tuple[float, float], clearance_m: float, graph) -> tuple:
    """What a proposal tells the autopilot about image point `td_img` (px): its bearing (rad), the
    clear disk's angular size (rad), and the ground offset (m) and slant distance (m) when the
    altitude is known (else None, None)."""
    intr = graph.intrinsics
    r_img_px = clearance_m / graph.gsd_m
    size = (2.0 * math.atan2(r_img_px, intr.fx), 2.0 * math.atan2(r_img_px, intr.fy))
    offset = distance = None
    if graph.altitude_m:
        hit = ground_offset(*td_img, intr, graph.altitude_m, graph.attitude)
        if hit is not None:
            offset, distance = hit
    return bearing(*td_img, intr), size, offset, distance


def _cls_name(cls: int) -> str:
    return CLASS_NAMES[cls] if 0 <= cls < len(CLASS_NAMES) else f"class {cls}"


@dataclass
class _Commit:
    """The committed touchdown point (`Ranker._held_site`) and what was last known of it."""

    epoch: int  # the ground track's epoch it lives in
    ground: tuple[float, float]  # (north, east) m in that track
    frame_id: int  # chosen in
    seen_frame: int  # the last frame it stood in, and that frame's capture stamp (ns)
    seen_ns: int
    region_id: int  # its region, clearance (m) and score then (a proposal out of view repeats them)
    clearance_m: float
    score: float
    stood: tuple[float, float] | None = None  # (north, east) m where it last stood, if it moved there


class Ranker:
    """Keeps the multi-frame window and turns each Assessment into a Proposal."""

    def __init__(self, config: RankerConfig | None = None, mission: Mission | str | None = None) -> None:
        self.config = config if config is not None else RankerConfig.default()
        self.window = Window(self.config.window, self.config.jitter)
        self.last: Evaluation | None = None
        self._previous: int | None = None
        self._previous_ground: tuple[float, float, int] | None = None
        # the committed touchdown point: (track epoch, (north, east) m on the ground, frame chosen in)
        self._commit: _Commit | None = None
        self._unseen: tuple[float, float] | None = None  # this frame's image px of a held point out of view
        self.released: str | None = None  # why this frame gave up the committed point, if it did
        # (track epoch, ground m) of the held point last given up, until the next fresh choice (`_divert`)
        self._given_up: tuple[int, tuple[float, float]] | None = None
        self._memory: dict[int, tuple[np.ndarray, tuple[float, float], float]] = {}
        self._footprint_override: np.ndarray | None = None
        self.track = GroundTrack()  # the ground frame the mission's target is fixed in (target.py)
        self.last_assessment: Assessment | None = None  # the newest frame's input (why / why-not)
        self._mission: Mission | None = None
        self._target_epoch = 0  # the track epoch the mission's target_ground_m belongs to
        self._pending_frame: int | None = None  # target_px waits for this frame (< 0: the next one)
        self._target_lost = False  # the target's track was reset: no target until a new mission
        self.set_mission(mission if mission is not None else self.config.default_mission)

    # -- mission ---------------------------------------------------------------------------------

    @property
    def mission(self) -> Mission:
        return self._mission

    @property
    def mission_config(self) -> MissionConfig:
        return self._mcfg

    def set_mission(self, mission: Mission | str, *, footprint: np.ndarray | None = None) -> None:
        """Switch mission (takes effect at the next `update`; the window is kept).

        mission: a Mission message or a mode name. Its `target_px` is the emergency centre or the
        rescue target in the image of frame `mission.frame_id` (image px): a frame still in the
        ground track, else the latest one ranked when frame_id is older or < 0, else (no frame
        yet, or frame_id is ahead) the next frame with that id or later. It is converted once
        into `target_ground_m` (`target.py`) and re-projected into every later frame; a
        `target_ground_m` given directly is taken as it is. Its `weights` override the config's.
        `seq` must exceed the running mission's (0: the next number); `state` hold ranks but
        proposes no target, aborted proposes nothing.
        footprint: optional (H, W) bool mask of the rescue target's footprint in image px, added
        to the disk of `target_radius_m` around the target.
        Raises ConfigError for an unknown mode or weight, and its MissionRejected for a target,
        weights or sequence number it refuses; the mission in force is then unchanged.
        """
        if isinstance(mission, str):
            if mission not in self.config.missions:
                raise ConfigError(f"unknown mission {mission!r}; known: {', '.join(self.config.missions)}")
            mission = Mission(mode=mission)  # type: ignore[arg-type]
        check_mission(mission, self.config, allow_zero_weights=True)
        running = self._mission.seq if self._mission is not None else 0
        if mission.seq and mission.seq <= running:
            raise MissionRejected("stale", f"mission seq {mission.seq} is not newer than the running seq {running}")
        seq = mission.seq or running + 1
        ground, pending = mission.target_ground_m, None
        if ground is None and mission.target_px is not None:
            view = self.track.view(mission.frame_id) if mission.frame_id >= 0 else None
            latest = self.track.latest
            if view is None and latest is not None and mission.frame_id <= latest.frame_id:
                view = latest
            if view is None:
                pending = mission.frame_id
            else:
                ground = view.ground(*mission.target_px)
                if ground is None:
                    raise MissionRejected("target", f"{mission.mode} target {mission.target_px} px: its ray "
                                                    f"does not reach the ground in frame {view.frame_id}")
        self._mcfg = self.config.mission(mission.mode).with_weights(mission.weights or {})
        self._mission = dataclasses.replace(mission, seq=seq, target_ground_m=ground)
        self._pending_frame = pending
        self._target_epoch = self.track.epoch
        self._target_lost = False
        if footprint is not None and (footprint.ndim != 2):
            raise ValueError(f"footprint must be an (H, W) mask, got shape {footprint.shape}")
        self._footprint_override = None if footprint is None else footprint.astype(bool)
        self._previous = None
        self._previous_ground = None
        self._commit = None
        self._given_up = None

    def reset(self) -> None:
        """Forget the window (e.g. after a large jump in position) and the ground track with it:
        a target fixed in the old track is then lost (the proposals say so) until one is set again."""
        self.window.clear()
        self.track.reset()
        self._memory.clear()
        self._previous = None
        self._previous_ground = None
        self._commit = None
        self._given_up = None
        self.last = None

    # -- per frame -------------------------------------------------------------------------------

    def update(self, assessment: Assessment) -> Proposal:
        """Add one frame's Assessment to the window and propose a touchdown point for it.

        Under a mission on hold the proposal has status `hold` (what would be chosen, no bearing);
        aborted: status `aborted`, nothing chosen. Both carry the mission's seq and target.
        """
        target_img, notes = self._track_target(assessment)
        proposal = self._rank(assessment, target_img, notes)
        proposal.mission_seq, proposal.target_px = self._mission.seq, target_img
        self.last_assessment = assessment
        state = self._mission.state
        if state == "active":
            return proposal
        line = (f"mission {self._mission.mode} (seq {self._mission.seq}) {state} by the operator: "
                + ("ranked, but no target goes to the autopilot" if state == "hold" else "no targets until a new mission is set"))
        if state == "hold":
            return dataclasses.replace(proposal, status="hold", angle_x=None, angle_y=None, offset_m=None, distance_m=None,
                                       size_rad=None, valid_until_ns=0, reasons=[line, *proposal.reasons])
        return dataclasses.replace(proposal, status="aborted", region_id=None, touchdown_px=None, angle_x=None,
                                   angle_y=None, offset_m=None, distance_m=None, size_rad=None, clearance_m=None,
                                   score=0.0, valid_until_ns=0, reasons=[line], candidates=[])

    def target_now(self) -> tuple[float, float] | None:
        """The mission's target in the latest frame ranked (image px), or None (no target, pending, lost)."""
        view = self.track.latest
        g = self._mission.target_ground_m
        if view is None or g is None or self._target_epoch != self.track.epoch:
            return None
        return view.pixel(*g)

    def _track_target(self, assessment: Assessment) -> tuple[tuple[float, float] | None, list[str]]:
        """Moves the ground track on by this frame; the target's image px in it, and notes."""
        view = self.track.push(assessment.graph, assessment.frame_id)
        m = self._mission
        if self._pending_frame is not None and assessment.frame_id >= self._pending_frame:
            ground = view.ground(*m.target_px)
            self._pending_frame = None
            if ground is not None:
                self._mission = m = dataclasses.replace(m, target_ground_m=ground)
                self._target_epoch = self.track.epoch
        if m.target_ground_m is None and not self._target_lost:
            if m.target_px is not None and self._pending_frame is not None:
                return None, [f"mission target waits for frame {self._pending_frame}"]
            return None, []
        if self._target_epoch != self.track.epoch:
            # The point is in a track that no longer exists: forget it, say so until a new mission comes.
            self._mission = dataclasses.replace(m, target_px=None, target_ground_m=None)
            self._target_lost = True
        if self._target_lost:
            return None, ["mission target lost: the ground track restarted (window reset); set the target again"]
        px = view.pixel(*m.target_ground_m)
        if px is None:
            return None, ["mission target is behind the camera in this frame: ignored"]
        w, h = view.intrinsics.width, view.intrinsics.height
        # A round trip through the ground may leave an edge target a hair off the image.
        px = tuple(min(max(v, 0.0), side) if -1e-6 <= v <= side + 1e-6 else v for v, side in zip(px, (w, h), strict=True))
        return px, []

    def _rank(self, assessment: Assessment, target_img: tuple[float, float] | None, notes: list[str]) -> Proposal:
        self.window.push(observe(assessment, self.config.hazard))
        graph = assessment.graph
        mcfg, feat = self._mcfg, self.config.features
        rmap = graph.region_map
        intr_map, gsd, scale = map_frame(graph)
        self._rmap, self._gsd, self._graph_regions = rmap, gsd, graph.regions
        self._boxes = map_boxes(graph, scale)
        self._bias = cell_bias_px(scale)
        boxes = self._boxes.tolist()
        nadir = nadir_px(intr_map, graph.attitude)
        target = None
        if target_img is not None:
            tx, ty = target_img
            if 0 <= tx <= graph.intrinsics.width and 0 <= ty <= graph.intrinsics.height:
                target = to_map(tx, ty, scale)
            else:  # checked against the frame seen when it arrived; this one may be smaller
                notes.append(f"mission target ({tx:.0f}, {ty:.0f}) px is off this "
                             f"{graph.intrinsics.width}x{graph.intrinsics.height} px image: ignored")
        if len(self.window) < self.config.window.frames:
            notes.append(f"validated over {len(self.window)} of {self.config.window.frames} window frames"
                         + (" (window restarted: frame gap)" if self.window.restarted else ""))

        footprint = blocked = fp_dist = None
        if mcfg.name == "rescue":
            footprint = self._rescue_footprint(assessment, target, gsd, scale)
            if footprint is None:
                notes.append("rescue target unknown: ranked without the rescue term")
            else:
                standoff_px = mcfg.standoff_m / gsd
                k = 2 * int(math.ceil(standoff_px)) + 1
                blocked = cv2.dilate(footprint.astype(np.uint8),
                                     cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))).astype(bool)
                fp_dist = cv2.distanceTransform((~footprint).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        if mcfg.name == "emergency" and target is None:
            notes.append("mission centre not given: using the nadir point")
        centre = target if target is not None else nadir
        prefer = centre if mcfg.name in ("emergency", "rescue") else nadir
        cap_px = None if mcfg.clearance_cap_m is None else mcfg.clearance_cap_m / gsd
        weights = mcfg.normalised_weights()

        evals: dict[int, RegionEvaluation] = {}
        verdicts = {v.id: v for v in assessment.verdicts}
        index_of = {r.id: i for i, r in enumerate(graph.regions)}
        keep_off = self._keep_off(rmap, index_of, graph, gsd, blocked)
        moving_off = keep_off
        remembered = self._remembered_hazards(rmap, graph, nadir, gsd, assessment.frame_id)
        if remembered is not None:
            keep_off = remembered > 0 if keep_off is None else (keep_off | (remembered > 0))
        # Slopes and steps the relief cue saw: no touchdown disk may hold one (like a hazard pixel).
        relief = relief_mask(graph, rmap.shape)
        if relief is not None:
            keep_off = relief if keep_off is None else (keep_off | relief)
        gates = self.window.gate_all(mcfg)
        for region in graph.regions:
            gate = gates[region.id]
            evals[region.id] = RegionEvaluation(region_id=region.id, cls=region.cls, gate=gate,
                                                failures=list(gate.failures))
        gated = [i for i, r in enumerate(graph.regions) if evals[r.id].gate.passed]
        clears: dict[int, Clearance] = {}

        def score(ev: RegionEvaluation, region, td: tuple[float, float], clearance_m: float) -> None:
            ev.touchdown_px, ev.clearance_m = td, clearance_m
            b = {
                "area": min(1.0, region.area_m2 / feat.area_ref_m2),
                "clearance": min(1.0, clearance_m / feat.clearance_ref_m),
                "safety": ev.gate.mean_safe,
                "centre": math.exp(-math.dist(td, centre) * gsd / feat.distance_ref_m),
                "rescue": 0.0,
                "manoeuvre": math.exp(-math.dist(td, nadir) * gsd / feat.manoeuvre_ref_m),
            }
            if fp_dist is not None:
                d_fp = float(fp_dist[int(round(td[1])), int(round(td[0]))]) * gsd
                b["rescue"] = math.exp(-d_fp / feat.distance_ref_m)
            ev.features = b
            ev.score = sum(weights[k] * b[k] for k in FEATURES)

        across = self.config.clearance_across_regions
        shared = self._passable_distance(rmap, gated, keep_off) if across and gated else None
        tol_px = self.config.proposal.touchdown_tolerance_m / gsd
        predicted = self._predicted_touchdown(nadir, gsd)
        for index in gated:
            region = graph.regions[index]
            ev = evals[region.id]
            x0, y0, x1, y1 = box = boxes[index]
            if not across and (region.area_m2 < math.pi * mcfg.min_clearance_m**2
                               or min(x1 - x0, y1 - y0) * gsd < 2 * mcfg.min_clearance_m):
                # Cannot hold the disk at all: no distance transform needed.
                ev.max_clearance_m = min(math.sqrt(region.area_m2 / math.pi), min(x1 - x0, y1 - y0) * gsd / 2)
                ev.failures.append(Failure("too_small", f"region {region.id} ({_cls_name(region.cls)}): "
                                           f"{region.area_m2:.1f} m2, too small for a {mcfg.min_clearance_m:.1f} m disk"))
                continue
            if shared is not None:
                clear = shared.within(rmap, index, box)
            else:
                clear = region_clearance(rmap, index, box, blocked=keep_off, bias_px=self._bias,
                                         border_is_boundary=self.config.border_is_boundary)
            ev.max_clearance_m = clear.max_px * gsd
            if ev.max_clearance_m < mcfg.min_clearance_m:
                ev.failures.append(self._too_small(rmap, index, region, clear, gsd, moving_off, blocked))
                continue
            clears[region.id] = clear
            here = predicted if predicted is not None and self._previous == region.id else prefer
            td = clear.best_point(here, cap_px, tolerance_px=tol_px, floor_px=mcfg.min_clearance_m / gsd)
            score(ev, region, td, clear.at(*td) * gsd)

        passed = sorted((e for e in evals.values() if e.passed), key=lambda e: -e.score)
        chosen = passed[0] if passed else None
        if chosen is not None and self._previous is not None:
            prev = evals.get(self._previous)
            if prev is not None and prev.passed and prev.score >= chosen.score - self.config.proposal.switch_margin:
                chosen = prev
        self.released = None
        self._unseen = None
        held = self._held_site(evals, graph, rmap, scale, mcfg.min_clearance_m / gsd, keep_off, assessment.stamp_ns)
        if held is not None:
            region, td, have_px, moved_px = held
            ev = evals[region.id]
            free = (ev.touchdown_px, ev.clearance_m, ev.features, ev.score, ev.failures, ev.max_clearance_m)
            ev.failures = []  # what it failed is what HOLD_TOLERATES lets a held point fail
            # Scored on the free choice's terms where it has them (the edge a boundary), so that a
            # hold margin compares like with like; `have_px` only decides that the point stands.
            score(ev, region, td, (clears[region.id].at(*td) if region.id in clears else have_px) * gsd)
            # What it reports: the hold's own measure, which is exact up to the disk plus the shift
            # (its crop), the image edge not counted.
            ev.clearance_m = min(have_px * gsd, mcfg.min_clearance_m + self.config.proposal.hold_shift_m)
            if ev.max_clearance_m is None:  # not gated this frame: its own disk test was the hold's
                ev.max_clearance_m = ev.clearance_m
            rival = max((e.score for e in passed if e is not ev), default=None)
            margin = self.config.proposal.hold_margin
            if rival is not None and margin is not None and rival - ev.score > margin:
                assert self._commit is not None
                self._release(self._commit, f"another site scores {rival:.2f}, more than {margin:.2f} above "
                                            f"its {ev.score:.2f}")
                self._given_up = None  # the better site is the point: no diversion towards the old one
                (ev.touchdown_px, ev.clearance_m, ev.features, ev.score, ev.failures,
                 ev.max_clearance_m) = free  # choose afresh
            else:
                chosen, ev.held = ev, True
                if moved_px > 0:
                    notes.append(f"the held point moved {moved_px * gsd:.1f} m on its surface to keep the "
                                 f"{mcfg.min_clearance_m:.1f} m disk clear (at most "
                                 f"{self.config.proposal.hold_shift_m:.1f} m from where it was chosen)")
                if free[4]:
                    notes.append(f"the held point's region {ev.region_id} alone would fail "
                                 f"({', '.join(sorted({f.kind for f in free[4]}))}): the surface under the point "
                                 f"passed the window before, and the image edge is no boundary for it")
        if self.released is not None:
            notes.append(self.released)
        if chosen is not None and not chosen.held and self._given_up is not None:
            chosen = self._divert(chosen, passed, clears, graph, index_of, scale, score, notes)
        held_unseen = None
        if self._unseen is not None:
            chosen = None  # the proposal is the held point's, out of view (`_unseen_proposal`)
            assert self._commit is not None
            held_unseen = (self._commit.region_id, self._unseen)
        else:
            self._commit_site(chosen, scale, assessment)
        self._previous = chosen.region_id if chosen is not None else None
        self._previous_ground = None
        if chosen is not None:
            self._previous_ground = ((chosen.touchdown_px[0] - nadir[0]) * gsd, (chosen.touchdown_px[1] - nadir[1]) * gsd,
                                     assessment.frame_id)
        self.last = Evaluation(
            frame_id=assessment.frame_id, mission=mcfg.name, regions=evals,
            chosen=None if chosen is None else chosen.region_id, window_frames=len(self.window),
            nadir_px=nadir, target_px=target, footprint=footprint, scale=scale, gsd_m=gsd, remembered=remembered,
            relief=relief, held_unseen=held_unseen,
        )
        candidates = self._candidates(evals, chosen, weights)
        envelope = {"vehicle": assessment.vehicle, "frame_id": assessment.frame_id, "stamp_ns": assessment.stamp_ns,
                    "rules": assessment.rules}  # the rule set the proposal rests on
        valid_until = assessment.stamp_ns + int(self.config.proposal.validity_s * 1e9)
        if self._unseen is not None:
            return self._unseen_proposal(envelope, valid_until, graph, assessment.stamp_ns, notes, candidates)
        if chosen is None:
            return Proposal(**envelope, status="no_safe_site", mission=mcfg.name, valid_until_ns=valid_until,
                            reasons=self._no_site_reasons(evals, verdicts) + notes, candidates=candidates)

        td_img = to_image(chosen.touchdown_px[0], chosen.touchdown_px[1], scale)
        (ax, ay), size, offset, distance = _steering(td_img, chosen.clearance_m, graph)
        reasons = self._ok_reasons(chosen, passed, evals, verdicts, weights, index_of) + notes
        if remembered is not None:
            reasons.append(self._remembered_text(remembered, chosen.touchdown_px, gsd))
        if relief is not None:
            reasons.append(self._relief_text(relief, chosen.touchdown_px, gsd))
        return Proposal(
            **envelope, status="ok", mission=mcfg.name, region_id=chosen.region_id, touchdown_px=td_img,
            angle_x=ax, angle_y=ay, offset_m=offset, distance_m=distance, size_rad=size,
            clearance_m=chosen.clearance_m, score=chosen.score, valid_until_ns=valid_until,
            reasons=reasons, candidates=candidates,
        )

    # -- helpers ---------------------------------------------------------------------------------

    def _rescue_footprint(self, assessment: Assessment, target: tuple[float, float] | None,
                          gsd: float, scale: float) -> np.ndarray | None:
        """(H, W) bool footprint of the rescue target at region-map resolution, or None when unknown.

        The union of a disk of `target_radius_m` around the target, the target's own region when
        it is not landable ground (the person, the car), and the mask given to `set_mission`.
        """
        rmap = assessment.graph.region_map
        h, w = rmap.shape
        fp = np.zeros((h, w), bool)
        known = False
        if target is not None:
            known = True
            fp |= disk_mask((h, w), target, self._mcfg.target_radius_m / gsd)
            tx, ty = int(round(target[0])), int(round(target[1]))
            if 0 <= tx < w and 0 <= ty < h and rmap[ty, tx]:
                region = assessment.graph.regions[int(rmap[ty, tx]) - 1]
                if region.cls not in LANDABLE:
                    fp |= rmap == rmap[ty, tx]
        if self._footprint_override is not None:
            known = True
            mask = self._footprint_override
            if mask.shape != (h, w):
                mask = cv2.resize(mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool)
            fp |= mask
        return fp if known else None

    def _passable_distance(self, rmap: np.ndarray, gated: list[int], keep_off: np.ndarray | None) -> Clearance:
        """One distance transform over every region that passed the gate (minus `keep_off`).

        A boundary between two regions that both passed (two tiles of one plaza) is no obstacle,
        so the disk may reach into a passing neighbour; the touchdown itself stays in its region.
        """
        h, w = rmap.shape
        # Only the bounding box of the passing regions (+1 px) is transformed: every pixel outside
        # it is impassable, so the 1 px ring inside the crop already holds the nearest boundary in
        # that direction and the distances equal the whole-image transform's (checked on 40 val
        # frames). Cheaper when the passing regions cluster; the same cost when they span the frame.
        boxes = self._boxes[np.asarray(gated, dtype=np.int64)]
        x0, y0 = max(0, int(boxes[:, 0].min()) - 1), max(0, int(boxes[:, 1].min()) - 1)
        x1, y1 = min(w, int(boxes[:, 2].max()) + 1), min(h, int(boxes[:, 3].max()) + 1)
        lut = np.zeros(len(self._graph_regions) + 1, bool)
        lut[np.asarray(gated) + 1] = True
        passable = lut[rmap[y0:y1, x0:x1]]
        if keep_off is not None:
            passable &= ~keep_off[y0:y1, x0:x1]
        return crop_clearance(passable, (x0, y0, x1, y1), (h, w), border_is_boundary=self.config.border_is_boundary,
                              bias_px=self._bias)

    def _remembered_hazards(self, rmap: np.ndarray, graph, nadir: tuple[float, float], gsd: float,
                            frame_id: int) -> np.ndarray | None:
        """(h, w) uint8 class ids: pixels of `memory_classes` in an earlier window frame, where they are
        now (0 elsewhere, and where this frame shows such a hazard itself); None if there are none.

        A person the segmenter sees in two frames of five is a hazard for the whole window (Eq. 1),
        but the region-level gate cannot say where: this carries each earlier frame's hazard pixels
        into the newest frame through the camera's motion (the window's ego shift on the ground,
        the GSD change for the altitude change) so the touchdown disk keeps off them as well.
        """
        classes = self.config.hazard.memory_classes
        if not classes:
            return None
        lut = np.zeros(len(graph.regions) + 1, np.uint8)
        if graph.regions:
            lut[1:] = [r.cls if r.cls in classes else 0 for r in graph.regions]
        now = lut[rmap]
        frames = list(self.window.frames)
        live = {f.frame_id for f in frames}
        self._memory = {k: v for k, v in self._memory.items() if k in live and k != frame_id}
        h, w = rmap.shape
        past = np.zeros((h, w), np.uint8)
        for f in frames[:-1]:
            kept = self._memory.get(f.frame_id)
            if kept is None:
                continue
            mask, (nx, ny), gsd_t = kept
            ex, ey = self.window.ego_shift(f, frames[-1])
            k = gsd_t / gsd
            m = np.float32([[k, 0.0, nadir[0] - nx * k + ex / gsd], [0.0, k, nadir[1] - ny * k + ey / gsd]])
            warped = cv2.warpAffine(mask, m, (w, h), flags=cv2.INTER_NEAREST, borderValue=0)
            np.copyto(past, warped, where=warped > 0)  # the later frame's class where two overlap
        self._memory[frame_id] = (now, nadir, gsd)
        # No moving margin on remembered pixels: tried on val (3 runs), it cost 3 safe runs of 132.
        past[now > 0] = 0
        return past if past.any() else None

    def _predicted_touchdown(self, nadir: tuple[float, float], gsd: float) -> tuple[float, float] | None:
        """Where the previous frame's touchdown point is now (ground-fixed, camera motion removed)."""
        if self._previous_ground is None or len(self.window) < 2:
            return None
        gx, gy, fid = self._previous_ground
        prev = self.window.frames[-2]
        if prev.frame_id != fid:
            return None
        ex, ey = self.window.ego_shift(prev, self.window.frames[-1])
        return nadir[0] + (gx + ex) / gsd, nadir[1] + (gy + ey) / gsd

    def _held_site(self, evals: dict[int, RegionEvaluation], graph, rmap: np.ndarray, scale: float,
                   floor_px: float, keep_off: np.ndarray | None, stamp_ns: int) -> tuple | None:
        """The committed touchdown point in this frame, while it still stands: (region, map px, clearance px,
        px it moved to keep the disk).

        Committed (`_commit_site`): the point chosen once the window was full, fixed on the ground
        (`target.py`'s track). It stands while it is in view, on a surface that passes, with the
        required disk clear around it; where the disk is no longer clear it may move up to
        `hold_shift_m` on that surface. Out of view it is kept for `hold_unseen_s` after it last
        stood (`_unseen` then holds its image px and the frame proposes it: a vehicle tilting
        towards a point near the image edge tilts the point out of the image). Passing here is the gate's verdict less what the surface
        cannot show from where the vehicle now is: `HOLD_TOLERATES` (a region new under this id,
        one the image edge cuts smaller than the disk), and the image edge is no boundary (the
        ground beyond it was validated from higher up). Hazards, moving things, remembered hazards
        and relief still count. Otherwise the commitment is dropped (`released` says why) and the
        frame chooses afresh. Why: of many good sites the best flickers between them, and from a
        descending camera the same surface is re-segmented under new ids and cut by the image
        edge; a vehicle descending on a point re-chosen every frame chases it (docs/RESULTS.md,
        closed loop).
        """
        c = self._commit
        view = self.track.latest
        if c is None or not self.config.proposal.hold_site or view is None or c.epoch != self.track.epoch:
            if c is not None:
                self._release(c, "the ground track was reset" if view is not None else "no ground track")
            return None
        px = view.pixel(*c.ground)
        h, w = rmap.shape
        if px is None:
            self._release(c, "it is behind the camera")
            return None
        mx, my = to_map(px[0], px[1], scale)
        ix, iy = int(round(mx)), int(round(my))
        regions = graph.regions
        standing = np.zeros(len(regions) + 1, bool)
        for k, r in enumerate(regions):
            ev = evals.get(r.id)
            standing[k + 1] = ev is not None and all(f.kind in HOLD_TOLERATES for f in ev.failures)
        if not (0 <= ix < w and 0 <= iy < h):
            unseen_s = (stamp_ns - c.seen_ns) / 1e9
            if unseen_s > self.config.proposal.hold_unseen_s:
                self._release(c, f"it last stood {unseen_s:.1f} s ago and is out of view")
                return None
            # The part of its disk still in the image must be clear.
            sx, sy = (px if c.stood is None else view.pixel(*c.stood) or px)
            smx, smy = to_map(sx, sy, scale)
            r0 = int(math.ceil(floor_px))
            x0, y0 = max(0, int(smx) - r0), max(0, int(smy) - r0)
            x1, y1 = min(w, int(smx) + r0 + 2), min(h, int(smy) + r0 + 2)
            if x0 < x1 and y0 < y1:
                blocked = ~standing[rmap[y0:y1, x0:x1]]
                if keep_off is not None:
                    blocked |= keep_off[y0:y1, x0:x1]
                yy, xx = np.nonzero(blocked)
                if yy.size and float(np.min((xx + x0 - smx) ** 2 + (yy + y0 - smy) ** 2)) < floor_px**2:
                    self._release(c, f"out of view, with a hazard or an unproven surface within "
                                     f"{self._mcfg.min_clearance_m:.1f} m of it at the image edge")
                    return None
            self._unseen = (float(sx), float(sy))
            return None
        if rmap[iy, ix] == 0:
            self._release(c, "no region under it")
            return None
        if not self.config.clearance_across_regions:  # the disk stays within the region itself
            standing[:] = False
            standing[rmap[iy, ix]] = True
        region = regions[int(rmap[iy, ix]) - 1]
        label = f"region {region.id} ({_cls_name(region.cls)}) under it"
        if not standing[rmap[iy, ix]]:
            ev = evals.get(region.id)
            kinds = sorted({f.kind for f in ev.failures} - HOLD_TOLERATES) if ev is not None else []
            self._release(c, f"{label} failed: {', '.join(kinds) or 'not evaluated'}")
            return None
        # Only a box around the point: distances up to the disk plus the shift are exact in it.
        reach = int(math.ceil(floor_px + self.config.proposal.hold_shift_m / self._gsd)) + 2
        x0, y0, x1, y1 = max(0, ix - reach), max(0, iy - reach), min(w, ix + reach + 1), min(h, iy + reach + 1)
        mask = standing[rmap[y0:y1, x0:x1]]
        if keep_off is not None:
            mask &= ~keep_off[y0:y1, x0:x1]
        clear = crop_clearance(mask, (x0, y0, x1, y1), (h, w), border_is_boundary=False, bias_px=self._bias)
        have = clear.at(mx, my)
        if have >= floor_px:
            return region, (float(mx), float(my)), have, 0.0
        rows, cols = np.nonzero(clear.dist_px >= floor_px)
        if rows.size:
            d2 = (cols + x0 - mx) ** 2 + (rows + y0 - my) ** 2
            j = int(np.argmin(d2))
            nx, ny = float(cols[j] + x0), float(rows[j] + y0)
            there = int(rmap[int(ny), int(nx)])
            moved = math.sqrt(float(d2[j]))
            if moved * self._gsd <= self.config.proposal.hold_shift_m and there > 0:
                return regions[there - 1], (nx, ny), float(clear.dist_px[rows[j], cols[j]]), moved
        self._release(c, f"{label}: clearance {have * self._gsd:.1f} m < {self._mcfg.min_clearance_m:.1f} m, "
                         f"and no point within {self.config.proposal.hold_shift_m:.1f} m has it")
        return None

    def _divert(self, chosen: RegionEvaluation, passed: list[RegionEvaluation], clears: dict[int, Clearance],
                graph, index_of: dict[int, int], scale: float, score, notes: list[str]) -> RegionEvaluation:
        """After a held point was given up: the passing point nearest it, within `divert_m`, with the
        disk plus `hold_shift_m` clear where there is one (else `chosen`). Why: the vehicle is
        landing there; the best-scoring site anywhere in the view sends it metres away each time a
        person walks by (docs/RESULTS.md, closed loop)."""
        limit = self.config.proposal.divert_m
        epoch, ground = self._given_up
        self._given_up = None  # once: the site chosen now is committed and held in its turn
        view = self.track.latest
        if limit is None or view is None or epoch != self.track.epoch:
            return chosen
        px = view.pixel(*ground)
        if px is None:
            return chosen
        here = to_map(px[0], px[1], scale)
        m = self._mcfg
        floor_px = m.min_clearance_m / self._gsd
        cap_px = (m.min_clearance_m + self.config.proposal.hold_shift_m) / self._gsd
        best = None
        for ev in passed:
            clear = clears.get(ev.region_id)
            if clear is None:
                continue
            td = clear.best_point(here, cap_px, tolerance_px=0.5, floor_px=floor_px)
            d = math.dist(td, here) * self._gsd
            if d <= limit and (best is None or d < best[0]):
                best = (d, ev, td, clear.at(*td))
        if best is None:
            return chosen
        d, ev, td, have = best
        score(ev, graph.regions[index_of[ev.region_id]], td, have * self._gsd)
        notes.append(f"chosen afresh {d:.1f} m from the point given up (the passing point nearest it, "
                     f"within divert_m {limit:.1f} m)")
        return ev

    def _release(self, commit: _Commit, why: str) -> None:
        """Drop the committed point and say why in this frame's reasons (`released`)."""
        self._commit = None
        self._given_up = (commit.epoch, commit.stood or commit.ground)
        self.released = f"the touchdown point chosen in frame {commit.frame_id} was given up: {why}"

    def _commit_site(self, chosen: RegionEvaluation | None, scale: float, assessment: Assessment) -> None:
        """Fix `chosen`'s touchdown point on the ground once the window is full (kept if it was held)."""
        view = self.track.latest
        if chosen is None or view is None or not self.config.proposal.hold_site:
            self._commit = None
            return
        c = self._commit
        if chosen.held and c is not None:
            c.seen_frame, c.seen_ns = assessment.frame_id, assessment.stamp_ns
            c.region_id, c.clearance_m, c.score = chosen.region_id, float(chosen.clearance_m), float(chosen.score)
            # where it stood (it may have moved there); the shift limit still counts from c.ground
            c.stood = view.ground(*to_image(chosen.touchdown_px[0], chosen.touchdown_px[1], scale))
            return
        if len(self.window) < self.config.window.frames:
            return
        ground = view.ground(*to_image(chosen.touchdown_px[0], chosen.touchdown_px[1], scale))
        self._commit = None if ground is None else _Commit(
            self.track.epoch, ground, assessment.frame_id, assessment.frame_id, assessment.stamp_ns,
            chosen.region_id, float(chosen.clearance_m), float(chosen.score))

    def _unseen_proposal(self, envelope: dict, valid_until: int, graph, stamp_ns: int, notes: list[str],
                         candidates: list[Candidate]) -> Proposal:
        """The held point while it is out of view (`_held_site`): its bearing from this frame's pose,
        the region, clearance and score it had when it last stood."""
        c, (x, y) = self._commit, self._unseen
        assert c is not None
        (ax, ay), size, offset, distance = _steering((x, y), c.clearance_m, graph)
        age = (stamp_ns - c.seen_ns) / 1e9
        reasons = [f"mission {self._mcfg.name}: the touchdown point chosen in frame {c.frame_id} (region "
                   f"{c.region_id}) is held on the ground out of view: it stood last in frame {c.seen_frame}, "
                   f"{age:.1f} s ago (given up after {self.config.proposal.hold_unseen_s:.1f} s); the part of "
                   f"its disk in the image is clear",
                   f"clearance {c.clearance_m:.1f} m around the touchdown point when it last stood"] + notes
        return Proposal(
            **envelope, status="ok", mission=self._mcfg.name, region_id=c.region_id, touchdown_px=(x, y),
            angle_x=ax, angle_y=ay, offset_m=offset, distance_m=distance, size_rad=size,
            clearance_m=c.clearance_m, score=c.score, valid_until_ns=valid_until, reasons=reasons,
            candidates=candidates,
        )

    def _keep_off(self, rmap: np.ndarray, index_of: dict[int, int], graph, gsd: float,
                  blocked: np.ndarray | None) -> np.ndarray | None:
        """`blocked` plus a `moving_margin_m` band around everything that moves.

        Moving: regions of a dynamic class (person, dog, car, bicycle) and the neighbours a
        discharged proof called moving. The distance transform already keeps `min_clearance_m`
        from every other region; these may be elsewhere by the time the vehicle lands.
        """
        margin = self.config.hazard.moving_margin_m
        ids = {r.id for r in graph.regions if r.cls in DYNAMIC}
        for sources in self.window.frames[-1].sources.values():
            ids.update(s.region_id for s in sources if s.moving)
        if not ids or margin <= 0:
            return blocked
        h, w = rmap.shape
        r_px = int(math.ceil(margin / gsd))
        if len(ids) > 8:
            # Many movers (a crowd, a car park): one distance transform beats many dilations.
            lut = np.zeros(len(graph.regions) + 1, bool)
            lut[[index_of[i] + 1 for i in ids if i in index_of]] = True
            free = (~lut[rmap]).astype(np.uint8)
            near = cv2.distanceTransform(free, cv2.DIST_L2, cv2.DIST_MASK_5) <= r_px
            return near if blocked is None else (near | blocked)
        kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r_px + 1, 2 * r_px + 1))
        near = np.zeros((h, w), bool)
        # A few small movers: dilate each inside its own bounding box grown by the margin.
        for rid in ids:
            i = index_of.get(rid)
            if i is None:
                continue
            x0, y0, x1, y1 = self._boxes[i].tolist()
            x0, y0, x1, y1 = max(0, x0 - r_px), max(0, y0 - r_px), min(w, x1 + r_px), min(h, y1 + r_px)
            m = (rmap[y0:y1, x0:x1] == i + 1).astype(np.uint8)
            near[y0:y1, x0:x1] |= cv2.dilate(m, kernel).astype(bool)
        return near if blocked is None else (near | blocked)

    def _too_small(self, rmap: np.ndarray, index: int, region, clear: Clearance, gsd: float,
                   keep_off: np.ndarray | None, footprint: np.ndarray | None) -> Failure:
        label = f"region {region.id} ({_cls_name(region.cls)})"
        need = self._mcfg.min_clearance_m
        got = clear.max_px * gsd
        if keep_off is not None and footprint is not None and np.any(footprint[rmap == index + 1]):
            free = region_clearance(rmap, index, self._boxes[index].tolist(), bias_px=self._bias,
                                    border_is_boundary=self.config.border_is_boundary)
            if free.max_px * gsd >= need:
                return Failure("footprint", f"{label}: only {got:.1f} m clear outside the rescue target footprint"
                                            f" (need {need:.1f} m)")
        moving = ""
        if keep_off is not None and keep_off is not footprint:
            r = int(math.ceil(need / gsd)) + 1
            x0, y0, x1, y1 = self._boxes[index].tolist()
            if keep_off[max(0, y0 - r):y1 + r, max(0, x0 - r):x1 + r].any():
                moving = f" (keeping {self.config.hazard.moving_margin_m:.1f} m more from moving things)"
        return Failure("too_small", f"{label}: largest clear disk {got:.1f} m < {need:.1f} m{moving}")

    def _candidates(self, evals: dict[int, RegionEvaluation], chosen: RegionEvaluation | None,
                    weights: dict[str, float]) -> list[Candidate]:
        order = sorted(evals.values(), key=lambda e: (not e.passed, -e.score, -e.gate.frames_present, e.region_id))
        if chosen is not None:
            order.remove(chosen)
            order.insert(0, chosen)
        out = []
        for e in order[: self.config.proposal.max_candidates]:
            if e.passed:
                reasons = [self._score_text(e, weights), f"clearance {e.clearance_m:.1f} m"]
            else:
                reasons = [f.text for f in e.failures]
            out.append(Candidate(region_id=e.region_id, score=e.score, passed_gate=e.gate.passed, reasons=reasons))
        return out

    @staticmethod
    def _score_text(e: RegionEvaluation, weights: dict[str, float]) -> str:
        terms = sorted(((weights[k] * e.features[k], k) for k in FEATURES if weights[k] > 0), reverse=True)
        parts = [f"{weights[k]:.2f}*{k} {e.features[k]:.2f}" for _, k in terms]
        return f"score {e.score:.2f} = " + " + ".join(parts)

    def distance_m(self, point_map_px: tuple[float, float], region_id: int) -> float | None:
        """Metres from a region-map point of the newest frame to the nearest pixel of region `region_id`
        (None when the region is not in that frame's map)."""
        i = next((k for k, r in enumerate(self._graph_regions) if r.id == region_id), None)
        if i is None:
            return None
        x, y = point_map_px
        x0, y0, x1, y1 = self._boxes[i].tolist()
        ys, xs = np.nonzero(self._rmap[y0:y1, x0:x1] == i + 1)
        if not xs.size:
            return None
        return float(np.sqrt(((xs + x0 - x) ** 2 + (ys + y0 - y) ** 2).min())) * self._gsd

    def _localised_text(self, chosen: RegionEvaluation, obs, index_of: dict[int, int]) -> str:
        """What the ranker checked itself instead of holding it against the whole region."""
        parts = []
        # A set: ordered by value, not by hash (the same input gives the same reasons in every process).
        for src in sorted(set(obs.sources), key=lambda s: (s.region_id, s.rule))[:4]:
            i = index_of.get(src.region_id)
            if i is None:
                continue
            d = self.distance_m(chosen.touchdown_px, src.region_id)
            d = float("nan") if d is None else d
            cls = _cls_name(self._graph_regions[i].cls)
            parts.append(f"{src.rule} ({cls} {src.region_id}) {d:.1f} m away")
        named = {s.rule for s in obs.sources}
        others = [r for r in obs.discharged if r not in named]
        if others:
            parts.append(f"{', '.join(others)} answered by the {self._mcfg.min_clearance_m:.1f} m disk test")
        return ("region-level hazards checked at pixel level instead: " + "; ".join(parts)
                + f" (P(hazard) {obs.hazard_raw:.2f} as a region, {obs.hazard:.2f} its own)")

    def _ok_reasons(self, chosen: RegionEvaluation, passed: list[RegionEvaluation],
                    evals: dict[int, RegionEvaluation], verdicts: dict[int, RegionVerdict],
                    weights: dict[str, float], index_of: dict[int, int]) -> list[str]:
        m = self._mcfg
        g = chosen.gate
        label = f"region {chosen.region_id} ({_cls_name(chosen.cls)})"
        obs_any_sources = any(f.localised(chosen.region_id) for f in self.window.frames)
        reasons = [
            f"mission {m.name}: {label} chosen, score {chosen.score:.2f}; "
            f"{len(passed)} of {len(evals)} regions passed the {g.frames_window}-frame gate",
            f"clearance {chosen.clearance_m:.1f} m around the touchdown point (need {m.min_clearance_m:.1f} m; "
            f"largest in the region {chosen.max_clearance_m:.1f} m)"
            + (f"; the touchdown point chosen in frame {self._commit.frame_id} is held on the ground (it still passes and "
               f"holds the disk)" if chosen.held and self._commit is not None else ""),
            f"never hazardous over {g.frames_present} frame{'s' if g.frames_present != 1 else ''}: max "
            f"{'own ' if obs_any_sources else ''}P(hazard) {g.max_hazard:.2f} < "
            f"{m.hazard_threshold:.2f}; mean P(safe) {g.mean_safe:.2f}; no jitter",
            self._score_text(chosen, weights),
        ]
        v = verdicts.get(chosen.region_id)
        obs = self.window.frames[-1].get(chosen.region_id)
        if obs is not None and obs.localised:
            reasons.append(self._localised_text(chosen, obs, index_of))
        if v is not None and v.safe >= m.min_safe:
            reasons += [f"why safe: safe({chosen.region_id}) {format_proof(p)}" for p in v.safe_proofs[:2]]
        elif v is not None and obs is not None and obs.localised:
            checked = [p for p in v.hazard_proofs if any(r in obs.discharged for r in p.rules)]
            reasons += [f"checked: hazard({chosen.region_id}) {format_proof(p)}" for p in checked[:1]]
        others = [e for e in passed if e is not chosen]
        if others:
            o = others[0]
            reasons.append(f"runner-up: region {o.region_id} ({_cls_name(o.cls)}) score {o.score:.2f}")
        rejected = self._rejected_summary(evals)
        if rejected:
            reasons.append("rejected: " + rejected)
        return reasons

    @staticmethod
    def _remembered_text(remembered: np.ndarray, touchdown: tuple[float, float], gsd: float) -> str:
        """What the memory kept off: the classes, and how far the nearest such pixel is from the touchdown."""
        ys, xs = np.nonzero(remembered)
        names = ", ".join(_cls_name(int(c)) for c in np.unique(remembered[ys, xs]))
        d = float(np.sqrt(((xs - touchdown[0]) ** 2 + (ys - touchdown[1]) ** 2).min())) * gsd
        return (f"also kept off: {names} seen earlier in the window but not in this frame "
                f"(nearest {d:.1f} m from the touchdown point)")

    @staticmethod
    def _relief_text(relief: np.ndarray, touchdown: tuple[float, float], gsd: float) -> str:
        """What the relief cue kept off: how much, and how far the nearest such cell is from the touchdown."""
        ys, xs = np.nonzero(relief)
        d = float(np.sqrt(((xs - touchdown[0]) ** 2 + (ys - touchdown[1]) ** 2).min())) * gsd
        return (f"also kept off: {xs.size * gsd * gsd:.0f} m2 of slope or step the relief cue saw "
                f"(nearest {d:.1f} m from the touchdown point)")

    @staticmethod
    def _rejected_summary(evals: dict[int, RegionEvaluation]) -> str:
        counts = Counter(e.failures[0].kind for e in evals.values() if not e.passed)
        return ", ".join(f"{counts[k]} {_KIND_TEXT[k]}" for k in KINDS if counts[k])

    def _no_site_reasons(self, evals: dict[int, RegionEvaluation], verdicts: dict[int, RegionVerdict]) -> list[str]:
        m = self._mcfg
        if not evals:
            return [f"no safe site under mission {m.name}: the scene graph has no regions"]
        reasons = [f"no safe site under mission {m.name}: all {len(evals)} regions rejected: "
                   + self._rejected_summary(evals)]
        by_kind: dict[str, list[RegionEvaluation]] = {}
        for e in evals.values():
            by_kind.setdefault(e.failures[0].kind, []).append(e)
        for kind in KINDS:
            group = by_kind.get(kind, [])
            # The most promising regions first: those that were nearly landable say most.
            group.sort(key=lambda e: (len(e.failures), -(e.max_clearance_m or 0.0), e.region_id))
            for e in group[:3]:
                reasons.append(e.failures[0].text)
                if kind == "hazardous":
                    v = verdicts.get(e.region_id)
                    if v is not None and v.hazard_proofs:
                        reasons.append(f"  why hazardous: hazard({e.region_id}) {format_proof(v.hazard_proofs[0])}")
            if len(group) > 3:
                reasons.append(f"... and {len(group) - 3} more {_KIND_TEXT[kind]}")
        return reasons
