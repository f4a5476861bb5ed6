"""Renders the ground station's terminal view on a real pipeline frame and saves it as text (docs/img).

    .venv/bin/python -m tests.groundstation.make_terminal_screenshot [--scenario sil:0] [--out docs/img/ground-terminal.txt]

A simulated scenario goes through the in-process pipeline (ground-truth perception, so no model is
needed); every frame's assessment and proposal, the ranker's why / why-not answers about the last
frame's chosen site and runners-up, and the real gateway core's status are fed to the terminal
view, whose 100 x 30 screen is written as plain text (and, with `--svg`, as rich's SVG export).
"""

from __future__ import annotations

import argparse
import io
import sys
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="sil:0", help="SUITE:INDEX of the simulated scenario")
    ap.add_argument("--frames", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("docs/img/ground-terminal.txt"))
    ap.add_argument("--svg", type=Path, default=None, help="also save rich's SVG export here")
    ap.add_argument("--size", default="100x30", help="terminal W x H (columns x lines)")
    args = ap.parse_args(argv)

    from nsl_gateway.core import GatewayConfig, GatewayCore
    from nsl_groundstation.headless import HeadlessView
    from nsl_pipeline import Pipeline
    from nsl_ranker.why import why, why_not
    from nsl_schemas.keys import STAGES
    from nsl_schemas.messages import Attitude
    from nsl_sim import render_scenario
    from rich.console import Console

    suite, index = args.scenario.split(":")
    w, h = (int(x) for x in args.size.split("x"))
    sc = render_scenario(suite, int(index), 0, frames=args.frames)
    pipe = Pipeline(perception="gt")
    view = HeadlessView(Console(file=io.StringIO(), width=w), live=False)
    gateway = GatewayCore(GatewayConfig())
    for stage in STAGES:
        view.fleet.on_alive("uav0", stage, True)
        gateway.on_liveliness(stage, True)
    sent = 0
    previous = None
    for i, f in enumerate(sc.frames):
        res = pipe.process(f.rgb, labels=f.labels, intrinsics=f.intrinsics, altitude_m=f.altitude_m,
                           attitude=Attitude(roll=f.roll, pitch=f.pitch, yaw=f.yaw), frame_id=i,
                           stamp_ns=time.time_ns())
        now = time.time_ns()
        view.on_assessment(res.assessment)
        view.on_proposal(res.proposal, None)
        view.fleet.on_message(res.proposal)
        if gateway.on_proposal(res.proposal, now):
            sent += 1
        status = gateway.status(gateway.decide(now), now, targets_sent=sent)
        view.on_gateway(status, previous)
        view.fleet.on_message(status)
        previous = status
    p = res.proposal
    if p.region_id is not None:
        view.on_why(why(pipe.ranker, p.region_id))
    for c in sorted((c for c in p.candidates if c.passed_gate and c.region_id != p.region_id), key=lambda c: -c.score)[:2]:
        view.on_why(why_not(pipe.ranker, c.region_id))
    console = Console(record=True, width=w, height=h, file=io.StringIO(), color_system="truecolor")
    console.print(view.render(width=w, height=h))
    text = console.export_text(clear=False)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    if args.svg is not None:
        args.svg.write_text(console.export_svg(title=f"nsl ground view --headless ({args.scenario})"))
    sys.stdout.write(text)
    print(f"{args.out}: {len(text.splitlines())} lines", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
