"""The columnar gate (`Window.gate_all`) against Eq. 1 written out region by region.

`reference_gate` is the plain per-region definition the ranker used before the gate was vectorised;
random windows (tracks that come and go, missing verdicts, clipped regions, camera motion, jitter,
area changes) must give the same failures, texts and numbers.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from nsl_ranker.config import JitterConfig, MissionConfig, RankerConfig, WindowConfig
from nsl_ranker.validation import Failure, FrameObs, GateResult, RegionObs, Window
from nsl_schemas.taxonomy import CLASS_NAMES


def reference_ego(window: Window, a: FrameObs, b: FrameObs) -> tuple[float, float]:
    ra, rb = a.regions, b.regions
    shifts = [(rb[i].ground_m[0] - o.ground_m[0], rb[i].ground_m[1] - o.ground_m[1])
              for i, o in ra.items() if i in rb and not o.clipped and not rb[i].clipped]
    if len(shifts) >= 3 and window.jitter_cfg.ego_motion:
        arr = np.asarray(shifts)
        return float(np.median(arr[:, 0])), float(np.median(arr[:, 1]))
    return 0.0, 0.0


def reference_gate(window: Window, region_id: int, mission: MissionConfig) -> GateResult:
    res = GateResult(region_id=region_id, frames_window=len(window.frames))
    current = window.frames[-1].get(region_id)
    name = CLASS_NAMES[current.cls]
    label = f"region {region_id} ({name})"
    seen = [(f, f.get(region_id)) for f in window.frames if region_id in f]
    res.frames_present = len(seen)
    if any(obs.hazard is None for _, obs in seen):
        missing = [f.frame_id for f, obs in seen if obs.hazard is None]
        res.failures.append(Failure("no_verdict", f"{label}: no verdict from the reasoner in frame(s) {missing}"))
        return res
    res.max_hazard = max(obs.hazard for _, obs in seen)
    res.mean_safe = sum(obs.safe for _, obs in seen) / len(seen)
    bad = [(obs.hazard, f.frame_id, obs) for f, obs in seen if obs.hazard >= mission.hazard_threshold]
    if bad:
        h, fid, obs = max(bad, key=lambda b: (b[0], b[1]))
        own = obs.hazard_raw is not None and abs(obs.hazard_raw - h) >= 5e-3
        extra = [f"{len(bad)} of {len(seen)} frames"] if len(bad) > 1 else []
        if own:
            extra.append(f"{obs.hazard_raw:.2f} with the proximity hazards, which are checked at pixel level")
        res.failures.append(Failure(
            "hazardous", f"{label}: {'own ' if own else ''}P(hazard) {h:.2f} >= {mission.hazard_threshold:.2f} "
                         f"in frame {fid}" + (f" ({'; '.join(extra)})" if extra else "")))
    if current.landable < mission.min_landable:
        res.failures.append(Failure("not_landable", f"{label}: P(landable) {current.landable:.2f} < "
                                                    f"{mission.min_landable:.2f}"))
    if current.safe < mission.min_safe:
        res.failures.append(Failure("not_safe", f"{label}: P(safe) {current.safe:.2f} < {mission.min_safe:.2f}"))
    need = math.ceil(window.cfg.min_presence * len(window.frames) - 1e-9)
    if len(seen) < need:
        res.failures.append(Failure("unvalidated", f"{label}: tracked in {len(seen)} of {len(window.frames)} "
                                                   f"window frames (need {need})"))
    cfg = window.jitter_cfg
    worst = None
    for (fa, a), (fb, b) in zip(seen, seen[1:], strict=False):
        if cfg.skip_clipped and (a.clipped or b.clipped):
            continue
        ex, ey = reference_ego(window, fa, fb)
        shift = math.hypot(b.ground_m[0] - a.ground_m[0] - ex, b.ground_m[1] - a.ground_m[1] - ey)
        d_eq = 2.0 * math.sqrt(max(0.5 * (a.area_m2 + b.area_m2), 0.0) / math.pi)
        allowed = max(cfg.min_shift_m, cfg.centroid_frac * d_eq + cfg.centroid_alt_frac * fb.altitude_m)
        if shift > allowed and (worst is None or shift / allowed > worst[0]):
            worst = (shift / allowed, f"{label}: centroid moved {shift:.1f} m between frames {fa.frame_id} and "
                                      f"{fb.frame_id} (allowed {allowed:.1f} m)")
        big = max(a.area_m2, b.area_m2)
        change = abs(a.area_m2 - b.area_m2) / big if big > 0 else 0.0
        if change > cfg.area_frac:
            ratio = change / cfg.area_frac if cfg.area_frac > 0 else math.inf
            if worst is None or ratio > worst[0]:
                worst = (ratio, f"{label}: area changed {change:.0%} between frames {fa.frame_id} and {fb.frame_id}"
                                f" ({a.area_m2:.0f} -> {b.area_m2:.0f} m2, allowed {cfg.area_frac:.0%})")
    if worst is not None:
        res.failures.append(Failure("jitter", worst[1]))
    return res


def random_window(rng: np.random.Generator, window: Window, n_tracks: int, frames: int) -> None:
    base = {i: (rng.uniform(-20, 20), rng.uniform(-15, 15), rng.uniform(2, 300)) for i in range(1, n_tracks + 1)}
    cls = {i: int(rng.integers(0, len(CLASS_NAMES))) for i in base}
    drift = rng.normal(0, 1.0, size=2)
    for t in range(frames):
        regions = []
        for i, (x, y, area) in base.items():
            if rng.random() < 0.2 and t < frames - 1:
                continue  # the track drops out of this frame
            no_verdict = rng.random() < 0.03
            hazard = None if no_verdict else float(rng.choice([rng.uniform(0, 0.3), rng.uniform(0.2, 0.5), 0.3]))
            raw = None if no_verdict else (hazard + float(rng.choice([0.0, 0.002, rng.uniform(0, 0.5)])))
            landable = None if no_verdict else float(rng.uniform(0.3, 1.0))
            safe = None if no_verdict else float(rng.uniform(0.3, 1.0))
            jitter = rng.normal(0, rng.choice([0.05, 2.0]), size=2)
            regions.append(RegionObs(
                id=i, cls=cls[i], hazard=hazard, safe=safe, landable=landable, hazard_raw=raw,
                area_m2=float(area * rng.choice([1.0, rng.uniform(0.5, 1.5)])),
                ground_m=(x + drift[0] * t + jitter[0], y + drift[1] * t + jitter[1]), clipped=bool(rng.random() < 0.15)))
        rng.shuffle(regions)
        window.push(FrameObs.from_regions(100 + 3 * t, (t + 1) * 200_000_000, float(rng.uniform(10, 40)), regions))


@pytest.mark.parametrize("seed", range(40))
def test_gate_all_matches_the_per_region_definition(seed):
    rng = np.random.default_rng(seed)
    base = RankerConfig.default()
    jitter = JitterConfig(ego_motion=bool(seed % 3), skip_clipped=bool(seed % 2), area_frac=[0.35, 0.0, 0.1][seed % 3])
    window = Window(WindowConfig(frames=5, min_presence=[0.6, 1.0, 0.0][seed % 3]), jitter)
    random_window(rng, window, n_tracks=int(rng.integers(1, 40)), frames=int(rng.integers(1, 8)))
    mission = base.mission(["safe", "emergency", "rescue"][seed % 3])
    got = window.gate_all(mission)
    assert list(got) == window.frames[-1].ids.tolist()
    for rid, res in got.items():
        ref = reference_gate(window, rid, mission)
        assert [(f.kind, f.text) for f in res.failures] == [(f.kind, f.text) for f in ref.failures], rid
        assert (res.frames_present, res.frames_window) == (ref.frames_present, ref.frames_window)
        assert res.max_hazard == pytest.approx(ref.max_hazard, abs=1e-12)
        assert res.mean_safe == pytest.approx(ref.mean_safe, abs=1e-12)
        assert window.gate(rid, mission).failures == res.failures
    assert window.gate(10_000, mission).failures[0].kind == "unvalidated"
