"""Ranker core on scripted PSSG / Assessment sequences (no perception, no reasoner)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nsl_ranker import ConfigError, Ranker, RankerConfig
from nsl_ranker.geometry import bearing, ground_offset, nadir_px
from nsl_schemas import decode, encode
from nsl_schemas.messages import Attitude, Fact, Intrinsics, Mission, Proof


def feed(ranker: Ranker, frames):
    proposal = None
    for a in frames:
        proposal = ranker.update(a)
    return proposal


def two_fields(kit):
    """A big grass field (id 10) and a smaller paved pad (id 20) in vegetation: 10 is the better site."""
    return [
        kit.background(),
        kit.Spec(id=10, cls="grass", rect=(20, 30, 140, 210)),
        kit.Spec(id=20, cls="paved_area", rect=(200, 60, 270, 130), safe=0.8),
    ]


def three_sites(kit):
    """Built so that each mission has its own best site (see the test for the arithmetic).

    field 10: large grass at the left edge (safe: biggest, clearest)
    pad   20: small paved square at the mission centre (emergency)
    yard  30: small dirt square next to the rescue target, a person (id 40)
    """
    return [
        kit.background(),
        kit.Spec(id=10, cls="grass", rect=(0, 0, 130, 240)),
        kit.Spec(id=20, cls="paved_area", rect=(200, 20, 260, 80)),
        kit.Spec(id=30, cls="dirt", rect=(200, 160, 260, 220)),
        kit.Spec(id=40, cls="person", rect=(280, 185, 290, 195), hazard=0.95, safe=0.02, landable=0.02),
    ]


PAD_CENTRE = (230.0, 50.0)
PERSON = (285.0, 190.0)


# -- single frame basics ------------------------------------------------------------------------


def test_clear_field_is_proposed_with_bearing_and_offset(kit):
    a = kit.assessment(two_fields(kit))
    p = Ranker().update(a)
    assert p.status == "ok" and p.region_id == 10
    x, y = p.touchdown_px
    assert kit.region_mask(a, 10)[int(y), int(x)]
    # Near the middle of the 120 x 180 px field: 6 m to its nearest edge, less the 0.25 m
    # tolerance within which the point nearest the nadir is preferred.
    assert 5.7 <= p.clearance_m <= 6.0
    assert p.angle_x == pytest.approx(math.atan2(x - 160, 200.0))
    assert p.angle_y == pytest.approx(math.atan2(y - 120, 200.0))
    fwd, right = p.offset_m
    assert right == pytest.approx((x - 160) * 0.1, abs=1e-6) and fwd == pytest.approx(-(y - 120) * 0.1, abs=1e-6)
    assert p.distance_m == pytest.approx(math.sqrt(20**2 + fwd**2 + right**2))
    assert p.size_rad[0] == pytest.approx(2 * math.atan2(p.clearance_m / 0.1, 200.0))
    assert p.reasons[0].startswith("mission safe: region 10 (grass) chosen")
    assert any("validated over 1 of 5" in r for r in p.reasons)
    assert p.candidates[0].region_id == 10 and p.candidates[0].passed_gate


def test_proposal_survives_the_wire(kit):
    p = Ranker().update(kit.assessment(two_fields(kit)))
    q = decode(encode(p))
    assert q.status == p.status and q.region_id == p.region_id and q.reasons == p.reasons
    assert tuple(q.touchdown_px) == pytest.approx(p.touchdown_px)


def test_offset_is_none_without_altitude(kit):
    p = Ranker().update(kit.assessment(two_fields(kit), altitude=None))
    assert p.status == "ok" and p.offset_m is None and p.distance_m is None and p.angle_x is not None


def test_safe_proofs_are_quoted_in_the_reasons(kit):
    specs = two_fields(kit)
    proof = Proof(prob=0.87, rules=["r_safe_surface", "r_flat"],
                  facts=[Fact(pred="grass", args=[10], p=0.95), Fact(pred="near_to", args=[10, 1], p=0.2, negated=True)])
    specs[1].safe_proofs = [proof]
    p = Ranker().update(kit.assessment(specs))
    why = [r for r in p.reasons if r.startswith("why safe")]
    assert why == ["why safe: safe(10) 0.87 via r_safe_surface <- r_flat: grass(10) 0.95, not near_to(10, 1) 0.80"]


# -- Eq. 1: the multi-frame gate ---------------------------------------------------------------


def test_region_hazardous_in_one_window_frame_is_rejected(kit):
    frames = []
    for f in range(5):
        specs = two_fields(kit)
        if f == 1:
            specs[1].hazard = 0.8  # e.g. a person crossed the field in frame 1 only
        frames.append(kit.assessment(specs, frame=f))
    r = Ranker()
    p = feed(r, frames)
    assert p.status == "ok" and p.region_id == 20
    field = next(c for c in p.candidates if c.region_id == 10)
    assert not field.passed_gate and field.score == 0.0
    assert any("P(hazard) 0.80 >= 0.30 in frame 1" in s for s in field.reasons)
    # Once frame 1 has left the 5-frame window the field is back; the point committed on 20 is held
    # (no score displaces it by default), unless a hold margin lets a clearly better site win.
    later = [kit.assessment(two_fields(kit), frame=f) for f in range(5, 7)]
    p = feed(r, later)
    assert next(c for c in p.candidates if c.region_id == 10).passed_gate
    assert p.region_id == 20 and any("is held on the ground" in s for s in p.reasons)
    cfg = RankerConfig.default()
    r = Ranker(dataclasses.replace(cfg, proposal=dataclasses.replace(cfg.proposal, hold_margin=0.1)))
    feed(r, frames)
    p = feed(r, later)
    assert p.region_id == 10 and any("was given up: another site scores" in s for s in p.reasons)


def test_hazard_threshold_is_the_missions(kit):
    frames = []
    for f in range(5):
        specs = two_fields(kit)
        specs[1].hazard = 0.4 if f == 2 else 0.05
        frames.append(kit.assessment(specs, frame=f))
    assert feed(Ranker(mission="safe"), frames).region_id == 20  # 0.4 >= 0.30
    r = Ranker(mission=Mission(mode="emergency", target_px=(80.0, 120.0)))
    assert feed(r, frames).region_id == 10  # 0.4 < 0.45


def jitter_frames(kit, dx_of_frame):
    """Field 10 and pad 20 plus three small static markers, so the camera's own motion is measurable."""
    frames = []
    for f in range(5):
        specs = two_fields(kit) + [
            kit.Spec(id=50 + i, cls="gravel", rect=(x, 215, x + 10, 225), safe=0.5) for i, x in enumerate((40, 160, 280))
        ]
        specs[1] = specs[1].moved(dx=dx_of_frame(f))
        frames.append(kit.assessment(specs, frame=f))
    return frames


