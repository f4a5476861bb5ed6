"""The ranker on a region map coarser than the image (the PSSG's work grid) decides as on the full one.

The scenes' rectangles lie on a 4 px grid, so the 1/4 map is the full map without loss; what may
differ is the clearance's resolution (one coarse pixel = 0.4 m here), not the decision.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from nsl_ranker import Ranker
from nsl_ranker.geometry import map_boxes, map_frame, to_image, to_map
from nsl_schemas.messages import Mission

S = 4  # image px per map px


def coarse(a):
    """The same Assessment with its region map on the 1/S grid (regions, boxes, centroids unchanged)."""
    graph = dataclasses.replace(a.graph, region_map=a.graph.region_map[::S, ::S].copy())
    return dataclasses.replace(a, graph=graph)


def scene(kit):
    return [
        kit.background(),
        kit.Spec(id=10, cls="grass", rect=(20, 28, 140, 208)),
        kit.Spec(id=20, cls="paved_area", rect=(200, 60, 272, 132), safe=0.8),
        kit.Spec(id=30, cls="dirt", rect=(200, 160, 260, 220)),
        kit.Spec(id=40, cls="person", rect=(280, 184, 292, 196), hazard=0.95, safe=0.02, landable=0.02),
        kit.Spec(id=50, cls="grass", rect=(160, 0, 196, 24)),  # too small for the 2 m disk
    ]


def test_boxes_and_points_convert_between_the_grids(kit):
    a = coarse(kit.assessment(scene(kit)))
    intr, gsd, scale = map_frame(a.graph)
    assert scale == pytest.approx(1 / S) and gsd == pytest.approx(kit.GSD * S)
    boxes = map_boxes(a.graph, scale)
    grass = [r.id for r in a.graph.regions].index(10)
    assert boxes[grass].tolist() == [5, 7, 35, 52]
    assert to_image(*to_map(101.0, 37.0, scale), scale) == pytest.approx((101.0, 37.0))
    assert to_image(0.0, 0.0, scale) == (1.5, 1.5)  # the centre of the 4 x 4 image px a map px covers


@pytest.mark.parametrize("mission", [Mission(mode="safe"), Mission(mode="emergency", target_px=(230.0, 90.0)),
                                     Mission(mode="rescue", target_px=(286.0, 190.0))])
def test_same_decision_on_the_work_grid(kit, mission):
    frames = [kit.assessment(scene(kit), frame=k) for k in range(5)]
    fine, rough = Ranker(mission=mission), Ranker(mission=mission)
    for a in frames:
        p_fine, p_rough = fine.update(a), rough.update(coarse(a))
    assert p_fine.status == p_rough.status == "ok"
    assert p_rough.region_id == p_fine.region_id
    assert abs(p_rough.clearance_m - p_fine.clearance_m) <= kit.GSD * S
    dx = p_rough.touchdown_px[0] - p_fine.touchdown_px[0]
    dy = p_rough.touchdown_px[1] - p_fine.touchdown_px[1]
    assert (dx * dx + dy * dy) ** 0.5 <= 2 * S
    # The touchdown lies in the chosen region, in image px.
    assert kit.region_mask(frames[-1], p_rough.region_id)[int(p_rough.touchdown_px[1]), int(p_rough.touchdown_px[0])]
    kinds = {rid: [f.kind for f in e.failures] for rid, e in fine.last.regions.items()}
    assert {rid: [f.kind for f in e.failures] for rid, e in rough.last.regions.items()} == kinds
    assert kinds[50] == ["too_small"]


def test_touchdown_never_trades_the_required_disk_for_the_preferred_point():
    from nsl_ranker.geometry import Clearance

    dist = np.array([[1.0, 2.0, 3.0, 2.1, 1.0]], np.float32)
    c = Clearance(dist, 0, 0)
    # Tolerance 1.5 px would admit the 2.0 px pixel nearest the preferred point (x = 0) ...
    assert c.best_point((0.0, 0.0), tolerance_px=1.5) == (1.0, 0.0)
    # ... but not when the disk needs 2.05 px: the nearest pixel that still holds it.
    assert c.best_point((0.0, 0.0), tolerance_px=1.5, floor_px=2.05) == (2.0, 0.0)
    assert c.best_point((9.0, 0.0), tolerance_px=1.5, floor_px=2.05) == (3.0, 0.0)
    # A region that cannot hold the disk at all keeps the plain rule (it fails the gate anyway).
    assert c.best_point((0.0, 0.0), tolerance_px=1.5, floor_px=5.0) == (1.0, 0.0)


def test_coarse_clearance_is_not_overstated(kit):
    """A 4.4 m wide strip (11 cells of the 1/4 map, so a cell centre lies on its axis): both maps measure ~2.2 m.

    Uncorrected, the 1/4 map would say 6 cells = 2.4 m: its distance runs to the outside cell's centre.
    """
    specs = [kit.background(), kit.Spec(id=10, cls="grass", rect=(100, 40, 144, 200))]
    fine_a = kit.assessment(specs)
    fine, rough = Ranker(), Ranker()
    pf, pr = fine.update(fine_a), rough.update(coarse(fine_a))
    assert pf.status == pr.status == "ok"
    best_f, best_r = fine.last.regions[10].max_clearance_m, rough.last.regions[10].max_clearance_m
    assert best_f == pytest.approx(2.2, abs=0.01)
    assert best_r == pytest.approx(best_f, abs=0.6 * kit.GSD)
    assert pr.clearance_m >= 2.0 and pf.clearance_m >= 2.0  # the touchdown keeps the required disk
