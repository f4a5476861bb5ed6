"""Export a trained checkpoint to ONNX and quantize it to INT8 (static QDQ), then evaluate both.

    .venv-train/bin/python -m nsl_segmenter.export --checkpoint data/segmenter/ckpt/best.pt
    .venv/bin/python -m nsl_eval.bench_segmenter --json data/segmenter/bench.json
    .venv/bin/python -m nsl_segmenter.export --card-only --latency-json data/segmenter/bench.json

Steps: torch -> ONNX FP32 (opset 17, static input, logits left at 1/4 resolution: no in-graph
upsample) -> onnxruntime quant_pre_process -> quantize_static (QDQ, per-channel int8 weights, uint8
activations, MinMax calibration on `val` frames of run 1) with every attention Softmax and the MatMul
reading it kept in float (a QLinearSoftmax is ~8x slower than the float one;
docs/DESIGN.md#perception) -> mIoU of both models with the runtime `Segmenter` on `val` frames of
run 0 -> optional MODEL_CARD.md.

Only the FP32 export needs torch; `--fp32` skips it and quantizes an existing FP32 ONNX file.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import onnx
from nsl_schemas.taxonomy import CLASS_NAMES, NUM_CLASSES

from .core import DEFAULT_MODEL_PATH, Segmenter
from .metrics import ConfusionMatrix, IoUReport
from .preprocess import DEFAULT_INPUT_SIZE, MEAN, STD, to_input_tensor

__all__ = ["export_fp32", "quantize_int8", "attention_nodes_to_exclude", "evaluate_onnx", "main", "cli"]

REPO_ROOT = Path(__file__).resolve().parents[3]
DATA_DIR = REPO_ROOT / "data" / "segmenter"
DEFAULT_FP32 = DATA_DIR / "segformer_b0_fp32.onnx"
FRAME_SIZE = (480, 640)
OPSET = 17


def _set_metadata(model: onnx.ModelProto, meta: dict[str, str]) -> None:
    existing = {p.key: p for p in model.metadata_props}
    for k, v in meta.items():
        if k in existing:
            existing[k].value = v
        else:
            model.metadata_props.add(key=k, value=v)


def export_fp32(checkpoint: Path, out: Path, input_size: tuple[int, int] = DEFAULT_INPUT_SIZE) -> dict:
    """Write the FP32 ONNX model of a checkpoint; returns the checkpoint's metadata."""
    import torch

    from .train import load_checkpoint_model

    model, meta = load_checkpoint_model(checkpoint)
    fused = fuse_decode_head(model)
    x = torch.zeros(1, 3, *input_size, dtype=torch.float32)
    with torch.no_grad():
        probe = torch.randn(1, 3, *input_size, generator=torch.Generator().manual_seed(0))
        ref = model(pixel_values=probe).logits
        err = float((fused(probe) - ref).abs().max() / ref.abs().max().clamp_min(1e-6))
    if err > 1e-4:
        raise RuntimeError(f"fused decode head deviates from the model by {err:.2e} (relative)")
    out.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        torch.onnx.export(fused, (x,), str(out), opset_version=OPSET,
                          input_names=["pixel_values"], output_names=["logits"],
                          do_constant_folding=True, dynamo=False)
    m = onnx.load(str(out))
    _set_metadata(m, {
        "nsl.input_size": json.dumps(list(input_size)),
        "nsl.mean": json.dumps(MEAN.tolist()), "nsl.std": json.dumps(STD.tolist()),
        "nsl.classes": json.dumps(list(CLASS_NAMES)),
        "nsl.train_step": str(meta.get("step", "")),
        "nsl.precision": "fp32",
    })
    onnx.save(m, str(out))
    return meta


