"""The ground link and a fleet (`nsl bench run --areas fleet`, `nsl fleet sim`, `nsl fleet bandwidth`).

Two measurements on real Zenoh over loopback, through one router session (`tcp/127.0.0.1:PORT`,
multicast scouting off), with messages built from real pipeline outputs recorded once
(`record`: simulator frames through the in-process pipeline, then `nsl_runtime.downlink`):

1. **Bandwidth** (`bandwidth`): one simulated vehicle publishes at `rate` Hz everything the live
   pipeline puts on the bus (frame, labels, graph, assessment, proposal, the downlink's digest
   and thumbnail, gateway status, telemetry) and answers health queries. Two subscribers count
   payload bytes per key: one with the ground station's default subscription
   (`keys.downlink_selectors`, plus its health queries), one with `--raw`'s `nsl/*/**`.
   Payload bytes only: Zenoh's framing (a few bytes a message) is not counted.
2. **Fleet** (`fleet`): `vehicles` simulated vehicles, each its own Zenoh client session with
   every stage's liveliness token and health queryable, publish the light stream at `rate` Hz
   each (thumbnail, digest, proposal, gateway status, telemetry) into one ground station
   (`nsl_groundstation.app.main`, terminal view to /dev/null, in its own process by default).
   Its fleet overview gives proposal-to-display latency (the proposal's `produced_ns` to when the
   ground station finished showing it; one machine, one clock), the inbox backlog over time and
   every vehicle's row.

Timings are never asserted; the document records the 1-minute load average before and after.
"""

from __future__ import annotations

import argparse
import copy
import multiprocessing
import queue
import socket
import threading
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zenoh
from nsl_runtime import ZenohOptions, zenoh_config
from nsl_runtime.downlink import digest, thumbnail
from nsl_schemas import encode
from nsl_schemas.keys import ALL_VEHICLES, STAGES, Keys, downlink_selectors
from nsl_schemas.messages import (
    Attitude,
    CameraFrame,
    GatewayStatus,
    Health,
    Message,
    SegmenterLabels,
    VehicleTelemetry,
)

from .machine import busy_warning, describe, load_1min, load_record

__all__ = ["Recording", "record", "SimVehicle", "Router", "bandwidth", "fleet", "table", "main", "LIGHT_BUDGET_KBPS"]

LIGHT_BUDGET_KBPS = 150.0  # per vehicle at 5 Hz (the figure), kB = 1000 bytes
HEALTH = "<health replies>"


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


# ------------------------------------------------------------------------------ recording
@dataclass
class Recording:
    """Per recorded frame, the messages a vehicle publishes for it (envelopes restamped per send).

    `light[i]`: Keys attribute -> message of the downlink set (thumbnail, digest, proposal);
    `raw[i]`: the stage-to-stage messages (frame, labels, graph, assessment); `stage_ms`: the
    pipeline's median time per stage, what the simulated health replies report.
    """

    light: list[dict[str, Message]] = field(default_factory=list)
    raw: list[dict[str, Message]] = field(default_factory=list)
    stage_ms: dict[str, float] = field(default_factory=dict)
    perception: str = "model"


def record(frames: int = 5, *, perception: str = "model", suite: str = "val", index: int = 0,
           size: tuple[int, int] = (480, 640)) -> Recording:
    """Runs `frames` frames of simulator scenario `suite`/`index` through the in-process pipeline
    (`perception` "model": the INT8 segmenter; "gt": the simulator's labels) and keeps what a vehicle
    would publish for each."""
    from nsl_pipeline import Pipeline
    from nsl_sim import render_scenario

    sc = render_scenario(suite, index, 0, frames=frames, size=size)
    pipe = Pipeline(perception=perception)
    rec = Recording(perception=perception)
    times: dict[str, list[float]] = defaultdict(list)
    for i, f in enumerate(sc.frames[:frames]):
        if perception == "model":
            res = pipe.process(f.rgb, intrinsics=f.intrinsics, altitude_m=f.altitude_m, frame_id=i)
        else:
            res = pipe.process(labels=f.labels, intrinsics=f.intrinsics, altitude_m=f.altitude_m, frame_id=i)
        for s, ms in res.timings_ms.items():
            times[s].append(ms)
        frame = CameraFrame(frame_id=i, image=f.rgb, intrinsics=f.intrinsics, altitude_m=f.altitude_m)
        conf = res.confidence if res.confidence is not None else np.full(res.labels.shape, 255, np.uint8)
        labels = SegmenterLabels(frame_id=i, labels=res.labels, confidence=conf, posteriors=res.posteriors,
                                 intrinsics=f.intrinsics, altitude_m=f.altitude_m)
        rec.raw.append({"frame": frame, "labels": labels, "graph": res.graph, "assessment": res.assessment})
        rec.light.append({"thumbnail": thumbnail(frame), "digest": digest(res.assessment, res.proposal),
                          "proposal": res.proposal})
    rec.stage_ms = {s: round(float(np.median(v)), 2) for s, v in times.items()}
    return rec


