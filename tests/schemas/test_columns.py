"""Lists of structs as column tables (`Bound(columns=True)`: a graph's regions, an assessment's
verdicts with their proofs and facts): the same objects as the per-item decoder gives for the same
rows, shared objects travel once, and a malformed table is refused naming where."""

from __future__ import annotations

import dataclasses
import random
from typing import Annotated, Any, get_args, get_origin

import msgpack
import numpy as np
import pytest
from nsl_schemas import (
    Assessment,
    Fact,
    Intrinsics,
    Proof,
    PssgGraph,
    Region,
    RegionVerdict,
    SchemaError,
    decode,
    encode,
)
from nsl_schemas.codec import DEFAULT_MAX_LEN, Bound, _bound_of, _decoder, _Fail, _hints
from nsl_schemas.fuzz import Mutator, seed_messages
from nsl_schemas.messages import MAX_REGIONS, NUM_CLASSES

from .strategies import assert_equal
from .wire import DELETE, is_array, wire_set

_K = Intrinsics(fx=100.0, fy=100.0, cx=3.5, cy=2.5, width=8, height=6)


def _region(i: int, attributes: dict[str, float]) -> Region:
    post = [0.0] * NUM_CLASSES
    post[i % NUM_CLASSES] = 1.0
    return Region(id=10 + i, cls=i % NUM_CLASSES, posterior=post, area_m2=1.5 * i, centroid_px=(i + 0.5, 2.0),
                  bbox_px=(0, i, 4, i + 1), attributes=attributes, descriptors={"solidity": 0.9}, age=i)


def _graph() -> PssgGraph:
    # rows with other keys, no keys, keys in another order: the dict columns keep each row's own
    regions = [_region(0, {"is_flat_surface": 0.9, "is_water": 0.1}), _region(1, {}),
               _region(2, {"is_water": 0.2, "is_flat_surface": 0.3, "is_paved": 1.0})]
    rmap = np.zeros((6, 8), np.uint16)
    rmap[:2], rmap[2:4], rmap[4:] = 1, 2, 3
    return PssgGraph(frame_id=3, regions=regions, relations=[], region_map=rmap, intrinsics=_K, gsd_m=0.05)


def _assessment() -> Assessment:
    near = Fact(pred="near_to", args=[10, 12], p=0.9)
    person = Fact(pred="person", args=[12], p=0.8, negated=True)
    shared = Proof(prob=0.7, rules=["r_hazard_near_person"], facts=[near, person])
    verdicts = [RegionVerdict(id=10, hazard=0.7, safe=0.1, landable=0.9, hazard_proofs=[shared],
                              safe_proofs=[Proof(prob=0.1, rules=["r_safe", "r_flat"], facts=[near])]),
                RegionVerdict(id=11, hazard=0.0, safe=0.0, landable=0.0),
                RegionVerdict(id=12, hazard=0.7, safe=0.5, landable=0.5, hazard_proofs=[shared, shared],
                              safe_proofs=[Proof(prob=0.5, rules=[], facts=[Fact(pred="x", args=[1, 2.5, "s", True], p=1.0)])])]
    return Assessment(frame_id=3, verdicts=verdicts, graph=_graph(), rules="landing.scl@0")


