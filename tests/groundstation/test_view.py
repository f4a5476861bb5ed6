"""The readable view's pure parts: the why document (full proofs, discharged ones with their
clearance in metres), thumbnails, the rule-set and mission markers, and the live rate bound."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import rerun as rr
from nsl_groundstation import translate as tr
from nsl_groundstation.bounds import RateGate
from nsl_groundstation.explain import focus_of
from nsl_schemas.messages import (
    Assessment,
    CameraFrame,
    Fact,
    FrameThumbnail,
    Proof,
    Proposal,
    RegionVerdict,
    SegmenterLabels,
)

from .scene import DISCHARGED, GRASS, PERSON, frame_messages, why_answer

FRAME = {type(m): m for m in frame_messages(5)}
# A 1x1 baseline JPEG (the smallest a header check accepts): 8 x 6 px declared.
TINY_JPEG = bytes.fromhex(
    "ffd8ffe000104a46494600010100000100010000ffdb004300080606070605080707070909080a0c140d0c0b0b0c1912130f141d1a1f"
    "1e1d1a1c1c20242e2720222c231c1c2837292c30313434341f27393d38323c2e333432ffc0000b080006000801011100ffc4001f0000"
    "010501010101010100000000000000000102030405060708090a0bffc400b5100002010303020403050504040000017d0102030004"
    "1105122131410613516107227114328191a1082342b1c11552d1f02433627282090a161718191a25262728292a3435363738393a4344"
    "45464748494a535455565758595a636465666768696a737475767778797a838485868788898a92939495969798999aa2a3a4a5a6a7a8"
    "a9aab2b3b4b5b6b7b8b9bac2c3c4c5c6c7c8c9cad2d3d4d5d6d7d8d9dae1e2e3e4e5e6e7e8e9eaf1f2f3f4f5f6f7f8f9faffda0008"
    "010100003f00fbd3ffd9")


def _doc(entries: list[tr.Entry]) -> str:
    docs = [a for p, a in entries if p == "uav0/proposal/why"]
    assert len(docs) == 1, [p for p, _ in entries]
    return docs[0].text.as_arrow_array().to_pylist()[0]


def test_why_document_marks_discharged_proofs_with_their_clearance_in_metres():
    a, p = FRAME[Assessment], FRAME[Proposal]
    p = dataclasses.replace(p, mission_seq=2, rules="landing.scl@abcd1234")
    answer = why_answer("uav0", p.frame_id, GRASS, "why")
    doc = _doc(tr.proposal(p, source=a, answers={GRASS: answer}))
    assert "mission **safe** #2" in doc and "rules `landing.scl@abcd1234`" in doc
    assert "**DISCHARGED** hazard" in doc and "clearance **3.4 m** from r31, need 2.5 m" in doc
    assert "its own** after discharging" in doc  # P(hazard) as a region vs its own: what the gate read
    # The proof log says the same: a discharged proof is no warning.
    logs = [(x.text.as_arrow_array().to_pylist()[0], x.level.as_arrow_array().to_pylist()[0])
            for path, x in tr.proposal(p, source=a, answers={GRASS: answer}) if path == "uav0/proposal/proofs"]
    assert logs == [(f"hazard [discharged] {DISCHARGED.text} -- {DISCHARGED.how}", "INFO")]


def test_why_document_keeps_long_proofs_whole_and_falls_back_to_the_assessment():
    facts = [Fact(pred=f"a_very_long_predicate_name_{i}", args=[GRASS, PERSON], p=0.9) for i in range(8)]
    long = Proof(prob=0.7, rules=["r_hazard_with_a_long_name"], facts=facts)
    a = FRAME[Assessment]
    verdicts = [dataclasses.replace(v, hazard_proofs=[long]) if v.id == GRASS else v for v in a.verdicts]
    doc = _doc(tr.proposal(FRAME[Proposal], source=dataclasses.replace(a, verdicts=verdicts)))
    last = "a\\_very\\_long\\_predicate\\_name\\_7(r12, r31) 0.90"  # the 8th fact: nothing cut at 50 characters
    assert last in doc and "no why answer from the ranker yet" in doc
    assert "#### why here: r12 (grass)" in doc


def test_runners_up_get_a_why_not_section():
    a = FRAME[Assessment]
    from nsl_schemas.messages import Candidate

    p = dataclasses.replace(FRAME[Proposal], candidates=[*FRAME[Proposal].candidates,
                                                         Candidate(region_id=7, score=0.3, passed_gate=True,
                                                                   reasons=["score 0.30 = 0.25*safety 0.30"])])
    doc = _doc(tr.proposal(p, source=a, answers={7: why_answer("uav0", 5, 7, "why_not")}))
    assert "#### why not: r7 (roof)" in doc and "rejected (hazardous)" in doc


def test_thumbnail_mode_strides_images_and_draws_them_at_frame_scale():
    cfg = tr.TranslateConfig(thumbnail_width=16)
    img = np.zeros((48, 64, 3), np.uint8)
    (path, image), *_ = tr.camera_frame(dataclasses.replace(FRAME[CameraFrame], image=img), cfg)
    assert path == "uav0/camera/image"
    assert isinstance(image, rr.EncodedImage)  # a JPEG (Pillow is installed with the tests)
    (_, seg), *_ = tr.segmenter_labels(FRAME[SegmenterLabels], cfg)
    assert seg.format.as_arrow_array().to_pylist()[0]["width"] == 16  # 64 px -> 16 px
    # The overlays follow the thumbnail: frame px / 4.
    t = tr.Translator(cfg)
    t.translate(FRAME[Assessment])
    got = dict(t.translate(FRAME[Proposal]).entries)
    assert got["uav0/camera/touchdown"].positions.as_arrow_array().to_pylist() == [[6.0, 5.0]]  # (24, 20) / 4


def test_downlink_thumbnail_and_region_map_segmentation():
    thumb = FrameThumbnail(frame_id=5, stamp_ns=1, jpeg=TINY_JPEG, width=8, height=6, frame_width=64, frame_height=48)
    (path, enc), *_ = tr.frame_thumbnail(thumb)
    assert path == "uav0/camera/image" and isinstance(enc, rr.EncodedImage)
    g = FRAME[Assessment].graph
    rmap = np.zeros((12, 16), np.uint16)
    rmap[:, :8] = 1
    rmap[:, 8:] = 3
    got = dict(tr.region_segmentation(dataclasses.replace(g, region_map=rmap), scale=0.5))
    seg = got["uav0/camera/segmentation"]  # resampled to the shown image: 64 x 48 frame px * 0.5
    buf = np.frombuffer(bytes(seg.buffer.as_arrow_array().to_pylist()[0]), np.uint8).reshape(24, 32)
    assert buf[0, 0] == g.regions[0].cls and buf[0, 31] == g.regions[2].cls


def test_rule_set_and_mission_changes_are_marked():
    t = tr.Translator()
    a, p = FRAME[Assessment], FRAME[Proposal]
    t.translate(a)
    t.translate(dataclasses.replace(p, rules=a.rules, mission_seq=1))
    new = dataclasses.replace(a, frame_id=6, rules="landing.scl@ffff0000")
    events = [x.text.as_arrow_array().to_pylist()[0] for path, x in t.translate(new).entries if path == "uav0/events"]
    assert events == ["RULE SET CHANGED at frame 6: landing.scl#abc -> landing.scl@ffff0000"]
    logged = t.translate(dataclasses.replace(p, frame_id=6, rules=new.rules, mission="rescue", mission_seq=2))
    events = [x.text.as_arrow_array().to_pylist()[0] for path, x in logged.entries if path == "uav0/events"]
    assert events == ["mission rescue (seq 2) in force from frame 6, was safe (seq 1)"]
    assert "(**changed** at frame 6)" in _doc(logged.entries)


def test_a_digest_after_its_proposal_redraws_the_proposal():
    t = tr.Translator()
    t.translate(FRAME[Proposal])  # the downlink's order: proposal, then the digest's assessment
    paths = [path for path, _ in t.translate(FRAME[Assessment]).entries]
    assert "uav0/pssg/focus" in paths and "uav0/proposal/why" in paths and "uav0/camera/chosen" in paths
    assert "uav0/proposal/decision" not in paths  # the decision was logged once, with the proposal


@pytest.mark.parametrize(("hz", "times", "admitted"), [
    (2.0, [0.0, 0.1, 0.2, 0.5, 0.6, 1.1], [True, False, False, True, False, True]),
    (None, [0.0, 0.0, 0.0], [True, True, True]),  # no bound
    (0.0, [0.0, 0.0], [True, True]),
])
def test_rate_gate_streams(hz, times, admitted):
    gate = RateGate(hz)
    assert [gate.admit_stream("uav0", "image", t) for t in times] == admitted
    assert sum(gate.thinned.values()) == admitted.count(False)


def test_rate_gate_decides_once_per_frame_and_per_vehicle():
    gate = RateGate(2.0)
    assert gate.admit_frame("uav0", 1, 0.0) and gate.admit_frame("uav1", 1, 0.0)  # vehicles apart
    assert not gate.admit_frame("uav0", 2, 0.1)
    assert gate.admit_frame("uav0", 1, 0.2)  # a later message of an admitted frame follows it
    assert not gate.admit_frame("uav0", 2, 0.9)  # and of a held-back frame stays held back
    assert gate.admit_frame("uav0", 3, 0.6)
    with pytest.raises(ValueError, match="max_hz"):
        RateGate(-1.0)


def test_focus_verdicts_only_for_chosen_and_runners_up():
    a = FRAME[Assessment]
    entries = tr.proposal(FRAME[Proposal], source=a)
    series = sorted(path for path, _ in entries if path.startswith("uav0/verdicts/"))
    assert series == ["uav0/verdicts/r12"]  # not the person, not the roof
    assert focus_of(FRAME[Proposal], a).chosen == GRASS
    # RegionVerdict import kept for the table of kinds
    assert isinstance(a.verdicts[0], RegionVerdict)
