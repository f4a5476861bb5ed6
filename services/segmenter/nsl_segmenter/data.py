"""Training and evaluation data from the simulator, plus augmentation (numpy / OpenCV only).

- `CropStream`: the training stream. Group g renders one fresh `train` scene (index seed * 1e9 + g,
  so every group is a new scene and the stream is a pure function of (seed, g)) and cuts
  `crops_per_scene` augmented crops from it; with probability `rare_p` a crop is centred on an
  instance of a rare hazard class (`RARE_CLASSES`). With a fixed cache instead (the old recipe),
  a group picks one of the cached samples.
- `render_train_cache`: pre-renders `render_training_sample(i)` for i < n into memory-mappable .npy
  files under data/ (the old fixed-sample recipe).
- `val_frames`: full frames of `val` scenarios (`render_scenario`), the evaluation and calibration set.
- `Augmenter`: scale, rotation, flip, crop (one affine warp), colour jitter, blur, noise.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from nsl_schemas.taxonomy import CLASS_ID, NUM_CLASSES

from .metrics import IGNORE

__all__ = ["render_train_cache", "load_train_cache", "val_frames", "iter_val_frames", "Augmenter",
           "class_frequencies", "CropStream", "RARE_CLASSES", "SCENES_PER_SEED", "render_train_scene",
           "rare_centre", "stream_class_frequencies"]

# Small hazards the shipped model misses (MODEL_CARD.md: person 0.13, fence / obstacle 0.01 IoU).
RARE_CLASSES: tuple[int, ...] = tuple(CLASS_ID[n] for n in ("person", "dog", "bicycle", "obstacle", "fence", "rocks"))
SCENES_PER_SEED = 1_000_000_000  # the stream of seed s renders train scenes s * 1e9 + g


def _render_one(args: tuple[int, tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    from nsl_sim import render_training_sample

    index, size = args
    img, lab = render_training_sample(index, size=size)
    return np.asarray(img, dtype=np.uint8), np.asarray(lab, dtype=np.uint8)


def render_train_cache(
    cache_dir: Path, n: int, size: tuple[int, int], *, workers: int = 2, progress: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Render train samples 0..n-1 at `size` (H, W) once and keep them as .npy under cache_dir.

    Returns memory-mapped (n, H, W, 3) uint8 RGB and (n, H, W) uint8 class ids.
    """
    cache_dir = Path(cache_dir)
    cache_dir.mkdir(parents=True, exist_ok=True)
    img_path = cache_dir / f"train_{size[0]}x{size[1]}_n{n}_rgb.npy"
    lab_path = cache_dir / f"train_{size[0]}x{size[1]}_n{n}_lab.npy"
    if img_path.exists() and lab_path.exists():
        return load_train_cache(img_path, lab_path)
    imgs = np.lib.format.open_memmap(img_path.with_suffix(".tmp.npy"), "w+", np.uint8, (n, *size, 3))
    labs = np.lib.format.open_memmap(lab_path.with_suffix(".tmp.npy"), "w+", np.uint8, (n, *size))
    jobs = [(i, size) for i in range(n)]
    bar = _progress(n, "render train cache") if progress else None
    with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
        for i, (img, lab) in enumerate(pool.map(_render_one, jobs, chunksize=8)):
            imgs[i] = img
            labs[i] = lab
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    imgs.flush()
    labs.flush()
    del imgs, labs
    img_path.with_suffix(".tmp.npy").rename(img_path)
    lab_path.with_suffix(".tmp.npy").rename(lab_path)
    return load_train_cache(img_path, lab_path)


def load_train_cache(img_path: Path, lab_path: Path) -> tuple[np.ndarray, np.ndarray]:
    return np.load(img_path, mmap_mode="r"), np.load(lab_path, mmap_mode="r")


def _progress(total: int, desc: str):  # tqdm only exists in the train / dev environments
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc=desc, dynamic_ncols=True)


