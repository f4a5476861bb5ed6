"""Why (not) here: the ranker's account of one region of the latest frame (docs/DESIGN.md#ranking).

`why(ranker, region_id)` answers with the region's verdict (chosen, passed, or the test it failed),
its hazard and safe proofs and what became of each hazard proof (kept against the region, or
discharged: a proximity proof by the measured distance from the touchdown point to the neighbour
it names, a room-to-land proof by the disk test), the gate over the window and the mission's score
terms. `why_not` adds why it was not chosen over the chosen region: the failed test and the proof
behind it, or the score terms it loses on, or the switch margin that kept the previous choice.
Both return a `WhyAnswer` whose `lines` say it in words.
"""

from __future__ import annotations

from nsl_schemas.messages import ProofCheck, RegionVerdict, WhyAnswer
from nsl_schemas.taxonomy import CLASS_NAMES

from .config import FEATURES
from .explain import format_proof
from .hazard import localise, proof_neighbour
from .ranker import Ranker, RegionEvaluation

__all__ = ["why", "why_not"]


def _cls(cls: int) -> str:
    return CLASS_NAMES[cls] if 0 <= cls < len(CLASS_NAMES) else f"class {cls}"


def _hazard_checks(ranker: Ranker, ev: RegionEvaluation, v: RegionVerdict) -> list[ProofCheck]:
    cfg, m = ranker.config.hazard, ranker.mission_config
    graph = ranker.last_assessment.graph
    classes = {r.id: r.cls for r in graph.regions}
    if cfg.scope != "localised":
        return [ProofCheck(text=format_proof(p), prob=p.prob, rules=list(p.rules), status="kept",
                           how="hazard.scope: region: every hazard proof counts against the whole region")
                for p in v.hazard_proofs]
    loc = localise(v, cfg.proximity_rules, cfg.proximity_relations, cfg.geometric_rules)
    discharged = {id(p) for p in loc.discharged}
    moving = {s.region_id for s in loc.sources if s.moving}
    out = []
    for p in v.hazard_proofs:
        check = ProofCheck(text=format_proof(p), prob=p.prob, rules=list(p.rules), status="kept",
                           how="the region's own hazard: the gate counts it")
        if id(p) in discharged:
            check.status = "discharged"
            y = None if cfg.proximity_rules.isdisjoint(p.rules) else proof_neighbour(p, v.id, cfg.proximity_relations)
            if y is None:  # a room-to-land proof (small, irregular)
                if ev.max_clearance_m is None:
                    check.how = "answered by the touchdown-disk test, which did not run: the region failed the gate"
                else:
                    check.how = (f"answered by the touchdown-disk test: largest clear disk {ev.max_clearance_m:.1f} m, "
                                 f"need {m.min_clearance_m:.1f} m")
                check.required_m = m.min_clearance_m
            else:
                check.neighbour = y
                need = m.min_clearance_m + (cfg.moving_margin_m if y in moving else 0.0)
                check.required_m = need
                name = f"{_cls(classes[y])} {y}" if y in classes else f"region {y}"
                d = ranker.distance_m(ev.touchdown_px, y) if ev.touchdown_px is not None else None
                if d is None:
                    why = ev.failures[0].text if ev.failures else "no touchdown point in this region"
                    check.how = f"checked at pixel level against {name}; not measured here ({why})"
                else:
                    check.clearance_m = d
                    margin = " incl. the moving margin" if y in moving else ""
                    check.how = (f"checked at pixel level: the touchdown point is {d:.1f} m from {name} "
                                 f"(need {need:.1f} m{margin})")
        out.append(check)
    return out


