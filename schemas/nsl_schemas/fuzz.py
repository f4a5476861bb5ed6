"""Structured fuzzing of `decode`: mutated real messages must give a message or a SchemaError.

    python -m nsl_schemas.fuzz --n 100000            # every message type, built-in seed messages
    python -m nsl_schemas.fuzz --n 1000 --types nsl.mission --seed 7

A mutation edits the decoded wire map of a real encoded message (a value replaced by NaN, inf,
an int past int64, a huge string, a deep list, another type; an array's shape overflowing int64,
negative or huge, its dtype or data wrong; a key dropped or added; a list grown past its bound;
the schema or version changed) and / or its bytes (truncated, bytes flipped or inserted, deep
nesting or a map header claiming 2**32 entries spliced in). A crash is any exception other than
SchemaError, or a SchemaError the decoder's safety net raised (`SchemaError.internal`): both are
decoder bugs. `fuzz` takes a hook to run each message that decodes through a stage's handling.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import random
import sys
import time
import traceback
import zlib
from collections.abc import Callable, Iterable
from typing import Any

import msgpack
import numpy as np

from .codec import REGISTRY, SchemaError, decode, encode

__all__ = ["Mutator", "FuzzReport", "fuzz", "seed_messages", "main"]

_DEEP = "\x00nsl-fuzz-deep\x00"  # placeholder string whose packed bytes are replaced by raw bytes
_DTYPES = ["|u1", "<u2", "<u4", "<u8", "|i1", "<i2", "<i4", "<i8", "<f2", "<f4", "<f8", "|b1",
           "|O", "<U4", "|S3", "|V8", ">f4", ">u2", "<c8", "<M8[s]", "bogus", "", "<f16"]
_SHAPES = [[2**32, 2**32, 3], [2**63 - 1], [2**31, 2**31, 2**31], [0, 2**62], [0, 2**31, 2**31, 2**31],
           [-1, 3], [-2**63], [1] * 20, [1.5, 2], ["a"], [True, 2], [], [10**6, 10**6], [2**64 - 1]]


class Mutator:
    """Random structured mutations of a message's wire map and bytes (`rng` makes them repeatable)."""

    def __init__(self, rng: random.Random, schemas: Iterable[str] = ()) -> None:
        self.rng = rng
        self.schemas = list(schemas) or sorted(REGISTRY)

    # -- values -----------------------------------------------------------------------------------

    def evil(self) -> Any:
        r = self.rng
        choices: list[Callable[[], Any]] = [
            lambda: float("nan"), lambda: float("inf"), lambda: float("-inf"), lambda: -0.0, lambda: 1e308,
            lambda: 2**63 - 1, lambda: -(2**63), lambda: 2**64 - 1, lambda: -1, lambda: 0, lambda: r.randint(-9, 9),
            lambda: True, lambda: False, lambda: None, lambda: "", lambda: "x" * r.choice([1, 65, 4097, 100_000]),
            lambda: "\udcff".encode("utf-8", "surrogatepass").decode("utf-8", "replace"),
            lambda: b"\x00" * r.choice([0, 3, 1000]), lambda: [], lambda: {}, lambda: [float("nan")] * 3,
            lambda: [0] * r.choice([2, 21, 257, 4097, 65536]), lambda: {str(i): 1.0 for i in range(r.choice([1, 65, 5000]))},
            lambda: _DEEP, lambda: msgpack.ExtType(r.randint(0, 127), b"\x01\x02"),
            lambda: {"dtype": r.choice(_DTYPES), "shape": r.choice(_SHAPES), "data": b""},
            lambda: {"schema": r.choice(self.schemas), "v": 1},
        ]
        return r.choice(choices)()

    def _pick(self, tree: dict) -> tuple[Any, Any]:
        """(container, key) of a random value: a random descent, stopping at each level with p = 1/3.

        O(depth), not O(size): real graphs and assessments hold thousands of values.
        """
        r = self.rng
        parent: Any = tree
        key: Any = r.choice(list(tree))
        while True:
            value = parent[key]
            if isinstance(value, dict) and value and r.random() < 0.67:
                parent, key = value, r.choice(list(value))
            elif isinstance(value, list) and value and r.random() < 0.67:
                parent, key = value, r.randrange(len(value))
            else:
                return parent, key

    def mutate_tree(self, wire: dict) -> dict:
        """`wire` (a freshly unpacked map: it is edited in place) with 1-3 mutations."""
        r = self.rng
        tree = wire
        for _ in range(r.choice([1, 1, 1, 2, 3])):
            if not tree:
                break
            parent, key = self._pick(tree)
            value = parent[key]
            op = r.random()
            if isinstance(value, dict) and set(value) == {"dtype", "shape", "data"} and op < 0.6:
                self._mutate_array(value)
            elif op < 0.45:
                parent[key] = self.evil()
            elif op < 0.55 and isinstance(parent, dict):
                del parent[key]
            elif op < 0.6 and isinstance(parent, dict):
                parent[r.choice(["extra", "x" * 300, "regions", "image", str(r.random())])] = self.evil()
            elif op < 0.7 and isinstance(value, list):
                if value and r.random() < 0.5:
                    value.extend(value[:1] * r.choice([1, 20, 300]))
                else:
                    value.clear()
            elif op < 0.78 and isinstance(value, (int, float)) and not isinstance(value, bool):
                parent[key] = r.choice([str(value), -value, value * 1e300 if isinstance(value, float) else value * 2**40,
                                        float(value) if isinstance(value, int) else int(value) if abs(value) < 1e18 else 0])
            elif op < 0.84 and isinstance(value, str):
                parent[key] = r.choice([value.encode(), len(value), value * 50, value[::-1], ""])
            elif op < 0.9:
                other_parent, other_key = self._pick(tree)
                parent[key], other_parent[other_key] = other_parent[other_key], value
            elif op < 0.95:
                tree["schema"] = r.choice([*self.schemas, "nsl.nope", 7, None])
            else:
                tree["v"] = r.choice([0, 2, 3, -1, 2**64 - 1, "1", 1.0, None])
        return tree

    def _mutate_array(self, arr: dict) -> None:
        r = self.rng
        op = r.random()
        if op < 0.45:
            arr["shape"] = list(r.choice(_SHAPES)) if r.random() < 0.7 else [d + r.choice([-1, 1]) for d in arr["shape"]
                                                                           if isinstance(d, int)]
            if r.random() < 0.5:  # no data: sizes that wrap to 0 in int64 then "match"
                arr["data"] = b""
        elif op < 0.65:
            arr["dtype"] = r.choice(_DTYPES)
        elif op < 0.85 and isinstance(arr["data"], bytes):
            data = arr["data"]
            arr["data"] = r.choice([data[: r.randint(0, max(0, len(data) - 1))], data + b"\x00" * r.randint(1, 9), b""])
        elif op < 0.93:
            arr["data"] = r.choice(["text", None, [1, 2], bytearray(b"\x00")])
        else:
            arr[r.choice(["dtype", "shape", "data"])] = self.evil()
        if arr.get("dtype") in ("<f2", "<f4", "<f8") and isinstance(arr.get("data"), bytes) and r.random() < 0.3:
            # NaN / inf in a float array's data (a valid shape and size)
            dt = np.dtype(arr["dtype"])
            n = len(arr["data"]) // dt.itemsize
            vals = np.frombuffer(arr["data"][: n * dt.itemsize], dt).copy()
            if vals.size:
                vals[r.randrange(vals.size)] = r.choice([np.nan, np.inf, -np.inf])
                arr["data"] = vals.tobytes()

    # -- bytes ------------------------------------------------------------------------------------

    def pack(self, tree: Any) -> bytes:
        data = msgpack.packb(tree, use_bin_type=True, unicode_errors="surrogateescape")
        if _DEEP.encode() in data:
            packed = msgpack.packb(_DEEP)
            deep = self.rng.choice([b"\x91" * 100_000 + b"\xc0", b"\x81\xa1a" * 5000 + b"\xc0", b"\xdf\xff\xff\xff\xff",
                                    b"\xdd\xff\xff\xff\xff", b"\xdb\xff\xff\xff\xff", b"\xc6\x7f\xff\xff\xff",
                                    b"\xd6\xff\x00\x00\x00\x01", b"\xc7\x03\xff\x00\x00\x00", b"\xd4\x05\x00"])
            data = data.replace(packed, deep, 1)
        return data

    def mutate_bytes(self, data: bytes) -> bytes:
        r = self.rng
        b = bytearray(data)
        op = r.random()
        if op < 0.3 and b:
            return bytes(b[: r.randrange(len(b))])
        if op < 0.6 and b:
            for _ in range(r.randint(1, 8)):
                b[r.randrange(len(b))] = r.randrange(256)
            return bytes(b)
        if op < 0.8:
            pos = r.randrange(len(b) + 1)
            return bytes(b[:pos] + bytes(r.randrange(256) for _ in range(r.randint(1, 16))) + b[pos:])
        if op < 0.9:
            return bytes(b) + bytes(r.randrange(256) for _ in range(r.randint(1, 8)))
        return r.choice([b"", b"\xc1", b"\x91" * 200_000, b"\xdf\xff\xff\xff\xff", b"\x80", b"\xc0", bytes(b) * 2])

    def mutant(self, encoded: bytes) -> bytes:
        """One mutated message from `encoded` (structured, byte-level, or both)."""
        r = self.rng.random()
        if r >= 0.85:
            return self.mutate_bytes(encoded)
        try:
            data = self.pack(self.mutate_tree(msgpack.unpackb(encoded, raw=False)))
        except (OverflowError, ValueError, TypeError):  # e.g. an int past 64 bits: msgpack cannot send it
            return self.mutate_bytes(encoded)
        return data if r < 0.7 else self.mutate_bytes(data)


