"""`nsl rules prompt`: the drafting prompt an expert pastes into an LLM of their choice (offline here).

    text = build_prompt(report, rules_text, rules_id, feedback="...", role="baseline")

Sections: the task, the rule language as this engine implements it, the PSSG schema (every input
predicate with its fact format and meaning, from `vocabulary.INPUTS`), the current rule library,
its rule-level statistics on the validation run, the failure cases of that run (what the ground
truth says at the touchdown point, the ranker's reasons, the proofs and the PSSG facts of the
regions involved), the expert's feedback, and precise output instructions that `nsl rules import`
then enforces. Pure: strings in, a Markdown string out.
"""

from __future__ import annotations

from nsl_reasoner.lint import OUTPUT_RELATIONS
from nsl_reasoner.vocabulary import INPUTS, class_groups
from nsl_schemas.taxonomy import CLASS_NAMES

__all__ = ["build_prompt", "PromptError", "choose_role"]


class PromptError(ValueError):
    """A report that is not a `nsl rules eval --json` document, or lacks the role asked for."""


LANGUAGE = """\
The rules are written in the Scallop language (scallop-lang.org), the subset this engine runs:

- `type name(a: i32, b: i32)` declares a relation and its column types. Every PSSG predicate the
  rules read must be declared (the current library declares all of them: keep those lines).
- `rel name(5)` is a fact; `rel 0.9::name(5)` a probabilistic fact. Use facts for every numeric
  threshold: `rel min_area_m2(13)` and join it in the rule (`min_area_m2(m), a < m`), never `a < 13`.
- `rel head(x) = body` is a rule; the body joins atoms with `,` or `and`, alternatives with `or`,
  negation with `not atom` (stratified: a relation may not depend on its own negation), comparisons
  `< <= > >= == !=` and arithmetic `+ - * /` on bound variables. Variables in the head and in a
  negated atom must be bound by a positive atom of the body. `_` is a wildcard.
- Aggregates: `n := count(y: near_to(x, y), person(y))`, also `sum`, `min`, `max`, and
  `exists(y: ...)` / `not exists(y: ...)`; the variables outside the binding list are the group-by.
- `@name("r_hazard_x")` before a rule names it when several rules share one head relation; a rule is
  otherwise named after its head relation. Proofs list these names.
- `query rel_name` marks an output. `//` starts a comment.
- Probabilities: every input fact carries one; the engine runs `topkproofs` (k = 3): a derived
  tuple's probability is the exact probability of its 3 most probable proofs, a conjunction
  multiplies, `not` takes the complement. The class facts of one region are mutually exclusive.
- Not available: foreign functions (`$...`), `forall`, strings built at run time, new input predicates.
"""


def choose_role(report: dict, role: str | None) -> str:
    roles = [r for r in ("candidate", "baseline") if isinstance(report.get(r), dict)]
    if not roles:
        raise PromptError("not a `nsl rules eval --json` report: it has neither `baseline` nor `candidate`")
    if role is None:
        return roles[0]
    if role not in roles:
        raise PromptError(f"the report has no `{role}` rule set (it has {', '.join(roles)})")
    return role


def _schema() -> str:
    g = class_groups()
    lines = ["### Classes (one unary predicate per class, fact `p::<class>(r)`: the region's class posterior)", ""]
    lines.append(f"- landable surfaces: {', '.join(g['landable'])}")
    lines.append(f"- hazards (must be 2.0 m from a touchdown point): {', '.join(g['hazard'])}")
    lines.append(f"- dynamic (can move): {', '.join(g['dynamic'])}")
    lines.append(f"- other: {', '.join(g['other'])}")
    lines.append(f"- all {len(CLASS_NAMES)}: {', '.join(CLASS_NAMES)}")
    for kind, title in (("attribute", "Attributes (fact `p::<attribute>(r)`, a probability per region)"),
                        ("relation", "Relations (fact `p::<relation>(a, b)` between regions a and b)"),
                        ("certain", "Certain facts (probability 1, one per region)")):
        lines += ["", f"### {title}", "", "| predicate | meaning |", "|---|---|"]
        for p in INPUTS.values():
            if p.kind == kind:
                lines.append(f"| `{p.form}` | {p.meaning} |")
    lines += ["", "Region ids are integers (tracking ids, stable across the frames of an approach). A relation"
              " fact that is absent has probability 0. The bridge feeds only the predicates the rules use."]
    return "\n".join(lines)


