"""nsl_sim.relief: the not-flat ground truth (slopes, steps), the surface GSD, the coarse grid."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from nsl_sim import render_scenario
from nsl_sim.relief import frame_not_flat, not_flat_mask, relief_grid, surface_gsd
from nsl_sim.scenario import _HAZARD_LUT

GSD = 0.05  # m / px


def _plane(deg: float, shape=(80, 100)) -> np.ndarray:
    xs = np.arange(shape[1], dtype=np.float32) * GSD
    return np.broadcast_to(xs * np.float32(np.tan(np.deg2rad(deg))), shape).copy()


@pytest.mark.parametrize(("deg", "flagged"), [
    (0.0, False),   # level ground
    (7.0, False),   # a gentle ramp stays landable
    (12.0, True),   # over the 10 deg limit everywhere
])
def test_planes(deg: float, flagged: bool) -> None:
    m = not_flat_mask(_plane(deg), GSD)
    assert m[10:-10, 10:-10].all() if flagged else not m.any()


@pytest.mark.parametrize(("step_m", "flagged"), [
    (0.05, False),  # a paving joint, no kerb
    (0.14, True),   # the simulator's kerb
])
def test_steps(step_m: float, flagged: bool) -> None:
    h = np.zeros((60, 80), np.float32)
    h[:, 40:] = step_m
    m = not_flat_mask(h, GSD)
    assert m[:, 38:42].all() == flagged
    assert not m[:, :30].any() and not m[:, 50:].any()  # only a narrow band along the step


def test_step_seen_through_coarse_pixels() -> None:
    # At 0.4 m / px the smoothed kerb reads under 10 deg; the step test still sees it.
    h = np.zeros((30, 30), np.float32)
    h[:, 15:] = 0.14
    assert not_flat_mask(h, 0.4)[:, 14:16].all()


def test_gsd_map_scales_the_slope() -> None:
    h = _plane(12.0)
    g = np.full(h.shape, GSD, np.float32)
    g[:, 50:] = 2 * GSD  # the same height change over twice the ground distance: 6 deg
    m = not_flat_mask(h, g)
    assert m[10:-10, 10:40].all() and not m[10:-10, 60:-10].any()


def test_objects_are_not_steps() -> None:
    h = np.zeros((80, 80), np.float32)
    box = np.zeros(h.shape, bool)
    box[30:50, 30:50] = True
    h[box] = 1.5  # a car on level ground
    assert not_flat_mask(h, GSD)[28, 40]  # without the object mask its outline is a step
    m = not_flat_mask(h, GSD, objects=box)
    assert not m.any()


def test_objects_on_a_mound_keep_the_mound() -> None:
    yy, xx = np.mgrid[:120, :120].astype(np.float32)
    d = np.hypot(xx - 60, yy - 60) * GSD
    h = (2.0 * np.clip(1 - d / 2.5, 0, None)).astype(np.float32)  # 2 m high, 2.5 m radius: ~39 deg flanks
    obj = np.zeros(h.shape, bool)
    obj[55:65, 55:65] = True
    h[obj] += 0.3
    m = not_flat_mask(h, GSD, objects=obj)
    assert m[60, 30] and m[60, 90] and not m[obj].any()
    assert not m[5, 5]


@pytest.mark.parametrize(("args", "match"), [
    ((np.zeros((4, 4, 2)), GSD), "must be \\(H, W\\)"),
    ((np.full((8, 8), np.nan), GSD), "NaN"),
    ((np.zeros((8, 8)), 0.0), "positive"),
    ((np.zeros((8, 8)), np.full((4, 4), GSD)), "gsd_m shape"),
])
def test_bad_input(args, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        not_flat_mask(*args)


def test_bad_objects_shape() -> None:
    with pytest.raises(ValueError, match="objects shape"):
        not_flat_mask(np.zeros((8, 8)), GSD, objects=np.zeros((4, 4), bool))


def test_relief_grid_max_pools() -> None:
    m = np.zeros((16, 20), bool)
    m[5, 7] = True  # one pixel of a kerb line
    g = relief_grid(m, (4, 5))
    assert g.dtype == np.float32 and g.shape == (4, 5)
    assert g[1, 1] == 1.0 and g.sum() == 1.0
    with pytest.raises(ValueError, match="grid"):
        relief_grid(m, (32, 5))


@pytest.fixture(scope="module")
def construction() -> object:
    return render_scenario("val", 4, 0, frames=1, size=(240, 320))  # construction site: mounds and pits


def test_surface_gsd_is_the_horizontal_spacing(construction) -> None:
    f = construction.frames[-1]
    g = surface_gsd(f)
    cy, cx = f.height.shape[0] // 2, f.height.shape[1] // 2
    assert g[cy, cx] == pytest.approx((f.altitude_m - f.height[cy, cx]) / f.intrinsics.fx, rel=0.03)
    # Level ground: the same spacing in the corners as at the centre (Frame.gsd grows there).
    flat = np.abs(f.height - f.height[cy, cx]) < 0.05
    assert np.ptp(g[flat]) / np.median(g[flat]) < 0.15


def test_frame_relief_agrees_with_the_safe_zone(construction) -> None:
    f = construction.frames[-1]
    m = frame_not_flat(f)
    assert m.any()  # the site has relief in view
    assert not m[_HAZARD_LUT[f.labels]].any()
    # The safe zone keeps 2 m from steep ground on its top-down map; through the image (its own
    # smoothing, pixel grid and the mound's flanks seen at an angle) the two agree within 0.5 m.
    d = cv2.distanceTransform((~m).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * surface_gsd(f)
    assert not (construction.safe_mask & (d < 1.5)).any()


def test_ground_points_match_the_world_map() -> None:
    # Where the renderer's rays met the surface (its top-down map coordinates) against ground_points:
    # the pairwise horizontal distances are the same (the frames differ by a rotation only).
    from nsl_sim.relief import ground_points
    from nsl_sim.scenario import _build

    sc, f, (maps, hit), _gt, _a = _build("val", 4, 0, 1, (120, 160), True, True)
    gp = ground_points(f).reshape(-1, 2).astype(np.float64)
    world = np.stack([hit.col.ravel(), -hit.row.ravel()], axis=1).astype(np.float64) * maps.grid.res
    rng = np.random.default_rng(0)
    i, j = rng.integers(0, gp.shape[0], (2, 500))
    d_gp = np.linalg.norm(gp[i] - gp[j], axis=1)
    d_w = np.linalg.norm(world[i] - world[j], axis=1)
    assert d_w.max() > 10.0 and np.max(np.abs(d_gp - d_w)) < 0.01
