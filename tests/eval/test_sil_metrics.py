"""The per-method failure counts on constructed cases: touchdown within 2 m of a person or dog
(near_living) and relief inside the touchdown disk (terrain)."""

from __future__ import annotations

import numpy as np
import pytest
from nsl_eval.metrics import GroundTruth, score_run, summarize

H, W = 40, 60
GSD = 0.1  # m / px on the constructed ground


def _ground(living_px=(), relief_px=()) -> GroundTruth:
    """Level ground at GSD m/px (x east, y south); people / dogs and relief at the given (x, y) px."""
    yy, xx = np.mgrid[:H, :W].astype(np.float32)
    gxy = np.stack([xx * GSD, -yy * GSD], axis=2)
    living = np.zeros((H, W), bool)
    relief = np.zeros((H, W), bool)
    for x, y in living_px:
        living[y, x] = True
    for x, y in relief_px:
        relief[y, x] = True
    return GroundTruth(gxy, living, relief)


SAFE = np.ones((H, W), bool)
NO_BOUNDARY = np.zeros((H, W), bool)


@pytest.mark.parametrize(("living", "relief", "touch", "near", "terrain"), [
    ([(30, 20)], [], (30.0, 5.0), True, False),        # 1.5 m from a person
    ([(30, 20)], [], (30.0, 0.0), True, False),        # exactly 2.0 m: within
    ([(30, 20)], [], (8.0, 20.0), False, False),       # 2.2 m: clear
    ([(30, 20)], [], (30.0, 20.0), True, False),       # on the person
    ([], [(5, 5)], (6.0, 6.0), False, True),           # a step 0.14 m away, inside the disk
    ([], [(5, 5)], (26.0, 5.0), False, False),         # the step 2.1 m away: outside the disk
    ([], [(5, 5)], (40.0, 30.0), False, False),        # relief far away
    ([(30, 20)], [(31, 21)], (30.4, 20.4), True, True),  # both at once
])
def test_counts_on_constructed_ground(living, relief, touch, near, terrain) -> None:
    o = score_run("m", 0, 0, "f", touch, SAFE, NO_BOUNDARY, _ground(living, relief))
    assert o.land and o.safe  # the safe mask knows nothing of either: these are separate counts
    assert o.near_living is near
    assert o.terrain is terrain


def test_limit_is_inclusive_at_2_m() -> None:
    g = _ground(living_px=[(30, 20)])
    assert score_run("m", 0, 0, "f", (30.0, 0.0), SAFE, NO_BOUNDARY, g).near_living  # exactly 2.0 m
    assert not score_run("m", 0, 0, "f", (8.0, 20.0), SAFE, NO_BOUNDARY, g).near_living  # 2.2 m


def test_distance_is_on_the_ground_not_in_pixels() -> None:
    # The same 15 px are 3 m where the ground is twice as far per pixel (an oblique view, a low roof).
    g = _ground(living_px=[(30, 20)])
    gxy = g.ground_xy.copy()
    gxy *= 2.0
    far = GroundTruth(gxy, g.living, g.not_flat)
    assert score_run("m", 0, 0, "f", (30.0, 5.0), SAFE, NO_BOUNDARY, g).near_living
    assert not score_run("m", 0, 0, "f", (30.0, 5.0), SAFE, NO_BOUNDARY, far).near_living


def test_no_landing_and_no_ground_truth() -> None:
    g = _ground(living_px=[(30, 20)])
    o = score_run("m", 0, 0, "f", None, SAFE, NO_BOUNDARY, g)
    assert o.near_living is None and o.terrain is None and not o.land
    o = score_run("m", 0, 0, "f", (30.0, 20.0), SAFE, NO_BOUNDARY)
    assert o.near_living is None and o.terrain is None
    assert summarize([o])["m"]["near_living_runs"] is None  # not measured, not zero


def test_summary_counts_per_method() -> None:
    g = _ground(living_px=[(30, 20)], relief_px=[(5, 5)])
    outs = [
        score_run("a", 0, 0, "f", (30.0, 21.0), SAFE, NO_BOUNDARY, g),  # near a person
        score_run("a", 1, 0, "f", (5.0, 6.0), SAFE, NO_BOUNDARY, g),    # on a step
        score_run("a", 2, 0, "f", (50.0, 35.0), SAFE, NO_BOUNDARY, g),  # clear
        score_run("a", 3, 0, "f", None, SAFE, NO_BOUNDARY, g),          # declined
        score_run("b", 0, 0, "f", (50.0, 35.0), SAFE, NO_BOUNDARY, g),
    ]
    s = summarize(outs)
    assert (s["a"]["near_living_runs"], s["a"]["terrain_runs"]) == (1, 1)
    assert (s["b"]["near_living_runs"], s["b"]["terrain_runs"]) == (0, 0)
    assert outs[0].to_json()["near_living"] is True and outs[2].to_json()["terrain"] is False


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"ground_xy": np.zeros((H, W))}, "ground_xy"),
    ({"living": np.zeros((H, W), np.uint8)}, "living"),
    ({"not_flat": np.zeros((H + 1, W), bool)}, "not_flat"),
])
def test_bad_ground_truth(kwargs, match) -> None:
    base = {"ground_xy": np.zeros((H, W, 2), np.float32), "living": np.zeros((H, W), bool),
            "not_flat": np.zeros((H, W), bool)}
    with pytest.raises(ValueError, match=match):
        GroundTruth(**{**base, **kwargs})


def test_sil_document_counts_and_relief_cue_through_the_cache(tmp_path) -> None:
    # A construction site (val 4: heaps and pits) with ground-truth perception, rendered once into
    # the cache and read back: the counts are measured for every method, the relief cue is the
    # simulator's, and the cached heights give the same document as the fresh render.
    from nsl_eval.sil import SilConfig, deterministic_part, evaluate

    cfg = SilConfig(suite="val", scenarios=(4,), runs=1, perception="gt", methods=("neurosymland", "flow"),
                    workers=1, cache_dir=str(tmp_path))
    fresh = evaluate(cfg)
    cached = evaluate(cfg)
    assert deterministic_part(fresh) == deterministic_part(cached)
    assert fresh["relief_cue"].startswith("simulator")
    for m in ("neurosymland", "flow"):
        s = fresh["methods"][m]
        assert isinstance(s["near_living_runs"], int) and isinstance(s["terrain_runs"], int)
        run = fresh["per_scenario"][0]["runs"][m][0]
        assert isinstance(run["terrain"], bool) and isinstance(run["near_living"], bool) if run["land"] \
            else run["terrain"] is None
    assert evaluate(SilConfig(**{**cfg.__dict__, "relief": False}))["relief_cue"] == "none"
