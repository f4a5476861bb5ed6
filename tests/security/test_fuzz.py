"""The short version of `make fuzz`: mutated real messages of every type through decode and every
stage's message path; no crash, and each stage really handled some of them."""

from __future__ import annotations

import logging

from nsl_schemas import MESSAGE_TYPES
from nsl_schemas.fuzz import fuzz, seed_messages

from .fuzz_stages import run


def test_decode_fuzz_finds_no_crash():
    rep = fuzz(seed_messages(), 1500, seed=11)
    assert rep.total_crashes == 0, rep.examples[:3]
    assert set(rep.tried) == {c.SCHEMA for c in MESSAGE_TYPES}
    # Both outcomes occur for every type: the mutants are neither all trivially broken nor all harmless.
    assert all(rep.decoded[s] > 0 and rep.refused[s] > 0 for s in rep.tried)


def test_stage_paths_survive_mutated_messages(caplog):
    caplog.set_level(logging.CRITICAL)
    out = run(120, seed=5, heavy=5)
    assert out["total_crashes"] == 0, out["examples"][:3]
    assert all(n > 0 for n in out["stage_processed"].values()), out["stage_processed"]
    assert out["stage_runs"]["gateway"] > 0 and out["stage_runs"]["mission+frame"] > 0
    assert out["ground_station"]["malformed"] > 0 and not out["ground_station"]["errors"]
