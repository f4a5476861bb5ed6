"""Renders the ground station's web viewer on a real pipeline frame and saves the picture (docs/img).

    .venv/bin/python -m tests.groundstation.make_screenshot [--scenario sil:12] [--out docs/img/ground-station.png]

A simulated scenario goes through the in-process pipeline (ground-truth perception, so no model is
needed); the last frame's messages and the ranker's why / why-not answers for its chosen site and
runners-up are logged by the ground station's own translator and recorder, served to Rerun's web
viewer, rendered in headless Chromium (`apt-get install -y chromium`) and saved as a palette PNG.
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path

import numpy as np


def frame_messages(suite: str, index: int, frames: int = 5) -> list:
    """CameraFrame, SegmenterLabels, PssgGraph, Assessment, Proposal and WhyAnswers of the scenario's last frame."""
    from nsl_pipeline import Pipeline
    from nsl_ranker.why import why, why_not
    from nsl_schemas.messages import Attitude, CameraFrame, SegmenterLabels
    from nsl_sim.scenario import render_scenario

    sc = render_scenario(suite, index, frames=frames)
    pipe = Pipeline(perception="gt")
    for i, f in enumerate(sc.frames):
        res = pipe.process(f.rgb, labels=f.labels, intrinsics=f.intrinsics, altitude_m=f.altitude_m,
                           attitude=Attitude(roll=f.roll, pitch=f.pitch, yaw=f.yaw), stamp_ns=time.time_ns(), frame_id=i)
    f = sc.frames[-1]
    stamp = res.proposal.stamp_ns
    camera = CameraFrame(frame_id=res.frame_id, stamp_ns=stamp, image=f.rgb, intrinsics=f.intrinsics,
                         altitude_m=f.altitude_m, source=f"sim://{suite}/{index}")
    labels = SegmenterLabels(frame_id=res.frame_id, stamp_ns=stamp, labels=res.labels,
                             confidence=np.full(res.labels.shape, 255, np.uint8),
                             posteriors=np.asarray(res.posteriors, np.float16), intrinsics=f.intrinsics, model="gt")
    msgs = [camera, labels, res.graph, res.assessment, res.proposal]
    p = res.proposal
    ranked = sorted((c for c in p.candidates if c.passed_gate and c.region_id != p.region_id), key=lambda c: -c.score)
    if p.region_id is not None:
        msgs.append(why(pipe.ranker, p.region_id))
    msgs += [why_not(pipe.ranker, c.region_id) for c in ranked[:2]]
    return msgs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="sil:12", help="SUITE:INDEX of the simulated scenario")
    ap.add_argument("--out", type=Path, default=Path("docs/img/ground-station.png"))
    ap.add_argument("--size", default="1600x1000", help="window W x H (CSS px)")
    ap.add_argument("--wait", type=float, default=420.0, help="seconds to wait for the viewer to show the frame")
    ap.add_argument("--colours", type=int, default=64, help="palette size of the saved PNG")
    ap.add_argument("--settle", type=float, default=90.0, help="seconds to wait once the colours are there (the "
                    "images, the largest chunks, tend to arrive last)")
    args = ap.parse_args(argv)
    from nsl_groundstation import translate as tr
    from nsl_groundstation.blueprint import blueprint
    from nsl_groundstation.recorder import Outputs, Recorder
    from PIL import Image

    from .chromium import Browser
    from .conftest import free_port
    from .webview import viewer_url, wait_for_colours

    suite, index = args.scenario.split(":")
    msgs = frame_messages(suite, int(index))
    grpc_port, web_port = free_port(), free_port()
    rec = Recorder.open(Outputs(serve=True, grpc_port=grpc_port, web_port=web_port), blueprint(["uav0"]), strict=True)
    translator = tr.Translator(tr.TranslateConfig(thumbnail_width=320))
    for m in msgs:
        rec.log(translator.translate(m))
    rec.rec.flush(timeout_sec=5.0)
    w, h = (int(x) for x in args.size.split("x"))
    want = {"chosen": (tr.CHOSEN_RGB, 300), "runner-up": (tr.RUNNER_UP_RGB, 60)}
    with Browser(size=(w, h)) as browser:
        rgb, counts = wait_for_colours(browser, viewer_url(web_port, grpc_port), want, deadline_s=args.wait)
        time.sleep(args.settle)
        from .webview import decode_png

        rgb = decode_png(browser.screenshot())
    print(f"colour pixels: {counts}", file=sys.stderr)
    img = Image.fromarray(rgb).quantize(colors=args.colours, method=Image.Quantize.MEDIANCUT)
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_bytes(buf.getvalue())
    print(f"{args.out}: {len(buf.getvalue()) / 1024:.0f} kB, {w}x{h}", file=sys.stderr)
    rec.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
