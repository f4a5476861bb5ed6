"""`nsl eval`: the SIL evaluation (docs/DESIGN.md#evaluation), the perturbation sweep, failure blame, reports."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated

import typer

from ..options import JsonOut, fail, parse_scenarios, parse_size, say, write_json

__all__ = ["register"]

Methods = Annotated[str, typer.Option("--methods", help="Comma-separated: neurosymland, detfol, safe-mask, flow")]
Scenario = Annotated[str, typer.Option("--scenario", help="SUITE[:SEL]: e.g. sil (all 72: 9 families x 8), sil:0-17 (the "
                                                            "first 18; families cycle with the index), val:3,5,10-12")]
Runs = Annotated[int, typer.Option("--runs", help="Runs (noise seeds) per scenario")]
Perception = Annotated[str, typer.Option("--perception", help="model: the INT8 segmenter; gt: ground-truth labels")]
Perturb = Annotated[str, typer.Option("--perturb", help="none, noise, blur, lowlight or haze (applied to the rendered RGB)")]
Strength = Annotated[float, typer.Option("--strength", help="Perturbation strength (1.0 = the sweep's level)")]
Seed = Annotated[int, typer.Option("--seed", help="Seed of the perturbations")]
MissionOpt = Annotated[str, typer.Option("--mission", help="Ranker mission for the pipeline methods")]
Model = Annotated[Path | None, typer.Option("--model", help="Segmenter ONNX model (default: the shipped INT8 one)")]
Missions = Annotated[Path | None, typer.Option(
    "--missions", help="Ranker YAML merged over the shipped missions.yaml, for the pipeline methods")]
PssgSet = Annotated[list[str] | None, typer.Option(
    "--pssg", help="PSSG setting NAME=VALUE for the pipeline methods (repeatable), e.g. tile_area_m2=150")]
Workers = Annotated[int, typer.Option("--workers", help="Processes, one scenario run at a time each")]
MdOut = Annotated[Path | None, typer.Option("--md", help="Write the Markdown tables here")]
PngOut = Annotated[Path | None, typer.Option("--png", help="Write the figure here")]
NoProgress = Annotated[bool, typer.Option("--no-progress", help="No progress bar")]
Size = Annotated[str, typer.Option("--size", help="Rendered frame size HxW in px")]
NoRelief = Annotated[bool, typer.Option("--no-relief", help="With --perception gt: withhold the simulator's relief cue "
                                                          "(slopes, steps), class map only")]
Cache = Annotated[Path | None, typer.Option("--cache", help="Keep rendered scenarios in this folder (keyed by the simulator's source hash) and reuse them")]


_size = parse_size


def _check_out(*paths: Path | None) -> None:
    for p in paths:
        if p is None or str(p) == "-":
            continue
        parent = p.resolve().parent
        if not parent.is_dir():
            raise fail(f"output folder {parent} does not exist (for {p})")
        if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
            raise fail(f"cannot write {p}")


def _pssg_settings(items: list[str] | None) -> tuple[tuple[str, object], ...]:
    """`NAME=VALUE` strings -> (name, value) with VALUE typed like the PssgConfig field's default."""
    import dataclasses

    from nsl_pssg import PssgConfig

    defaults = {f.name: getattr(PssgConfig(), f.name) for f in dataclasses.fields(PssgConfig)}
    out = []
    for item in items or []:
        name, sep, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if not sep or not name:
            raise fail(f"--pssg must be NAME=VALUE, got {item!r}")
        if name not in defaults:
            raise fail(f"--pssg {name}: unknown PSSG setting; known: {', '.join(sorted(defaults))}")
        default = defaults[name]
        try:
            if isinstance(default, bool):
                if text.lower() not in ("true", "false"):
                    raise ValueError("expected true or false")
                value: object = text.lower() == "true"
            elif isinstance(default, int):
                value = int(text)
            elif isinstance(default, float):
                value = float(text)
            elif isinstance(default, str):
                value = text
            else:
                raise fail(f"--pssg {name}: a {type(default).__name__} setting cannot be set from the command line")
        except ValueError as exc:
            raise fail(f"--pssg {name}={text}: expected a {type(default).__name__} ({exc})") from None
        out.append((name, value))
    return tuple(out)


