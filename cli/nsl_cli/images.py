"""Image files the CLI reads: their size from the header, checked before any pixel is decoded.

A PNG that claims 100000 x 100000 px would otherwise make the decoder try to allocate 30 GB; a
1 x 1 px image has no ground to assess. `check_image_file` reads only the header (PNG IHDR, JPEG
SOFn, BMP info header) and refuses sizes outside [MIN_IMAGE_SIDE, MAX_IMAGE_SIDE] px a side.
"""

from __future__ import annotations

import struct
from pathlib import Path

from nsl_schemas.messages import MAX_IMAGE_SIDE

__all__ = ["MIN_IMAGE_SIDE", "MAX_IMAGE_SIDE", "ImageFileError", "header_size", "check_image_file"]

# The smallest frame the pipeline assesses: the PSSG's work grid is 1/4 of it and the ranker needs
# a clearance disk of a few px on that grid.
MIN_IMAGE_SIDE = 32
_PNG = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (baseline, progressive, lossless, ...); C4, C8 and CC are not frames.
_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})


class ImageFileError(ValueError):
    """An image file the CLI will not decode; the message is one line naming the file."""


def _jpeg_size(f) -> tuple[int, int] | None:
    f.seek(2)
    for _ in range(10_000):  # segments before the frame header (EXIF, ICC, tables ...)
        b = f.read(1)
        while b == b"\xff":  # fill bytes
            b = f.read(1)
        if not b:
            return None
        marker = b[0]
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length
            if f.read(1) != b"\xff":
                return None
            continue
        seg = f.read(2)
        if len(seg) != 2:
            return None
        (length,) = struct.unpack(">H", seg)
        if marker in _SOF:
            body = f.read(5)
            if len(body) != 5:
                return None
            h, w = struct.unpack(">HH", body[1:5])
            return w, h
        if length < 2:
            return None
        f.seek(length - 2, 1)
        if f.read(1) != b"\xff":
            return None
    return None


def header_size(path: Path) -> tuple[int, int] | None:
    """(width, height) px from a PNG, JPEG or BMP header; None when the file is none of them."""
    with open(path, "rb") as f:
        head = f.read(26)
        if head.startswith(_PNG) and head[12:16] == b"IHDR" and len(head) >= 24:
            return struct.unpack(">II", head[16:24])
        if head.startswith(b"\xff\xd8\xff"):
            return _jpeg_size(f)
        if head.startswith(b"BM") and len(head) >= 26:
            w, h = struct.unpack("<ii", head[18:26])
            return abs(w), abs(h)  # a negative height is a top-down bitmap
    return None


def check_image_file(path: Path, min_side: int = MIN_IMAGE_SIDE, max_side: int = MAX_IMAGE_SIDE) -> tuple[int, int]:
    """(width, height) of an image file that may be decoded; raises ImageFileError otherwise."""
    try:
        size = header_size(path)
    except OSError as exc:
        raise ImageFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if size is None:
        raise ImageFileError(f"{path}: not a readable image (PNG, JPEG or BMP)")
    w, h = size
    if w > max_side or h > max_side:
        raise ImageFileError(f"{path}: is {w}x{h} px; at most {max_side}x{max_side} px is read")
    if w < min_side or h < min_side:
        raise ImageFileError(f"{path}: is {w}x{h} px; an image must be at least {min_side}x{min_side} px")
    return w, h
