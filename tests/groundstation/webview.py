"""Rendering the ground station's web viewer in headless Chromium and reading the picture back.

`wait_for_colours` screenshots the page until the colours asked for are on it (the viewer loads its
Wasm, then the data, which on a loaded machine takes a minute or more), then returns the picture;
`colour_pixels` counts the pixels near a colour.
"""

from __future__ import annotations

import io
import time
import urllib.parse
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .chromium import Browser

__all__ = ["viewer_url", "decode_png", "colour_pixels", "wait_for_colours"]


def viewer_url(web_port: int, grpc_port: int) -> str:
    """The served web viewer, connected to the served gRPC stream."""
    proxy = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    return f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(proxy, safe='')}"


def decode_png(png: bytes) -> np.ndarray:
    """(H, W, 3) uint8 RGB of a PNG screenshot."""
    from PIL import Image  # the ground station's jpeg extra; the tests' environment has it

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))


def colour_pixels(rgb: np.ndarray, colour: tuple[int, int, int], tol: int = 12) -> int:
    """How many pixels of (H, W, 3) `rgb` are within `tol` of `colour` in every channel."""
    diff = np.abs(rgb.astype(np.int16) - np.array(colour, np.int16)[None, None, :])
    return int(np.count_nonzero(diff.max(axis=2) <= tol))


def wait_for_colours(browser: Browser, url: str, want: Mapping[str, tuple[tuple[int, int, int], int]], *,
                     deadline_s: float = 300.0, period_s: float = 10.0,
                     save: Path | None = None) -> tuple[np.ndarray, dict[str, int]]:
    """Opens `url` and screenshots it every `period_s` until every `want` entry (name -> (colour,
    least pixel count)) is met or `deadline_s` passed; returns the last picture and its counts
    (the caller asserts on them). `save`: the last screenshot is written there too."""
    browser.goto(url)
    end = time.monotonic() + deadline_s
    while True:
        time.sleep(period_s)
        png = browser.screenshot(save)
        rgb = decode_png(png)
        counts = {name: colour_pixels(rgb, colour) for name, (colour, _) in want.items()}
        if all(counts[name] >= least for name, (_, least) in want.items()) or time.monotonic() >= end:
            return rgb, counts
