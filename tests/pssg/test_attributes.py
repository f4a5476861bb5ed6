"""Attributes: the documented formulas on regions of known geometry, texture and slope."""

from __future__ import annotations

import math

import numpy as np
import pytest
from nsl_pssg import PssgBuilder, PssgConfig, from_labels
from nsl_pssg.relations import sigmoid
from nsl_pssg.synthetic import default_intrinsics
from nsl_schemas.vocab import ATTRIBUTES

from .conftest import C, build, canvas, region_at

CFG = PssgConfig()


def test_every_region_has_every_attribute_as_a_probability():
    lab = canvas(80, 80, "grass")
    lab[10:30, 10:30] = C["car"]
    lab[50:60, 50:70] = C["water"]
    g, _ = build(lab, 0.1)
    for r in g.regions:
        assert tuple(r.attributes) == ATTRIBUTES
        assert all(0.0 <= p <= 1.0 for p in r.attributes.values())


@pytest.mark.parametrize("side_px", [20, 40, 62, 90])
def test_is_large_area_is_the_log_logistic_of_area(side_px):
    lab = canvas(100, 100, "unlabeled")
    lab[5:5 + side_px, 5:5 + side_px] = C["grass"]
    g, _ = build(lab, 0.1, work_scale=1)
    r = region_at(g, 6, 6)
    assert r.area_m2 == pytest.approx((side_px * 0.1) ** 2)
    mid = CFG.large_factor * math.pi * CFG.clearance_radius_m**2
    assert r.attributes["is_large_area"] == pytest.approx(float(sigmoid(math.log(r.area_m2 / mid) / CFG.large_log_scale)))


def test_is_large_area_is_one_half_at_the_midpoint_and_monotonic():
    areas = []
    for side in (10, 30, 43, 60, 80):
        lab = canvas(100, 100, "unlabeled")
        lab[:side, :side] = C["paved_area"]
        g, _ = build(lab, 0.1, work_scale=1)
        areas.append(region_at(g, 0, 0).attributes["is_large_area"])
    assert areas == sorted(areas)
    # 43 px = 4.3 m square = 18.5 m2, next to the midpoint 1.5 * pi * 2^2 = 18.85 m2.
    assert areas[2] == pytest.approx(0.5, abs=0.03)


def _shape_regularity(mask: np.ndarray) -> float:
    lab = canvas(*mask.shape, "unlabeled")
    lab[mask] = C["grass"]
    g, _ = build(lab, 0.1, work_scale=1)
    ys, xs = np.nonzero(mask)
    return region_at(g, int(ys[0]), int(xs[0])).attributes["is_regular_shape"]


def test_regular_shape_orders_square_disk_l_and_comb():
    n = 120
    square = np.zeros((n, n), bool)
    square[20:80, 20:80] = True
    yy, xx = np.mgrid[:n, :n]
    disk = (yy - 60) ** 2 + (xx - 60) ** 2 <= 40**2
    ell = np.zeros((n, n), bool)
    ell[10:110, 10:50] = True
    ell[70:110, 10:110] = True
    comb = np.zeros((n, n), bool)
    comb[10:20, 10:110] = True
    for x in range(10, 110, 8):
        comb[20:100, x:x + 3] = True
    s, d, l_, c = (_shape_regularity(m) for m in (square, disk, ell, comb))
    assert s > 0.9 and d > 0.75
    assert l_ < 0.5 and c < 0.05
    assert s > d > l_ > c


def test_walled_garden_is_not_accessible():
    lab = canvas(100, 100, "grass")
    lab[20:80, 20:80] = C["wall"]
    lab[23:77, 23:77] = C["dirt"]
    g, _ = build(lab, 0.1, work_scale=1)
    dirt, lawn = region_at(g, 50, 50), region_at(g, 0, 0)
    e = dirt.descriptors["hazard_enclosure"]
    assert e > 0.7  # the 3 px wall's posterior cells also hold grass and dirt
    assert dirt.attributes["is_accessible"] == pytest.approx(1.0 - float(sigmoid((e - CFG.access_e0) / CFG.access_scale)))
    assert dirt.attributes["is_accessible"] < 0.2
    assert lawn.attributes["is_accessible"] > 0.95


def test_stable_surface_follows_the_class_prior():
    lab = canvas(60, 60, "paved_area")
    lab[:, 30:] = C["water"]
    g, _ = build(lab, 0.1, work_scale=1)
    paved, water = region_at(g, 0, 0), region_at(g, 0, 59)
    for r in (paved, water):
        assert r.attributes["is_stable_surface"] == pytest.approx(float(np.dot(r.posterior, CFG.table("stable"))))
    assert paved.attributes["is_stable_surface"] > 0.98 and water.attributes["is_stable_surface"] < 0.01


