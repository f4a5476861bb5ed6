"""`nsl rules eval`: a candidate rule set against the baseline on the simulator's validation scenarios.

    doc = evaluate_rules(EvalConfig(candidate="cand.scl", scenarios=(0, 1, 2), runs=1, perception="gt"))
    doc["baseline"]["summary"]["succ"], doc["candidate"]["summary"]["succ"], doc["changed"]

The runs are the evaluator's (`nsl_eval.sil.run_rule_sets`): per (scenario, run) the approach is
rendered, segmented (perception "model": the shipped INT8 segmenter; "gt": the simulator's labels)
and turned into PSSG graphs once, then each rule set runs through the in-process pipeline on the
*same* graphs, so every difference in the outcome comes from the rules; the final frame's touchdown
pixel is scored with `nsl_eval.metrics` (docs/DESIGN.md#evaluation: Safe, Land, Succ, MOD). Inside
the evaluator's workers `_Inspect` adds what the workbench needs: rule statistics
(`stats.RuleStats`) over every frame of every run and, for each run a rule set failed, a *failure
case*: the touchdown pixel and what the ground truth has within the 2.0 m clearance disk there, the
proposal's reasons, the proofs and the PSSG facts of the regions involved, as the bridge feeds them
to the rules. That is what `nsl rules prompt --failures` puts in front of the drafting LLM.

Results are sorted, so the document (but its "meta" block) does not depend on the number of workers.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from .stats import RuleStats

__all__ = ["EvalConfig", "EvalError", "evaluate_rules", "ROLES", "CLEARANCE_M"]

ROLES = ("baseline", "candidate")
CLEARANCE_M = 2.0  # the ground-truth safe zone's disk radius (docs/DESIGN.md#safe-zone)
MOVED_PX = 1.0  # touchdown points closer than this are the same decision (rounding of the reported px)


class EvalError(ValueError):
    """A configuration `rules eval` cannot run (bad rule file, suite, counts)."""


@dataclass(frozen=True)
class EvalConfig:
    """What to compare. baseline None = the shipped landing.scl; candidate None = evaluate the baseline
    alone (a failure report of the current rules). scenarios None = the whole suite."""

    candidate: str | None = None
    baseline: str | None = None
    suite: str = "val"
    scenarios: tuple[int, ...] | None = None
    runs: int = 1
    perception: str = "gt"
    frames: int = 5
    size: tuple[int, int] = (480, 640)
    mission: str = "safe"
    model_path: str | None = None
    workers: int = 2
    min_weight: float = 0.5
    record: bool = False  # keep every Assessment as a JSON-lines record (no graphs unless record_graphs)
    record_graphs: bool = False
    max_failures: int = 50  # failure cases kept per rule set (the first by scenario)


# ----------------------------------------------------------------------------------- one run


@dataclass
class _RoleResult:
    """What the worker keeps of one rule set's run (`_Inspect`), sent back to the driver."""

    proposal: dict
    stats: RuleStats
    failure: dict | None = None
    records: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class _Inspect:
    """Runs inside the evaluator's workers (`nsl_eval.sil.run_rule_sets`): statistics, the proposal,
    the failure case and the JSON-lines records of one rule set's run."""

    cfg: EvalConfig

    def __call__(self, run: Any) -> _RoleResult:
        cfg = self.cfg
        stats = RuleStats(min_weight=cfg.min_weight)
        records: list[str] = []
        for k, fr in enumerate(run.frames):
            stats.add(fr.assessment)
            if cfg.record:
                import json

                from .record import assessment_to_dict

                ctx = {"suite": cfg.suite, "scenario": run.index, "run": run.run, "frame": k, "role": run.name}
                records.append(json.dumps(assessment_to_dict(fr.assessment, ctx, with_graph=cfg.record_graphs)))
        out = run.frames[-1]
        prop = out.proposal
        touch = run.outcome.touchdown_px
        proposal = {"status": prop.status, "region_id": prop.region_id,
                    "touchdown_px": None if touch is None else [round(v, 1) for v in touch],
                    "score": round(float(prop.score), 4), "reasons": list(prop.reasons[:3])}
        failure = None
        if not run.outcome.safe:
            failure = _failure_case(cfg, run.scenario, run.labels[-1], out, run.reasoner, run.outcome)
        return _RoleResult(proposal, stats, failure, records)


