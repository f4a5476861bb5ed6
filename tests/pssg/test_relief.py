"""Relief evidence: a kerb and a mound in an otherwise flat landable area, through the real PSSG,
reasoner and ranker: is_flat_surface falls there, the proof names r_hazard_slope, and the
touchdown disk stays off them."""

from __future__ import annotations

import math

import numpy as np
import pytest
from nsl_pssg import PssgBuilder, from_labels
from nsl_pssg.export import RELIEF_COLOR, render_overlay
from nsl_pssg.synthetic import default_intrinsics
from nsl_ranker import Ranker
from nsl_reasoner.bridge import Reasoner
from nsl_schemas import decode, encode

from .conftest import build, canvas, region_at

H, W = 240, 320  # frame px; work grid 60 x 80
GSD = 0.1  # m / frame px: a 24 x 32 m lawn
WH, WW = H // 4, W // 4


def _mound(cx: float, cy: float, r_m: float) -> np.ndarray:
    """(60, 80) work-grid P(not flat): 1 on the flanks of a heap centred at frame px (cx, cy)."""
    yy, xx = np.mgrid[:WH, :WW]
    d = np.hypot((xx + 0.5) * 4 - cx, (yy + 0.5) * 4 - cy) * GSD
    return (d <= r_m).astype(np.float32)


def _kerb(x: float) -> np.ndarray:
    """(60, 80) P(not flat): a straight kerb along frame column x (one work cell wide)."""
    out = np.zeros((WH, WW), np.float32)
    out[:, int(x // 4)] = 1.0
    return out


def test_is_flat_surface_falls_on_a_mound() -> None:
    lawn = canvas(H, W, "grass")
    g0, _ = build(lawn)
    g = PssgBuilder().build(lawn, from_labels(lawn), GSD, default_intrinsics(H, W), relief=_mound(80, 60, 4.0))
    on, off = region_at(g, 60, 80), region_at(g, 200, 280)
    assert on.attributes["is_flat_surface"] < 0.7 and on.descriptors["relief_fraction"] > 0.3
    assert off.attributes["is_flat_surface"] > 0.95 and off.descriptors["relief_fraction"] == 0.0
    assert region_at(g0, 60, 80).attributes["is_flat_surface"] > 0.95  # no cue: the class prior says flat
    assert g.relief is not None and g.relief.shape == g.region_map.shape and g0.relief is None


def test_a_region_along_a_kerb_touches_a_step() -> None:
    lawn = canvas(H, W, "paved_area")
    g = PssgBuilder().build(lawn, from_labels(lawn), GSD, default_intrinsics(H, W), relief=_kerb(160))
    for r in g.regions:
        x0, _, x1, _ = r.bbox_px
        along = x0 <= 164 and x1 >= 156
        assert (r.descriptors["relief_edge"] > 0 or r.descriptors["relief_fraction"] > 0) == along, r.id
        assert r.attributes["is_flat_surface"] < 1.0 if along else r.attributes["is_flat_surface"] > 0.95


def test_relief_on_another_grid_is_resampled() -> None:
    lawn = canvas(H, W, "grass")
    fine = np.zeros((H, W), np.float32)
    fine[:, 161] = 1.0  # a one-pixel kerb line at frame resolution
    g = PssgBuilder().build(lawn, from_labels(lawn), GSD, default_intrinsics(H, W), relief=fine)
    assert g.relief.shape == (WH, WW) and g.relief[:, 40].min() == 1.0 and g.relief.sum() == WH


@pytest.mark.parametrize(("relief", "match"), [
    (np.zeros((4, 4, 2), np.float32), "must be an \\(h, w\\) array"),
    (np.full((60, 80), np.nan, np.float32), "\\[0, 1\\]"),
    (np.full((60, 80), 1.5, np.float32), "\\[0, 1\\]"),
    (np.zeros((60, 80), np.int32), "float"),
    (np.zeros((0, 80), np.float32), "empty"),
])
def test_bad_relief(relief, match) -> None:
    lawn = canvas(H, W, "grass")
    with pytest.raises(ValueError, match=match):
        PssgBuilder().build(lawn, from_labels(lawn), GSD, default_intrinsics(H, W), relief=relief)


def test_graph_relief_survives_the_codec_and_shows_in_the_overlay() -> None:
    lawn = canvas(H, W, "grass")
    g = PssgBuilder().build(lawn, from_labels(lawn), GSD, default_intrinsics(H, W), relief=_mound(160, 120, 2.0))
    back = decode(encode(g))
    assert np.array_equal(back.relief, g.relief)
    img = render_overlay(g)
    hatched = np.all(img == np.array(RELIEF_COLOR, np.uint8), axis=2)
    assert hatched[100:140, 140:180].any() and not hatched[:60, :60].any()
    assert not np.all(render_overlay(decode(encode(build(lawn)[0]))) == np.array(RELIEF_COLOR, np.uint8), axis=2).any()


def _touchdown(labels: np.ndarray, relief: np.ndarray | None, frames: int = 5):
    """The proposal after `frames` identical frames through PSSG, reasoner and ranker (safe mission)."""
    k = default_intrinsics(H, W)
    b, reasoner, ranker = PssgBuilder(), Reasoner(), Ranker(mission="safe")
    prop = ass = None
    for i in range(frames):
        g = b.build(labels, from_labels(labels), GSD, k, altitude_m=GSD * k.fx, frame_id=i,
                    stamp_ns=(i + 1) * 500_000_000, relief=relief)
        ass = reasoner.assess(g)
        prop = ranker.update(ass)
    return prop, ass


def _clear_of(relief: np.ndarray, touch: tuple[float, float]) -> float:
    """Metres from the touchdown (frame px) to the nearest relief cell's nearest edge."""
    ys, xs = np.nonzero(relief >= 0.5)
    # Each work cell spans 4 frame px; measure to its nearest point, not its centre.
    dx = np.maximum(np.abs((xs + 0.5) * 4 - 0.5 - touch[0]) - 2.0, 0.0)
    dy = np.maximum(np.abs((ys + 0.5) * 4 - 0.5 - touch[1]) - 2.0, 0.0)
    return float(np.sqrt(dx * dx + dy * dy).min()) * GSD


@pytest.mark.parametrize("kind", ["mound", "kerb"])
def test_touchdown_moves_off_relief(kind: str) -> None:
    lawn = canvas(H, W, "grass")
    plain, _ = _touchdown(lawn, None)
    assert plain.status == "ok"
    x, y = plain.touchdown_px
    # Put the relief where the plain run landed.
    relief = _mound(x, y, 3.0) if kind == "mound" else _kerb(x)
    prop, ass = _touchdown(lawn, relief)
    assert prop.status == "ok"
    assert math.dist(prop.touchdown_px, (x, y)) > 2.0 / GSD  # it moved
    assert _clear_of(relief, prop.touchdown_px) >= 2.0 - 1e-6  # the whole 2 m disk is off the relief
    assert any("relief" in r for r in prop.reasons)


def test_the_proof_names_the_slope() -> None:
    lawn = canvas(H, W, "grass")
    relief = np.zeros((WH, WW), np.float32)
    relief[:, :60] = 1.0  # three quarters of the lawn is a steep bank
    _, ass = _touchdown(lawn, relief, frames=1)
    g = ass.graph
    steep = region_at(g, 120, 40)
    v = next(v for v in ass.verdicts if v.id == steep.id)
    assert v.hazard >= 0.9
    top = v.hazard_proofs[0]
    assert top.rules == ["r_hazard_slope"]
    assert [(f.pred, f.args, f.negated) for f in top.facts] == [("is_flat_surface", [steep.id], True)]
