"""The ground link's light stream (docs/DESIGN.md#deployment): what a vehicle sends the ground by default.

Stage-to-stage messages are large (a frame 0.9 MB, labels 1.5 MB, an assessment with its graph
~250 kB at 480 x 640); the ground needs none of their arrays to show a decision and why. Per
answered frame the vehicle sends instead:

- `digest(assessment, proposal)` -> `AssessmentDigest` on `nsl/{v}/ranker/digest` (the ranker
  publishes it after the proposal): per-region columns (id, class, area, centroid, box, P(hazard),
  P(safe), P(landable)), the region map zlib-compressed, the proofs of the chosen region and the
  best candidates and the relations among them (about 12 kB for 100 regions);
- `thumbnail(frame)` -> `FrameThumbnail` on `nsl/{v}/camera/thumbnail` (the camera publishes it
  at most `THUMBNAIL_HZ` times a second): a 160 x 120 JPEG (about 5 kB);
- the proposal itself, gateway status and telemetry, which are small already.

`assessment_of(digest)` turns a digest back into an `Assessment` the ground station's views
draw like a full one (one-hot posteriors, no attributes, no relief). Everything here is pure but
`thumbnail`, which needs OpenCV (a dependency of the camera, which calls it).
"""

from __future__ import annotations

import time
import zlib
from typing import Final

import numpy as np
from nsl_schemas.messages import (
    Assessment,
    AssessmentDigest,
    CameraFrame,
    FrameThumbnail,
    Proposal,
    PssgGraph,
    Region,
    RegionVerdict,
    RelationTable,
)
from nsl_schemas.taxonomy import NUM_CLASSES

__all__ = ["THUMBNAIL_SIZE", "THUMBNAIL_QUALITY", "THUMBNAIL_HZ", "ZLIB_LEVEL", "PROOF_REGIONS", "named_regions", "digest",
           "assessment_of", "thumbnail"]

THUMBNAIL_SIZE: Final[tuple[int, int]] = (160, 120)  # (width, height) px
THUMBNAIL_QUALITY: Final[int] = 70  # JPEG quality: about 4.5 kB for a 160 x 120 aerial frame
THUMBNAIL_HZ: Final[float] = 5.0  # the camera sends at most this many thumbnails a second
ZLIB_LEVEL: Final[int] = 6  # a 120 x 160 region map: 2.4 kB at level 1, 1.3 kB at 6 (0.4 ms)
RELATION_FLOOR: Final[float] = 0.5  # relations among the named regions sent with p >= this
# Regions whose proofs are sent: the chosen one and the best candidates, as many as the ground
# station shows for a `no_safe_site` (explain.chosen_site_proofs' `rejected`) plus one.
PROOF_REGIONS: Final[int] = 4


def named_regions(proposal: Proposal | None) -> list[int]:
    """Region ids a proposal names: the chosen one, then its candidates, in order, without repeats."""
    if proposal is None:
        return []
    ids = [proposal.region_id] if proposal.region_id is not None else []
    ids += [c.region_id for c in proposal.candidates]
    return list(dict.fromkeys(ids))


