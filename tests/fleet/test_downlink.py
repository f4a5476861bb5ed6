"""The ground link's light stream: digests and thumbnails of real pipeline outputs round-trip and stay
small, hostile downlink bytes are refused with an error naming the field, and over a real Zenoh
router the ground station counts them as malformed, keeps serving and subscribes by default only
to the light keys."""

from __future__ import annotations

import io
import threading
import time
import zlib

import numpy as np
import pytest
import zenoh
from nsl_eval.bench_fleet import Router, free_endpoint
from nsl_groundstation.app import GroundConfig, main
from nsl_runtime import ZenohOptions, zenoh_config
from nsl_runtime.downlink import PROOF_REGIONS, assessment_of, named_regions
from nsl_schemas import Keys, SchemaError, decode, encode
from nsl_schemas.keys import downlink_selectors
from nsl_schemas.messages import AssessmentDigest, FrameThumbnail, Proposal, jpeg_size
from rich.console import Console

K = Keys("uav0")


def test_digest_round_trips_and_keeps_what_the_ground_draws(rec):
    raw, light = rec.raw[1], rec.light[1]
    full, proposal = raw["assessment"], light["proposal"]
    d = decode(encode(light["digest"]))
    assert isinstance(d, AssessmentDigest) and np.array_equal(d.region_map, full.graph.region_map)
    back = assessment_of(d)
    assert [r.id for r in back.graph.regions] == [r.id for r in full.graph.regions]
    assert [r.cls for r in back.graph.regions] == [r.cls for r in full.graph.regions]
    want = {v.id: v for v in full.verdicts}
    for v in back.verdicts:
        assert v.hazard == pytest.approx(want[v.id].hazard, abs=1e-6) and v.safe == pytest.approx(want[v.id].safe, abs=1e-6)
    # Proofs travel for the chosen region and the best candidates, in the proposal's order.
    sent = [v.id for v in d.verdicts]
    assert sent == [i for i in named_regions(proposal) if i in want][:PROOF_REGIONS] and sent
    assert all(back.verdicts[[r.id for r in back.graph.regions].index(i)].safe_proofs == want[i].safe_proofs for i in sent)
    assert all(r.a in sent and r.b in sent for r in d.relations)
    assert len(encode(d)) * 10 < len(encode(full))  # an order of magnitude below the full assessment


def test_thumbnail_is_a_small_jpeg_of_the_frame(rec):
    th = decode(encode(rec.light[0]["thumbnail"]))
    assert isinstance(th, FrameThumbnail) and jpeg_size(th.jpeg) == (160, 120) == (th.width, th.height)
    assert (th.frame_width, th.frame_height) == (640, 480) and len(th.jpeg) < 16_000


def _digest_wire(rec, **changes) -> bytes:
    import msgpack

    wire = msgpack.unpackb(encode(rec.light[0]["digest"]), raw=False)
    wire.update(changes)
    return msgpack.packb(wire, use_bin_type=True)


def _thumb_wire(rec, **changes) -> bytes:
    import msgpack

    wire = msgpack.unpackb(encode(rec.light[0]["thumbnail"]), raw=False)
    wire.update(changes)
    return msgpack.packb(wire, use_bin_type=True)


# (what, payload builder, the field the error names, words of the error)
HOSTILE = [
    ("a zlib bomb: 64 MiB of zeros for a 120 x 160 map",
     lambda r: _digest_wire(r, region_map_zlib=zlib.compress(bytes(64 * 2**20), 9)), "<root>", "inflate to exactly"),
    ("not zlib at all", lambda r: _digest_wire(r, region_map_zlib=b"\x00garbage"), "<root>", "not zlib data"),
    ("a truncated map", lambda r: _digest_wire(r, region_map_zlib=zlib.compress(bytes(100))), "<root>", "inflate to exactly"),
    ("a map naming a region past the table",
     lambda r: _digest_wire(r, region_map_zlib=zlib.compress(np.full((120, 160), 60000, "<u2").tobytes())),
     "<root>", "refers to region 60000"),
    ("a map larger than any image", lambda r: _digest_wire(r, map_shape=[9000, 9000]), "<root>", "map_shape"),
    ("compressed bytes over the bound", lambda r: _digest_wire(r, region_map_zlib=bytes(17 * 2**20)), "region_map_zlib",
     "bytes of at most"),
    ("a thumbnail that is not a JPEG", lambda r: _thumb_wire(r, jpeg=b"\x89PNG\r\n\x1a\n" + bytes(64)), "<root>",
     "start-of-image"),
    ("a JPEG whose header lies about its size", lambda r: _thumb_wire(r, width=1000), "<root>", "jpeg header says"),
    ("a thumbnail past the side bound", lambda r: _thumb_wire(r, width=5000), "<root>", "thumbnail size"),
    ("a JPEG cut inside its header", lambda r: _thumb_wire(r, jpeg=r.light[0]["thumbnail"].jpeg[:30]), "<root>",
     "runs past the end"),
]


