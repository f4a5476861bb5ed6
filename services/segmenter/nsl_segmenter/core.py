"""Runtime core: INT8 SegFormer-B0 on ONNX Runtime (CPU). Pure: no Zenoh, no file I/O beyond the model.

    seg = Segmenter()                  # the shipped INT8 model
    out = seg.segment(rgb)             # rgb: (H, W, 3) uint8 RGB (also gray / RGBA)
    out.labels      (H, W) uint8 class ids (nsl_schemas.taxonomy), frame resolution
    out.confidence  (H, W) uint8, max posterior * 255, frame resolution
    out.posteriors  (NUM_CLASSES, h, w) float32 softmax, h, w = input_size / 4
    out.relief      (h, w) float32 P(not flat), or None (models without the relief output channel)
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Final

import cv2
import numpy as np
import onnxruntime as ort
from nsl_schemas.taxonomy import NUM_CLASSES

from .preprocess import SegmenterError, as_rgb_uint8, to_input_tensor

__all__ = ["Segmenter", "Segmentation", "SegmenterError", "DEFAULT_MODEL_PATH", "softmax_posteriors", "resolve_model_path"]

def _shipped_model() -> Path:
    """The INT8 model shipped as package data (`nsl_segmenter.models`; `services/segmenter/models/`)."""
    try:
        return Path(str(resources.files("nsl_segmenter.models").joinpath("segformer_b0_int8.onnx")))
    except ModuleNotFoundError:  # a source tree on sys.path without an install
        return Path(__file__).resolve().parent.parent / "models" / "segformer_b0_int8.onnx"


DEFAULT_MODEL_PATH: Final[Path] = _shipped_model()
MODEL_ENV: Final[str] = "NSL_SEGMENTER_MODEL"  # overrides the default model path


@dataclass(frozen=True)
class Segmentation:
    """One frame's segmentation.

    labels:      (H, W) uint8 class ids at the input frame's resolution (nearest upsampling of the
                 1/4-resolution argmax).
    confidence:  (H, W) uint8, max class posterior * 255 (rounded), frame resolution.
    posteriors:  (NUM_CLASSES, h, w) float32 softmax over classes at 1/4 of the network input
                 (h = input_size[0] // 4, w = input_size[1] // 4); sums to 1 over axis 0.
    input_size:  (H_in, W_in) network input in px the frame was resized to.
    inference_ms: wall time of preprocess + ONNX Runtime + postprocess, ms.
    relief:      (h, w) float32 P(not flat) in [0, 1] on the posteriors' grid (sigmoid of the model's
                 extra output channel NUM_CLASSES, trained on nsl_sim.relief.not_flat_mask), or None
                 when the model has only the NUM_CLASSES class channels.
    """

    labels: np.ndarray
    confidence: np.ndarray
    posteriors: np.ndarray
    input_size: tuple[int, int]
    inference_ms: float
    relief: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.labels.ndim != 2 or self.labels.dtype != np.uint8:
            raise SegmenterError(f"labels must be (H, W) uint8, got {self.labels.shape} {self.labels.dtype}")
        if self.confidence.shape != self.labels.shape or self.confidence.dtype != np.uint8:
            raise SegmenterError(
                f"confidence must be {self.labels.shape} uint8, got {self.confidence.shape} {self.confidence.dtype}"
            )
        if self.posteriors.ndim != 3 or self.posteriors.shape[0] != NUM_CLASSES:
            raise SegmenterError(f"posteriors must be ({NUM_CLASSES}, h, w), got {self.posteriors.shape}")
        if self.relief is not None and self.relief.shape != self.posteriors.shape[1:]:
            raise SegmenterError(f"relief must be {self.posteriors.shape[1:]}, got {self.relief.shape}")


def softmax_posteriors(logits: np.ndarray) -> np.ndarray:
    """(C, h, w) logits -> (C, h, w) float32 softmax over axis 0."""
    z = logits.astype(np.float32, copy=True)
    z -= z.max(axis=0, keepdims=True)
    np.exp(z, out=z)
    z /= z.sum(axis=0, keepdims=True)
    return z


def resolve_model_path(model_path: str | os.PathLike[str] | None) -> Path:
    """The ONNX file a `Segmenter(model_path)` loads (None = $NSL_SEGMENTER_MODEL or the shipped
    model); SegmenterError naming the path when it is not a file."""
    if model_path is None:
        model_path = os.environ.get(MODEL_ENV) or DEFAULT_MODEL_PATH
    path = Path(model_path)
    if not path.is_file():
        raise SegmenterError(
            f"segmenter model file not found: {path} (expected an ONNX SegFormer exported by "
            "nsl_segmenter.export; the shipped one is services/segmenter/models/segformer_b0_int8.onnx)"
        )
    return path


class Segmenter:
    """SegFormer-B0 ONNX model on ONNX Runtime's CPU provider.

    model_path: ONNX file with input `pixel_values` (1, 3, H_in, W_in) float32 and output `logits`
                (1, NUM_CLASSES, H_in/4, W_in/4), or NUM_CLASSES + 1 channels where the last is the relief
                logit; None = $NSL_SEGMENTER_MODEL or the shipped INT8 model.
    threads:    ONNX Runtime intra-op threads (1 or 2 on the companion computer).
    upsample:   how labels / confidence reach frame resolution: "nearest" (default) resizes the
                1/4-resolution argmax; "bilinear" resizes the posteriors first, sharper on small
                objects (people are a few px wide) at ~10 ms more per 480x640 frame.
    """

    def __init__(self, model_path: str | os.PathLike[str] | None = None, *, threads: int = 1,
                 upsample: str = "nearest") -> None:
        if not isinstance(threads, int) or isinstance(threads, bool) or threads < 1:
            raise SegmenterError(f"threads must be an int >= 1, got {threads!r}")
        if upsample not in ("nearest", "bilinear"):
            raise SegmenterError(f"upsample must be 'nearest' or 'bilinear', got {upsample!r}")
        self.upsample = upsample
        self.model_path = resolve_model_path(model_path)
        opts = ort.SessionOptions()
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        # Spinning worker threads steal the other stages' core between frames.
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        try:
            self._session = ort.InferenceSession(str(self.model_path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for bad files
            raise SegmenterError(f"could not load segmenter model {self.model_path}: {exc}") from exc
        self.threads = threads
        inp = self._session.get_inputs()[0]
        shape = inp.shape
        if len(shape) != 4 or not all(isinstance(d, int) for d in shape[2:]) or shape[1] != 3:
            raise SegmenterError(
                f"model {self.model_path} input must be static (1, 3, H, W), got {inp.name} {shape}"
            )
        self._input_name = inp.name
        self.input_size: tuple[int, int] = (int(shape[2]), int(shape[3]))
        out = self._session.get_outputs()[0]
        self._output_name = out.name
        if len(out.shape) != 4 or out.shape[1] not in (NUM_CLASSES, NUM_CLASSES + 1):
            raise SegmenterError(
                f"model {self.model_path} output must be (1, {NUM_CLASSES}, h, w) or (1, {NUM_CLASSES + 1}, h, w) "
                f"with relief, got {out.name} {out.shape}"
            )
        self.has_relief: bool = out.shape[1] == NUM_CLASSES + 1
        self.metadata: dict[str, str] = dict(self._session.get_modelmeta().custom_metadata_map)

    def logits(self, rgb: np.ndarray) -> np.ndarray:
        """Raw network output for one image: (NUM_CLASSES [+ 1 relief], H_in/4, W_in/4) float32."""
        x = to_input_tensor(as_rgb_uint8(rgb), self.input_size)
        return self._session.run([self._output_name], {self._input_name: x})[0][0]

    def segment(self, rgb: np.ndarray) -> Segmentation:
        """Segment one frame. rgb: (H, W, 3) uint8 RGB; (H, W) / (H, W, 1) gray and (H, W, 4) RGBA too."""
        t0 = time.perf_counter()
        img = as_rgb_uint8(rgb)
        h, w = img.shape[:2]
        x = to_input_tensor(img, self.input_size)
        logits = self._session.run([self._output_name], {self._input_name: x})[0][0]
        relief = None
        if self.has_relief:
            z = np.clip(logits[NUM_CLASSES], -30.0, 30.0)
            relief = (1.0 / (1.0 + np.exp(-z))).astype(np.float32)
            logits = logits[:NUM_CLASSES]
        post = softmax_posteriors(logits)
        # argmax + max-prob at 1/4 resolution, then nearest resize: upsampling all logits first costs
        # ~10x as much for a boundary-only difference (docs/DESIGN.md#perception).
        if self.upsample == "nearest":
            low_labels = post.argmax(axis=0).astype(np.uint8)
            low_conf = np.rint(post.max(axis=0) * 255.0).astype(np.uint8)
            labels = cv2.resize(low_labels, (w, h), interpolation=cv2.INTER_NEAREST)
            conf = cv2.resize(low_conf, (w, h), interpolation=cv2.INTER_NEAREST)
        else:
            full = cv2.resize(np.ascontiguousarray(post.transpose(1, 2, 0)), (w, h), interpolation=cv2.INTER_LINEAR)
            full = full.reshape(h, w, -1)  # cv2 drops the channel axis of a single-pixel result
            labels = full.argmax(axis=2).astype(np.uint8)
            conf = np.rint(full.max(axis=2) * 255.0).astype(np.uint8)
        ms = (time.perf_counter() - t0) * 1e3
        return Segmentation(labels=labels, confidence=conf, posteriors=post, input_size=self.input_size, inference_ms=ms,
                            relief=relief)