def _wire(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def _pack(wire: dict) -> bytes:
    return msgpack.packb(wire, use_bin_type=True)


def test_the_objects_come_back_the_same_each_row_with_its_own_keys():
    g, a = _graph(), _assessment()
    assert_equal(decode(encode(g)), g)
    back = decode(encode(a))
    assert_equal(back, a)
    assert [list(r.attributes) for r in back.graph.regions] == [list(r.attributes) for r in g.regions]  # key order too
    assert encode(back) == encode(a)


def _values(column) -> list:
    """A column's values: numbers of the declared type travel as one array, the rest as a list."""
    if isinstance(column, dict):
        return np.frombuffer(column["data"], column["dtype"]).tolist()
    return column


def test_the_wire_holds_one_list_per_field_and_shared_objects_once():
    wire = _wire(_assessment())
    regions = wire["graph"]["regions"]
    assert regions["rows"] == 3 and set(regions["cols"]) == {f.name for f in dataclasses.fields(Region)}
    assert regions["cols"]["id"]["dtype"] == "<i8" and _values(regions["cols"]["id"]) == [10, 11, 12]
    assert _values(regions["cols"]["posterior"]["len"]) == [NUM_CLASSES] * 3
    assert regions["cols"]["posterior"]["values"]["dtype"] == "<f8"
    attributes = regions["cols"]["attributes"]
    assert attributes["names"] == ["is_flat_surface", "is_water", "is_paved"]
    assert _values(attributes["len"]) == [2, 0, 3] and _values(attributes["key"]) == [0, 1, 1, 0, 2]
    # every row with the same keys in the same order: the keys once, no counts or key indices
    assert set(regions["cols"]["descriptors"]) == {"names", "values"}
    hazard = wire["verdicts"]["cols"]["hazard_proofs"]
    assert _values(hazard["len"]) == [1, 0, 2] and _values(hazard["index"]) == [0, 0, 0]
    assert hazard["items"]["rows"] == 1
    facts = wire["verdicts"]["cols"]["safe_proofs"]["items"]["cols"]["facts"]
    assert _values(facts["len"]) == [1, 1] and "index" not in facts
    back = decode(_pack(wire))
    # objects the sender shared are shared again (messages are values: nobody mutates them)
    assert back.verdicts[0].hazard_proofs[0] is back.verdicts[2].hazard_proofs[1]


def _set(wire: dict, path: tuple, value) -> bytes:
    wire_set(wire, path, value)
    return _pack(wire)


_DELETE = DELETE
_V = ("verdicts", "cols")
_R = ("graph", "regions", "cols")

MALFORMED = [
    # (case, wire path, value, field named, text in the error)
    ("not a table", ("verdicts",), [], "verdicts", "column table {rows, cols} of RegionVerdict"),
    ("rows not an int", ("verdicts", "rows"), "3", "verdicts.rows", "int row count"),
    ("rows over the bound", ("graph", "regions", "rows"), MAX_REGIONS + 1, "graph.regions.rows", "at most 65535 items"),
    ("a column short", (*_V, "hazard"), [0.1, 0.2], "verdicts.cols.hazard", "3 float values (one per row)"),
    ("a required column missing", (*_V, "safe"), _DELETE, "verdicts.cols.safe", "(field is missing)"),
    ("counts do not add up", (*_R, "posterior", "len", 0), NUM_CLASSES - 1, "graph.regions.cols.posterior.values.shape",
     f"shape [{3 * NUM_CLASSES - 1}]"),
    ("a negative count", (*_V, "hazard_proofs", "len", 1), -1, "verdicts.cols.hazard_proofs.len[1]", "int of at least 0"),
    ("a count past the bound", (*_V, "safe_proofs", "len", 1), 257, "verdicts[1].safe_proofs", "at most 256 items"),
    ("an item index past the items", (*_V, "hazard_proofs", "index", 2), 1, "verdicts.cols.hazard_proofs.index[2]",
     "an item index below 1"),
    ("items not as counted", (*_V, "safe_proofs", "items", "rows"), 1, "verdicts.cols.safe_proofs.items.rows",
     "2 rows (the items counted)"),
    ("a key index past the names", (*_R, "attributes", "key", 0), 3, "graph.regions.cols.attributes.key[0]", "int in [0, 2]"),
    ("a key twice in one row", (*_R, "attributes", "key", 1), 0, "graph.regions[0].attributes", "distinct keys"),
    ("a tuple column short", (*_R, "bbox_px", "values"), [0, 0, 4], "graph.regions.cols.bbox_px.values", "12"),
    ("a row breaks its invariant", (*_R, "cls", 2), NUM_CLASSES, "graph.regions[2]", "valid Region"),
    ("a shared item's value", (*_V, "hazard_proofs", "items", "cols", "prob", 0), float("nan"),
     "verdicts[0].hazard_proofs[0].prob", "finite float"),
]


@pytest.mark.parametrize("path,value,field,text", [c[1:] for c in MALFORMED], ids=[c[0] for c in MALFORMED])
def test_a_malformed_table_is_refused_naming_where(path, value, field, text):
    with pytest.raises(SchemaError) as info:
        decode(_set(_wire(_assessment()), path, value))
    assert not info.value.internal
    assert info.value.field == field and text in str(info.value), str(info.value)


def test_a_missing_column_with_a_default_takes_it_for_every_row():
    wire = _wire(_assessment())
    del wire["verdicts"]["cols"]["safe_proofs"], wire["graph"]["regions"]["cols"]["age"]
    back = decode(_pack(wire))
    assert [v.safe_proofs for v in back.verdicts] == [[], [], []]
    assert [r.age for r in back.graph.regions] == [1, 1, 1]
    assert back.verdicts[0].safe_proofs is not back.verdicts[1].safe_proofs  # each row its own list


def test_a_version_2_graph_or_assessment_is_refused_by_version():
    for msg in (_graph(), _assessment()):
        wire = _wire(msg)
        wire["v"] = 2
        with pytest.raises(SchemaError, match="major version 3"):
            decode(_pack(wire))


def test_columns_need_a_list_of_dataclasses():
    from nsl_schemas.codec import _columns_decoder

    with pytest.raises(TypeError, match="columns=True"):
        _columns_decoder(list[int], Bound(columns=True))


# -- the equivalence property: a column table decodes exactly as its rows would -------------------


class _Refused(Exception):
    pass


def _rows(table: Any, cls: type, most: int, exact: int | None = None) -> list:
    """A column table -> the per-row maps the per-item decoders read (a second, plain implementation
    of the table's layout); _Refused where the table itself is malformed."""
    if not isinstance(table, dict) or type(table.get("rows")) is not int or not isinstance(table.get("cols"), dict):
        raise _Refused
    n, cols = table["rows"], table["cols"]
    if not 0 <= n <= most or (exact is not None and n != exact):
        raise _Refused
    rows: list[dict] = [{} for _ in range(n)]
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        if f.name not in cols:
            continue  # the per-item decoder takes the default, or refuses the missing field
        raw = cols[f.name]
        inner = _bound_of(hints[f.name])[0]
        origin, args = get_origin(inner), get_args(inner)
        if origin is tuple and args and args[-1] is not Ellipsis:
            kind = _kind(args[0]) if len(set(args)) == 1 else None
            flat = _list(raw, "values", n * len(args), kind) if isinstance(raw, dict) else _refuse()
            per_row = [flat[i * len(args):(i + 1) * len(args)] for i in range(n)]
        elif origin in (list, tuple) or origin is dict:
            if not isinstance(raw, dict):
                raise _Refused
            if origin is dict and "key" not in raw and "len" not in raw:  # every row with the same keys
                names = _list(raw, "names")
                most = _bound_of(hints[f.name])[1].max_len or DEFAULT_MAX_LEN
                if len(set(map(repr, names))) != len(names) or len(names) > most:
                    raise _Refused
                raw = {"len": [len(names)] * n, "names": names, "key": list(range(len(names))) * n,
                       "values": raw.get("values")}
            lens = _list(raw, "len", n)
            if not all(type(x) is int and x >= 0 for x in lens):
                raise _Refused
            starts = [sum(lens[:i]) for i in range(n + 1)]
            total = starts[-1]
            if origin is dict:
                names, key = _list(raw, "names"), _list(raw, "key", total)
                values = _list(raw, "values", total, _kind(get_args(inner)[1]))
                if len(names) > total or not all(type(k) is int and 0 <= k < len(names) for k in key):
                    raise _Refused
                kdec = _decoder(get_args(inner)[0])
                for i in set(range(len(names))) - set(key):  # names no entry uses are checked too
                    _ok(kdec, names[i])
                per_row = []
                for i in range(n):
                    pairs = [(names[key[j]], values[j]) for j in range(starts[i], starts[i + 1])]
                    try:
                        d = dict(pairs)
                    except TypeError:
                        raise _Refused from None
                    if len(d) != len(pairs):
                        raise _Refused
                    per_row.append(d)
            elif dataclasses.is_dataclass(args[0]):
                index = raw.get("index")
                if index is None:
                    items = _rows(raw.get("items"), args[0], total, total)
                    index = list(range(total))
                else:
                    index = _list(raw, "index", total)
                    if not all(type(k) is int and k >= 0 for k in index):
                        raise _Refused
                    items = _rows(raw.get("items"), args[0], total)
                    if any(k >= len(items) for k in index):
                        raise _Refused
                    for i in set(range(len(items))) - set(index):  # items no row uses are checked too
                        _ok(_decoder(args[0]), items[i])
                per_row = [[items[index[j]] for j in range(starts[i], starts[i + 1])] for i in range(n)]
            else:
                flat = _list(raw, "values", total, _kind(args[0]))
                per_row = [flat[starts[i]:starts[i + 1]] for i in range(n)]
        else:
            per_row = _list({"v": raw}, "v", n, _kind(hints[f.name]))
        for row, v in zip(rows, per_row, strict=True):
            row[f.name] = v
    return rows


def _refuse():
    raise _Refused


_DTYPES = {float: "<f8", int: "<i8", bool: "|b1"}


def _list(raw: dict, key: str, n: int | None = None, kind: type | None = int) -> list:
    """raw[key] as a list of n values: a list, or (numbers of the declared `kind`) an (n,) array."""
    v = raw.get(key)
    if is_array(v) and kind in _DTYPES and n is not None:
        ok = (v["dtype"] == _DTYPES[kind] and type(v["shape"]) is list and len(v["shape"]) == 1
              and type(v["shape"][0]) is int and v["shape"][0] == n and type(v["data"]) is bytes
              and len(v["data"]) == n * np.dtype(_DTYPES[kind]).itemsize)
        if not ok or (kind is bool and any(b > 1 for b in v["data"])):
            raise _Refused
        return np.frombuffer(v["data"], _DTYPES[kind]).tolist()
    if not isinstance(v, list) or (n is not None and len(v) != n):
        raise _Refused
    return v


def _kind(tp) -> type | None:
    inner = _bound_of(tp)[0]
    return inner if inner in _DTYPES else None


def _ok(dec, value) -> None:
    try:
        dec(value)
    except _Fail:
        raise _Refused from None


# (path of a column-table field in the message, its objects' type, the bound of the field)
_TABLES = {"nsl.pssg.graph": [(("regions",), Region)],
           "nsl.reasoner.assessment": [(("verdicts",), RegionVerdict), (("graph", "regions"), Region)]}


def _reference(table: Any, cls: type) -> list:
    """The field decoded by the per-item decoders from `_rows`; _Refused where they refuse."""
    rows = _rows(table, cls, MAX_REGIONS)
    try:
        return _decoder(Annotated[list[cls], Bound(max_len=MAX_REGIONS)])(rows)
    except _Fail:
        raise _Refused from None


def _check_equivalent(data: bytes) -> str:
    """decode(data) against the reference of each column-table field: the same objects, or both refused."""
    try:
        got, err = decode(data), None
    except SchemaError as exc:
        got, err = None, exc
        assert not exc.internal, str(exc)
    try:
        wire = msgpack.unpackb(data, raw=False)
    except Exception:  # noqa: BLE001 - bytes msgpack refuses: decode refused them too
        assert err is not None
        return "refused"
    if not isinstance(wire, dict) or not isinstance(wire.get("schema"), str) or wire["schema"] not in _TABLES:
        return "other"
    for path, cls in _TABLES[wire["schema"]]:
        node: Any = wire
        for k in path:
            node = node.get(k) if isinstance(node, dict) else None
        try:
            ref = _reference(node, cls)
        except _Refused:
            ref = None
        dotted = ".".join(path)
        if got is not None:
            obj = got
            for k in path:
                obj = getattr(obj, k)
            assert ref is not None, f"decode took {dotted}, the per-item decoders refuse it"
            assert_equal(obj, ref, dotted)
        elif err.field == dotted or err.field.startswith((dotted + ".", dotted + "[")):
            assert ref is None, f"decode refused {dotted} ({err}), the per-item decoders take it"
    return "decoded" if got is not None else "refused"


def test_mutated_tables_decode_as_their_rows_or_are_refused_by_both():
    seeds = seed_messages()
    rng = random.Random(11)
    mut = Mutator(rng)
    counts = {"decoded": 0, "refused": 0, "other": 0}
    for schema in _TABLES:
        for _ in range(1500):
            counts[_check_equivalent(mut.mutant(rng.choice(seeds[schema])))] += 1
    for msg in (_graph(), _assessment()):
        for _ in range(500):
            counts[_check_equivalent(mut.mutant(encode(msg)))] += 1
    assert counts["decoded"] > 300 and counts["refused"] > 300, counts  # both sides of the property ran
