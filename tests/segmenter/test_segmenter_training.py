"""Training, the accelerator script and export, run for real in .venv-train (torch) on tiny sizes.

- the accelerator script's dry run: `accel_run.sh --device cpu` with only the packages the
  accelerator machine has (an import guard refuses every other third-party import from our code),
  then --resume, then `nsl_segmenter.export` of the returned fp16 checkpoint to FP32 + INT8 ONNX,
  which the runtime `Segmenter` loads and runs;
- torch-side units (tests/segmenter/train_checks.py): Lovász-softmax equals mean(1 - IoU) on one-hot
  predictions, the torch model built from the shipped INT8 ONNX reproduces its predictions, exact
  resume, the relief channel end to end.

Skipped only when .venv-train is missing: `make install-train` creates it; `make test` does where the
disk has room for CUDA torch, and otherwise writes why into .venv-train.skipped, which the skip quotes.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
TRAIN_PY = REPO / ".venv-train" / "bin" / "python"
SKIPPED = REPO / ".venv-train.skipped"
GUARD = Path(__file__).resolve().parent / "accel_guard"
SHIPPED = REPO / "services" / "segmenter" / "models" / "segformer_b0_int8.onnx"


def _missing_reason() -> str:
    why = SKIPPED.read_text().strip() if SKIPPED.exists() else ""
    return why or (".venv-train is missing: `make install-train` creates it (torch, transformers); "
                   "`make test` does so before the suite where the disk has room")


pytestmark = [
    pytest.mark.skipif(not TRAIN_PY.exists(), reason=_missing_reason()),
    pytest.mark.timeout(1800),  # a loaded 2-core machine; a quiet one takes about 2 minutes in all
    pytest.mark.slow,
]

TINY = ["--device", "cpu", "--batch", "4", "--crops-per-scene", "2", "--crop", "64", "64", "--render-size", "96", "128",
        "--input-size", "64", "96", "--val-scenarios", "1", "--val-frames", "1", "--val-size", "96", "128",
        "--val-minutes", "0.05", "--ckpt-minutes", "0.05", "--freq-scenes", "2", "--workers", "2", "--threads", "1",
        "--warmup", "2", "--reserve-s", "3"]


def _run(cmd: list[str], env: dict | None = None, timeout: float = 1200) -> subprocess.CompletedProcess:
    full_env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"} | (env or {})
    p = subprocess.run(cmd, cwd=REPO, env=full_env, capture_output=True, text=True, timeout=timeout)
    assert p.returncode == 0, f"{' '.join(cmd)} exited {p.returncode}:\n{p.stderr[-4000:]}"
    return p


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("accel")
    out, work, log = tmp / "out", tmp / "work", tmp / "guard.log"
    env = {"PYTHON": str(TRAIN_PY), "PYTHONPATH": str(GUARD), "NSL_IMPORT_GUARD_LOG": str(log)}
    script = ["bash", str(REPO / "services" / "segmenter" / "accel_run.sh"), "--out", str(out), "--work", str(work)]
    first = _run(script + ["--minutes", "0.25"] + TINY, env)
    hist1 = json.loads((out / "history.json").read_text())
    second = _run(script + ["--minutes", "0.2", "--resume"] + TINY, env)
    exp = tmp / "export"
    export = _run([str(TRAIN_PY), "-m", "nsl_segmenter.export", "--checkpoint", str(out / "best.pt"),
                   "--input-size", "64", "96", "--fp32-out", str(exp / "fp32.onnx"), "--int8-out", str(exp / "int8.onnx"),
                   "--calib-scenarios", "1", "--eval-scenarios", "1", "--eval-frames", "1", "--frame-size", "96", "128",
                   "--cache-dir", str(exp / "cache"), "--record", str(exp / "record.json"), "--card", str(exp / "CARD.md"),
                   "--training-note", "dry run of the accelerator script"])
    return {"out": out, "first": first, "second": second, "hist1": hist1, "export": export, "exp": exp,
            "guard": log.read_text() if log.exists() else ""}


def test_accel_dry_run_writes_small_best_checkpoint_and_history(dry_run) -> None:
    out = dry_run["out"]
    assert (out / "best.pt").stat().st_size < 16_000_000  # fp16 weights only
    assert (out / "history.json").stat().st_size < 16_000_000
    hist = dry_run["hist1"]
    assert hist["history"] and all(0.0 <= h["val_miou"] <= 1.0 for h in hist["history"])
    assert hist["history"][-1]["step"] >= 1 and "lovasz" in hist["history"][-1]
    report = json.loads((out / "accel_report.json").read_text())
    assert report["device"] == "cpu" and report["workers"] == 2 and report["steps"] >= 1
    assert report["train_minutes"] > 0 and report["crops_per_s"] > 0
    # the shipped model's two CPU phases come first, then this run's, initialised from it
    phases = hist["phases"]
    assert [p.get("before_init", False) for p in phases] == [True, True, False]
    assert phases[-1]["init"].endswith("segformer_b0_int8.onnx") and phases[-1]["batch"] == 4


def test_accel_imports_only_what_the_accelerator_machine_has(dry_run) -> None:
    # The guard was active (it refused msgpack to nsl_schemas.codec, which falls back without it) and the
    # run still succeeded: nothing else of ours needs a package the machine lacks.
    assert "msgpack imported by nsl_schemas.codec" in dry_run["guard"]


def test_accel_resume_continues_the_run(dry_run) -> None:
    assert "resumed from" in dry_run["second"].stderr
    hist = json.loads((dry_run["out"] / "history.json").read_text())
    steps = [h["step"] for h in hist["history"]]
    assert steps == sorted(steps) and len(steps) > len(dry_run["hist1"]["history"])
    assert steps[-1] > dry_run["hist1"]["history"][-1]["step"]
    assert [p["init"] for p in hist["phases"][2:]][-1] == "resume" and len(hist["phases"]) == 4


def test_export_of_the_returned_checkpoint_runs_in_the_segmenter(dry_run) -> None:
    from nsl_segmenter.core import Segmenter

    exp = dry_run["exp"]
    seg = Segmenter(exp / "int8.onnx")
    assert seg.input_size == (64, 96) and seg.metadata["nsl.precision"] == "int8-qdq"
    # the phases behind the best weights (3, or 4 when the resumed run improved val), kept for the next
    # --init-onnx run and its card
    phases = json.loads(seg.metadata["nsl.phases"])
    assert len(phases) in (3, 4) and [p.get("before_init", False) for p in phases[:3]] == [True, True, False]
    frame = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)
    out = seg.segment(frame)
    assert out.labels.shape == (96, 128) and out.posteriors.shape[1:] == (16, 24) and out.relief is None
    card = (exp / "CARD.md").read_text()
    assert "| 3 |" in card and "| 2 (init model) | 917-3378 |" in card and "dry run of the accelerator script" in card


@pytest.fixture(scope="module")
def torch_checks(tmp_path_factory) -> dict:
    work = tmp_path_factory.mktemp("train_checks")
    p = _run([str(TRAIN_PY), str(Path(__file__).resolve().parent / "train_checks.py"), str(work)])
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_lovasz_softmax_is_one_minus_iou_on_hard_predictions(torch_checks) -> None:
    assert torch_checks["lovasz_onehot"] == pytest.approx(torch_checks["one_minus_iou"], abs=1e-6)
    assert torch_checks["lovasz_perfect"] == pytest.approx(0.0, abs=1e-7)
    assert torch_checks["grad_finite"] and torch_checks["parts"] == ["ce", "lovasz"]


def test_torch_model_from_shipped_onnx_reproduces_its_predictions(torch_checks) -> None:
    # INT8 activations vs the dequantized weights in float: the model card puts INT8 within 0.1 mIoU
    # point of FP32, so nearly every 1/4-resolution cell must agree.
    assert torch_checks["frames"] == 2
    assert torch_checks["agreement"] >= 0.95
    assert torch_checks["logit_rms"] < 0.1


def test_resume_is_exact(torch_checks) -> None:
    assert torch_checks["mid_step"] == 2 and torch_checks["end_step"] == 4
    assert torch_checks["resume_trained_on"]
    assert torch_checks["resume_identical"]  # 4 steps straight == 2 steps, stop, --resume, 2 more
    assert torch_checks["groups"][0] == torch_checks["groups"][1] == 8  # the sample index continues
    assert torch_checks["phases"] == [1, 2]
    assert torch_checks["cli_resume"] == {"steps": 4, "batch": 4, "crop": [64, 64], "stop_at": 0, "lr": 1e-4}
    assert torch_checks["best_dtypes"] == ["torch.float16"]


def test_relief_channel_trains_exports_and_reaches_the_segmentation(torch_checks) -> None:
    from nsl_schemas.taxonomy import NUM_CLASSES
    from nsl_segmenter.core import Segmenter

    assert torch_checks["relief_outputs"] == NUM_CLASSES + 1 and torch_checks["relief_history"] >= 1
    assert torch_checks["relief_bn"] == "frozen" and torch_checks["bn_stats_kept"]
    seg = Segmenter(torch_checks["relief_onnx"])
    out = seg.segment(np.full((96, 128, 3), 90, np.uint8))
    assert out.relief is not None and out.relief.shape == out.posteriors.shape[1:] == (16, 24)
    assert out.relief.dtype == np.float32 and ((out.relief >= 0) & (out.relief <= 1)).all()
    np.testing.assert_allclose(out.posteriors.sum(axis=0), 1.0, atol=1e-4)  # softmax over the classes only
    assert Segmenter(SHIPPED).segment(np.full((96, 128, 3), 90, np.uint8)).relief is None


@pytest.mark.parametrize(("args", "named"), [
    (["--minutes", "0"], "--minutes"),
    (["--batch", "6", "--crops-per-scene", "4"], "--crops-per-scene"),
    (["--resume", "--work", "/nonexistent/nsl"], "--resume"),
])
def test_accel_cli_refuses_bad_options_with_exit_2(tmp_path: Path, args: list[str], named: str) -> None:
    p = subprocess.run([str(TRAIN_PY), "-m", "nsl_segmenter.accel", "--out", str(tmp_path), *args],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and named in p.stderr and "Traceback" not in p.stderr
