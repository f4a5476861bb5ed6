"""Image validation and the model's input normalisation, shared by runtime, training and calibration.

One definition of "what the network sees" keeps training, INT8 calibration and inference identical:
RGB uint8 -> resized to the model input (H_in, W_in) -> float32 (x / 255 - mean) / std, NCHW.
"""

from __future__ import annotations

from typing import Final

import cv2
import numpy as np

__all__ = [
    "SegmenterError",
    "MEAN",
    "STD",
    "DEFAULT_INPUT_SIZE",
    "as_rgb_uint8",
    "normalize",
    "to_input_tensor",
]

# ImageNet statistics: the SegFormer convention; the sim's colours are natural-looking enough.
MEAN: Final[np.ndarray] = np.array([0.485, 0.456, 0.406], dtype=np.float32)
STD: Final[np.ndarray] = np.array([0.229, 0.224, 0.225], dtype=np.float32)

# (H, W) of the network input: 4:3 like the camera's 480x640 frames (docs/DESIGN.md#perception). The
# sim's people, dogs and bicycles are only a few px wide at 480x640, so a smaller input (faster)
# would erase them at the model's 1/4-resolution output.
DEFAULT_INPUT_SIZE: Final[tuple[int, int]] = (384, 512)


class SegmenterError(ValueError):
    """Bad input or model for the segmenter; the message names what was wrong and what is expected."""


def as_rgb_uint8(image: object) -> np.ndarray:
    """Validate an image and return it as contiguous (H, W, 3) uint8 RGB.

    Accepts (H, W) grayscale, (H, W, 1), (H, W, 3) RGB and (H, W, 4) RGBA (alpha dropped), uint8 only.
    Raises SegmenterError for anything else (not an array, empty, wrong dtype, wrong rank/channels).
    """
    if not isinstance(image, np.ndarray):
        raise SegmenterError(
            f"image must be a numpy array (H, W, 3) uint8 RGB, got {type(image).__name__}"
        )
    if image.dtype != np.uint8:
        raise SegmenterError(
            f"image dtype must be uint8 (0..255 RGB), got {image.dtype}; "
            "convert floats with (x * 255).clip(0, 255).astype(np.uint8)"
        )
    if image.ndim not in (2, 3):
        raise SegmenterError(
            f"image must be (H, W) grayscale or (H, W, C) with C in 1, 3, 4; got shape {image.shape}"
        )
    if image.shape[0] == 0 or image.shape[1] == 0:
        raise SegmenterError(f"image is empty: shape {image.shape}")
    if image.ndim == 2:
        return np.ascontiguousarray(np.repeat(image[:, :, None], 3, axis=2))
    channels = image.shape[2]
    if channels == 1:
        return np.ascontiguousarray(np.repeat(image, 3, axis=2))
    if channels == 3:
        return np.ascontiguousarray(image)
    if channels == 4:
        return np.ascontiguousarray(image[:, :, :3])
    raise SegmenterError(
        f"image must have 1, 3 or 4 channels (gray, RGB, RGBA); got shape {image.shape}"
    )


def normalize(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (3, H, W) float32 normalised with MEAN / STD."""
    x = rgb.astype(np.float32) * np.float32(1.0 / 255.0)
    x -= MEAN
    x /= STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def to_input_tensor(rgb: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 RGB -> (1, 3, H_in, W_in) float32 network input.

    Downscaling uses INTER_AREA (anti-aliased), upscaling INTER_LINEAR.
    """
    h_in, w_in = input_size
    h, w = rgb.shape[:2]
    if (h, w) != (h_in, w_in):
        interp = cv2.INTER_AREA if (h >= h_in and w >= w_in) else cv2.INTER_LINEAR
        rgb = cv2.resize(rgb, (w_in, h_in), interpolation=interp)
    return normalize(rgb)[None]
