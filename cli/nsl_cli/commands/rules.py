"""`nsl rules`: the offline rule workbench (check, test, eval, stats, prompt, import) and `deploy`.

Rules are drafted offline (an LLM may help), checked, unit-tested on small PSSG fixtures and
evaluated on the simulator's validation suite before anyone deploys them; nothing here needs a
network or runs an LLM but `deploy`, which hot-swaps a checked rule set into the running reasoners.
Exit codes: 0 ok, 1 the rules failed a check or a test (or a reasoner refused them), 2 a usage
error (missing file, bad option, no reasoner answered). See docs/RULES.md.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Annotated

import typer

from ..options import (
    Connect,
    JsonOut,
    Listen,
    Mode,
    Vehicle,
    ZenohConfigFile,
    ZenohOverride,
    check_json_out,
    fail,
    parse_size,
    say,
    write_json,
    zenoh_options,
)

__all__ = ["register"]

RulesOpt = Annotated[Path | None, typer.Option("--rules", help="Rule file (default: the shipped landing.scl)")]
JsonFlag = Annotated[bool, typer.Option("--json", help="Machine-readable output on stdout")]


def _need_file(p: Path, what: str) -> Path:
    if not p.exists():
        raise fail(f"{what} {p} does not exist")
    if not p.is_file():
        raise fail(f"{what} {p} is not a file")
    if not os.access(p, os.R_OK):
        raise fail(f"{what} {p} is not readable")
    return p


def _check_out(p: Path | None) -> None:
    if p is None:
        return
    parent = p.resolve().parent
    if not parent.is_dir():
        raise fail(f"output folder {parent} does not exist (for {p})")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise fail(f"cannot write {p}")


def _shipped_rules_path() -> Path:
    from importlib import resources

    return Path(str(resources.files("nsl_reasoner.rules").joinpath("landing.scl")))


def _print_tests(results, errors, uncovered, rules_name: str) -> None:
    for r in results:
        obs = ", ".join(f"{k} {v:.3f}" for k, v in r.observed.items())
        fired = ", ".join(r.fired) or "no rule"
        if r.passed:
            typer.echo(f"PASS {r.fixture} region {r.region}: {obs}; fired: {fired}")
        else:
            typer.echo(f"FAIL {r.fixture} region {r.region}: {obs}; fired: {fired}")
            for f in r.failures:
                typer.echo(f"     - {f}")
            for p in r.proofs:
                typer.echo(f"       proof {p}")
    for e in errors:
        typer.echo(f"ERROR {e}")
    passed = sum(r.passed for r in results)
    typer.echo(f"{rules_name}: {passed}/{len(results)} cases passed in {len({r.path for r in results})} fixture files"
               + (f", {len(errors)} fixture file(s) could not run" if errors else ""))
    if uncovered:
        typer.echo(f"warning: no passing fixture expects these hazard rules to fire: {', '.join(uncovered)}")


def _indices(text: str | None) -> tuple[int, ...] | None:
    if text is None:
        return None
    try:
        out = tuple(int(v) for v in text.replace(" ", "").split(",") if v)
    except ValueError:
        raise fail(f"--indices must be comma-separated scenario indices, e.g. 0,4,17; got {text!r}") from None
    if not out:
        raise fail("--indices names no scenario")
    return out


_size = parse_size


def _fmt_mod(v) -> str:
    return "-" if v is None else f"{v:.1f} px"


def _print_eval(doc: dict) -> None:
    from nsl_rulebench.stats import compare_table

    per = "simulator ground-truth labels, no segmenter" if doc["perception"] == "gt" else "the shipped INT8 segmenter"
    typer.echo(f"rules eval: suite {doc['suite']}, {doc['scenarios']} scenario(s) x {doc['runs']} run(s), "
               f"{doc['frames']} frames each, mission {doc['mission']}, perception {doc['perception']} ({per})")
    roles = doc["roles"]
    for role in roles:
        typer.echo(f"  {role:<9} {doc[role]['rules_id']}  ({doc[role]['file']})")
    typer.echo("")
    typer.echo(f"  {'':<9}  {'Succ':>6}  {'safe':>5}  {'land':>5}  {'MOD median':>10}  {'MOD p20':>9}  {'safe runs':>9}")
    for role in roles:
        s = doc[role]["summary"]
        typer.echo(f"  {role:<9}  {s['succ']:>6.3f}  {s['safe']:>5}  {s['land']:>5}  {_fmt_mod(s['mod_median_px']):>10}"
                   f"  {_fmt_mod(s['mod_p20_px']):>9}  {s['safe_runs']:>4}/{s['total_runs']:<4}")
    typer.echo("")
    changed = doc["changed"]
    if len(roles) > 1:
        typer.echo(f"changed scenarios: {len(changed)}")
    for c in changed:
        typer.echo(f"  #{c['index']} {c['family']}: {c['verdict']} (scenario safe: baseline {c['baseline_safe']},"
                   f" candidate {c['candidate_safe']})")
        for r in c["runs"]:
            parts = []
            for role in ("baseline", "candidate"):
                o = r[role]
                if not o["land"]:
                    parts.append(f"{role}: no landing")
                else:
                    x, y = o["touchdown_px"]
                    parts.append(f"{role}: {'safe' if o['safe'] else 'UNSAFE'} at ({x:.0f}, {y:.0f}) region"
                                 f" {o['region_id']}, MOD {o['mod_px']}")
            typer.echo(f"     run {r['run']}: " + " | ".join(parts))
    moved = doc.get("moved", [])
    if len(roles) > 1:
        typer.echo(f"same outcome, another touchdown: {len(moved)} run(s)")
    for m in moved:
        b, c = m["baseline"], m["candidate"]
        typer.echo(f"  #{m['index']} {m['family']} run {m['run']}: region {b['region_id']} at"
                   f" ({b['touchdown_px'][0]:.0f}, {b['touchdown_px'][1]:.0f}) -> region {c['region_id']} at"
                   f" ({c['touchdown_px'][0]:.0f}, {c['touchdown_px'][1]:.0f}), {m['moved_px']:.0f} px;"
                   f" MOD {b['mod_px']} -> {c['mod_px']}")
    typer.echo("")
    names = list(dict.fromkeys(n for role in roles for n in doc[role]["rule_names"]))
    st = doc["baseline"]["_stats"]
    typer.echo(f"rule-level table: {st.frames} frames per rule set; a rule fires on a region when a retained hazard"
               f" proof >= {doc['min_weight']:g} names it; mean w = mean proof weight of its firings")
    if len(roles) > 1:
        typer.echo(compare_table(doc["baseline"]["_stats"], doc["candidate"]["_stats"], names))
    else:
        typer.echo(st.table(names))
    for e in doc.get("errors", []):
        typer.echo(f"warning: scenario {e['index']} run {e['run']} left out: {e['error']}")
    nf = ", ".join(f"{role} {len(doc[role]['failures'])}" for role in roles)
    typer.echo(f"\nfailure cases kept: {nf} (in --json; feed it to `nsl rules prompt --failures`)")


def register(app: typer.Typer) -> None:
    rules = typer.Typer(help="Offline rule workbench: check, unit-test, evaluate, draft and import rule sets.",
                        no_args_is_help=True)

    @rules.command("check")
    def check(
        file: Annotated[Path, typer.Argument(help="Rule file (.scl)")],
        strict: Annotated[bool, typer.Option("--strict", help="Treat warnings as errors")] = False,
        as_json: JsonFlag = False,
    ) -> None:
        """Parse, type-check and stratify FILE, then lint it against the PSSG vocabulary (file:line:col messages)."""
        from nsl_reasoner.lint import check_file

        _need_file(file, "rule file")
        report = check_file(file)
        if as_json:
            typer.echo(json.dumps(report.to_json(), indent=1))
        else:
            typer.echo(report.format())
        if not report.ok or (strict and report.warnings):
            raise typer.Exit(1)

    @rules.command("test")
    def test(
        fixtures: Annotated[list[Path] | None, typer.Argument(
            help="Fixture files or folders (default: the shipped tests of landing.scl)")] = None,
        rules_file: RulesOpt = None,
        as_json: JsonFlag = False,
    ) -> None:
        """Run rule unit tests: small PSSG fixtures (YAML/JSON) with expected hazard/safe bounds and the rules that must fire."""
        from nsl_reasoner.fixtures import coverage, discover, run_fixtures, shipped_fixture_dir
        from nsl_reasoner.lint import check_file, hazard_rule_names

        paths = list(fixtures or [shipped_fixture_dir()])
        for p in paths:
            if not p.exists():
                raise fail(f"fixture path {p} does not exist")
        files = discover(paths)
        if not files:
            raise fail(f"no fixture files (*.yaml, *.yml, *.json) in {', '.join(map(str, paths))}")
        rules_path = _need_file(rules_file, "rule file") if rules_file is not None else _shipped_rules_path()
        report = check_file(rules_path)
        if not report.ok:
            typer.echo(report.format(), err=True)
            typer.echo(f"{rules_path}: does not pass `nsl rules check`; not testing it", err=True)
            raise typer.Exit(1)
        results, errors = run_fixtures(files, program=report.program)
        # coverage only means something for the full set of tests of a rule file, not an ad-hoc selection
        _, uncovered = coverage(results, hazard_rule_names(report.program)) if not fixtures else (None, [])
        if as_json:
            typer.echo(json.dumps({"rules": str(rules_path), "passed": sum(r.passed for r in results),
                                   "cases": [r.to_json() for r in results], "errors": errors,
                                   "uncovered_hazard_rules": uncovered}, indent=1))
        else:
            _print_tests(results, errors, uncovered, rules_path.name)
        if errors or not all(r.passed for r in results):
            raise typer.Exit(1)

    @rules.command("eval")
    def eval_(
        candidate: Annotated[Path | None, typer.Option("--candidate", help="Candidate rule file (.scl); without it the baseline is evaluated alone")] = None,
        baseline: Annotated[Path | None, typer.Option("--baseline", help="Baseline rule file (default: the shipped landing.scl)")] = None,
        suite: Annotated[str, typer.Option("--suite", help="Simulator suite: val (rule construction, disjoint from sil)")] = "val",
        scenarios: Annotated[int | None, typer.Option("--scenarios", help="The first N scenarios (default: all of the suite)")] = None,
        indices: Annotated[str | None, typer.Option("--indices", help="Comma-separated scenario indices (overrides --scenarios)")] = None,
        runs: Annotated[int, typer.Option("--runs", help="Runs (noise seeds) per scenario")] = 1,
        perception: Annotated[str, typer.Option("--perception", help="gt: simulator labels (default until a segmenter model ships); model: the INT8 segmenter")] = "gt",
        json_out: Annotated[Path | None, typer.Option("--json", help="Write the report (summary, changed scenarios, rule table, failure cases) here")] = None,
        record: Annotated[Path | None, typer.Option("--record", help="Write every Assessment of both rule sets as JSON lines here (for `rules stats`)")] = None,
        record_graphs: Annotated[bool, typer.Option("--record-graphs", help="Include each frame's PSSG graph in --record (large)")] = False,
        workers: Annotated[int, typer.Option("--workers", help="Processes (one scenario run at a time each)")] = 2,
        frames: Annotated[int, typer.Option("--frames", help="Frames per approach")] = 5,
        size: Annotated[str, typer.Option("--size", help="Rendered frame size HxW in px")] = "480x640",
        mission: Annotated[str, typer.Option("--mission", help="Ranker mission: safe, emergency or rescue")] = "safe",
        model: Annotated[Path | None, typer.Option("--model", help="Segmenter ONNX model for --perception model")] = None,
        min_weight: Annotated[float, typer.Option("--min-weight", help="Proof weight from which a rule counts as fired")] = 0.5,
        no_progress: Annotated[bool, typer.Option("--no-progress", help="No progress bar")] = False,
    ) -> None:
        """Run the baseline and the candidate over validation scenarios: Succ / MOD, changed scenarios, per-rule table."""
        from nsl_reasoner.lint import check_file
        from nsl_rulebench.evaluate import EvalConfig, EvalError, evaluate_rules, public_document

        if candidate is not None:
            _need_file(candidate, "candidate rule file")
        if baseline is not None:
            _need_file(baseline, "baseline rule file")
        _check_out(json_out)
        _check_out(record)
        if not 0.0 <= min_weight <= 1.0:
            raise fail(f"--min-weight must be in [0, 1], got {min_weight}")
        for what, path in (("candidate", candidate), ("baseline", baseline)):
            if path is None:
                continue
            rep = check_file(path)
            if not rep.ok:
                typer.echo(rep.format(), err=True)
                typer.echo(f"{what} {path} does not pass `nsl rules check`; not evaluating it", err=True)
                raise typer.Exit(1)
        n = scenarios
        idx = _indices(indices)
        cfg_scen = idx
        if idx is None and n is not None:
            if n < 1:
                raise fail(f"--scenarios must be >= 1, got {n}")
            cfg_scen = tuple(range(n))
        cfg = EvalConfig(candidate=None if candidate is None else str(candidate), baseline=None if baseline is None else str(baseline), suite=suite,
                         scenarios=cfg_scen, runs=runs, perception=perception, frames=frames, size=_size(size),
                         mission=mission, model_path=None if model is None else str(model), workers=workers,
                         min_weight=min_weight, record=record is not None, record_graphs=record_graphs)
        lines = []
        try:
            doc = evaluate_rules(cfg, progress=not no_progress, record_sink=lines.append if record else None)
        except EvalError as e:
            raise fail(str(e)) from None
        if record is not None:
            record.write_text("".join(line + "\n" for line in lines), encoding="utf-8")
        if json_out is not None:
            json_out.write_text(json.dumps(public_document(doc), indent=1) + "\n", encoding="utf-8")
        _print_eval(doc)
        if record is not None:
            typer.echo(f"recorded {len(lines)} assessments to {record}")
        if json_out is not None:
            typer.echo(f"report written to {json_out}")

    @rules.command("stats")
    def stats(
        recording: Annotated[Path | None, typer.Argument(help="JSON lines of Assessments (rules eval --record) or a ground-station .rrd")] = None,
        min_weight: Annotated[float, typer.Option("--min-weight", help="Proof weight from which a rule counts as fired")] = 0.5,
        live: Annotated[bool, typer.Option("--live", help="Read the running system's assessments over Zenoh instead of a file")] = False,
        vehicle: Vehicle = "uav0",
        duration: Annotated[float, typer.Option("--duration", help="--live: seconds to listen")] = 30.0,
        frames: Annotated[int | None, typer.Option("--frames", help="--live: stop after this many assessments")] = None,
        record: Annotated[Path | None, typer.Option("--record", help="--live: also write the assessments as JSON lines here")] = None,
        mode: Mode = "peer",
        connect: Connect = None,
        listen: Listen = None,
        zenoh_config: ZenohConfigFile = None,
        cfg: ZenohOverride = None,
        as_json: JsonFlag = False,
    ) -> None:
        """Per-rule trigger statistics (triggers, frames, mean proof weight) of a recorded run or a live session."""
        from nsl_rulebench.record import RecordError, read_jsonl
        from nsl_rulebench.stats import RrdError, RuleStats, stats_from_rrd

        if not 0.0 <= min_weight <= 1.0:
            raise fail(f"--min-weight must be in [0, 1], got {min_weight}")
        groups: dict[str, RuleStats] = {}
        source = ""
        if live:
            if recording is not None:
                raise fail("give a RECORDING or --live, not both")
            if duration <= 0:
                raise fail(f"--duration must be > 0, got {duration}")
            _check_out(record)
            from nsl_rulebench.live import collect_live
            from nsl_rulebench.record import AssessmentRecorder

            zopts = zenoh_options(mode, connect, listen, zenoh_config, cfg)
            rec = AssessmentRecorder(record) if record is not None else None
            typer.echo(f"listening for nsl/{vehicle}/reasoner/assessment for {duration:g} s"
                       + (f" or {frames} assessments" if frames else ""), err=True)
            try:
                res = collect_live(zopts, vehicle, duration_s=duration, max_frames=frames, min_weight=min_weight,
                                   on_assessment=rec.write if rec else None)
            except (ConnectionError, ValueError) as e:
                raise fail(str(e)) from None
            finally:
                if rec is not None:
                    rec.close()
            if res.errors:
                typer.echo(f"warning: {res.errors} message(s) skipped; last: {res.last_error}", err=True)
            if res.received == 0:
                raise fail(f"no assessment arrived on nsl/{vehicle}/reasoner/assessment in {duration:g} s"
                           " (is the reasoner running, and are --connect / --listen right?)")
            groups[f"live {vehicle}"] = res.stats
            source = f"live Zenoh session: {res.received} assessments of vehicle {vehicle}"
        elif recording is None:
            raise fail("give a RECORDING (.jsonl or .rrd) or --live")
        elif recording.suffix == ".rrd":
            _need_file(recording, "recording")
            try:
                st, info = stats_from_rrd(recording, min_weight=min_weight)
            except RrdError as e:
                raise fail(str(e)) from None
            groups[f"ground station ({', '.join(info['vehicles']) or 'no vehicle'})"] = st
            source = (f"Rerun recording: the proofs behind {info['proposal_frames']} proposals (the chosen region, or the"
                      " best-scored rejected candidates); record JSON lines for every region")
        else:
            _need_file(recording, "recording")
            try:
                for a, ctx in read_jsonl(recording):
                    key = ctx.get("role") or a.rules or "(unnamed rules)"
                    if "role" in ctx and a.rules:
                        key = f"{ctx['role']} {a.rules}"
                    groups.setdefault(key, RuleStats(min_weight=min_weight)).add(a)
            except RecordError as e:
                raise fail(str(e)) from None
            source = "JSON lines of Assessments: every region's retained hazard proofs"
        if not groups or all(g.frames == 0 for g in groups.values()):
            raise fail(f"{recording} holds no assessment proofs")
        if as_json:
            typer.echo(json.dumps({"recording": str(recording) if recording else "live", "source": source,
                                   "groups": {k: g.to_json() for k, g in groups.items()}}, indent=1))
            return
        typer.echo(f"{recording or 'live'}: {source}")
        for key, g in groups.items():
            typer.echo("")
            typer.echo(g.table(title=key))

    @rules.command("prompt")
    def prompt(
        failures: Annotated[Path, typer.Option("--failures", help="Report of `nsl rules eval --json` (its failure cases)")],
        out: Annotated[Path, typer.Option("--out", help="Write the prompt (Markdown) here")],
        feedback: Annotated[str | None, typer.Option("--feedback", help="The expert's feedback, in plain words")] = None,
        feedback_file: Annotated[Path | None, typer.Option("--feedback-file", help="Read the feedback from this file")] = None,
        role: Annotated[str | None, typer.Option("--role", help="Whose failures: candidate or baseline (default: candidate when the report has one)")] = None,
        rules_file: Annotated[Path | None, typer.Option("--rules", help="The rule library to show (default: the file the report's rule set came from)")] = None,
        max_cases: Annotated[int, typer.Option("--max-cases", help="Failure cases in the prompt (unsafe landings first)")] = 8,
    ) -> None:
        """Write the drafting prompt for an LLM: PSSG schema, current rules, failure cases with facts and proofs, feedback."""
        from nsl_engine.errors import ReasonerError
        from nsl_reasoner.bridge import load_rules, rules_identity
        from nsl_rulebench.prompt import PromptError, build_prompt, choose_role

        _need_file(failures, "report")
        _check_out(out)
        if feedback is not None and feedback_file is not None:
            raise fail("give --feedback or --feedback-file, not both")
        if max_cases < 0:
            raise fail(f"--max-cases must be >= 0, got {max_cases}")
        text_fb = feedback or ""
        if feedback_file is not None:
            _need_file(feedback_file, "feedback file")
            text_fb = feedback_file.read_text(encoding="utf-8")
        try:
            report = json.loads(failures.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise fail(f"{failures} is not JSON: {e}") from None
        if not isinstance(report, dict):
            raise fail(f"{failures} is not a `nsl rules eval --json` report")
        try:
            who = choose_role(report, role)
        except PromptError as e:
            raise fail(f"{failures}: {e}") from None
        expected_id = report[who].get("rules_id", "")
        if rules_file is not None:
            _need_file(rules_file, "rule file")
            rules_text = rules_file.read_text(encoding="utf-8")
            ident = rules_identity(rules_file.name, rules_text)
        else:
            src = report[who].get("file", "")
            path = None if src.startswith("landing.scl (shipped)") else Path(src)
            if path is not None and not path.is_file():
                raise fail(f"the report's {who} rule file {path} is gone; pass it with --rules")
            try:
                rules_text, ident = load_rules(path)
            except ReasonerError as e:
                raise fail(str(e)) from None
        if expected_id and ident.split("@")[-1] != expected_id.split("@")[-1]:
            typer.echo(f"warning: the rule file ({ident}) is not the one the report was made with ({expected_id})",
                       err=True)
        try:
            md = build_prompt(report, rules_text, ident, feedback=text_fb, role=who, max_cases=max_cases)
        except PromptError as e:
            raise fail(f"{failures}: {e}") from None
        out.write_text(md, encoding="utf-8")
        n = min(max_cases, len(report[who].get("failures") or []))
        typer.echo(f"wrote {out}: {len(md.splitlines())} lines, {n} failure case(s) of the {who} rule set {ident}"
                   f"{', with feedback' if text_fb.strip() else ', no feedback'}")

    @rules.command("import")
    def import_(
        draft: Annotated[Path, typer.Argument(help="The LLM's answer (.scl, or Markdown with one fenced code block)")],
        out: Annotated[Path | None, typer.Option("--out", help="Candidate file (default: services/reasoner/rules/candidates/<draft name>.scl)")] = None,
        fixtures: Annotated[list[Path] | None, typer.Option("--fixtures", help="Rule tests to run (default: the shipped ones; repeatable)")] = None,
        strict: Annotated[bool, typer.Option("--strict", help="Refuse warnings too")] = False,
        force: Annotated[bool, typer.Option("--force", help="Overwrite an existing candidate file")] = False,
    ) -> None:
        """Check an LLM's draft (strip fences, `rules check`, `rules test`) and only then write it as a candidate."""
        from nsl_rulebench.importer import import_draft

        _need_file(draft, "draft")
        for f in fixtures or []:
            if not f.exists():
                raise fail(f"fixture path {f} does not exist")
        if out is None:
            out = Path("services/reasoner/rules/candidates") / (draft.stem.removesuffix(".scl") + ".scl")
        try:
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise fail(f"cannot create the folder {out.parent}: {e.strerror or e}") from None
        _check_out(out)
        if out.exists() and not force:
            raise fail(f"{out} exists; pass --force to overwrite it or choose another --out")
        try:
            text = draft.read_text(encoding="utf-8")
        except UnicodeDecodeError as e:
            raise fail(f"{draft} is not UTF-8 text: {e}") from None
        res = import_draft(text, str(draft), fixtures=list(fixtures) if fixtures else None, strict=strict)
        for m in res.messages:
            typer.echo(m, err=not res.ok)
        if not res.ok:
            raise typer.Exit(1)
        out.write_text(res.code, encoding="utf-8")
        typer.echo(f"imported {draft} ({res.found}) -> {out}: check clean"
                   f"{f' ({len(res.check.warnings)} warnings)' if res.check and res.check.warnings else ''},"
                   f" rule tests {res.passed}/{res.cases} passed")
        typer.echo(f"next: nsl rules eval --candidate {out} --suite val --json report.json")

    @rules.command("deploy")
    def deploy(
        file: Annotated[Path, typer.Argument(help="Rule file (.scl) to run on the vehicle's reasoners")],
        vehicle: Vehicle = "uav0",
        timeout: Annotated[float, typer.Option("--timeout", help="Seconds to wait for the reasoners' answers")] = 10.0,
        mode: Mode = "peer",
        connect: Connect = None,
        listen: Listen = None,
        zenoh_config: ZenohConfigFile = None,
        cfg: ZenohOverride = None,
        json_out: JsonOut = None,
    ) -> None:
        """Hot-swap FILE into the running reasoners of --vehicle: each takes it only if it compiles, passes lint and the
        shipped fixtures, else refuses with the reason and keeps its rules. Exit 1 when any refused, 2 when none answered."""
        from nsl_reasoner.hotswap import RulesRefused, vet_isolated
        from nsl_rulebench.deploy import send_rules
        from nsl_schemas import Keys

        _need_file(file, "rule file")
        check_json_out(json_out)
        out = say(json_out)
        if timeout <= 0:
            raise fail(f"--timeout must be > 0, got {timeout}")
        try:
            key = Keys(vehicle).rules
        except ValueError as e:
            raise fail(str(e)) from None
        try:
            text = file.read_text(encoding="utf-8")
        except UnicodeDecodeError as e:
            raise fail(f"{file} is not UTF-8 text: {e}") from None
        doc: dict = {"file": str(file), "key": key, "checked": False, "replies": [], "errors": []}
        try:
            vetted = vet_isolated(file.name, text)  # what the reasoner will run, with its limits
        except RulesRefused as e:
            doc.update(refused={"kind": e.kind, "reason": str(e)}, identity=e.identity)
            out(f"not sent: {file.name} would be refused ({e.kind}): {e}")
            write_json(doc, json_out)
            raise typer.Exit(1) from None
        doc.update(checked=True, identity=vetted.identity, warnings=list(vetted.warnings), fixture_cases=vetted.cases)
        out(f"{vetted.identity}: compiles, lint clean ({len(vetted.warnings)} warning(s)),"
            f" {vetted.cases}/{vetted.cases} fixture cases pass; sending to {key}")
        zopts = zenoh_options(mode, connect, listen, zenoh_config, cfg)
        try:
            res = send_rules(zopts, vehicle, file.name, text, timeout_s=timeout)
        except ConnectionError as e:
            raise fail(str(e)) from None
        doc["replies"] = [{"vehicle": r.vehicle, "accepted": r.accepted, "rules": r.rules, "offered": r.offered,
                           "kind": r.kind, "reason": r.reason} for r in res.replies]
        doc["errors"] = res.errors
        for r in res.replies:
            if r.accepted:
                out(f"  reasoner of {r.vehicle}: took {r.rules} ({r.reason})")
            else:
                out(f"  reasoner of {r.vehicle}: REFUSED ({r.kind}): {r.reason}; still running {r.rules}")
        for e in res.errors:
            out(f"  {e}")
        write_json(doc, json_out)
        if not res.replies:
            raise fail(f"no reasoner answered on {key} within {timeout:g} s (is the reasoner running, and are"
                       " --connect / --zenoh-config right?)")
        if not res.accepted:
            raise typer.Exit(1)

    app.add_typer(rules, name="rules")