# ------------------------------------------------------------------------------ zenoh pieces
def _open(mode: str, *, listen: list[str] | None = None, connect: list[str] | None = None) -> zenoh.Session:
    return zenoh.open(zenoh_config(ZenohOptions(mode=mode, listen=list(listen or []), connect=list(connect or []))))


class Router:
    """A Zenoh router session listening on `endpoint` (what `nsl stack router` runs)."""

    def __init__(self, endpoint: str | None = None) -> None:
        self.endpoint = endpoint or free_endpoint()
        self.session = _open("router", listen=[self.endpoint])

    def close(self) -> None:
        self.session.close()


def _restamp(msg: Message, vehicle: str, frame_id: int, stamp_ns: int) -> Message:
    out = copy.copy(msg)  # shallow: the arrays are shared, only the envelope changes
    out.vehicle, out.frame_id, out.stamp_ns, out.produced_ns = vehicle, frame_id, stamp_ns, time.time_ns()
    return out


class SimVehicle:
    """One simulated vehicle: a Zenoh client of the router with every stage's liveliness token and
    health queryable; `tick()` publishes the next recorded frame's messages (restamped)."""

    def __init__(self, vehicle: str, endpoint: str, recording: Recording, *, raw: bool = False) -> None:
        self.keys = Keys(vehicle)
        self.rec, self.raw = recording, raw
        self.session = _open("client", connect=[endpoint])
        self.sent: Counter[str] = Counter()  # messages by Keys attribute
        self.frame_id = 0
        self.t0 = time.monotonic()
        self._pubs: dict[str, zenoh.Publisher] = {}
        self._resources: list[Any] = []
        for stage in STAGES:
            self._resources.append(self.session.liveliness().declare_token(self.keys.alive(stage)))
            self._resources.append(self.session.declare_queryable(self.keys.health(stage), self._health_handler(stage)))

    def _health_handler(self, stage: str):
        def on_query(query: zenoh.Query) -> None:
            n = self.frame_id
            ms = self.rec.stage_ms.get(stage)
            query.reply(self.keys.health(stage), encode(Health(
                vehicle=self.keys.vehicle, stage=stage, received=n, processed=n, dropped=0, errors=0,
                latency_ms_p50=ms, latency_ms_p95=None if ms is None else ms * 1.2, uptime_s=time.monotonic() - self.t0)))

        return on_query

    def _put(self, attr: str, msg: Message) -> None:
        key = getattr(self.keys, attr)
        pub = self._pubs.get(key)
        if pub is None:
            pub = self._pubs[key] = self.session.declare_publisher(key)
        pub.put(encode(msg))
        self.sent[attr] += 1

    def tick(self) -> None:
        i = self.frame_id % len(self.rec.light)
        stamp = time.time_ns() - int(sum(self.rec.stage_ms.values()) * 1e6)  # captured one pipeline time ago
        v, fid = self.keys.vehicle, self.frame_id
        if self.raw:
            for attr, msg in self.rec.raw[i].items():
                self._put(attr, _restamp(msg, v, fid, stamp))
        # The digest before the proposal, as the ranker sends them: the ground has the proofs first.
        for attr in ("thumbnail", "digest", "proposal"):
            self._put(attr, _restamp(self.rec.light[i][attr], v, fid, stamp))
        self._put("gateway_status", GatewayStatus(vehicle=v, frame_id=fid, state="forwarding", reason="proposal valid",
                                                  forwarding=True, autopilot="px4", targets_sent=2 * fid,
                                                  last_proposal_frame=fid))
        self._put("telemetry", VehicleTelemetry(vehicle=v, altitude_m=30.0, attitude=Attitude(), relative_alt_m=30.0))
        self.frame_id += 1

    def close(self) -> None:
        for r in reversed(self._resources):
            r.undeclare()
        self.session.close()