def fuse_decode_head(model):
    """The same network with SegFormer's all-MLP decoder rewritten for speed (exact up to rounding).

    The decoder computes relu(BN(W_fuse @ concat_i(up(W_i f_i + b_i)))) at 1/4 resolution, where
    W_fuse is a 1x1 conv from 4 x 256 channels: at the default 384x512 input that one conv is a third
    of the model's time. Bilinear upsampling and a per-pixel linear map commute, and BN (eval) is
    affine, so this equals relu(sum_i up(A_i f_i + c_i)) with A_i = s * W_fuse[:, block i] @ W_i,
    each applied at its stage's own resolution (C_i -> 256 instead
    of 1024 -> 256 at 1/4 resolution). Returns a torch module: pixel_values (1, 3, H, W) -> logits
    (1, NUM_CLASSES, H/4, W/4).
    """
    import torch
    import torch.nn.functional as F

    head = model.decode_head
    hidden = model.config.decoder_hidden_size
    n = len(head.linear_c)
    w_fuse = head.linear_fuse.weight.detach()[:, :, 0, 0]  # (hidden, n * hidden), no bias
    bn = head.batch_norm
    scale = bn.weight.detach() / torch.sqrt(bn.running_var + bn.eps)
    shift = bn.bias.detach() - bn.running_mean * scale

    class _Fused(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.encoder = model.segformer
            self.proj = torch.nn.ModuleList()
            for i, mlp in enumerate(head.linear_c):
                j = n - 1 - i  # the decoder concatenates the stages deepest first
                wf = w_fuse[:, j * hidden:(j + 1) * hidden]
                conv = torch.nn.Conv2d(mlp.proj.in_features, hidden, 1)
                conv.weight.data = (scale[:, None] * (wf @ mlp.proj.weight.detach()))[:, :, None, None].clone()
                bias = scale * (wf @ mlp.proj.bias.detach())
                conv.bias.data = (bias + shift if i == 0 else bias).clone()
                self.proj.append(conv)
            self.classifier = head.classifier

        def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
            feats = self.encoder(pixel_values, output_hidden_states=True, return_dict=True).hidden_states
            size = feats[0].shape[2:]
            y = self.proj[0](feats[0])
            for i in range(1, n):
                y = y + F.interpolate(self.proj[i](feats[i]), size=size, mode="bilinear", align_corners=False)
            return self.classifier(torch.relu(y))

    return _Fused().eval()


def attention_nodes_to_exclude(model: onnx.ModelProto) -> list[str]:
    """Names of every Softmax node and every MatMul consuming a Softmax output (attention @ V)."""
    consumers: dict[str, list[onnx.NodeProto]] = {}
    for n in model.graph.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
    names: list[str] = []
    for n in model.graph.node:
        if n.op_type != "Softmax":
            continue
        names.append(n.name)
        for o in n.output:
            for c in consumers.get(o, []):
                if c.op_type == "MatMul":
                    names.append(c.name)
    return names


class _Calibration:
    """onnxruntime CalibrationDataReader over RGB frames."""

    def __init__(self, frames: Iterable[np.ndarray], input_size: tuple[int, int], name: str = "pixel_values"):
        self._it = iter([{name: to_input_tensor(f, input_size)} for f in frames])

    def get_next(self) -> dict | None:
        return next(self._it, None)

    def rewind(self) -> None:  # pragma: no cover - not used by MinMax
        pass


def quantize_int8(fp32: Path, out: Path, calib_frames: list[np.ndarray], *, per_channel: bool = True) -> list[str]:
    """Static QDQ INT8 quantization of an FP32 SegFormer ONNX file; returns the excluded node names."""
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    src = onnx.load(str(fp32))
    shape = [d.dim_value for d in src.graph.input[0].type.tensor_type.shape.dim]
    input_size = (shape[2], shape[3])
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(fp32), str(pre), skip_symbolic_shape=False)
        exclude = attention_nodes_to_exclude(onnx.load(str(pre)))
        quantize_static(
            str(pre), str(out), _Calibration(calib_frames, input_size),
            quant_format=QuantFormat.QDQ, per_channel=per_channel,
            activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
            calibrate_method=CalibrationMethod.MinMax, nodes_to_exclude=exclude,
        )
    m = onnx.load(str(out))
    _set_metadata(m, {p.key: p.value for p in src.metadata_props})
    _set_metadata(m, {"nsl.precision": "int8-qdq", "nsl.quant_excluded": json.dumps(exclude)})
    onnx.save(m, str(out))
    return exclude


def evaluate_onnx(model_path: Path, frames: list[tuple[np.ndarray, np.ndarray]], threads: int = 2,
                  upsample: str = "nearest") -> ConfusionMatrix:
    """Confusion matrix of an ONNX model through the runtime Segmenter on (rgb, labels) frames."""
    seg = Segmenter(model_path, threads=threads, upsample=upsample)
    cm = ConfusionMatrix()
    for rgb, gt in frames:
        cm.update(gt, seg.segment(rgb).labels)
    return cm


