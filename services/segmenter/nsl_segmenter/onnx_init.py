"""Initialise the torch SegFormer from an exported (INT8 or FP32) segmenter ONNX file (needs torch).

The shipped model's fp32 checkpoint is lost; its INT8 ONNX file holds every weight (per-channel int8
weights, int32 biases). `init_from_onnx` dequantizes them (`onnx_weights`, no `onnx` package, so it
runs on the accelerator machine too) and loads them into `train.build_model()`:

- the encoder maps one to one (`encoder.X` of the exported module is `segformer.X`);
- the exported decoder is the fused form of `export.fuse_decode_head` (A_i = s * W_fuse_i @ W_i per
  stage, BatchNorm folded in), so the torch decoder gets linear_c[i] = A_i, a block-identity
  linear_fuse, and a BatchNorm whose running statistics are measured on `calib` images and whose
  affine part undoes them: eval output equals the ONNX graph up to rounding, and in training the
  batch statistics start close to the running ones instead of renormalising the features;
- the classifier maps directly; a model with one more output channel (the relief output) keeps its
  random extra row.

    .venv-train/bin/python -m nsl_segmenter.onnx_init --check services/segmenter/models/segformer_b0_int8.onnx
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from .onnx_weights import OnnxWeightsError, module_weights

__all__ = ["init_from_onnx", "compare_with_onnx", "prior_phases", "SHIPPED_PHASES", "cli"]

# The training phases of the INT8 model shipped before phases were recorded in the ONNX metadata
# (`nsl.train_step` 3300; from its MODEL_CARD.md): two CPU runs, the second resumed from the first.
SHIPPED_PHASES: tuple[dict, ...] = (
    {"phase": 1, "start_step": 0, "end_step": 917, "minutes": 74.0, "images": 7336, "batch": 8,
     "crop": [256, 256], "device": "cpu", "amp": "fp32", "hardware": "CPU AMD EPYC, 2 torch threads of 2 cores (shared)",
     "recipe": "fixed 1200 samples, 1 crop/scene, rare-p 0, CE^0.5", "lr": 6e-4,
     "argv": "--steps 2000 --max-minutes 74", "init": "random"},
    {"phase": 2, "start_step": 917, "end_step": 3378, "minutes": 104.0, "images": 19688, "batch": 8,
     "crop": [256, 256], "device": "cpu", "amp": "fp32", "hardware": "CPU AMD EPYC, 2 torch threads of 2 cores (shared)",
     "recipe": "fixed 1200 samples, 1 crop/scene, rare-p 0, CE^0.5", "lr": 4e-4,
     "argv": "--resume --steps 4000 --max-minutes 178 --lr 4e-4 --val-every 150 (exported: best at step 3300)",
     "init": "resume"},
)


def prior_phases(meta: dict) -> list[dict]:
    """The training phases behind an ONNX model, from its metadata (`nsl.phases`, written by
    `nsl_segmenter.export`), each marked "before_init": True; the shipped model's are known."""
    if meta.get("nsl.phases"):
        phases = json.loads(meta["nsl.phases"])
    elif meta.get("nsl.train_step") == "3300":
        phases = [dict(p) for p in SHIPPED_PHASES]
    else:
        phases = [{"phase": 1, "recipe": f"unrecorded ({meta.get('nsl.train_step', '?')} steps)", "init": "?"}]
    return [p | {"before_init": True} for p in phases]


def _assign(param: torch.Tensor, value: np.ndarray, where: str) -> None:
    v = torch.from_numpy(np.ascontiguousarray(value, dtype=np.float32))
    if tuple(v.shape) != tuple(param.shape):
        raise OnnxWeightsError(f"{where}: ONNX shape {tuple(v.shape)} differs from the torch model's {tuple(param.shape)}")
    with torch.no_grad():
        param.copy_(v)


