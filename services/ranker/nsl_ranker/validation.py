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


class FrameObs:
    """One frame's regions as columns (index = the graph's region order); `get` gives a RegionObs.

    Columns: ids, cls (int64); hazard, safe, landable, hazard_raw (float64, NaN: no verdict);
    area_m2, gx, gy (ground centroid, m); clipped (bool). `sources` / `discharged`: only the
    regions with discharged proofs. The gate reads the columns; reasons read single regions.
    """

    COLUMNS = ("ids", "cls", "hazard", "safe", "landable", "hazard_raw", "area_m2", "gx", "gy", "clipped")
    __slots__ = ("frame_id", "stamp_ns", "altitude_m", *COLUMNS, "sources", "discharged", "_row", "_cache")

    def __init__(self, frame_id: int, stamp_ns: int, altitude_m: float, columns: dict[str, np.ndarray],
                 sources: dict[int, tuple[HazardSource, ...]] | None = None,
                 discharged: dict[int, tuple[str, ...]] | None = None) -> None:
        self.frame_id, self.stamp_ns, self.altitude_m = frame_id, stamp_ns, altitude_m
        for name in self.COLUMNS:
            setattr(self, name, columns[name])
        self.sources = sources or {}
        self.discharged = discharged or {}
        self._row = {rid: i for i, rid in enumerate(self.ids.tolist())}
        self._cache: dict[int, RegionObs] = {}

    @classmethod
    def from_regions(cls, frame_id: int, stamp_ns: int, altitude_m: float, regions: list[RegionObs]) -> FrameObs:
        """Build from per-region observations (tests, replays)."""
        def col(get, dtype):
            return np.asarray([get(r) for r in regions], dtype=dtype).reshape(len(regions))
        nan = float("nan")
        columns = {
            "ids": col(lambda r: r.id, np.int64), "cls": col(lambda r: r.cls, np.int64),
            "hazard": col(lambda r: nan if r.hazard is None else r.hazard, np.float64),
            "safe": col(lambda r: nan if r.safe is None else r.safe, np.float64),
            "landable": col(lambda r: nan if r.landable is None else r.landable, np.float64),
            "hazard_raw": col(lambda r: nan if r.hazard_raw is None else r.hazard_raw, np.float64),
            "area_m2": col(lambda r: r.area_m2, np.float64), "gx": col(lambda r: r.ground_m[0], np.float64),
            "gy": col(lambda r: r.ground_m[1], np.float64), "clipped": col(lambda r: r.clipped, bool),
        }
        return cls(frame_id, stamp_ns, altitude_m, columns,
                   {r.id: r.sources for r in regions if r.sources}, {r.id: r.discharged for r in regions if r.discharged})

    def __len__(self) -> int:
        return len(self._row)

    def __contains__(self, region_id: int) -> bool:
        return region_id in self._row

    def get(self, region_id: int) -> RegionObs | None:
        """The region's observation in this frame, or None when it is not in the frame."""
        obs = self._cache.get(region_id)
        if obs is None:
            i = self._row.get(region_id)
            if i is None:
                return None

            def opt(a: np.ndarray) -> float | None:
                v = float(a[i])
                return None if math.isnan(v) else v

            obs = RegionObs(id=region_id, cls=int(self.cls[i]), hazard=opt(self.hazard), safe=opt(self.safe),
                            landable=opt(self.landable), hazard_raw=opt(self.hazard_raw),
                            area_m2=float(self.area_m2[i]), ground_m=(float(self.gx[i]), float(self.gy[i])),
                            clipped=bool(self.clipped[i]), sources=self.sources.get(region_id, ()),
                            discharged=self.discharged.get(region_id, ()))
            self._cache[region_id] = obs
        return obs

    @property
    def regions(self) -> dict[int, RegionObs]:
        """Every region's observation by id (builds them all: for tools and tests, not the per-frame path)."""
        return {rid: self.get(rid) for rid in self._row}

    def localised(self, region_id: int) -> bool:
        return bool(self.discharged.get(region_id))


@dataclass(slots=True)
class Failure:
    # Not frozen: a frozen dataclass's __init__ costs ~1 us more per object, and a frame makes one
    # or more per rejected region (hundreds).
    kind: str  # one of KINDS
    text: str