def _report(matrix: list[list[int]]) -> IoUReport:
    cm = ConfusionMatrix()
    cm.matrix = np.asarray(matrix, dtype=np.int64)
    return cm.report()


def _card_from_record(rec: dict, args: argparse.Namespace) -> None:
    latency = json.loads(Path(args.latency_json).read_text()) if args.latency_json else None
    write_model_card(Path(args.card), meta=rec["meta"], fp=_report(rec["fp32"]), q=_report(rec["int8"]),
                     qb=_report(rec["int8_bilinear"]), input_size=tuple(rec["input_size"]),
                     eval_desc=rec["eval_desc"], calib_desc=rec["calib_desc"], excluded=rec["excluded"],
                     int8_path=Path(rec["int8_path"]), latency=latency, latency_note=args.latency_note,
                     training_note=getattr(args, "training_note", ""))
    print(f"model card -> {args.card}", file=sys.stderr)


def _fmt_table(fp: IoUReport | None, q: IoUReport) -> str:
    rows = ["| class | FP32 IoU | INT8 IoU |", "|---|---|---|"]
    for i in range(NUM_CLASSES):
        if not q.present[i]:
            continue
        f = f"{fp.iou[i]:.3f}" if fp is not None else "-"
        name = CLASS_NAMES[i]
        name = f"**{name}**" if name in ("person", "car") else name
        rows.append(f"| {name} | {f} | {q.iou[i]:.3f} |")
    f = f"{fp.miou:.3f}" if fp is not None else "-"
    rows.append(f"| **mIoU** | **{f}** | **{q.miou:.3f}** |")
    fa = f"{fp.pixel_accuracy:.3f}" if fp is not None else "-"
    rows.append(f"| pixel accuracy | {fa} | {q.pixel_accuracy:.3f} |")
    return "\n".join(rows)


