"""The in-process pipeline: segmenter -> pssg -> reasoner -> ranker on one frame at a time.

    pipe = Pipeline(perception="model", mission="safe")
    for frame in frames:                                    # oldest first: the multi-frame window
        result = pipe.process(frame.rgb, intrinsics=frame.intrinsics, altitude_m=frame.altitude_m)
    result.proposal, result.timings_ms

`perception="gt"` skips the network: ground-truth labels (`labels=`) become posteriors through
`nsl_pssg.posteriors.from_labels`, so the symbolic half can be evaluated on perfect perception; a
ground-truth relief map (`relief=`, e.g. `nsl_sim.relief`) is the relief cue there. With the model,
the cue is the segmenter's relief output when its model has one, else there is none.
The Zenoh services and the SIL evaluator call the same stage cores this composes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from nsl_schemas.dataflow import pipeline
from nsl_schemas.messages import Assessment, Attitude, Intrinsics, Mission, Proposal, PssgGraph

__all__ = ["Pipeline", "FrameResult", "PipelineError", "STAGES"]

# The cores `Pipeline.process` calls, in its order; they must be the definition's in-process stages.
_COMPOSED = ("segmenter", "pssg", "reasoner", "ranker")
STAGES: tuple[str, ...] = pipeline().inprocess
if STAGES != _COMPOSED:
    raise ImportError(f"{pipeline().path} marks {STAGES} as in-process stages, but nsl_pipeline composes "
                      f"{_COMPOSED}: change both together")


class PipelineError(ValueError):
    """A frame the pipeline cannot take (missing labels in gt mode, wrong shapes, no scale)."""


@dataclass
class FrameResult:
    """One frame through the pipeline: every intermediate result and the final proposal.

    labels:      (H, W) uint8 class ids (the model's, or the ground truth in gt mode)
    confidence:  (H, W) uint8 max posterior * 255, None in gt mode
    posteriors:  (C, h, w) float class posteriors the PSSG was built from
    timings_ms:  wall time per stage (`STAGES`) and `total`, ms
    """

    index: int
    frame_id: int
    labels: np.ndarray
    confidence: np.ndarray | None
    posteriors: np.ndarray
    graph: PssgGraph
    assessment: Assessment
    proposal: Proposal
    evaluation: Any  # nsl_ranker.Evaluation of this frame (for drawing)
    timings_ms: dict[str, float] = field(default_factory=dict)


class Pipeline:
    """Composes the stage cores; keeps the PSSG tracker's and the ranker's state across frames.

    perception: "model" runs the segmenter on `rgb`; "gt" uses the `labels` passed to `process`.
    mission: a mode name or a `Mission` message. ranker_config: an `nsl_ranker.RankerConfig`
    (default: the shipped missions.yaml). segmenter / pssg / reasoner: ready-made stage objects to
    reuse (e.g. one loaded model across pipelines); by default each is built from its package.
    """

    def __init__(
        self,
        *,
        perception: Literal["model", "gt"] = "model",
        mission: Mission | str = "safe",
        ranker_config: Any = None,
        segmenter: Any = None,
        pssg: Any = None,
        reasoner: Any = None,
        model_path: str | None = None,
        vehicle: str = "uav0",
    ) -> None:
        if perception not in ("model", "gt"):
            raise PipelineError(f"perception must be 'model' or 'gt', got {perception!r}")
        from nsl_pssg import PssgBuilder
        from nsl_ranker import Ranker
        from nsl_reasoner.bridge import Reasoner

        self.perception = perception
        self.vehicle = vehicle
        self.segmenter = segmenter
        if perception == "model" and segmenter is None:
            from nsl_segmenter import Segmenter

            self.segmenter = Segmenter(model_path) if model_path else Segmenter()
        self.pssg = pssg if pssg is not None else PssgBuilder()
        self.reasoner = reasoner if reasoner is not None else Reasoner()
        self.ranker = Ranker(ranker_config, mission=mission)
        self._frames = 0

    def set_mission(self, mission: Mission | str, *, footprint: np.ndarray | None = None) -> None:
        """Change the ranker's mission from the next frame on (the window is kept)."""
        self.ranker.set_mission(mission, footprint=footprint)

    def reset(self) -> None:
        """Forget tracks and the window: the next frame starts a new sequence."""
        self.ranker.reset()
        if hasattr(self.pssg, "reset"):
            self.pssg.reset()
        self._frames = 0

    def process(
        self,
        rgb: np.ndarray | None = None,
        *,
        intrinsics: Intrinsics,
        labels: np.ndarray | None = None,
        altitude_m: float | None = None,
        gsd_m: float | None = None,
        attitude: Attitude | None = None,
        stamp_ns: int | None = None,
        frame_id: int | None = None,
        relief: np.ndarray | None = None,
        position_m: tuple[float, float] | None = None,
    ) -> FrameResult:
        """Run one frame (the newest of the sequence) through every stage.

        rgb: (H, W, 3) uint8 RGB (needed for perception="model"). labels: (H, W) uint8 class ids
        (needed for perception="gt"). intrinsics: pinhole px for the frame. altitude_m: above
        ground; gsd_m (m/px at the image centre) defaults to altitude_m / fx. One of them is needed.
        relief: (h, w) P(not flat) in [0, 1] for perception="gt" (ignored with the model, whose own
        relief output, if any, is used). position_m: the vehicle's (north, east) m in the
        autopilot's local frame, when known (the ranker's ground track then follows it).
        """
        if not isinstance(intrinsics, Intrinsics):
            raise PipelineError(f"intrinsics must be an nsl_schemas Intrinsics, got {type(intrinsics).__name__}")
        intr = intrinsics
        if gsd_m is None:
            if not altitude_m or altitude_m <= 0:
                raise PipelineError("need altitude_m or gsd_m to give the scene a metric scale")
            gsd_m = altitude_m / intr.fx
        index = self._frames
        fid = index if frame_id is None else frame_id
        stamp = time.time_ns() if stamp_ns is None else stamp_ns
        timings: dict[str, float] = {}
        clock = time.perf_counter

        t0 = clock()
        confidence = None
        if self.perception == "model":
            if rgb is None:
                raise PipelineError("perception='model' needs the RGB frame")
            seg = self.segmenter.segment(rgb)
            labels_used, confidence, posteriors = seg.labels, seg.confidence, seg.posteriors
            relief = getattr(seg, "relief", None)
        else:
            if labels is None:
                raise PipelineError("perception='gt' needs the ground-truth labels")
            from nsl_pssg.posteriors import from_labels

            labels_used = np.ascontiguousarray(labels, dtype=np.uint8)
            posteriors = from_labels(labels_used)
        t1 = clock()
        timings["segmenter"] = (t1 - t0) * 1e3

        graph = self.pssg.build(labels_used, posteriors, gsd_m, intr, altitude_m=altitude_m, attitude=attitude,
                                frame_id=fid, stamp_ns=stamp, vehicle=self.vehicle, relief=relief,
                                position_m=position_m)
        t2 = clock()
        timings["pssg"] = (t2 - t1) * 1e3

        assessment = self.reasoner.assess(graph)
        t3 = clock()
        timings["reasoner"] = (t3 - t2) * 1e3

        proposal = self.ranker.update(assessment)
        t4 = clock()
        timings["ranker"] = (t4 - t3) * 1e3
        timings["total"] = (t4 - t0) * 1e3

        self._frames += 1
        return FrameResult(index=index, frame_id=fid, labels=labels_used, confidence=confidence,
                           posteriors=posteriors, graph=graph, assessment=assessment, proposal=proposal,
                           evaluation=self.ranker.last, timings_ms=timings)
