"""The shipped landing rule set and the PSSG bridge: vocabulary, named hazards, proofs, DetFOL."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from nsl_engine import ReasonerError, compile_program, run
from nsl_reasoner.bridge import BridgeConfig, Reasoner, assess, graph_facts, load_rules
from nsl_reasoner.synthetic import synthetic_graph
from nsl_schemas import decode, encode
from nsl_schemas.messages import Assessment, Intrinsics, PssgGraph, Region, Relation
from nsl_schemas.taxonomy import CLASS_ID, CLASS_NAMES, NUM_CLASSES
from nsl_schemas.vocab import ATTRIBUTES, RELATIONS

RULES_FILE = Path(__file__).resolve().parents[2] / "services" / "reasoner" / "rules" / "landing.scl"
HAZARD_RULES = ["r_hazard_near_person", "r_hazard_near_obstacle", "r_hazard_near_wall", "r_hazard_near_vehicle",
                "r_hazard_near_water", "r_hazard_cont_veg", "r_hazard_unstable", "r_hazard_rough", "r_hazard_slope",
                "r_hazard_moving", "r_hazard_small", "r_hazard_irregular"]
GOOD = {"is_large_area": 0.95, "is_regular_shape": 0.95, "is_flat_surface": 0.97, "is_stable_surface": 0.97,
        "is_moving": 0.01, "is_smooth_surface": 0.95, "is_accessible": 0.95}


def _posterior(name: str, p: float = 0.96) -> list[float]:
    post = [(1.0 - p) / (NUM_CLASSES - 1)] * NUM_CLASSES
    post[CLASS_ID[name]] = p
    return post


def _region(rid: int, name: str, area: float = 60.0, **attrs) -> Region:
    a = dict(GOOD)
    a.update(attrs)
    return Region(id=rid, cls=CLASS_ID[name], posterior=_posterior(name), area_m2=area, centroid_px=(10.0 * rid, 10.0),
                  bbox_px=(0, 0, 10, 10), attributes=a)


def _graph(regions: list[Region], relations: list[Relation]) -> PssgGraph:
    return PssgGraph(frame_id=7, stamp_ns=123, regions=regions, relations=relations,
                     region_map=np.zeros((4, 4), np.uint16),
                     intrinsics=Intrinsics(fx=100.0, fy=100.0, cx=2.0, cy=2.0, width=4, height=4), gsd_m=0.1)


def _scene() -> PssgGraph:
    # 1: grass next to a person (2); 3: clean grass far from everything; 4: a car
    return _graph(
        [_region(1, "grass"), _region(2, "person", area=0.5), _region(3, "grass"), _region(4, "car", area=8.0)],
        [Relation(name="near_to", a=1, b=2, p=0.91), Relation(name="near_to", a=2, b=1, p=0.91),
         Relation(name="adjacent_to", a=1, b=2, p=0.8), Relation(name="far_from", a=3, b=1, p=0.9)],
    )


# ------------------------------------------------------------------ the rule file


def test_rule_file_declares_the_pssg_vocabulary_exactly():
    text = RULES_FILE.read_text()
    declared = dict(re.findall(r"(\w+)\(([^()]*)\)", " ".join(ln for ln in text.splitlines() if ln.startswith("type"))))
    for name in CLASS_NAMES:
        assert declared.get(name) == "r: i32", name
    for name in ATTRIBUTES:
        assert declared.get(name) == "r: i32", name
    for name in RELATIONS:
        assert declared.get(name) == "a: i32, b: i32", name
    prog = compile_program(text)
    for name in ["hazard", "safe", "landable"]:
        assert name in prog.relations
    # hazard is the union of the named hazard rules
    hazard_rules = {prog.rule_names[r.rule_id] for r in prog.rules if r.head == "hazard"}
    assert hazard_rules == set(HAZARD_RULES)


def test_thresholds_are_named_facts_in_the_rule_file():
    prog = compile_program(RULES_FILE.read_text())
    facts = {f.rel: f.values for f in prog.facts}
    assert facts["detfol_threshold_pct"] == (50,)
    assert facts["min_area_m2"] == (13,)
    assert facts["min_candidate_pct"] == (5,)


def test_package_data_is_the_rule_file():
    text, ident = load_rules()
    assert text == RULES_FILE.read_text()
    assert ident.startswith("landing.scl@") and len(ident) == len("landing.scl@") + 8


# ------------------------------------------------------------------ the bridge


def test_graph_facts():
    prog = compile_program(RULES_FILE.read_text())
    g = _scene()
    g.regions[0].attributes.pop("is_regular_shape")
    facts = graph_facts(g, prog)
    by = {(f.relation, f.values): f for f in facts}
    assert by[("grass", (1,))].prob == pytest.approx(0.96) and by[("grass", (1,))].group == ("class", 1)
    assert ("water", (1,)) not in by  # 0.0021 < min_fact_prob, and no rule negates classes
    assert by[("is_regular_shape", (1,))].prob == 0.5  # missing attribute: unknown
    assert by[("is_moving", (1,))].prob == 0.01
    assert by[("near_to", (1, 2))].prob == 0.91
    assert ("far_from", (3, 1)) not in by  # no rule uses far_from
    assert ("landable_pct", (1, 97)) in by and ("area_m2", (4, 8)) in by
    low = graph_facts(g, prog, config=BridgeConfig(min_fact_prob=0.5))
    # attributes a rule negates are never pruned (a missing fact would make `not a(x)` certain)
    assert any(f.relation == "is_stable_surface" for f in low)


def test_assessment_names_hazard_rules_and_facts():
    a = Reasoner().assess(_scene())
    assert isinstance(a, Assessment)
    assert (a.frame_id, a.stamp_ns, a.provenance, a.k) == (7, 123, "topkproofs", 3)
    assert a.rules.startswith("landing.scl@") and a.reason_ms > 0
    v = {x.id: x for x in a.verdicts}
    assert set(v) == {1, 2, 3, 4}
    assert v[1].hazard > 0.8 and v[3].safe > 0.5 and v[3].safe > v[1].safe
    assert v[2].landable < 0.05 and v[2].safe == 0.0 and v[4].hazard == 0.0
    top = v[1].hazard_proofs[0]
    assert top.rules == ["r_hazard_near_person"]
    assert {(f.pred, tuple(f.args)) for f in top.facts} == {("near_to", (1, 2)), ("person", (2,))}
    assert top.prob == pytest.approx(0.91 * 0.96)
    for proof in v[3].safe_proofs:
        assert proof.rules == ["safe"]
    back = decode(encode(a))
    assert back.verdicts[0].hazard_proofs[0].rules == a.verdicts[0].hazard_proofs[0].rules


def test_detfol_variant_is_deterministic():
    a = Reasoner.detfol().assess(_scene())
    v = {x.id: x for x in a.verdicts}
    assert a.provenance == "unit"
    assert (v[1].hazard, v[1].safe, v[1].landable) == (1.0, 0.0, 1.0)
    assert (v[3].hazard, v[3].safe, v[3].landable) == (0.0, 1.0, 1.0)
    assert v[1].hazard_proofs == [] and v[3].safe_proofs == []


@pytest.mark.parametrize("attr,value,hazard", [
    ("is_stable_surface", 0.1, "r_hazard_unstable"),
    ("is_smooth_surface", 0.1, "r_hazard_rough"),
    ("is_flat_surface", 0.1, "r_hazard_slope"),
    ("is_moving", 0.9, "r_hazard_moving"),
    ("is_large_area", 0.1, "r_hazard_small"),
    ("is_regular_shape", 0.1, "r_hazard_irregular"),
])
def test_each_attribute_hazard_fires(attr, value, hazard):
    g = _graph([_region(1, "grass", **{attr: value})], [])
    v = Reasoner().assess(g).verdicts[0]
    assert v.hazard > 0.85
    assert v.hazard_proofs[0].rules == [hazard]


@pytest.mark.parametrize("neighbour,hazard", [
    ("person", "r_hazard_near_person"), ("dog", "r_hazard_near_person"), ("rocks", "r_hazard_near_obstacle"),
    ("tree", "r_hazard_near_obstacle"), ("wall", "r_hazard_near_wall"), ("roof", "r_hazard_near_wall"),
    ("bicycle", "r_hazard_near_vehicle"), ("pool", "r_hazard_near_water"),
])
def test_each_neighbour_hazard_fires(neighbour, hazard):
    g = _graph([_region(1, "paved_area"), _region(2, neighbour)], [Relation(name="near_to", a=1, b=2, p=0.95)])
    v = Reasoner().assess(g).verdicts[0]
    assert v.hazard > 0.85 and v.hazard_proofs[0].rules == [hazard]


def test_inside_vegetation_and_small_area():
    g = _graph([_region(1, "grass", area=9.0), _region(2, "vegetation")],
               [Relation(name="surrounded_by", a=1, b=2, p=0.9)])
    v = Reasoner().assess(g).verdicts[0]
    rules = {r for p in v.hazard_proofs for r in p.rules}
    assert {"r_hazard_cont_veg", "r_hazard_small"} <= rules


@pytest.mark.parametrize("provenance", ["unit", "minmaxprob", "addmultprob", "topkproofs"])
def test_synthetic_graphs_under_every_provenance(provenance):
    g = synthetic_graph(40, seed=3)
    a = assess(g, None, provenance, 3)
    assert len(a.verdicts) == 40
    for v in a.verdicts:
        assert 0.0 <= v.hazard <= 1.0 and 0.0 <= v.safe <= 1.0 and 0.0 <= v.landable <= 1.0
        assert v.safe <= v.landable + 1e-9


def test_k_changes_the_number_of_proofs():
    g = synthetic_graph(30, seed=4)
    for k in (1, 3, 10):
        a = Reasoner(k=k).assess(g)
        assert max(len(v.hazard_proofs) for v in a.verdicts) <= k
    assert max(len(v.hazard_proofs) for v in Reasoner(k=10).assess(g).verdicts) > 3


def test_custom_and_bad_rule_files(tmp_path):
    good = tmp_path / "tiny.scl"
    good.write_text(RULES_FILE.read_text().replace("rel min_candidate_pct(5)", "rel min_candidate_pct(99)"))
    v = {x.id: x for x in Reasoner(good).assess(_scene()).verdicts}
    assert v[1].hazard == 0.0  # 96 % landable mass is below the raised threshold
    bad = tmp_path / "bad.scl"
    bad.write_text("rel a(1)\nrel b(x) = a(x) and\n")
    with pytest.raises(ReasonerError, match="3:1"):
        Reasoner(bad)
    with pytest.raises(ReasonerError, match="cannot read"):
        Reasoner(tmp_path / "missing.scl")
    nohazard = tmp_path / "nohazard.scl"
    nohazard.write_text("type region(r: i32)\nrel safe(x) = region(x)\nrel landable(x) = region(x)\n")
    with pytest.raises(ReasonerError, match="`hazard`"):
        Reasoner(nohazard)
    with pytest.raises(ReasonerError, match="provenance"):
        Reasoner(provenance="bogus")


def test_engine_result_gives_every_relation():
    r = Reasoner()
    res = run(r.program, "topkproofs", 3, outputs=["candidate", "hazard"], facts=r.facts(_scene()))
    assert [d.tuple for d in res.relation("candidate")] == [(1,), (3,)]
    d = res.relation("hazard")[0]
    assert d.tuple == (1,)
    text = d.render()
    assert text.startswith("hazard(1) 0.89 because r_hazard_near_person: "), text
    assert "near_to(1, 2) 0.91" in text and "person(2) 0.96" in text
    assert d.proofs[0].chain[0] == "r_hazard_near_person" and "close" in d.proofs[0].chain
