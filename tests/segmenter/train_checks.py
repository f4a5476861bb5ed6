"""Torch-side checks of the training code, run by test_segmenter_training.py in .venv-train (which has
torch); prints one JSON object. Usage: .venv-train/bin/python tests/segmenter/train_checks.py WORKDIR
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
from nsl_schemas.taxonomy import NUM_CLASSES
from nsl_segmenter.data import iter_val_frames
from nsl_segmenter.export import export_fp32
from nsl_segmenter.losses import lovasz_softmax, segmentation_loss
from nsl_segmenter.metrics import ConfusionMatrix
from nsl_segmenter.onnx_init import compare_with_onnx
from nsl_segmenter.train import TrainConfig, _parse, load_checkpoint_model
from nsl_segmenter.train import main as train_main

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "services" / "segmenter" / "models" / "segformer_b0_int8.onnx"


def lovasz_checks() -> dict:
    rng = np.random.default_rng(0)
    gt = rng.integers(0, 5, (2, 12, 16))
    gt[0, :2] = 255  # ignored pixels
    pred = np.where(rng.random(gt.shape) < 0.7, gt, rng.integers(0, 5, gt.shape)) % 5
    onehot = torch.nn.functional.one_hot(torch.from_numpy(pred), 6).permute(0, 3, 1, 2).float()
    got = float(lovasz_softmax(onehot, torch.from_numpy(gt)))
    cm = ConfusionMatrix(6)
    for g, p in zip(gt, pred, strict=True):
        cm.update(g.astype(np.uint8), p.astype(np.uint8))
    rep = cm.report()
    want = float(np.mean(1.0 - rep.iou[rep.present]))
    perfect = float(lovasz_softmax(torch.nn.functional.one_hot(torch.from_numpy(np.where(gt == 255, 0, gt)), 6)
                                   .permute(0, 3, 1, 2).float(), torch.from_numpy(gt)))
    logits = torch.randn(2, 6, 12, 16, requires_grad=True)
    loss, parts = segmentation_loss(logits, torch.from_numpy(gt), lovasz_weight=1.0)
    loss.backward()
    return {"lovasz_onehot": got, "one_minus_iou": want, "lovasz_perfect": perfect,
            "grad_finite": bool(torch.isfinite(logits.grad).all()), "parts": sorted(parts)}


def tiny(out: Path, **kw) -> TrainConfig:
    base = dict(out=str(out), steps=4, batch=4, crops_per_scene=2, crop=(64, 64), render_size=(96, 128),
                input_size=(64, 96), val_scenarios=1, val_frames=1, val_size=(96, 128), val_every=2,
                freq_scenes=2, workers=1, threads=1, warmup=1)
    return TrainConfig(**(base | kw))


def resume_checks(work: Path) -> dict:
    train_main(tiny(work / "straight"))
    train_main(tiny(work / "split", stop_at=2))
    mid = torch.load(work / "split" / "ckpt" / "last.pt", weights_only=False)
    # the CLI's --resume takes the saved options over (not the one-off --stop-at); given ones win
    cli_cfg = _parse(["--out", str(work / "split"), "--resume", "--lr", "1e-4"])
    cli_resume = {"steps": cli_cfg.steps, "batch": cli_cfg.batch, "crop": list(cli_cfg.crop),
                  "stop_at": cli_cfg.stop_at, "lr": cli_cfg.lr}
    train_main(tiny(work / "split", resume=True))
    a = torch.load(work / "straight" / "ckpt" / "last.pt", weights_only=False)
    b = torch.load(work / "split" / "ckpt" / "last.pt", weights_only=False)
    same = all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    moved = not all(torch.equal(mid["model"][k], b["model"][k]) for k in a["model"])
    best = torch.load(work / "split" / "ckpt" / "best.pt", weights_only=False)
    return {"resume_identical": same, "resume_trained_on": moved, "mid_step": mid["step"], "end_step": b["step"],
            "groups": [a["groups"], b["groups"]], "cli_resume": cli_resume, "phases": [p["phase"] for p in b["config"]["phases"]],
            "best_dtypes": sorted({str(v.dtype) for v in best["model"].values() if v.is_floating_point()})}


def relief_checks(work: Path) -> dict:
    summary = train_main(tiny(work / "relief", steps=2, relief=True, init_onnx=str(SHIPPED)))
    model, meta = load_checkpoint_model(work / "relief" / "ckpt" / "best.pt")
    last = torch.load(work / "relief" / "ckpt" / "last.pt", weights_only=False)
    onnx_path = work / "relief_fp32.onnx"
    export_fp32(work / "relief" / "ckpt" / "best.pt", onnx_path, (64, 96))
    return {"relief_outputs": int(model.decode_head.classifier.weight.shape[0]), "relief_onnx": str(onnx_path),
            "relief_steps": summary["step"], "relief_history": len(meta["config"]["history"]),
            # initialised from ONNX: the decoder BatchNorm is frozen, its running statistics unchanged
            "relief_bn": last["config"]["bn"],
            "bn_stats_kept": int(last["model"]["decode_head.batch_norm.num_batches_tracked"]) == 0}


def main() -> None:
    work = Path(sys.argv[1])
    work.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(1)
    frames = [rgb for rgb, _ in iter_val_frames(2, frames=1, size=(480, 640))]
    res = {"num_classes": NUM_CLASSES} | lovasz_checks() | compare_with_onnx(SHIPPED, frames)
    res |= resume_checks(work) | relief_checks(work)
    print(json.dumps(res))


if __name__ == "__main__":
    main()