def test_jittering_region_is_rejected(kit):
    # The field's centroid swings 6 m back and forth; its equivalent diameter is ~16.6 m, so the
    # bound is 0.25 * 16.6 + 0.02 * 20 = 4.5 m.
    p = feed(Ranker(), jitter_frames(kit, lambda f: 60 * (f % 2)))
    assert p.status == "ok" and p.region_id == 20
    field = next(c for c in p.candidates if c.region_id == 10)
    assert not field.passed_gate
    assert any("centroid moved 6.0 m" in s for s in field.reasons)


def test_small_motion_is_not_jitter(kit):
    p = feed(Ranker(), jitter_frames(kit, lambda f: 10 * (f % 2)))  # 1 m: tracking noise
    assert p.region_id == 10


def test_camera_motion_is_not_jitter(kit):
    """Every region slides 4 m per frame (the drone drifts): the median shift is removed."""
    frames = []
    for f in range(5):
        specs = [kit.background()] + [
            s.moved(dx=-40 * f) for s in (
                kit.Spec(id=10, cls="grass", rect=(200, 60, 290, 180)),
                kit.Spec(id=50, cls="gravel", rect=(200, 10, 215, 25), safe=0.5),
                kit.Spec(id=51, cls="gravel", rect=(240, 210, 255, 225), safe=0.5),
                kit.Spec(id=52, cls="gravel", rect=(290, 210, 305, 225), safe=0.5),
            )
        ]
        frames.append(kit.assessment(specs, frame=f))
    p = feed(Ranker(), frames)
    assert p.status == "ok" and p.region_id == 10
    # Without ego-motion compensation the same sequence is jitter.
    cfg = RankerConfig.from_dict({**_raw_default(), "jitter": {**_raw_default()["jitter"], "ego_motion": False}})
    p = feed(Ranker(cfg), frames)
    assert p.status == "no_safe_site" and "jitter" in " ".join(p.reasons)


def test_area_jitter_is_rejected(kit):
    frames = []
    for f in range(5):
        specs = two_fields(kit)
        if f == 3:
            specs[1].rect = (20, 30, 140, 100)  # the field shrinks to a third for one frame
        frames.append(kit.assessment(specs, frame=f))
    p = feed(Ranker(), frames)
    assert p.region_id == 20
    field = next(c for c in p.candidates if c.region_id == 10)
    assert any("area changed" in s for s in field.reasons)


def test_region_must_be_tracked_across_the_window(kit):
    frames = []
    for f in range(5):
        specs = two_fields(kit)
        if f < 3:
            specs = specs[:2]  # the pad only appears in the last two frames
            specs[1].hazard = 0.5  # and the field is unusable
        frames.append(kit.assessment(specs, frame=f))
    p = feed(Ranker(), frames)
    assert p.status == "no_safe_site"
    assert any("region 20 (paved_area): tracked in 2 of 5 window frames (need 3)" in s for s in p.reasons)


def test_frame_gap_restarts_the_window(kit):
    r = Ranker()
    bad = two_fields(kit)
    bad[1].hazard = 0.9
    r.update(kit.assessment(bad, frame=0))
    late = kit.assessment(two_fields(kit), frame=100)  # 20 s later
    p = r.update(late)
    assert p.region_id == 10 and any("window restarted" in s for s in p.reasons)


def test_hysteresis_keeps_the_previous_choice(kit):
    def frame(f, safe_a, safe_b):
        return kit.assessment([
            kit.background(),
            kit.Spec(id=10, cls="grass", rect=(20, 60, 100, 180), safe=safe_a),
            kit.Spec(id=20, cls="grass", rect=(220, 60, 300, 180), safe=safe_b),
        ], frame=f)

    r = Ranker()
    assert r.update(frame(0, 0.95, 0.85)).region_id == 10
    # Region 20 becomes marginally better: not worth a change of target.
    assert r.update(frame(1, 0.85, 0.90)).region_id == 10
    r.reset()
    assert r.update(frame(2, 0.85, 0.90)).region_id == 20