def write_model_card(path: Path, *, meta: dict, fp: IoUReport | None, q: IoUReport, qb: IoUReport | None,
                     input_size: tuple[int, int],
                     eval_desc: str, calib_desc: str, excluded: list[str], int8_path: Path,
                     latency: dict | None, latency_note: str = "", training_note: str = "") -> None:
    cfg = meta.get("config", {})
    hist = cfg.get("history", [])
    absent = [CLASS_NAMES[i] for i in range(NUM_CLASSES) if not q.present[i]]
    lat = "Not measured: run the benchmark command below."
    if latency:
        lines = ["| model | threads | median ms | p95 ms |", "|---|---|---|---|"]
        for r in latency.get("results", []):
            lines.append(f"| {r['model']} | {r['threads']} | {r['median_ms']:.1f} | {r['p95_ms']:.1f} |")
        for k, v in latency.get("ratios", {}).items():
            lines.append(f"| FP32 / INT8 ratio, {k} | | {v:.2f}x | |")
        lat = (f"Measured on {latency.get('machine', 'this machine')}, {latency.get('frames')} frames of "
               f"{FRAME_SIZE[0]}x{FRAME_SIZE[1]} after {latency.get('warmup')} warm-up runs, `Segmenter.segment` "
               "end to end (resize, normalise, ONNX Runtime, softmax, argmax, upsample):\n\n" + "\n".join(lines))
    text = f"""# SegFormer-B0 INT8 (NeuroSymLand segmenter)

File: `{int8_path.relative_to(REPO_ROOT) if int8_path.is_relative_to(REPO_ROOT) else int8_path}` ({int8_path.stat().st_size / 1e6:.1f} MB).
Generated by `nsl_segmenter.export`; the numbers below come from that run.

## Model
- Architecture: `transformers` SegFormer, default `SegformerConfig` (= MiT-B0 encoder + all-MLP decoder,
  3.7 M parameters), {NUM_CLASSES} classes of `nsl_schemas.taxonomy`, random initialisation (no pretrained weights).
- Input: `pixel_values` (1, 3, {input_size[0]}, {input_size[1]}) float32 RGB, `(x / 255 - mean) / std` with
  ImageNet mean {[round(float(v), 3) for v in MEAN]} / std {[round(float(v), 3) for v in STD]}; frames of any size are resized to it
  (INTER_AREA down, INTER_LINEAR up) by `nsl_segmenter.preprocess`.
- Output: `logits` (1, {NUM_CLASSES}, {input_size[0] // 4}, {input_size[1] // 4}) at 1/4 input resolution (no in-graph
  upsample); the runtime takes softmax and argmax there and upsamples the label map (nearest) to the frame.
- Quantization: ONNX opset {OPSET}, `onnxruntime.quantization.quantize_static`, QDQ format, per-channel
  int8 weights, uint8 activations, MinMax calibration on {calib_desc}. Kept in float ({len(excluded)} nodes): every
  attention Softmax and the MatMul that reads it (a quantized Softmax becomes QLinearSoftmax, ~8x slower).

## Training
- Data: simulator `train` suite, `render_training_sample(i, size={tuple(cfg.get('render_size', ()))})` for
  i < {cfg.get('train_samples')}, pre-rendered once; every step draws random samples and augments them
  (log-uniform scale {tuple(cfg.get('scale', ()))} around the inference scale, rotation +-30 deg, horizontal and vertical
  flips, random {tuple(cfg.get('crop', ()))} crop, brightness / contrast / saturation / hue jitter, Gaussian blur p=0.3,
  Gaussian noise p=0.4).
- Optimiser: AdamW lr {cfg.get('lr')} (linear warm-up {cfg.get('warmup')} steps, linear decay), weight decay
  {cfg.get('weight_decay')}, batch {cfg.get('batch')}, cross-entropy on bilinearly upsampled logits with
  class weights (median frequency / frequency)^{cfg.get('class_weight_power')} clipped to [0.25, 5], seed {cfg.get('seed')}.
- Budget: {cfg.get('steps')} steps or {cfg.get('max_minutes') or 'unlimited'} minutes, whichever ends first (the LR decays over
  the tighter one). Exported checkpoint: step {meta.get('step')} ({meta.get('images_seen', '?')} augmented crops,
  {float(meta.get('train_s', 0)) / 3600:.2f} h on {cfg.get('threads')} CPU threads); the checkpoint with the best val mIoU is exported.
- Validation history (val mIoU on {cfg.get('val_scenarios')} `val` scenarios during training):
  {', '.join(f"step {h['step']}: {h['val_miou']:.3f}" for h in hist) or 'n/a'}
{training_note}

## Quality on `val` ({eval_desc})
Confusion matrix accumulated over all evaluation frames at frame resolution ({FRAME_SIZE[0]}x{FRAME_SIZE[1]}), labels
produced exactly as `Segmenter.segment` does; mIoU is over the classes that occur in the ground truth
(absent here: {', '.join(absent) or 'none'}).

{_fmt_table(fp, q)}

person IoU: FP32 {fp.iou[14] if fp is not None else float('nan'):.3f}, INT8 {q.iou[14]:.3f};
car IoU: FP32 {fp.iou[16] if fp is not None else float('nan'):.3f}, INT8 {q.iou[16]:.3f}.
INT8 - FP32 mIoU: {(q.miou - fp.miou) * 100 if fp is not None else float('nan'):+.2f} points.
With `Segmenter(upsample="bilinear")` (posteriors resized before the argmax) INT8 reaches mIoU
{qb.miou if qb is not None else float('nan'):.3f} (person {qb.iou[14] if qb is not None else float('nan'):.3f}, car {qb.iou[16] if qb is not None else float('nan'):.3f}).

## Latency
{lat}

{latency_note}

Command: `.venv/bin/python -m nsl_eval.bench_segmenter` (from the repo root; `--json FILE` saves the numbers).

## Reproduce
```
python3.11 -m venv .venv-train
.venv-train/bin/pip install -e schemas -e sim -e "services/segmenter[train]"
.venv-train/bin/python -m nsl_segmenter.train {cfg.get('argv', '')}
.venv-train/bin/python -m nsl_segmenter.export --checkpoint data/segmenter/ckpt/best.pt
.venv/bin/python -m nsl_eval.bench_segmenter --json data/segmenter/bench.json
.venv/bin/python -m nsl_segmenter.export --card-only --latency-json data/segmenter/bench.json
```
"""
    path.write_text(text)


