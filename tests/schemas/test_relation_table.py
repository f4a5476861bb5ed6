"""Relations travel as columns (RelationTable): same content as a list of Relation, checked on decode."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from nsl_schemas import SchemaError, decode, encode
from nsl_schemas.messages import Intrinsics, PssgGraph, Relation, RelationTable

RELS = [Relation(name="near_to", a=3, b=7, p=0.91), Relation(name="contain", a=7, b=3, p=1.0),
        Relation(name="adjacent_to", a=3, b=9, p=0.25)]


def graph(relations) -> PssgGraph:
    return PssgGraph(regions=[], relations=relations, region_map=np.zeros((2, 2), np.uint16),
                     intrinsics=Intrinsics(fx=1, fy=1, cx=1, cy=1, width=2, height=2), gsd_m=0.1)


def test_a_list_becomes_a_table_that_reads_like_the_list():
    g = graph(RELS)
    assert isinstance(g.relations, RelationTable)
    assert len(g.relations) == 3 and g.relations == RELS and list(g.relations) == RELS
    assert g.relations[1] == RELS[1] and g.relations[1:] == RELS[1:]
    assert g.relations.names == ["near_to", "contain", "adjacent_to"]
    assert graph([]).relations == [] and len(graph([]).relations) == 0


def test_round_trip_keeps_every_column_exactly():
    back = decode(encode(graph(RELS)))
    assert back.relations == graph(RELS).relations
    assert back.relations.p.dtype == np.float64 and back.relations.p[0] == 0.91


def test_unknown_relation_name_is_refused_when_built():
    with pytest.raises(ValueError, match="unknown relation 'beside'"):
        graph([Relation(name="beside", a=1, b=2, p=0.5)])


def _wire_with(column: str, values) -> bytes:
    wire = msgpack.unpackb(encode(graph(RELS)), raw=False)
    arr = np.ascontiguousarray(values)
    wire["relations"][column] = {"dtype": arr.dtype.str, "shape": list(arr.shape), "data": arr.tobytes()}
    return msgpack.packb(wire, use_bin_type=True)


@pytest.mark.parametrize("column, values, message", [
    ("code", np.array([0, 99, 1], np.uint8), "relations.code[1]"),
    ("p", np.array([0.5, 1.5, 0.2]), "relations.p[1]"),
    ("p", np.array([0.5, np.nan, 0.2]), "relations.p[1]"),
    ("a", np.array([1, 2], np.int64), "differ in length"),
    ("b", np.array([0.5, 0.5, 0.5]), "relations.b must hold integers"),
])
def test_bad_columns_on_the_wire_name_what_is_wrong(column, values, message):
    with pytest.raises(SchemaError) as info:
        decode(_wire_with(column, values))
    assert info.value.field == "relations" and message in str(info.value)


def test_a_version_1_graph_is_refused_by_version():
    wire = msgpack.unpackb(encode(graph(RELS)), raw=False)
    wire["v"] = 1
    wire["relations"] = [{"name": r.name, "a": r.a, "b": r.b, "p": r.p} for r in RELS]
    with pytest.raises(SchemaError, match="major version 3"):
        decode(msgpack.packb(wire, use_bin_type=True))