def render_train_scene(index: int, size: tuple[int, int], relief: bool = False
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Train scene `index` at `size` (H, W): rgb (H, W, 3) uint8, labels (H, W) uint8 and, with
    `relief`, the not-flat mask (H, W) uint8 0/1 of `nsl_sim.relief.not_flat_mask` (else None).

    The relief target needs the frame's height and GSD, which only `render_scenario` returns (same
    world, camera and look as `render_training_sample`, plus the ground-truth work)."""
    if not relief:
        from nsl_sim import render_training_sample

        img, lab = render_training_sample(int(index), size=tuple(size))
        return np.asarray(img, np.uint8), np.asarray(lab, np.uint8), None
    from nsl_sim import render_scenario
    from nsl_sim.relief import not_flat_mask

    fr = render_scenario("train", int(index), frames=1, size=tuple(size)).frames[-1]
    mask = not_flat_mask(fr.height, fr.gsd).astype(np.uint8)
    return np.asarray(fr.rgb, np.uint8), np.asarray(fr.labels, np.uint8), mask


def rare_centre(lab: np.ndarray, rng: np.random.Generator, classes: tuple[int, ...] = RARE_CLASSES
                ) -> tuple[float, float] | None:
    """(row, col) px of a random pixel of a random instance of a random rare class present in `lab`.

    Class first, then instance (8-connected component), then pixel: a scene with one person and
    forty fence posts still centres on the person as often as on the fence. None if none present."""
    present = [c for c in classes if (lab == c).any()]
    if not present:
        return None
    c = present[int(rng.integers(len(present)))]
    n, comp = cv2.connectedComponents((lab == c).astype(np.uint8), connectivity=8)
    ys, xs = np.nonzero(comp == int(rng.integers(1, n)))
    j = int(rng.integers(len(ys)))
    return float(ys[j]), float(xs[j])


@dataclass(frozen=True)
class CropStream:
    """Training crops as a pure function of (seed, group index g); see the module docstring.

    render_size: (H, W) px the scenes are rendered at; the augmenter's base_scale maps them to the
    network's inference scale. cache: (imgs (N, H, W, 3), labs (N, H, W)) fixed samples, or None for
    fresh scenes. relief: also return the not-flat target (fresh scenes only).
    """

    augmenter: Augmenter
    render_size: tuple[int, int]
    seed: int = 0
    crops_per_scene: int = 4
    rare_p: float = 0.5
    rare_classes: tuple[int, ...] = RARE_CLASSES
    relief: bool = False
    cache: tuple[np.ndarray, np.ndarray] | None = None

    def scene_index(self, g: int) -> int:
        return self.seed * SCENES_PER_SEED + int(g)

    def scene(self, g: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        if self.cache is not None:
            i = int(rng.integers(len(self.cache[0])))
            return np.asarray(self.cache[0][i]), np.asarray(self.cache[1][i]), None
        return render_train_scene(self.scene_index(g), self.render_size, self.relief)

    def group(self, g: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Group g: imgs (k, h, w, 3) uint8, labels (k, h, w) uint8, relief (k, h, w) uint8 0/1/IGNORE or None."""
        rng = np.random.default_rng([self.seed, int(g)])
        img, lab, rel = self.scene(g, rng)
        imgs, labs, rels = [], [], []
        for _ in range(self.crops_per_scene):
            centre = rare_centre(lab, rng, self.rare_classes) if self.rare_p > 0 and rng.random() < self.rare_p else None
            a, b, r = self.augmenter.cut(img, lab, rng, centre=centre, aux=rel)
            imgs.append(a)
            labs.append(b)
            rels.append(r)
        return np.stack(imgs), np.stack(labs), (np.stack(rels) if rel is not None else None)


def _scene_labels(args: tuple[CropStream, int]) -> np.ndarray:
    stream, g = args
    return stream.scene(g, np.random.default_rng([stream.seed, g]))[1]


