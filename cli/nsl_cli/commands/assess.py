"""`nsl site assess IMAGE...`: the in-process pipeline on an image sequence (docs/DESIGN.md#ranking).

The images are one approach sequence, oldest first; together they are the multi-frame window, and
the proposal printed is the one for the last image.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path
from typing import Annotated

import typer

from ..options import JsonOut, check_json_out, fail, say, write_json

DEFAULT_HFOV_DEG = 73.7  # the simulator's camera (Intrinsics.for_size)
DEFAULT_ALTITUDE_M = 30.0  # only for scale when --altitude is not given; said so in the output


def _read_frames(images: list[Path]):
    import cv2
    import numpy as np

    from ..images import ImageFileError, check_image_file  # imports numpy: keep `nsl --help` light

    frames = []
    for path in images:
        if not path.exists():
            raise fail(f"{path}: no such file")
        if path.is_dir():
            raise fail(f"{path}: is a directory, not an image")
        try:
            check_image_file(path)  # from the header, before decoding: at least 32 px, at most 8192 px a side
        except ImageFileError as exc:
            raise fail(str(exc)) from None
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None or img.size == 0:
            raise fail(f"{path}: not a readable image (PNG, JPEG, ...)")
        if img.dtype != np.uint8:
            img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
        if img.ndim == 2:
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        elif img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
        else:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        if frames and img.shape != frames[0].shape:
            h0, w0 = frames[0].shape[:2]
            raise fail(f"{path}: is {img.shape[1]}x{img.shape[0]} px but {images[0]} is {w0}x{h0} px; "
                       "all frames of a sequence must have one size")
        frames.append(img)
    return frames


def _read_labels(paths: list[Path], images: list[Path], shape: tuple[int, int]):
    import cv2

    from ..images import ImageFileError, check_image_file

    if len(paths) != len(images):
        raise fail(f"--labels: {len(paths)} label maps for {len(images)} images; give one per image, in order")
    out = []
    for path in paths:
        try:
            lab = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) if path.is_file() and check_image_file(path, 1) else None
        except ImageFileError as exc:
            raise fail(str(exc)) from None
        if lab is None:
            raise fail(f"{path}: not a readable label map (a PNG of class ids)")
        if lab.ndim != 2:
            raise fail(f"{path}: a label map must be single-channel class ids, got {lab.shape[2]} channels")
        if lab.shape != shape:
            raise fail(f"{path}: is {lab.shape[1]}x{lab.shape[0]} px but the images are {shape[1]}x{shape[0]} px")
        out.append(lab.astype("uint8"))
    return out


def _parse_target(text: str | None) -> tuple[float, float] | None:
    if text is None:
        return None
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise fail(f"--target must be X,Y in image px, e.g. 412,230; got {text!r}") from None
    return x, y


def _proposal_dict(p) -> dict:
    import dataclasses

    d = dataclasses.asdict(p)
    d["schema"] = p.SCHEMA
    return d


def _summary_line(name: str, p) -> str:
    if p.status != "ok":
        return f"{name}: no safe site"
    x, y = p.touchdown_px
    return f"{name}: region {p.region_id} at ({x:.0f}, {y:.0f}) px, score {p.score:.2f}"


def assess(
    images: Annotated[list[Path] | None, typer.Argument(help="image sequence, oldest first (the multi-frame window)")] = None,
    mission: Annotated[str, typer.Option(help="safe, emergency or rescue")] = "safe",
    target: Annotated[str | None, typer.Option(help="X,Y px in the last image: the emergency centre or rescue target")] = None,
    json_out: JsonOut = None,
    png: Annotated[Path | None, typer.Option(help="write a picture of the decision (last frame) here")] = None,
    altitude: Annotated[float | None, typer.Option(help="height above ground in m (gives the scale and the offsets)")] = None,
    hfov: Annotated[float, typer.Option(help="horizontal field of view of the camera in degrees")] = DEFAULT_HFOV_DEG,
    missions: Annotated[Path | None, typer.Option(help="mission config YAML (default: the shipped missions.yaml)")] = None,
    perception: Annotated[str, typer.Option(help="model (the segmenter) or gt (label maps from --labels)")] = "model",
    labels: Annotated[list[Path] | None, typer.Option(help="ground-truth label map per image (perception gt; repeatable)")] = None,
    model: Annotated[Path | None, typer.Option(help="segmenter ONNX model (default: the shipped one)")] = None,
    reasons: Annotated[int, typer.Option(min=1, help="how many reasons to print")] = 8,
) -> None:
    """Assess an image sequence and propose a touchdown point for its last frame, with the reasons.

    Images are PNG, JPEG or BMP files of 32 to 8192 px a side (checked from the header before decoding).
    """
    if not images:
        raise fail("no images given: nsl site assess IMAGE... (the sequence, oldest first)")
    if mission not in ("safe", "emergency", "rescue"):
        raise fail(f"--mission must be safe, emergency or rescue; got {mission!r}")
    if perception not in ("model", "gt"):
        raise fail(f"--perception must be model or gt; got {perception!r}")
    if not 1.0 <= hfov < 179.0:
        raise fail(f"--hfov must be in degrees between 1 and 179; got {hfov}")
    if altitude is not None and not (altitude > 0 and math.isfinite(altitude)):
        raise fail(f"--altitude must be a positive number of metres; got {altitude}")
    check_json_out(json_out)
    tgt = _parse_target(target)
    frames = _read_frames(images)
    h, w = frames[0].shape[:2]
    gt_labels = None
    if perception == "gt":
        if not labels:
            raise fail("--perception gt needs --labels LABELS.png for every image")
        gt_labels = _read_labels(labels, images, (h, w))
    if model is not None and not model.is_file():
        raise fail(f"--model {model}: no such file")

    from nsl_pipeline import Pipeline, PipelineError
    from nsl_ranker import ConfigError, RankerConfig
    from nsl_schemas.messages import Intrinsics, Mission

    try:
        config = RankerConfig.load(missions)
    except ConfigError as exc:
        raise fail(str(exc)) from None
    intr = Intrinsics.for_size(h, w, math.radians(hfov))
    f = intr.fx
    notes = []
    alt_for_scale = altitude
    if altitude is None:
        alt_for_scale = DEFAULT_ALTITUDE_M
        notes.append(f"altitude unknown: assumed {DEFAULT_ALTITUDE_M:.0f} m for scale (give --altitude); "
                     "no ground offset")
    setup_errors: tuple[type[Exception], ...] = (PipelineError, ConfigError)
    if perception == "model":
        from nsl_segmenter import SegmenterError

        setup_errors += (SegmenterError,)
    try:
        # frame_id: the target is in the last image (the ranker fixes it on the ground there).
        pipe = Pipeline(perception=perception, mission=Mission(mode=mission, target_px=tgt,  # type: ignore[arg-type]
                                                               frame_id=len(frames) - 1),
                        ranker_config=config, model_path=str(model) if model else None)
    except setup_errors as exc:  # e.g. no model file, or one that is not a segmenter
        raise fail(str(exc)) from None
    results = []
    gsd = alt_for_scale / f
    for i, rgb in enumerate(frames):
        try:
            results.append(pipe.process(rgb, intrinsics=intr, labels=None if gt_labels is None else gt_labels[i],
                                        altitude_m=altitude, gsd_m=gsd, stamp_ns=i * 200_000_000, frame_id=i))
        except (PipelineError, ValueError) as exc:  # what a stage says about this frame's input
            wrong = labels[i] if gt_labels is not None else images[i]
            raise fail(f"{wrong}: {exc}") from None
    last = results[-1]
    p = last.proposal
    stage_ms = {s: statistics.median(r.timings_ms[s] for r in results) for s in (*_stages(), "total")}

    if png is not None:
        import cv2
        from nsl_ranker.overlay import draw_decision

        picture = draw_decision(frames[-1], last.graph.region_map, last.evaluation, p, max_reasons=reasons)
        try:
            png.parent.mkdir(parents=True, exist_ok=True)
            ok = cv2.imwrite(str(png), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
        except (OSError, cv2.error) as exc:
            raise fail(f"--png {png}: cannot write: {exc}") from None
        if not ok:
            raise fail(f"--png {png}: cannot write (use a .png file name in a writable folder)")

    echo = say(json_out)
    if json_out is not None:
        out = {
            "proposal": _proposal_dict(p),
            "frames": [{"file": str(path), "status": r.proposal.status, "region_id": r.proposal.region_id,
                        "touchdown_px": r.proposal.touchdown_px, "score": r.proposal.score,
                        "regions": len(r.graph.regions), "timings_ms": r.timings_ms}
                       for path, r in zip(images, results, strict=True)],
            "timings_ms_median": stage_ms,
            "perception": perception,
            "notes": notes,
        }
        if png is not None:
            out["png"] = str(png)
        write_json(out, json_out, default=_json_default, indent=2)

    for path, r in zip(images[:-1], results[:-1], strict=False):
        echo(_summary_line(path.name, r.proposal))
    echo(_describe(images[-1].name, p, len(last.graph.regions)))
    echo("reasons:")
    for text in p.reasons[:reasons]:
        echo(f"  - {text}")
    if len(p.reasons) > reasons:
        echo(f"  ({len(p.reasons) - reasons} more with --reasons N or --json PATH)")
    for n in notes:
        echo(f"note: {n}")
    echo("timing (median ms per frame): "
               + ", ".join(f"{s} {stage_ms[s]:.1f}" for s in (*_stages(), "total")))
    if png is not None:
        echo(f"picture: {png}")


def _stages() -> tuple[str, ...]:
    from nsl_pipeline import STAGES

    return STAGES


def _describe(name: str, p, n_regions: int) -> str:
    if p.status != "ok":
        return f"{name}: NO SAFE SITE under mission {p.mission} ({n_regions} regions)"
    x, y = p.touchdown_px
    text = (f"{name}: mission {p.mission}: land in region {p.region_id} at ({x:.0f}, {y:.0f}) px, "
            f"bearing ({math.degrees(p.angle_x):+.1f}, {math.degrees(p.angle_y):+.1f}) deg, "
            f"clearance {p.clearance_m:.1f} m, score {p.score:.2f}")
    if p.offset_m is not None:
        text += f", offset {p.offset_m[0]:+.1f} m forward {p.offset_m[1]:+.1f} m right, distance {p.distance_m:.1f} m"
    return text


def _json_default(obj):
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def register(app: typer.Typer) -> None:
    site = typer.Typer(help="Landing-site assessment of your own images (the in-process pipeline), and why / why-not "
                            "from the running ranker.", no_args_is_help=True)
    site.command("assess")(assess)
    from ..why import why, why_not  # the running ranker's why / why-not (logic in nsl_cli.why)

    site.command("why")(why)
    site.command("why-not")(why_not)
    app.add_typer(site, name="site")
