"""The load record every benchmark writes: busy when other work shares the CPU, not for its own threads."""

from __future__ import annotations

from pathlib import Path

import pytest
from nsl_eval.machine import BUSY_PER_CORE, busy_warning, cores, load_1min, load_record


@pytest.mark.parametrize(("before", "after", "own", "busy"), [
    (0.0, 0.0, 1, False),
    (0.0, 1.0, 1, False),                        # the benchmark's own thread is not "others"
    (0.0, 1.0 + 0.6 * cores(), 1, True),         # something else ran during the measurement
    (0.6 * cores(), 0.0, 1, True),               # the machine was busy when it started
    (BUSY_PER_CORE * cores(), 0.0, 1, False),    # at the threshold is still quiet
])
def test_busy_is_judged_per_core_less_own_threads(before, after, own, busy):
    r = load_record(before, after, own_threads=own)
    assert r["busy"] is busy and r["load_1min_before"] == before and r["load_1min_after"] == after
    warning = busy_warning(r)
    assert (warning is not None) == busy
    if busy:
        assert warning.startswith("WARNING: MACHINE BUSY") and "do not quote them" in warning


def test_load_is_the_one_minute_average_of_the_os():
    # /proc/loadavg's first column is the 1-minute average; the two reads are moments apart
    one_min = float(Path("/proc/loadavg").read_text().split()[0])
    assert load_1min() >= 0.0 and abs(load_1min() - one_min) < 0.5