# ----------------------------------------------------------------------------------- failure cases


def _ground_truth_at(sc: Any, labels: Any, touch: tuple[float, float] | None) -> dict:
    """What the simulator says about the touchdown point: class there, hazards inside the 2.0 m disk,
    the nearest hazard pixel and the steepest slope in the disk (docs/DESIGN.md#safe-zone)."""
    import numpy as np
    from nsl_schemas.taxonomy import CLASS_NAMES, HAZARD, LANDABLE

    if touch is None:
        zone = np.asarray(sc.safe_mask, dtype=bool)
        return {"safe_zone_px": int(zone.sum()),
                "note": "the rules found no safe site" + (", but the ground truth has a safe zone of"
                                                          f" {int(zone.sum())} px" if zone.any() else
                                                          " and the ground truth has none either")}
    f = sc.frames[-1]
    h, w = labels.shape
    col = min(max(int(math.floor(touch[0] + 0.5)), 0), w - 1)
    row = min(max(int(math.floor(touch[1] + 0.5)), 0), h - 1)
    gsd = np.asarray(f.gsd, dtype=np.float64)
    g = float(gsd[row, col]) if gsd.ndim == 2 else float(gsd)
    r_px = CLEARANCE_M / g
    yy, xx = np.mgrid[0:h, 0:w]
    d2 = (xx - col) ** 2 + (yy - row) ** 2
    disk = d2 <= r_px * r_px
    inside = {}
    for c in sorted(HAZARD):
        n = int(np.count_nonzero(disk & (labels == c)))
        if n:
            inside[CLASS_NAMES[c]] = n
    hz = np.isin(labels, sorted(HAZARD))
    nearest = None
    if hz.any():
        nearest = {"class": CLASS_NAMES[int(labels[np.unravel_index(np.argmin(np.where(hz, d2, np.inf)), d2.shape)])],
                   "distance_m": round(float(math.sqrt(float(np.min(d2[hz])))) * g, 2)}
    # Terrain slope where the camera sees ground: pixels whose 3x3 neighbourhood is all landable
    # (object rims and roofs excluded, as the simulator's own slope test excludes objects). An
    # approximation of the simulator's world-map test, for the expert to read, not a metric.
    slope = None
    height = getattr(f, "height", None)
    if height is not None and np.asarray(height).shape == labels.shape:
        import cv2

        # smoothed over ~0.2 m as the simulator's slope test is, so a curb counts but pixel noise does not
        hm = cv2.GaussianBlur(np.asarray(height, dtype=np.float32), (0, 0), max(0.7, 0.2 / g)).astype(np.float64)
        ground = np.isin(labels, sorted(LANDABLE))
        core = ground.copy()
        core[1:, :] &= ground[:-1, :]
        core[:-1, :] &= ground[1:, :]
        core[:, 1:] &= ground[:, :-1]
        core[:, :-1] &= ground[:, 1:]
        gy, gx = np.gradient(hm)
        pix = gsd if gsd.ndim == 2 else np.full(labels.shape, g)
        s = np.degrees(np.arctan(np.hypot(gx, gy) / pix))
        sel = disk & core
        if sel.any():
            slope = round(float(s[sel].max()), 1)
    zone = np.asarray(sc.safe_mask, dtype=bool)
    nearest_safe = None
    if zone.any():
        nearest_safe = round(float(math.sqrt(float(np.min(d2[zone])))) * g, 2)
    return {"class_at_touchdown": CLASS_NAMES[int(labels[row, col])], "gsd_m": round(g, 4),
            "disk_radius_px": round(r_px, 1), "hazard_px_in_disk": inside, "nearest_hazard": nearest,
            "max_ground_slope_deg_in_disk": slope, "in_safe_zone": bool(zone[row, col]),
            "nearest_safe_zone_m": nearest_safe}


def _render_proof(kind: str, rid: int, p: Any) -> str:
    rules = " <- ".join(p.rules) or "(unnamed)"
    facts = ", ".join(f"{'not ' if f.negated else ''}{f.pred}({', '.join(map(str, f.args))}) "
                      f"{(1.0 - f.p) if f.negated else f.p:.2f}" for f in p.facts) or "(certain facts only)"
    return f"{kind}({rid}) {p.prob:.3f} because {rules}: {facts}"


