"""`nsl sim render` and `nsl sim preview`: write a scenario's frames and ground truth, or a contact sheet."""

from __future__ import annotations

import json
import os
from pathlib import Path

import typer

from ..options import ScenarioOpt, parse_scenarios


def _fail(msg: str) -> None:
    typer.echo(f"nsl sim: {msg}", err=True)
    raise typer.Exit(2)


def _writable_dir(out: Path) -> Path:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        _fail(f"cannot create output folder {str(out)!r}: {e.strerror or e}")
    if not out.is_dir():
        _fail(f"output path {str(out)!r} exists and is not a folder")
    if not os.access(out, os.W_OK | os.X_OK):
        _fail(f"output folder {str(out)!r} is not writable")
    return out


def _write_png(path: Path, img) -> None:
    import cv2

    arr = img[..., ::-1] if img.ndim == 3 else img
    try:
        ok = cv2.imwrite(str(path), arr)
    except cv2.error:
        ok = False
    if not ok:
        _fail(f"could not write {str(path)!r}")


def register(app: typer.Typer) -> None:
    sim = typer.Typer(help="Procedural aerial scenes with ground truth (nsl_sim).", no_args_is_help=True)

    @sim.command("render")
    def render(
        scenario: ScenarioOpt,
        run: int = typer.Option(0, "--run", help="noise / lighting / agents variant (SIL uses 0-4)"),
        out: Path = typer.Option(..., "--out", help="output folder"),
        frames: int = typer.Option(5, "--frames", help="frames in the approach sequence"),
        width: int = typer.Option(640, "--width"),
        height: int = typer.Option(480, "--height"),
    ) -> None:
        """Write one scenario: frame_XX.png (RGB), labels_XX.png (class ids), final safe / boundary / rescue masks and scenario.json."""
        sel = parse_scenarios(scenario, single=True)
        suite, index = sel.suite, sel.indices[0]
        if run < 0:
            _fail(f"--run must be >= 0, got {run}")
        from nsl_sim.scenario import check_render_size

        try:
            check_render_size(frames, (height, width))
        except ValueError as exc:
            _fail(f"--frames / --width / --height: {exc}")
        out = _writable_dir(out)
        import numpy as np
        from nsl_schemas.taxonomy import colorize
        from nsl_sim import render_scenario

        sc = render_scenario(suite, index, run=run, frames=frames, size=(height, width))
        meta_frames = []
        for i, f in enumerate(sc.frames):
            _write_png(out / f"frame_{i:02d}.png", f.rgb)
            _write_png(out / f"labels_{i:02d}.png", f.labels)
            k = f.intrinsics
            meta_frames.append({
                "rgb": f"frame_{i:02d}.png", "labels": f"labels_{i:02d}.png", "stamp_ns": f.stamp_ns,
                "altitude_m": f.altitude_m, "roll": f.roll, "pitch": f.pitch, "yaw": f.yaw, "position_m": list(f.position),
                "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height},
                "gsd_m_per_px": {"median": float(np.median(f.gsd)), "min": float(f.gsd.min()), "max": float(f.gsd.max())},
            })
        last = sc.frames[-1]
        _write_png(out / "labels_color_final.png", colorize(last.labels))
        _write_png(out / "safe_mask.png", sc.safe_mask.astype(np.uint8) * 255)
        _write_png(out / "obstacle_boundary.png", sc.obstacle_boundary.astype(np.uint8) * 255)
        _write_png(out / "rescue_target_mask.png", sc.rescue_target_mask.astype(np.uint8) * 255)
        np.save(out / "height_final.npy", last.height)
        np.save(out / "gsd_final.npy", last.gsd)
        doc = {
            "suite": suite, "index": index, "run": run, "family": sc.family, "frames": meta_frames,
            "mission_centre_px": list(sc.mission_centre_px), "safe_mask": "safe_mask.png",
            "obstacle_boundary": "obstacle_boundary.png", "rescue_target_mask": "rescue_target_mask.png",
            "safe_pixels": int(sc.safe_mask.sum()),
            "meta": {k: v for k, v in sc.meta.items()},
        }
        try:
            (out / "scenario.json").write_text(json.dumps(doc, indent=2, default=float))
        except OSError as e:
            _fail(f"could not write {str(out / 'scenario.json')!r}: {e.strerror or e}")
        typer.echo(f"{suite}/{index} run {run} ({sc.family}): {len(sc.frames)} frames, {int(sc.safe_mask.sum())} safe px -> {out}")

    @sim.command("preview")
    def preview(
        scenario: str = typer.Option(..., "--scenario",
                                     help="SUITE:SEL, one row per scenario; e.g. val:0-8 gives one row per family"),
        out: Path = typer.Option(..., "--out", help="output PNG file"),
        run: int = typer.Option(0, "--run"),
        frames: int = typer.Option(1, "--frames", help="frames rendered per scenario (only the final one is shown)"),
        width: int = typer.Option(320, "--width", help="width of one tile in px"),
        image_width: int = typer.Option(640, "--image-width", help="rendered frame width"),
        image_height: int = typer.Option(480, "--image-height", help="rendered frame height"),
    ) -> None:
        """Contact sheet: RGB | ground-truth overlay with obstacle boundaries | safe zone, mission centre and rescue target."""
        sel = parse_scenarios(scenario)
        if sel.indices is None:
            _fail(f"--scenario must list the scenarios to show, e.g. {sel.suite}:0-8; got {scenario!r}")
        if out.suffix.lower() not in (".png", ".jpg", ".jpeg"):
            _fail(f"--out must name a .png or .jpg file, got {str(out)!r}")
        _writable_dir(out.parent if str(out.parent) else Path("."))
        from nsl_sim import render_scenario
        from nsl_sim.preview import contact_sheet
        from nsl_sim.scenario import check_render_size

        try:
            check_render_size(frames, (image_height, image_width))
        except ValueError as exc:
            _fail(f"--frames / --image-width / --image-height: {exc}")
        if not 16 <= width <= 4096 or len(sel.indices) > 64:
            _fail(f"--width must be 16..4096 px and at most 64 scenarios shown; got {width} px, {len(sel.indices)}")
        scs = [render_scenario(sel.suite, i, run=run, frames=frames, size=(image_height, image_width)) for i in sel.indices]
        _write_png(out, contact_sheet(scs, width))
        typer.echo(f"wrote {out} ({len(scs)} scenarios of {sel.suite})")

    app.add_typer(sim, name="sim")
