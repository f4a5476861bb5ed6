"""NeuroSymLand PSSG builder: class map + posteriors -> probabilistic scene graph (regions, attributes, relations).

Pure core: `PssgBuilder(config).build(labels, posteriors, gsd_m, intrinsics, ...) -> PssgGraph`.
Exports (no file I/O here either): `to_json`, `to_scallop`, `render_overlay` in nsl_pssg.export.
"""

from __future__ import annotations

from .builder import FrameArrays, PssgBuilder
from .config import DEFAULT_PRIORS, PssgConfig, TrackerConfig
from .posteriors import from_labels, to_labels
from .tracking import RegionTracker, TrackResult

__all__ = ["PssgBuilder", "FrameArrays", "PssgConfig", "TrackerConfig", "DEFAULT_PRIORS", "RegionTracker",
           "TrackResult", "from_labels", "to_labels"]