# -- Eq. 2: missions ------------------------------------------------------------------------------


def test_three_missions_choose_three_sites(kit):
    a = kit.assessment(three_sites(kit))
    choice = {}
    for mission in (Mission(mode="safe"), Mission(mode="emergency", target_px=PAD_CENTRE),
                    Mission(mode="rescue", target_px=PERSON)):
        p = Ranker(mission=mission).update(a)
        assert p.status == "ok" and p.mission == mission.mode
        choice[mission.mode] = p.region_id
        assert kit.region_mask(a, p.region_id)[int(p.touchdown_px[1]), int(p.touchdown_px[0])]
    assert choice == {"safe": 10, "emergency": 20, "rescue": 30}


def test_emergency_touchdown_moves_towards_the_centre(kit):
    """With the clearance capped at 3 m, the emergency touchdown in the field goes to its right edge."""
    specs = three_sites(kit)[:2]
    a = kit.assessment(specs)
    safe = Ranker().update(a)
    emerg = Ranker(mission=Mission(mode="emergency", target_px=(300.0, 120.0))).update(a)
    assert emerg.region_id == safe.region_id == 10
    assert emerg.touchdown_px[0] > safe.touchdown_px[0] + 20
    assert emerg.clearance_m >= 3.0 - 0.25 - 0.05


def test_mission_changes_at_runtime_keeping_the_window(kit):
    r = Ranker()
    frames = [kit.assessment(three_sites(kit), frame=f) for f in range(5)]
    assert feed(r, frames[:3]).region_id == 10
    r.set_mission(Mission(mode="emergency", target_px=PAD_CENTRE))
    p = r.update(frames[3])
    assert p.region_id == 20 and p.mission == "emergency"
    assert any("validated over 4 of 5" in s for s in p.reasons)  # the window was kept
    r.set_mission("safe")
    assert r.update(frames[4]).region_id == 10


def test_mission_weight_overrides(kit):
    a = kit.assessment(three_sites(kit))
    # Emergency at the pad, but only area counts: the field, by far the largest, wins.
    assert Ranker(mission=Mission(mode="emergency", target_px=PAD_CENTRE)).update(a).region_id == 20
    only_area = {"area": 1, "clearance": 0, "safety": 0, "centre": 0, "manoeuvre": 0}
    r = Ranker(mission=Mission(mode="emergency", target_px=PAD_CENTRE, weights=only_area))
    assert r.update(a).region_id == 10
    with pytest.raises(ConfigError, match="unknown weight 'speed'"):
        Ranker(mission=Mission(mode="safe", weights={"speed": 1.0}))


def rescue_footprint(kit, a, target, radius_m=2.0):
    from nsl_ranker.geometry import disk_mask

    fp = disk_mask(a.graph.region_map.shape, target, radius_m / kit.GSD)
    tx, ty = int(target[0]), int(target[1])
    idx = int(a.graph.region_map[ty, tx])
    if idx and a.graph.regions[idx - 1].cls not in (1, 2, 3, 4):
        fp |= a.graph.region_map == idx
    return fp


def test_rescue_touchdown_keeps_off_the_footprint(kit):
    a = kit.assessment(three_sites(kit))
    r = Ranker(mission=Mission(mode="rescue", target_px=PERSON))
    p = r.update(a)
    fp = rescue_footprint(kit, a, PERSON)
    assert r.last.footprint is not None and np.array_equal(r.last.footprint, fp)
    x, y = p.touchdown_px
    ys, xs = np.nonzero(fp)
    gap_m = np.sqrt((xs - x) ** 2 + (ys - y) ** 2).min() * kit.GSD
    # The touchdown disk and the 1 m standoff stay off the footprint.
    assert gap_m >= p.clearance_m + 1.0 - 0.15


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(tx=st.integers(5, 315), ty=st.integers(5, 235))
def test_rescue_choice_never_overlaps_the_target(kit, tx, ty):
    """Wherever the target is (on grass, on the pad, on the person...), the touchdown disk misses it."""
    a = kit.assessment(three_sites(kit))
    r = Ranker(mission=Mission(mode="rescue", target_px=(float(tx), float(ty))))
    p = r.update(a)
    fp = r.last.footprint
    assert fp[ty, tx]
    if p.status == "ok":
        x, y = p.touchdown_px
        ys, xs = np.nonzero(fp)
        assert np.sqrt((xs - x) ** 2 + (ys - y) ** 2).min() * kit.GSD >= p.clearance_m + 0.85
    else:
        assert p.reasons[0].startswith("no safe site")


def test_rescue_footprint_mask_from_the_caller(kit):
    """A target footprint given as a mask (e.g. the simulator's) covers the whole pad."""
    a = kit.assessment(three_sites(kit))
    mask = kit.region_mask(a, 20)
    r = Ranker()
    r.set_mission(Mission(mode="rescue", target_px=PAD_CENTRE), footprint=mask)
    p = r.update(a)
    assert p.region_id != 20
    pad = next(c for c in p.candidates if c.region_id == 20)
    assert any("rescue target footprint" in s for s in pad.reasons)


