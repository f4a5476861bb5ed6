"""The stages that make the light stream, over a real Zenoh session on loopback: the ranker publishes
each frame's digest just before its proposal, the camera its thumbnails (and none when told so)."""

from __future__ import annotations

import dataclasses
import threading
import time

import pytest
import zenoh
from nsl_camera.service import CameraConfig, camera_stage
from nsl_eval.bench_fleet import free_endpoint
from nsl_ranker.service import ranker_stage
from nsl_runtime import ZenohOptions, run_stage, zenoh_config
from nsl_schemas import Keys, decode, encode
from nsl_schemas.messages import AssessmentDigest, FrameThumbnail, Proposal

K = Keys("uav0")


def _start(stage, endpoint: str):
    stop, ready = threading.Event(), threading.Event()
    t = threading.Thread(target=run_stage, args=(stage, "uav0", ZenohOptions(listen=[endpoint]), stop, ready), daemon=True)
    t.start()
    assert ready.wait(20), "stage did not come up"
    return stop, t


def _wait(cond, timeout=30.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


@pytest.mark.parametrize("downlink", [True, False])
def test_the_ranker_sends_the_digest_before_the_proposal(rec, downlink):
    endpoint = free_endpoint()
    stop, t = _start(ranker_stage("uav0", downlink=downlink), endpoint)
    got: list[tuple[str, object]] = []
    try:
        with zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint]))) as s, \
                s.declare_subscriber("nsl/uav0/ranker/*", lambda smp: got.append((str(smp.key_expr), decode(smp.payload.to_bytes())))):
            time.sleep(0.5)
            for fid in (3, 4):
                s.put(K.assessment, encode(dataclasses.replace(rec.raw[0]["assessment"], frame_id=fid)))
                assert _wait(lambda f=fid: any(isinstance(m, Proposal) and m.frame_id == f for _, m in got)), got
    finally:
        stop.set()
        t.join(10)
    keys = [k for k, _ in got if k in (K.digest, K.proposal)]
    if downlink:
        assert keys == [K.digest, K.proposal, K.digest, K.proposal]
        digests = [m for k, m in got if k == K.digest]
        assert all(isinstance(d, AssessmentDigest) for d in digests) and [d.frame_id for d in digests] == [3, 4]
    else:
        assert keys == [K.proposal, K.proposal]


@pytest.mark.parametrize("hz", [5.0, 0.0])
def test_the_camera_sends_thumbnails_at_most_at_its_rate(hz):
    endpoint = free_endpoint()
    # It waits for a "segmenter" (our token) and a subscriber on its frame key, so no frame is sent into the void.
    cfg = CameraConfig(source="sim://val/0", fps=10.0, max_frames=4, size=(240, 320), thumbnail_hz=hz, wait_for=["segmenter"])
    frames, thumbs = [], []
    with zenoh.open(zenoh_config(ZenohOptions(listen=[endpoint]))) as s, \
            s.declare_subscriber(K.frame, lambda smp: frames.append(decode(smp.payload.to_bytes()).frame_id)), \
            s.declare_subscriber(K.thumbnail, lambda smp: thumbs.append(decode(smp.payload.to_bytes()))), \
            s.liveliness().declare_token(K.alive("segmenter")):
        stage = camera_stage(cfg)
        run_stage(stage, "uav0", ZenohOptions(connect=[endpoint]))  # a source stage: returns after max_frames
        assert _wait(lambda: len(frames) == 4)
        time.sleep(0.3)
    if hz == 0:
        assert thumbs == []
        return
    assert 1 <= len(thumbs) <= len(frames)
    assert all(isinstance(t, FrameThumbnail) and (t.width, t.height, t.frame_width, t.frame_height) == (160, 120, 320, 240)
               for t in thumbs)
    assert [t.frame_id for t in thumbs] == sorted({t.frame_id for t in thumbs}) and {t.frame_id for t in thumbs} <= set(frames)
