"""The pure core: message -> (entity path, archetype), proof text, graph edges, inbox, recorder."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import rerun as rr
from nsl_groundstation import translate as tr
from nsl_groundstation.explain import chosen_site_proofs, focus_of, format_fact, format_proof
from nsl_groundstation.inbox import Inbox, Item
from nsl_groundstation.recorder import Recorder, RenderError
from nsl_schemas.messages import (
    Assessment,
    CameraFrame,
    Candidate,
    Fact,
    GatewayStatus,
    Health,
    Message,
    Mission,
    Proof,
    Proposal,
    PssgGraph,
    Relation,
    SegmenterLabels,
    VehicleTelemetry,
)

from .scene import GRASS, PERSON, ROOF, frame_messages, no_site_proposal, side_messages


@dataclasses.dataclass(kw_only=True)
class _Odd(Message):
    SCHEMA = "nsl.test.odd"


FRAME = {type(m): m for m in frame_messages(5)}
SIDE = {type(m): m for m in side_messages()}
REGIONS = {GRASS, PERSON, ROOF}


def _paths(entries: list[tr.Entry]) -> dict[str, list[type]]:
    out: dict[str, list[type]] = {}
    for path, arch in entries:
        out.setdefault(path, []).append(type(arch))
    return out


@pytest.mark.parametrize(("msg", "expected"), [
    (FRAME[CameraFrame], {"uav0/camera/image": [rr.Image]}),
    (FRAME[SegmenterLabels], {"uav0/camera/segmentation": [rr.SegmentationImage],
                              "uav0/latency/segmenter/compute_ms": [rr.Scalars]}),
    (FRAME[PssgGraph], {"uav0/pssg/graph": [rr.GraphNodes, rr.GraphEdges], "uav0/camera/regions": [rr.Boxes2D]}),
    # Before its proposal no region is in focus: no labelled node or box, and no per-region series.
    (FRAME[Assessment], {"uav0/verdicts/table": [rr.TextDocument], "uav0/pssg/graph": [rr.GraphNodes, rr.GraphEdges],
                         "uav0/pssg/focus": [rr.Clear], "uav0/camera/focus": [rr.Clear]}),
    (SIDE[GatewayStatus], {"uav0/gateway/status": [rr.TextLog], "uav0/gateway/targets_sent": [rr.Scalars]}),
    (SIDE[VehicleTelemetry], {"uav0/vehicle/altitude_m": [rr.Scalars], "uav0/vehicle/attitude_deg": [rr.Scalars],
                              "uav0/vehicle/position": [rr.GeoPoints]}),
    (SIDE[Health], {"uav0/health/segmenter/latency_ms": [rr.Scalars], "uav0/health/segmenter/counts": [rr.Scalars],
                    "uav0/health/log": [rr.TextLog]}),  # errors went 0 -> 1: a warning line
    (SIDE[Mission], {"uav0/mission": [rr.TextLog]}),
], ids=lambda x: x.SCHEMA if hasattr(x, "SCHEMA") else "")
def test_each_message_lands_on_its_entities(msg, expected):
    got = _paths(tr.Translator().translate(msg).entries)
    for path, types in expected.items():
        assert got.get(path) == types, (path, got)


def test_translator_logs_static_context_once_and_times_from_the_envelope():
    t = tr.Translator()
    first = t.translate(FRAME[CameraFrame])
    assert ("/", ) == tuple(p for p, a in first.static if isinstance(a, rr.AnnotationContext))
    assert (first.frame_id, first.stamp_ns) == (5, FRAME[CameraFrame].stamp_ns)
    again = t.translate(FRAME[SegmenterLabels])
    assert not any(isinstance(a, rr.AnnotationContext) for _, a in again.static)
    health = t.translate(SIDE[Health])  # not about a frame: at the vehicle's newest frame
    assert health.frame_id == 5 and health.stamp_ns == SIDE[Health].produced_ns
    with pytest.raises(TypeError, match="does not show"):
        t.translate(_Odd())


def test_annotation_context_carries_the_taxonomy():
    from nsl_schemas.taxonomy import CLASSES

    ctx = tr.annotation_context()
    batch = ctx.as_component_batches()[0].as_arrow_array().to_pylist()
    labels = [d["class_description"]["info"]["label"] for d in batch[0]]  # one context of 20 classes
    assert labels == [c.name for c in CLASSES]


@pytest.mark.parametrize(("fact", "text"), [
    (Fact(pred="near_to", args=[GRASS, PERSON], p=0.91), "near_to(r12, r31) 0.91"),
    (Fact(pred="person", args=[PERSON], p=0.92, negated=True), "not person(r31) 0.08"),  # the negation's probability
    (Fact(pred="count_ge", args=[GRASS, 3], p=1.0), "count_ge(r12, 3) 1.00"),  # 3 is no region id: left as is
    (Fact(pred="slope_lt", args=[GRASS, 0.25], p=0.5), "slope_lt(r12, 0.25) 0.50"),
    (Fact(pred="flag", args=[True, "grass"], p=0.3), "flag(true, grass) 0.30"),  # bool is not a region id
    (Fact(pred="nothing", args=[], p=0.3), "nothing() 0.30"),
])
def test_fact_text(fact, text):
    assert format_fact(fact, REGIONS) == text


def test_proof_text_in_the_reasoners_human_form():
    proof = Proof(prob=0.83, rules=["r_hazard_near_person"],
                  facts=[Fact(pred="near_to", args=[12, 31], p=0.91), Fact(pred="person", args=[31], p=0.92)])
    assert format_proof("hazard", 12, proof, {12, 31}) == \
        "hazard(r12) 0.83 because r_hazard_near_person: near_to(r12, r31) 0.91, person(r31) 0.92"
    nested = Proof(prob=0.5, rules=["r_outer", "r_inner"], facts=[Fact(pred="f", args=[i], p=0.9) for i in range(10)])
    text = format_proof("safe", 1, nested, set(), max_facts=3)
    assert text.startswith("safe(r1) 0.50 because r_outer <- r_inner: f(0) 0.90, f(1) 0.90, f(2) 0.90, ... 7 more")
    assert format_proof("safe", 1, Proof(prob=0.1, rules=[], facts=[]), set()) == \
        "safe(r1) 0.10 because (unnamed rule): (no facts)"


def test_chosen_site_proofs_safe_first_then_hazard_and_rejected_for_no_site():
    a = FRAME[Assessment]
    lines = chosen_site_proofs(FRAME[Proposal], a)
    assert [(p.kind, p.region_id) for p in lines] == [("safe", GRASS), ("hazard", GRASS)]
    assert chosen_site_proofs(FRAME[Proposal], None) == []  # assessment unknown: nothing invented
    rejected = chosen_site_proofs(no_site_proposal(5), a)
    assert [(p.kind, p.region_id) for p in rejected] == [("hazard", PERSON)]


@pytest.mark.parametrize(("relations", "edges"), [
    ([Relation(name="near_to", a=GRASS, b=PERSON, p=0.91), Relation(name="near_to", a=PERSON, b=GRASS, p=0.9)],
     [("r12", "r31")]),  # symmetric pair: one undirected edge
    ([Relation(name="near_to", a=GRASS, b=PERSON, p=0.49)], []),  # below the floor
    ([Relation(name="left", a=GRASS, b=ROOF, p=0.99)], []),  # spatial ordering: not drawn by default
    ([Relation(name="near_to", a=GRASS, b=999, p=0.99)], []),  # unknown region: no implicit node
    ([Relation(name="near_to", a=GRASS, b=GRASS, p=0.99)], []),  # self loop
    ([Relation(name="contain", a=ROOF, b=GRASS, p=0.6)], [("r7", "r12")]),  # lower id first
])
def test_graph_edges(relations, edges):
    g = dataclasses.replace(FRAME[PssgGraph], relations=relations)
    (_, nodes), (_, graph_edges) = tr.pssg_graph(g)[:2]
    assert nodes.node_ids.as_arrow_array().to_pylist() == ["r12", "r31", "r7"]
    got = [(e["first"], e["second"]) for e in graph_edges.edges.as_arrow_array().to_pylist()] if graph_edges.edges else []
    assert got == edges


def _rgb(colors) -> list[tuple[int, int, int]]:
    return [((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255) for c in colors.as_arrow_array().to_pylist()]


def test_graph_nodes_take_verdict_colours_and_chosen_is_larger():
    a = FRAME[Assessment]
    (_, nodes) = tr.pssg_graph(a.graph, verdicts=a.verdicts)[0]
    assert _rgb(nodes.colors) == [tr.SAFE_RGB, tr.HAZARD_RGB, tr.UNSURE_RGB]
    # With the proposal's focus the roles win: chosen (larger), then the verdict colours.
    entries = tr.pssg_graph(a.graph, verdicts=a.verdicts, focus=focus_of(FRAME[Proposal], a))
    nodes = entries[0][1]
    assert _rgb(nodes.colors) == [tr.CHOSEN_RGB, tr.HAZARD_RGB, tr.UNSURE_RGB]
    assert nodes.radii.as_arrow_array().to_pylist() == [14.0, 8.0, 8.0]
    assert not nodes.show_labels.as_arrow_array().to_pylist()[0]  # the dots carry no text


def test_labels_only_on_the_chosen_site_runners_up_and_the_hazards_near_them():
    a = FRAME[Assessment]
    focus = focus_of(FRAME[Proposal], a)
    # The person is named by the grass's hazard proof; the roof is neither a candidate nor named.
    assert (focus.chosen, focus.runners_up, focus.hazards) == (GRASS, (), (PERSON,))
    got = dict(tr.pssg_graph(a.graph, verdicts=a.verdicts, focus=focus))
    labels = got["uav0/pssg/focus"].labels.as_arrow_array().to_pylist()
    assert labels == ["r12 grass (chosen)", "r31 person (hazard)"]
    boxes = got["uav0/camera/focus"]
    assert boxes.labels.as_arrow_array().to_pylist() == labels
    assert got["uav0/camera/regions"].labels is None  # every region outlined, none labelled
    # A runner-up (passed the gate, not chosen) is in focus too; the roof stays unlabelled.
    two = dataclasses.replace(FRAME[Proposal], candidates=[*FRAME[Proposal].candidates,
                                                          Candidate(region_id=ROOF, score=0.3, passed_gate=True)])
    assert focus_of(two, a).runners_up == (ROOF,)
    none = focus_of(no_site_proposal(5), a)
    assert none.chosen is None and none.rejected == (PERSON,)


def test_legend_lists_every_verdict_colour():
    (_, points), = tr.legend("uav0")
    assert points.labels.as_arrow_array().to_pylist() == [name for name, _ in tr.LEGEND]
    assert _rgb(points.colors) == [c for _, c in tr.LEGEND]
    assert len(set(c for _, c in tr.LEGEND)) == len(tr.LEGEND)


def test_proposal_draws_touchdown_and_no_site_clears_it():
    a = FRAME[Assessment]
    ok = _paths(tr.proposal(FRAME[Proposal], source=a))
    assert ok["uav0/camera/touchdown"] == [rr.Points2D]
    assert ok["uav0/camera/clearance"] == [rr.LineStrips2D] and ok["uav0/camera/chosen"] == [rr.Boxes2D]
    assert ok["uav0/proposal/proofs"] == [rr.TextLog, rr.TextLog]
    none = _paths(tr.proposal(no_site_proposal(5), source=a))
    assert none["uav0/camera/touchdown"] == [rr.Clear] and none["uav0/camera/chosen"] == [rr.Clear]
    blind = _paths(tr.proposal(FRAME[Proposal], source=None))  # no assessment: no proofs, no circle
    assert "uav0/proposal/proofs" not in blind and blind["uav0/camera/clearance"] == [rr.Clear]


def test_translator_finds_the_assessment_behind_a_proposal_and_forgets_old_ones():
    t = tr.Translator(tr.TranslateConfig(assessments_kept=2))
    for i in range(4):
        t.translate(dataclasses.replace(FRAME[Assessment], frame_id=i))
    assert t.assessment_for("uav0", 3) is not None and t.assessment_for("uav0", 1) is None
    entries = _paths(t.translate(dataclasses.replace(FRAME[Proposal], frame_id=3)).entries)
    assert "uav0/proposal/proofs" in entries and rr.GraphNodes in entries["uav0/pssg/graph"]


def test_gateway_status_logs_text_only_on_change():
    g = SIDE[GatewayStatus]
    assert "uav0/gateway/status" in _paths(tr.gateway_status(g, None))
    assert "uav0/gateway/status" not in _paths(tr.gateway_status(g, g))
    held = dataclasses.replace(g, state="holding", forwarding=False, reason="no proposal")
    assert "uav0/gateway/status" in _paths(tr.gateway_status(held, g))


def test_inbox_drops_oldest_per_key_and_pops_in_arrival_order():
    inbox = Inbox(lambda key: 2 if key.endswith("frame") else 10)
    for i in range(5):
        inbox.put(Item("sample", "nsl/uav0/camera/frame", bytes([i])))
        if i == 1:
            inbox.put(Item("sample", "nsl/uav0/ranker/proposal", b"p"))
    assert inbox.dropped["nsl/uav0/camera/frame"] == 3 and len(inbox) == 3
    got = [inbox.get(0) for _ in range(3)]
    assert [g.payload for g in got] == [b"p", b"\x03", b"\x04"]  # the proposal survived the burst
    assert inbox.get(0.01) is None
    inbox.close()
    assert inbox.get(None) is None


def test_recorder_warns_by_default_and_raises_in_strict_mode(tmp_path):
    rec = Recorder(rr.RecordingStream("nsl_test"), strict=False)
    rec.rec.save(str(tmp_path / "x.rrd"))
    rec.log_entries([("bad", object())])  # not an archetype: Rerun refuses it
    rec.log_entries([("good", rr.Scalars(1.0))])
    assert rec.errors == 1 and rec.logged == 1 and "bad" in rec.last_error
    strict = Recorder(rr.RecordingStream("nsl_test"), strict=True)
    try:
        with pytest.raises(RenderError, match="bad"):
            strict.log_entries([("bad", object())])
    finally:
        rr.set_strict_mode(False)


def test_segmentation_keeps_class_ids():
    entries = dict(tr.segmenter_labels(FRAME[SegmenterLabels]))
    seg = entries["uav0/camera/segmentation"]
    buf = np.frombuffer(bytes(seg.buffer.as_arrow_array().to_pylist()[0]), np.uint8)
    assert set(np.unique(buf)) == set(np.unique(FRAME[SegmenterLabels].labels))
