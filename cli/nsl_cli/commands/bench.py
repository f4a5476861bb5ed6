"""`nsl bench run`: stage-wise latency, throughput and memory (docs/DESIGN.md#evaluation)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from ..options import JsonOut, fail, say, write_json

__all__ = ["register"]


def register(app: typer.Typer) -> None:
    group = typer.Typer(help="Benchmarks: per-stage latency, throughput, memory, and the per-area benches.",
                        no_args_is_help=True)
    app.add_typer(group, name="bench")

    @group.command("run")
    def bench(
        frames: Annotated[int, typer.Option("--frames", help="Measured frames (after the warm-up)")] = 40,
        warmup: Annotated[int, typer.Option("--warmup", help="Frames run first and not measured")] = 5,
        threads: Annotated[int, typer.Option("--threads", help="Segmenter ONNX Runtime threads")] = 1,
        regions: Annotated[str, typer.Option("--regions", help="Region counts for the PSSG / reasoning sweep; '' skips it")] = "10,30,100,300,1000",
        zenoh: Annotated[bool, typer.Option("--zenoh/--no-zenoh", help="Also measure the Zenoh stage processes")] = True,
        areas: Annotated[str, typer.Option("--areas", help="Also run per-area benches, comma-separated (segmenter, pssg, reasoner, ranker, sim, relief, scale, fleet, ...: a name it does not know lists the known ones)")] = "",
        area_args: Annotated[list[str] | None, typer.Option("--area-args", help="AREA=ARGS: arguments for that area's bench, e.g. 'segmenter=--threads 1 2' (repeatable)")] = None,
        model: Annotated[Path | None, typer.Option("--model", help="Segmenter ONNX model (default: the shipped INT8 one)")] = None,
        json_out: JsonOut = None,
        md_out: Annotated[Path | None, typer.Option("--md", help="Write the Markdown tables here")] = None,
        png_out: Annotated[Path | None, typer.Option("--png", help="Write the latency / region-count figure here")] = None,
    ) -> None:
        """In-process and Zenoh pipeline: per-stage median / p95 / share, end-to-end latency and FPS, peak RSS,
        and PSSG + reasoning time against the number of regions."""
        if frames < 1 or warmup < 0 or threads < 1:
            raise fail("--frames and --threads must be >= 1 and --warmup >= 0")
        try:
            counts = tuple(int(x) for x in regions.split(",") if x.strip())
        except ValueError:
            raise fail(f"--regions must be comma-separated integers, got {regions!r}") from None
        if any(c < 1 for c in counts):
            raise fail("--regions counts must be >= 1")
        if model is not None and not model.is_file():
            raise fail(f"segmenter model {model} does not exist")
        for p in (json_out, md_out, png_out):
            if p is not None and str(p) != "-" and not (p.resolve().parent.is_dir() and os.access(p.resolve().parent, os.W_OK)):
                raise fail(f"cannot write {p}: its folder does not exist or is not writable")
        from nsl_eval import bench as b

        area_list = tuple(x.strip() for x in areas.split(",") if x.strip())
        unknown = [x for x in area_list if x not in b.AREAS]
        if unknown:
            raise fail(f"unknown --areas {unknown[0]!r}; known: {', '.join(b.AREAS)}")
        import shlex

        per_area: dict[str, tuple[str, ...]] = {}
        for item in area_args or []:
            name, sep, text = item.partition("=")
            if not sep or name.strip() not in area_list:
                raise fail(f"--area-args must be AREA=ARGS for an area named in --areas, got {item!r}")
            if not b.area_takes_argv(name.strip()):
                raise fail(f"--area-args: the {name.strip()} bench takes no arguments")
            try:
                per_area[name.strip()] = tuple(shlex.split(text))
            except ValueError as exc:
                raise fail(f"--area-args {item!r}: {exc}") from None

        doc = b.run(frames, warmup, threads, counts, zenoh, str(model) if model else None,
                    log=lambda m: typer.echo(m, err=True), areas=area_list, area_args=per_area)
        md = b.table(doc)
        say(json_out)(md)
        write_json(doc, json_out)
        if md_out:
            md_out.write_text(md)
        if png_out:
            b.figure(doc, png_out)