def _region_facts(reasoner: Any, graph: Any, rids: list[int], min_p: float = 0.05) -> list[str]:
    """The input facts the bridge feeds the rules about `rids`, as Scallop text, grouped for reading.

    Per region of interest: its certain, class and attribute facts; then its relation facts with
    p >= `min_p`, strongest first, each followed (the first time) by the class facts (p >= `min_p`)
    of the region it relates to.
    """
    from nsl_schemas.taxonomy import CLASS_ID

    facts = reasoner.facts(graph)
    unary: dict[int, list[Any]] = {}
    pairs: dict[int, list[Any]] = {}
    for f in facts:
        v = f.values
        if not v or not isinstance(v[0], int):
            continue
        if len(v) == 1 or f.relation in ("area_m2", "landable_pct"):
            unary.setdefault(v[0], []).append(f)
        elif len(v) == 2 and (f.prob is None or f.prob >= min_p):
            pairs.setdefault(v[0], []).append(f)

    def line(f: Any) -> str:
        args = ", ".join(str(x) for x in f.values)
        return f"{f.relation}({args})" if f.prob is None else f"{f.prob:.3f}::{f.relation}({args})"

    lines: list[str] = []
    shown: set[int] = set(rids)
    for rid in rids:
        lines.append(f"// region {rid}")
        lines += [line(f) for f in unary.get(rid, [])]
        for f in sorted(pairs.get(rid, []), key=lambda f: -(f.prob if f.prob is not None else 1.0)):
            lines.append(line(f))
            other = f.values[1]
            if other not in shown:
                shown.add(other)
                lines += ["    " + line(g) for g in unary.get(other, [])
                          if g.relation in CLASS_ID and (g.prob is None or g.prob >= min_p)]
    return lines


def _failure_case(cfg: EvalConfig, sc: Any, labels: Any, out: Any, reasoner: Any, outcome: Any) -> dict:
    prop = out.proposal
    a = out.assessment
    graph = out.graph
    verdicts = {v.id: v for v in a.verdicts}
    touch = outcome.touchdown_px
    case: dict[str, Any] = {
        "suite": cfg.suite, "scenario": outcome.scenario, "run": outcome.run, "family": outcome.family,
        "frame": len(sc.frames) - 1, "land": outcome.land, "safe": outcome.safe,
        "touchdown_px": None if touch is None else [round(touch[0], 1), round(touch[1], 1)],
        "status": prop.status, "region_id": prop.region_id, "reasons": list(prop.reasons),
        "ground_truth": _ground_truth_at(sc, labels, touch),
    }
    if prop.status == "ok" and prop.region_id is not None:
        focus = [prop.region_id]
        case["kind"] = "unsafe_landing"
    else:
        # the best-scored landable candidates: why was none of them good enough?
        ranked = sorted(prop.candidates, key=lambda c: -c.score)
        focus = [c.region_id for c in ranked if c.region_id in verdicts and verdicts[c.region_id].landable >= 0.5][:3]
        if not focus:  # no candidate at all: the landable regions with the highest P(safe)
            focus = [v.id for v in sorted(a.verdicts, key=lambda v: -v.safe)[:3] if v.landable > 0.5]
        case["kind"] = "no_landing"
    regions = {r.id: r for r in graph.regions}
    from nsl_schemas.taxonomy import CLASS_NAMES

    case["regions"] = []
    for rid in focus:
        v = verdicts.get(rid)
        r = regions.get(rid)
        if v is None or r is None:
            continue
        case["regions"].append({
            "id": rid, "class": CLASS_NAMES[r.cls], "area_m2": round(r.area_m2, 1),
            "hazard": round(v.hazard, 4), "safe": round(v.safe, 4), "landable": round(v.landable, 4),
            "hazard_proofs": [_render_proof("hazard", rid, p) for p in v.hazard_proofs],
            "safe_proofs": [_render_proof("safe", rid, p) for p in v.safe_proofs],
        })
    case["facts"] = _region_facts(reasoner, graph, focus)
    return case


# ----------------------------------------------------------------------------------- driver


