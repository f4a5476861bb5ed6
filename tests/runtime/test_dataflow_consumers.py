"""Every stage list in the code comes from the pipeline definition (nsl_schemas/pipeline.yaml).

A changed definition changes what the supervisor starts, in which order and with which command,
and which stage names a profile may use; the shipped consumers hold the shipped definition's
lists; and no source file keeps its own copy of the stage sequence.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
from nsl_runtime.profiles import ProfileError, load_profile
from nsl_runtime.supervisor import Supervisor
from nsl_schemas.dataflow import load_dataflow, pipeline

REPO = Path(__file__).resolve().parents[2]

# A two-stage dataflow whose "launcher" is this interpreter running a line of Python that appends
# its arguments to a file: starting it proves which processes start, in which order, with what.
FLOW = """\
version: 1
launcher: ["{python}", "-c", "import sys, pathlib; pathlib.Path(sys.argv[1]).open('a').write(' '.join(sys.argv[2:]) + chr(10))"]
stages:
  - name: camera
    run: [LOG, cam]
    outputs: [frame]
  - name: segmenter
    run: [LOG, seg]
    input: frame
    outputs: [labels]
    inprocess: true
processes:
  - name: ground
    run: [LOG, watch]
"""

PROFILE = """\
name: tiny
vehicle: uav5
mode: peer
stages:
  camera: {listen: "tcp/127.0.0.1:7650"}
  ground: {listen: "tcp/127.0.0.1:7652"}
  segmenter: {listen: "tcp/127.0.0.1:7651"}
"""


def test_a_changed_definition_changes_what_the_supervisor_starts(tmp_path):
    log = tmp_path / "started.txt"
    flow_file = tmp_path / "flow.yaml"
    flow_file.write_text(FLOW.replace("LOG", str(log)))
    prof_file = tmp_path / "tiny.yaml"
    prof_file.write_text(PROFILE)
    flow = load_dataflow(flow_file)
    prof = load_profile(str(prof_file), dataflow=flow)
    specs = prof.children()
    assert [s.name for s in specs] == ["ground", "segmenter", "camera"]  # processes, then downstream first
    assert specs[1].argv[:2] == [sys.executable, "-c"]
    sup = Supervisor(specs, on_event=lambda text: None)
    assert sup.run(poll_s=0.02) == 0  # each child logs its words and exits 0
    lines = log.read_text().splitlines()
    assert sorted(line.split()[0] for line in lines) == ["cam", "seg", "watch"]
    seg = next(line.split() for line in lines if line.startswith("seg"))
    assert seg[1:3] == ["--vehicle", "uav5"] and "tcp/127.0.0.1:7650" in seg


def test_profile_stage_names_are_checked_against_the_definition(tmp_path):
    flow_file = tmp_path / "flow.yaml"
    flow_file.write_text(FLOW)
    with pytest.raises(ProfileError, match="unknown stage 'pssg'; known: ground, segmenter, camera"):
        load_profile("all", dataflow=load_dataflow(flow_file))  # the shipped profile has a pssg


def test_shipped_consumers_hold_the_shipped_definition():
    from nsl_eval import bench, bench_zenoh
    from nsl_gateway.core import DEFAULT_REQUIRED_STAGES
    from nsl_pipeline import STAGES as IN_PROCESS
    from nsl_ranker.service import UPSTREAM
    from nsl_runtime.profiles import PROFILE_DIR
    from nsl_schemas.keys import STAGES

    flow = pipeline()
    assert STAGES == flow.stage_names
    assert UPSTREAM == flow.requires("ranker") and DEFAULT_REQUIRED_STAGES == flow.requires("gateway")
    assert IN_PROCESS == bench.STAGES == bench_zenoh.PIPE == flow.inprocess
    assert [s.name for s in load_profile("all").children()] == [n for n in flow.start_order if n != "router"]
    # the profiles are package data (deploy/profiles only links to them)
    assert PROFILE_DIR.is_relative_to(Path(sys.modules["nsl_runtime"].__file__).parent)
    assert (REPO / "deploy" / "profiles").resolve() == PROFILE_DIR.resolve()


def test_no_source_file_keeps_its_own_stage_sequence():
    # A tuple or list of three or more string literals, all stage names, is a copy of a stage list.
    name = "|".join(pipeline().stage_names)
    item = rf'\s*"(?:{name})"\s*'
    copy = re.compile(rf"[(\[]{item}(?:,{item}){{2,}},?\s*[)\]]")
    allowed = {REPO / "pipeline" / "nsl_pipeline" / "core.py"}  # _COMPOSED, checked against the definition
    roots = ["schemas", "services", "pipeline", "eval", "cli", "sim", "tools", "engine"]
    offenders = [str(p.relative_to(REPO)) for r in roots if (REPO / r).is_dir() for p in (REPO / r).rglob("*.py")
                 if p not in allowed and ".egg-info" not in str(p) and copy.search(p.read_text(errors="replace"))]
    assert offenders == []
