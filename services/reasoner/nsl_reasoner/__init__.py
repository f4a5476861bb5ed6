"""NeuroSymLand reasoner stage: the landing rules on the Scallop-language engine (`nsl_engine`).

- `nsl_reasoner.bridge`: PSSG -> facts -> `Assessment` (`Reasoner`, `assess`, `graph_facts`,
  `load_rules`); the shipped rule set is package data `nsl_reasoner.rules/landing.scl`
- `nsl_reasoner.service`: the Zenoh stage shell (`reasoner_stage`)
- `nsl_reasoner.synthetic`: seeded synthetic graphs for tests and benchmarks
"""

from __future__ import annotations
