"""The in-process pipeline (nsl_pipeline) with real stage cores on a small rendered scenario."""

from __future__ import annotations

import numpy as np
import pytest
from nsl_pipeline import STAGES, Pipeline, PipelineError
from nsl_schemas.messages import Assessment, Attitude, Mission, Proposal, PssgGraph


@pytest.fixture(scope="module")
def scenario():
    from nsl_sim import render_scenario

    return render_scenario("sil", 7, 0, frames=3, size=(240, 320))


def _run(pipe, sc):
    out = []
    for i, f in enumerate(sc.frames):
        out.append(pipe.process(f.rgb, labels=f.labels, intrinsics=f.intrinsics, altitude_m=f.altitude_m,
                                attitude=Attitude(roll=f.roll, pitch=f.pitch, yaw=f.yaw), frame_id=i,
                                stamp_ns=f.stamp_ns))
    return out


def test_gt_pipeline_returns_every_stage_and_lands_safely(scenario):
    results = _run(Pipeline(perception="gt"), scenario)
    last = results[-1]
    assert isinstance(last.graph, PssgGraph) and isinstance(last.assessment, Assessment)
    assert isinstance(last.proposal, Proposal) and last.assessment.graph is last.graph
    assert last.labels.shape == (240, 320) and last.confidence is None and last.posteriors.shape[0] == 20
    assert set(last.timings_ms) == {*STAGES, "total"} and all(v >= 0 for v in last.timings_ms.values())
    assert [r.frame_id for r in results] == [0, 1, 2]
    # Region ids are tracked: the ranker validated over the whole sequence.
    p = last.proposal
    assert p.status == "ok", p.reasons
    assert last.evaluation.window_frames == 3
    x, y = (int(round(v)) for v in p.touchdown_px)
    assert scenario.safe_mask[y, x]


def test_mission_switch_and_reset(scenario):
    pipe = Pipeline(perception="gt", mission="safe")
    _run(pipe, scenario)
    pipe.set_mission(Mission(mode="emergency", target_px=scenario.mission_centre_px))
    pipe.reset()
    res = _run(pipe, scenario)[-1]
    assert res.proposal.mission == "emergency" and res.evaluation.window_frames == 3


def test_pipeline_input_errors(scenario):
    f = scenario.frames[0]
    with pytest.raises(PipelineError, match="needs the ground-truth labels"):
        Pipeline(perception="gt").process(f.rgb, intrinsics=f.intrinsics, altitude_m=f.altitude_m)
    with pytest.raises(PipelineError, match="need altitude_m or gsd_m"):
        Pipeline(perception="gt").process(f.rgb, labels=f.labels, intrinsics=f.intrinsics)
    with pytest.raises(PipelineError, match="perception must be"):
        Pipeline(perception="lidar")  # type: ignore[arg-type]
    with pytest.raises(PipelineError, match="intrinsics must be an nsl_schemas Intrinsics"):
        Pipeline(perception="gt").process(labels=f.labels, intrinsics=np.eye(3), altitude_m=20.0)
