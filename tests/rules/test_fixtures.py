"""`nsl rules test`: the shipped fixtures pass, cover every named hazard rule, and catch a broken rule."""

from __future__ import annotations

import json

from nsl_engine import compile_program
from nsl_reasoner.bridge import load_rules
from nsl_reasoner.fixtures import coverage, discover, run_fixtures, shipped_fixture_dir
from nsl_reasoner.lint import hazard_rule_names

from .conftest import invoke, variant


def test_shipped_fixtures_pass_and_cover_every_hazard_rule():
    res = invoke("rules", "test", "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    assert doc["passed"] == len(doc["cases"]) >= 20 and doc["uncovered_hazard_rules"] == []
    program = compile_program(load_rules()[0])
    names = hazard_rule_names(program)
    assert len(names) >= 11
    results, errors = run_fixtures(discover([shipped_fixture_dir()]), program=program)
    assert not errors
    covered, uncovered = coverage(results, names)
    assert uncovered == [] and covered == names
    clean = [r for r in results if r.fixture == "clean_safe" and r.region == 1]
    assert clean and clean[0].observed["safe"] >= 0.9 and clean[0].fired == []


def test_text_output_names_each_case():
    res = invoke("rules", "test")
    assert res.exit_code == 0
    assert "PASS near_person region 1" in res.output and "cases passed in 13 fixture files" in res.output


def test_a_broken_rule_fails_its_fixture(landing_text, tmp_path):
    p = tmp_path / "no_dogs.scl"
    p.write_text(variant(landing_text, "rel living(y) = person(y) or dog(y)", "rel living(y) = person(y)"))
    res = invoke("rules", "test", "--rules", p)
    assert res.exit_code == 1
    assert "FAIL near_person region 3" in res.output
    assert "`r_hazard_near_person` must fire" in res.output
    assert "22/23 cases passed" in res.output


def test_bad_fixture_files_are_named(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("regions:\n  - {id: 1, class: lawn}\nexpect:\n  - {region: 1, safe: '>= 0.5'}\n")
    res = invoke("rules", "test", bad)
    assert res.exit_code == 1 and "bad.yaml: regions[0]: unknown class 'lawn'" in res.output
    rel = tmp_path / "rel.yaml"
    rel.write_text("regions:\n  - {id: 1, class: grass}\nrelations:\n  - 'near(1, 1): 0.5'\n"
                   "expect:\n  - {region: 1, fires: r_hazard_small}\n")
    res = invoke("rules", "test", rel)
    assert "rel.yaml: relations[0]: unknown relation 'near'" in res.output
    assert invoke("rules", "test", tmp_path / "missing.yaml").exit_code == 2


def test_fixture_formats(tmp_path):
    """JSON fixtures, list-form relations, interval bounds and a user fire weight."""
    fx = {"regions": [{"id": 1, "class": "grass", "area_m2": 50}, {"id": 2, "class": "car"}],
          "relations": [["near_to", 1, 2, 0.6]], "fire_weight": 0.55,
          "expect": [{"region": 1, "hazard": [0.55, 0.7], "fires": ["r_hazard_near_vehicle"]}]}
    p = tmp_path / "car.json"
    p.write_text(json.dumps(fx))
    res = invoke("rules", "test", p)
    assert res.exit_code == 0, res.output
