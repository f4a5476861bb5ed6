"""nsl_sim: determinism, suite disjointness, families, safe-zone properties (docs/DESIGN.md#safe-zone), moving agents."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from nsl_schemas.taxonomy import DYNAMIC, HAZARD, LANDABLE, NUM_CLASSES
from nsl_sim import FAMILIES, SAFE_RADIUS_M, SUITES, render_scenario, render_training_sample

SMALL = (96, 128)  # (H, W): small frames keep the suite fast; geometry is resolution independent
HAZ = np.array(sorted(HAZARD))
LAND = np.array(sorted(LANDABLE))


def test_suites_declared():
    assert SUITES == {"train": None, "val": 200, "sil": 72}
    assert len(FAMILIES) == 9 and len(set(FAMILIES)) == 9


def test_same_seed_same_bytes():
    a = render_scenario("sil", 13, run=2, frames=2, size=SMALL)
    b = render_scenario("sil", 13, run=2, frames=2, size=SMALL)
    for fa, fb in zip(a.frames, b.frames, strict=True):
        assert fa.rgb.tobytes() == fb.rgb.tobytes()
        assert fa.labels.tobytes() == fb.labels.tobytes()
        assert fa.height.tobytes() == fb.height.tobytes()
        assert fa.stamp_ns == fb.stamp_ns
    assert a.safe_mask.tobytes() == b.safe_mask.tobytes()
    assert a.mission_centre_px == b.mission_centre_px
    img1, lab1 = render_training_sample(7, size=(64, 64))
    img2, lab2 = render_training_sample(7, size=(64, 64))
    assert img1.tobytes() == img2.tobytes() and lab1.tobytes() == lab2.tobytes()


def test_runs_vary_but_world_stays():
    a = render_scenario("sil", 5, run=0, frames=1, size=SMALL)
    b = render_scenario("sil", 5, run=1, frames=1, size=SMALL)
    assert a.family == b.family
    assert a.frames[-1].rgb.tobytes() != b.frames[-1].rgb.tobytes()
    # The static world is shared: most pixels see the same class.
    assert (a.frames[-1].labels == b.frames[-1].labels).mean() > 0.8


def test_suites_disjoint():
    seen: dict[bytes, str] = {}
    for suite in ("train", "val", "sil"):
        for i in range(2):
            f = render_scenario(suite, i, frames=1, size=(48, 64)).frames[-1]
            key = f.labels.tobytes()
            assert key not in seen, f"{suite}/{i} has the same scene as {seen.get(key)}"
            seen[key] = f"{suite}/{i}"
    from nsl_sim.rng import seed_words

    seeds = {tuple(seed_words(s, i, "world", 0)) for s in ("train", "val", "sil") for i in range(200)}
    assert len(seeds) == 600


@pytest.mark.parametrize("index", range(9))
def test_every_family_renders(index):
    sc = render_scenario("sil", index, frames=1, size=SMALL)
    assert sc.family == FAMILIES[index]
    f = sc.frames[-1]
    H, W = SMALL
    assert f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8
    assert f.labels.shape == (H, W) and f.labels.dtype == np.uint8 and f.labels.max() < NUM_CLASSES
    assert f.height.dtype == np.float32 and f.gsd.dtype == np.float32 and (f.gsd > 0).all()
    assert 15.0 <= f.altitude_m <= 60.0
    assert len(np.unique(f.labels)) >= 2
    assert f.rgb.std() > 5  # not a flat image
    assert sc.safe_mask.shape == (H, W) and sc.safe_mask.dtype == bool
    assert sc.safe_mask.any(), "every sil scenario has a safe zone"
    x, y = sc.mission_centre_px
    assert 0 <= x <= W - 1 and 0 <= y <= H - 1


def _check_safe(sc) -> None:
    f = sc.frames[-1]
    safe = sc.safe_mask
    # Never on a non-landable surface.
    assert np.isin(f.labels[safe], LAND).all()
    # Never within 2 m of a hazard pixel (disk converted to pixels through the GSD).
    hz = np.isin(f.labels, HAZ)
    dist_px = cv2.distanceTransform((~hz).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    assert (dist_px[safe] * f.gsd[safe] > SAFE_RADIUS_M).all()
    # Obstacle boundary lies on hazard pixels next to non-hazard ones.
    assert np.isin(f.labels[sc.obstacle_boundary], HAZ).all()


@pytest.mark.parametrize("suite,index", [("sil", 0), ("sil", 17), ("sil", 26), ("val", 8), ("val", 30), ("sil", 71)])
def test_safe_zone_definition(suite, index):
    sc = render_scenario(suite, index, frames=1, size=(120, 160))
    assert sc.safe_mask.any()
    _check_safe(sc)


def test_safe_zone_world_geometry():
    """Independent check in world metres: no hazard cell of the top-down map within 2 m of a safe pixel's ground point."""
    from nsl_sim.scenario import _Scene

    sc = _Scene("sil", 20, 0, 0, 1, SMALL)
    f, (maps, hit) = sc.frame(0)
    safe, _ = sc.ground_truth(f, maps, hit)
    g = maps.grid
    hz_rc = np.argwhere(np.isin(maps.cls, HAZ))
    hz_xy = np.stack([g.x0 + (hz_rc[:, 1] + 0.5) * g.res, g.y1 - (hz_rc[:, 0] + 0.5) * g.res], axis=1)
    iy, ix = np.nonzero(safe)
    pick = np.linspace(0, len(iy) - 1, min(300, len(iy))).astype(int)
    px = np.stack([g.x0 + (hit.col[iy[pick], ix[pick]] + 0.5) * g.res, g.y1 - (hit.row[iy[pick], ix[pick]] + 0.5) * g.res], axis=1)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(hz_xy).query(px)
    assert d.min() > SAFE_RADIUS_M - g.res


