"""Ranker stage shell: `nsl/{v}/reasoner/assessment` -> `nsl/{v}/ranker/proposal`.

Also serves the mission: a `Mission` put on `nsl/{v}/mission` switches it at the next frame, and a
query on that key answers the current one. A mission `check_mission` refuses (another vehicle, a
target that is not a finite point on the latest frame, weights that are not finite and > 0, a seq
not newer than the running one) is counted by kind (``mission:target``, ...) and logged; the
mission in force stays. Every mission received, taken or refused, is acknowledged with a
`MissionStatus` on `nsl/{v}/ranker/mission` (queryable there too: what runs, the target in the
latest frame, the vehicle's place in the ground frame). `nsl/{v}/ranker/why?region=ID;question=why|why_not`
answers a `WhyAnswer` for the latest frame (`why.py`). When an upstream stage loses liveliness the window is
cleared and an explicit `no_safe_site` proposal says why, so nothing downstream keeps acting on
assessments from a pipeline that is no longer whole.
"""

from __future__ import annotations

import contextlib
import logging
import threading

import zenoh
from nsl_runtime import Stage, StageContext
from nsl_runtime.downlink import digest
from nsl_schemas import Assessment, Keys, Mission, Proposal, SchemaError, decode, encode
from nsl_schemas.dataflow import pipeline
from nsl_schemas.messages import MAX_TEXT, MissionStatus, WhyAnswer

from .config import RankerConfig
from .mission import MissionRejected, check_mission
from .ranker import Ranker
from .why import why, why_not

__all__ = ["ranker_stage", "UPSTREAM"]

log = logging.getLogger("nsl.ranker")
UPSTREAM = pipeline().requires("ranker")  # the pipeline definition's liveliness requirement


