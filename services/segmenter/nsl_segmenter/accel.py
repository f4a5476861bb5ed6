"""One prepared training run on an accelerator machine (one CUDA GPU, many CPU cores, no network).

    services/segmenter/accel_run.sh --out "$OUT" --minutes 9          # on the machine, from the repo root
    python -m nsl_segmenter.accel --out DIR --minutes 9 [--resume]      # the same, PYTHONPATH set

What it does, all inside --minutes of wall time (setup included): checks that CUDA works, renders
fresh `train` scenes on all CPU cores but one (DataLoader workers), initialises SegFormer-B0 from
the shipped INT8 model (--init-onnx), trains it with bf16 autocast at a large batch with the
recipe of `nsl_segmenter.train` (rare-class crops, class-weighted CE + Lovász), validates and
checkpoints every minute, and leaves in --out only what comes back small:

    DIR/best.pt          fp16 weights of the best val mIoU + config, phases, history (~7.5 MB)
    DIR/history.json     validation history and the phases
    DIR/accel_report.json  hardware, versions, steps, crops, throughput, the fraction of time the
                         GPU loop waited for the renderers (high: raise --crops-per-scene)

best.pt and history.json are rewritten at every validation (every --val-minutes), so a run cut
short still returns its latest best.

The full checkpoint (fp32 weights, optimizer, RNG; ~45 MB) stays in --work, so a second call on
the same warm machine can --resume. Needs only the standard library, numpy, OpenCV, torch,
transformers and this repository's packages (nsl_schemas, nsl_sim, nsl_segmenter): a test runs
the dry run (--device cpu, tiny sizes) with every other third-party import refused.

Back here: `.venv-train/bin/python -m nsl_segmenter.export --checkpoint DIR/best.pt --training-note "..."`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

__all__ = ["main", "cli", "usable_cores", "SHIPPED_ONNX"]

SHIPPED_ONNX = Path(__file__).resolve().parent.parent / "models" / "segformer_b0_int8.onnx"
MAX_RETURN_BYTES = 16_000_000  # what one file in --out may weigh


def _cuda_check() -> dict:
    """Fail fast (exit 2) unless a CUDA device runs a small bf16 matmul; returns its facts."""
    import torch

    if not torch.cuda.is_available():
        print("accel: torch.cuda.is_available() is False (no GPU, or a CPU-only torch); "
              "pass --device cpu for a dry run", file=sys.stderr)
        raise SystemExit(2)
    dev = torch.device("cuda")
    a = torch.randn(256, 256, device=dev)
    ok = bool(torch.isfinite((a.bfloat16() @ a.bfloat16()).float()).all())
    props = torch.cuda.get_device_properties(dev)
    return {"gpu": props.name, "gpu_memory_gib": round(props.total_memory / 2**30, 1),
            "bf16": torch.cuda.is_bf16_supported(), "matmul_ok": ok, "cuda": torch.version.cuda}


def usable_cores() -> int:
    """CPU cores this process may use: its affinity set, capped by a cgroup v2 CPU quota (a container
    can see all of the host's cores in os.cpu_count() but be allowed only a few)."""
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            n = min(n, max(1, int(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return max(1, n)


def _shm_free_gib() -> float | None:
    try:
        st = os.statvfs("/dev/shm")
    except OSError:
        return None
    return round(st.f_bavail * st.f_frsize / 2**30, 2)


def main(args: argparse.Namespace) -> dict:
    t0 = time.time()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(args.work)
    import torch
    import transformers

    from .train import TrainConfig
    from .train import main as train_main

    cores = usable_cores()
    facts: dict = {"device": args.device, "cpu_count": os.cpu_count(), "usable_cores": cores, "torch": torch.__version__,
                   "transformers": transformers.__version__, "shm_free_gib": _shm_free_gib()}
    if args.device == "cuda":
        facts |= _cuda_check()
    workers = args.workers or max(1, cores - 1)
    facts["workers"] = workers
    print(f"accel: {json.dumps(facts)}", file=sys.stderr, flush=True)
    # written now and again at the end, so a run cut short still says what machine it had
    (out / "accel_report.json").write_text(json.dumps(facts | {"status": "running"}, indent=1))
    init = "" if args.resume else args.init_onnx
    cfg = TrainConfig(
        out=str(work), steps=args.steps, batch=args.batch, lr=args.lr, warmup=args.warmup, crop=tuple(args.crop),
        input_size=tuple(args.input_size), crops_per_scene=args.crops_per_scene, rare_p=args.rare_p,
        lovasz_weight=args.lovasz_weight, lovasz_stride=args.lovasz_stride, freq_scenes=args.freq_scenes,
        render_size=tuple(args.render_size),
        val_scenarios=args.val_scenarios, val_frames=args.val_frames, val_size=tuple(args.val_size),
        val_every=10**9, val_minutes=args.val_minutes, ckpt_minutes=args.ckpt_minutes, seed=args.seed,
        threads=args.threads, workers=workers, device=args.device, amp=args.amp, init_onnx=init,
        relief=args.relief, resume=args.resume, deadline=t0 + args.minutes * 60.0 - args.reserve_s, mirror=str(out),
        argv="nsl_segmenter.accel " + " ".join(args.argv),
    )
    summary = train_main(cfg)  # mirrors best.pt and history.json into --out as they change
    wall = time.time() - t0
    report = facts | {"status": "done",
        "steps": summary["step"], "images_seen": summary["images_seen"], "best_miou": summary["best_miou"],
        "best_step": summary["best_step"], "train_minutes": summary["train_minutes"], "setup_s": summary["setup_s"],
        "wall_minutes": round(wall / 60, 2), "batch": args.batch, "crop": list(args.crop),
        "crops_per_scene": args.crops_per_scene,
        "crops_per_s": round(summary["phase"]["images"] / max(1e-6, summary["phase"]["minutes"] * 60), 1),
        "data_wait_frac": summary["phase"].get("data_wait_frac"),
        "phase": summary["phase"],
    }
    if args.device == "cuda":
        report["max_gpu_memory_gib"] = round(torch.cuda.max_memory_allocated() / 2**30, 2)
    (out / "accel_report.json").write_text(json.dumps(report, indent=1))
    too_big = [p.name for p in out.iterdir() if p.is_file() and p.stat().st_size > MAX_RETURN_BYTES]
    if too_big:
        print(f"accel: files over {MAX_RETURN_BYTES} bytes in {out}: {too_big}", file=sys.stderr)
    print(json.dumps({k: report[k] for k in ("steps", "images_seen", "best_miou", "best_step", "train_minutes",
                                             "wall_minutes", "crops_per_s")}))
    return report


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="nsl_segmenter.accel", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="folder that comes back: best.pt, history.json, accel_report.json")
    p.add_argument("--work", default=os.path.join(os.environ.get("TMPDIR", "/tmp"), "nsl_accel"),
                   help="full checkpoints and caches (default %(default)s)")
    p.add_argument("--minutes", type=float, default=9.0, help="wall-time budget, setup included")
    p.add_argument("--reserve-s", type=float, default=20.0, help="seconds kept for the last validation and copies")
    p.add_argument("--device", default="cuda", choices=("cuda", "cpu"), help="cpu: the dry run")
    p.add_argument("--amp", default="auto", choices=("auto", "bf16", "fp16", "off"))
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--crops-per-scene", type=int, default=16,
                   help="crops cut from each rendered scene (rendering is the bottleneck on 16 cores)")
    p.add_argument("--crop", type=int, nargs=2, default=(256, 256), metavar=("H", "W"))
    p.add_argument("--lr", type=float, default=6e-4)
    p.add_argument("--warmup", type=int, default=50)
    p.add_argument("--steps", type=int, default=10**9, help="a step cap; the time budget normally ends the run")
    p.add_argument("--rare-p", type=float, default=0.5)
    p.add_argument("--lovasz-weight", type=float, default=1.0)
    p.add_argument("--lovasz-stride", type=int, default=2, help="the Lovász term on every n-th row and column")
    p.add_argument("--freq-scenes", type=int, default=128)
    p.add_argument("--render-size", type=int, nargs=2, default=(384, 512), metavar=("H", "W"))
    p.add_argument("--input-size", type=int, nargs=2, default=(384, 512), metavar=("H", "W"))
    p.add_argument("--val-scenarios", type=int, default=8)
    p.add_argument("--val-frames", type=int, default=5)
    p.add_argument("--val-size", type=int, nargs=2, default=(480, 640), metavar=("H", "W"))
    p.add_argument("--val-minutes", type=float, default=1.0)
    p.add_argument("--ckpt-minutes", type=float, default=1.0)
    p.add_argument("--seed", type=int, default=1, help="1: scenes the CPU runs (seed 0) never render")
    p.add_argument("--threads", type=int, default=2, help="torch threads of the training process")
    p.add_argument("--workers", type=int, default=0, help="rendering processes; 0 = all cores but one")
    p.add_argument("--init-onnx", default=str(SHIPPED_ONNX), help="'' = random initialisation")
    p.add_argument("--relief", action="store_true", help="also train the relief (not-flat) output channel")
    p.add_argument("--resume", action="store_true", help="continue --work's last checkpoint")
    return p


def cli(argv: list[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = _parser()
    args = p.parse_args(argv)
    args.argv = argv
    if args.minutes <= 0 or args.minutes * 60 <= args.reserve_s:
        p.error(f"--minutes {args.minutes} leaves nothing after --reserve-s {args.reserve_s}")
    if args.batch % args.crops_per_scene:
        p.error(f"--batch {args.batch} must be a multiple of --crops-per-scene {args.crops_per_scene}")
    if args.init_onnx and not args.resume and not Path(args.init_onnx).is_file():
        p.error(f"--init-onnx: no file {args.init_onnx}")
    if args.resume and not (Path(args.work) / "ckpt" / "last.pt").is_file():
        p.error(f"--resume: no checkpoint {Path(args.work) / 'ckpt' / 'last.pt'}")
    main(args)


if __name__ == "__main__":
    cli()