def _config(scenario: str, methods: str, runs: int, perception: str,
            perturb: str, strength: float, seed: int, mission: str, model: Path | None, workers: int,
            size: str = "480x640", cache: Path | None = None, missions: Path | None = None,
            pssg: list[str] | None = None, relief: bool = True):
    from nsl_eval.sil import SilConfig, SilError, scenario_indices

    if model is not None and not model.is_file():
        raise fail(f"segmenter model {model} does not exist")
    if missions is not None and not missions.is_file():
        raise fail(f"--missions {missions} does not exist")
    pssg_settings = _pssg_settings(pssg)
    sel = parse_scenarios(scenario)
    try:
        chosen = scenario_indices(sel.suite, None, sel.indices)
        cfg = SilConfig(suite=sel.suite, methods=tuple(m.strip() for m in methods.split(",") if m.strip()),
                        scenarios=chosen, runs=runs, perception=perception, perturb=perturb, strength=strength,
                        seed=seed, mission=mission, model_path=str(model) if model else None, workers=workers,
                        size=_size(size), cache_dir=str(cache) if cache else None,
                        missions_path=str(missions) if missions else None, pssg=pssg_settings, relief=relief)
        cfg.validate()
    except SilError as exc:
        raise fail(str(exc)) from None
    return cfg


def _write_outputs(doc: dict, json_out: Path | None, md_out: Path | None, png_out: Path | None,
                   cache_dir: str | None = None) -> None:
    from nsl_eval import report

    md = report.markdown_report(doc)
    say(json_out)(md)
    if json_out:
        write_json(doc, json_out)
        if str(json_out) != "-":
            typer.echo(f"wrote {json_out}", err=True)
    if md_out:
        md_out.write_text(md)
        typer.echo(f"wrote {md_out}", err=True)
    if png_out:
        report.figure(doc, png_out, cache_dir=cache_dir)
        typer.echo(f"wrote {png_out}", err=True)


