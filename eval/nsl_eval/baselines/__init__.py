"""Baselines run in the SIL harness on the same segmenter as NeuroSymLand (docs/DESIGN.md#evaluation).

* `safe_mask_touchdown`: SafeUAV-style landable-class mask, centroid of the largest component.
* `flow_touchdown`: SegOpticalFlow-style optical-flow flatness cue plus segmentation, one point.
"""

from __future__ import annotations

from .flow import FlowParams, flatness_mask, flow_touchdown
from .safe_mask import landable_mask, safe_mask_touchdown

__all__ = ["landable_mask", "safe_mask_touchdown", "FlowParams", "flatness_mask", "flow_touchdown"]