@dataclasses.dataclass
class FuzzReport:
    """Counts per schema: mutants tried, decoded to a message, refused with SchemaError, crashed."""

    tried: dict[str, int] = dataclasses.field(default_factory=dict)
    decoded: dict[str, int] = dataclasses.field(default_factory=dict)
    refused: dict[str, int] = dataclasses.field(default_factory=dict)
    crashes: dict[str, int] = dataclasses.field(default_factory=dict)  # decode raised something else
    handler_crashes: dict[str, int] = dataclasses.field(default_factory=dict)  # the hook raised
    examples: list[dict[str, str]] = dataclasses.field(default_factory=list)  # first crashes, hex bytes
    seconds: float = 0.0
    slowest_decode_s: float = 0.0

    @property
    def total_crashes(self) -> int:
        return sum(self.crashes.values()) + sum(self.handler_crashes.values())

    def as_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["total_crashes"] = self.total_crashes
        return d

    def lines(self) -> list[str]:
        out = [f"{'schema':<26}{'mutants':>9}{'decoded':>9}{'refused':>9}{'crashes':>9}{'stage crashes':>15}"]
        for s in sorted(self.tried):
            out.append(f"{s:<26}{self.tried[s]:>9}{self.decoded.get(s, 0):>9}{self.refused.get(s, 0):>9}"
                       f"{self.crashes.get(s, 0):>9}{self.handler_crashes.get(s, 0):>15}")
        out.append(f"{sum(self.tried.values())} mutants in {self.seconds:.0f} s, {self.total_crashes} crash(es); "
                   f"slowest decode {self.slowest_decode_s * 1e3:.1f} ms")
        return out


