"""PSSG stage shell: `nsl/{v}/segmenter/labels` -> `nsl/{v}/pssg/graph`.

The builder keeps its tracker across frames, so region ids stay stable over the stream.
"""

from __future__ import annotations

from nsl_runtime import Stage, StageContext
from nsl_schemas import Keys, PssgGraph, SegmenterLabels

from .builder import PssgBuilder

__all__ = ["pssg_stage"]


class MissingScale(ValueError):
    pass


def pssg_stage(vehicle: str, builder: PssgBuilder | None = None) -> Stage:
    keys = Keys(vehicle)
    pssg = builder if builder is not None else PssgBuilder()

    def process(msg: SegmenterLabels, _ctx: StageContext) -> PssgGraph:
        if not msg.altitude_m or msg.altitude_m <= 0:
            raise MissingScale(f"frame {msg.frame_id} has no altitude: no metric scale for areas and distances "
                               "(set the camera's --altitude or connect the gateway's telemetry)")
        # gsd_m=None: the core derives it from altitude and focal length, as the in-process pipeline does.
        return pssg.build(msg.labels, msg.posteriors, None, msg.intrinsics, altitude_m=msg.altitude_m,
                          attitude=msg.attitude, frame_id=msg.frame_id, stamp_ns=msg.stamp_ns, vehicle=msg.vehicle,
                          relief=msg.relief, position_m=msg.position_m)

    return Stage(name="pssg", input_key=keys.labels, output_key=keys.graph, accepts=(SegmenterLabels,), process=process)
