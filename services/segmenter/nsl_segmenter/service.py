"""Segmenter stage shell: `nsl/{v}/camera/frame` -> `nsl/{v}/segmenter/labels`."""

from __future__ import annotations

import os

from nsl_runtime import Stage, StageContext
from nsl_schemas import CameraFrame, Keys, SegmenterLabels

from .core import Segmenter

__all__ = ["segmenter_stage", "to_message"]


def to_message(frame: CameraFrame, seg, model_name: str) -> SegmenterLabels:
    """The core's Segmentation for `frame` as the wire message.

    The message holds the float32 posteriors the core made; on the wire they travel as uint16
    (`SegmenterLabels.posteriors`), a co-located PSSG (`nsl stage host`) gets the float32 itself.
    No confidence map: no consumer reads one (docs/DESIGN.md#messages).
    """
    return SegmenterLabels(
        vehicle=frame.vehicle, frame_id=frame.frame_id, stamp_ns=frame.stamp_ns,
        labels=seg.labels, posteriors=seg.posteriors,
        intrinsics=frame.intrinsics, altitude_m=frame.altitude_m, attitude=frame.attitude,
        position_m=frame.position_m, inference_ms=seg.inference_ms, model=model_name, relief=getattr(seg, "relief", None),
    )


def segmenter_stage(vehicle: str, model_path: str | None = None, threads: int = 1) -> Stage:
    segmenter = Segmenter(model_path, threads=threads)  # loads now: a missing model fails before serving
    model_name = os.path.basename(str(getattr(segmenter, "model_path", model_path or "default")))
    keys = Keys(vehicle)

    def process(frame: CameraFrame, _ctx: StageContext) -> SegmenterLabels:
        return to_message(frame, segmenter.segment(frame.image), model_name)

    return Stage(name="segmenter", input_key=keys.frame, output_key=keys.labels, accepts=(CameraFrame,), process=process)