def stream_class_frequencies(stream: CropStream, n: int, *, workers: int = 2) -> np.ndarray:
    """(NUM_CLASSES,) pixel frequency of the full scenes of groups 0..n-1 (rendered in `workers` processes)."""
    counts = np.zeros(NUM_CLASSES, np.float64)
    with ProcessPoolExecutor(max_workers=max(1, workers)) as pool:
        for lab in pool.map(_scene_labels, [(stream, g) for g in range(n)]):
            counts += np.bincount(lab.reshape(-1), minlength=256)[:NUM_CLASSES]
    return counts / max(counts.sum(), 1.0)


def iter_val_frames(
    n_scenarios: int, *, frames: int = 5, run: int = 0, size: tuple[int, int] = (480, 640), start: int = 0,
    every: int = 1, suite: str = "val",
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield (rgb (H, W, 3) uint8, labels (H, W) uint8) of frames k = 0, every, 2*every.. < frames of
    scenarios start..start+n_scenarios-1 of `suite`."""
    from nsl_sim import render_scenario

    for i in range(start, start + n_scenarios):
        sc = render_scenario(suite=suite, index=i, run=run, frames=frames, size=size)
        for k in range(0, len(sc.frames), every):
            fr = sc.frames[k]
            yield np.asarray(fr.rgb, dtype=np.uint8), np.asarray(fr.labels, dtype=np.uint8)


def _val_scenario(job: tuple) -> list[tuple[np.ndarray, np.ndarray]]:
    i, frames, run, size, every = job
    return list(iter_val_frames(1, frames=frames, run=run, size=size, every=every, start=i))


def val_frames(
    cache_dir: Path | None, n_scenarios: int, *, frames: int = 5, run: int = 0,
    size: tuple[int, int] = (480, 640), every: int = 1, start: int = 0, workers: int = 1,
) -> list[tuple[np.ndarray, np.ndarray]]:
    """All frames `iter_val_frames` yields, cached as one .npz under cache_dir when given; `workers`
    processes render the scenarios in parallel."""
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / f"val_s{start}_n{n_scenarios}_f{frames}_e{every}_r{run}_{size[0]}x{size[1]}.npz"
        if path.exists():
            z = np.load(path)
            return list(zip(z["rgb"], z["labels"], strict=True))
    if workers > 1:
        jobs = [(i, frames, run, size, every) for i in range(start, start + n_scenarios)]
        with ProcessPoolExecutor(max_workers=workers) as pool:
            out = [f for part in pool.map(_val_scenario, jobs) for f in part]
    else:
        out = list(iter_val_frames(n_scenarios, frames=frames, run=run, size=size, every=every, start=start))
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, rgb=np.stack([a for a, _ in out]), labels=np.stack([b for _, b in out]))
    return out


def class_frequencies(labels: np.ndarray, num_classes: int, *, sample: int = 512) -> np.ndarray:
    """Pixel frequency per class over up to `sample` label maps of an (N, H, W) stack; sums to 1."""
    step = max(1, len(labels) // sample)
    counts = np.zeros(num_classes, dtype=np.float64)
    for i in range(0, len(labels), step):
        counts += np.bincount(np.asarray(labels[i]).reshape(-1), minlength=256)[:num_classes]
    return counts / max(counts.sum(), 1.0)


@dataclass(frozen=True)
class Augmenter:
    """Random geometric + photometric augmentation producing (crop_h, crop_w) training crops.

    scale: zoom range relative to `base_scale` (the factor that maps a source image to the network's
    inference resolution); rotation in degrees; flips horizontal and vertical (nadir-ish views have no
    preferred up). Out-of-image label pixels become IGNORE (255).
    """

    crop: tuple[int, int] = (256, 256)
    base_scale: float = 1.0
    scale: tuple[float, float] = (0.7, 1.5)
    rotation_deg: float = 30.0
    flip: bool = True
    brightness: float = 0.25
    contrast: float = 0.25
    saturation: float = 0.3
    hue_deg: float = 8.0
    blur_p: float = 0.3
    noise_p: float = 0.4
    noise_sigma: float = 8.0

    def __call__(self, img: np.ndarray, lab: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """img (H, W, 3) uint8 RGB, lab (H, W) uint8 -> crop-sized copies."""
        out_img, out_lab, _ = self.cut(img, lab, rng)
        return out_img, out_lab

    def cut(self, img: np.ndarray, lab: np.ndarray, rng: np.random.Generator, *,
            centre: tuple[float, float] | None = None, aux: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """As `__call__`, optionally centred near `centre` (row, col) px of the source (within a
        quarter crop, so the object is not always dead centre) and warping `aux` (H, W) uint8 like
        the labels (nearest, IGNORE outside the image). Returns (img, lab, aux or None)."""
        ch, cw = self.crop
        h, w = lab.shape
        # log-uniform zoom so zooming in and out are equally likely
        s = self.base_scale * math.exp(rng.uniform(math.log(self.scale[0]), math.log(self.scale[1])))
        ang = rng.uniform(-self.rotation_deg, self.rotation_deg)
        # choose the crop centre in the source so that the crop mostly overlaps the image
        half_src_h, half_src_w = 0.5 * ch / s, 0.5 * cw / s
        if centre is None:
            cy = rng.uniform(min(half_src_h, h / 2), max(h - half_src_h, h / 2))
            cx = rng.uniform(min(half_src_w, w / 2), max(w - half_src_w, w / 2))
        else:
            cy = centre[0] + rng.uniform(-0.5, 0.5) * half_src_h
            cx = centre[1] + rng.uniform(-0.5, 0.5) * half_src_w
        m = cv2.getRotationMatrix2D((cx, cy), ang, s)
        m[0, 2] += cw / 2 - cx
        m[1, 2] += ch / 2 - cy
        if self.flip and rng.random() < 0.5:
            m = np.array([[-1, 0, cw - 1], [0, 1, 0]], dtype=np.float64) @ np.vstack([m, [0, 0, 1]])
        if self.flip and rng.random() < 0.5:
            m = np.array([[1, 0, 0], [0, -1, ch - 1]], dtype=np.float64) @ np.vstack([m, [0, 0, 1]])
        interp = cv2.INTER_AREA if s < 0.8 else cv2.INTER_LINEAR
        out_img = cv2.warpAffine(img, m, (cw, ch), flags=interp, borderMode=cv2.BORDER_REFLECT_101)
        out_lab = cv2.warpAffine(lab, m, (cw, ch), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                                 borderValue=IGNORE)
        out_aux = None if aux is None else cv2.warpAffine(aux, m, (cw, ch), flags=cv2.INTER_NEAREST,
                                                          borderMode=cv2.BORDER_CONSTANT, borderValue=IGNORE)
        return self._photometric(out_img, rng), out_lab, out_aux

    def _photometric(self, img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        x = img.astype(np.float32)
        if self.saturation or self.hue_deg:
            hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV_FULL).astype(np.float32)
            hsv[..., 0] = (hsv[..., 0] + rng.uniform(-self.hue_deg, self.hue_deg) * 256.0 / 360.0) % 256.0
            hsv[..., 1] *= rng.uniform(1 - self.saturation, 1 + self.saturation)
            x = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB_FULL).astype(np.float32)
        x *= rng.uniform(1 - self.brightness, 1 + self.brightness)
        mean = x.mean()
        x = (x - mean) * rng.uniform(1 - self.contrast, 1 + self.contrast) + mean
        if rng.random() < self.blur_p:
            x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.3, 1.5))
        if rng.random() < self.noise_p:
            x += rng.normal(0.0, rng.uniform(1.0, self.noise_sigma), x.shape).astype(np.float32)
        return np.clip(x, 0, 255).astype(np.uint8)
