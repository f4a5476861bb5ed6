"""What machine a result came from, as every benchmark and report states it."""

from __future__ import annotations

import os
import platform
from pathlib import Path

__all__ = ["cpu_name", "describe", "cores", "load_1min", "BUSY_PER_CORE", "load_record", "busy_warning"]

# Above this 1-minute load per core, other work shared the CPU and timings are not trustworthy.
BUSY_PER_CORE = 0.5


def cpu_name() -> str:
    """The CPU model from /proc/cpuinfo, else what `platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def cores() -> int:
    """The cores this process may run on."""
    return len(os.sched_getaffinity(0))


def describe() -> str:
    """e.g. "AMD EPYC 7B12, 2 cores" (the cores this process may run on)."""
    return f"{cpu_name()}, {cores()} cores"


def load_1min() -> float:
    """The 1-minute load average (runnable processes, averaged over the machine)."""
    return round(os.getloadavg()[0], 2)


def load_record(before: float, after: float, own_threads: int = 1) -> dict[str, object]:
    """What a benchmark document says about the machine's load: the 1-minute load average before
    and after the measurement and `busy` when other work shared the CPU.

    The load average counts the benchmark's own threads too, so `after` is judged less
    `own_threads` (the threads the measurement kept busy): busy when `before` / cores or
    (`after` - own_threads) / cores exceeds BUSY_PER_CORE.
    """
    n = cores()
    others = max(before, after - own_threads) / n
    return {"load_1min_before": before, "load_1min_after": after, "cores": n, "own_threads": own_threads,
            "others_per_core": round(others, 2), "busy_threshold_per_core": BUSY_PER_CORE,
            "busy": others > BUSY_PER_CORE}


def busy_warning(record: dict[str, object]) -> str | None:
    """A loud line for the output when `record` (from load_record) says the machine was busy."""
    if not record.get("busy"):
        return None
    return (f"WARNING: MACHINE BUSY: 1-minute load {record['load_1min_before']} before, {record['load_1min_after']} "
            f"after on {record['cores']} cores ({record['others_per_core']} per core from other work > "
            f"{BUSY_PER_CORE}): these timings are not from a quiet machine; do not quote them")