def test_rescue_without_target_says_so(kit):
    p = Ranker(mission="rescue").update(kit.assessment(three_sites(kit)))
    assert p.status == "ok" and any("rescue target unknown" in s for s in p.reasons)


# -- no safe site ----------------------------------------------------------------------------------


def test_no_safe_site_when_everything_is_hazardous(kit):
    specs = two_fields(kit)
    for s in specs:
        s.hazard = 0.7
    specs[1].hazard_proofs = [Proof(prob=0.7, rules=["r_hazard_unstable"],
                                    facts=[Fact(pred="is_stable_surface", args=[10], p=0.3, negated=True)])]
    p = Ranker().update(kit.assessment(specs))
    assert p.status == "no_safe_site" and p.region_id is None and p.touchdown_px is None
    assert p.reasons[0] == "no safe site under mission safe: all 3 regions rejected: 3 hazardous in a window frame"
    assert any("why hazardous: hazard(10) 0.70 via r_hazard_unstable: not is_stable_surface(10) 0.70" in s
               for s in p.reasons)
    assert all(not c.passed_gate for c in p.candidates)


def test_no_safe_site_when_everything_jitters(kit):
    # Three 6 m squares each swinging 4 m in its own direction (120 degrees apart) every other
    # frame: no common camera motion explains it, and each bound is 0.25 * 6.8 + 0.4 = 2.1 m.
    frames = []
    for f in range(5):
        specs = [kit.background()]
        for i, x in enumerate((20, 130, 240)):
            ang = math.radians(120 * i)
            d = 40 * (f % 2)
            specs.append(kit.Spec(id=10 + i, cls="grass", rect=(x, 80, x + 60, 140))
                         .moved(dx=round(d * math.cos(ang)), dy=round(d * math.sin(ang))))
        frames.append(kit.assessment(specs, frame=f))
    p = feed(Ranker(), frames)
    assert p.status == "no_safe_site"
    assert "jittering" in p.reasons[0]


def test_no_safe_site_when_nothing_is_large_enough(kit):
    specs = [kit.background()] + [
        kit.Spec(id=10 + i, cls="grass", rect=(x, 100, x + 30, 130)) for i, x in enumerate((20, 100))
    ] + [
        # A 5 m square would hold the 2 m disk, but a person stands in its middle.
        kit.Spec(id=20, cls="grass", rect=(240, 100, 290, 150)),
        kit.Spec(id=21, cls="person", rect=(260, 120, 270, 130), hazard=0.95, safe=0.02, landable=0.02),
    ]
    p = Ranker().update(kit.assessment(specs))
    assert p.status == "no_safe_site"
    assert p.reasons[0].endswith("2 hazardous in a window frame, 3 too small for the touchdown disk")
    assert "region 10 (grass): largest clear disk 1.5 m < 2.0 m" in p.reasons
    assert any(s.startswith("region 20 (grass): largest clear disk 0.") and "< 2.0 m (keeping 1.0 m more from moving"
               in s for s in p.reasons)


def test_no_safe_site_on_an_empty_graph(kit):
    a = kit.assessment([kit.background()])
    a.graph.regions.clear()
    a.verdicts.clear()
    a.graph.region_map[:] = 0
    p = Ranker().update(a)
    assert p.status == "no_safe_site" and p.reasons[0] == "no safe site under mission safe: the scene graph has no regions"


def test_region_without_verdict_is_never_chosen(kit):
    a = kit.assessment(two_fields(kit))
    a.verdicts = [v for v in a.verdicts if v.id != 10]
    p = Ranker().update(a)
    assert p.region_id == 20
    assert any("no verdict from the reasoner" in s for c in p.candidates if c.region_id == 10 for s in c.reasons)


# -- geometry ------------------------------------------------------------------------------------


INTR = Intrinsics(fx=400.0, fy=400.0, cx=320.0, cy=240.0, width=640, height=480)


def test_ground_offset_level():
    assert bearing(320.0, 240.0, INTR) == (0.0, 0.0)
    (fwd, right), dist = ground_offset(320.0 + 40, 240.0 - 80, INTR, 10.0)
    assert (fwd, right) == pytest.approx((2.0, 1.0)) and dist == pytest.approx(math.sqrt(100 + 5))


def test_nadir_moves_with_attitude():
    # Nose up 5 degrees: the camera looks slightly forward, so the point below is lower in the image.
    x, y = nadir_px(INTR, Attitude(pitch=math.radians(5)))
    assert x == pytest.approx(320.0) and y == pytest.approx(240 + 400 * math.tan(math.radians(5)))
    x, y = nadir_px(INTR, Attitude(roll=math.radians(5)))  # right wing down: nadir to the right
    assert x == pytest.approx(320 + 400 * math.tan(math.radians(5))) and y == pytest.approx(240.0)
    # The nadir pixel projects to zero ground offset.
    att = Attitude(roll=0.05, pitch=-0.08)
    (fwd, right), dist = ground_offset(*nadir_px(INTR, att), INTR, 10.0, att)
    assert fwd == pytest.approx(0, abs=1e-9) and right == pytest.approx(0, abs=1e-9) and dist == pytest.approx(10)


# -- config ---------------------------------------------------------------------------------------


