"""`nsl pssg build` and `nsl pssg render`: build scene graphs from a label image or a simulated scenario."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..options import JsonOut, ScenarioOpt, parse_scenarios, say, write_json


def _fail(msg: str) -> typer.Exit:
    typer.echo(f"nsl pssg: {msg}", err=True)
    return typer.Exit(2)


def _read_labels(path: Path):
    """Class ids from a .npy, a single-channel PNG of ids, or an RGB PNG in the taxonomy colours."""
    import cv2
    import numpy as np
    from nsl_schemas.taxonomy import NUM_CLASSES, PALETTE

    if not path.is_file():
        raise _fail(f"label file not found: {path}")
    if path.suffix.lower() == ".npy":
        try:
            lab = np.load(path, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise _fail(f"cannot read {path} as a numpy array: {exc}") from None
    else:
        lab = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if lab is None:
            raise _fail(f"cannot read {path} as an image (PNG of class ids or taxonomy colours expected)")
        if lab.ndim == 3:
            rgb = lab[:, :, 2::-1] if lab.shape[2] in (3, 4) else lab
            rgb = np.ascontiguousarray(rgb[:, :, :3])
            key = (rgb[:, :, 0].astype(np.int32) << 16) | (rgb[:, :, 1].astype(np.int32) << 8) | rgb[:, :, 2]
            pal = (PALETTE[:, 0].astype(np.int32) << 16) | (PALETTE[:, 1].astype(np.int32) << 8) | PALETTE[:, 2]
            order = np.argsort(pal)
            pos = np.clip(np.searchsorted(pal[order], key), 0, NUM_CLASSES - 1)
            ok = pal[order][pos] == key
            if not ok.all():
                raise _fail(f"{path}: {int((~ok).sum())} pixels have colours outside the taxonomy palette "
                            "(give a single-channel PNG of class ids, or taxonomy colours)")
            lab = order[pos].astype(np.uint8)
    if lab.ndim != 2 or lab.size == 0:
        raise _fail(f"{path}: labels must be a non-empty (H, W) map, got shape {lab.shape}")
    if lab.dtype.kind not in "iu" or int(lab.min()) < 0 or int(lab.max()) >= NUM_CLASSES:
        raise _fail(f"{path}: class ids must be integers in [0, {NUM_CLASSES - 1}]")
    return lab.astype(np.uint8)


def _write(path: Path, data, what: str) -> None:
    import cv2

    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, str):
            path.write_text(data)
            return
        ok = cv2.imwrite(str(path), data[..., ::-1])
    except (OSError, cv2.error) as exc:
        raise _fail(f"cannot write {what} to {path}: {exc}") from None
    if not ok:
        raise _fail(f"cannot write {what} to {path} (unsupported extension? use .png)")


def _summary(graph) -> str:
    from collections import Counter

    from nsl_schemas.taxonomy import CLASS_NAMES

    rels = Counter(e.name for e in graph.relations)
    lines = [f"{len(graph.regions)} regions, {len(graph.relations)} relations, build {graph.build_ms:.1f} ms",
             "  id  class         area_m2  large  regular  flat  stable  smooth  access  moving"]
    for r in graph.regions:
        a = r.attributes
        lines.append(f"{r.id:4d}  {CLASS_NAMES[r.cls]:<12s} {r.area_m2:8.1f}  {a['is_large_area']:.2f}   "
                     f"{a['is_regular_shape']:.2f}    {a['is_flat_surface']:.2f}  {a['is_stable_surface']:.2f}    "
                     f"{a['is_smooth_surface']:.2f}    {a['is_accessible']:.2f}    {a['is_moving']:.2f}")
    lines.append("relations: " + ", ".join(f"{k} {v}" for k, v in sorted(rels.items())))
    return "\n".join(lines)


def register(app: typer.Typer) -> None:
    pssg = typer.Typer(help="Probabilistic scene graphs (nsl_pssg): regions, attributes, relations.",
                       no_args_is_help=True)

    @pssg.command("build")
    def build(
        labels: Annotated[Path, typer.Argument(help="class map: .npy, PNG of class ids, or PNG in taxonomy colours")],
        gsd: Annotated[float | None, typer.Option(help="ground sample distance, m / px")] = None,
        altitude: Annotated[float | None, typer.Option(help="altitude above ground, m (gsd = altitude / fx)")] = None,
        hfov_deg: Annotated[float, typer.Option(help="horizontal field of view for the intrinsics, degrees")] = 73.7,
        work_scale: Annotated[int | None, typer.Option(min=1, help="frame px per work px (default: PssgConfig's)")] = None,
        noise: Annotated[float, typer.Option(min=0.0, help="logit noise of the stand-in posteriors")] = 0.0,
        seed: Annotated[int, typer.Option(help="noise seed")] = 0,
        rgb: Annotated[Path | None, typer.Option(help="RGB image of the same size: texture statistics")] = None,
        json_out: JsonOut = None,
        include_map: Annotated[bool, typer.Option(help="include the region map in the JSON")] = False,
        overlay: Annotated[Path | None, typer.Option(help="write a PNG audit overlay")] = None,
        scallop: Annotated[Path | None, typer.Option(help="write the Scallop facts")] = None,
    ) -> None:
        """Build the PSSG of one label map (stand-in posteriors from the labels) and print a summary."""
        import cv2
        import numpy as np
        from nsl_pssg import PssgBuilder, PssgConfig, from_labels
        from nsl_pssg.export import render_overlay, to_dict, to_scallop
        from nsl_pssg.synthetic import default_intrinsics

        lab = _read_labels(labels)
        if gsd is None and altitude is None:
            raise _fail("give --gsd (m / px) or --altitude (m)")
        if gsd is not None and not gsd > 0:
            raise _fail(f"--gsd must be positive, got {gsd}")
        if altitude is not None and not altitude > 0:
            raise _fail(f"--altitude must be positive, got {altitude}")
        if not 1.0 < hfov_deg < 179.0:
            raise _fail(f"--hfov-deg must be in (1, 179), got {hfov_deg}")
        img = None
        if rgb is not None:
            bgr = cv2.imread(str(rgb), cv2.IMREAD_COLOR)
            if bgr is None:
                raise _fail(f"cannot read {rgb} as an image")
            if bgr.shape[:2] != lab.shape:
                raise _fail(f"--rgb is {bgr.shape[1]}x{bgr.shape[0]}, labels are {lab.shape[1]}x{lab.shape[0]}")
            img = np.ascontiguousarray(bgr[:, :, ::-1])
        k = default_intrinsics(lab.shape[0], lab.shape[1], hfov_deg)
        builder = PssgBuilder(PssgConfig() if work_scale is None else PssgConfig(work_scale=work_scale))
        try:
            graph = builder.build(lab, from_labels(lab, noise=noise, seed=seed), gsd, k, altitude_m=altitude, rgb=img)
        except ValueError as exc:
            raise _fail(str(exc)) from None
        echo = say(json_out)
        echo(_summary(graph))
        if json_out is not None:
            if str(json_out) != "-":
                _write(json_out, "", "JSON")  # makes the folder, as for the other outputs
            write_json(to_dict(graph, include_map=include_map, ndigits=4), json_out)
            echo(f"json: {json_out}")
        if scallop is not None:
            _write(scallop, to_scallop(graph), "Scallop facts")
            echo(f"scallop: {scallop}")
        if overlay is not None:
            _write(overlay, render_overlay(graph, rgb=img), "overlay")
            echo(f"overlay: {overlay}")

    @pssg.command("render")
    def render(
        scenario: ScenarioOpt = "sil:0",
        run: Annotated[int, typer.Option(help="noise / lighting / agents variant")] = 0,
        frames: Annotated[int, typer.Option(min=1, help="frames of the approach sequence")] = 5,
        work_scale: Annotated[int | None, typer.Option(min=1, help="frame px per work px (default: PssgConfig's)")] = None,
        noise: Annotated[float, typer.Option(min=0.0, help="logit noise of the stand-in posteriors")] = 0.0,
        out: Annotated[Path, typer.Option(help="output folder: overlay per frame, JSON + Scallop of the last")] = Path("out/pssg"),
    ) -> None:
        """Build graphs over a simulated approach (ground-truth labels as perception) and write overlays."""
        sel = parse_scenarios(scenario, single=True)
        suite, index = sel.suite, sel.indices[0]
        import numpy as np
        from nsl_pssg import PssgBuilder, PssgConfig, from_labels
        from nsl_pssg.export import render_overlay, to_json, to_scallop

        try:
            from nsl_sim import render_scenario
        except ImportError:
            raise _fail("nsl_sim is not installed (pip install -e sim)") from None
        try:
            sc = render_scenario(suite, index, run, frames=frames)
        except (ValueError, IndexError) as exc:
            raise _fail(str(exc)) from None
        builder = PssgBuilder(PssgConfig() if work_scale is None else PssgConfig(work_scale=work_scale))
        graph = None
        for i, f in enumerate(sc.frames):
            post = from_labels(f.labels, noise=noise, seed=1000 * run + i)
            graph = builder.build(f.labels, post, np.asarray(f.gsd), f.intrinsics, altitude_m=f.altitude_m, frame_id=i,
                                  stamp_ns=f.stamp_ns, rgb=f.rgb)
            path = out / f"{suite}_{index:03d}_r{run}_f{i}.png"
            _write(path, render_overlay(graph, rgb=f.rgb), "overlay")
            typer.echo(f"frame {i}: {len(graph.regions)} regions, {len(graph.relations)} relations, "
                       f"{graph.build_ms:.1f} ms -> {path}")
        stem = out / f"{suite}_{index:03d}_r{run}"
        _write(Path(f"{stem}.json"), to_json(graph, indent=1), "JSON")
        _write(Path(f"{stem}.scl"), to_scallop(graph), "Scallop facts")
        typer.echo(_summary(graph))

    app.add_typer(pssg, name="pssg")
