"""The optional C builder of the column tables' objects (`nsl_schemas/_columns.c`) against the
Python code it replaces, the reference: the same payloads (seeds, the column tests' messages and
their fuzz mutants) decode to identical objects (types, field order, key order, which objects are
shared) or are refused with identical SchemaError texts by both paths."""

from __future__ import annotations

import dataclasses
import math
import os
import random
import subprocess
import sys
import time
from dataclasses import InitVar
from typing import Any

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nsl_schemas import Fact, Region, RegionVerdict, SchemaError, codec, decode, encode
from nsl_schemas.fuzz import Mutator, seed_messages

from . import strategies
from .test_columns import _assessment, _graph, _pack, _wire

needs_c = pytest.mark.skipif(codec._C is None, reason=f"the C builder is {codec.BUILDER_STATUS}")


def _same(a: Any, b: Any, path: str, ids_a: dict[int, int], ids_b: dict[int, int]) -> None:
    """a and b alike down to each value's type, every dict's key order and the pattern of shared
    containers and objects (`ids_*`: id -> order of first sight)."""
    assert type(a) is type(b), f"{path}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, (list, tuple, dict, np.ndarray)) or dataclasses.is_dataclass(a):
        seen_a, seen_b = ids_a.setdefault(id(a), len(ids_a)), ids_b.setdefault(id(b), len(ids_b))
        assert seen_a == seen_b, f"{path}: shared differently"
        if seen_a < len(ids_a) - 1:  # seen before: compared then
            return
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), path
    elif dataclasses.is_dataclass(a):
        va, vb = vars(a), vars(b)
        assert list(va) == list(vb), f"{path}: fields {list(va)} != {list(vb)}"
        for k in va:
            _same(va[k], vb[k], f"{path}.{k}", ids_a, ids_b)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{i}]", ids_a, ids_b)
    elif isinstance(a, dict):
        assert list(a) == list(b), f"{path}: keys {list(a)} != {list(b)}"
        for k in a:
            _same(a[k], b[k], f"{path}.{k}", ids_a, ids_b)
    elif isinstance(a, float) and math.isnan(a):
        assert math.isnan(b), path
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def _decoded(data: bytes) -> tuple[str, Any]:
    try:
        return "ok", decode(data)
    except SchemaError as exc:
        return "refused", (str(exc), exc.internal)


def _both(data: bytes, monkeypatch: pytest.MonkeyPatch) -> str:
    """Decode `data` with the C builder and with the Python code; assert they agree."""
    with monkeypatch.context() as m:
        m.setattr(time, "time_ns", lambda: 1)  # a mutant without produced_ns takes the clock's
        fast = _decoded(data)
        m.setattr(codec, "_C", None)
        ref = _decoded(data)
    assert fast[0] == ref[0], f"C: {fast[1]!r}, Python: {ref[1]!r}"
    if fast[0] == "ok":
        _same(fast[1], ref[1], "<msg>", {}, {})
        assert encode(fast[1]) == encode(ref[1])
    else:
        assert fast[1] == ref[1]
        assert not fast[1][1], fast[1][0]  # not a decoder bug
    return fast[0]


@needs_c
def test_the_seeds_and_column_messages_decode_to_identical_objects(monkeypatch):
    seeds = seed_messages()
    payloads = [data for datas in seeds.values() for data in datas] + [encode(_graph()), encode(_assessment())]
    assert {_both(data, monkeypatch) for data in payloads} == {"ok"}


@needs_c
def test_a_failed_post_init_is_refused_with_the_same_text(monkeypatch):
    wire = _wire(_graph())
    cls = wire["regions"]["cols"]["cls"]
    cls_values = np.frombuffer(cls["data"], "<i8").copy() if isinstance(cls, dict) else np.asarray(cls)
    cls_values[1] = 99
    wire["regions"]["cols"]["cls"] = cls_values.tolist()
    data = _pack(wire)
    assert _both(data, monkeypatch) == "refused"
    with pytest.raises(SchemaError, match=r"regions\[1\].*region 11 class id must be in"):
        decode(data)


@needs_c
def test_fuzz_mutants_of_the_column_tables_agree(monkeypatch):
    # the mutants of tests/schemas/test_columns.py (same seeds, same generator)
    seeds = seed_messages()
    rng = random.Random(11)
    mut = Mutator(rng)
    counts = {"ok": 0, "refused": 0}
    for schema in ("nsl.pssg.graph", "nsl.reasoner.assessment"):
        for _ in range(1500):
            counts[_both(mut.mutant(rng.choice(seeds[schema])), monkeypatch)] += 1
    for msg in (_graph(), _assessment()):
        for _ in range(500):
            counts[_both(mut.mutant(encode(msg)), monkeypatch)] += 1
    assert counts["ok"] > 300 and counts["refused"] > 300, counts  # both sides ran