def register(app: typer.Typer) -> None:
    group = typer.Typer(help="Evaluation: the SIL table, perturbation sweep, failure blame.", no_args_is_help=True)
    app.add_typer(group, name="eval")

    @group.command("sil")
    def sil(scenario: Scenario = "sil", methods: Methods = "neurosymland,detfol,safe-mask,flow", runs: Runs = 5, perception: Perception = "model", perturb: Perturb = "none",
            strength: Strength = 1.0, seed: Seed = 0, mission: MissionOpt = "safe", model: Model = None,
            workers: Workers = 2, size: Size = "480x640", cache: Cache = None, missions: Missions = None,
            pssg: PssgSet = None, json_out: JsonOut = None, md_out: MdOut = None,
            png_out: PngOut = None, no_progress: NoProgress = False, no_relief: NoRelief = False) -> None:
        """Every method on every scenario x run of a suite: Safe / Land, Succ, MOD median and P20 (px)."""
        _check_out(json_out, md_out, png_out)
        cfg = _config(scenario, methods, runs, perception, perturb, strength, seed, mission, model, workers,
                      size, cache, missions, pssg, relief=not no_relief)
        from nsl_eval.sil import evaluate

        doc = evaluate(cfg, progress=not no_progress)
        _write_outputs(doc, json_out, md_out, png_out, cfg.cache_dir)

    @group.command("sweep")
    def sweep(perturbs: Annotated[str, typer.Option("--perturbs", help="Comma-separated perturbations; none is added first")] = "noise,blur,lowlight,haze",
              scenario: Scenario = "sil", methods: Methods = "neurosymland,detfol,safe-mask,flow", runs: Runs = 5, perception: Perception = "model", strength: Strength = 1.0,
              seed: Seed = 0, mission: MissionOpt = "safe", model: Model = None, workers: Workers = 2,
              size: Size = "480x640", cache: Cache = None, missions: Missions = None, pssg: PssgSet = None,
              clean: Annotated[Path | None, typer.Option("--clean", help="Reuse this result JSON as the unperturbed column")] = None,
              json_out: JsonOut = None, md_out: MdOut = None, png_out: PngOut = None, no_progress: NoProgress = False) -> None:
        """Succ per method without and under each perturbation of the rendered RGB."""
        _check_out(json_out, md_out, png_out)
        from nsl_eval import report
        from nsl_eval.perturb import PERTURBATIONS
        from nsl_eval.sil import SilConfig, evaluate

        kinds = [k.strip() for k in perturbs.split(",") if k.strip() and k.strip() != "none"]
        bad = [k for k in kinds if k not in PERTURBATIONS]
        if bad:
            raise fail(f"unknown perturbation {bad[0]!r}; known: {', '.join(PERTURBATIONS[1:])}")
        base = _config(scenario, methods, runs, perception, "none", strength, seed, mission, model, workers,
                       size, cache, missions, pssg)
        docs: dict[str, dict] = {}
        if clean is not None:
            try:
                d = json.loads(clean.read_text())
            except (OSError, ValueError) as exc:
                raise fail(f"cannot read --clean {clean}: {exc}") from None
            same = (d.get("perturb") == "none" and d.get("scenario_indices") == list(base.scenarios)
                    and d.get("runs") == runs and d.get("perception") == perception
                    and d.get("size") == list(base.size) and d.get("seed") == seed
                    and list(d.get("methods", {})) == list(base.methods)
                    and d.get("missions_file") == base.missions_path and d.get("pssg_settings", {}) == dict(base.pssg))
            if not same:
                raise fail(f"--clean {clean} is not an unperturbed run of the same scenarios, runs, perception, size, "
                           "seed, methods, --missions and --pssg")
            docs["none"] = d
        else:
            docs["none"] = evaluate(base, progress=not no_progress)
        for k in kinds:
            cfg = SilConfig(**{**base.__dict__, "perturb": k})
            docs[k] = evaluate(cfg, progress=not no_progress)
        table = report.sweep_table(docs)
        say(json_out)(table)
        if json_out:
            out = {"perturbations": list(docs), "strength": strength,
                   "succ": {k: {m: s["succ"] for m, s in d["methods"].items()} for k, d in docs.items()},
                   "documents": docs}
            write_json(out, json_out)
        if md_out:
            md_out.write_text(table + "\n")
        if png_out:
            report.sweep_figure(docs, png_out)

    @group.command("blame")
    def blame(model_json: Annotated[Path, typer.Argument(help="Result JSON with --perception model")],
              gt_json: Annotated[Path, typer.Argument(help="Result JSON of the same scenarios with --perception gt")],
              method: Annotated[str, typer.Option("--method", help="Method whose failures to attribute")] = "neurosymland",
              md_out: MdOut = None) -> None:
        """Which failing scenarios are perception errors (safe on ground truth) and which are reasoning errors."""
        from nsl_eval import report

        docs = []
        for p in (model_json, gt_json):
            try:
                docs.append(json.loads(p.read_text()))
            except (OSError, ValueError) as exc:
                raise fail(f"cannot read {p}: {exc}") from None
        if method not in docs[0].get("methods", {}):
            raise fail(f"{model_json} has no method {method!r}")
        rows = report.blame(docs[0], docs[1], method)
        table = report.blame_table(rows, docs[0]["runs"])
        typer.echo(table)
        if md_out:
            _check_out(md_out)
            md_out.write_text(table + "\n")

    @group.command("report")
    def report_cmd(result: Annotated[Path, typer.Argument(help="Result JSON of `nsl eval sil`")],
                   md_out: MdOut = None, png_out: PngOut = None, cache: Cache = None) -> None:
        """Tables and figure again from a saved result."""
        _check_out(md_out, png_out)
        try:
            doc = json.loads(result.read_text())
        except (OSError, ValueError) as exc:
            raise fail(f"cannot read {result}: {exc}") from None
        _write_outputs(doc, None, md_out, png_out, str(cache) if cache else None)