def digest(assessment: Assessment, proposal: Proposal | None = None, *, level: int = ZLIB_LEVEL,
           proof_regions: int = PROOF_REGIONS) -> AssessmentDigest:
    """The digest of `assessment`, with the proofs of the first `proof_regions` regions `proposal` names
    (`named_regions`; none without a proposal) and the relations among those."""
    t0 = time.perf_counter()
    g = assessment.graph
    regions = g.regions
    n = len(regions)
    by_id = {v.id: v for v in assessment.verdicts}
    empty = RegionVerdict(id=-1, hazard=0.0, safe=0.0, landable=0.0)
    rows = [by_id.get(r.id, empty) for r in regions]
    named = [i for i in named_regions(proposal) if i in by_id][:proof_regions]
    keep = set(named)
    rel = g.relations
    if len(rel) and keep:
        ids = np.fromiter(keep, np.int64, len(keep))
        mask = np.isin(rel.a, ids) & np.isin(rel.b, ids) & (rel.p >= RELATION_FLOOR) & (rel.a != rel.b)
        relations = RelationTable(code=rel.code[mask], a=rel.a[mask], b=rel.b[mask], p=rel.p[mask])
    else:
        relations = RelationTable.empty()
    region_map = np.ascontiguousarray(g.region_map, dtype="<u2")
    out = AssessmentDigest(
        vehicle=assessment.vehicle, frame_id=assessment.frame_id, stamp_ns=assessment.stamp_ns,
        intrinsics=g.intrinsics, gsd_m=g.gsd_m, altitude_m=g.altitude_m,
        region_id=np.fromiter((r.id for r in regions), np.int64, n),
        cls=np.fromiter((r.cls for r in regions), np.uint8, n),
        area_m2=np.fromiter((r.area_m2 for r in regions), np.float32, n),
        centroid_px=np.array([r.centroid_px for r in regions], np.float32).reshape(n, 2),
        bbox_px=np.array([r.bbox_px for r in regions], np.int32).reshape(n, 4),
        hazard=np.fromiter((v.hazard for v in rows), np.float32, n),
        safe=np.fromiter((v.safe for v in rows), np.float32, n),
        landable=np.fromiter((v.landable for v in rows), np.float32, n),
        map_shape=(int(region_map.shape[0]), int(region_map.shape[1])),
        region_map_zlib=zlib.compress(region_map.tobytes(), level),
        verdicts=[by_id[i] for i in named], relations=relations,
        provenance=assessment.provenance, k=assessment.k, rules=assessment.rules, reason_ms=assessment.reason_ms,
    )
    out.build_ms = (time.perf_counter() - t0) * 1e3
    return out


def assessment_of(d: AssessmentDigest) -> Assessment:
    """An `Assessment` with the digest's regions, verdicts (proofs where sent) and region map.

    Regions get a one-hot posterior of their class and no attributes; probabilities come back as
    float32-rounded floats. The envelope (vehicle, frame, stamps) is the digest's.
    """
    n = int(d.region_id.shape[0])
    ids, cls = d.region_id.tolist(), d.cls.tolist()
    area, cen, box = d.area_m2.tolist(), d.centroid_px.tolist(), d.bbox_px.tolist()
    regions = []
    for i in range(n):
        post = [0.0] * NUM_CLASSES
        post[cls[i]] = 1.0
        regions.append(Region(id=ids[i], cls=cls[i], posterior=post, area_m2=area[i],
                              centroid_px=(cen[i][0], cen[i][1]), bbox_px=tuple(box[i]), attributes={}))
    graph = PssgGraph(vehicle=d.vehicle, frame_id=d.frame_id, stamp_ns=d.stamp_ns, produced_ns=d.produced_ns,
                      regions=regions, relations=d.relations, region_map=d.region_map, intrinsics=d.intrinsics,
                      gsd_m=d.gsd_m, altitude_m=d.altitude_m)
    sent = {v.id: v for v in d.verdicts}
    hz, sf, ld = d.hazard.tolist(), d.safe.tolist(), d.landable.tolist()
    verdicts = [sent.get(ids[i]) or RegionVerdict(id=ids[i], hazard=hz[i], safe=sf[i], landable=ld[i]) for i in range(n)]
    return Assessment(vehicle=d.vehicle, frame_id=d.frame_id, stamp_ns=d.stamp_ns, produced_ns=d.produced_ns,
                      verdicts=verdicts, graph=graph, provenance=d.provenance, k=d.k, rules=d.rules,
                      reason_ms=d.reason_ms)


def thumbnail(frame: CameraFrame, *, size: tuple[int, int] = THUMBNAIL_SIZE,
              quality: int = THUMBNAIL_QUALITY) -> FrameThumbnail:
    """A `size` (width, height) px JPEG of `frame.image` (area-averaged), with the frame's envelope."""
    import cv2  # the camera's dependency; only the camera makes thumbnails

    h, w = frame.image.shape[:2]
    small = cv2.resize(frame.image, size, interpolation=cv2.INTER_AREA)
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(small, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"OpenCV could not JPEG-encode a {size[0]}x{size[1]} thumbnail of frame {frame.frame_id}")
    return FrameThumbnail(vehicle=frame.vehicle, frame_id=frame.frame_id, stamp_ns=frame.stamp_ns, jpeg=jpeg.tobytes(),
                          width=size[0], height=size[1], frame_width=int(w), frame_height=int(h),
                          altitude_m=frame.altitude_m)
