"""Fuzz every stage's message path: mutated real messages through `decode` and, when they decode,
through the stage that consumes them (real cores, a real Zenoh session for their outputs).

    .venv/bin/python tests/security/fuzz_stages.py --n 100000     # `make fuzz`
    .venv/bin/python tests/security/fuzz_stages.py --n 300 --json out/fuzz.json

Seeds are one approach of a rendered scenario run through the real segmenter, PSSG, reasoner and
ranker (frames, labels, graphs, assessments, proposals), plus `nsl_schemas.fuzz.seed_messages`
for the messages those stages do not make. Each mutant that decodes goes through
- the ground station's worker (every type; its translation to Rerun entries too),
- its stage's loop step (`nsl_runtime.stage.handle_message`: segmenter, PSSG, reasoner, ranker), which
  must drop or process it, never raise; what the cores raised is counted by kind and reported,
- missions: the ranker's mission check, then one frame ranked under the mission if it was taken,
- proposals: the gateway core's checks and decision.
A crash is an exception escaping any of these. CameraFrame mutants go through the segmenter at
most `--heavy` times (ONNX inference); every mutant still goes through decode and the ground station.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import io
import json
import sys
import time
from typing import Any

__all__ = ["run", "main"]


def _seeds(ctx, stages) -> dict[str, list[bytes]]:
    from nsl_schemas import CameraFrame, encode
    from nsl_schemas.fuzz import seed_messages
    from nsl_schemas.messages import Attitude, Intrinsics
    from nsl_sim import render_scenario

    seeds = seed_messages()
    sc = render_scenario("sil", 0, frames=2, size=(120, 160))
    chain: dict[str, list[bytes]] = collections.defaultdict(list)
    for i, f in enumerate(sc.frames):
        k = f.intrinsics
        msg: Any = CameraFrame(frame_id=i, stamp_ns=f.stamp_ns, image=f.rgb, altitude_m=f.altitude_m,
                               attitude=Attitude(roll=f.roll, pitch=f.pitch, yaw=f.yaw), source="fuzz-seed",
                               intrinsics=Intrinsics(fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy, width=k.width, height=k.height))
        for name in ("segmenter", "pssg", "reasoner", "ranker", None):
            chain[msg.SCHEMA].append(encode(msg))
            if name is None:
                break
            msg = stages[name].process(msg, ctx)
    for schema, real in chain.items():
        seeds[schema] = real + seeds[schema][:1]
    return seeds


def run(n: int, *, seed: int = 0, heavy: int = 200, json_path: str | None = None,
        types: list[str] | None = None) -> dict[str, Any]:
    """Fuzzes every message type (or `types`) `n` times through decode and its stages; returns the report."""
    import numpy as np
    import zenoh
    from nsl_gateway.core import GatewayCore
    from nsl_groundstation import translate as tr
    from nsl_groundstation.app import GroundConfig, _Worker, expected_type
    from nsl_groundstation.headless import HeadlessView
    from nsl_groundstation.inbox import Inbox, Item
    from nsl_pssg.service import pssg_stage
    from nsl_ranker import Ranker
    from nsl_ranker.mission import MissionRejected, check_mission
    from nsl_ranker.service import UPSTREAM, ranker_stage
    from nsl_reasoner.service import reasoner_stage
    from nsl_runtime import HealthCounters, StageContext, ZenohOptions, zenoh_config
    from nsl_runtime.replica import FrameOrder
    from nsl_runtime.stage import handle_message
    from nsl_schemas import Assessment, Keys, Mission, Proposal, decode
    from nsl_schemas.fuzz import fuzz
    from nsl_segmenter.service import segmenter_stage
    from rich.console import Console

    keys = Keys("uav0")
    key_of = {"nsl.camera.frame": keys.frame, "nsl.segmenter.labels": keys.labels, "nsl.pssg.graph": keys.graph,
              "nsl.reasoner.assessment": keys.assessment, "nsl.ranker.proposal": keys.proposal,
              "nsl.gateway.status": keys.gateway_status, "nsl.vehicle.telemetry": keys.telemetry,
              "nsl.mission": keys.mission, "nsl.health": keys.health("ranker"), "nsl.ranker.why": keys.why,
              "nsl.ranker.digest": keys.digest, "nsl.camera.thumbnail": keys.thumbnail}
    assert all(expected_type(k) is not None for k in key_of.values())
    # Read by the ground's ranker client (`nsl mission`, the console), not drawn by the ground station.
    from nsl_cli.commands.mission import describe_status
    from nsl_groundstation.mission import status_lines
    from nsl_reasoner.hotswap import RulesRefused, vet_rules
    from nsl_runtime.downlink import assessment_of
    from nsl_schemas import AssessmentDigest

    def vet(msg) -> None:
        # the reasoner's checks on an offered rule set, in this process (the service runs them in a child);
        try:
            vet_rules(msg.name, msg.text)
        except RulesRefused:
            pass

    def reply_doc(msg) -> str:
        # what `nsl rules deploy` makes of a reasoner's answer (its --json entry)
        return json.dumps({"vehicle": msg.vehicle, "accepted": msg.accepted, "rules": msg.rules,
                           "offered": msg.offered, "kind": msg.kind, "reason": msg.reason})

    client_only = {"nsl.ranker.mission": lambda msg: (describe_status(msg), status_lines(msg)),
                   "nsl.rules.set": vet, "nsl.rules.reply": reply_doc}
    stages = {"segmenter": segmenter_stage("uav0"), "pssg": pssg_stage("uav0"), "reasoner": reasoner_stage("uav0"),
              "ranker": ranker_stage("uav0")}
    consumer = {"nsl.camera.frame": "segmenter", "nsl.segmenter.labels": "pssg", "nsl.pssg.graph": "reasoner",
                "nsl.reasoner.assessment": "ranker"}
    counters = {name: HealthCounters(name, "uav0", log_period_s=3600) for name in stages}
    core_errors: collections.Counter[str] = collections.Counter()
    stage_runs: collections.Counter[str] = collections.Counter()
    conf = zenoh_config(ZenohOptions(listen=["tcp/127.0.0.1:0"]))
    with contextlib.ExitStack() as stack:
        import threading

        session = stack.enter_context(zenoh.open(conf))
        ctxs = {name: StageContext(session=session, keys=keys, counters=counters[name], stop=threading.Event())
                for name in stages}
        for name, st in stages.items():
            if st.setup is not None:
                st.setup(ctxs[name], stack)
        for s in UPSTREAM:  # the ranker ranks only while its upstream is alive
            stack.enter_context(session.liveliness().declare_token(keys.alive(s)))
        time.sleep(0.5)
        all_seeds = _seeds(ctxs["pssg"], stages)
        seeds = {k: v for k, v in all_seeds.items() if not types or k in types}
        worker = _Worker(GroundConfig(vehicle="all"), None, HeadlessView(Console(file=io.StringIO(), width=120)),
                         Inbox(lambda _k: 8))
        translator = tr.Translator()
        ranker = Ranker()
        assessment = decode(all_seeds["nsl.reasoner.assessment"][0])
        assert isinstance(assessment, Assessment)
        gateway = GatewayCore()
        for s in UPSTREAM + ("ranker",):
            gateway.on_liveliness(s, True)

        def on_decoded(schema: str, data: bytes, msg: Any) -> None:
            if schema in client_only:
                if msg.SCHEMA != schema:
                    return  # each client refuses a reply of another schema before reading it (ranker_client)
                client_only[schema](msg)
                stage_runs["client"] += 1
                return
            worker.handle(Item("sample", key_of[schema], data))
            worker.view.console.file.seek(0)
            worker.view.console.file.truncate()
            if msg.vehicle == "uav0":
                # as the ground station's worker draws it: a digest is shown as the assessment it stands for
                translator.translate(assessment_of(msg) if isinstance(msg, AssessmentDigest) else msg)
            name = consumer.get(schema)
            if name is not None and (name != "segmenter" or stage_runs[name] < heavy):
                stage_runs[name] += 1
                ctxs[name].order = FrameOrder()  # each mutant on its own: a repeated frame id is not late here
                handle_message(stages[name], ctxs[name], data)
            if isinstance(msg, Mission):
                try:
                    check_mission(msg, ranker.config, vehicle="uav0", image_size=(160, 120))
                    ranker.set_mission(msg)
                except MissionRejected:
                    return
                stage_runs["mission+frame"] += 1
                ranker.update(assessment)  # a mission that was taken never fails a frame
            if isinstance(msg, Proposal):
                now = msg.produced_ns if msg.produced_ns > 0 else time.time_ns()
                gateway.on_proposal(msg, now)
                d = gateway.decide(now)
                gateway.landing_target(d, now)
                gateway.status(d, now)
                stage_runs["gateway"] += 1

        def on_refused(schema: str, data: bytes, _exc) -> None:
            if schema in client_only:
                return  # the client raises RankerClientError("reply", ...) for it
            worker.handle(Item("sample", key_of[schema], data))  # the ground station counts it

        t0 = time.process_time()
        rep = fuzz(seeds, n, seed=seed, on_decoded=on_decoded, on_refused=on_refused)
        cpu = time.process_time() - t0
    for name, c in counters.items():
        for kind, k in c.error_kinds.items():
            if kind.startswith(("process:", "unexpected:")):
                core_errors[f"{name} {kind}"] += k
    out = rep.as_dict()
    out.update(cpu_s=cpu, stage_runs=dict(stage_runs), core_errors=dict(core_errors),
               stage_errors_by_kind={n: dict(c.error_kinds) for n, c in counters.items()},
               stage_processed={n: c.processed for n, c in counters.items()},
               ground_station={"malformed": sum(worker.stats.malformed.values()),
                               "received": sum(worker.stats.received.values()), "errors": dict(worker.stats.errors)})
    text = rep.lines() + [f"stage runs: {dict(stage_runs)}; processed {out['stage_processed']}",
                          f"core exceptions (counted by the stage loop, which kept serving): {dict(core_errors) or 'none'}",
                          f"ground station: {out['ground_station']}", f"CPU {cpu:.0f} s"]
    out["text"] = text
    if json_path:
        with open(json_path, "w") as f:
            json.dump(out, f, indent=1, default=str)
    np.seterr(all="warn")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=100_000, help="mutants per message type")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--heavy", type=int, default=200, help="camera-frame mutants run through the segmenter")
    ap.add_argument("--json", help="write the report here")
    ap.add_argument("--types", nargs="*", help="schema names (default: all)")
    args = ap.parse_args(argv)
    import logging

    logging.basicConfig(level=logging.CRITICAL)  # the stages log every dropped kind once: not here
    out = run(args.n, seed=args.seed, heavy=args.heavy, json_path=args.json, types=args.types)
    print("\n".join(out["text"]))
    for ex in out["examples"][:5]:
        print(f"crash on {ex['schema']}: {ex['error']}\n{ex['where']}", file=sys.stderr)
    return 1 if out["total_crashes"] else 0


if __name__ == "__main__":
    sys.exit(main())