def _drive(vehicles: list[SimVehicle], rate: float, duration_s: float, stop: threading.Event | None = None) -> float:
    """Ticks every vehicle at `rate` Hz, phases spread evenly, for `duration_s`; returns the time taken (s)."""
    period = 1.0 / rate
    t0 = time.monotonic()
    due = [t0 + k * period / len(vehicles) for k in range(len(vehicles))]
    end = t0 + duration_s
    while not (stop is not None and stop.is_set()):
        k = int(np.argmin(due))
        if due[k] >= end:
            break
        wait = due[k] - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        vehicles[k].tick()
        due[k] += period
    return time.monotonic() - t0


# ------------------------------------------------------------------------------ bandwidth
def bandwidth(recording: Recording, *, rate: float = 5.0, seconds: float = 10.0, health_period_s: float = 1.0,
              endpoint: str | None = None) -> dict[str, Any]:
    """Bytes per second per key of one vehicle at `rate` Hz, as the ground's default subscription
    and as `--raw` receive them (see the module docstring)."""
    router = Router(endpoint)
    counts: dict[str, Counter[str]] = {"default": Counter(), "raw": Counter()}
    msgs: dict[str, Counter[str]] = {"default": Counter(), "raw": Counter()}
    lock = threading.Lock()

    def counter(which: str):
        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            with lock:
                counts[which][key] += len(sample.payload)
                msgs[which][key] += 1
        return on_sample

    def on_reply(reply: zenoh.Reply) -> None:
        if reply.ok is not None:
            with lock:
                for which in counts:  # both ground modes query health the same way
                    counts[which][HEALTH] += len(reply.ok.payload)
                    msgs[which][HEALTH] += 1

    ground = _open("client", connect=[router.endpoint])
    subs = [ground.declare_subscriber(k, counter("default")) for k in downlink_selectors()]
    subs.append(ground.declare_subscriber(ALL_VEHICLES, counter("raw")))
    vehicle = SimVehicle("uav0", router.endpoint, recording, raw=True)
    try:
        time.sleep(0.5)  # routes established before the first put
        stop = threading.Event()

        def poll() -> None:
            while not stop.wait(health_period_s):
                ground.get("nsl/*/*/health", on_reply, timeout=0.5)

        poller = threading.Thread(target=poll, daemon=True)
        poller.start()
        elapsed = _drive([vehicle], rate, seconds)
        time.sleep(0.3)  # the last puts land
        stop.set()
        poller.join(2)
    finally:
        for s in subs:
            s.undeclare()
        vehicle.close()
        ground.close()
        router.close()

    def per_key(which: str) -> dict[str, dict[str, float]]:
        return {k: {"kB_per_s": round(b / elapsed / 1000, 2), "msgs_per_s": round(msgs[which][k] / elapsed, 2),
                    "mean_bytes": round(b / max(1, msgs[which][k]))}
                for k, b in sorted(counts[which].items(), key=lambda kv: -kv[1])}

    default, raw = per_key("default"), per_key("raw")
    total_default = round(sum(v["kB_per_s"] for v in default.values()), 2)
    return {"rate_hz": rate, "seconds": round(elapsed, 2), "perception": recording.perception,
            "default": default, "raw": raw, "default_kB_per_s": total_default,
            "raw_kB_per_s": round(sum(v["kB_per_s"] for v in raw.values()), 2),
            "budget_kB_per_s": LIGHT_BUDGET_KBPS, "within_budget": total_default <= LIGHT_BUDGET_KBPS,
            "sent": dict(vehicle.sent)}


