"""Regions: exact components, areas, boxes and centroids on hand-built maps, plus degenerate inputs."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from nsl_pssg import PssgBuilder, PssgConfig, from_labels
from nsl_pssg.regions import connected_components, downsample_labels, extract_regions
from nsl_pssg.synthetic import default_intrinsics, grid_scene
from nsl_schemas.taxonomy import CLASS_ID, NUM_CLASSES

from .conftest import C, build, canvas, frame_map, region_at


@pytest.mark.parametrize("scale", [1, 2])
def test_two_rectangles_exact(scale):
    lab = canvas(100, 100, "grass")
    lab[40:50, 60:70] = C["person"]
    g, _ = build(lab, 0.1, work_scale=scale)
    assert len(g.regions) == 2
    grass, person = region_at(g, 0, 0), region_at(g, 45, 65)
    assert (grass.cls, person.cls) == (C["grass"], C["person"])
    assert grass.area_m2 == pytest.approx(99.0)
    assert person.area_m2 == pytest.approx(1.0)
    assert person.bbox_px == (60, 40, 70, 50)
    assert grass.bbox_px == (0, 0, 100, 100)
    assert person.centroid_px == pytest.approx((64.5, 44.5))
    assert person.posterior[C["person"]] > 0.98
    assert grass.posterior[C["grass"]] > 0.98
    assert sum(person.posterior) == pytest.approx(1.0)
    # The message carries the work grid (the frame map would repeat each cell scale x scale times).
    assert g.region_map.shape == (100 // scale, 100 // scale) and g.region_map.dtype == np.uint16
    assert set(np.unique(g.region_map).tolist()) == {1, 2}
    assert np.array_equal(frame_map(g), np.where(lab == C["person"], 2, 1))


def test_frame_map_resolution_on_request_and_when_the_grid_does_not_tile_the_frame():
    lab = canvas(100, 100, "grass")
    lab[40:50, 60:70] = C["person"]
    g, _ = build(lab, 0.1, work_scale=2, map_resolution="frame")
    assert g.region_map.shape == lab.shape
    odd = canvas(101, 100, "grass")
    g, _ = build(odd, 0.1, work_scale=2)
    assert g.region_map.shape == odd.shape
    with pytest.raises(ValueError, match="map_resolution"):
        PssgConfig(map_resolution="half")


def test_region_map_indexes_the_region_list():
    lab = grid_scene(40, size=(120, 160), seed=3, background="grass")
    g, _ = build(lab, 0.1, work_scale=1, split_area_m2=1e9, min_area_m2=0.0, min_area_m2_hazard=0.0,
                 min_area_m2_dynamic=0.0)
    cls = np.array([r.cls for r in g.regions])
    assert np.array_equal(cls[g.region_map.astype(int) - 1], lab)
    areas = np.bincount(g.region_map.ravel(), minlength=len(g.regions) + 1)[1:] * 0.01
    assert np.allclose(areas, [r.area_m2 for r in g.regions])


def test_one_class_everywhere_is_one_region():
    g, _ = build(canvas(60, 80, "water"), 0.1)
    assert len(g.regions) == 1
    r = g.regions[0]
    assert r.cls == C["water"] and r.area_m2 == pytest.approx(48.0) and r.bbox_px == (0, 0, 80, 60)
    assert g.relations == []
    assert r.attributes["is_accessible"] > 0.99
    assert r.descriptors["border_fraction"] == pytest.approx(1.0)


def test_one_landable_class_everywhere_is_tiled():
    g, b = build(canvas(480, 640, "grass"), 0.1, work_scale=1)
    # 64 m x 48 m = 3072 m2 > split_area_m2: a 10 m grid from the image origin gives 7 x 5 cells
    # (the last column 4 m, the last row 8 m wide: not slivers).
    assert len(g.regions) == 35
    assert all(r.cls == C["grass"] and r.descriptors["split"] == 1.0 for r in g.regions)
    assert sum(r.area_m2 for r in g.regions) == pytest.approx(3072.0)
    assert (g.region_map > 0).all()
    assert sorted({round(r.area_m2) for r in g.regions}) == [32, 40, 80, 100]
    # Tiles of one lawn touch each other: adjacency, no containment.
    names = {e.name for e in g.relations}
    assert "adjacent_to" in names and "contain" not in names


@pytest.mark.parametrize("shape", [(0, 0), (0, 10), (10, 0)])
def test_empty_map_raises(shape):
    b = PssgBuilder()
    with pytest.raises(ValueError, match="empty"):
        b.build(np.zeros(shape, np.uint8), None, 0.1, default_intrinsics())


def test_one_pixel_specks_are_absorbed():
    lab = canvas(100, 100, "grass")
    for y, x in ((10, 10), (50, 50), (0, 99), (99, 0)):
        lab[y, x] = C["person"]
    lab[70, 30] = C["dirt"]
    g, _ = build(lab, 0.1, work_scale=1)
    assert len(g.regions) == 1
    assert (g.region_map == 1).all()
    assert g.regions[0].area_m2 == pytest.approx(100.0)


def test_specks_stay_holes_without_absorption():
    lab = canvas(100, 100, "grass")
    lab[50, 50] = C["person"]
    g, _ = build(lab, 0.1, work_scale=1, absorb_small=False)
    assert len(g.regions) == 1 and g.region_map[50, 50] == 0
    assert g.regions[0].area_m2 == pytest.approx(99.99)


def test_small_hazards_survive_down_to_their_own_threshold():
    lab = canvas(100, 100, "grass")
    lab[20:23, 20:23] = C["person"]  # 0.09 m2 >= min_area_m2_hazard (0.08): kept
    lab[60:62, 60:62] = C["person"]  # 0.04 m2: absorbed
    lab[80:83, 20:23] = C["dirt"]  # 0.09 m2 < min_area_m2 (0.5): absorbed
    g, _ = build(lab, 0.1, work_scale=1)
    assert sorted(r.cls for r in g.regions) == sorted([C["grass"], C["person"]])
    assert region_at(g, 21, 21).area_m2 == pytest.approx(0.09)


def test_diagonal_neighbours_of_one_class_are_two_regions():
    lab = canvas(40, 40, "grass")
    lab[10:20, 10:20] = C["paved_area"]
    lab[20:30, 20:30] = C["paved_area"]
    g, _ = build(lab, 0.1, work_scale=1)
    assert region_at(g, 15, 15).id != region_at(g, 25, 25).id


def _per_class_components(lab: np.ndarray) -> int:
    total = 0
    for c in np.unique(lab):
        n, _ = cv2.connectedComponents((lab == c).astype(np.uint8), connectivity=4)
        total += n - 1
    return total


@pytest.mark.parametrize("seed", range(6))
def test_lattice_components_equal_per_class_components(seed):
    rng = np.random.default_rng(seed)
    lab = rng.integers(0, 4, size=(int(rng.integers(1, 40)), int(rng.integers(1, 40)))).astype(np.uint8)
    cc, n = connected_components(lab)
    assert n == _per_class_components(lab)
    # Same partition: every component is one class and one 4-connected piece.
    for k in range(1, n + 1):
        m = cc == k
        assert len(np.unique(lab[m])) == 1
        assert cv2.connectedComponents(m.astype(np.uint8), connectivity=4)[0] == 2


def test_1000_regions_exact():
    lab = grid_scene(1000, size=(480, 640), seed=7, background="vegetation")
    g, _ = build(lab, 0.2, work_scale=1, split_area_m2=1e9, min_area_m2=0.0, min_area_m2_hazard=0.0,
                 min_area_m2_dynamic=0.0)
    assert len(g.regions) == 1001
    cls = np.array([r.cls for r in g.regions])
    assert np.array_equal(cls[g.region_map.astype(int) - 1], lab)
    ids = {r.id for r in g.regions}
    assert len(ids) == 1001
    assert all(e.a in ids and e.b in ids for e in g.relations)


def test_1000_regions_default_config_runs():
    lab = grid_scene(1000, size=(480, 640), seed=7)
    g, _ = build(lab, 0.09)
    assert 500 < len(g.regions) <= 1001
    assert g.region_map.max() == len(g.regions)


def test_priority_downsampling_keeps_a_thin_fence():
    lab = canvas(64, 64, "grass")
    lab[:, 34] = C["fence"]  # one px wide, off the nearest-sampling grid of scale 4 (offset 1)
    assert (downsample_labels(lab, 4, "priority") == C["fence"]).any()
    assert not (downsample_labels(lab, 4, "nearest") == C["fence"]).any()
    g, _ = build(lab, 0.1, work_scale=4)
    assert C["fence"] in {r.cls for r in g.regions}


def test_non_uniform_gsd_map_gives_true_areas():
    lab = canvas(40, 40, "water")
    lab[:, 20:] = C["roof"]
    gsd = np.full((40, 40), 0.1, np.float32)
    gsd[:, 20:] = 0.2
    g, _ = build(lab, gsd, work_scale=1)
    assert region_at(g, 0, 0).area_m2 == pytest.approx(800 * 0.01, rel=1e-5)
    assert region_at(g, 0, 39).area_m2 == pytest.approx(800 * 0.04, rel=1e-5)
    assert g.gsd_m == pytest.approx(0.2)  # the centre pixel (20, 20) lies in the right half


@pytest.mark.parametrize(
    "labels, posteriors, gsd, message",
    [
        (np.full((8, 8), 25, np.uint8), None, 0.1, "class ids"),  # id outside the taxonomy
        (np.zeros((8, 8), np.float32), None, 0.1, "integer"),  # float labels
        (np.zeros((8, 8, 3), np.uint8), None, 0.1, r"\(H, W\)"),  # RGB instead of ids
        (np.zeros((8, 8), np.uint8), np.zeros((3, 2, 2), np.float32), 0.1, "posteriors"),  # channel count
        (np.zeros((8, 8), np.uint8), None, -1.0, "gsd_m"),  # negative GSD
        (np.zeros((8, 8), np.uint8), None, None, "altitude"),  # no GSD and no altitude
        (np.zeros((8, 8), np.uint8), None, np.ones((4, 4)), "gsd_m map"),  # GSD map of the wrong shape
    ],
)
def test_input_validation(labels, posteriors, gsd, message):
    with pytest.raises(ValueError, match=message):
        PssgBuilder().build(labels, posteriors, gsd, default_intrinsics(8, 8))


def test_gsd_from_altitude_and_rescaled_intrinsics():
    lab = canvas(48, 64, "grass")
    k = default_intrinsics(480, 640)  # intrinsics of a 10x larger frame: rescaled to the labels
    g = PssgBuilder().build(lab, None, None, k, altitude_m=30.0)
    assert g.intrinsics.width == 64 and g.intrinsics.height == 48
    assert g.gsd_m == pytest.approx(30.0 / g.intrinsics.fx)


def test_extract_regions_stats_are_consistent():
    lab = grid_scene(30, size=(90, 120), seed=2, background="paved_area")
    rs = extract_regions(lab, 0.1, PssgConfig(work_scale=1, split_area_m2=1e9))
    assert rs.area_px.sum() == (rs.rmap > 0).sum()
    for i in range(rs.n):
        ys, xs = np.nonzero(rs.rmap == i + 1)
        assert tuple(rs.bbox_w[i]) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        assert rs.centroid_w[i] == pytest.approx((xs.mean(), ys.mean()))
    # Perimeter edges = edges to other regions + edges on the image border.
    shared = np.zeros(rs.n)
    np.add.at(shared, rs.pairs[:, 0], rs.shared_edges)
    np.add.at(shared, rs.pairs[:, 1], rs.shared_edges)
    assert np.array_equal(shared + rs.border_edges + rs.void_edges, rs.perimeter_edges)


def test_posteriors_none_uses_the_labels():
    lab = canvas(32, 32, "gravel")
    g = PssgBuilder().build(lab, None, 0.1, default_intrinsics(32, 32))
    assert int(np.argmax(g.regions[0].posterior)) == CLASS_ID["gravel"]
    assert len(g.regions[0].posterior) == NUM_CLASSES


def test_posteriors_at_another_resolution_average_over_the_region():
    lab = canvas(64, 64, "grass")
    lab[16:48, 16:48] = C["dirt"]
    post = from_labels(lab, scale=8)
    # Make the dirt square's posterior half dirt, half gravel on its right half.
    post[:, 2:6, 4:6] = 0.0
    post[C["dirt"], 2:6, 4:6] = 0.5
    post[C["gravel"], 2:6, 4:6] = 0.5
    g = PssgBuilder(PssgConfig(work_scale=1)).build(lab, post, 0.1, default_intrinsics(64, 64))
    dirt = region_at(g, 32, 32)
    assert dirt.posterior[C["gravel"]] == pytest.approx(0.25, abs=0.01)
    assert dirt.posterior[C["dirt"]] == pytest.approx(0.75, abs=0.02)
