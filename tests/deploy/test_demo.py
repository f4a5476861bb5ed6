"""`nsl stack demo` as `make demo` runs it, shortened: every stage as a process, the operator's
script (mission switches, a why-not answer, a rule set taken and one refused), the recording."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.timeout(300), pytest.mark.slow]


def test_demo_switches_missions_answers_why_not_and_hot_swaps_rules(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:  # a free block of ports for the profile's 7450-7456, moved
        s.bind(("127.0.0.1", 0))
        offset = s.getsockname()[1] % 20000 + 20000 - 7450
    save = tmp_path / "demo.rrd"
    res = subprocess.run([sys.executable, "-m", "nsl_cli.main", "stack", "demo", "--frames", "12", "--save", str(save),
                          "--port-offset", str(offset)], capture_output=True, text=True, timeout=280)
    out = res.stdout
    assert res.returncode == 0, out[-3000:] + res.stderr[-3000:]
    steps = re.findall(r"^\[demo\] frame \d+: \$ (.*)$", out, re.M)
    assert [s.split(" /")[0] for s in steps] == [
        "nsl mission set emergency", "nsl site why-not RUNNER_UP", "nsl rules deploy",
        "(sent without the local check) nsl rules deploy", "nsl mission set rescue --target-px X,Y",
        "nsl mission set safe"], out[-3000:]
    assert "mission emergency active" in out and "mission rescue active" in out and "mission safe active" in out
    assert re.search(r"why not region \d+ over region \d+", out)
    assert re.search(r"reasoner of uav0: took landing-min-area-20\.scl@[0-9a-f]{8}", out)
    assert re.search(r"reasoner of uav0: REFUSED \(fixtures\): .*still running landing-min-area-20\.scl@", out)
    # The proposals themselves changed: the summary reads them, frame by frame.
    summary = out[out.index("demo: missions and rule sets by frame"):]
    runs = re.findall(r"^  frames \d+-\d+: mission (\w+), rules (\S+)$", summary, re.M)
    assert runs[0][0] == "safe" and {"emergency", "rescue"} <= {m for m, _ in runs}, summary
    # the refused set changed nothing: the run ends on the taken one, back on the safe mission
    assert runs[-1][0] == "safe" and runs[-1][1].startswith("landing-min-area-20.scl@"), summary
    assert "not reached" not in summary and "operator script stopped" not in summary, summary
    assert save.is_file() and save.stat().st_size > 0