def _raw_default():
    import yaml
    from nsl_ranker import default_config_path

    return yaml.safe_load(default_config_path().read_text())


def test_user_config_merges_over_the_defaults(tmp_path, kit):
    path = tmp_path / "m.yaml"
    path.write_text("window:\n  frames: 3\nmissions:\n  safe:\n    min_clearance_m: 7.0\n")
    cfg = RankerConfig.load(path)
    assert cfg.window.frames == 3 and cfg.missions["safe"].min_clearance_m == 7.0
    assert cfg.missions["safe"].weights == RankerConfig.default().missions["safe"].weights
    p = Ranker(cfg).update(kit.assessment(two_fields(kit)))
    assert p.status == "no_safe_site" and "too small" in p.reasons[0]


@pytest.mark.parametrize("text, match", [
    ("window:\n  frames: 0\n", "window.frames = 0 must be >= 1"),
    ("missions:\n  safe:\n    hazard_threshold: 1.5\n", r"missions.safe.hazard_threshold = 1.5 is outside"),
    ("missions:\n  safe:\n    weights: {speed: 1}\n", "missions.safe.weights.speed: unknown feature"),
    ("missions:\n  fly: {}\n", "unknown mission 'fly'"),
    ("jitter:\n  ego_motion: maybe\n", "jitter.ego_motion must be true or false"),
    ("[1, 2", "not valid YAML"),
    ("- 1\n", "top level must be a mapping"),
])
def test_bad_config_names_file_and_key(tmp_path, text, match):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match) as info:
        RankerConfig.load(path)
    assert "bad.yaml" in str(info.value)


def test_missing_config_file():
    with pytest.raises(ConfigError, match="cannot read mission config"):
        RankerConfig.load("/nonexistent/m.yaml")


# -- localised hazards -----------------------------------------------------------------------------


def near_person_scene(kit, *, own: float = 0.0):
    """A 12 x 18 m grass field (id 10) with a person (id 40) standing just outside its right edge.

    The reasoner blames the whole field for the person (r_hazard_near_person, P 0.8); with `own`
    > 0 the field also has a hazard of its own (not smooth).
    """
    near = Proof(prob=0.8, rules=["r_hazard_near_person"],
                 facts=[Fact(pred="person", args=[40], p=0.85), Fact(pred="near_to", args=[10, 40], p=0.95)])
    rough = Proof(prob=own, rules=["r_hazard_rough"],
                  facts=[Fact(pred="is_smooth_surface", args=[10], p=1 - own, negated=True)])
    proofs = [near] + ([rough] if own else [])
    hazard = 1 - (1 - 0.85 * 0.95) * (1 - own)
    return [
        kit.background(),
        kit.Spec(id=10, cls="grass", rect=(20, 30, 140, 210), hazard=hazard, safe=1 - hazard, hazard_proofs=proofs),
        kit.Spec(id=40, cls="person", rect=(140, 110, 150, 120), hazard=0.99, safe=0.0, landable=0.02),
    ]


def test_proximity_hazard_is_checked_at_pixel_level(kit):
    a = kit.assessment(near_person_scene(kit))
    r = Ranker()
    p = r.update(a)
    assert p.status == "ok" and p.region_id == 10
    x, y = p.touchdown_px
    person = kit.region_mask(a, 40)
    ys, xs = np.nonzero(person)
    gap_m = np.sqrt((xs - x) ** 2 + (ys - y) ** 2).min() * kit.GSD
    assert gap_m >= 2.0 + 1.0  # min_clearance_m + moving_margin_m from a person
    assert any(s.startswith("region-level hazards checked at pixel level instead") and "r_hazard_near_person (person 40)" in s
               for s in p.reasons)
    # The same scene gated on the region's P(hazard) as is: rejected.
    raw = _raw_default()
    strict = RankerConfig.from_dict({**raw, "hazard": {**raw["hazard"], "scope": "region"}})
    q = Ranker(strict).update(a)
    assert q.status == "no_safe_site" and "P(hazard) 0.81 >= 0.30" in " ".join(q.reasons)


def test_a_regions_own_hazard_still_rejects_it(kit):
    p = Ranker().update(kit.assessment(near_person_scene(kit, own=0.4)))
    assert p.status == "no_safe_site"
    assert any("region 10 (grass): own P(hazard) 0.40 >= 0.30 in frame 0 (0.88 with the proximity hazards" in s for s in p.reasons), p.reasons


def test_proof_probability_is_the_exact_dnf():
    from nsl_ranker.hazard import dnf_probability

    a = Fact(pred="person", args=[4], p=0.5)
    b = Fact(pred="near_to", args=[1, 4], p=0.8)
    c = Fact(pred="dog", args=[4], p=0.3)
    rough = Fact(pred="is_smooth_surface", args=[1], p=0.6, negated=True)
    p1 = Proof(prob=0.4, rules=["r1"], facts=[a, b])
    p2 = Proof(prob=0.24, rules=["r2"], facts=[c, b])
    p3 = Proof(prob=0.4, rules=["r3"], facts=[rough])
    assert dnf_probability([]) == 0.0
    assert dnf_probability([p1]) == pytest.approx(0.4)
    # person(4) and dog(4) are one exclusive set: the two proofs never hold together.
    assert dnf_probability([p1, p2]) == pytest.approx(0.4 + 0.24)
    assert dnf_probability([p1, p3]) == pytest.approx(1 - (1 - 0.4) * (1 - 0.4))
    neg = Proof(prob=0.5, rules=["r4"], facts=[Fact(pred="person", args=[4], p=0.5, negated=True)])
    assert dnf_probability([p1, neg]) == pytest.approx(0.4 + 0.5)  # contradictory: disjoint


