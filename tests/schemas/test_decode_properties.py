"""`decode` raises SchemaError and nothing else, for structured mutations of real messages of every
type; non-finite floats, over-long fields and overflowing shapes are refused naming the field."""

from __future__ import annotations

import math
import re

import msgpack
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nsl_schemas import MESSAGE_TYPES, SchemaError, decode, encode
from nsl_schemas.fuzz import Mutator, seed_messages
from nsl_schemas.messages import MAX_IMAGE_SIDE, MAX_REGIONS, MAX_TEXT

from .strategies import message
from .wire import wire_set

SEEDS = seed_messages()


def _only_schema_error(data: bytes) -> None:
    try:
        decode(data)
    except SchemaError as exc:
        assert not exc.internal, f"the decoder itself failed: {exc}"


@pytest.mark.parametrize("cls", MESSAGE_TYPES, ids=lambda c: c.SCHEMA)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(data=st.data(), rnd=st.randoms(use_true_random=False))
def test_mutated_messages_raise_only_schema_error(cls, data, rnd):
    encoded = encode(data.draw(message(cls))) if rnd.random() < 0.5 else rnd.choice(SEEDS[cls.SCHEMA])
    mut = Mutator(rnd)
    for _ in range(4):
        _only_schema_error(mut.mutant(encoded))


def _wire(schema: str) -> dict:
    return msgpack.unpackb(SEEDS[schema][0], raw=False)


def _pack(wire: dict) -> bytes:
    return msgpack.packb(wire, use_bin_type=True)


def _paths(node, prefix=()):
    """Every (path, value) of a wire map, arrays as leaves."""
    if isinstance(node, dict) and set(node) != {"dtype", "shape", "data"}:
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list) and node and not all(isinstance(v, (int, float)) for v in node):
        for i, v in enumerate(node[:2]):
            yield from _paths(v, (*prefix, i))
    if prefix:
        yield prefix, node


def _set(wire: dict, path: tuple, value) -> bytes:
    wire_set(wire, path, value)
    return _pack(wire)


def _dotted(path: tuple) -> str:
    return "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in path).lstrip(".")


FIELDS = [(s, p) for s in sorted(SEEDS) for p, _ in _paths(_wire(s)) if p[0] not in ("schema", "v")]


@pytest.mark.parametrize("schema,path", FIELDS, ids=[f"{s}:{_dotted(p)}" for s, p in FIELDS])
def test_a_wrong_type_in_any_field_is_refused_naming_it(schema, path):
    wire = _wire(schema)
    node = wire
    for k in path:
        node = node[k]
    wrong = {"dtype": "|u1", "shape": [1], "data": b"\x00"} if isinstance(node, (str, int, float, bool, list)) else "text"
    if isinstance(node, str) and node in ("ok", "no_safe_site", "safe", "rescue", "emergency"):
        wrong = 7
    with pytest.raises(SchemaError) as info:
        decode(_set(wire, path, wrong))
    err = info.value
    assert not err.internal and err.schema == schema
    # The error names the field, or (for a field an invariant ties to another) the message.
    assert _names(err.field, path) or err.field == "<root>", (err.field, _dotted(path))


# The wire map of a column table (`Bound(columns=True)`): keys that are no field of the objects.
_TABLE_KEYS = {"rows", "cols", "len", "values", "names", "key", "index", "items"}


def _names(field: str, path: tuple) -> bool:
    """`field` (an error's) names wire `path`: starts with it, or, inside a column table, with the
    fields it belongs to (a value is named by its place among the objects: ``regions[0].id`` for
    ``regions.cols.id[0]``; a malformed table by its wire path)."""
    if field.startswith(_dotted(path)):
        return True
    if "cols" not in path:
        return False
    fields = ".".join(p for p in path if isinstance(p, str) and p not in _TABLE_KEYS)
    named = ".".join(p for p in re.sub(r"\[[^]]*\]", "", field).split(".") if p not in _TABLE_KEYS)
    return named.startswith(fields)