# ------------------------------------------------------------------------------ fleet
def _ground(endpoint: str, vehicles: int, stop, ready, out, save: str | None = None, show: bool = False) -> dict[str, Any]:
    """The ground station as `nsl ground view --headless` runs it, a client of the router; its counts as a dict.
    `show`: its terminal view on this process's stdout (else its text goes nowhere)."""
    from nsl_groundstation.app import GroundConfig, main
    from nsl_groundstation.recorder import Outputs
    from rich.console import Console

    # why_period_s=None: the simulated vehicles have no ranker to answer why (and the bench's load stays as it was).
    cfg = GroundConfig(vehicle="all", headless=True, health_period_s=1.0, table_period_s=30.0, why_period_s=None,
                       max_vehicles=max(16, vehicles), outputs=Outputs(save=Path(save) if save else None))
    with open("/dev/null", "w") as sink:  # the terminal view's work is done; its text goes nowhere unless shown
        console = Console(highlight=False) if show else Console(file=sink, width=160)
        stats = main(cfg, ZenohOptions(mode="client", connect=[endpoint]), stop, console=console, ready=ready)
    doc = {"fleet": stats.fleet.summary() if stats.fleet is not None else {},
           "received": dict(stats.received), "malformed": sum(stats.malformed.values()), "dropped": stats.dropped,
           "errors": sum(stats.errors.values()), "refused": dict(stats.refused), "proposals": stats.proposals,
           "frames": stats.frames, "health_replies": stats.health_replies, "vehicles": stats.vehicles,
           "elapsed_s": round(stats.elapsed_s, 2), "render_errors": stats.render_errors}
    if out is not None:
        out.put(doc)
    return doc


def fleet(recording: Recording, *, vehicles: int = 10, rate: float = 2.0, duration_s: float = 600.0,
          endpoint: str | None = None, ground_process: bool = True, save: str | None = None,
          show: bool = False, log=print) -> dict[str, Any]:
    """`vehicles` simulated vehicles at `rate` Hz each for `duration_s` into one ground station (see the module)."""
    load_before = load_1min()
    router = Router(endpoint)
    ctx = multiprocessing.get_context("spawn")
    if ground_process:
        stop, ready, out = ctx.Event(), ctx.Event(), ctx.Queue()
        proc = ctx.Process(target=_ground, args=(router.endpoint, vehicles, stop, ready, out, save, show), daemon=True)
        proc.start()
    else:
        stop, ready, out, result = threading.Event(), threading.Event(), None, {}
        proc = threading.Thread(target=lambda: result.update(_ground(router.endpoint, vehicles, stop, ready, None, save,
                                                                     show)), daemon=True)
        proc.start()
    sims: list[SimVehicle] = []
    try:
        if not ready.wait(120):
            raise RuntimeError("the ground station did not start within 120 s")
        sims = [SimVehicle(f"uav{k}", router.endpoint, recording) for k in range(vehicles)]
        time.sleep(1.0)  # liveliness and routes reach the ground before the first put
        log(f"fleet: {vehicles} vehicle(s) at {rate:g} Hz for {duration_s:g} s into one ground station ...")
        elapsed = _drive(sims, rate, duration_s)
        time.sleep(1.5)  # the last proposals are shown
        stop.set()
        try:
            doc = out.get(timeout=60) if out is not None else None
        except queue.Empty:
            raise RuntimeError(f"the ground station process ended without its counts (exit code {proc.exitcode})") from None
        proc.join(30)
        if out is None:
            doc = result
    finally:
        stop.set()
        for s in sims:
            s.close()
        router.close()
    sent = {s.keys.vehicle: s.sent["proposal"] for s in sims}
    shown = {v: row["proposals"] for v, row in doc.get("fleet", {}).get("vehicles", {}).items()}
    load = load_record(load_before, load_1min(), own_threads=2)
    return {"vehicles": vehicles, "rate_hz": rate, "duration_s": round(elapsed, 1), "perception": recording.perception,
            "sent_proposals": sum(sent.values()), "shown_proposals": sum(shown.get(v, 0) for v in sent),
            "all_vehicles_on_overview": sorted(shown) == sorted(sent),
            "latency": doc.get("fleet", {}).get("latency", {}), "backlog": {
                k: v for k, v in doc.get("fleet", {}).get("backlog", {}).items() if k != "series"},
            "backlog_series": doc.get("fleet", {}).get("backlog", {}).get("series", []),
            "per_vehicle": {v: {"sent": sent[v], "shown": shown.get(v, 0),
                                **{k: doc["fleet"]["vehicles"].get(v, {}).get(k)
                                   for k in ("health", "decision", "status", "alive", "age_s", "quiet")}}
                            for v in sent},
            "order": doc.get("fleet", {}).get("order", list(sent)),  # worst status first
            "ground": {k: v for k, v in doc.items() if k != "fleet"}, "load": load, "machine": describe()}