def _stats_table(doc: dict) -> str:
    rs = doc.get("rule_stats") or {}
    rules = rs.get("rules") or {}
    if not rules:
        return "(no rule statistics in the report)"
    lines = [f"{rs.get('frames', 0)} frames; a rule fires on a region when one of its 3 retained hazard proofs"
             f" names it with probability >= {rs.get('min_weight', 0.5)}.", "",
             "| rule | triggers (region-frames) | frames | mean proof weight |", "|---|---|---|---|"]
    for name, s in rules.items():
        mw = "-" if s.get("mean_weight") is None else f"{s['mean_weight']:.3f}"
        lines.append(f"| `{name}` | {s.get('triggers', 0)} | {s.get('frames', 0)} | {mw} |")
    return "\n".join(lines)


def _gt_text(gt: dict) -> str:
    if "class_at_touchdown" not in gt:
        return gt.get("note", "")
    parts = [f"the touchdown pixel is on {gt['class_at_touchdown']}"]
    inside = gt.get("hazard_px_in_disk") or {}
    if inside:
        parts.append("the 2.0 m disk around it contains " + ", ".join(f"{c} ({n} px)" for c, n in inside.items()))
    else:
        parts.append("the 2.0 m disk around it shows no hazard class")
    nh = gt.get("nearest_hazard")
    if nh:
        parts.append(f"nearest hazard pixel: {nh['class']} at {nh['distance_m']} m")
    sl = gt.get("max_ground_slope_deg_in_disk")
    if sl is not None:
        parts.append(f"steepest ground slope in the disk about {sl} degrees (limit 10)")
    ns = gt.get("nearest_safe_zone_m")
    if ns is not None:
        parts.append(f"the nearest ground-truth safe pixel is {ns} m away")
    return "; ".join(parts)


def _case(n: int, c: dict, max_facts: int) -> str:
    what = ("landed OUTSIDE the safe zone" if c.get("land") else "did NOT land (no safe site)")
    where = ""
    if c.get("touchdown_px"):
        x, y = c["touchdown_px"]
        where = f" at pixel ({x:.0f}, {y:.0f}) on region {c.get('region_id')}"
    lines = [f"### Case {n}: scenario {c.get('suite', 'val')}#{c['scenario']} run {c['run']} ({c['family']})", "",
             f"- outcome: the system {what}{where}, final frame {c.get('frame')}",
             f"- ground truth: {_gt_text(c.get('ground_truth') or {})}"]
    reasons = c.get("reasons") or []
    if reasons:
        lines.append("- ranker's reasons:")
        lines += [f"  - {r}" for r in reasons[:6]]
    for r in c.get("regions") or []:
        lines.append(f"- region {r['id']} ({r['class']}, {r['area_m2']} m2): P(hazard) {r['hazard']:.3f},"
                     f" P(safe) {r['safe']:.3f}, P(landable) {r['landable']:.3f}")
        for p in r.get("hazard_proofs") or []:
            lines.append(f"  - {p}")
        for p in (r.get("safe_proofs") or [])[:1]:
            lines.append(f"  - {p}")
    facts = c.get("facts") or []
    if facts:
        shown = facts[:max_facts]
        lines += ["", "PSSG facts of these regions and their neighbours (as the rules receive them):", "", "```"]
        lines += shown
        if len(facts) > len(shown):
            lines.append(f"// ... {len(facts) - len(shown)} more facts")
        lines.append("```")
    return "\n".join(lines)


