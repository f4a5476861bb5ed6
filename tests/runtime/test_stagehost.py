"""A stage host over a real Zenoh session on loopback: co-located stages hand each other the
message object, every output still reaches an outside subscriber on its key, each stage keeps its
own health and liveliness; profiles group stages into one `nsl stage host` process."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import zenoh
from nsl_runtime import Stage, ZenohOptions, zenoh_config
from nsl_runtime.profiles import ProfileError, load_profile
from nsl_runtime.stagehost import HostError, run_host
from nsl_schemas import CameraFrame, Health, Intrinsics, Keys, Mission, decode, encode
from nsl_schemas.codec import _embedded

KEYS = Keys("uav0")


def _client(endpoint: str) -> zenoh.Session:
    return zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint])))


def _wait(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def _health(session: zenoh.Session, stage: str) -> Health:
    for reply in session.get(KEYS.health(stage), timeout=5):
        if reply.ok is not None:
            return decode(reply.ok.payload.to_bytes())
    raise AssertionError(f"no health reply from {stage}")


def _pair(made: list, seen: list) -> list[Stage]:
    """frame -> (a) -> Mission on the labels key -> (b) -> Mission on the graph key."""

    def a(frame: CameraFrame, _ctx) -> Mission:
        out = Mission(frame_id=frame.frame_id, stamp_ns=frame.stamp_ns, mode="safe", target_px=(1.0, 2.0))
        made.append(out)
        return out

    def b(msg: Mission, _ctx) -> Mission:
        seen.append(msg)
        return Mission(frame_id=msg.frame_id, stamp_ns=msg.stamp_ns, mode="rescue", target_px=msg.target_px)

    return [Stage("a", KEYS.frame, KEYS.labels, (CameraFrame,), a), Stage("b", KEYS.labels, KEYS.graph, (Mission,), b)]


def test_hosted_stages_hand_over_in_process_and_still_publish_on_the_bus(endpoint):
    made, seen = [], []
    stop, ready = threading.Event(), threading.Event()
    result: dict = {}
    th = threading.Thread(target=lambda: result.setdefault("c", run_host(_pair(made, seen), "uav0",
                                                                         ZenohOptions(listen=[endpoint]), stop, ready)),
                          daemon=True)
    th.start()
    assert ready.wait(10)
    labels, graphs = [], []
    try:
        with _client(endpoint) as s, s.declare_subscriber(KEYS.labels, lambda smp: labels.append(smp.payload.to_bytes())), \
                s.declare_subscriber(KEYS.graph, lambda smp: graphs.append(smp.payload.to_bytes())):
            alive = {str(r.ok.key_expr).rsplit("/", 1)[-1] for r in s.liveliness().get(KEYS.alive_all, timeout=2) if r.ok}
            assert {"a", "b"} <= alive
            pub = s.declare_publisher(KEYS.frame)
            frame = CameraFrame(frame_id=7, stamp_ns=5, image=np.zeros((2, 2, 3), np.uint8),
                                intrinsics=Intrinsics(fx=1, fy=1, cx=1, cy=1, width=2, height=2))
            assert _wait(lambda: (pub.put(encode(frame)) or True) and bool(graphs), 10)
            assert _wait(lambda: bool(labels))
            # b got a's very object: no encode / decode between them.
            assert seen and seen[0] is made[0]
            # ...and the outside subscriber got both outputs off the bus, on their keys.
            assert decode(labels[0]).mode == "safe" and decode(graphs[0]).mode == "rescue"
            assert decode(graphs[0]).frame_id == 7
            ha, hb = _health(s, "a"), _health(s, "b")
            assert (ha.stage, hb.stage) == ("a", "b")
            assert ha.processed >= 1 and hb.received >= 1 and hb.processed >= 1 and hb.errors == 0
            assert [f for f, _, _ in hb.frame_times][:1] == [7] and hb.frame_times[0][1] <= hb.frame_times[0][2]
    finally:
        stop.set()
        th.join(10)
    assert set(result["c"]) == {"a", "b"}


def test_an_unwatched_output_is_not_encoded_but_still_handed_over(endpoint):
    made, seen = [], []
    stages = _pair(made, seen)
    stop, ready = threading.Event(), threading.Event()
    th = threading.Thread(target=run_host, args=(stages, "uav0", ZenohOptions(listen=[endpoint]), stop, ready), daemon=True)
    th.start()
    assert ready.wait(10)
    try:
        with _client(endpoint) as s:
            graphs = []
            with s.declare_subscriber(KEYS.graph, lambda smp: graphs.append(1)):
                pub = s.declare_publisher(KEYS.frame)
                frame = CameraFrame(frame_id=1, image=np.zeros((2, 2, 3), np.uint8),
                                    intrinsics=Intrinsics(fx=1, fy=1, cx=1, cy=1, width=2, height=2))
                assert _wait(lambda: (pub.put(encode(frame)) or True) and bool(graphs), 10)
        # Nobody subscribed to the labels key: a's output was handed to b and never encoded.
        assert made and seen[0] is made[0]
        assert Mission in _embedded()  # so encode would have left its bytes on the object
        assert "_nsl_wire" not in vars(made[0])  # Mission keeps its bytes when encoded (MissionStatus embeds it)
    finally:
        stop.set()
        th.join(10)


def test_a_host_refuses_stages_that_cannot_share_it():
    made, seen = [], []
    a, b = _pair(made, seen)
    with pytest.raises(HostError, match="named twice"):
        run_host([a, a], "uav0", ZenohOptions())
    clash = Stage("c", KEYS.frame, KEYS.labels, (CameraFrame,), lambda m, c: None)
    with pytest.raises(HostError, match="two stages publish one key"):
        run_host([a, clash], "uav0", ZenohOptions())


def test_a_profile_group_starts_as_one_stage_host_process(tmp_path):
    prof = load_profile("all")
    prof.hosts = [["pssg", "reasoner", "ranker"]]
    specs = {s.name: s for s in prof.children(only={"camera", "segmenter", "pssg", "reasoner", "ranker"})}
    assert set(specs) == {"camera", "segmenter", "pssg+reasoner+ranker"}
    argv = specs["pssg+reasoner+ranker"].argv
    assert argv[argv.index("host") - 1:argv.index("host") + 2] == ["stage", "host", "pssg,reasoner,ranker"]
    host_listen = argv[argv.index("--listen") + 1]
    seg = specs["segmenter"].argv
    assert host_listen in seg  # the others connect to the host's one endpoint
    grouped = {prof.endpoint(e.listen) for e in prof.stages if e.name in ("pssg", "reasoner", "ranker")} - {host_listen}
    assert not grouped & set(seg)  # and not to the endpoints its members would have listened on alone
    secured = load_profile("edge", environ={})
    secured.hosts, secured.secrets = [["reasoner", "pssg"]], str(tmp_path / "none")
    # Secured, a host runs with its own identity (tests/security/test_bus_hosts.py), not a stage's.
    with pytest.raises(ProfileError, match=r"none/host-pssg-reasoner\.json5; run `nsl secure provision` first"):
        secured.children(only={"pssg"})
    only_one = [s.name for s in prof.children(only={"pssg"})]
    assert only_one == ["pssg+reasoner+ranker"]  # asking for one member starts its host
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nstages: {pssg: {}, reasoner: {}}\nhosts: [[pssg, reasoner], [reasoner]]\n")
    with pytest.raises(ProfileError, match=r"hosts\[0\]: stage 'reasoner' is in more than one place"):
        load_profile(str(bad))
    bad.write_text("name: bad\nstages: {pssg: {}}\nhosts: [[pssg, ranker]]\n")
    with pytest.raises(ProfileError, match=r"hosts\[0\]: 'ranker' is not a stage of this profile"):
        load_profile(str(bad))
