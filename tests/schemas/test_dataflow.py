"""The pipeline definition's loader: the shipped file, and bad files refused with file, line and field."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
from nsl_schemas.dataflow import DEFINITION_PATH, DataflowError, load_dataflow, parse_dataflow, pipeline

GOOD = """\
version: 1
launcher: ["{python}", "-m", "tool"]
stages:
  - name: camera
    run: [cam]
    outputs: [frame]
  - name: segmenter
    run: [seg]
    input: frame
    queue: 2
    outputs: [labels]
    requires: [camera]
    inprocess: true
processes:
  - name: ground
    run: [watch]
"""


def _load(text: str, tmp_path: Path):
    p = tmp_path / "flow.yaml"
    p.write_text(textwrap.dedent(text))
    return load_dataflow(p)


def test_the_shipped_definition():
    flow = pipeline()
    assert flow.path == DEFINITION_PATH and DEFINITION_PATH.is_file()
    assert flow.stage_names == ("camera", "segmenter", "pssg", "reasoner", "ranker", "gateway")
    assert flow.inprocess == ("segmenter", "pssg", "reasoner", "ranker")
    assert flow.start_order[:2] == ("router", "ground") and flow.start_order[-1] == "camera"
    assert flow.requires("ranker") == ("segmenter", "pssg", "reasoner")
    assert flow.stage("pssg").input_key("uav3") == "nsl/uav3/segmenter/labels"
    assert flow.stage("gateway").output_keys("uav3") == ("nsl/uav3/gateway/status", "nsl/uav3/vehicle/telemetry")
    assert flow.argv("ground", "--x", python="/py") == ["/py", "-m", "nsl_cli.main", "ground", "view", "--x"]


def test_deploy_folder_links_to_the_one_definition():
    link = Path(__file__).resolve().parents[2] / "deploy" / "pipeline.yaml"
    assert link.is_symlink() and link.resolve() == DEFINITION_PATH.resolve()


def test_a_good_file(tmp_path):
    flow = _load(GOOD, tmp_path)
    assert flow.stage_names == ("camera", "segmenter") and flow.stage("segmenter").queue == 2
    assert flow.start_order == ("ground", "segmenter", "camera")
    assert flow.argv("segmenter", python="py") == ["py", "-m", "tool", "seg"]


@pytest.mark.parametrize(("old", "new", "needle"), [
    # each case edits GOOD; the needle is the `file:line: field: why` the error must carry
    ("version: 1", "version: 2", ":1: version: must be 1"),
    ("    input: frame", "    input: frames", ":9: stages[1].input: 'frames' is not the name of a key"),
    ("    outputs: [frame]", "    outputs: [labels]", ":9: stages[1].input: 'frame' is published by no earlier stage"),
    ("    queue: 2", "    queue: 0", ":10: stages[1].queue: must be an integer >= 1"),
    ("    queue: 2", "    queue: yes", ":10: stages[1].queue: must be an integer >= 1"),
    ("    requires: [camera]", "    requires: [gateway]", ":12: stages[1].requires[0]: 'gateway' is not the name of an earlier stage"),
    ("    requires: [camera]", "    requires: [segmenter]", "'segmenter' is not the name of an earlier stage"),
    ("    inprocess: true", "    inprocess: maybe", ":13: stages[1].inprocess: must be true or false"),
    ("    run: [seg]", "    run: seg", ":8: stages[1].run: must be a non-empty list of words"),
    ("  - name: segmenter", "  - name: camera", ":7: stages[1].name: 'camera' is defined twice"),
    ("  - name: ground", "  - name: Ground", ":15: processes[0].name: needs a name of lowercase"),
    ("    outputs: [labels]", "    outputs: [labels]\n    colour: red", ":12: stages[1].colour: unknown field"),
    ("launcher: [", "launch: [", ":2: launch: unknown field"),
    ("    outputs: [labels]", "    outputs: [frame]", ":11: stages[1].outputs[0]: 'frame' is already published by stage 'camera'"),
    ("    queue: 2\n", "", ""),  # a queue is optional
    ("stages:", "stages: []\nx:", ":4: x: unknown field"),
    ("  - name: camera\n    run: [cam]\n    outputs: [frame]\n", "  - name: camera\n    run: [cam]\n    queue: 3\n    outputs: [frame]\n",
     ":6: stages[0].queue: a stage without an input has no queue"),
    ("    run: [watch]", "    run: [watch\n", ": not valid YAML"),
])
def test_bad_files_name_file_line_and_field(tmp_path, old, new, needle):
    assert old in GOOD
    text = GOOD.replace(old, new)
    if not needle:
        _load(text, tmp_path)
        return
    with pytest.raises(DataflowError) as exc:
        _load(text, tmp_path)
    msg = str(exc.value)
    assert msg.startswith(str(tmp_path / "flow.yaml")) and needle in msg, msg
    assert "\n" not in msg


def test_not_a_mapping_and_missing_file(tmp_path):
    with pytest.raises(DataflowError, match="must be a mapping"):
        parse_dataflow("- a\n- b\n", tmp_path / "x.yaml")
    with pytest.raises(DataflowError, match="cannot read the pipeline definition"):
        load_dataflow(tmp_path / "missing.yaml")
