"""The offline rule workbench (`nsl rules`): human-in-the-loop refinement of the landing rules.

Rules are drafted offline (an LLM may help), checked, unit-tested on curated PSSG fixtures and
evaluated on the simulator's validation suite before deployment; at runtime no LLM runs and
nothing here touches a network.

- `lint`: `check_source` / `check_file` -> CheckReport (engine errors + vocabulary lint, file:line:col)
- `fixtures`: YAML/JSON rule unit tests through the real bridge (`run_fixtures`)
- `stats`: per-rule trigger statistics over Assessments (`RuleStats`), from JSON lines or a Rerun .rrd
- `record`: Assessment <-> JSON lines (`AssessmentRecorder`, `RecordingReasoner` for a Pipeline)
- `evaluate`: baseline vs candidate over validation scenarios (`EvalConfig`, `evaluate_rules`), run
  by the evaluator (`nsl_eval.sil.run_rule_sets`)
- `prompt`: the drafting prompt for an expert's LLM (`build_prompt`)
- `importer`: `import_draft`: strip fences, check, test, then write the candidate

Heavy dependencies (the evaluator, the PSSG, rerun, zenoh, pyyaml) are imported inside the functions
that need them; `lint` needs only the engine and nsl_schemas. This package sits beside the
evaluator: nothing at runtime imports it (tests/architecture/test_dependencies.py).
"""

from __future__ import annotations
