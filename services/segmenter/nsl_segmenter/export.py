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
    n_out = int(model.decode_head.classifier.weight.shape[0])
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
        # every training phase behind these weights, so a later --init-onnx run and its card keep them
        "nsl.phases": json.dumps(meta.get("config", {}).get("phases", [])),
    } | ({"nsl.relief_channel": str(NUM_CLASSES)} if n_out == NUM_CLASSES + 1 else {}))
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
                     training_note=getattr(args, "training_note", ""),
                     frame_size=tuple(rec.get("frame_size", FRAME_SIZE)))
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


def _data_desc(cfg: dict) -> str:
    size = tuple(cfg.get("render_size", ()))
    if cfg.get("train_samples"):
        return (f"simulator `train` suite, `render_training_sample(i, size={size})` for i < {cfg['train_samples']}, "
                f"pre-rendered once, {cfg.get('crops_per_scene', 1)} crop(s) per drawn sample")
    return (f"fresh simulator `train` scenes rendered on the fly (`render_training_sample(seed * 1e9 + g, size={size})`, "
            f"a new scene for every group g), {cfg.get('crops_per_scene')} crops per scene, each with probability "
            f"{cfg.get('rare_p')} centred on a person / dog / bicycle / obstacle / fence / rocks instance")


def _lovasz_desc(cfg: dict) -> str:
    w = cfg.get("lovasz_weight", 0) or 0
    out = f" + {w} x Lovász-softmax (mean 1 - IoU surrogate over the classes present)" if w > 0 else ""
    if cfg.get("relief"):
        out += f" + {cfg.get('relief_weight')} x BCE of the relief channel"
    return out


def _init_desc(meta: dict) -> str:
    init = meta.get("init") or {}
    src = (meta.get("config") or {}).get("init_onnx")
    if src:
        return (f"from `{src}` (its dequantized weights; train step {init.get('nsl.train_step', '?')} of its own run), "
                "decoder BatchNorm statistics measured on 4 training scenes")
    return "random"


def _phase_commands(phases: list[dict]) -> str:
    lines = []
    for p in phases:
        argv = p.get("argv", "")
        if argv.startswith("nsl_segmenter.accel"):
            lines.append(f"bash services/segmenter/accel_run.sh {argv[len('nsl_segmenter.accel'):].strip()}")
        elif argv:
            lines.append(f".venv-train/bin/python -m nsl_segmenter.train {argv}")
    return "\n".join(lines) or ".venv-train/bin/python -m nsl_segmenter.train"


def _phases_table(phases: list[dict]) -> str:
    rows = ["| phase | steps | minutes | crops | batch | crop | hardware | precision | recipe |",
            "|---|---|---|---|---|---|---|---|---|"]
    for p in phases:
        mark = " (init model)" if p.get("before_init") else ""
        steps = f"{p.get('start_step', '?')}-{p.get('end_step', '?')}"
        crop = "x".join(str(v) for v in p.get("crop", [])) or "?"
        rows.append(f"| {p.get('phase', '?')}{mark} | {steps} | {p.get('minutes', '?')} | {p.get('images', '?')} | "
                    f"{p.get('batch', '?')} | {crop} | {p.get('hardware', '?')} | {p.get('amp', '?')} | {p.get('recipe', '?')} |")
    return "\n".join(rows)


def write_model_card(path: Path, *, meta: dict, fp: IoUReport | None, q: IoUReport, qb: IoUReport | None,
                     input_size: tuple[int, int],
                     eval_desc: str, calib_desc: str, excluded: list[str], int8_path: Path,
                     latency: dict | None, latency_note: str = "", training_note: str = "",
                     frame_size: tuple[int, int] = FRAME_SIZE) -> None:
    cfg = meta.get("config", {})
    hist = cfg.get("history", [])
    n_out = NUM_CLASSES + 1 if cfg.get("relief") else NUM_CLASSES
    relief_line = (f"\n  Channel {NUM_CLASSES} is the relief logit: sigmoid = P(not flat) (`nsl_sim.relief.not_flat_mask`, "
                   "slope > 10 deg or step > 0.1 m), returned as `Segmentation.relief`.") if cfg.get("relief") else ""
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
  3.7 M parameters), {NUM_CLASSES} classes of `nsl_schemas.taxonomy`, no pretrained (ImageNet) weights.