def test_moving_agents_move():
    sc = render_scenario("sil", 8, frames=3, size=SMALL)  # crowded event: many people
    tracks = np.array(sc.meta["agent_tracks_world"])  # (T, N, 2)
    assert tracks.shape[1] > 0
    moved = np.linalg.norm(tracks[-1] - tracks[0], axis=1)
    assert (moved > 0.3).any()
    # And it shows: the dynamic-class pixels change between the first and last frame.
    dyn = np.array(sorted(DYNAMIC))
    m0 = np.isin(sc.frames[0].labels, dyn)
    m2 = np.isin(sc.frames[-1].labels, dyn)
    assert (m0 != m2).any()
    assert sc.frames[-1].stamp_ns > sc.frames[0].stamp_ns


def test_rescue_target_visible():
    sc = render_scenario("sil", 3, frames=1, size=(120, 160))
    assert sc.rescue_target_mask.any()
    assert (sc.frames[-1].labels[sc.rescue_target_mask] == 14).all()


def test_bad_arguments_raise():
    with pytest.raises(ValueError):
        render_scenario("bogus", 0)
    with pytest.raises(IndexError):
        render_scenario("sil", 72)
    with pytest.raises(IndexError):
        render_scenario("val", -1)


def test_same_bytes_in_a_fresh_process():
    """Seeds come from SHA-256, never from hash(): a new interpreter (new hash salt) renders the same bytes."""
    import hashlib
    import os
    import subprocess
    import sys

    code = ("import hashlib; from nsl_sim import render_scenario as r; s = r('val', 11, run=3, frames=2, size=(64, 80)); "
            "print(hashlib.sha256(b''.join(f.rgb.tobytes() + f.labels.tobytes() for f in s.frames) + s.safe_mask.tobytes()).hexdigest())")
    env = dict(os.environ, PYTHONHASHSEED="12345")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True).stdout.strip()
    s = render_scenario("val", 11, run=3, frames=2, size=(64, 80))
    here = hashlib.sha256(b"".join(f.rgb.tobytes() + f.labels.tobytes() for f in s.frames) + s.safe_mask.tobytes()).hexdigest()
    assert out == here


@pytest.mark.parametrize("index", [0, 4, 14])
def test_ray_cull_matches_full_march(index, monkeypatch):
    """Rays far from every object skip the march; they must land where the full march would."""
    from nsl_sim import render as R
    from nsl_sim.scenario import _Scene

    sc = _Scene("sil", index, 0, 0, 1, (120, 160))
    pose = sc.path.poses[-1]
    fast = R.cast(sc.static, sc.k, pose)
    everything = float(sc.static.hgt.max() - sc.static.ground.min()) + 0.1  # march every ray from the top
    monkeypatch.setattr(R, "_march_start", lambda maps, gcol, grow, tan_max: np.full(gcol.shape, everything, np.float32))
    full = R.cast(sc.static, sc.k, pose)
    # Both are marches with finite steps; rays grazing a roof corner may differ, nothing else should.
    assert (np.abs(fast.z - full.z) > 0.15).mean() < 0.005
    assert ((np.abs(fast.col - full.col) > 0.5) | (np.abs(fast.row - full.row) > 0.5)).mean() < 0.005
    assert (fast.side != full.side).mean() < 0.005


def test_point_sampling_matches_remap_and_takes_many_points():
    """`_sample_points` = cv2.remap at each point, also past remap's 32767 px output limit."""
    from nsl_sim.render import _sample, _sample_points

    rng = np.random.default_rng(0)
    img = rng.random((64, 80, 3), dtype=np.float32)
    col = rng.uniform(-2, 82, 40_000).astype(np.float32)
    row = rng.uniform(-2, 66, 40_000).astype(np.float32)
    for interp in (cv2.INTER_NEAREST, cv2.INTER_LINEAR):
        got = _sample_points(img, col, row, interp)
        want = np.concatenate([_sample(img, col[None, i:i + 1000], row[None, i:i + 1000], interp)[0]
                               for i in range(0, col.size, 1000)])
        assert got.shape == (40_000, 3) and np.array_equal(got, want)
    assert _sample_points(img[..., 0], col[:0], row[:0], cv2.INTER_NEAREST).shape == (0,)


def test_val_28_renders():
    """val#28 at 480 x 640 has more than 32767 pixels whose rays pass under a canopy (it crashed)."""
    sc = render_scenario("val", 28, frames=1, size=(480, 640))
    f = sc.frames[-1]
    assert f.rgb.shape == (480, 640, 3) and f.labels.shape == (480, 640)