# -- clearance across tiles, touchdown stability ----------------------------------------------------


def test_clearance_reaches_across_tiles_that_passed(kit):
    """One 16 x 18 m field cut into two PSSG tiles: the disk may straddle the tile boundary."""
    specs = [
        kit.background(),
        kit.Spec(id=10, cls="grass", rect=(20, 30, 100, 210)),
        kit.Spec(id=11, cls="grass", rect=(100, 30, 180, 210)),
    ]
    p = Ranker().update(kit.assessment(specs))
    assert p.status == "ok" and p.clearance_m >= 7.7  # half the 16 m width, less the tolerance
    raw = _raw_default()
    per_region = RankerConfig.from_dict({**raw, "clearance": {**raw["clearance"], "across_regions": False}})
    q = Ranker(per_region).update(kit.assessment(specs))
    assert q.clearance_m <= 4.0
    # A neighbour that fails the gate is an obstacle again.
    specs[2].hazard = 0.9
    p = Ranker().update(kit.assessment(specs))
    assert p.region_id == 10 and p.clearance_m <= 4.0


def test_touchdown_stays_put_on_the_ground_while_the_camera_drifts(kit):
    """A long strip has a whole ridge of equally good points; the chosen one must not slide with the view."""
    r = Ranker()
    world_x = []
    for f in range(5):
        dx = -10 * f  # the camera drifts right: the scene slides left in the image
        specs = [kit.background()] + [s.moved(dx=dx) for s in (
            kit.Spec(id=10, cls="grass", rect=(40, 90, 300, 150)),
            kit.Spec(id=50, cls="gravel", rect=(60, 20, 75, 35), safe=0.5),
            kit.Spec(id=51, cls="gravel", rect=(160, 20, 175, 35), safe=0.5),
            kit.Spec(id=52, cls="gravel", rect=(260, 20, 275, 35), safe=0.5),
        )]
        p = r.update(kit.assessment(specs, frame=f))
        assert p.region_id == 10
        world_x.append(p.touchdown_px[0] - dx)
    assert max(world_x) - min(world_x) <= 2.0, world_x


# -- the touchdown point held on the ground -------------------------------------------------------


def _field_specs(kit, f: int, step_px: int):
    return [kit.background()] + [s.moved(dx=-step_px * f) for s in (
        kit.Spec(id=10, cls="grass", rect=(-2000, 20, 2000, 240)),
        kit.Spec(id=50, cls="gravel", rect=(150, 2, 165, 17), safe=0.5),
        kit.Spec(id=51, cls="gravel", rect=(190, 2, 205, 17), safe=0.5),
        kit.Spec(id=52, cls="gravel", rect=(220, 2, 235, 17), safe=0.5),
        kit.Spec(id=53, cls="gravel", rect=(300, 2, 315, 17), safe=0.5),
        kit.Spec(id=54, cls="gravel", rect=(340, 2, 355, 17), safe=0.5),
    )]


def _sliding_field(kit, frames: int = 8, step_px: int = 10):
    """A grass field wider than a 240 x 240 view below a strip of gravel landmarks; the ground slides
    `step_px` left per frame (the camera moves right). Its largest clear disk is where the view's
    edges are furthest: a point fixed in the image, not on the ground."""
    return [kit.assessment(_field_specs(kit, f, step_px), frame=f, size=(240, 240)) for f in range(frames)]


def _ground_x(frames, ranker: Ranker, step_px: int = 10) -> list[float]:
    """The touchdown's ground x (px of frame 0) per frame."""
    xs = []
    for f, a in enumerate(frames):
        p = ranker.update(a)
        assert p.status == "ok" and p.region_id == 10, p.reasons
        xs.append(p.touchdown_px[0] + step_px * f)
    return xs


def _holding(on: bool) -> RankerConfig:
    raw = _raw_default()
    return RankerConfig.from_dict({**raw, "proposal": {**raw["proposal"], "hold_site": on}})


def test_committed_touchdown_stays_on_the_ground_once_the_window_is_full(kit):
    frames = _sliding_field(kit)
    held = _ground_x(frames, Ranker(_holding(True)))
    free = _ground_x(frames, Ranker(_holding(False)))
    assert held[:5] == free[:5]  # a window of 5 frames: nothing is committed before the fifth
    assert max(held[4:]) - min(held[4:]) <= 1.0, held  # then the point stays where it was on the ground
    assert free[7] - free[4] > 10, free  # re-chosen every frame, it rides with the view
    p = feed(Ranker(_holding(True)), frames[:6])
    assert any("chosen in frame 4 is held on the ground" in r for r in p.reasons), p.reasons
    assert not any("held on the ground" in r for r in feed(Ranker(_holding(True)), frames[:5]).reasons)