def test_texture_from_rgb_separates_smooth_and_rough():
    lab = canvas(100, 200, "grass")
    rng = np.random.default_rng(0)
    rgb = np.full((100, 200, 3), 90, np.uint8)
    rgb[:, 100:] = rng.integers(0, 255, size=(100, 100, 3), dtype=np.uint8)
    lab[:, 100:] = C["grass"]
    lab[:, 99] = C["fence"]  # two lawns, split by a fence
    b = PssgBuilder(PssgConfig(work_scale=1))
    g = b.build(lab, from_labels(lab), 0.1, default_intrinsics(100, 200), rgb=rgb)
    smooth, rough = region_at(g, 50, 20), region_at(g, 50, 180)
    assert smooth.descriptors["grad_mean"] == pytest.approx(0.0, abs=1e-6)
    assert rough.descriptors["grad_mean"] > 20.0
    assert smooth.attributes["is_smooth_surface"] > 0.7 > 0.1 > rough.attributes["is_smooth_surface"]
    assert smooth.descriptors["intensity_std"] == pytest.approx(0.0, abs=1e-6)


def test_texture_without_rgb_uses_posterior_entropy():
    lab = canvas(64, 64, "grass")
    post = from_labels(lab)
    mixed = post.copy()
    mixed[:] = 0.0
    mixed[C["grass"]] = 0.5
    mixed[C["dirt"]] = 0.5
    k = default_intrinsics(64, 64)
    sure = PssgBuilder().build(lab, post, 0.1, k).regions[0]
    unsure = PssgBuilder().build(lab, mixed, 0.1, k).regions[0]
    assert unsure.descriptors["entropy"] == pytest.approx(math.log(2) / math.log(20))
    assert unsure.descriptors["texture"] == pytest.approx(CFG.entropy_weight * math.log(2) / math.log(20))
    assert unsure.attributes["is_smooth_surface"] < sure.attributes["is_smooth_surface"]


def test_slope_from_a_height_map():
    lab = canvas(80, 160, "grass")
    lab[:, 80] = C["fence"]
    gsd = 0.1
    z = np.zeros((80, 160), np.float32)
    z[:, 81:] = (np.arange(79, dtype=np.float32) * gsd * math.tan(math.radians(30)))[None, :]
    b = PssgBuilder(PssgConfig(work_scale=1))
    g = b.build(lab, from_labels(lab), gsd, default_intrinsics(80, 160), height_m=z)
    flat, slope = region_at(g, 40, 20), region_at(g, 40, 140)
    assert flat.descriptors["slope_deg"] == pytest.approx(0.0, abs=1e-6)
    assert slope.descriptors["slope_deg"] == pytest.approx(30.0, abs=1.0)
    assert flat.attributes["is_flat_surface"] > 0.8
    assert slope.attributes["is_flat_surface"] < 0.01


def test_descriptors_are_floats_with_the_documented_names():
    lab = canvas(60, 60, "grass")
    lab[20:30, 20:30] = C["person"]
    g, _ = build(lab, 0.1)
    names = {"solidity", "rectangularity", "compactness", "extent", "elongation", "perimeter_m",
             "inscribed_radius_m", "border_fraction", "entropy", "confidence", "texture", "flatness",
             "hazard_enclosure", "split", "speed_mps", "displacement_m"}
    for r in g.regions:
        assert set(r.descriptors) == names
        assert all(isinstance(v, float) and math.isfinite(v) for v in r.descriptors.values())
    person = region_at(g, 25, 25)
    assert person.descriptors["inscribed_radius_m"] == pytest.approx(0.5, abs=0.11)
    assert person.descriptors["solidity"] == pytest.approx(1.0)


@pytest.mark.parametrize("surface", ["paved_area", "dirt", "grass", "gravel"])
def test_every_landing_surface_can_pass_the_safe_gate(surface):
    """Roughness is image evidence, not the class: a smooth dirt or gravel field is not hazardous under
    the shipped rules and the safe mission's threshold (dirt's old 0.6 smooth prior alone gave 0.4)."""
    from nsl_ranker import RankerConfig
    from nsl_ranker.validation import observe
    from nsl_reasoner.bridge import Reasoner

    lab = canvas(120, 240, surface)
    rng = np.random.default_rng(1)
    rgb = np.full((120, 240, 3), 120, np.uint8)
    rgb[:, 120:] = rng.integers(0, 255, size=(120, 120, 3), dtype=np.uint8)  # the right half is rough
    lab[:, 118:122] = C["fence"]
    b = PssgBuilder(PssgConfig(work_scale=1))
    g = b.build(lab, from_labels(lab), 0.25, default_intrinsics(120, 240), rgb=rgb)
    assessment = Reasoner().assess(g)
    cfg = RankerConfig.default()
    obs = observe(assessment, cfg.hazard).regions  # own hazard: proximity proofs are checked by the ranker
    smooth, rough = region_at(g, 60, 30), region_at(g, 60, 210)
    limit = cfg.mission("safe").hazard_threshold
    assert obs[smooth.id].hazard < limit
    assert obs[rough.id].hazard >= limit
    verdict = {v.id: v for v in assessment.verdicts}[rough.id]
    assert "r_hazard_rough" in {r for p in verdict.hazard_proofs for r in p.rules}
