"""`nsl rules eval` lists runs whose outcome is the same but whose touchdown moved: val#74 lands on
another region once `r_hazard_irregular` is gone (docs/RULES.md, section 5), while Succ and the
changed scenarios stay as they were."""

from __future__ import annotations

import json

from .conftest import invoke, variant

IRREGULAR = '@name("r_hazard_irregular")\nrel hazard(x) = candidate(x), not is_regular_shape(x)\n'


def test_a_moved_touchdown_is_listed(tmp_path, landing_text):
    cand = tmp_path / "no_irregular.scl"
    cand.write_text(variant(landing_text, IRREGULAR, ""))
    res = invoke("rules", "eval", "--candidate", cand, "--indices", "74", "--size", "240x320", "--workers", "1",
                 "--no-progress", "--json", tmp_path / "r.json")
    assert res.exit_code == 0, res.output
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["changed"] == [] and "changed scenarios: 0" in res.output
    (m,) = doc["moved"]
    assert m["index"] == 74 and m["baseline"]["region_id"] != m["candidate"]["region_id"] and m["moved_px"] > 1
    assert m["baseline"]["safe"] and m["candidate"]["safe"]
    assert "same outcome, another touchdown: 1 run(s)" in res.output
    assert f"#74 suburban_houses run 0: region {m['baseline']['region_id']} at" in res.output