def test_committed_touchdown_is_dropped_when_a_hazard_comes_near(kit):
    r = Ranker(_holding(True))
    frames = _sliding_field(kit, frames=6)
    p = feed(r, frames[:5])
    x0, y0 = p.touchdown_px
    # in the next frame (slid 10 px) a person stands 1.5 m from the committed point: the 2 m disk breaks
    px, py = int(x0 - 10 + 15), int(y0)
    specs = _field_specs(kit, 5, 10) + [kit.Spec(id=40, cls="person", rect=(px, py - 3, px + 6, py + 3), hazard=0.95,
                                                 safe=0.02, landable=0.02)]
    p = r.update(kit.assessment(specs, frame=5, size=(240, 240)))
    assert p.status == "ok" and p.region_id == 10
    assert not any("held on the ground" in t for t in p.reasons), p.reasons
    assert math.dist(p.touchdown_px, (px + 3, py)) * kit.GSD >= 2.0 + 1.0  # the disk and the moving margin


def _committed(kit, **proposal) -> tuple[Ranker, tuple[float, float]]:
    """A ranker that committed a point on the sliding field in frame 4, and that point (px of frame 4)."""
    raw = _raw_default()
    r = Ranker(RankerConfig.from_dict({**raw, "proposal": {**raw["proposal"], "hold_site": True, **proposal}}))
    p = feed(r, _sliding_field(kit, frames=5))
    return r, p.touchdown_px


def test_held_point_stands_when_its_surface_comes_back_under_a_new_region_id(kit):
    # The descending camera re-segments the field: id 10 becomes 11, which the gate has not
    # tracked across the window. The surface under the point passed before: it is held.
    r, (x4, y4) = _committed(kit)
    for f in (5, 6):
        specs = [s if s.id != 10 else s.moved(id=11) for s in _field_specs(kit, f, 10)]
        p = r.update(kit.assessment(specs, frame=f, size=(240, 240)))
        assert p.status == "ok" and p.region_id == 11, p.reasons
        assert any("is held on the ground" in t for t in p.reasons), p.reasons
        assert any("region 11 alone would fail (unvalidated)" in t for t in p.reasons), p.reasons
        assert abs(p.touchdown_px[0] + 10 * (f - 4) - x4) <= 1.0 and abs(p.touchdown_px[1] - y4) <= 1.0


def test_held_point_moves_on_its_surface_to_keep_the_disk_and_no_further(kit):
    # A rock appears 1.6 m from the committed point: the 2 m disk breaks there. Within 1 m
    # (hold_shift_m) a point with the disk clear exists: the point moves there and is still held.
    def rock_frame(r):
        x, y = x4 - 10, y4  # the committed point in frame 5 (the ground slid 10 px)
        rx = int(round(x + 16))
        specs = _field_specs(kit, 5, 10) + [kit.Spec(id=60, cls="rocks", rect=(rx, int(y) - 2, rx + 4, int(y) + 2),
                                                     hazard=0.9, safe=0.05, landable=0.05)]
        return r.update(kit.assessment(specs, frame=5, size=(240, 240))), (x, y)

    r, (x4, y4) = _committed(kit)
    p, (x, y) = rock_frame(r)
    assert p.status == "ok" and any("is held on the ground" in t for t in p.reasons), p.reasons
    moved = math.dist(p.touchdown_px, (x, y)) * kit.GSD
    assert 0.3 <= moved <= 1.0 + 1e-6, moved
    r, (x4, y4) = _committed(kit, hold_shift_m=0.0)
    p, _ = rock_frame(r)
    assert not any("is held on the ground" in t for t in p.reasons), p.reasons
    given_up = [t for t in p.reasons if "chosen in frame 4 was given up" in t]
    assert given_up and "clearance" in given_up[0] and "no point within 0.0 m has it" in given_up[0], p.reasons


def test_held_point_out_of_view_is_still_proposed_for_hold_unseen_s(kit):
    # The vehicle tilts or drifts so that the committed point leaves the image: for hold_unseen_s
    # (2 s here) the proposal still steers to it (its bearing from this frame's pose, off the
    # image); after that it is given up.
    raw = _raw_default()
    r = Ranker(RankerConfig.from_dict({**raw, "proposal": {**raw["proposal"], "hold_unseen_s": 2.0}}))
    for f in range(5):  # the ground slides 10 px = 1 m per frame: the camera moves 1 m east
        p = r.update(kit.assessment(_field_specs(kit, f, 10), frame=f, size=(240, 240), position=(0.0, 1.0 * f),
                                     attitude=kit.LEVEL))
    x4, y4 = p.touchdown_px
    jump = 30  # m east: the point is 300 px left of where it was, off the 240 px image
    p = r.update(kit.assessment(_field_specs(kit, 4 + jump, 10), frame=5, size=(240, 240), position=(0.0, 4.0 + jump),
                                     attitude=kit.LEVEL))
    assert p.status == "ok" and p.touchdown_px[0] < 0, p
    assert p.touchdown_px == pytest.approx((x4 - 10 * jump, y4), abs=1.0)
    assert p.angle_x < 0 and any("held on the ground out of view" in t for t in p.reasons), p.reasons
    # frames come every 0.2 s: until 2 s after it last stood (frame 4) it is proposed, then given up
    for f in range(6, 16):
        p = r.update(kit.assessment(_field_specs(kit, 4 + jump, 10), frame=f, size=(240, 240),
                                    position=(0.0, 4.0 + jump), attitude=kit.LEVEL))
        if f <= 14:
            assert any("held on the ground out of view" in t for t in p.reasons), (f, p.reasons)
    assert any("was given up: it last stood 2.2 s ago and is out of view" in t for t in p.reasons), p.reasons
    assert p.status != "ok" or 0 <= p.touchdown_px[0] < 240