- Input: `pixel_values` (1, 3, {input_size[0]}, {input_size[1]}) float32 RGB, `(x / 255 - mean) / std` with
  ImageNet mean {[round(float(v), 3) for v in MEAN]} / std {[round(float(v), 3) for v in STD]}; frames of any size are resized to it
  (INTER_AREA down, INTER_LINEAR up) by `nsl_segmenter.preprocess`.
- Output: `logits` (1, {n_out}, {input_size[0] // 4}, {input_size[1] // 4}) at 1/4 input resolution (no in-graph
  upsample); the runtime takes softmax and argmax there and upsamples the label map (nearest) to the frame.{relief_line}
- Quantization: ONNX opset {OPSET}, `onnxruntime.quantization.quantize_static`, QDQ format, per-channel
  int8 weights, uint8 activations, MinMax calibration on {calib_desc}. Kept in float ({len(excluded)} nodes): every
  attention Softmax and the MatMul that reads it (a quantized Softmax becomes QLinearSoftmax, ~8x slower).

## Training
- Data: {_data_desc(cfg)}; augmentation: log-uniform scale {tuple(cfg.get('scale', ()))} around the inference scale,
  rotation +-30 deg, horizontal and vertical flips, {tuple(cfg.get('crop', ()))} crops, brightness / contrast / saturation /
  hue jitter, Gaussian blur p=0.3, Gaussian noise p=0.4.
- Loss and optimiser (last phase): cross-entropy on bilinearly upsampled logits with class weights (median frequency /
  frequency)^{cfg.get('class_weight_power')} clipped to [0.25, 5]{_lovasz_desc(cfg)}; AdamW lr {cfg.get('lr')} (linear warm-up
  {cfg.get('warmup')} steps, linear decay over the budget), weight decay {cfg.get('weight_decay')}, batch {cfg.get('batch')}, seed {cfg.get('seed')}.
- Initialisation: {_init_desc(meta)}.
- Exported checkpoint: step {meta.get('step')} of the last run ({meta.get('images_seen', '?')} augmented crops in that run,
  {float(meta.get('train_s', 0)) / 3600:.2f} h); the checkpoint with the best val mIoU is exported.
- Phases (every training run behind these weights, oldest first; steps count from 0 again after an
  initialisation from an exported model):

{_phases_table(cfg.get('phases', []))}

- Validation history of the last run (val mIoU on {cfg.get('val_scenarios')} `val` scenarios):
  {', '.join(f"step {h['step']}: {h['val_miou']:.3f}" for h in hist) or 'n/a'}
{training_note}

## Quality on `val` ({eval_desc})
Confusion matrix accumulated over all evaluation frames at frame resolution ({frame_size[0]}x{frame_size[1]}), labels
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
The phases' commands, in order (the accelerator phase ran `services/segmenter/accel_run.sh` with
these arguments on its machine; its `best.pt` came back and was exported here):
```
make install-train
{_phase_commands(cfg.get('phases', []))}
.venv-train/bin/python -m nsl_segmenter.export --checkpoint <the last phase's best.pt>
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
    frame_size = tuple(args.frame_size)
    calib = [rgb for rgb, _ in iter_val_frames(args.calib_scenarios, frames=args.eval_frames, run=1, every=2,
                                               size=frame_size)]
    int8 = Path(args.int8_out)
    t = time.perf_counter()
    excluded = quantize_int8(fp32, int8, calib)
    print(f"INT8 ONNX -> {int8} ({int8.stat().st_size / 1e6:.1f} MB, {time.perf_counter() - t:.1f} s, "
          f"{len(excluded)} attention nodes kept float)", file=sys.stderr)
    frames = val_frames(Path(args.cache_dir), args.eval_scenarios, frames=args.eval_frames, run=0, every=1,
                        size=frame_size)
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
        "meta": {k: meta[k] for k in ("config", "step", "images_seen", "train_s", "best_miou", "init") if k in meta},
        "input_size": list(input_size), "excluded": excluded, "int8_path": str(int8), "frame_size": list(frame_size),
        "eval_desc": f"scenarios 0..{args.eval_scenarios - 1}, run 0, all {args.eval_frames} frames each: "
                     f"{len(frames)} frames",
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
    p.add_argument("--eval-frames", type=int, default=5, help="frames per scenario (evaluation and calibration)")
    p.add_argument("--frame-size", type=int, nargs=2, default=FRAME_SIZE, metavar=("H", "W"),
                   help="size the val frames are rendered at (the camera's)")
    p.add_argument("--cache-dir", default=str(DATA_DIR / "cache"), help="where rendered val frames are cached")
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