@pytest.mark.parametrize("what,build,where,words", HOSTILE, ids=[h[0] for h in HOSTILE])
def test_hostile_downlink_bytes_are_refused_naming_what(rec, what, build, where, words):
    with pytest.raises(SchemaError) as err:
        decode(build(rec))
    assert err.value.field == where and words in str(err.value) and not err.value.internal, str(err.value)


def _run_ground(cfg: GroundConfig, endpoint: str):
    ready, out = threading.Event(), {}
    console = Console(file=io.StringIO(), width=160)
    t = threading.Thread(target=lambda: out.setdefault("stats", main(
        cfg, ZenohOptions(mode="client", connect=[endpoint]), console=console, ready=ready)), daemon=True)
    t.start()
    assert ready.wait(20)
    return t, out


def test_the_ground_counts_hostile_downlink_bytes_and_keeps_serving(rec):
    router = Router()
    t, out = _run_ground(GroundConfig(vehicle="all", headless=True, max_frames=1, drain_s=30, health_period_s=3600),
                         router.endpoint)
    try:
        with zenoh.open(zenoh_config(ZenohOptions(mode="client", connect=[router.endpoint]))) as s:
            time.sleep(0.5)
            for _, build, _, _ in HOSTILE[:5]:  # (the 17 MiB one: a live link may drop it in congestion)
                s.put(K.digest, build(rec))
                time.sleep(0.1)  # the digest's ring holds a few: paced, none is pushed out unread
            for _, build, _, _ in HOSTILE[6:]:
                s.put(K.thumbnail, build(rec))
                time.sleep(0.1)
            time.sleep(0.5)
            s.put(K.proposal, encode(Proposal(status="no_safe_site", mission="safe", frame_id=3)))
            t.join(60)
    finally:
        router.close()
    assert not t.is_alive(), "the ground station did not get to the proposal after the hostile bytes"
    st = out["stats"]
    # Each hostile payload is refused and counted under its key (or, had the worker fallen behind,
    # pushed out of its ring unread and counted as dropped); none is shown, nothing raised.
    assert st.malformed[K.digest] >= 1 and st.malformed[K.thumbnail] >= 1 and st.proposals == 1
    assert st.malformed[K.digest] + st.malformed[K.thumbnail] + st.dropped == 9
    assert "nsl.ranker.digest" not in st.received and "nsl.camera.thumbnail" not in st.received
    assert not st.errors and st.fleet is not None and list(st.fleet.rows) == ["uav0"]


@pytest.mark.parametrize("raw", [False, True])
def test_by_default_the_ground_subscribes_to_the_light_keys_only(rec, raw):
    router = Router()
    t, out = _run_ground(GroundConfig(vehicle="all", max_frames=1, drain_s=30, health_period_s=3600, raw=raw),
                         router.endpoint)
    try:
        with zenoh.open(zenoh_config(ZenohOptions(mode="client", connect=[router.endpoint]))) as s:
            time.sleep(0.5)
            for attr, msg in rec.raw[0].items():  # the stage-to-stage messages
                s.put(getattr(K, attr), encode(msg), congestion_control=zenoh.CongestionControl.BLOCK)  # MBs: never dropped
            for attr in ("thumbnail", "digest", "proposal"):  # the light stream, last the proposal
                time.sleep(0.2)
                s.put(getattr(K, attr), encode(rec.light[0][attr]))
            t.join(60)
    finally:
        router.close()
    assert not t.is_alive()
    got = set(out["stats"].received)
    light = {"nsl.camera.thumbnail", "nsl.ranker.digest", "nsl.ranker.proposal"}
    heavy = {"nsl.camera.frame", "nsl.segmenter.labels", "nsl.pssg.graph", "nsl.reasoner.assessment"}
    assert got == (light | heavy if raw else light)
    assert out["stats"].frames == 1  # the thumbnail stands for its frame


def test_the_light_selectors_are_the_keys_of_every_vehicle():
    one = Keys("uav7").downlink()
    assert K.proposal in K.downlink() and K.frame not in K.downlink() and K.labels not in K.downlink()
    assert [s.replace("nsl/*/", "nsl/uav7/") for s in downlink_selectors()] == list(one)
    assert all(zenoh.KeyExpr(s).intersects(zenoh.KeyExpr(k)) for s, k in zip(downlink_selectors(), one, strict=True))


def test_free_endpoints_are_loopback():
    assert free_endpoint().startswith("tcp/127.0.0.1:")