def _answer(ranker: Ranker, region_id: int, question: str) -> tuple[WhyAnswer, RegionEvaluation | None]:
    ev_all = ranker.last
    mission = ranker.mission
    base = WhyAnswer(question=question, region_id=region_id, found=False, mission=mission.mode,  # type: ignore[arg-type]
                     mission_seq=mission.seq)
    if ev_all is None or ranker.last_assessment is None:
        base.lines = ["no frame ranked yet"]
        return base, None
    base.frame_id, base.stamp_ns = ev_all.frame_id, ranker.last_assessment.stamp_ns
    base.chosen_id = ev_all.chosen
    ev = ev_all.regions.get(region_id)
    if ev is None:
        ids = sorted(ev_all.regions)
        base.lines = [f"region {region_id} is not in frame {ev_all.frame_id} ({len(ids)} regions"
                      + (f": {ids[0]}..{ids[-1]})" if ids else ")")]
        return base, None
    a = base
    a.found, a.cls = True, _cls(ev.cls)
    a.verdict = "chosen" if ev_all.chosen == region_id else ("passed" if ev.passed else ev.failures[0].kind)
    g = ev.gate
    a.frames_window, a.frames_present, a.gate_passed = g.frames_window, g.frames_present, g.passed
    a.failures = [f.text for f in ev.failures]
    a.clearance_m, a.max_clearance_m, a.score = ev.clearance_m, ev.max_clearance_m, ev.score
    weights = ranker.mission_config.normalised_weights()
    if ev.features:
        a.features = {k: float(ev.features[k]) for k in FEATURES}
        a.terms = {k: float(weights[k] * ev.features[k]) for k in FEATURES}
    v = next((x for x in ranker.last_assessment.verdicts if x.id == region_id), None)
    obs = ranker.window.frames[-1].get(region_id) if ranker.window.frames else None
    if obs is not None:
        a.own_hazard = obs.hazard
    if v is not None:
        a.hazard, a.safe, a.landable = v.hazard, v.safe, v.landable
        a.hazard_proofs = _hazard_checks(ranker, ev, v)
        a.safe_proofs = [ProofCheck(text=format_proof(p), prob=p.prob, rules=list(p.rules), status="safe")
                         for p in v.safe_proofs]
    m = ranker.mission_config
    lines = [f"region {region_id} ({a.cls}) in frame {ev_all.frame_id}, mission {m.name} (seq {mission.seq}): "
             + {"chosen": "CHOSEN", "passed": "passed, not chosen"}.get(a.verdict, f"rejected ({a.verdict})")]
    if v is None:
        lines.append("  the reasoner gave no verdict for it")
    else:
        own = f", own (after discharging) {a.own_hazard:.2f}" if a.own_hazard is not None and a.own_hazard != v.hazard else ""
        lines.append(f"  reasoner: P(hazard) {v.hazard:.2f}{own}, P(safe) {v.safe:.2f}, P(landable) {v.landable:.2f}")
    own = "own " if any(c.status == "discharged" for c in a.hazard_proofs) else ""
    lines.append(f"  gate over the window: seen in {g.frames_present} of {g.frames_window} frames, max {own}P(hazard) "
                 f"{g.max_hazard:.2f} (threshold {m.hazard_threshold:.2f}), mean P(safe) {g.mean_safe:.2f}"
                 + (" (P(landable) * (1 - own hazard))" if own else "") + ": " + ("passed" if g.passed else "failed"))
    lines += [f"  failed: {t}" for t in a.failures]
    for c in a.hazard_proofs:
        lines.append(f"  hazard proof [{c.status}] {c.text}")
        lines.append(f"      {c.how}")
    if a.safe_proofs:
        lines.append("  the reasoner's safe proofs (its P(safe) still counts the hazards discharged above):")
        lines += [f"    {c.text}" for c in a.safe_proofs[:3]]
    if ev.clearance_m is not None:
        lines.append(f"  clearance {ev.clearance_m:.1f} m at the touchdown point (need {m.min_clearance_m:.1f} m; "
                     f"largest in the region {ev.max_clearance_m:.1f} m)")
    if a.terms:
        parts = " + ".join(f"{weights[k]:.2f}*{k} {a.features[k]:.2f}" for k in FEATURES if weights[k] > 0)
        lines.append(f"  score {ev.score:.2f} = {parts}")
    a.lines = lines
    return a, ev


def why(ranker: Ranker, region_id: int) -> WhyAnswer:
    """Everything the ranker decided about `region_id` in the latest frame, with its reasons."""
    return _answer(ranker, region_id, "why")[0]


def why_not(ranker: Ranker, region_id: int) -> WhyAnswer:
    """`why`, and why `region_id` was not chosen over the chosen region (the first lines say it)."""
    a, ev = _answer(ranker, region_id, "why_not")
    if ev is None:
        return a
    last = ranker.last
    chosen = last.regions.get(last.chosen) if last.chosen is not None else None
    out: list[str] = []
    if chosen is not None and chosen.region_id == region_id:
        out.append(f"why not region {region_id}? it is the chosen region")
    elif not ev.passed:
        f = ev.failures[0]
        against = f" over region {chosen.region_id} ({_cls(chosen.cls)})" if chosen is not None else ""
        out.append(f"why not region {region_id}{against}? it is not a candidate: {f.text}")
        kept = [c for c in a.hazard_proofs if c.status == "kept"]
        if f.kind == "hazardous" and kept:
            out.append(f"  the proof that keeps it hazardous: {kept[0].text}")
        elif f.kind == "hazardous" and any(c.status == "discharged" for c in a.hazard_proofs):
            out.append("  its proximity proofs were discharged; it was hazardous in an earlier window frame")
    elif chosen is None and last.held_unseen is not None:
        out.append(f"why not region {region_id}? the proposal steers to the touchdown point held on the ground "
                   f"out of view (region {last.held_unseen[0]} when it last stood)")
    elif chosen is None:
        out.append(f"why not region {region_id}? nothing was chosen")
    else:
        weights = ranker.mission_config.normalised_weights()
        if ev.score > chosen.score and chosen.held:
            out.append(f"why not region {region_id} over region {chosen.region_id}? it scores higher ({ev.score:.2f} vs "
                       f"{chosen.score:.2f}), but the committed touchdown point is held while it passes and holds "
                       f"the disk (proposal.hold_site)")
        elif ev.score > chosen.score:
            out.append(f"why not region {region_id} over region {chosen.region_id}? it scores higher ({ev.score:.2f} vs "
                       f"{chosen.score:.2f}), but the previous choice is kept within switch_margin "
                       f"{ranker.config.proposal.switch_margin:.2f}")
        else:
            # Each term's weighted difference; the largest losses first (3 decimals: near-ties are common).
            diffs = sorted((weights[k] * (ev.features[k] - chosen.features[k]), k) for k in FEATURES if weights[k] > 0)
            loses = [f"{k} {ev.features[k]:.2f} vs {chosen.features[k]:.2f} ({d:+.3f})" for d, k in diffs if d < 0]
            gains = [f"{k} ({d:+.3f})" for d, k in reversed(diffs) if d > 0]
            out.append(f"why not region {region_id} over region {chosen.region_id} ({_cls(chosen.cls)})? score "
                       f"{ev.score:.3f} vs {chosen.score:.3f}; it loses on " + ("; ".join(loses) if loses else "no term")
                       + (f"; gains on {', '.join(gains)}" if gains else ""))
    a.lines = out + a.lines
    return a
