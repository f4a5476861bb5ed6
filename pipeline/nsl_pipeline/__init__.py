"""The in-process pipeline: the stage cores of the pipeline definition composed in one process.

Used by `nsl site assess`, the SIL evaluation and the benchmarks; the Zenoh services run the
same cores one per process.
"""

from __future__ import annotations

from .core import STAGES, FrameResult, Pipeline, PipelineError

__all__ = ["Pipeline", "FrameResult", "PipelineError", "STAGES"]
