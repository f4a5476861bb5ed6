"""Malformed bytes, wrong versions, missing fields and shape mismatches all give SchemaError."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from nsl_schemas import CameraFrame, Health, Intrinsics, PssgGraph, SchemaError, decode, encode


def _frame() -> CameraFrame:
    return CameraFrame(image=np.zeros((2, 3, 3), np.uint8), intrinsics=Intrinsics(fx=1, fy=1, cx=1, cy=1, width=3, height=2))


def _wire(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def _health_wire() -> dict:
    return _wire(Health(stage="pssg", received=1, processed=1, dropped=0, errors=0))


def _edit(wire: dict, path: tuple, value) -> bytes:
    node = wire
    for key in path[:-1]:
        node = node[key]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return msgpack.packb(wire, use_bin_type=True)


_DELETE = object()

CASES = [
    # (case id, bytes, schema named in the error, field named in the error, text the message contains)
    ("empty bytes", b"", "?", "<bytes>", "msgpack"),
    ("garbage", b"\xc1\xff\x00", "?", "<bytes>", "msgpack"),
    ("not a map", msgpack.packb([1, 2, 3]), "?", "<root>", "map"),
    ("no schema", msgpack.packb({"v": 1}), "?", "schema", "schema name"),
    ("unknown schema", msgpack.packb({"schema": "nsl.nope", "v": 1}), "nsl.nope", "schema", "unknown schema"),
    ("future major version", _edit(_health_wire(), ("v",), 2), "nsl.health", "v", "major version 1"),
    ("version is a string", _edit(_health_wire(), ("v",), "1"), "nsl.health", "v", "integer"),
    ("missing field", _edit(_health_wire(), ("received",), _DELETE), "nsl.health", "received", "missing"),
    ("mistyped int", _edit(_health_wire(), ("errors",), "3"), "nsl.health", "errors", "int"),
    ("bool is not an int", _edit(_health_wire(), ("dropped",), True), "nsl.health", "dropped", "int"),
    ("mistyped str", _edit(_health_wire(), ("stage",), 7), "nsl.health", "stage", "str"),
    ("array shape mismatch", _edit(_wire(_frame()), ("image", "shape"), [3, 3, 3]), "nsl.camera.frame", "image.data", "bytes for shape"),
    ("array dimension over its bound", _edit(_wire(_frame()), ("image", "shape"), [2, 3, 4]), "nsl.camera.frame", "image.shape", "at most 3"),
    ("array bad dtype", _edit(_wire(_frame()), ("image", "dtype"), "|O"), "nsl.camera.frame", "image.dtype", "one of"),
    ("array not a map", _edit(_wire(_frame()), ("image",), b"\x00" * 18), "nsl.camera.frame", "image", "array map"),
    ("array negative dim", _edit(_wire(_frame()), ("image", "shape"), [-2, 3, 3]), "nsl.camera.frame", "image.shape", "non-negative"),
    ("nested field missing", _edit(_wire(_frame()), ("intrinsics", "fx"), _DELETE), "nsl.camera.frame", "intrinsics.fx", "missing"),
    ("invariant broken", _edit(_wire(_frame()), ("intrinsics", "width"), 5), "nsl.camera.frame", "<root>", "does not match intrinsics"),
    ("nil for a required nested struct", _edit(_wire(_frame()), ("intrinsics",), None), "nsl.camera.frame", "intrinsics", "map for Intrinsics"),
]


@pytest.mark.parametrize("data,schema,field,text", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_decoder_names_schema_and_field(data, schema, field, text):
    with pytest.raises(SchemaError) as info:
        decode(data)
    err = info.value
    assert err.schema == schema
    assert err.field == field
    assert text in str(err)


def test_truncated_bytes_of_every_length_raise_schema_error():
    data = encode(_frame())
    for n in range(len(data)):
        with pytest.raises(SchemaError):
            decode(data[:n])


def test_non_bytes_input():
    with pytest.raises(SchemaError):
        decode("not bytes")  # type: ignore[arg-type]


def test_region_map_dtype_is_checked():
    graph = PssgGraph(regions=[], relations=[], region_map=np.zeros((2, 2), np.uint16),
                      intrinsics=Intrinsics(fx=1, fy=1, cx=1, cy=1, width=2, height=2), gsd_m=0.1)
    wire = _wire(graph)
    wire["region_map"] = {"dtype": "<f4", "shape": [2, 2], "data": b"\x00" * 16}
    with pytest.raises(SchemaError) as info:
        decode(msgpack.packb(wire, use_bin_type=True))
    assert "region_map" in str(info.value)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_raise_anything_else(data):
    try:
        decode(data)
    except SchemaError:
        pass


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 255))
def test_bit_flips_never_raise_anything_else(pos, value):
    data = bytearray(encode(_frame()))
    data[pos % len(data)] = value
    try:
        decode(bytes(data))
    except SchemaError:
        pass