def fuzz(seeds: dict[str, list[bytes]], n: int, *, seed: int = 0,
         on_decoded: Callable[[str, bytes, Any], None] | None = None,
         on_refused: Callable[[str, bytes, SchemaError], None] | None = None, max_examples: int = 20) -> FuzzReport:
    """`n` mutants per schema of `seeds` (schema -> encoded real messages) through `decode`.

    on_decoded(schema, data, message): run for each mutant that decodes (a stage's handling);
    on_refused: for each SchemaError. An exception from either hook counts as a handler crash.
    """
    rng = random.Random(seed)
    mut = Mutator(rng, seeds)
    rep = FuzzReport()
    t_start = time.perf_counter()
    for schema, encoded in seeds.items():
        for key in ("tried", "decoded", "refused", "crashes", "handler_crashes"):
            getattr(rep, key)[schema] = 0
        for _ in range(n):
            data = mut.mutant(rng.choice(encoded))
            rep.tried[schema] += 1
            t0 = time.perf_counter()
            try:
                msg = decode(data)
            except SchemaError as exc:
                rep.slowest_decode_s = max(rep.slowest_decode_s, time.perf_counter() - t0)
                if exc.internal:
                    _crash(rep, rep.crashes, schema, data, exc, max_examples)
                    continue
                rep.refused[schema] += 1
                if on_refused is not None:
                    _hook(rep, schema, data, lambda s=schema, d=data, e=exc: on_refused(s, d, e), max_examples)
                continue
            except BaseException as exc:  # noqa: BLE001 - what the fuzzing is looking for
                if isinstance(exc, KeyboardInterrupt):
                    raise
                _crash(rep, rep.crashes, schema, data, exc, max_examples)
                continue
            rep.slowest_decode_s = max(rep.slowest_decode_s, time.perf_counter() - t0)
            rep.decoded[schema] += 1
            if on_decoded is not None:
                _hook(rep, schema, data, lambda s=schema, d=data, m=msg: on_decoded(s, d, m), max_examples)
    rep.seconds = time.perf_counter() - t_start
    return rep