@torch.no_grad()
def init_from_onnx(model, path: str | Path, calib: torch.Tensor | None = None) -> dict:
    """Load the weights of ONNX file `path` into SegformerForSemanticSegmentation `model` (in place).

    calib: (N, 3, H, W) float32 normalised images to measure the decoder's BatchNorm statistics on
    (None: mean 0, variance 1, exact in eval mode only). Returns the file's metadata plus "mapped"
    (number of modules loaded). Raises OnnxWeightsError when a module is missing or mis-shaped."""
    weights, meta = module_weights(path)
    params = dict(model.named_parameters())
    done: set[str] = set()
    for mod, pw in weights.items():
        if not mod.startswith("encoder."):
            continue
        for pname, arr in pw.items():
            key = "segformer." + mod[len("encoder."):] + "." + pname
            if key not in params:
                raise OnnxWeightsError(f"{path}: ONNX module {mod!r} has no torch parameter {key!r}")
            _assign(params[key], arr, key)
            done.add(key)
    missing = [k for k in params if k.startswith("segformer.") and k not in done]
    if missing:
        raise OnnxWeightsError(f"{path}: no ONNX weights for {len(missing)} encoder parameters, e.g. {missing[:3]}")

    head = model.decode_head
    n = len(head.linear_c)
    hid = model.config.decoder_hidden_size
    for i in range(n):
        pw = weights.get(f"proj.{i}")
        if pw is None:
            raise OnnxWeightsError(f"{path}: no fused decoder projection proj.{i} (not exported by nsl_segmenter.export?)")
        _assign(head.linear_c[i].proj.weight, pw["weight"][:, :, 0, 0], f"proj.{i}.weight")
        _assign(head.linear_c[i].proj.bias, pw["bias"], f"proj.{i}.bias")
    fuse = torch.zeros_like(head.linear_fuse.weight)
    for i in range(n):
        j = n - 1 - i  # the decoder concatenates the stages deepest first
        fuse[:, j * hid:(j + 1) * hid, 0, 0] = torch.eye(hid)
    head.linear_fuse.weight.copy_(fuse)
    bn = head.batch_norm
    bn.running_mean.zero_()
    bn.running_var.fill_(1.0 - bn.eps)
    bn.weight.fill_(1.0)
    bn.bias.zero_()
    if calib is not None and len(calib):
        mean, var = _bn_input_stats(model, calib)
        bn.running_mean.copy_(mean)
        bn.running_var.copy_(var)
        bn.weight.copy_(torch.sqrt(var + bn.eps))
        bn.bias.copy_(mean)

    cls = weights.get("classifier")
    if cls is None:
        raise OnnxWeightsError(f"{path}: no classifier weights")
    w, b = cls["weight"], cls["bias"]
    c_onnx, c_torch = w.shape[0], head.classifier.weight.shape[0]
    if c_onnx > c_torch:
        raise OnnxWeightsError(f"{path}: the ONNX classifier has {c_onnx} outputs, the torch model only {c_torch}")
    _assign(head.classifier.weight[:c_onnx], w, "classifier.weight")
    _assign(head.classifier.bias[:c_onnx], b, "classifier.bias")
    return dict(meta) | {"mapped": len(weights), "onnx_classes": int(c_onnx)}


@torch.no_grad()
def _bn_input_stats(model, calib: torch.Tensor, chunk: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-channel mean and variance of the decoder BatchNorm's input over `calib`, eval mode."""
    seen: list[torch.Tensor] = []
    hook = model.decode_head.batch_norm.register_forward_hook(lambda _m, inp, _o: seen.append(inp[0].detach()))
    was = model.training
    model.eval()
    try:
        for k in range(0, len(calib), chunk):
            model(pixel_values=calib[k:k + chunk])
    finally:
        hook.remove()
        model.train(was)
    x = torch.cat([s.transpose(0, 1).reshape(s.shape[1], -1) for s in seen], dim=1)
    return x.mean(dim=1), x.var(dim=1, unbiased=False)


def compare_with_onnx(onnx_path: str | Path, frames: list[np.ndarray], *, relief: bool = False) -> dict:
    """Build a torch model from `onnx_path` and compare its predictions with ONNX Runtime's on RGB frames.

    Returns {"agreement": fraction of 1/4-resolution cells where both argmaxes agree,
    "frames": n, "logit_rms": RMS logit difference / RMS of the ONNX logits}."""
    import onnxruntime as ort

    from .preprocess import DEFAULT_INPUT_SIZE, to_input_tensor
    from .train import build_model

    model = build_model(relief=relief)
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    shape = sess.get_inputs()[0].shape
    size = (int(shape[2]), int(shape[3])) if all(isinstance(d, int) for d in shape[2:]) else DEFAULT_INPUT_SIZE
    xs = [to_input_tensor(f, size) for f in frames]
    init_from_onnx(model, onnx_path, torch.from_numpy(np.concatenate(xs)))
    model.eval()
    agree = total = 0
    num = den = 0.0
    for x in xs:
        ref = sess.run(None, {sess.get_inputs()[0].name: x})[0][0]
        got = model(pixel_values=torch.from_numpy(x)).logits[0, :ref.shape[0]].detach().numpy()
        agree += int((ref.argmax(0) == got.argmax(0)).sum())
        total += ref[0].size
        num += float(((ref - got) ** 2).sum())
        den += float((ref ** 2).sum())
    return {"agreement": agree / max(total, 1), "frames": len(xs), "logit_rms": (num / max(den, 1e-12)) ** 0.5}


def cli(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="nsl_segmenter.onnx_init", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--check", required=True, metavar="ONNX", help="compare a torch model built from ONNX with ONNX Runtime")
    p.add_argument("--val-scenarios", type=int, default=3, help="val scenarios 0..N-1, final frame each")
    a = p.parse_args(argv)
    from .data import iter_val_frames

    frames = [rgb for rgb, _ in iter_val_frames(a.val_scenarios, frames=1, size=(480, 640))]
    try:
        print(json.dumps(compare_with_onnx(a.check, frames)))
    except OnnxWeightsError as exc:
        print(f"nsl_segmenter.onnx_init: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


if __name__ == "__main__":
    cli()