FLOATS = [(s, p) for s, p in FIELDS if isinstance(dict(_paths(_wire(s)))[p], float)]


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("schema,path", FLOATS, ids=[f"{s}:{_dotted(p)}" for s, p in FLOATS])
def test_non_finite_floats_are_refused_naming_the_field(schema, path, bad):
    with pytest.raises(SchemaError, match="finite") as info:
        decode(_set(_wire(schema), path, bad))
    assert info.value.field == _dotted(path)


ARRAYS = [(s, p) for s, p in FIELDS if isinstance(dict(_paths(_wire(s)))[p], dict)
          and set(dict(_paths(_wire(s)))[p]) == {"dtype", "shape", "data"}]


@pytest.mark.parametrize("shape", [[2**32, 2**32, 3], [2**63 - 1], [0, 2**62, 2**62], [-1], [2**31] * 9],
                         ids=["wraps to 0", "int64 max", "empty but huge", "negative", "9 dims"])
@pytest.mark.parametrize("schema,path", ARRAYS, ids=[f"{s}:{_dotted(p)}" for s, p in ARRAYS])
def test_overflowing_shapes_are_refused_naming_the_array(schema, path, shape):
    wire = _wire(schema)
    node = dict(_paths(wire))[path]
    node["shape"], node["data"] = shape, b""
    with pytest.raises(SchemaError) as info:
        decode(_pack(wire))
    assert info.value.field.startswith(_dotted(path)) and not info.value.internal


def test_float_arrays_declared_finite_refuse_nan():
    import numpy as np

    wire = _wire("nsl.segmenter.labels")
    post = wire["posteriors"]  # sent as uint16 steps; float32 (an older sender's) must still be finite
    arr = np.frombuffer(post["data"], post["dtype"]).astype("<f4") / 65535
    arr[3] = np.nan
    post["dtype"], post["data"] = "<f4", arr.tobytes()
    with pytest.raises(SchemaError, match="NaN / inf") as info:
        decode(_pack(wire))
    assert info.value.field == "posteriors.data"


@pytest.mark.parametrize("schema,path,value,expected", [
    ("nsl.ranker.proposal", ("reasons", 0), "x" * (MAX_TEXT + 1), "str of at most 4096"),
    ("nsl.mission", ("vehicle",), "v" * 65, "str of at most 64"),
    ("nsl.pssg.graph", ("regions", "rows"), MAX_REGIONS + 1, "at most 65535 items"),
    ("nsl.reasoner.assessment", ("verdicts", "cols", "hazard_proofs", "len", 0), 257, "at most 256 items"),
    ("nsl.pssg.graph", ("regions", "cols", "attributes", "names"), [str(i) for i in range(65)], "at most 64 entries"),
    ("nsl.camera.frame", ("image", "shape"), [MAX_IMAGE_SIDE + 1, 1, 3], "dimension 0 of at most 8192"),
    ("nsl.health", ("received",), 2**64 - 1, "int64"),
    ("nsl.segmenter.labels", ("altitude_m",), 1e300, "magnitude at most 100000"),
    ("nsl.vehicle.telemetry", ("rangefinder_m",), -2e5, "magnitude at most 100000"),
], ids=["reason text", "vehicle id", "region count", "proof count", "attribute count", "image size", "uint64",
        "altitude of 1e300 m", "range of -200 km"])
def test_bounds_are_enforced_naming_the_field(schema, path, value, expected):
    with pytest.raises(SchemaError, match=expected.replace("(", r"\(")) as info:
        decode(_set(_wire(schema), path, value))
    assert _names(info.value.field, path if path[-1] != "shape" else path[:-1])


def test_relation_count_is_bounded():
    wire = _wire("nsl.pssg.graph")
    for col in ("code", "a", "b", "p"):
        wire["relations"][col]["shape"] = [1_000_001]
    with pytest.raises(SchemaError, match="at most 1000000") as info:
        decode(_pack(wire))
    assert info.value.field.startswith("relations.")


def test_oversized_message_is_refused_before_unpacking():
    with pytest.raises(SchemaError, match="at most 268435456 bytes"):
        decode(memoryview(bytes(256 * 2**20 + 1)))