def _hook(rep: FuzzReport, schema: str, data: bytes, call: Callable[[], None], max_examples: int) -> None:
    try:
        call()
    except Exception as exc:  # noqa: BLE001
        _crash(rep, rep.handler_crashes, schema, data, exc, max_examples)


def _crash(rep: FuzzReport, table: dict[str, int], schema: str, data: bytes, exc: BaseException, max_examples: int) -> None:
    table[schema] += 1
    if len(rep.examples) < max_examples:
        rep.examples.append({"schema": schema, "error": f"{type(exc).__name__}: {str(exc)[:200]}",
                             "where": "".join(traceback.format_exception(exc)[-3:])[-600:],
                             "bytes_hex": data[:4096].hex()})


def seed_messages() -> dict[str, list[bytes]]:
    """Small real messages of every registered type, every optional field set (schema -> encoded)."""
    from . import messages as m
    from .taxonomy import NUM_CLASSES

    h, w = 24, 32
    intr = m.Intrinsics(fx=30.0, fy=30.0, cx=w / 2, cy=h / 2, width=w, height=h)
    att = m.Attitude(roll=0.01, pitch=-0.02, yaw=1.5)
    post = [0.0] * NUM_CLASSES
    post[3] = 1.0
    regions = [m.Region(id=i + 1, cls=3, posterior=list(post), area_m2=10.0 + i, centroid_px=(4.0 * i, 3.0),
                        bbox_px=(0, 0, 8, 8), attributes={"is_flat_surface": 0.9}, descriptors={"solidity": 0.8}, age=3)
               for i in range(3)]
    rmap = np.zeros((h // 4, w // 4), np.uint16)
    rmap[:, :2], rmap[:, 2:5], rmap[:, 5:] = 1, 2, 3
    graph = m.PssgGraph(frame_id=5, stamp_ns=10**18, regions=regions,
                        relations=[m.Relation(name="near_to", a=1, b=2, p=0.9), m.Relation(name="adjacent_to", a=2, b=3, p=0.7)],
                        region_map=rmap, intrinsics=intr, gsd_m=0.1, altitude_m=20.0, attitude=att, build_ms=2.0)
    proof = m.Proof(prob=0.8, rules=["r_safe"], facts=[m.Fact(pred="grass", args=[1], p=0.9),
                                                        m.Fact(pred="near_to", args=[1, 2.5, "x", True], p=0.7, negated=True)])
    verdicts = [m.RegionVerdict(id=r.id, hazard=0.1, safe=0.8, landable=0.9, hazard_proofs=[proof], safe_proofs=[proof])
                for r in regions]
    # Column tables (regions, verdicts): rows with other keys or none, empty lists, facts that
    # several proofs share (as the reasoner shares them), so each travels once.
    ragged = [dataclasses.replace(regions[0], attributes={"is_water": 0.2, "is_flat_surface": 0.4}),
              dataclasses.replace(regions[1], attributes={}, descriptors={}),
              dataclasses.replace(regions[2], attributes={"is_paved": 1.0})]
    graph2 = dataclasses.replace(graph, frame_id=6, regions=ragged, relations=graph.relations[:1], position_m=(3.5, -1.25))
    near = m.Fact(pred="near_to", args=[1, 3], p=0.6)
    shared = [m.Proof(prob=0.6, rules=["r_hazard_near", "r_x"], facts=[near]),
              m.Proof(prob=0.3, rules=[], facts=[near, m.Fact(pred="person", args=[3], p=0.5)])]
    verdicts2 = [m.RegionVerdict(id=1, hazard=0.6, safe=0.0, landable=0.2, hazard_proofs=shared),
                 m.RegionVerdict(id=2, hazard=0.0, safe=0.0, landable=0.0),
                 m.RegionVerdict(id=3, hazard=0.3, safe=0.7, landable=0.9, hazard_proofs=shared[1:], safe_proofs=[proof])]
    rng = np.random.default_rng(0)
    posteriors = rng.random((NUM_CLASSES, h // 4, w // 4), dtype=np.float32)
    msgs: list[m.Message] = [
        m.CameraFrame(frame_id=5, stamp_ns=10**18, image=rng.integers(0, 255, (h, w, 3), dtype=np.uint8), intrinsics=intr,
                      altitude_m=20.0, attitude=att, position_m=(3.5, -1.25), source="fuzz"),
        m.SegmenterLabels(frame_id=5, stamp_ns=10**18, labels=np.full((h, w), 3, np.uint8), confidence=np.full((h, w), 200, np.uint8),
                          posteriors=(posteriors / posteriors.sum(0)).astype(np.float16), intrinsics=intr, altitude_m=20.0,
                          attitude=att, position_m=(3.5, -1.25), inference_ms=5.0, model="fuzz",
                          relief=np.zeros((h // 4, w // 4), np.float16)),
        graph,
        m.Assessment(frame_id=5, stamp_ns=10**18, verdicts=verdicts, graph=graph, rules="landing.scl@0", reason_ms=1.0),
        graph2,
        m.Assessment(frame_id=6, stamp_ns=10**18, verdicts=verdicts2, graph=graph2, rules="landing.scl@0"),
        m.Proposal(frame_id=5, stamp_ns=10**18, status="ok", mission="safe", region_id=2, touchdown_px=(12.0, 10.0),
                   angle_x=0.05, angle_y=-0.02, offset_m=(1.0, 0.5), distance_m=20.1, size_rad=(0.1, 0.1), clearance_m=2.5,
                   score=0.8, valid_until_ns=10**18 + 10**9, reasons=["chosen"],
                   candidates=[m.Candidate(region_id=2, score=0.8, passed_gate=True, reasons=["ok"])]),
        m.Proposal(frame_id=6, status="no_safe_site", mission="rescue", reasons=["nothing"]),
        m.GatewayStatus(state="forwarding", reason="ok", forwarding=True, autopilot="px4", link="udp", targets_sent=3,
                        last_proposal_frame=5),
        m.VehicleTelemetry(altitude_m=20.0, attitude=att, lat_deg=47.0, lon_deg=8.0, alt_msl_m=500.0, relative_alt_m=20.0,
                           local_ned_m=(1.0, 2.0, -20.0), rangefinder_m=19.5),
        m.Mission(mode="rescue", target_px=(10.0, 12.0), weights={"rescue": 0.6}),
        m.RuleSet(name="landing.scl", text="rel landable(x) = grass(x)\nquery landable\n"),
        m.MissionStatus(mission=m.Mission(mode="rescue", seq=3, state="hold", target_ground_m=(4.0, -2.0)), accepted=False,
                        request_seq=4, request_ns=7, reason="x", target_px=(3.0, 4.0), vehicle_ground_m=(1.0, 2.0),
                        latest_frame=5),
        m.WhyAnswer(question="why_not", region_id=2, found=True, mission="safe", mission_seq=1, cls="grass",
                    verdict="too_small", chosen_id=3, hazard=0.5, safe=0.4, landable=0.9, own_hazard=0.1,
                    hazard_proofs=[m.ProofCheck(text="p", prob=0.5, rules=["r_h"], status="discharged", how="x",
                                                neighbour=3, clearance_m=2.0, required_m=1.5)],
                    safe_proofs=[m.ProofCheck(text="s", prob=0.4, rules=["r_s"], status="safe")], frames_window=5,
                    frames_present=4, gate_passed=True, failures=["f"], clearance_m=1.0, max_clearance_m=1.2, score=0.3,
                    terms={"area": 0.1}, features={"area": 0.5}, lines=["why"]),
        m.RuleSetReply(accepted=False, rules="landing.scl@0", offered="x.scl@1", kind="lint", reason="x.scl:1:1: error"),
        m.Health(stage="ranker", received=10, processed=9, dropped=1, errors=1, latency_ms_p50=1.0, latency_ms_p95=2.0,
                 uptime_s=3.0, last_error="x", error_kinds={"decode": 1}),
        # The header is all FrameThumbnail checks (SOI, a baseline SOF of 8 x 6 px, EOI): no pixels needed.
        m.FrameThumbnail(frame_id=5, stamp_ns=10**18, width=8, height=6, frame_width=w, frame_height=h, altitude_m=20.0,
                         jpeg=b"\xff\xd8\xff\xc0\x00\x11\x08\x00\x06\x00\x08\x03\x01\x22\x00\x02\x11\x01\x03\x11\x01\xff\xd9"),
        m.AssessmentDigest(frame_id=5, stamp_ns=10**18, intrinsics=intr, gsd_m=0.1, altitude_m=20.0,
                           region_id=np.array([1, 2, 3], np.int64), cls=np.full(3, 3, np.uint8),
                           area_m2=np.array([10.0, 11.0, 12.0], np.float32),
                           centroid_px=np.array([[0.0, 3.0], [4.0, 3.0], [8.0, 3.0]], np.float32),
                           bbox_px=np.tile(np.array([0, 0, 8, 8], np.int32), (3, 1)), hazard=np.full(3, 0.1, np.float32),
                           safe=np.full(3, 0.8, np.float32), landable=np.full(3, 0.9, np.float32),
                           map_shape=rmap.shape, region_map_zlib=zlib.compress(rmap.tobytes()), verdicts=verdicts[:1],
                           relations=graph.relations[:1], rules="landing.scl@0", reason_ms=1.0, build_ms=0.5),
    ]
    out: dict[str, list[bytes]] = {}
    for msg in msgs:
        out.setdefault(msg.SCHEMA, []).append(encode(msg))
    missing = set(REGISTRY) - set(out)
    if missing:  # a new message type must get a seed here
        raise RuntimeError(f"no fuzz seed for {sorted(missing)}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m nsl_schemas.fuzz", description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=100_000, help="mutants per message type")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--types", nargs="*", help="schema names (default: all)")
    ap.add_argument("--json", help="write the report here")
    args = ap.parse_args(argv)
    seeds = seed_messages()
    if args.types:
        unknown = set(args.types) - set(seeds)
        if unknown:
            print(f"error: unknown schema(s) {sorted(unknown)}; known: {sorted(seeds)}", file=sys.stderr)
            return 2
        seeds = {k: v for k, v in seeds.items() if k in args.types}
    rep = fuzz(seeds, args.n, seed=args.seed)
    for line in rep.lines():
        print(line)
    for ex in rep.examples[:5]:
        print(f"crash on {ex['schema']}: {ex['error']}\n{ex['where']}", file=sys.stderr)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rep.as_dict(), f, indent=1)
    return 1 if rep.total_crashes else 0


if __name__ == "__main__":
    sys.exit(main())