@dataclass(slots=True)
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
    regions = graph.regions
    n = len(regions)
    nan = float("nan")
    hazard, safe, landable, raw = [nan] * n, [nan] * n, [nan] * n, [nan] * n
    sources: dict[int, tuple[HazardSource, ...]] = {}
    discharged: dict[int, tuple[str, ...]] = {}
    localised = hazard_cfg.scope == "localised"
    for i, r in enumerate(regions):
        v = verdicts.get(r.id)
        if v is None:
            continue
        raw[i] = hazard[i] = float(v.hazard)
        landable[i], safe[i] = float(v.landable), float(v.safe)
        if localised and v.hazard_proofs:
            loc = localise(v, hazard_cfg.proximity_rules, hazard_cfg.proximity_relations, hazard_cfg.geometric_rules)
            if loc.discharged:
                hazard[i] = loc.residual
                if loc.sources:
                    sources[r.id] = loc.sources
                discharged[r.id] = tuple(dict.fromkeys(x for p in loc.discharged for x in p.rules if x.startswith("r_")))
                safe[i] = landable[i] * (1.0 - loc.residual)
    cen = np.asarray([r.centroid_px for r in regions], dtype=np.float64).reshape(n, 2)
    box = np.asarray([r.bbox_px for r in regions], dtype=np.float64).reshape(n, 4)
    columns = {
        "ids": np.asarray([r.id for r in regions], dtype=np.int64).reshape(n),
        "cls": np.asarray([r.cls for r in regions], dtype=np.int64).reshape(n),
        "hazard": np.asarray(hazard), "safe": np.asarray(safe), "landable": np.asarray(landable),
        "hazard_raw": np.asarray(raw), "area_m2": np.asarray([float(r.area_m2) for r in regions]).reshape(n),
        "gx": (cen[:, 0] - nx) * gsd, "gy": (cen[:, 1] - ny) * gsd,
        "clipped": (box[:, 0] <= 0) | (box[:, 1] <= 0) | (box[:, 2] >= w) | (box[:, 3] >= h),
    }
    altitude = graph.altitude_m if graph.altitude_m else gsd * intr.fx
    return FrameObs(assessment.frame_id, assessment.stamp_ns, altitude, columns, sources, discharged)