def build_prompt(report: dict, rules_text: str, rules_id: str, *, feedback: str = "", role: str | None = None,
                 max_cases: int = 8, max_facts: int = 60) -> str:
    """The prompt as Markdown. `report`: a `nsl rules eval --json` document; `rules_text`: the rule
    file the failures come from (the report's `role`); `feedback`: the expert's words."""
    role = choose_role(report, role)
    doc = report[role]
    summary = doc.get("summary") or {}
    failures = list(doc.get("failures") or [])
    failures.sort(key=lambda c: (not c.get("land"), c.get("scenario", 0), c.get("run", 0)))  # unsafe landings first
    shown = failures[:max_cases]
    out = ["# Refine the NeuroSymLand landing rules", "",
           "You are helping a drone-safety expert refine the rule set that decides where a drone may land.",
           "A segmentation network and a scene-graph builder turn each camera frame into a probabilistic scene",
           "graph (PSSG): regions with class posteriors, attributes and pairwise relations, all probabilistic",
           "facts. The rules below derive, per region, `hazard(r)` and `safe(r)`; a ranker then picks a region",
           "that is safe over several frames and a touchdown point in it with 2.0 m of clearance. A touchdown",
           "is correct when its 2.0 m disk holds no hazard class and no slope above 10 degrees.",
           "Your draft will be checked, unit-tested and evaluated offline on simulated scenarios by the",
           "expert before anyone deploys it. No LLM runs on the drone.", "",
           "## The rule language", "", LANGUAGE, "## PSSG schema: the facts the rules receive", "", _schema(), "",
           f"## The current rule library (`{rules_id}`)", "", "```scallop", rules_text.rstrip(), "```", "",
           "## How it did on the validation run", "",
           f"Suite `{report.get('suite')}`, {report.get('scenarios')} scenarios x {report.get('runs')} run(s),"
           f" perception `{report.get('perception')}`"
           + (" (ground-truth labels: every failure below is the rules' or the ranker's, not the network's)"
              if report.get("perception") == "gt" else " (the INT8 segmenter)")
           + f". Succ {summary.get('succ')} ({summary.get('safe')} of {summary.get('scenarios')} scenarios safe,"
             f" {summary.get('land')} landed), MOD median {summary.get('mod_median_px')} px.", "",
           _stats_table(doc), "",
           f"## Failure cases ({len(shown)} of {len(failures)})", ""]
    if shown:
        out += [_case(i + 1, c, max_facts) + "\n" for i, c in enumerate(shown)]
    else:
        out.append("(none on this run)\n")
    out += ["## The expert's feedback", "", feedback.strip() or "(none given: address the failure cases above)", "",
            "## What to answer", "",
            "Reply with ONE complete, corrected rule file and nothing else: a single fenced code block",
            "(```scallop ... ```), no text before or after it. Requirements, all checked automatically:", "",
            "1. Start from the current library and change as little as needed; mark each change with a comment",
            "   `// changed: <why>` on the line above it.",
            "2. Read only the PSSG predicates listed above, with exactly those arities; keep every `type` line.",
            f"3. Keep the relations {', '.join(f'`{r}(r)`' for r in OUTPUT_RELATIONS)} (one integer region id),"
            " and keep `safe(x)` of the form `candidate(x), landable(x), not hazard(x)`.",
            "4. Give every hazard condition a name `r_hazard_<what>`: either a rule of `hazard` preceded by"
            " `@name(\"r_hazard_<what>\")`, or a relation `r_hazard_<what>(x)` used by a `hazard` rule (follow the"
            " library's style); proofs are audited by these names.",
            "5. Write numeric thresholds as named facts (`rel max_slope_pct(17)`) joined in the rule body, never"
            " as literals in a comparison.",
            "6. No rule may be unable to fire: do not read a relation that nothing produces.",
            "7. Keep every existing named hazard rule unless the feedback asks to remove it: the unit tests",
            "   expect each one to fire on its own small scene.", ""]
    return "\n".join(out)