def _validate(cfg: EvalConfig) -> tuple[int, ...]:
    from nsl_engine.errors import ReasonerError
    from nsl_eval.sil import SilError, model_identity, scenario_indices
    from nsl_reasoner.bridge import Reasoner

    if cfg.perception not in ("gt", "model"):
        raise EvalError(f"--perception must be gt or model, got {cfg.perception!r}")
    if cfg.runs < 1:
        raise EvalError(f"--runs must be >= 1, got {cfg.runs}")
    if cfg.frames < 1:
        raise EvalError(f"--frames must be >= 1, got {cfg.frames}")
    if cfg.workers < 1:
        raise EvalError(f"--workers must be >= 1, got {cfg.workers}")
    for role in _roles(cfg):
        path = cfg.baseline if role == "baseline" else cfg.candidate
        try:
            Reasoner(path)
        except ReasonerError as e:
            raise EvalError(f"{role} {path or 'landing.scl'}: {e}") from None
    try:
        sil = _sil_config(cfg)
        sil.validate()
    except SilError as e:
        raise EvalError(str(e)) from None
    if cfg.perception == "model":
        try:
            model_identity(sil)
        except Exception as e:  # the segmenter's own error names the path
            raise EvalError(f"--perception model needs a segmenter model: {e}; use --perception gt") from None
    try:
        return scenario_indices(cfg.suite, None, cfg.scenarios)
    except SilError as e:
        raise EvalError(str(e)) from None


def _sil_config(cfg: EvalConfig) -> Any:
    """The evaluator's configuration for these runs (`nsl_eval.sil.SilConfig`)."""
    from nsl_eval.sil import SilConfig

    return SilConfig(suite=cfg.suite, methods=("neurosymland",), runs=cfg.runs, perception=cfg.perception,
                     frames=cfg.frames, size=tuple(cfg.size), mission=cfg.mission, model_path=cfg.model_path,
                     workers=cfg.workers)