# ------------------------------------------------------------------------------ report
def table(doc: dict[str, Any]) -> str:
    """Markdown rows: bytes per second per key (default and raw), then the fleet's latency and backlog."""
    out = []
    bw = doc.get("bandwidth")
    if bw:
        out.append(f"Ground link, one vehicle at {bw['rate_hz']:g} Hz ({bw['perception']} perception), payload bytes "
                   f"over real Zenoh through one router:\n")
        out.append("| key | default kB/s | raw kB/s | msgs/s | mean bytes |\n|---|---|---|---|---|")
        for k, v in bw["raw"].items():
            d = bw["default"].get(k)
            out.append(f"| {k} | {d['kB_per_s'] if d else '-'} | {v['kB_per_s']} | {v['msgs_per_s']} | {v['mean_bytes']} |")
        out.append(f"| **per vehicle** | **{bw['default_kB_per_s']}** | **{bw['raw_kB_per_s']}** | | |\n")
        out.append(f"Default ground subscription {bw['default_kB_per_s']} kB/s per vehicle (budget "
                   f"{bw['budget_kB_per_s']:g}: {'within' if bw['within_budget'] else 'OVER'}); `--raw` "
                   f"{bw['raw_kB_per_s']} kB/s.\n")
    fl = doc.get("fleet")
    if fl:
        lat, bl, ld = fl["latency"], fl["backlog"], fl["load"]
        warn = busy_warning(ld)
        out.append((f"**{warn}**\n\n" if warn else "")
                   + f"Fleet: {fl['vehicles']} vehicles x {fl['rate_hz']:g} Hz for {fl['duration_s']:g} s, load (1 min) "
                   f"{ld['load_1min_before']} before / {ld['load_1min_after']} after on {ld['cores']} cores:\n")
        out.append("| proposals sent | shown | all vehicles on the overview | latency p50 ms | p95 ms | max ms | "
                   "backlog peak | backlog p95 |\n|---|---|---|---|---|---|---|---|")
        out.append(f"| {fl['sent_proposals']} | {fl['shown_proposals']} | {'yes' if fl['all_vehicles_on_overview'] else 'NO'} "
                   f"| {lat.get('p50_ms')} | {lat.get('p95_ms')} | {lat.get('max_ms')} | {bl.get('peak')} | {bl.get('p95')} |\n")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    """`--area-args 'fleet=--vehicles 10 --rate 2 --seconds 600'`: both measurements; the document."""
    ap = argparse.ArgumentParser(prog="bench_fleet")
    ap.add_argument("--vehicles", type=int, default=10)
    ap.add_argument("--rate", type=float, default=2.0, help="Hz per vehicle in the fleet run")
    ap.add_argument("--seconds", type=float, default=60.0, help="length of the fleet run")
    ap.add_argument("--bandwidth-rate", type=float, default=5.0)
    ap.add_argument("--bandwidth-seconds", type=float, default=10.0)
    ap.add_argument("--frames", type=int, default=5, help="pipeline frames recorded")
    ap.add_argument("--perception", choices=("model", "gt"), default="model")
    a = ap.parse_args(argv or [])
    rec = record(a.frames, perception=a.perception)
    doc = {"bandwidth": bandwidth(rec, rate=a.bandwidth_rate, seconds=a.bandwidth_seconds),
           "fleet": fleet(rec, vehicles=a.vehicles, rate=a.rate, duration_s=a.seconds)}
    doc["table"] = table(doc)
    return doc
