"""Train SegFormer-B0 on the simulator's `train` suite, on the CPU or one CUDA GPU (needs the `train` extra).

    .venv-train/bin/python -m nsl_segmenter.train --init-onnx services/segmenter/models/segformer_b0_int8.onnx \\
        --max-minutes 600 --out data/segmenter/run2
    .venv-train/bin/python -m nsl_segmenter.train --resume --out data/segmenter/run2   # continue last.pt exactly

Recipe (defaults; each part has a switch, the old recipe is `--train-samples 1200 --crops-per-scene 1
--rare-p 0 --lovasz-weight 0`):
- data: fresh `train` scenes rendered on the fly by --workers DataLoader processes, each cut into
  --crops-per-scene augmented crops (`data.CropStream`; a pure function of (seed, group index));
- rare-class sampling: with probability --rare-p a crop is centred on a person / dog / bicycle /
  obstacle / fence / rocks instance;
- loss: class-weighted cross-entropy ((median frequency / frequency)^--class-weight-power, clipped
  to [0.25, 5]) + --lovasz-weight x Lovász-softmax (`losses`), which rewards small-class IoU;
- --relief: one more output channel (index NUM_CLASSES) trained with BCE against
  `nsl_sim.relief.not_flat_mask`;
- --device cuda: bf16 (or fp16 + loss scaling) autocast, cudnn autotuning.

Budget: --steps or --max-minutes of training, whichever ends first; the LR (linear warm-up, linear
decay to 1 %) follows the tighter one. Checkpoints: ckpt/last.pt every --ckpt-minutes and at every
validation (model, optimizer, loss scaler, RNG states, step, sample index, phases: --resume
continues bit for bit on the CPU); ckpt/best.pt holds fp16 weights of the best val mIoU only;
history.json the validation history and the phases. Validation: mIoU on `val` scenario frames,
evaluated exactly like the runtime (resize to the network input, argmax at 1/4 resolution, nearest
upsampling to the frame); tune on val 0-99 only.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import random
import shutil
import sys
import time
import types
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from nsl_schemas.taxonomy import CLASS_NAMES, NUM_CLASSES
from torch.utils.data import DataLoader, Dataset
from transformers import SegformerConfig, SegformerForSemanticSegmentation

from .data import Augmenter, CropStream, class_frequencies, render_train_cache, stream_class_frequencies, val_frames
from .losses import segmentation_loss
from .metrics import IGNORE, ConfusionMatrix, IoUReport
from .preprocess import DEFAULT_INPUT_SIZE, MEAN, STD, to_input_tensor

__all__ = ["TrainConfig", "build_model", "main", "cli", "evaluate_torch", "load_checkpoint_model", "class_weights"]

REPO_ROOT = Path(__file__).resolve().parents[3]
FRAME_SIZE = (480, 640)  # the camera frames the runtime sees (H, W) px
RELIEF_CHANNEL = NUM_CLASSES  # index of the optional relief (P(not flat)) output channel


@dataclass
class TrainConfig:
    out: str = str(REPO_ROOT / "data" / "segmenter")
    steps: int = 3000
    batch: int = 8
    lr: float = 6e-4
    weight_decay: float = 0.01
    warmup: int = 100
    crop: tuple[int, int] = (256, 256)
    input_size: tuple[int, int] = DEFAULT_INPUT_SIZE  # network input at inference, (H, W) px
    train_samples: int = 0  # 0 = fresh scenes on the fly; N = the old recipe's fixed samples 0..N-1
    crops_per_scene: int = 4  # crops cut from each rendered scene (batch must be a multiple)
    rare_p: float = 0.5  # probability a crop is centred on a rare-class instance
    lovasz_weight: float = 1.0  # 0 = cross-entropy only
    lovasz_stride: int = 2  # the Lovász term on every n-th row and column (CPU cost)
    freq_scenes: int = 64  # scenes the class frequencies (loss weights) are measured on
    render_size: tuple[int, int] = DEFAULT_INPUT_SIZE  # size passed to the renderer, (H, W) px
    scale: tuple[float, float] = (0.7, 1.5)
    val_scenarios: int = 8
    val_frames: int = 5  # frames per val scenario rendered; every second one is evaluated
    val_size: tuple[int, int] = FRAME_SIZE
    val_every: int = 200  # steps
    val_minutes: float = 0.0  # also validate every N minutes of training; 0 = steps only
    ckpt_minutes: float = 4.0
    seed: int = 0
    threads: int = 2
    workers: int = 1
    class_weight_power: float = 0.5  # 0 = unweighted CE; 0.5 = sqrt inverse frequency
    max_minutes: float = 0.0  # time budget: the LR schedule ends and training stops by then; 0 = no limit
    stop_at: int = 0  # stop at this step without ending the schedule (as an interruption would); 0 = off
    deadline: float = 0.0  # wall clock (time.time()) by which training ends, setup included; 0 = none
    mirror: str = ""  # a folder that gets a copy of best.pt and history.json whenever they change
    device: str = "cpu"
    amp: str = "auto"  # auto (bf16 on cuda if supported, else fp16; off on cpu) | bf16 | fp16 | off
    init_onnx: str = ""  # initialise a fresh run from this exported ONNX model (e.g. the shipped INT8 one)
    relief: bool = False
    relief_weight: float = 1.0
    # The decoder BatchNorm: "train" (batch statistics) or "frozen" (its running statistics, affine
    # part still trained); auto = frozen when initialised from ONNX, where batch statistics of crops
    # would move the function away from the model's (77 % argmax agreement at the first step).
    bn: str = "auto"
    resume: bool = False
    argv: str = ""  # the command line, recorded for the model card
    history: list[dict] = field(default_factory=list)
    phases: list[dict] = field(default_factory=list)


def build_model(num_labels: int = NUM_CLASSES, *, relief: bool = False) -> SegformerForSemanticSegmentation:
    """SegFormer-B0 (transformers' default SegformerConfig) with random weights; `relief` adds one
    output channel (index NUM_CLASSES)."""
    names = list(CLASS_NAMES) + (["relief"] if relief else [])
    cfg = SegformerConfig(
        num_labels=num_labels + int(relief),
        id2label=dict(enumerate(names)),
        label2id={n: i for i, n in enumerate(names)},
        semantic_loss_ignore_index=IGNORE,
    )
    return SegformerForSemanticSegmentation(cfg)


def fast_decode_forward(head, encoder_hidden_states: tuple[torch.Tensor, ...]) -> torch.Tensor:
    """SegformerDecodeHead.forward, same parameters and same function, ~4x fewer decoder FLOPs.

    The stock head upsamples four 256-channel maps to 1/4 resolution and fuses their 1024-channel
    concatenation with a 1x1 conv, about half of all training FLOPs at 256x256. A 1x1 conv and bilinear
    upsampling commute, and the per-stage MLP and its block of the fuse conv are both linear, so
    fold them into one (256 x C_i) map applied at each stage's own resolution, then upsample and sum.
    BatchNorm, ReLU, dropout and the classifier follow unchanged (the fold is exact in training too).
    """
    n = len(head.linear_c)
    hid = head.config.decoder_hidden_size
    w_fuse = head.linear_fuse.weight[:, :, 0, 0]  # (hid, n * hid)
    size = encoder_hidden_states[0].shape[2:]
    y = None
    for i, (f, mlp) in enumerate(zip(encoder_hidden_states, head.linear_c, strict=True)):
        wf = w_fuse[:, (n - 1 - i) * hid:(n - i) * hid]  # the stock head concatenates deepest first
        z = F.conv2d(f, (wf @ mlp.proj.weight)[:, :, None, None].to(f.dtype), (wf @ mlp.proj.bias).to(f.dtype))
        if i:
            z = F.interpolate(z, size=size, mode="bilinear", align_corners=False)
        y = z if y is None else y + z
    return head.classifier(head.dropout(head.activation(head.batch_norm(y))))


def use_fast_decoder(model: SegformerForSemanticSegmentation) -> SegformerForSemanticSegmentation:
    """Swap in `fast_decode_forward` on this model instance (state_dict unchanged)."""
    model.decode_head.forward = types.MethodType(fast_decode_forward, model.decode_head)
    return model


class _Groups(Dataset):
    """Item j: group start + j of the crop stream as uint8 numpy arrays: images (k, h, w, 3), labels
    (k, h, w) and maybe relief (k, h, w). Numpy arrays travel from the worker processes pickled through
    a pipe, not in /dev/shm as tensors do (a container's /dev/shm is often 64 MB); they become float /
    int64 tensors only on the device (`_to_input`)."""

    def __init__(self, stream: CropStream, start: int, length: int):
        self.stream, self.start, self.length = stream, start, length

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, j: int) -> tuple[torch.Tensor, ...]:
        imgs, labs, rel = self.stream.group(self.start + j)
        return (imgs, labs) if rel is None else (imgs, labs, rel)


def _to_input(x: np.ndarray, device: torch.device) -> torch.Tensor:
    """uint8 (B, h, w, 3) RGB -> float32 (B, 3, h, w) on `device`, normalised as `preprocess.normalize`."""
    x = _to_device(x, device).permute(0, 3, 1, 2).float()
    mean = torch.as_tensor(MEAN * 255.0, device=device).view(1, 3, 1, 1)
    std = torch.as_tensor(STD * 255.0, device=device).view(1, 3, 1, 1)
    return (x - mean) / std


def _to_device(a: np.ndarray, device: torch.device) -> torch.Tensor:
    t = torch.from_numpy(a)
    return t.pin_memory().to(device, non_blocking=True) if device.type == "cuda" else t


def _cat(items: list[tuple[np.ndarray, ...]]) -> tuple[np.ndarray, ...]:
    return tuple(np.concatenate(parts) for parts in zip(*items, strict=True))


def _worker_init(_: int) -> None:
    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def _progress(step: int, train_s: float, cfg: TrainConfig) -> float:
    """Fraction of the run done: by steps, or by time when --max-minutes is the tighter budget."""
    p = step / max(1, cfg.steps)
    if cfg.max_minutes:
        p = max(p, train_s / (cfg.max_minutes * 60.0))
    return p


def _lr_at(step: int, progress: float, cfg: TrainConfig) -> float:
    """Linear warm-up over `warmup` steps, then linear decay to 1 % of the peak as progress -> 1.

    Decaying on progress rather than steps alone lets a run on a shared, slower-than-planned CPU
    still finish its schedule inside its time budget."""
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    return cfg.lr * max(0.01, 1.0 - progress)


def class_weights(freq: np.ndarray, power: float) -> np.ndarray | None:
    """(NUM_CLASSES,) CE weights (median frequency / frequency)^power clipped to [0.25, 5], mean 1 over
    the classes present; None when power is 0."""
    if power <= 0:
        return None
    present = freq > 0
    w = np.ones(len(freq))
    med = np.median(freq[present])
    w[present] = np.clip((med / freq[present]) ** power, 0.25, 5.0)
    return w / w[present].mean()


def _autocast(device: torch.device, amp: torch.dtype | None):
    return torch.autocast(device_type=device.type, dtype=amp) if amp is not None else contextlib.nullcontext()


def _grad_scaler(device: torch.device, enabled: bool):
    if hasattr(torch.amp, "GradScaler"):  # torch >= 2.3
        return torch.amp.GradScaler(device.type, enabled=enabled)
    return torch.cuda.amp.GradScaler(enabled=enabled and device.type == "cuda")


def _amp_dtype(cfg: TrainConfig, device: torch.device) -> torch.dtype | None:
    mode = cfg.amp
    if mode == "auto":
        if device.type != "cuda":
            return None
        mode = "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    return {"bf16": torch.bfloat16, "fp16": torch.float16, "off": None}[mode]


@torch.no_grad()
def evaluate_torch(model: torch.nn.Module, frames: list[tuple[np.ndarray, np.ndarray]],
                   input_size: tuple[int, int], device: torch.device | str = "cpu",
                   amp: torch.dtype | None = None) -> IoUReport:
    """mIoU of a torch model on (rgb, labels) frames, computed the way the runtime segments."""
    modes = [(m, m.training) for m in model.modules()]  # restored per module (a frozen BatchNorm stays frozen)
    model.eval()
    device = torch.device(device)
    cm = ConfusionMatrix()
    for rgb, gt in frames:
        x = torch.from_numpy(to_input_tensor(rgb, input_size)).to(device)
        with _autocast(device, amp):
            logits = model(pixel_values=x).logits[0, :NUM_CLASSES]
        low = logits.float().argmax(dim=0).to(torch.uint8).cpu().numpy()
        cm.update(gt, cv2.resize(low, (gt.shape[1], gt.shape[0]), interpolation=cv2.INTER_NEAREST))
    for m, mode in modes:
        m.training = mode
    return cm.report()


def load_checkpoint_model(path: Path) -> tuple[SegformerForSemanticSegmentation, dict]:
    """Model weights (fp32 or the best checkpoint's fp16, as float32) and the saved metadata
    (config, step, history, phases) of a checkpoint; the relief channel is read off the classifier."""
    ck = torch.load(path, map_location="cpu", weights_only=False)
    sd = {k: (v.float() if v.is_floating_point() else v) for k, v in ck["model"].items()}
    n_out = int(sd["decode_head.classifier.weight"].shape[0])
    if n_out not in (NUM_CLASSES, NUM_CLASSES + 1):
        raise ValueError(f"{path}: classifier has {n_out} outputs, expected {NUM_CLASSES} or {NUM_CLASSES + 1}")
    model = build_model(relief=n_out == NUM_CLASSES + 1)
    model.load_state_dict(sd)
    model.eval()
    return model, {k: v for k, v in ck.items() if k not in ("model", "optimizer", "scaler", "rng")}


def _atomic_save(obj: dict, path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _rng_state(device: torch.device) -> dict:
    st = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if device.type == "cuda":
        st["cuda"] = torch.cuda.get_rng_state(device)
    return st


def _set_rng_state(st: dict, device: torch.device) -> None:
    torch.set_rng_state(st["torch"])
    np.random.set_state(st["numpy"])
    random.setstate(st["python"])
    if device.type == "cuda" and "cuda" in st:
        torch.cuda.set_rng_state(st["cuda"], device)


def _hardware(device: torch.device, threads: int) -> str:
    if device.type == "cuda":
        return f"1x {torch.cuda.get_device_name(device)}, {os.cpu_count()} CPU cores"
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"CPU {name}, {threads} torch threads of {os.cpu_count()} cores"


def _recipe(cfg: TrainConfig) -> str:
    data = f"fixed {cfg.train_samples} samples" if cfg.train_samples else "fresh scenes"
    return (f"{data}, {cfg.crops_per_scene} crops/scene, rare-p {cfg.rare_p}, CE^{cfg.class_weight_power}"
            + (f" + {cfg.lovasz_weight} Lovász" if cfg.lovasz_weight > 0 else "") + (" + relief BCE" if cfg.relief else "")
            + (", decoder BN frozen" if cfg.bn == "frozen" else ""))


def _write_history(path: Path, cfg: TrainConfig, best: float, best_step: int) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"history": cfg.history, "phases": cfg.phases, "best_miou": best,
                               "best_step": best_step}, indent=1))
    os.replace(tmp, path)


def main(cfg: TrainConfig) -> dict:
    """Train (or resume) and return a summary {step, best_miou, last_miou, images_seen, groups, ...}."""
    t_setup = time.monotonic()
    out = Path(cfg.out)
    ckpt_dir = out / "ckpt"
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    device = torch.device(cfg.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("--device cuda: no CUDA device is available (torch.cuda.is_available() is False)")
    if cfg.batch % cfg.crops_per_scene:
        raise SystemExit(f"--batch {cfg.batch} must be a multiple of --crops-per-scene {cfg.crops_per_scene}")
    if cfg.relief and cfg.train_samples:
        raise SystemExit("--relief needs fresh scenes (--train-samples 0): the fixed cache has no relief target")
    torch.set_num_threads(cfg.threads)
    cv2.setNumThreads(1)
    random.seed(cfg.seed)
    np.random.seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
        torch.backends.cuda.matmul.allow_tf32 = True
        torch.backends.cudnn.allow_tf32 = True
    amp = _amp_dtype(cfg, device)

    start, groups, best, best_step, images_seen, train_s = 0, 0, -1.0, -1, 0, 0.0
    weight_np: np.ndarray | None = None
    last = ckpt_dir / "last.pt"
    ck = None
    if cfg.resume:
        if not last.exists():
            raise SystemExit(f"--resume: no checkpoint at {last}")
        ck = torch.load(last, map_location="cpu", weights_only=False)
        start, best = int(ck["step"]), float(ck["best_miou"])
        best_step = int(ck.get("best_step", -1))
        groups = int(ck.get("groups", start * (cfg.batch // cfg.crops_per_scene)))
        images_seen, train_s = int(ck.get("images_seen", 0)), float(ck.get("train_s", 0.0))
        cfg.history = list(ck["config"].get("history", []))
        cfg.phases = list(ck["config"].get("phases", []))
        if ck.get("class_weight") is not None:
            weight_np = np.asarray(ck["class_weight"], np.float64)
        print(f"resumed from {last} at step {start}, sample group {groups} (best val mIoU {best:.3f})", file=sys.stderr)
    if start >= cfg.steps:
        print(f"already at step {start} >= --steps {cfg.steps}", file=sys.stderr)
    if cfg.bn == "auto":  # resolved once per run and saved, so a resumed run keeps it
        saved = ck["config"].get("bn", "train") if ck is not None else ("frozen" if cfg.init_onnx else "train")
        cfg.bn = saved if saved != "auto" else "train"

    # The sim keeps the camera's horizontal FOV whatever the image size, so a sample W px wide has the
    # ground sample distance of a frame resized to W px: scale 1 = what the network sees at inference.
    base_scale = cfg.input_size[1] / cfg.render_size[1]
    aug = Augmenter(crop=tuple(cfg.crop), base_scale=base_scale, scale=tuple(cfg.scale))
    cache = None
    if cfg.train_samples:
        cache = render_train_cache(out / "cache", cfg.train_samples, tuple(cfg.render_size), workers=max(2, cfg.workers))
    stream = CropStream(aug, tuple(cfg.render_size), seed=cfg.seed, crops_per_scene=cfg.crops_per_scene,
                        rare_p=cfg.rare_p, relief=cfg.relief, cache=cache)
    if weight_np is None and cfg.class_weight_power > 0:
        freq = (class_frequencies(cache[1], NUM_CLASSES) if cache is not None
                else stream_class_frequencies(stream, cfg.freq_scenes, workers=max(1, cfg.workers)))
        weight_np = class_weights(freq, cfg.class_weight_power)
    weight = None if weight_np is None else torch.tensor(weight_np, dtype=torch.float32, device=device)
    val = val_frames(out / "cache", cfg.val_scenarios, frames=cfg.val_frames, every=2, size=tuple(cfg.val_size),
                     workers=max(1, cfg.workers))

    # The model goes to the GPU only after the rendering pools above have forked.
    model = use_fast_decoder(build_model(relief=cfg.relief)).to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    scaler = _grad_scaler(device, enabled=amp == torch.float16)
    init_meta: dict = {}
    if ck is not None:
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        if ck.get("scaler"):
            scaler.load_state_dict(ck["scaler"])
        init_meta = ck.get("init", {})
        _set_rng_state(ck["rng"], device)
    elif cfg.init_onnx:
        from .onnx_init import init_from_onnx, prior_phases

        calib = torch.from_numpy(_calib_batch(stream, cfg)).to(device)
        init_meta = init_from_onnx(model, cfg.init_onnx, calib)
        cfg.phases = prior_phases(init_meta)
        print(f"initialised from {cfg.init_onnx} ({init_meta['mapped']} modules)", file=sys.stderr)

    groups_per_step = cfg.batch // cfg.crops_per_scene
    steps_left = max(0, (cfg.stop_at or cfg.steps) - start)
    ds = _Groups(stream, groups, steps_left * groups_per_step)
    # Its own generator: creating the loader must not draw from the global RNG that --resume restores.
    loader = DataLoader(ds, batch_size=groups_per_step, shuffle=False, num_workers=cfg.workers, collate_fn=_cat,
                        worker_init_fn=_worker_init,
                        generator=torch.Generator().manual_seed(cfg.seed),
                        prefetch_factor=2 if cfg.workers else None, persistent_workers=False)

    if cfg.deadline:  # the schedule ends at the deadline: what is left of it after setup, plus earlier phases
        left_min = (train_s + cfg.deadline - time.time()) / 60.0
        cfg.max_minutes = max(0.05, min(cfg.max_minutes or left_min, left_min))
    phase = {"phase": len(cfg.phases) + 1, "start_step": start, "end_step": start, "minutes": 0.0,
             "images": 0, "batch": cfg.batch, "crop": list(cfg.crop), "device": device.type,
             "amp": str(amp).replace("torch.", "") if amp else "fp32", "hardware": _hardware(device, cfg.threads),
             "recipe": _recipe(cfg), "lr": cfg.lr, "argv": cfg.argv,
             "init": cfg.init_onnx if ck is None and cfg.init_onnx else ("resume" if ck is not None else "random")}
    cfg.phases.append(phase)
    bn_frozen = cfg.bn == "frozen"
    model.train()
    if bn_frozen:
        model.decode_head.batch_norm.eval()
    step = start
    t_start = time.monotonic()
    phase_train_s0 = train_s
    miou = float("nan")
    sums: dict[str, torch.Tensor] = {}  # loss parts summed on the device since the last validation
    n_sum = 0
    phase_images0 = images_seen
    t_ckpt = t_val = time.monotonic()
    setup_s = time.monotonic() - t_setup
    print(f"setup {setup_s:.1f} s; training on {device} ({phase['hardware']}), amp {phase['amp']}, "
          f"batch {cfg.batch} = {groups_per_step} scenes x {cfg.crops_per_scene} crops of {tuple(cfg.crop)}",
          file=sys.stderr)

    def elapsed() -> float:
        return train_s + time.monotonic() - t_start

    def checkpoint(at_step: int) -> None:
        phase_s = elapsed() - phase_train_s0
        phase.update(end_step=at_step, minutes=round(phase_s / 60, 2), images=images_seen - phase_images0,
                     data_wait_frac=round(data_wait / max(phase_s, 1e-9), 3) if at_step > start else None)
        _atomic_save({"model": model.state_dict(), "optimizer": opt.state_dict(), "scaler": scaler.state_dict(),
                      "step": at_step, "groups": groups, "config": asdict(cfg), "best_miou": best,
                      "best_step": best_step, "images_seen": images_seen, "train_s": elapsed(),
                      "class_weight": None if weight_np is None else weight_np.tolist(),
                      "rng": _rng_state(device), "init": init_meta}, last)
        _write_history(out / "history.json", cfg, best, best_step)
        if cfg.mirror:
            _write_history(Path(cfg.mirror) / "history.json", cfg, best, best_step)

    def validate(at_step: int, lr: float) -> None:
        nonlocal miou, best, best_step
        rep = evaluate_torch(model, val, tuple(cfg.input_size), device, amp)
        miou = rep.miou
        entry = {"step": at_step, "val_miou": round(miou, 4), "lr": lr, "minutes": round(elapsed() / 60, 2),
                 "images": images_seen} | {k: round(float(v) / max(1, n_sum), 4) for k, v in sums.items()}
        entry["classes"] = {k: round(v, 3) for k, v in rep.per_class().items()}
        cfg.history.append(entry)
        print(json.dumps(entry), file=sys.stderr, flush=True)
        if miou > best:
            best, best_step = miou, at_step
            phase.update(end_step=at_step, minutes=round((elapsed() - phase_train_s0) / 60, 2),
                         images=images_seen - phase_images0)
            sd = {k: (v.detach().to("cpu", torch.float16) if v.is_floating_point() else v.detach().cpu())
                  for k, v in model.state_dict().items()}
            _atomic_save({"model": sd, "precision": "fp16", "step": at_step, "config": asdict(cfg),
                          "best_miou": best, "images_seen": images_seen, "train_s": elapsed(),
                          "val_report": rep.per_class(), "init": init_meta}, ckpt_dir / "best.pt")
            if cfg.mirror:
                Path(cfg.mirror).mkdir(parents=True, exist_ok=True)
                shutil.copyfile(ckpt_dir / "best.pt", Path(cfg.mirror) / "best.tmp")
                os.replace(Path(cfg.mirror) / "best.tmp", Path(cfg.mirror) / "best.pt")

    lr = _lr_at(step, _progress(step, elapsed(), cfg), cfg)
    if ck is None and cfg.init_onnx and steps_left:
        validate(step, 0.0)  # where the initial model stands: best.pt is never worse than it on val
    data_wait, t_step_end = 0.0, time.monotonic()  # time the training loop waited for the renderers
    for batch in loader:
        data_wait += time.monotonic() - t_step_end
        x, y = _to_input(batch[0], device), _to_device(batch[1], device).long()
        lr = _lr_at(step, _progress(step, elapsed(), cfg), cfg)
        for g in opt.param_groups:
            g["lr"] = lr
        with _autocast(device, amp):
            logits = model(pixel_values=x).logits
            logits = F.interpolate(logits, size=y.shape[-2:], mode="bilinear", align_corners=False)
        loss, parts = segmentation_loss(logits[:, :NUM_CLASSES], y, weight=weight,
                                        lovasz_weight=cfg.lovasz_weight, lovasz_stride=cfg.lovasz_stride,
                                        ignore=IGNORE)
        if cfg.relief:
            rel = _to_device(batch[2], device)
            keep = rel != IGNORE
            bce = F.binary_cross_entropy_with_logits(logits[:, RELIEF_CHANNEL].float()[keep], rel[keep].float())
            loss = loss + cfg.relief_weight * bce
            parts["relief_bce"] = bce.detach()
        opt.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.unscale_(opt)
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        scaler.step(opt)
        scaler.update()
        step += 1
        groups += groups_per_step
        images_seen += x.shape[0]
        parts["loss"] = loss.detach()
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + v.float()
        n_sum += 1
        done = _progress(step, elapsed(), cfg) >= 1.0 or (cfg.stop_at and step >= cfg.stop_at)
        now = time.monotonic()
        if done or step % cfg.val_every == 0 or (cfg.val_minutes and now - t_val > cfg.val_minutes * 60):
            validate(step, lr)
            sums, n_sum = {}, 0
            checkpoint(step)
            t_ckpt = t_val = time.monotonic()
        elif now - t_ckpt > cfg.ckpt_minutes * 60:
            checkpoint(step)
            t_ckpt = time.monotonic()
        if done:
            if step < cfg.steps and not (cfg.stop_at and step >= cfg.stop_at):
                print(f"--max-minutes {cfg.max_minutes} reached at step {step}", file=sys.stderr)
            break
        t_step_end = time.monotonic()
    if step > start and (not cfg.history or cfg.history[-1]["step"] != step):
        validate(step, lr)
        checkpoint(step)
    return {"step": step, "best_miou": best, "best_step": best_step, "last_miou": miou,
            "images_seen": images_seen, "groups": groups, "train_minutes": round(elapsed() / 60, 2),
            "setup_s": round(setup_s, 1), "phase": phase}


def _calib_batch(stream: CropStream, cfg: TrainConfig, n: int = 4) -> np.ndarray:
    """(n, 3, H_in, W_in) float32: full training scenes far beyond any run's groups, at the network
    input, for the decoder BatchNorm statistics of an ONNX initialisation."""
    out = []
    for j in range(n):
        img = stream.scene(10**8 + j, np.random.default_rng([stream.seed, 10**8 + j]))[0]
        out.append(to_input_tensor(img, tuple(cfg.input_size)))
    return np.concatenate(out)


# What --resume does not take over from the saved run: its records, and options of one invocation.
_NOT_RESUMED = ("history", "phases", "argv", "init_onnx", "stop_at", "deadline", "mirror", "resume")


def _parse(argv: list[str] | None) -> TrainConfig:
    d = TrainConfig()
    p = argparse.ArgumentParser(prog="nsl_segmenter.train", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=d.out, help="run folder: cache/, ckpt/, history.json (default %(default)s)")
    p.add_argument("--steps", type=int, default=d.steps)
    p.add_argument("--batch", type=int, default=d.batch)
    p.add_argument("--lr", type=float, default=d.lr)
    p.add_argument("--weight-decay", type=float, default=d.weight_decay)
    p.add_argument("--warmup", type=int, default=d.warmup)
    p.add_argument("--crop", type=int, nargs=2, default=d.crop, metavar=("H", "W"))
    p.add_argument("--input-size", type=int, nargs=2, default=d.input_size, metavar=("H", "W"),
                   help="network input at inference (val is evaluated there)")
    p.add_argument("--train-samples", type=int, default=d.train_samples,
                   help="0 = fresh scenes on the fly (default); N = the old fixed samples 0..N-1, pre-rendered")
    p.add_argument("--crops-per-scene", type=int, default=d.crops_per_scene)
    p.add_argument("--rare-p", type=float, default=d.rare_p, help="probability a crop centres on a rare-class instance")
    p.add_argument("--lovasz-weight", type=float, default=d.lovasz_weight, help="0 = cross-entropy only")
    p.add_argument("--lovasz-stride", type=int, default=d.lovasz_stride,
                   help="evaluate the Lovász term on every n-th pixel row and column")
    p.add_argument("--freq-scenes", type=int, default=d.freq_scenes, help="scenes the class weights are measured on")
    p.add_argument("--render-size", type=int, nargs=2, default=d.render_size, metavar=("H", "W"))
    p.add_argument("--scale", type=float, nargs=2, default=d.scale, metavar=("MIN", "MAX"))
    p.add_argument("--val-scenarios", type=int, default=d.val_scenarios)
    p.add_argument("--val-frames", type=int, default=d.val_frames)
    p.add_argument("--val-size", type=int, nargs=2, default=d.val_size, metavar=("H", "W"))
    p.add_argument("--val-every", type=int, default=d.val_every)
    p.add_argument("--val-minutes", type=float, default=d.val_minutes)
    p.add_argument("--ckpt-minutes", type=float, default=d.ckpt_minutes)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--threads", type=int, default=d.threads)
    p.add_argument("--workers", type=int, default=d.workers, help="rendering / augmentation processes")
    p.add_argument("--class-weight-power", type=float, default=d.class_weight_power)
    p.add_argument("--max-minutes", type=float, default=d.max_minutes)
    p.add_argument("--stop-at", type=int, default=d.stop_at, help="stop at this step, schedule unchanged")
    p.add_argument("--device", default=d.device, choices=("cpu", "cuda"))
    p.add_argument("--amp", default=d.amp, choices=("auto", "bf16", "fp16", "off"))
    p.add_argument("--init-onnx", default=d.init_onnx, metavar="PATH",
                   help="initialise from an exported ONNX model (e.g. services/segmenter/models/segformer_b0_int8.onnx)")
    p.add_argument("--relief", action="store_true", help="train the extra relief (not-flat) output channel")
    p.add_argument("--relief-weight", type=float, default=d.relief_weight)
    p.add_argument("--bn", default=d.bn, choices=("auto", "train", "frozen"),
                   help="decoder BatchNorm in training: auto = frozen when initialised from ONNX")
    p.add_argument("--resume", action="store_true")
    a = vars(p.parse_args(argv))
    names = {f.name for f in fields(TrainConfig)}
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in a.items() if k in names}
    if kw.get("resume"):
        # --resume continues the saved run's options (the LR schedule included); only options given
        # on this command line change, e.g. `--resume --max-minutes 900` extends the budget.
        unset = object()
        given = vars(p.parse_args(argv, namespace=argparse.Namespace(**{k: unset for k in a})))
        last = Path(kw["out"]) / "ckpt" / "last.pt"
        if not last.is_file():
            p.error(f"--resume: no checkpoint at {last}")
        saved = torch.load(last, map_location="cpu", weights_only=False)["config"]
        keep = {k: (tuple(v) if isinstance(v, list) and k not in ("history", "phases") else v)
                for k, v in saved.items() if k in names and k not in _NOT_RESUMED}
        kw = keep | {k: kw[k] for k, v in given.items() if v is not unset and k in names}
    cfg = TrainConfig(**kw, argv=" ".join(argv if argv is not None else sys.argv[1:]))
    _check(cfg, p)
    return cfg


def _check(cfg: TrainConfig, p: argparse.ArgumentParser) -> None:
    """Refuse values that would fail later, with the option named (exit 2)."""
    if cfg.batch < 1 or cfg.crops_per_scene < 1 or cfg.batch % cfg.crops_per_scene:
        p.error(f"--batch {cfg.batch} must be a positive multiple of --crops-per-scene {cfg.crops_per_scene}")
    if not 0.0 <= cfg.rare_p <= 1.0:
        p.error(f"--rare-p must be in [0, 1], got {cfg.rare_p}")
    for name in ("crop", "input_size", "render_size", "val_size"):
        v = getattr(cfg, name)
        if min(v) < 32:
            p.error(f"--{name.replace('_', '-')} must be at least 32 px each, got {v}")
    if cfg.input_size[0] % 32 or cfg.input_size[1] % 32:
        p.error(f"--input-size must be multiples of 32 (the encoder's stride), got {cfg.input_size}")
    if cfg.init_onnx and not Path(cfg.init_onnx).is_file():
        p.error(f"--init-onnx: no file {cfg.init_onnx}")
    if cfg.init_onnx and cfg.resume:
        p.error("--init-onnx starts a new run; --resume continues one: pass only one")


def cli(argv: list[str] | None = None) -> None:
    summary = main(_parse(argv))
    print(json.dumps(summary))


if __name__ == "__main__":
    cli()
