"""A small but complete set of pipeline messages for one frame: what every test publishes."""

from __future__ import annotations

import time

import numpy as np
from nsl_schemas.messages import (
    Assessment,
    Attitude,
    CameraFrame,
    Candidate,
    Fact,
    GatewayStatus,
    Health,
    Intrinsics,
    Message,
    Mission,
    Proof,
    ProofCheck,
    Proposal,
    PssgGraph,
    Region,
    RegionVerdict,
    Relation,
    SegmenterLabels,
    VehicleTelemetry,
    WhyAnswer,
)
from nsl_schemas.taxonomy import CLASS_ID, NUM_CLASSES

H, W = 48, 64
GRASS, PERSON, ROOF = 12, 31, 7  # region ids
SAFE_REASON = "mission safe: region 12 (grass) chosen, score 0.81"


def _posterior(cls: int) -> list[float]:
    p = [0.0] * NUM_CLASSES
    p[cls] = 1.0
    return p


def _intrinsics() -> Intrinsics:
    return Intrinsics(fx=50.0, fy=50.0, cx=W / 2, cy=H / 2, width=W, height=H)


def _labels() -> np.ndarray:
    labels = np.full((H, W), CLASS_ID["grass"], np.uint8)
    labels[:, 48:] = CLASS_ID["roof"]
    labels[30:36, 10:14] = CLASS_ID["person"]
    return labels


def _graph(vehicle: str, frame_id: int, stamp: int) -> PssgGraph:
    region_map = np.zeros((H, W), np.uint16)
    regions = [
        Region(id=GRASS, cls=CLASS_ID["grass"], posterior=_posterior(CLASS_ID["grass"]), area_m2=60.0,
               centroid_px=(24.0, 24.0), bbox_px=(0, 0, 48, 48), attributes={"is_flat_surface": 0.9}),
        Region(id=PERSON, cls=CLASS_ID["person"], posterior=_posterior(CLASS_ID["person"]), area_m2=0.5,
               centroid_px=(12.0, 33.0), bbox_px=(10, 30, 14, 36), attributes={"is_moving": 0.7}),
        Region(id=ROOF, cls=CLASS_ID["roof"], posterior=_posterior(CLASS_ID["roof"]), area_m2=20.0,
               centroid_px=(56.0, 24.0), bbox_px=(48, 0, 64, 48), attributes={}),
    ]
    relations = [
        Relation(name="near_to", a=GRASS, b=PERSON, p=0.91),
        Relation(name="near_to", a=PERSON, b=GRASS, p=0.91),  # symmetric duplicate: one edge
        Relation(name="adjacent_to", a=GRASS, b=ROOF, p=0.8),
        Relation(name="left", a=GRASS, b=ROOF, p=0.99),  # not drawn (spatial ordering)
        Relation(name="near_to", a=PERSON, b=ROOF, p=0.2),  # below the floor
    ]
    return PssgGraph(vehicle=vehicle, frame_id=frame_id, stamp_ns=stamp, regions=regions, relations=relations,
                     region_map=region_map, intrinsics=_intrinsics(), gsd_m=0.1, altitude_m=20.0, build_ms=3.0)