def test_held_point_just_out_of_view_is_given_up_when_its_disk_in_the_image_is_not_clear(kit):
    # The point is 0.2 m past the left edge; rocks at the edge lie 0.2-0.8 m from it: not proposed.
    r = Ranker(_holding(True))
    for f in range(5):
        p = r.update(kit.assessment(_field_specs(kit, f, 10), frame=f, size=(240, 240), position=(0.0, 1.0 * f),
                                    attitude=kit.LEVEL))
    x4, y4 = p.touchdown_px
    east = 4.0 + (x4 + 2.0) / 10  # the point lands at x = -2 px
    shift = int(round(east * 10))
    y = int(y4)
    for rocks in (False, True):
        specs = _field_specs(kit, shift, 1) + ([kit.Spec(id=60, cls="rocks", rect=(0, y - 3, 6, y + 3), hazard=0.9,
                                                         safe=0.05, landable=0.05)] if rocks else [])
        rr = Ranker(_holding(True))
        for f in range(5):
            rr.update(kit.assessment(_field_specs(kit, f, 10), frame=f, size=(240, 240), position=(0.0, 1.0 * f),
                                     attitude=kit.LEVEL))
        p = rr.update(kit.assessment(specs, frame=5, size=(240, 240), position=(0.0, east), attitude=kit.LEVEL))
        unseen = any("held on the ground out of view" in t for t in p.reasons)
        assert unseen is not rocks, p.reasons
        if rocks:
            assert any("out of view, with a hazard or an unproven surface within 2.0 m" in t for t in p.reasons)
        else:
            assert p.touchdown_px[0] == pytest.approx(-2.0, abs=1.0)


def test_after_a_held_point_is_given_up_the_next_site_is_the_passing_point_nearest_it(kit):
    # A 2 m rock lands on the held point (frame 7): no point within hold_shift_m keeps the disk, so it
    # is given up. The fresh choice is the passing point nearest it (divert_m 5 m), not the
    # best-scoring point anywhere in the view; with divert_m null it is the latter.
    def land(divert):
        raw = _raw_default()
        r = Ranker(RankerConfig.from_dict({**raw, "proposal": {**raw["proposal"], "hold_site": True,
                                                                "divert_m": divert}}))
        frames = _sliding_field(kit, frames=7)
        p = feed(r, frames[:5])
        x4, y4 = p.touchdown_px
        for a in frames[5:]:
            r.update(a)
        x, y = x4 - 30, y4  # the held point in frame 7
        rock = kit.Spec(id=60, cls="rocks", rect=(int(x) - 10, int(y) - 10, int(x) + 10, int(y) + 10), hazard=0.9,
                        safe=0.05, landable=0.05)
        p = r.update(kit.assessment(_field_specs(kit, 7, 10) + [rock], frame=7, size=(240, 240)))
        assert p.status == "ok" and any("chosen in frame 4 was given up" in t for t in p.reasons), p.reasons
        return p, math.dist(p.touchdown_px, (x, y)) * kit.GSD

    p, d = land(5.0)
    assert d <= 5.0 and any("chosen afresh" in t and "within divert_m 5.0 m" in t for t in p.reasons), (d, p.reasons)
    p_free, d_free = land(None)
    assert not any("chosen afresh" in t for t in p_free.reasons) and d_free > d, (d_free, d)


def test_ground_track_follows_the_autopilots_position_when_frames_carry_it(kit):
    # The same image every frame (visual odometry: no motion) while the autopilot says the vehicle
    # moved 0.5 m north per frame: the track follows the autopilot.
    specs = _field_specs(kit, 0, 10)
    r = Ranker()
    for f in range(4):
        r.update(kit.assessment(specs, frame=f, size=(240, 240), position=(0.5 * f, 2.0), attitude=kit.LEVEL))
    assert r.track.latest.position_m == pytest.approx((1.5, 0.0))
    # without an attitude the ground frame's axes are the image's, not north / east: odometry
    for attitude, position in ((None, (0.5, 2.0)), (kit.LEVEL, None)):
        r = Ranker()
        for f in range(4):
            r.update(kit.assessment(specs, frame=f, size=(240, 240), attitude=attitude,
                                    position=None if position is None else (position[0] * f, position[1])))
        assert r.track.latest.position_m == pytest.approx((0.0, 0.0))


def test_a_new_mission_drops_the_committed_point(kit):
    r = Ranker(_holding(True))
    feed(r, _sliding_field(kit, frames=5))
    r.set_mission("safe")
    p = r.update(_sliding_field(kit, frames=6)[5])
    assert not any("held on the ground" in t for t in p.reasons), p.reasons


def test_hold_site_is_validated(tmp_path):
    f = tmp_path / "m.yaml"
    f.write_text("proposal:\n  hold_site: maybe\n")
    with pytest.raises(ConfigError, match=r"proposal.hold_site must be true or false"):
        RankerConfig.load(f)
