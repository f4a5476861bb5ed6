"""The offline rule workbench (`nsl rules`): human-in-the-loop refinement of the landing rules.

Rules are drafted offline (an LLM may help), checked, unit-tested on curated PSSG fixtures and
evaluated on the simulator's validation suite before deployment; at runtime no LLM runs and
nothing here but `deploy` touches a network.

- the lint (`check_source` / `check_file`), the fixture runner (`run_fixtures`) and the vocabulary are
  `nsl_reasoner.lint`, `.fixtures`, `.vocabulary`: a running reasoner checks every rule set it is
  sent with them (`nsl_reasoner.hotswap`)
- `deploy`: `send_rules`, the ground side of `nsl rules deploy` (a query on `nsl/{v}/rules`)
- `stats`: per-rule trigger statistics over Assessments (`RuleStats`), from JSON lines or a Rerun .rrd
- `record`: Assessment <-> JSON lines (`AssessmentRecorder`, `RecordingReasoner` for a Pipeline)
- `evaluate`: baseline vs candidate over validation scenarios (`EvalConfig`, `evaluate_rules`), run
  by the evaluator (`nsl_eval.sil.run_rule_sets`)
- `prompt`: the drafting prompt for an expert's LLM (`build_prompt`)
- `importer`: `import_draft`: strip fences, check, test, then write the candidate

Heavy dependencies (the evaluator, the PSSG, rerun, zenoh, pyyaml) are imported inside the functions
that need them. This package sits beside the evaluator: nothing at runtime imports it (tests/architecture/test_dependencies.py).
"""

from __future__ import annotations