def main(args: argparse.Namespace) -> dict:
    from .data import iter_val_frames, val_frames

    if args.card_only:
        _card_from_record(json.loads(Path(args.record).read_text()), args)
        return {}
    input_size = tuple(args.input_size)
    fp32 = Path(args.fp32_out)
    meta: dict = {}
    if args.checkpoint:
        t = time.perf_counter()
        meta = export_fp32(Path(args.checkpoint), fp32, input_size)
        print(f"FP32 ONNX -> {fp32} ({time.perf_counter() - t:.1f} s)", file=sys.stderr)
    elif not fp32.exists():
        raise SystemExit(f"no --checkpoint given and no FP32 model at {fp32}")
    calib = [rgb for rgb, _ in iter_val_frames(args.calib_scenarios, frames=5, run=1, every=2, size=FRAME_SIZE)]
    int8 = Path(args.int8_out)
    t = time.perf_counter()
    excluded = quantize_int8(fp32, int8, calib)
    print(f"INT8 ONNX -> {int8} ({int8.stat().st_size / 1e6:.1f} MB, {time.perf_counter() - t:.1f} s, "
          f"{len(excluded)} attention nodes kept float)", file=sys.stderr)
    frames = val_frames(DATA_DIR / "cache", args.eval_scenarios, frames=5, run=0, every=1, size=FRAME_SIZE)
    cms = {"fp32": evaluate_onnx(fp32, frames), "int8": evaluate_onnx(int8, frames),
           "int8_bilinear": evaluate_onnx(int8, frames, upsample="bilinear")}
    reps = {k: v.report() for k, v in cms.items()}
    summary = {f"{k}_miou": r.miou for k, r in reps.items()} | {k: r.per_class() for k, r in reps.items()}
    summary["frames"] = len(frames)
    print(json.dumps(summary, indent=1))
    if args.checkpoint is None and args.meta_checkpoint:
        from .train import load_checkpoint_model

        meta = load_checkpoint_model(Path(args.meta_checkpoint))[1]
    record = {k: v.matrix.tolist() for k, v in cms.items()} | {
        "meta": {k: meta[k] for k in ("config", "step", "images_seen", "train_s", "best_miou") if k in meta},
        "input_size": list(input_size), "excluded": excluded, "int8_path": str(int8),
        "eval_desc": f"scenarios 0..{args.eval_scenarios - 1}, run 0, all 5 frames each: {len(frames)} frames",
        "calib_desc": f"{len(calib)} frames of `val` scenarios 0..{args.calib_scenarios - 1}, run 1 "
                      "(a different noise run from the evaluation frames)",
    }
    Path(args.record).parent.mkdir(parents=True, exist_ok=True)
    Path(args.record).write_text(json.dumps(record))
    if args.card:
        _card_from_record(record, args)
    return summary


def cli(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="nsl_segmenter.export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", help="training checkpoint (.pt); omit to re-quantize --fp32-out")
    p.add_argument("--meta-checkpoint", help="checkpoint to read training metadata from when --checkpoint is omitted")
    p.add_argument("--input-size", type=int, nargs=2, default=DEFAULT_INPUT_SIZE, metavar=("H", "W"))
    p.add_argument("--fp32-out", default=str(DEFAULT_FP32))
    p.add_argument("--int8-out", default=str(DEFAULT_MODEL_PATH))
    p.add_argument("--calib-scenarios", type=int, default=8)
    p.add_argument("--eval-scenarios", type=int, default=16)
    p.add_argument("--card", default=str(DEFAULT_MODEL_PATH.parent / "MODEL_CARD.md"), help="'' to skip")
    p.add_argument("--latency-json", help="output of `python -m nsl_eval.bench_segmenter --json` for the card")
    p.add_argument("--latency-note", default="", help="a remark printed under the latency table")
    p.add_argument("--training-note", default="",
                   help="a remark printed under the training history (e.g. how a resumed run's phases differ)")
    p.add_argument("--record", default=str(DATA_DIR / "export_record.json"),
                   help="evaluation record written by an export, read by --card-only")
    p.add_argument("--card-only", action="store_true",
                   help="only rewrite --card from --record (e.g. after benchmarking with --latency-json)")
    main(p.parse_args(argv))


if __name__ == "__main__":
    cli()