@dataclass
class _WorstJitter:
    """Per region of the newest frame, the worst jitter found so far (arrays over its regions).

    kind 0: centroid shift (value in m), 1: area change (value a fraction); ta, tb: window
    indices of the pair; allowed: the allowance the value exceeded; ratio = value / allowed.
    """

    ratio: np.ndarray
    kind: np.ndarray
    ta: np.ndarray
    tb: np.ndarray
    value: np.ndarray
    allowed: np.ndarray

    @classmethod
    def empty(cls, n: int) -> _WorstJitter:
        z = np.zeros(n, np.int64)
        return cls(np.full(n, -np.inf), z.copy(), z.copy(), z.copy(), np.zeros(n), np.zeros(n))

    @property
    def failed(self) -> np.ndarray:
        return self.ratio > -np.inf

    def offer(self, j: np.ndarray, hit: np.ndarray, ratio: np.ndarray, kind: int, ta: np.ndarray, tb: int,
              value: np.ndarray, allowed: np.ndarray) -> None:
        """Keep pair (ta, tb) for regions j where it failed (`hit`) and beats the worst so far."""
        up = hit & (ratio > self.ratio[j])
        if up.any():
            jj = j[up]
            self.ratio[jj], self.kind[jj], self.ta[jj], self.tb[jj] = ratio[up], kind, ta[up], tb
            self.value[jj], self.allowed[jj] = value[up], allowed[up]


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
            _, ia, ib = np.intersect1d(a.ids, b.ids, return_indices=True)
            ok = ~(a.clipped[ia] | b.clipped[ib])
            ia, ib = ia[ok], ib[ok]
            if ia.size >= 3 and self.jitter_cfg.ego_motion:
                self._ego[key] = (float(np.median(b.gx[ib] - a.gx[ia])), float(np.median(b.gy[ib] - a.gy[ia])))
            else:
                self._ego[key] = (0.0, 0.0)
        return self._ego[key]

    def gate(self, region_id: int, mission: MissionConfig) -> GateResult:
        """I_T(v) for a region of the newest frame, with every reason it fails."""
        if not self.frames or region_id not in self.frames[-1]:
            res = GateResult(region_id=region_id, frames_window=len(self.frames))
            res.failures.append(Failure("unvalidated", f"region {region_id} is not in the current frame"))
            return res
        return self.gate_all(mission)[region_id]

    def gate_all(self, mission: MissionConfig) -> dict[int, GateResult]:
        """I_T(v) for every region of the newest frame (its order), with every reason each fails.

        The checks run over the window as (T, N) columns; only failing regions get Python work (texts).
        `gate` for a single region computes them all too: call this once per frame.
        """
        frames = list(self.frames)
        if not frames:
            return {}
        cur = frames[-1]
        ids = cur.ids
        n, t_len = ids.size, len(frames)
        # (T, N) columns aligned to the current frame's regions; `present`: the region is in frame t.
        present = np.zeros((t_len, n), bool)
        cols = {k: np.full((t_len, n), np.nan) for k in ("hazard", "safe", "hazard_raw", "area_m2", "gx", "gy")}
        clipped = np.zeros((t_len, n), bool)
        for t, f in enumerate(frames):
            if f is cur:
                sel, rows = np.ones(n, bool), np.arange(n)
            else:
                _, sel_idx, rows = np.intersect1d(ids, f.ids, return_indices=True)
                sel = np.zeros(n, bool)
                sel[sel_idx] = True
                order = np.argsort(sel_idx)
                rows = rows[order]
            present[t, sel] = True
            for k, a in cols.items():
                a[t, sel] = getattr(f, k)[rows]
            clipped[t, sel] = f.clipped[rows]
        hz = cols["hazard"]
        seen = present.sum(axis=0)
        no_verdict = (present & np.isnan(hz)).any(axis=0)
        hz0 = np.where(present, hz, -np.inf)
        max_hazard = hz0.max(axis=0)
        mean_safe = np.where(present, cols["safe"], 0.0).sum(axis=0) / np.maximum(seen, 1)
        bad = present & (hz0 >= mission.hazard_threshold)
        n_bad = bad.sum(axis=0)
        not_landable = cur.landable < mission.min_landable
        not_safe = cur.safe < mission.min_safe
        need = math.ceil(self.cfg.min_presence * t_len - 1e-9)
        unvalidated = seen < need
        jit = self._jitter_all(frames, present, cols, clipped)
        jitter_failed = jit.failed
        fails = no_verdict | (n_bad > 0) | not_landable | not_safe | unvalidated | jitter_failed

        out: dict[int, GateResult] = {}
        max_l, mean_l, seen_l = max_hazard.tolist(), mean_safe.tolist(), seen.tolist()
        fails_l, nv_l = fails.tolist(), no_verdict.tolist()
        fail_rows = np.flatnonzero(fails)
        # Python lists for the text loop (numpy scalars are slow one by one).
        hz_t, raw_t, bad_t = hz.T.tolist(), cols["hazard_raw"].T.tolist(), bad.T.tolist()
        nb_l, nl_l, ns_l, uv_l, jf_l = n_bad.tolist(), not_landable.tolist(), not_safe.tolist(), \
            unvalidated.tolist(), jitter_failed.tolist()
        land_l, safe_l, cls_l = cur.landable.tolist(), cur.safe.tolist(), cur.cls.tolist()
        fids = [f.frame_id for f in frames]
        ids_l = ids.tolist()
        for j, rid in enumerate(ids_l):
            res = GateResult(region_id=rid, frames_window=t_len, frames_present=seen_l[j])
            out[rid] = res
            if not fails_l[j]:
                res.max_hazard, res.mean_safe = max_l[j], mean_l[j]
        for j in fail_rows.tolist():
            rid = ids_l[j]
            res = out[rid]
            c = cls_l[j]
            label = f"region {rid} ({CLASS_NAMES[c] if 0 <= c < len(CLASS_NAMES) else c})"
            if nv_l[j]:
                missing = [fids[t] for t, v in enumerate(hz_t[j]) if present[t, j] and math.isnan(v)]
                res.failures.append(Failure("no_verdict", f"{label}: no verdict from the reasoner in frame(s) {missing}"))
                continue
            res.max_hazard, res.mean_safe = max_l[j], mean_l[j]
            if nb_l[j]:
                res.failures.append(self._hazardous(fids, bad_t[j], hz_t[j], raw_t[j], seen_l[j], label, mission))
            if nl_l[j]:
                res.failures.append(Failure(
                    "not_landable", f"{label}: P(landable) {land_l[j]:.2f} < {mission.min_landable:.2f}"))
            if ns_l[j]:
                res.failures.append(Failure("not_safe", f"{label}: P(safe) {safe_l[j]:.2f} < {mission.min_safe:.2f}"))
            if uv_l[j]:
                res.failures.append(Failure(
                    "unvalidated", f"{label}: tracked in {seen_l[j]} of {t_len} window frames (need {need})"))
            if jf_l[j]:
                res.failures.append(self._jitter_text(frames, jit, j, cols, label))
        return out

    @staticmethod
    def _hazardous(fids: list[int], bad: list[bool], hz: list[float], raw: list[float], seen: int,
                   label: str, mission: MissionConfig) -> Failure:
        # The worst frame: highest P(hazard), the latest frame id among equals.
        h, fid, t = max((hz[t], fids[t], t) for t, b in enumerate(bad) if b)
        r = raw[t]
        own = not math.isnan(r) and abs(r - h) >= 5e-3
        k = sum(bad)
        extra = [f"{k} of {seen} frames"] if k > 1 else []
        if own:
            extra.append(f"{r:.2f} with the proximity hazards, which are checked at pixel level")
        return Failure(
            "hazardous",
            f"{label}: {'own ' if own else ''}P(hazard) {h:.2f} >= {mission.hazard_threshold:.2f} in frame {fid}"
            + (f" ({'; '.join(extra)})" if extra else ""),
        )

    def _jitter_all(self, frames: list[FrameObs], present: np.ndarray, cols: dict[str, np.ndarray],
                    clipped: np.ndarray) -> _WorstJitter:
        """Per region the worst jitter over consecutive appearances.

        Ratios to the allowance decide the worst; among equal ratios the earliest pair (and the
        shift before the area) wins.
        """
        cfg = self.jitter_cfg
        t_len, n = present.shape
        worst = _WorstJitter.empty(n)
        last = np.full(n, -1, np.int64)
        gx, gy, area = cols["gx"], cols["gy"], cols["area_m2"]
        cols_idx = np.arange(n)
        for t in range(t_len):
            now = present[t]
            pair = now & (last >= 0)
            if pair.any():
                j = cols_idx[pair]
                a = last[j]
                if cfg.skip_clipped:
                    ok = ~(clipped[a, j] | clipped[t, j])
                    j, a = j[ok], a[ok]
                if j.size:
                    ex, ey = np.zeros(j.size), np.zeros(j.size)
                    for t0 in np.unique(a).tolist():
                        e = self.ego_shift(frames[t0], frames[t])
                        m = a == t0
                        ex[m], ey[m] = e
                    shift = np.hypot(gx[t, j] - gx[a, j] - ex, gy[t, j] - gy[a, j] - ey)
                    aa, ab = area[a, j], area[t, j]
                    d_eq = 2.0 * np.sqrt(np.maximum(0.5 * (aa + ab), 0.0) / math.pi)
                    allowed = np.maximum(cfg.min_shift_m, cfg.centroid_frac * d_eq
                                         + cfg.centroid_alt_frac * frames[t].altitude_m)
                    with np.errstate(divide="ignore", invalid="ignore"):
                        worst.offer(j, shift > allowed, shift / allowed, 0, a, t, shift, allowed)
                        big = np.maximum(aa, ab)
                        change = np.where(big > 0, np.abs(aa - ab) / np.where(big > 0, big, 1.0), 0.0)
                        ratio = change / cfg.area_frac if cfg.area_frac > 0 else np.full(j.size, math.inf)
                        worst.offer(j, change > cfg.area_frac, ratio, 1, a, t, change, np.full(j.size, cfg.area_frac))
            last[now] = t
        return worst

    @staticmethod
    def _jitter_text(frames: list[FrameObs], jit: _WorstJitter, j: int, cols: dict[str, np.ndarray],
                     label: str) -> Failure:
        ta, tb = int(jit.ta[j]), int(jit.tb[j])
        fa, fb = frames[ta], frames[tb]
        if jit.kind[j] == 0:
            text = (f"{label}: centroid moved {jit.value[j]:.1f} m between frames {fa.frame_id} and {fb.frame_id}"
                    f" (allowed {jit.allowed[j]:.1f} m)")
        else:
            a_m2, b_m2 = cols["area_m2"][ta, j], cols["area_m2"][tb, j]
            text = (f"{label}: area changed {jit.value[j]:.0%} between frames {fa.frame_id} and {fb.frame_id}"
                    f" ({a_m2:.0f} -> {b_m2:.0f} m2, allowed {jit.allowed[j]:.0%})")
        return Failure("jitter", text)
