"""Pixel-level memory of flickering hazards: a person seen in early window frames and missed later."""

from __future__ import annotations

import dataclasses
import math

from nsl_ranker import Ranker, RankerConfig


def frames(kit, shift_px: int, seen_until: int):
    """A 12 m x 12 m lawn in vegetation with a person at its centre, seen only in frames < seen_until.

    The camera moves: each frame the whole scene shifts `shift_px` to the left. Three rock
    patches give the window the tracked regions it estimates that motion from.
    """
    out = []
    for k in range(5):
        dx = -shift_px * k
        specs = [kit.background(), kit.Spec(id=10, cls="grass", rect=(90 + dx, 30, 210 + dx, 150))]
        for j, x in enumerate((40, 250, 280)):
            specs.append(kit.Spec(id=20 + j, cls="rocks", rect=(x + dx, 180, x + 12 + dx, 192), hazard=0.9, safe=0.05,
                                  landable=0.05))
        if k < seen_until:
            specs.append(kit.Spec(id=40, cls="person", rect=(146 + dx, 86, 154 + dx, 94), hazard=0.95, safe=0.02,
                                  landable=0.02))
        out.append(kit.assessment(specs, frame=k))
    return out


def config(memory: bool) -> RankerConfig:
    cfg = RankerConfig.default()
    classes = cfg.hazard.memory_classes if memory else frozenset()
    return dataclasses.replace(cfg, hazard=dataclasses.replace(cfg.hazard, memory_classes=classes))


def person_distance_m(kit, proposal, shift_px: int) -> float:
    cx, cy = 150 - shift_px * 4, 90  # where the person stands in the last frame (px)
    return math.dist(proposal.touchdown_px, (cx, cy)) * kit.GSD


def test_the_shipped_memory_covers_the_small_things_a_segmenter_misses():
    names = {"person", "dog", "car", "bicycle", "obstacle", "fence"}
    from nsl_schemas.taxonomy import CLASS_ID
    assert RankerConfig.default().hazard.memory_classes == frozenset(CLASS_ID[n] for n in names)


def test_a_person_missed_in_the_last_frames_is_still_kept_off(kit):
    for shift in (0, 6):  # a hovering and a moving camera (ego motion from the lawn's shift)
        seq = frames(kit, shift, seen_until=2)
        with_memory, without = Ranker(config(True)), Ranker(config(False))
        for a in seq:
            p_mem, p_none = with_memory.update(a), without.update(a)
        assert p_mem.status == p_none.status == "ok"
        # Without memory the lawn's centre (where the person stood) is the clearest point.
        assert person_distance_m(kit, p_none, shift) < 1.5
        assert person_distance_m(kit, p_mem, shift) >= 2.0, shift
        # The operator reads why the point moved off the lawn's centre.
        said = [r for r in p_mem.reasons if r.startswith("also kept off: person seen earlier")]
        assert len(said) == 1 and not any(r.startswith("also kept off") for r in p_none.reasons)


def test_memory_changes_nothing_when_the_person_is_seen_throughout(kit):
    seq = frames(kit, 6, seen_until=5)
    a, b = Ranker(config(True)), Ranker(config(False))
    for f in seq:
        pa, pb = a.update(f), b.update(f)
    assert pa.touchdown_px == pb.touchdown_px and pa.region_id == pb.region_id


def test_a_window_restart_forgets(kit):
    seq = frames(kit, 0, seen_until=2)
    r = Ranker(config(True))
    for f in seq[:2]:
        r.update(f)
    r.reset()
    for f in seq[2:]:
        p = r.update(f)
    assert person_distance_m(kit, p, 0) < 1.5


def test_remembered_pixels_follow_the_camera_motion(kit):
    shift = 6
    r = Ranker(config(True))
    for a in frames(kit, shift, seen_until=2):
        r.update(a)
    mem = r.last.remembered
    assert mem is not None
    ys, xs = (mem).nonzero()
    # The person stood at x 146..154 in frame 0 and 140..148 in frame 1: on the ground it is now at
    # 122..130 (frame 4), where both memories land after the ego shift; nothing is left at the old places.
    assert xs.min() >= 121 and xs.max() <= 130 and ys.min() >= 85 and ys.max() <= 94


def test_the_decision_picture_outlines_the_remembered_hazards(kit):
    import numpy as np
    from nsl_ranker.overlay import draw_decision

    seq = frames(kit, 6, seen_until=2)
    r = Ranker(config(True))
    for a in seq:
        p = r.update(a)
    rgb = np.full((kit.H, kit.W, 3), 90, np.uint8)
    pic = draw_decision(rgb, seq[-1].graph.region_map, r.last, p)
    orange = np.all(pic[:kit.H] == (255, 140, 0), axis=-1)
    ys, xs = np.nonzero(orange)
    assert xs.size and 118 <= xs.min() and xs.max() <= 133 and 82 <= ys.min() and ys.max() <= 97