def frame_messages(frame_id: int, vehicle: str = "uav0") -> list[Message]:
    """Camera frame, labels, graph, assessment, proposal of one frame (in pipeline order)."""
    stamp = time.time_ns()
    image = np.zeros((H, W, 3), np.uint8)
    image[..., 1] = 120
    labels = _labels()
    graph = _graph(vehicle, frame_id, stamp)
    safe_proof = Proof(prob=0.87, rules=["r_safe_grass", "r_flat"],
                       facts=[Fact(pred="grass", args=[GRASS], p=0.95), Fact(pred="is_flat_surface", args=[GRASS], p=0.92)])
    hazard_proof = Proof(prob=0.83, rules=["r_hazard_near_person"],
                         facts=[Fact(pred="near_to", args=[GRASS, PERSON], p=0.91), Fact(pred="person", args=[PERSON], p=0.92)])
    verdicts = [
        RegionVerdict(id=GRASS, hazard=0.12, safe=0.81, landable=0.9, hazard_proofs=[hazard_proof], safe_proofs=[safe_proof]),
        RegionVerdict(id=PERSON, hazard=0.95, safe=0.01, landable=0.0,
                      hazard_proofs=[Proof(prob=0.92, rules=["r_hazard_person"], facts=[Fact(pred="person", args=[PERSON], p=0.92)])]),
        RegionVerdict(id=ROOF, hazard=0.4, safe=0.3, landable=0.1),
    ]
    return [
        CameraFrame(vehicle=vehicle, frame_id=frame_id, stamp_ns=stamp, image=image, intrinsics=_intrinsics(),
                    altitude_m=20.0, attitude=Attitude(), source="test"),
        SegmenterLabels(vehicle=vehicle, frame_id=frame_id, stamp_ns=stamp, labels=labels,
                        confidence=np.full((H, W), 230, np.uint8),
                        posteriors=np.zeros((NUM_CLASSES, H // 4, W // 4), np.float16), intrinsics=_intrinsics(),
                        inference_ms=12.5, model="test"),
        graph,
        Assessment(vehicle=vehicle, frame_id=frame_id, stamp_ns=stamp, verdicts=verdicts, graph=graph, reason_ms=4.0,
                   rules="landing.scl#abc"),
        Proposal(vehicle=vehicle, frame_id=frame_id, stamp_ns=stamp, status="ok", mission="safe", region_id=GRASS,
                 touchdown_px=(24.0, 20.0), offset_m=(1.0, -0.5), clearance_m=2.5, score=0.81,
                 reasons=[SAFE_REASON, "clearance 2.5 m around the touchdown point (need 2.0 m)"],
                 candidates=[Candidate(region_id=GRASS, score=0.81, passed_gate=True)]),
    ]


def no_site_proposal(frame_id: int, vehicle: str = "uav0") -> Proposal:
    return Proposal(vehicle=vehicle, frame_id=frame_id, stamp_ns=time.time_ns(), status="no_safe_site", mission="safe",
                    reasons=["no safe site under mission safe: all 3 regions rejected"],
                    candidates=[Candidate(region_id=PERSON, score=0.1, passed_gate=False)])


def side_messages(vehicle: str = "uav0") -> list[Message]:
    """The messages that are not about one frame."""
    return [
        GatewayStatus(vehicle=vehicle, state="forwarding", reason="proposal valid", forwarding=True, autopilot="px4",
                      targets_sent=3),
        VehicleTelemetry(vehicle=vehicle, altitude_m=20.0, attitude=Attitude(roll=0.01, pitch=0.02, yaw=1.0),
                         lat_deg=47.4, lon_deg=8.5),
        Mission(vehicle=vehicle, mode="safe"),
        Health(vehicle=vehicle, stage="segmenter", received=10, processed=9, dropped=1, errors=1,
               latency_ms_p50=12.0, latency_ms_p95=20.0, last_error="bad frame"),
    ]


DISCHARGED = ProofCheck(text="0.83 via r_hazard_near_person: near_to(12, 31) 0.91, person(31) 0.92", prob=0.83,
                        rules=["r_hazard_near_person"], status="discharged", neighbour=PERSON, clearance_m=3.4,
                        required_m=2.5, how="checked at pixel level: the touchdown point is 3.4 m from person 31 (need 2.5 m)")


def why_answer(vehicle: str, frame_id: int, region_id: int, question: str) -> WhyAnswer:
    """What a ranker answers for the scene: the grass chosen, its person proof discharged at 3.4 m."""
    chosen = region_id == GRASS
    return WhyAnswer(vehicle=vehicle, frame_id=frame_id, question=question, region_id=region_id, found=True,
                     mission="safe", mission_seq=2, cls="grass" if chosen else "roof",
                     verdict="chosen" if chosen else "hazardous", chosen_id=GRASS, hazard=0.12, safe=0.81,
                     landable=0.9, own_hazard=0.0 if chosen else 0.4, hazard_proofs=[DISCHARGED] if chosen else [],
                     frames_window=5, frames_present=5, gate_passed=chosen, clearance_m=2.5 if chosen else None,
                     lines=[f"region {region_id} in frame {frame_id}, mission safe (seq 2): "
                            + ("CHOSEN" if chosen else "rejected (hazardous)")])