def evaluate_rules(cfg: EvalConfig, *, progress: bool | Callable[[int, int], None] = False,
                   record_sink: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run both rule sets and return the report document (see `nsl rules eval --json`).

    progress: True for a tqdm bar on stderr, or a callback(done, total). record_sink: receives each
    JSON line of the recording (needs `cfg.record`), in (scenario, run, role, frame) order.
    """
    from nsl_eval.metrics import majority, summarize
    from nsl_reasoner.bridge import load_rules
    from nsl_reasoner.lint import check_source, hazard_rule_names

    indices = _validate(cfg)
    tasks = [(i, r) for i in indices for r in range(cfg.runs)]
    bar = None
    if progress is True:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), unit="run", desc=f"rules eval {cfg.suite} ({cfg.perception})", dynamic_ncols=True)
    t0 = time.time()
    from nsl_eval.sil import run_rule_sets

    roles = _roles(cfg)
    rules = [(role, cfg.baseline if role == "baseline" else cfg.candidate) for role in roles]
    results = []
    for res in run_rule_sets(_sil_config(cfg), rules, tasks, inspect=_Inspect(cfg)):
        results.append(res)
        if bar is not None and res.error is not None:
            bar.set_postfix_str(f"#{res.index} r{res.run} ERROR", refresh=False)
            bar.update(1)
        elif bar is not None:
            safe = " ".join(f"{role[:4]} {int(o.safe)}" for role, o in res.outcomes.items())
            bar.set_postfix_str(f"#{res.index} r{res.run} safe: {safe}", refresh=False)
            bar.update(1)
        elif callable(progress):
            progress(len(results), len(tasks))
    if bar is not None:
        bar.close()
    wall = time.time() - t0
    results.sort(key=lambda r: (r.index, r.run))
    errors = [{"index": r.index, "run": r.run, "error": r.error} for r in results if r.error is not None]
    results = [r for r in results if r.error is None]
    if not results:
        raise EvalError("every run failed: " + "; ".join(f"#{e['index']} r{e['run']}: {e['error']}" for e in errors[:3]))
    if record_sink is not None:
        for r in results:
            for role in roles:
                for line in r.details[role].records:
                    record_sink(line)

    done = sorted({r.index for r in results})
    doc: dict[str, Any] = {"suite": cfg.suite, "scenarios": len(done), "scenario_indices": done,
                           "runs": cfg.runs, "perception": cfg.perception, "frames": cfg.frames,
                           "size": list(cfg.size), "mission": cfg.mission, "min_weight": cfg.min_weight}
    from nsl_eval.sil import model_identity

    doc["model"] = model_identity(_sil_config(cfg))  # {"perception": "gt"} or the ONNX file and its SHA-256
    doc["roles"] = list(roles)
    for role in roles:
        path = cfg.baseline if role == "baseline" else cfg.candidate
        text, ident = load_rules(path)
        report = check_source(text, ident)
        names = hazard_rule_names(report.program) if report.program is not None else []
        stats = RuleStats(min_weight=cfg.min_weight)
        for r in results:
            stats.merge(r.details[role].stats)
        summary = summarize([r.outcomes[role] for r in results])[role]
        failures = [r.details[role].failure for r in results if r.details[role].failure is not None][:cfg.max_failures]
        doc[role] = {"file": str(path) if path else "landing.scl (shipped)", "rules_id": ident,
                     "summary": summary, "rule_names": names, "rule_stats": stats.to_json(names),
                     "failures": failures}
        doc[role]["_stats"] = stats  # removed before JSON; the CLI prints the table from it
    changed = []
    by_index: dict[int, list[Any]] = {}
    for r in results:
        by_index.setdefault(r.index, []).append(r)
    for i, runs in by_index.items():
        if len(roles) < 2:
            break
        diff = [r for r in runs if (r.outcomes["baseline"].land, r.outcomes["baseline"].safe)
                != (r.outcomes["candidate"].land, r.outcomes["candidate"].safe)]
        if not diff:
            continue
        bs = majority([r.outcomes["baseline"].safe for r in runs])
        cs = majority([r.outcomes["candidate"].safe for r in runs])
        verdict = "improved" if cs and not bs else "regressed" if bs and not cs else "changed"
        changed.append({"index": i, "family": runs[0].family, "baseline_safe": bs, "candidate_safe": cs,
                        "verdict": verdict,
                        "runs": [{"run": r.run, **{role: {**_outcome_json(r.outcomes[role]), **r.details[role].proposal}
                                                   for role in ROLES}} for r in diff]})
    doc["changed"] = changed
    # Same (land, safe) outcome but another decision: the candidate lands on another region or
    # elsewhere on the same one (more than MOVED_PX away). Decision flips the summary cannot show.
    moved = []
    for r in results:
        if len(roles) < 2:
            break
        b, c = r.details["baseline"].proposal, r.details["candidate"].proposal
        ob, oc = r.outcomes["baseline"], r.outcomes["candidate"]
        if (ob.land, ob.safe) != (oc.land, oc.safe) or b["touchdown_px"] is None or c["touchdown_px"] is None:
            continue
        dist = ((b["touchdown_px"][0] - c["touchdown_px"][0]) ** 2 + (b["touchdown_px"][1] - c["touchdown_px"][1]) ** 2) ** 0.5
        if b["region_id"] != c["region_id"] or dist > MOVED_PX:
            moved.append({"index": r.index, "run": r.run, "family": r.family, "moved_px": round(dist, 1),
                          **{role: {**_outcome_json(r.outcomes[role]), **r.details[role].proposal} for role in ROLES}})
    doc["moved"] = moved
    doc["errors"] = errors  # runs left out of every number above
    doc["meta"] = {"wall_s": round(wall, 1), "workers": min(cfg.workers, len(tasks)),
                   "cpus": len(os.sched_getaffinity(0))}
    return doc


def _roles(cfg: EvalConfig) -> tuple[str, ...]:
    return ROLES if cfg.candidate is not None else ("baseline",)


def _outcome_json(o: Any) -> dict:
    return {"land": o.land, "safe": o.safe, "mod_px": None if o.mod_px is None else round(o.mod_px, 2)}


def public_document(doc: dict[str, Any]) -> dict[str, Any]:
    """The report without in-memory helpers (what `--json` writes)."""
    out = dict(doc)
    for role in ROLES:
        if role in out:
            out[role] = {k: v for k, v in out[role].items() if not k.startswith("_")}
    return out


def deterministic_part(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in public_document(doc).items() if k != "meta"}


__all__ += ["public_document", "deterministic_part"]