def ranker_stage(vehicle: str, config: RankerConfig | None = None, mission: str | None = None, *,
                 downlink: bool = True) -> Stage:
    """`downlink`: also publish each frame's `AssessmentDigest` on `nsl/{v}/ranker/digest` (the ground
    link's light stream, `nsl_runtime.downlink`), just before its proposal so the ground has the proofs first."""
    keys = Keys(vehicle)
    ranker = Ranker(config, mission)
    lock = threading.Lock()  # mission and liveliness change from Zenoh's threads while a frame is ranked
    alive: set[str] = set()
    image_size: list[tuple[int, int]] = []  # (width, height) px of the latest frame, once one was ranked

    def process(assessment: Assessment, ctx: StageContext) -> Proposal:
        proposal = _rank(assessment)
        if downlink and ctx.wants(keys.digest):  # no digest for nobody (no ground station subscribed)
            try:
                ctx.publish(keys.digest, digest(assessment, proposal))
            except Exception as exc:  # the ground's digest must never cost the autopilot its proposal
                ctx.drop(f"downlink:{type(exc).__name__}", f"frame {assessment.frame_id}: no digest: {exc}", exc)
        return proposal

    def _rank(assessment: Assessment) -> Proposal:
        with lock:
            intr = assessment.graph.intrinsics
            image_size[:] = [(intr.width, intr.height)]
            missing = [s for s in UPSTREAM if s not in alive]
            if missing:
                # An assessment still in flight from a pipeline that is no longer whole.
                return Proposal(vehicle=vehicle, frame_id=assessment.frame_id, stamp_ns=assessment.stamp_ns,
                                status="no_safe_site", mission=ranker.mission.mode, mission_seq=ranker.mission.seq,
                                reasons=[f"stage {s} is not alive: not proposing" for s in missing])
            return ranker.update(assessment)

    def mission_status(request: Mission | None = None, accepted: bool = True, reason: str = "") -> MissionStatus:
        """What runs now (call with `lock` held); `request`: the mission this acknowledges."""
        view = ranker.track.latest
        return MissionStatus(vehicle=vehicle, frame_id=view.frame_id if view else 0, mission=ranker.mission,
                             accepted=accepted, request_seq=request.seq if request else 0,
                             request_ns=request.produced_ns if request else 0, reason=reason[:MAX_TEXT],
                             target_px=ranker.target_now(), vehicle_ground_m=view.position_m if view else None,
                             latest_frame=view.frame_id if view else None)

    def setup(ctx: StageContext, stack: contextlib.ExitStack) -> None:
        def on_mission(sample: zenoh.Sample) -> None:
            msg = None
            try:
                msg = decode(sample.payload.to_bytes())
                if not isinstance(msg, Mission):
                    raise SchemaError(getattr(msg, "SCHEMA", "?"), "schema", Mission.SCHEMA)
                with lock:
                    check_mission(msg, ranker.config, vehicle=vehicle, image_size=image_size[0] if image_size else None)
                    ranker.set_mission(msg)
                    ack = mission_status(msg)
                log.info("ranker: mission is now %s %s (seq %d)", ranker.mission.mode, ranker.mission.state, ranker.mission.seq)
                ctx.publish(keys.mission_status, ack)
            except SchemaError as exc:
                ctx.drop("mission:decode", f"{keys.mission}: refused a mission: {exc}")
            except MissionRejected as exc:
                ctx.drop(f"mission:{exc.kind}", f"{keys.mission}: refused a mission: {exc}")
                with lock:
                    ack = mission_status(msg, accepted=False, reason=str(exc))
                ctx.publish(keys.mission_status, ack)
            except Exception as exc:  # whatever else a mission triggers, the mission in force stays
                ctx.drop(f"mission:{type(exc).__name__}", f"{keys.mission}: refused a mission: {type(exc).__name__}: {exc}", exc)

        def on_mission_query(query: zenoh.Query) -> None:
            with lock:
                current = ranker.mission
            query.reply(keys.mission, encode(current))

        def on_status_query(query: zenoh.Query) -> None:
            with lock:
                status = mission_status()
            query.reply(keys.mission_status, encode(status))

        def on_why(query: zenoh.Query) -> None:
            params = query.parameters
            region, question = params.get("region"), params.get("question") or "why"
            try:
                rid = int(region) if region is not None else None
            except ValueError:
                rid = None
            if rid is None or not -(2**63) <= rid < 2**63 or question not in ("why", "why_not"):
                what = f"region={str(region)[:40]!r} question={str(question)[:40]!r}"
                ctx.drop("why:query", f"{keys.why}: bad query ({what})")
                answer = WhyAnswer(vehicle=vehicle, question="why", region_id=-1, found=False,
                                   lines=[f"bad query {what}: want region=ID (an integer) and question=why or why_not"])
            else:
                with lock:
                    answer = (why if question == "why" else why_not)(ranker, rid)
                answer.vehicle = vehicle
            query.reply(keys.why, encode(answer))

        def on_alive(sample: zenoh.Sample) -> None:
            stage = str(sample.key_expr).rsplit("/", 1)[-1]
            if stage not in UPSTREAM:
                return
            if sample.kind == zenoh.SampleKind.PUT:
                with lock:
                    alive.add(stage)
                return
            with lock:
                alive.discard(stage)
                ranker.reset()
                name, seq = ranker.mission.mode, ranker.mission.seq
            log.warning("ranker: %s lost liveliness; window cleared", stage)
            ctx.publish(keys.proposal, Proposal(vehicle=vehicle, frame_id=-1, status="no_safe_site", mission=name, mission_seq=seq,
                                                reasons=[f"stage {stage} stopped (liveliness lost): no fresh assessments"]))

        stack.enter_context(ctx.session.declare_subscriber(keys.mission, on_mission))
        stack.enter_context(ctx.session.declare_queryable(keys.mission, on_mission_query))
        stack.enter_context(ctx.session.declare_queryable(keys.mission_status, on_status_query))
        stack.enter_context(ctx.session.declare_queryable(keys.why, on_why))
        stack.enter_context(ctx.session.liveliness().declare_subscriber(keys.alive_all, on_alive, history=True))

    return Stage(name="ranker", input_key=keys.assessment, output_key=keys.proposal, accepts=(Assessment,),
                 process=process, setup=setup)
