"""NeuroSymLand segmenter: INT8 SegFormer-B0 on ONNX Runtime (RGB -> class map, confidence, posteriors)."""

from __future__ import annotations

from .preprocess import DEFAULT_INPUT_SIZE, SegmenterError

__all__ = ["Segmenter", "Segmentation", "SegmenterError", "DEFAULT_MODEL_PATH", "DEFAULT_INPUT_SIZE", "softmax_posteriors"]

_CORE = ("Segmenter", "Segmentation", "DEFAULT_MODEL_PATH", "softmax_posteriors")


def __getattr__(name: str):
    # The runtime core (ONNX Runtime) loads on first use, so the training modules import without it
    # (the accelerator machine has torch but no onnxruntime).
    if name in _CORE:
        from . import core

        return getattr(core, name)
    raise AttributeError(f"module 'nsl_segmenter' has no attribute {name!r}")
