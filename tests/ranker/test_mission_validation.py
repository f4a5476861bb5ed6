"""Missions are validated before the ranker takes them: in the core (`check_mission`) and on a real
ranker stage over loopback Zenoh, where a refused mission is counted by kind, the mission in force
stays and every frame still gets a proposal."""

from __future__ import annotations

import socket
import threading
import time

import msgpack
import pytest
import zenoh
from nsl_ranker import ConfigError, Ranker, RankerConfig
from nsl_ranker.mission import MissionRejected, check_mission
from nsl_ranker.service import UPSTREAM, ranker_stage
from nsl_runtime import ZenohOptions, run_stage, zenoh_config
from nsl_schemas import Health, Keys, Mission, Proposal, decode, encode

KEYS = Keys("uav0")
CFG = RankerConfig.default()

REFUSED = [
    # (case, mission, kind, text in the reason)
    ("another vehicle", Mission(vehicle="uav7", mode="safe"), "vehicle", "uav7"),
    ("NaN target", Mission(mode="rescue", target_px=(float("nan"), 10.0)), "target", "finite"),
    ("infinite target", Mission(mode="emergency", target_px=(10.0, float("inf"))), "target", "finite"),
    ("negative target", Mission(mode="rescue", target_px=(-5.0, 10.0)), "target", "outside"),
    ("target off the image", Mission(mode="rescue", target_px=(321.0, 10.0)), "target", "outside the 320x240"),
    ("zero weight", Mission(mode="safe", weights={"clearance": 0.0}), "weights", "> 0"),
    ("negative weight", Mission(mode="safe", weights={"safety": -1.0}), "weights", "> 0"),
    ("NaN weight", Mission(mode="safe", weights={"safety": float("nan")}), "weights", "finite"),
    ("unknown weight", Mission(mode="safe", weights={"speed": 1.0}), "weights", "unknown weight"),
]


@pytest.mark.parametrize("mission,kind,text", [c[1:] for c in REFUSED], ids=[c[0] for c in REFUSED])
def test_check_mission_refuses_with_a_reason(mission, kind, text):
    with pytest.raises(MissionRejected) as info:
        check_mission(mission, CFG, vehicle="uav0", image_size=(320, 240))
    assert info.value.kind == kind and text in str(info.value)
    assert isinstance(info.value, ConfigError)


def test_check_mission_accepts_a_sane_mission():
    check_mission(Mission(mode="rescue", target_px=(320.0, 0.0), weights={"rescue": 0.7}), CFG,
                  vehicle="uav0", image_size=(320, 240))


def test_ranker_core_keeps_its_mission_when_one_is_refused(kit):
    r = Ranker(mission=Mission(mode="emergency", target_px=(100.0, 100.0)))
    with pytest.raises(MissionRejected):
        r.set_mission(Mission(mode="rescue", target_px=(float("nan"), 1.0)))
    assert r.mission.mode == "emergency" and r.mission.target_px == (100.0, 100.0)


def test_a_target_off_a_smaller_frame_is_ignored_not_fatal(kit):
    r = Ranker(mission=Mission(mode="rescue", target_px=(5000.0, 10.0)))  # on a 8192 px frame it could be
    scene = kit.assessment([kit.background(), kit.Spec(id=2, cls="paved_area", rect=(100, 60, 220, 180))])
    p = r.update(scene)
    assert any("off this 320x240 px image: ignored" in s for s in p.reasons), p.reasons


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _get(session: zenoh.Session, key: str):
    for reply in session.get(key, timeout=5):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes())
    raise AssertionError(f"no reply on {key}")


def _rank(pub, proposals: list, assessment) -> bool:
    """Puts `assessment` until its proposal arrives (the stage keeps only the newest input, and our
    subscription may reach it after the first put)."""

    def answered() -> bool:
        if not any(p.frame_id == assessment.frame_id for p in proposals):
            pub.put(encode(assessment))
            return False
        return True

    return _wait(answered)


def _nan_mission_bytes() -> bytes:
    """A NaN target as it arrives from a hostile peer (the codec refuses it before the ranker)."""
    wire = msgpack.unpackb(encode(Mission(mode="rescue", target_px=(1.0, 1.0))), raw=False)
    wire["target_px"] = [float("nan"), 1.0]
    return msgpack.packb(wire, use_bin_type=True)


def test_ranker_stage_refuses_bad_missions_counts_them_and_keeps_ranking(kit):
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    stop, ready = threading.Event(), threading.Event()
    thread = threading.Thread(target=run_stage, args=(ranker_stage("uav0"), "uav0", ZenohOptions(listen=[endpoint]), stop, ready),
                              daemon=True)
    thread.start()
    assert ready.wait(10)
    proposals: list[Proposal] = []
    scene = kit.assessment([kit.background(), kit.Spec(id=2, cls="paved_area", rect=(100, 60, 220, 180))])
    with zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint]))) as s, \
            s.declare_subscriber(KEYS.proposal, lambda smp: proposals.append(decode(smp.payload.to_bytes()))):
        tokens = [s.liveliness().declare_token(KEYS.alive(st)) for st in UPSTREAM]
        pub_a, pub_m = s.declare_publisher(KEYS.assessment), s.declare_publisher(KEYS.mission)
        time.sleep(0.3)
        pub_m.put(encode(Mission(mode="emergency", target_px=(160.0, 120.0))))
        assert _wait(lambda: _get(s, KEYS.mission).mode == "emergency")
        assert _rank(pub_a, proposals, scene)
        bad = [encode(c[1]) for c in REFUSED if c[0] not in ("NaN target", "infinite target", "NaN weight")]
        bad.append(_nan_mission_bytes())
        for raw in bad:
            pub_m.put(raw)
        _wait(lambda: sum(v for k, v in _get(s, KEYS.health("ranker")).error_kinds.items()
                          if k.startswith("mission:")) >= len(bad))
        h: Health = _get(s, KEYS.health("ranker"))
        assert h.error_kinds == {"mission:vehicle": 1, "mission:target": 2, "mission:weights": 3, "mission:decode": 1}
        assert "refused a mission" in h.last_error
        current = _get(s, KEYS.mission)
        assert (current.mode, current.target_px) == ("emergency", (160.0, 120.0))
        for i in range(1, 4):
            assert _rank(pub_a, proposals, kit.assessment([kit.background(),
                                                           kit.Spec(id=2, cls="paved_area", rect=(100, 60, 220, 180))], frame=i))
        assert all(p.mission == "emergency" for p in proposals if p.frame_id >= 0)
        assert _get(s, KEYS.health("ranker")).processed >= 4
        for t in tokens:
            t.undeclare()
    stop.set()
    thread.join(5)
