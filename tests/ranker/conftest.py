"""Scripted scenes for the ranker tests: PSSG graphs and Assessments built directly from rectangles.

Scenes are 240 x 320 px at 0.1 m/px (24 m x 32 m) from 20 m altitude, nadir camera, so fx = 200 px.
Each region is given by its class, a mask (painted in order, later ones on top) and the verdict
probabilities the reasoner would have produced.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest
from nsl_schemas.messages import Assessment, Attitude, Intrinsics, PssgGraph, Region, RegionVerdict
from nsl_schemas.taxonomy import CLASS_ID, NUM_CLASSES

H, W = 240, 320
GSD = 0.1
ALT = 20.0
FPS_NS = 200_000_000  # 5 Hz capture


@dataclass
class Spec:
    id: int
    cls: str
    rect: tuple[int, int, int, int] | None = None  # (x0, y0, x1, y1) px, exclusive end
    hazard: float = 0.05
    safe: float = 0.9
    landable: float = 0.9
    mask: np.ndarray | None = None
    safe_proofs: list | None = None
    hazard_proofs: list | None = None

    def moved(self, dx: int = 0, dy: int = 0, **changes) -> Spec:
        x0, y0, x1, y1 = self.rect
        out = Spec(**{**self.__dict__, **changes})
        out.rect = (x0 + dx, y0 + dy, x1 + dx, y1 + dy)
        return out


def background(hazard: float = 0.9) -> Spec:
    """Vegetation everywhere: a hazard that fills whatever the other regions leave."""
    return Spec(id=1, cls="vegetation", rect=(0, 0, W, H), hazard=hazard, safe=0.05, landable=0.05)


def assessment(specs: list[Spec], frame: int = 0, *, altitude: float | None = ALT, gsd: float = GSD,
               size: tuple[int, int] = (H, W), position: tuple[float, float] | None = None,
               attitude: Attitude | None = None) -> Assessment:
    h, w = size
    rmap = np.zeros((h, w), np.uint16)
    for i, s in enumerate(specs):
        if s.mask is not None:
            m = s.mask
        else:
            m = np.zeros((h, w), bool)
            x0, y0, x1, y1 = s.rect
            m[max(0, y0):max(0, y1), max(0, x0):max(0, x1)] = True
        rmap[m] = i + 1
    regions, verdicts = [], []
    for i, s in enumerate(specs):
        ys, xs = np.nonzero(rmap == i + 1)
        if ys.size == 0:
            continue
        post = [0.1 / (NUM_CLASSES - 1)] * NUM_CLASSES
        post[CLASS_ID[s.cls]] = 0.9
        regions.append(Region(
            id=s.id, cls=CLASS_ID[s.cls], posterior=post, area_m2=float(ys.size * gsd * gsd),
            centroid_px=(float(xs.mean()), float(ys.mean())),
            bbox_px=(int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1), attributes={},
        ))
        verdicts.append(RegionVerdict(id=s.id, hazard=s.hazard, safe=s.safe, landable=s.landable,
                                      safe_proofs=s.safe_proofs or [], hazard_proofs=s.hazard_proofs or []))
    # Regions must index the map in order: rebuild the map over the kept regions only.
    kept = {r.id for r in regions}
    remap = np.zeros(len(specs) + 1, np.uint16)
    j = 0
    for i, s in enumerate(specs):
        if s.id in kept:
            j += 1
            remap[i + 1] = j
    rmap = remap[rmap]
    fx = (altitude if altitude else ALT) / gsd
    intr = Intrinsics(fx=fx, fy=fx, cx=w / 2, cy=h / 2, width=w, height=h)
    graph = PssgGraph(frame_id=frame, stamp_ns=(frame + 1) * FPS_NS, regions=regions, relations=[],
                      region_map=rmap, intrinsics=intr, gsd_m=gsd, altitude_m=altitude, position_m=position,
                      attitude=attitude)
    return Assessment(frame_id=frame, stamp_ns=(frame + 1) * FPS_NS, verdicts=verdicts, graph=graph)


def region_mask(a: Assessment, region_id: int) -> np.ndarray:
    idx = [r.id for r in a.graph.regions].index(region_id)
    return a.graph.region_map == idx + 1


@pytest.fixture
def kit() -> SimpleNamespace:
    """The scene-building kit (pytest's importlib mode keeps test modules from importing conftest)."""
    return SimpleNamespace(Spec=Spec, background=background, assessment=assessment, region_mask=region_mask,
                           H=H, W=W, GSD=GSD, ALT=ALT, LEVEL=Attitude(roll=0.0, pitch=0.0, yaw=0.0))
