"""Multi-frame validation (seed paper Eq. 1): the hard gate I_T(v) in {0, 1} over the last T frames.

A tracked region passes when, over the window, it
- appears in enough of the frames (`window.min_presence`),
- is never hazardous: P(hazard) < the mission's threshold in every frame it appears in,
- does not jitter: between consecutive appearances its ground-projected centroid moves no more
  than `centroid_frac` of its equivalent diameter plus `centroid_alt_frac` of the altitude (after
  removing the camera's own motion, the median shift of all tracked regions), and its area changes
  by no more than `area_frac`,
and, in the current frame, is landable and safe enough (`min_landable`, `min_safe`).
The footprint test (clearance) needs pixels and lives in the ranker.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np
from nsl_schemas.messages import Assessment
from nsl_schemas.taxonomy import CLASS_NAMES

from .config import HazardConfig, JitterConfig, MissionConfig, WindowConfig
from .geometry import nadir_px
from .hazard import HazardSource, localise

__all__ = ["RegionObs", "FrameObs", "Failure", "GateResult", "Window", "observe"]

# Failure kinds, in the order a no-safe-site answer lists them.
KINDS = ("no_verdict", "hazardous", "not_landable", "not_safe", "unvalidated", "jitter", "too_small", "footprint")


@dataclass(frozen=True)
class RegionObs:
    """One region in one frame, reduced to what the gate needs."""

    id: int
    cls: int
    hazard: float | None  # what the gate reads (see HazardConfig); None: the reasoner gave no verdict
    safe: float | None  # P(safe), or under `localised` P(landable) * (1 - hazard)
    landable: float | None
    hazard_raw: float | None  # the reasoner's P(hazard)
    area_m2: float
    ground_m: tuple[float, float]  # centroid on the ground relative to the nadir, (right, back) m along image axes
    clipped: bool  # touches the image border
    sources: tuple[HazardSource, ...] = ()  # neighbours whose proximity proofs were discharged
    discharged: tuple[str, ...] = ()  # rule names of every discharged proof

    @property
    def localised(self) -> bool:
        return bool(self.discharged)


@dataclass(frozen=True)
class FrameObs:
    frame_id: int
    stamp_ns: int
    altitude_m: float  # known, else gsd * fx (the same pinhole relation)
    regions: dict[int, RegionObs]


@dataclass(frozen=True)
class Failure:
    kind: str  # one of KINDS
    text: str


@dataclass
class GateResult:
    region_id: int
    failures: list[Failure] = field(default_factory=list)
    frames_present: int = 0
    frames_window: int = 0
    max_hazard: float = 0.0
    mean_safe: float = 0.0

    @property
    def passed(self) -> bool:
        return not self.failures


def observe(assessment: Assessment, hazard_cfg: HazardConfig | None = None) -> FrameObs:
    """Reduce an Assessment to the per-region observations the window keeps."""
    hazard_cfg = hazard_cfg or HazardConfig(scope="region")
    graph = assessment.graph
    # Centroids and boxes are image px (whatever the region map's resolution).
    intr, gsd = graph.intrinsics, graph.gsd_m
    w, h = intr.width, intr.height
    nx, ny = nadir_px(intr, graph.attitude)
    verdicts = {v.id: v for v in assessment.verdicts}
    regions: dict[int, RegionObs] = {}
    for r in graph.regions:
        v = verdicts.get(r.id)
        x0, y0, x1, y1 = r.bbox_px
        cx, cy = r.centroid_px
        hazard = safe = landable = raw = None
        sources: tuple[HazardSource, ...] = ()
        discharged: tuple[str, ...] = ()
        if v is not None:
            raw, landable = float(v.hazard), float(v.landable)
            hazard, safe = raw, float(v.safe)
            if hazard_cfg.scope == "localised":
                loc = localise(v, hazard_cfg.proximity_rules, hazard_cfg.proximity_relations, hazard_cfg.geometric_rules)
                if loc.discharged:
                    hazard, sources = loc.residual, loc.sources
                    discharged = tuple(dict.fromkeys(r for p in loc.discharged for r in p.rules if r.startswith("r_")))
                    safe = landable * (1.0 - hazard)
        regions[r.id] = RegionObs(
            id=r.id,
            cls=r.cls,
            hazard=hazard,
            safe=safe,
            landable=landable,
            hazard_raw=raw,
            sources=sources,
            discharged=discharged,
            area_m2=float(r.area_m2),
            ground_m=((cx - nx) * gsd, (cy - ny) * gsd),
            clipped=x0 <= 0 or y0 <= 0 or x1 >= w or y1 >= h,
        )
    altitude = graph.altitude_m if graph.altitude_m else gsd * intr.fx
    return FrameObs(frame_id=assessment.frame_id, stamp_ns=assessment.stamp_ns, altitude_m=altitude, regions=regions)


class Window:
    """The last T frames' observations; restarts when the capture stamps jump by more than `max_gap_s`."""

    def __init__(self, window: WindowConfig, jitter: JitterConfig) -> None:
        self.cfg, self.jitter_cfg = window, jitter
        self.frames: deque[FrameObs] = deque(maxlen=window.frames)
        self._ego: dict[tuple[int, int], tuple[float, float]] = {}
        self.restarted = False  # the last push started a new window

    def __len__(self) -> int:
        return len(self.frames)

    def clear(self) -> None:
        self.frames.clear()
        self._ego.clear()

    def push(self, frame: FrameObs) -> None:
        self.restarted = False
        if self.frames:
            last = self.frames[-1]
            gap_s = (frame.stamp_ns - last.stamp_ns) * 1e-9
            if frame.stamp_ns and last.stamp_ns and (gap_s > self.cfg.max_gap_s or gap_s < 0):
                self.clear()
                self.restarted = True
        self.frames.append(frame)
        live = {f.frame_id for f in self.frames}
        self._ego = {k: v for k, v in self._ego.items() if k[0] in live and k[1] in live}

    def ego_shift(self, a: FrameObs, b: FrameObs) -> tuple[float, float]:
        """Median ground shift (m) of the unclipped regions seen in both frames: the camera's own motion.

        Needs three such regions for the median to outvote one jittering region; else (0, 0).
        """
        key = (a.frame_id, b.frame_id)
        if key not in self._ego:
            shifts = [
                (b.regions[i].ground_m[0] - ra.ground_m[0], b.regions[i].ground_m[1] - ra.ground_m[1])
                for i, ra in a.regions.items()
                if i in b.regions and not ra.clipped and not b.regions[i].clipped
            ]
            if len(shifts) >= 3 and self.jitter_cfg.ego_motion:
                arr = np.asarray(shifts)
                self._ego[key] = (float(np.median(arr[:, 0])), float(np.median(arr[:, 1])))
            else:
                self._ego[key] = (0.0, 0.0)
        return self._ego[key]

    def gate(self, region_id: int, mission: MissionConfig) -> GateResult:
        """I_T(v) for a region of the newest frame, with every reason it fails."""
        res = GateResult(region_id=region_id, frames_window=len(self.frames))
        current = self.frames[-1].regions.get(region_id)
        if current is None:
            res.failures.append(Failure("unvalidated", f"region {region_id} is not in the current frame"))
            return res
        name = CLASS_NAMES[current.cls] if 0 <= current.cls < len(CLASS_NAMES) else str(current.cls)
        label = f"region {region_id} ({name})"
        seen = [(f, f.regions[region_id]) for f in self.frames if region_id in f.regions]
        res.frames_present = len(seen)
        if any(obs.hazard is None for _, obs in seen):
            missing = [f.frame_id for f, obs in seen if obs.hazard is None]
            res.failures.append(Failure("no_verdict", f"{label}: no verdict from the reasoner in frame(s) {missing}"))
            return res
        hazards = [(obs.hazard, f.frame_id) for f, obs in seen]
        res.max_hazard = max(h for h, _ in hazards)
        res.mean_safe = sum(obs.safe for _, obs in seen) / len(seen)
        bad = [(h, fid, obs) for (h, fid), (_, obs) in zip(hazards, seen, strict=True) if h >= mission.hazard_threshold]
        if bad:
            h, fid, obs = max(bad, key=lambda b: (b[0], b[1]))
            own = obs.hazard_raw is not None and abs(obs.hazard_raw - h) >= 5e-3
            extra = [f"{len(bad)} of {len(seen)} frames"] if len(bad) > 1 else []
            if own:
                extra.append(f"{obs.hazard_raw:.2f} with the proximity hazards, which are checked at pixel level")
            res.failures.append(Failure(
                "hazardous",
                f"{label}: {'own ' if own else ''}P(hazard) {h:.2f} >= {mission.hazard_threshold:.2f} in frame {fid}"
                + (f" ({'; '.join(extra)})" if extra else ""),
            ))
        if current.landable < mission.min_landable:
            res.failures.append(Failure(
                "not_landable", f"{label}: P(landable) {current.landable:.2f} < {mission.min_landable:.2f}"))
        if current.safe < mission.min_safe:
            res.failures.append(Failure("not_safe", f"{label}: P(safe) {current.safe:.2f} < {mission.min_safe:.2f}"))
        need = math.ceil(self.cfg.min_presence * len(self.frames) - 1e-9)
        if len(seen) < need:
            res.failures.append(Failure(
                "unvalidated", f"{label}: tracked in {len(seen)} of {len(self.frames)} window frames (need {need})"))
        jitter = self._jitter(seen, label)
        if jitter is not None:
            res.failures.append(jitter)
        return res

    def _jitter(self, seen: list[tuple[FrameObs, RegionObs]], label: str) -> Failure | None:
        cfg = self.jitter_cfg
        worst: tuple[float, str] | None = None
        for (fa, a), (fb, b) in zip(seen, seen[1:], strict=False):
            if cfg.skip_clipped and (a.clipped or b.clipped):
                continue
            ex, ey = self.ego_shift(fa, fb)
            shift = math.hypot(b.ground_m[0] - a.ground_m[0] - ex, b.ground_m[1] - a.ground_m[1] - ey)
            d_eq = 2.0 * math.sqrt(max(0.5 * (a.area_m2 + b.area_m2), 0.0) / math.pi)
            allowed = max(cfg.min_shift_m, cfg.centroid_frac * d_eq + cfg.centroid_alt_frac * fb.altitude_m)
            if shift > allowed:
                ratio = shift / allowed
                text = (f"{label}: centroid moved {shift:.1f} m between frames {fa.frame_id} and {fb.frame_id}"
                        f" (allowed {allowed:.1f} m)")
                if worst is None or ratio > worst[0]:
                    worst = (ratio, text)
            big = max(a.area_m2, b.area_m2)
            change = abs(a.area_m2 - b.area_m2) / big if big > 0 else 0.0
            if change > cfg.area_frac:
                ratio = change / cfg.area_frac if cfg.area_frac > 0 else math.inf
                text = (f"{label}: area changed {change:.0%} between frames {fa.frame_id} and {fb.frame_id}"
                        f" ({a.area_m2:.0f} -> {b.area_m2:.0f} m2, allowed {cfg.area_frac:.0%})")
                if worst is None or ratio > worst[0]:
                    worst = (ratio, text)
        return None if worst is None else Failure("jitter", worst[1])