@needs_c
def test_objects_is_the_dataclass_init():
    cols = [["near_to", "person"], [[1, 2], [3]], [0.5, 1.0], [False, True]]
    got = codec._C.objects(Fact, ("pred", "args", "p", "negated"), cols, False)
    assert got == [Fact(pred="near_to", args=[1, 2], p=0.5), Fact(pred="person", args=[3], p=1.0, negated=True)]
    assert got[0].args is cols[1][0]  # the column's values themselves, as the keyword call passes them
    with pytest.raises(ValueError, match="region 7 posterior must have"):  # __post_init__ runs
        codec._C.objects(Region, ("id", "cls", "posterior", "area_m2", "centroid_px", "bbox_px", "attributes",
                                  "descriptors", "age"),
                         [[7], [0], [[1.0]], [1.0], [(0.0, 0.0)], [(0, 0, 1, 1)], [{}], [{}], [1]], True)
    with pytest.raises(ValueError, match="differ in length"):
        codec._C.objects(Fact, ("pred", "p"), [["a"], []], False)


@needs_c
def test_split_and_dicts_match_their_python_forms():
    flat = list(range(7))
    offs = [0, 2, 2, 7]
    assert codec._C.split(flat, offs, False) == [[0, 1], [], [2, 3, 4, 5, 6]]
    assert codec._C.split(flat, offs, True) == [(0, 1), (), (2, 3, 4, 5, 6)]
    assert codec._C.split([], [0], False) == []
    for bad in ([0, 3, 2], [1, 7], [0, 8]):
        with pytest.raises(ValueError, match="offsets"):
            codec._C.split(flat, bad, False)
    assert codec._C.uniform_dicts(["a", "b"], [1, 2, 3, 4], 2) == [{"a": 1, "b": 2}, {"a": 3, "b": 4}]
    with pytest.raises(ValueError, match="rows"):
        codec._C.uniform_dicts(["a", "b"], [1, 2, 3], 2)
    got = codec._C.keyed_dicts(["b", "a", "a", "c"], [1, 2, 3, 4], [0, 2, 3, 4])
    assert got == [{"b": 1, "a": 2}, {"a": 3}, {"c": 4}] and list(got[0]) == ["b", "a"]


