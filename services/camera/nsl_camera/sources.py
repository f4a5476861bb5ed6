"""Frame sources named by a URL-like string.

- ``sim://SUITE/INDEX`` (optionally ``?run=R&frames=T&size=HxW``): a simulator scenario, with
  exact intrinsics and altitude;
- a folder of images (sorted by name), a single image file, or a video file;
- a frames file (``.npz``: ``rgb`` (N, H, W, 3) uint8 and per frame ``fx``, ``fy``, ``cx``, ``cy``,
  ``altitude`` in px and m), as `nsl_eval.bench.render_frames` writes it: `nsl bench run` sends
  its stage processes the frames its in-process pipeline ran on;
- an integer (``0``): an OpenCV camera index.

Sources without their own calibration get intrinsics from a horizontal field of view.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import parse_qs, urlparse

import cv2
import numpy as np
from nsl_schemas import Attitude, Intrinsics

__all__ = ["SourceError", "SourceFrame", "open_source", "intrinsics_from_hfov", "IMAGE_SUFFIXES"]

IMAGE_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp"})
VIDEO_SUFFIXES = frozenset({".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v"})
FRAMES_KEYS = ("rgb", "fx", "fy", "cx", "cy", "altitude")  # a frames file's arrays (`_frames_file`)


class SourceError(ValueError):
    """A source that cannot be opened or read; the message names it."""


@dataclass(frozen=True)
class SourceFrame:
    rgb: np.ndarray  # (H, W, 3) uint8 RGB
    intrinsics: Intrinsics
    altitude_m: float | None = None
    attitude: Attitude | None = None
    name: str = ""


def intrinsics_from_hfov(width: int, height: int, hfov_deg: float) -> Intrinsics:
    """Square pixels, principal point at the centre."""
    if not 1.0 < hfov_deg < 179.0:
        raise SourceError(f"horizontal field of view must be in (1, 179) degrees, got {hfov_deg}")
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    return Intrinsics(fx=f, fy=f, cx=width / 2, cy=height / 2, width=width, height=height)


def read_image(path: Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB; raises SourceError naming the file."""
    data = np.fromfile(str(path), dtype=np.uint8) if path.is_file() else None
    if data is None:
        raise SourceError(f"{path}: no such file")
    img = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if img is None:
        raise SourceError(f"{path}: not a readable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _sim_frames(url: str, size: tuple[int, int]) -> Iterator[SourceFrame]:
    parsed = urlparse(url)
    suite, index_text = parsed.netloc, parsed.path.strip("/")
    try:
        index = int(index_text)
    except ValueError:
        raise SourceError(f"{url}: expected sim://SUITE/INDEX with an integer index") from None
    query = {k: v[-1] for k, v in parse_qs(parsed.query).items()}
    try:
        run, frames = int(query.get("run", 0)), int(query.get("frames", 5))
        if "size" in query:
            h, w = (int(v) for v in query["size"].lower().split("x"))
            size = (h, w)
    except ValueError:
        raise SourceError(f"{url}: run and frames must be integers, size HxW (e.g. 480x640)") from None
    try:
        import nsl_sim
    except ImportError:
        raise SourceError(f"{url}: the simulator is not installed (pip install nsl-sim)") from None
    if suite not in nsl_sim.SUITES:
        raise SourceError(f"{url}: unknown suite {suite!r}; known: {', '.join(nsl_sim.SUITES)}")
    try:
        scenario = nsl_sim.render_scenario(suite=suite, index=index, run=run, frames=frames, size=size)
    except (ValueError, IndexError) as exc:
        raise SourceError(f"{url}: {exc}") from None
    for k, f in enumerate(scenario.frames):
        yield SourceFrame(
            rgb=f.rgb,
            intrinsics=f.intrinsics,  # the simulator's camera is an nsl_schemas Intrinsics of the frame's size
            altitude_m=float(f.altitude_m),
            attitude=Attitude(roll=float(f.roll), pitch=float(f.pitch), yaw=float(f.yaw)),
            name=f"{suite}/{index}/run{run}/frame{k}",
        )


def _files(paths: list[Path], hfov_deg: float, altitude_m: float | None) -> Iterator[SourceFrame]:
    for path in paths:
        rgb = read_image(path)
        yield SourceFrame(rgb=rgb, intrinsics=intrinsics_from_hfov(rgb.shape[1], rgb.shape[0], hfov_deg),
                          altitude_m=altitude_m, name=str(path))


def _frames_file(path: Path) -> Iterator[SourceFrame]:
    """The frames of an .npz frames file (`FRAMES_KEYS`), in order; no attitude (level camera)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in FRAMES_KEYS if k not in data.files]
            if missing:
                raise SourceError(f"{path}: a frames file needs arrays {', '.join(FRAMES_KEYS)}; missing {', '.join(missing)}")
            arrays = {k: data[k] for k in FRAMES_KEYS}
    except (OSError, ValueError) as exc:  # not a zip, a truncated member, an object array
        raise SourceError(f"{path}: not a readable frames file ({exc})") from None
    rgb = arrays["rgb"]
    n = rgb.shape[0] if rgb.ndim == 4 else 0
    if rgb.dtype != np.uint8 or rgb.ndim != 4 or rgb.shape[3] != 3:
        raise SourceError(f"{path}: rgb must be (N, H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    for k in FRAMES_KEYS[1:]:
        if arrays[k].shape != (n,) or not np.isfinite(arrays[k]).all():
            raise SourceError(f"{path}: {k} must hold one finite number per frame ({n}), got shape {arrays[k].shape}")
    h, w = rgb.shape[1:3]
    for i in range(n):
        try:
            intr = Intrinsics(fx=float(arrays["fx"][i]), fy=float(arrays["fy"][i]), cx=float(arrays["cx"][i]),
                              cy=float(arrays["cy"][i]), width=int(w), height=int(h))
        except ValueError as exc:
            raise SourceError(f"{path}: frame {i}: {exc}") from None
        yield SourceFrame(rgb=rgb[i], intrinsics=intr, altitude_m=float(arrays["altitude"][i]), name=f"{path.name}#{i}")


def _capture(target: str | int, hfov_deg: float, altitude_m: float | None) -> Iterator[SourceFrame]:
    cap = cv2.VideoCapture(target)
    if not cap.isOpened():
        raise SourceError(f"{target}: cannot open video source")
    try:
        n = 0
        while True:
            ok, bgr = cap.read()
            if not ok:
                return
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            yield SourceFrame(rgb=rgb, intrinsics=intrinsics_from_hfov(rgb.shape[1], rgb.shape[0], hfov_deg),
                              altitude_m=altitude_m, name=f"{target}#{n}")
            n += 1
    finally:
        cap.release()


def open_source(
    spec: str,
    *,
    size: tuple[int, int] = (480, 640),
    hfov_deg: float = 78.0,
    altitude_m: float | None = None,
) -> Iterator[SourceFrame]:
    """Frames from `spec` (see module doc). `size` (H, W) applies to simulator scenarios only.

    Opening errors (missing file, unknown suite) raise SourceError before the first frame.
    """
    if spec.startswith("sim://"):
        gen = _sim_frames(spec, size)
    elif spec.isdigit():
        gen = _capture(int(spec), hfov_deg, altitude_m)
    else:
        path = Path(spec)
        if path.is_dir():
            files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise SourceError(f"{path}: folder holds no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
            gen = _files(files, hfov_deg, altitude_m)
        elif not path.exists():
            raise SourceError(f"{path}: no such file or folder")
        elif path.suffix.lower() in IMAGE_SUFFIXES:
            gen = _files([path], hfov_deg, altitude_m)
        elif path.suffix.lower() in VIDEO_SUFFIXES:
            gen = _capture(str(path), hfov_deg, altitude_m)
        elif path.suffix.lower() == ".npz":
            gen = _frames_file(path)
        else:
            raise SourceError(f"{path}: not an image, video, frames file (.npz) or folder (suffix {path.suffix or 'none'})")
    return _primed(gen)


def _primed(gen: Iterator[SourceFrame]) -> Iterator[SourceFrame]:
    """Pulls the first frame now so opening errors surface at open time, not mid-run."""
    try:
        first = next(gen)
    except StopIteration:
        return iter(())

    def chain() -> Iterator[SourceFrame]:
        yield first
        yield from gen

    return chain()


def paced(frames: Iterator[SourceFrame], fps: float) -> Iterator[SourceFrame]:
    """Yields frames no faster than `fps` (0 = as fast as possible)."""
    period = 1.0 / fps if fps > 0 else 0.0
    next_t = time.monotonic()
    for frame in frames:
        now = time.monotonic()
        if period and now < next_t:
            time.sleep(next_t - now)
        next_t = max(now, next_t) + period
        yield frame
