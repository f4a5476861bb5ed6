from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def rec():
    """Two simulator frames through the real PSSG, reasoner and ranker (on the simulator's labels),
    and what a vehicle publishes for each (`nsl_eval.bench_fleet.record`)."""
    from nsl_eval.bench_fleet import record

    return record(2, perception="gt")