def test_only_plain_dataclasses_take_the_c_builder():
    assert codec._plain_dataclass(Region, tuple(f.name for f in dataclasses.fields(Region)))
    assert codec._plain_dataclass(RegionVerdict, tuple(f.name for f in dataclasses.fields(RegionVerdict)))

    @dataclasses.dataclass(frozen=True)
    class Frozen:
        x: int

    @dataclasses.dataclass(init=False)
    class OwnInit:
        x: int

        def __init__(self, x: int) -> None:
            self.x = x * 2

    @dataclasses.dataclass
    class WithInitVar:
        x: int
        scale: InitVar[int] = 1

        def __post_init__(self, scale: int) -> None:
            self.x *= scale

    @dataclasses.dataclass
    class Guarded:
        x: int

        def __setattr__(self, name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

    for cls in (Frozen, OwnInit, WithInitVar, Guarded):
        assert not codec._plain_dataclass(cls, ("x",)), cls.__name__


def test_without_the_c_builder_the_python_path_decodes():
    # NSL_CODEC_PURE=1 is how a machine without the compiled module runs: the same import, the reference code
    script = ("from nsl_schemas import codec, decode, encode\n"
              "from tests.schemas.test_columns import _assessment\n"
              "assert codec._C is None, codec.BUILDER_STATUS\n"
              "a = _assessment()\n"
              "assert encode(decode(encode(a))) == encode(a)\n"
              "print(codec.BUILDER_STATUS)\n")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run([sys.executable, "-c", script], cwd=root, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "NSL_CODEC_PURE": "1"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "off (NSL_CODEC_PURE is set)"


def test_the_wire_does_not_depend_on_the_builder():
    # what the C builder built re-encodes to the bytes it came from (and to what the Python path gives)
    for msg in (_graph(), _assessment()):
        data = encode(msg)
        assert encode(decode(data)) == data
    assert msgpack.unpackb(encode(_assessment()), raw=False)["verdicts"]["rows"] == 3


@needs_c
def test_offsets_strs_and_vectors_match_their_python_forms():
    assert codec._C.offsets([2, 0, 5], 5) == [0, 2, 2, 7]
    assert codec._C.offsets([], 5) == [0]
    assert codec._C.offsets([2, 6, 9], 5) == 1  # the first row over the bound
    assert codec._C.strs_ok(["ab", ""], 2) and not codec._C.strs_ok(["abc"], 2) and not codec._C.strs_ok([1], 9)
    floats = np.array([0.5, -0.0, 1e300, -2.5], "<f8")
    got = codec._C.vector(floats.tobytes(), "f", True, None, None, None)
    assert got == floats.tolist() and all(type(v) is float for v in got) and math.copysign(1, got[1]) < 0
    assert codec._C.vector(floats.tobytes(), "f", True, 10.0, None, None) is None  # 1e300 > max_abs
    for bad in (np.nan, np.inf):
        data = np.array([1.0, bad], "<f8").tobytes()
        assert codec._C.vector(data, "f", True, None, None, None) is None
        assert codec._C.vector(data, "f", False, None, None, None)[0] == 1.0  # not asked to be finite
    ints = np.array([0, -(2**63), 2**63 - 1, 7], "<i8")
    assert codec._C.vector(ints.tobytes(), "i", False, None, None, None) == ints.tolist()
    assert codec._C.vector(ints.tobytes(), "i", False, None, 0, None) is None
    assert codec._C.vector(np.array([0, 3], "<i8").tobytes(), "i", False, None, 0, 2) is None
    assert codec._C.vector(bytes([0, 1, 1]), "?", False, None, None, None) == [False, True, True]
    assert codec._C.vector(bytes([0, 2]), "?", False, None, None, None) is None
    with pytest.raises(ValueError, match="whole items"):
        codec._C.vector(b"\0" * 9, "f", False, None, None, None)


@needs_c
def test_a_builder_built_from_another_source_is_refused(monkeypatch):
    monkeypatch.setattr(codec._C, "SOURCE_SHA256", "0" * 64)
    with pytest.warns(RuntimeWarning, match="nsl_schemas._columns is stale"):
        module, why = codec._load_builder()
    assert module is None and "rebuild it" in why


def _encoded_both_ways(msg: Any, monkeypatch: pytest.MonkeyPatch) -> bytes:
    fast = encode(msg)
    with monkeypatch.context() as m:
        m.setattr(codec, "_C", None)
        ref = encode(msg)
    assert fast == ref
    return fast


@needs_c
def test_the_c_packer_writes_the_python_encoders_bytes(monkeypatch):
    seeds = seed_messages()
    for data in [d for datas in seeds.values() for d in datas]:
        _encoded_both_ways(decode(data), monkeypatch)
    g = _graph()
    # a column with a value of another type (an int among floats, a numpy float) goes as a plain list
    g.regions[0].area_m2 = 3
    g.regions[1].posterior[0] = np.float64(0.25)
    g.regions[2].attributes = {**g.regions[2].attributes, "entropy": 2}
    assert isinstance(decode(_encoded_both_ways(g, monkeypatch)).regions[0].area_m2, float)
    for msg in (_graph(), _assessment()):
        data = _encoded_both_ways(msg, monkeypatch)
        assert encode(decode(data)) == data


@needs_c
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.one_of(strategies.pssg_graph(), strategies.assessment()))
def test_generated_tables_encode_alike_both_ways(monkeypatch, msg):
    _encoded_both_ways(msg, monkeypatch)


@needs_c
def test_pack_matches_numpy():
    floats = [0.5, -0.0, 1e300, float("nan"), float("-inf")]
    assert codec._C.pack(floats, "f") == np.array(floats, "<f8").tobytes()
    ints = [0, -(2**63), 2**63 - 1, 7]
    assert codec._C.pack(ints, "i") == np.array(ints, "<i8").tobytes()
    assert codec._C.pack([True, False], "?") == np.array([True, False], "?").tobytes()
    assert codec._C.pack([], "f") == b""
    for values, code in (([1.0, 2], "f"), ([1, True], "i"), ([1, 2.0], "i"), ([True, 1], "?"), ([np.float64(1)], "f")):
        assert codec._C.pack(values, code) is None, (values, code)
    for big in (2**63, -(2**63) - 1):
        with pytest.raises(OverflowError):
            codec._C.pack([1, big], "i")
    with pytest.raises(ValueError, match="code"):
        codec._C.pack([1.0], "x")
