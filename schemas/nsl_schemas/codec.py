"""msgpack encoding of the typed messages, and the validating decoder.

Wire form: one msgpack map holding the envelope (`schema`, `v`, `vehicle`, `frame_id`, `stamp_ns`,
`produced_ns`) and the body fields. numpy arrays travel as `{"dtype", "shape", "data"}`; a list
of dataclasses declared `Bound(columns=True)` travels as a column table (one list or array per
field, see "column tables" below) and decodes to the same objects.
`decode` checks every field against the message's dataclass declaration, so the dataclasses in
`messages.py` are the single definition of the wire contract. Whatever is wrong with the bytes,
`decode` raises `SchemaError` and nothing else.

Limits (docs/DESIGN.md#messages): a message is at most `MAX_MESSAGE_BYTES`; every `float` must be
finite and every `int` must fit in int64; strings, lists and maps are at most `DEFAULT_MAX_LEN`
long and arrays at most `DEFAULT_MAX_DIM` per dimension unless a field declares its own `Bound`
(``Annotated[list[Region], Bound(max_len=MAX_REGIONS)]``). A field over its bound is refused with a
SchemaError naming the field, before anything of its size is built.
"""

from __future__ import annotations

import bisect
import dataclasses
import hashlib
import inspect
import itertools
import math
import operator
import os
import sys
import types
import typing
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Union, get_args, get_origin, get_type_hints

import numpy as np

try:
    import msgpack
except ImportError:  # the segmenter's accelerator machine has numpy but no msgpack; only encode / decode use it
    msgpack = None

__all__ = [
    "SchemaError",
    "Bound",
    "encode",
    "decode",
    "register",
    "REGISTRY",
    "ENVELOPE_FIELDS",
    "MAX_MESSAGE_BYTES",
    "DEFAULT_MAX_LEN",
    "DEFAULT_MAX_DIM",
]

ENVELOPE_FIELDS = ("schema", "v", "vehicle", "frame_id", "stamp_ns", "produced_ns")
# Arrays of these dtypes may cross the wire; object arrays never do.
_ALLOWED_DTYPES = frozenset(
    np.dtype(t).str for t in ("u1", "u2", "u4", "u8", "i1", "i2", "i4", "i8", "f2", "f4", "f8", "?")
)
REGISTRY: dict[str, type] = {}

# A 8192 x 8192 RGB frame is 192 MiB; nothing larger is a message.
MAX_MESSAGE_BYTES = 256 * 2**20
DEFAULT_MAX_LEN = 4096  # str characters, bytes, list items, map entries, unless a field's Bound says
DEFAULT_MAX_DIM = 2**24  # per array dimension
_MAX_NDIM = 8
_INT64 = (-(2**63), 2**63 - 1)


@dataclasses.dataclass(frozen=True)
class Bound:
    """Decode-time limits of one field, attached as ``Annotated[type, Bound(...)]``.

    max_len: most characters / bytes / items / entries of a str, bytes, list, tuple or dict.
    max_shape: arrays: the number of dimensions and each one's maximum.
    finite: floats (scalars: default True) and float arrays (default False) must be finite.
    max_abs: floats: the largest magnitude that is physically meaningful (e.g. an altitude in m).
    unit_wire: "u1" / "u2": a float array of values in [0, 1] (probabilities) that travels as
        uint8 / uint16 steps of 1/255 / 1/65535 (`encode` rounds and clips, `decode` gives float32
        back: error at most half a step plus float32 rounding); float arrays sent as they are still
        decode. For fields of a message itself, not of nested structs.
    columns: a ``list[SomeDataclass]`` that travels as a column table (one list per field, see
        `_Table`) instead of one map per item; lists of dataclasses inside it travel the same way.
        `decode` builds the same objects.
    Applies to the outermost container; its items keep their own (default) bounds.
    """

    max_len: int | None = None
    max_shape: tuple[int, ...] | None = None
    finite: bool | None = None
    max_abs: float | None = None
    unit_wire: str | None = None
    columns: bool = False


class SchemaError(ValueError):
    """A message that does not match its schema.

    Attributes name what failed: `schema` (e.g. ``nsl.pssg.graph`` or ``?`` when unknown), `field`
    (a dotted path such as ``regions[3].area_m2``) and `expected`.
    """

    def __init__(self, schema: str, field: str, expected: str, got: str | None = None, *, internal: bool = False) -> None:
        self.schema, self.field, self.expected, self.got = schema, field, expected, got
        # True when the decoder itself failed on this input (a bug the fuzz test reports), not a check.
        self.internal = internal
        msg = f"{schema}: field {field!r}: expected {expected}"
        if got is not None:
            msg += f", got {got}"
        super().__init__(msg)


def register(cls: type) -> type:
    """Class decorator: makes a message dataclass known to `decode` by its SCHEMA name."""
    name = cls.SCHEMA  # type: ignore[attr-defined]
    if name in REGISTRY:
        raise RuntimeError(f"schema {name} registered twice")
    REGISTRY[name] = cls
    return cls


def _load_builder() -> tuple[Any, str]:
    """(the C module `_columns` or None, why not): the optional builder of the column tables' objects.

    setup.py records the SHA-256 of `_columns.c` in the module; when the source next to it no longer
    has that hash the module is stale and the Python path runs instead, with one RuntimeWarning (the
    test suite turns it into an error). Without a source file (an installed wheel) the module is
    trusted. NSL_CODEC_PURE=1 in the environment keeps the Python path.
    """
    if os.environ.get("NSL_CODEC_PURE", "") not in ("", "0"):
        return None, "off (NSL_CODEC_PURE is set)"
    try:
        from . import _columns as module
    except ImportError as exc:
        if not any(Path(__file__).parent.glob("_columns.*[!c]")):  # no binary beside the source
            return None, "not built"
        return None, f"not loadable ({exc})"
    source = Path(__file__).with_name("_columns.c")
    if source.is_file():
        built = getattr(module, "SOURCE_SHA256", "")
        have = hashlib.sha256(source.read_bytes()).hexdigest()
        if built != have:
            why = (f"nsl_schemas._columns is stale: built from a _columns.c with SHA-256 {built[:12] or '(none recorded)'},"
                   f" the source is {have[:12]}; rebuild it (make install, or python setup.py build_ext --inplace"
                   " in schemas/)")
            warnings.warn(why + "; using the pure-Python path", RuntimeWarning, stacklevel=3)
            return None, why
    return module, "built"


# The C builder `decode` uses for column tables, and `encode` for their number columns (`pack`);
# None: the Python code, the reference. Tests set it to None to compare both paths.
_C, BUILDER_STATUS = _load_builder()


# -- encoding -------------------------------------------------------------------------------------


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}
_PLAIN = frozenset({int, float, str, bool, bytes, type(None)})


def _pack_value(value: Any) -> Any:
    # Plain lists, tuples and maps of plain values go to msgpack as they are: a graph holds
    # thousands of them (posteriors, attribute maps) and rebuilding each cost most of `encode`.
    tp = type(value)
    if tp in _PLAIN:
        return value
    if tp is np.ndarray:
        return _pack_array(value)
    if tp is list or tp is tuple:
        for v in value:
            if type(v) not in _PLAIN:
                return [_pack_value(v) for v in value]
        return value
    if tp is dict:
        for v in value.values():
            if type(v) not in _PLAIN:
                return {k: _pack_value(v) for k, v in value.items()}
        return value
    names = _FIELD_NAMES.get(tp)
    if names is None and dataclasses.is_dataclass(value) and not isinstance(value, type):
        names = _FIELD_NAMES[tp] = tuple(f.name for f in dataclasses.fields(value))
    if names is not None:
        tables = _column_fields(tp)
        out = {}
        for n in names:
            v = getattr(value, n)
            out[n] = v if type(v) in _PLAIN else tables[n].pack(v) if n in tables else _pack_value(v)
        return out
    if isinstance(value, np.ndarray):
        return _pack_array(value)
    if isinstance(value, (list, tuple)):
        return [_pack_value(v) for v in value]
    if isinstance(value, dict):
        return {k: _pack_value(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value


def _pack_array(value: np.ndarray) -> dict[str, Any]:
    arr = np.ascontiguousarray(value)
    if arr.dtype.str not in _ALLOWED_DTYPES and arr.dtype.newbyteorder("<").str not in _ALLOWED_DTYPES:
        raise TypeError(f"array dtype {arr.dtype} cannot be sent")
    arr = arr.astype(arr.dtype.newbyteorder("<"), copy=False)
    # msgpack reads the array's buffer directly (one copy, into the message), not a tobytes() copy
    # first; a memoryview cannot be cast with a zero in its shape, nor is there anything to copy.
    data = memoryview(arr).cast("B") if arr.ndim and arr.size else arr.tobytes()
    return {"dtype": arr.dtype.str, "shape": list(arr.shape), "data": data}


# A message another message embeds (the graph inside an Assessment) keeps the bytes it was
# decoded from or encoded to under this attribute, and an embedding message splices them in
# instead of encoding it a second time. So messages are values: never mutate one once it has been
# encoded or decoded (build a new one, as every stage does).
_WIRE = "_nsl_wire"
_EMBEDDED: dict[int, frozenset[type]] = {}


def _embedded() -> frozenset[type]:
    """The registered message types some registered message has as a field."""
    got = _EMBEDDED.get(len(REGISTRY))
    if got is None:
        types_ = set()
        for cls in REGISTRY.values():
            for tp in _hints(cls).values():
                inner = _bound_of(tp)[0]
                for t in (inner, *get_args(inner)):
                    if isinstance(t, type) and getattr(t, "SCHEMA", None) in REGISTRY:
                        types_.add(t)
        got = _EMBEDDED[len(REGISTRY)] = frozenset(types_)
    return got


_UNIT_WIRE = {"u1": (np.dtype(np.uint8), 255.0), "u2": (np.dtype("<u2"), 65535.0)}


def _unit_fields(cls: type) -> dict[str, str]:
    """field name -> its `Bound.unit_wire`, for the fields of `cls` that declare one."""
    got = cls.__dict__.get("_nsl_unit_wire")
    if got is None:
        got = {n: b.unit_wire for n, tp in _hints(cls).items() if (b := _bound_of(tp)[1]).unit_wire}
        for n, w in got.items():
            if w not in _UNIT_WIRE:
                raise TypeError(f"{cls.__name__}.{n}: unit_wire must be one of {sorted(_UNIT_WIRE)}, got {w!r}")
        cls._nsl_unit_wire = got  # type: ignore[attr-defined]
    return got


def _column_fields(cls: type) -> dict[str, _Table]:
    """field name -> its column table, for the fields of dataclass `cls` declared `Bound(columns=True)`."""
    got = cls.__dict__.get("_nsl_columns")
    if got is None:
        got = {}
        try:
            hints = _hints(cls)
        except (NameError, TypeError):  # a dataclass from elsewhere, packed field by field, never with columns
            hints = {}
        for n, tp in hints.items():
            inner, bound = _bound_of(tp)
            if bound.columns:
                got[n] = _table(_column_item(inner, f"{cls.__name__}.{n}"))
        cls._nsl_columns = got  # type: ignore[attr-defined]
    return got


def _column_item(tp: Any, where: str) -> type:
    """The dataclass S of a ``list[S]`` declared `Bound(columns=True)` (TypeError for anything else)."""
    args = get_args(tp)
    if get_origin(tp) is list and len(args) == 1 and dataclasses.is_dataclass(args[0]):
        return args[0]
    raise TypeError(f"{where}: Bound(columns=True) needs list[SomeDataclass], got {tp!r}")


def _to_unit(arr: np.ndarray, wire: str) -> np.ndarray:
    """Values in [0, 1] -> unsigned round(v * steps); outside [0, 1] (or NaN) clipped to the ends."""
    dtype, steps = _UNIT_WIRE[wire]
    q = np.empty(arr.shape, np.float32)  # float32 passes in place: numpy's mixed-type loops are several times slower
    np.multiply(arr, np.float32(steps), out=q)
    q += np.float32(0.5)
    np.clip(q, np.float32(0.0), np.float32(steps), out=q)  # a third of fmax + fmin's time; NaN stays NaN ...
    q[np.isnan(q)] = 0  # ... and goes to 0 here
    return q.astype(dtype)


def _body(data: bytes, cls: type) -> bytes | None:
    """The map of `data` (an encoded `cls`) without its leading "schema" and "v" entries: what the
    message is as a field of another (the wire form `_pack_value` gives). None when `data` does not
    start with them as `encode` writes them (bytes received from another encoder)."""
    head = data[0] if data else 0
    if 0x80 <= head <= 0x8F:
        n, at = head & 0x0F, 1
    elif head == 0xDE:
        n, at = int.from_bytes(data[1:3], "big"), 3
    elif head == 0xDF:
        n, at = int.from_bytes(data[1:5], "big"), 5
    else:
        return None
    envelope = msgpack.packb("schema") + msgpack.packb(cls.SCHEMA) + msgpack.packb("v") + msgpack.packb(cls.VERSION)
    if n < 2 or data[at:at + len(envelope)] != envelope:
        return None
    return msgpack.Packer().pack_map_header(n - 2) + data[at + len(envelope):]


def encode(message: Any) -> bytes:
    """Typed message -> msgpack bytes (envelope first)."""
    cls = type(message)
    if getattr(cls, "SCHEMA", None) not in REGISTRY:
        raise TypeError(f"{cls.__name__} is not a registered message type")
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = tuple(f.name for f in dataclasses.fields(message))
    embedded = _embedded()
    unit = _unit_fields(cls)
    tables = _column_fields(cls)
    wire: dict[str, Any] = {"schema": cls.SCHEMA, "v": cls.VERSION}
    spliced: dict[str, bytes] = {}
    for n in names:
        v = getattr(message, n)
        if type(v) in _PLAIN:
            wire[n] = v
            continue
        if n in unit and isinstance(v, np.ndarray) and v.dtype.kind == "f":
            wire[n] = _pack_array(_to_unit(v, unit[n]))
            continue
        if n in tables:
            wire[n] = tables[n].pack(v)
            continue
        if type(v) in embedded:
            cached = vars(v).get(_WIRE)
            body = _body(cached if cached is not None else encode(v), type(v))
            if body is not None:
                wire[n] = spliced[n] = body
                continue
        wire[n] = _pack_value(v)
    if spliced:
        packer = msgpack.Packer(use_bin_type=True)
        parts = [packer.pack_map_header(len(wire))]
        for k, v in wire.items():
            parts.append(packer.pack(k))
            parts.append(spliced[k] if k in spliced else packer.pack(v))
        out = b"".join(parts)
    else:
        out = msgpack.packb(wire, use_bin_type=True)
    if cls in embedded:
        vars(message)[_WIRE] = out
    return out


# -- decoding -------------------------------------------------------------------------------------


def _describe(value: Any) -> str:
    # Never the repr of a whole container: it may be deep or millions of items long.
    if isinstance(value, (list, tuple, dict)):
        return f"{type(value).__name__} of {len(value)} item(s)"
    if isinstance(value, (str, bytes, bytearray)) and len(value) > 40:
        return f"{type(value).__name__} {value[:40]!r}... ({len(value)} long)"
    text = repr(value)
    return f"{type(value).__name__} {text[:40]}{'...' if len(text) > 40 else ''}"


def _short(key: Any) -> str:
    text = str(key)
    return text if len(text) <= 40 else text[:40] + "..."


def _hints(cls: type) -> dict[str, Any]:
    cached = cls.__dict__.get("_nsl_hints")
    if cached is None:
        cached = get_type_hints(cls, vars(sys.modules[cls.__module__]), include_extras=True)
        cls._nsl_hints = cached  # type: ignore[attr-defined]
    return cached


class _Fail(Exception):
    """Raised inside the compiled decoders; `segments` is the path, innermost first.

    `row`: inside a column table (`_Table`), the row (or a column's item) the failure is in, which
    the enclosing column turns into a path segment; None everywhere else.
    """

    __slots__ = ("segments", "expected", "got", "row")

    def __init__(self, expected: str, got: str | None = None, segment: str = "") -> None:
        self.segments = [segment] if segment else []
        self.expected, self.got = expected, got
        self.row: int | None = None


def _located(exc: _Fail, segment: str) -> _Fail:
    exc.segments.append(segment)
    return exc


# Decoders are compiled once per declared type: decoding a graph with thousands of relations must
# not re-inspect type hints for every value (it did, and cost ~100 ms a frame).
_DECODERS: dict[Any, Callable[[Any], Any]] = {}


def _decoder(tp: Any) -> Callable[[Any], Any]:
    fn = _DECODERS.get(tp)
    if fn is None:
        fn = _DECODERS[tp] = _build_decoder(tp)
    return fn


def _bool_decoder(value: Any) -> bool:
    if isinstance(value, bool):
        return value
    raise _Fail("bool", _describe(value))


def _int_decoder() -> Callable[[Any], Any]:
    lo, hi = _INT64

    def dec(value: Any) -> Any:
        if isinstance(value, int) and not isinstance(value, bool):
            if lo <= value <= hi:
                return value
            raise _Fail("int in the int64 range", _describe(value))
        raise _Fail("int", _describe(value))

    return dec


def _float_decoder(finite: bool, max_abs: float | None = None) -> Callable[[Any], Any]:
    def dec(value: Any) -> Any:
        if isinstance(value, float):
            if finite and not math.isfinite(value):
                raise _Fail("finite float", repr(value))
        elif isinstance(value, int) and not isinstance(value, bool):
            value = float(value)  # msgpack ints are at most 64 bits: always a finite float
        else:
            raise _Fail("finite float" if finite else "float", _describe(value))
        if max_abs is not None and not abs(value) <= max_abs:
            raise _Fail(f"finite float of magnitude at most {max_abs:g}", repr(value))
        return value

    return dec


def _sized(name: str, accept: type, max_len: int) -> Callable[[Any], Any]:
    def dec(value: Any) -> Any:
        if not isinstance(value, accept):
            raise _Fail(name, _describe(value))
        if len(value) > max_len:
            raise _Fail(f"{name} of at most {max_len}", f"length {len(value)}")
        return value

    return dec


def _bulk_kind(tp: Any) -> type | None:
    """`float` or `int` when items of type `tp` may be checked in bulk (default bounds), else None."""
    inner, bound = _bound_of(tp)
    if inner is float and bound.finite is not False and bound.max_abs is None:
        return float
    if inner is int:
        return int
    return None


def _bulk_ok(values: Any, kind: type) -> bool:
    """True when every item of `values` (a list, or a dict's values) already is a valid `kind`.

    False means "check them one by one", never "invalid": the per-item decoders decide and word
    the error. One C-level pass instead of a Python call per item: a graph holds thousands of
    floats. A sum of finite floats is finite unless it overflows (then the slow path accepts).
    """
    types_ = set(map(type, values))
    if not types_:
        return True
    if not types_ <= {kind}:
        return False
    if kind is float:
        return math.isfinite(sum(values))
    lo, hi = _INT64
    return lo <= min(values) and max(values) <= hi


def _bound_of(tp: Any) -> tuple[Any, Bound]:
    """(type without Annotated, its Bound or the default one)."""
    if get_origin(tp) is Annotated:
        inner, *meta = get_args(tp)
        bounds = [m for m in meta if isinstance(m, Bound)]
        return inner, bounds[0] if bounds else Bound()
    return tp, Bound()


def _build_decoder(tp: Any) -> Callable[[Any], Any]:
    tp, bound = _bound_of(tp)
    return _build_bounded(tp, bound)


def _build_bounded(tp: Any, bound: Bound) -> Callable[[Any], Any]:
    if bound.columns:
        return _columns_decoder(tp, bound)
    origin = get_origin(tp)
    if origin in (Union, types.UnionType):
        options = get_args(tp)
        nullable = type(None) in options
        # A union's bound applies to each of its options (`Annotated[np.ndarray | None, Bound(...)]`).
        non_none = [_decoder(Annotated[o, bound]) for o in options if o is not type(None)]
        name = _type_name(tp)
        if len(non_none) == 1:
            inner = non_none[0]

            def optional(value: Any) -> Any:
                if value is None:
                    if nullable:
                        return None
                    raise _Fail(name, "nil")
                return inner(value)

            return optional

        # The first option that takes a value of each plain type: tried first, the full loop on failure.
        plain = [o for o in options if o is not type(None)]
        first: dict[type, Callable[[Any], Any]] = {}
        for t, takers in ((bool, (bool,)), (int, (int, float)), (float, (float,)), (str, (str,)), (bytes, (bytes,))):
            for o, dec in zip(plain, non_none, strict=True):
                if _bound_of(o)[0] in takers:
                    first[t] = dec
                    break

        def union(value: Any) -> Any:
            if value is None:
                if nullable:
                    return None
                raise _Fail(name, "nil")
            quick = first.get(type(value))
            if quick is not None:
                try:
                    return quick(value)
                except _Fail:
                    pass
            specific = None
            for option in non_none:
                try:
                    return option(value)
                except _Fail as exc:  # an option of the right type but out of its bounds says more
                    if specific is None and any(w in exc.expected for w in ("finite", "at most", "int64")):
                        specific = exc
            if specific is not None:
                raise specific
            raise _Fail(name, _describe(value))

        return union
    if origin is typing.Literal:
        allowed = get_args(tp)

        def literal(value: Any) -> Any:
            if value in allowed:
                return value
            raise _Fail(f"one of {list(allowed)}", _describe(value))

        return literal
    if tp is Any:
        return lambda value: value
    if tp is np.ndarray:
        return _array_decoder(bound)
    if tp is bool:
        return _bool_decoder
    if tp is int:
        return _int_decoder()
    if tp is float:
        return _float_decoder(bound.finite is not False, bound.max_abs)
    if tp is str:
        return _sized("str", str, bound.max_len or DEFAULT_MAX_LEN)
    if tp is bytes:
        return _sized("bytes", bytes, bound.max_len or DEFAULT_MAX_LEN)
    if origin in (list, tuple):
        return _sequence_decoder(tp, origin, bound.max_len or DEFAULT_MAX_LEN)
    if origin is dict:
        return _dict_decoder(tp, bound.max_len or DEFAULT_MAX_LEN)
    if dataclasses.is_dataclass(tp):
        return _struct_decoder(tp)

    def unsupported(value: Any) -> Any:
        raise _Fail(f"a supported type (schema declares {tp!r})")

    return unsupported


def _sequence_decoder(tp: Any, origin: Any, max_len: int) -> Callable[[Any], Any]:
    args = get_args(tp)
    name = _type_name(tp)
    if origin is tuple and args and args[-1] is not Ellipsis:
        items = [_decoder(a) for a in args]
        n = len(items)
        kinds = {_bulk_kind(a) for a in args}
        bulk = kinds.pop() if len(kinds) == 1 else None

        def fixed(value: Any) -> Any:
            if not isinstance(value, list):
                raise _Fail(name, _describe(value))
            if len(value) != n:
                raise _Fail(f"{n} items", f"{len(value)} items")
            if bulk is not None and _bulk_ok(value, bulk):
                return tuple(value)
            out = []
            for i, (dec, v) in enumerate(zip(items, value, strict=True)):
                try:
                    out.append(dec(v))
                except _Fail as exc:
                    raise _located(exc, f"[{i}]") from None
            return tuple(out)

        return fixed
    item = _decoder(args[0] if args else Any)
    as_tuple = origin is tuple
    bulk = _bulk_kind(args[0]) if args else None

    def sequence(value: Any) -> Any:
        if not isinstance(value, list):
            raise _Fail(name, _describe(value))
        if len(value) > max_len:
            raise _Fail(f"at most {max_len} items", f"{len(value)} items")
        if bulk is not None and _bulk_ok(value, bulk):
            return tuple(value) if as_tuple else value
        try:
            out = [item(v) for v in value]
        except _Fail as exc:  # find which item failed only on the error path
            for i, v in enumerate(value):
                try:
                    item(v)
                except _Fail as again:
                    raise _located(again, f"[{i}]") from None
            raise exc from None
        return tuple(out) if as_tuple else out

    return sequence


def _dict_decoder(tp: Any, max_len: int) -> Callable[[Any], Any]:
    kt, vt = get_args(tp) or (Any, Any)
    key_dec, val_dec = _decoder(kt), _decoder(vt)
    name = _type_name(tp)
    key_inner, key_bound = _bound_of(kt)
    key_max = key_bound.max_len or DEFAULT_MAX_LEN
    bulk = _bulk_kind(vt) if key_inner is str else None

    def mapping(value: Any) -> Any:
        if not isinstance(value, dict):
            raise _Fail(name, _describe(value))
        if len(value) > max_len:
            raise _Fail(f"at most {max_len} entries", f"{len(value)} entries")
        if (bulk is not None and set(map(type, value)) <= {str} and _bulk_ok(value.values(), bulk)
                and max(map(len, value), default=0) <= key_max):
            return value
        out = {}
        for k, v in value.items():
            try:
                dk = key_dec(k)
            except _Fail as exc:
                raise _located(exc, ".<key>") from None
            try:
                out[dk] = val_dec(v)
            except _Fail as exc:
                raise _located(exc, f".{_short(k)}") from None
        return out

    return mapping


_MISSING = object()


def _struct_decoder(cls: type) -> Callable[[Any], Any]:
    hints = _hints(cls)
    fields = []
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        optional = f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        fields.append((f.name, _decoder(hints[f.name]), optional, _type_name(hints[f.name])))
    name = cls.__name__

    def struct(value: Any) -> Any:
        if not isinstance(value, dict):
            raise _Fail(f"map for {name}", _describe(value))
        kwargs = {}
        for fname, dec, optional, tname in fields:
            v = value.get(fname, _MISSING)
            if v is _MISSING:
                if optional:
                    continue  # a field added in a later minor version
                raise _Fail(f"{tname} (field is missing)", None, f".{fname}")
            try:
                kwargs[fname] = dec(v)
            except _Fail as exc:
                raise _located(exc, f".{fname}") from None
        try:
            return cls(**kwargs)
        except (TypeError, ValueError, ArithmeticError, IndexError) as exc:  # __post_init__ invariants
            raise _Fail(f"valid {name}", str(exc)[:300]) from None

    return struct


# -- column tables --------------------------------------------------------------------------------
#
# A field declared ``Annotated[list[S], Bound(columns=True)]`` (S a dataclass) travels as
#     {"rows": N, "cols": {field of S: its column}}
# with one column per field of S, by the field's declared type:
#     list[S2] / tuple[S2, ...]    {"len": [N counts], "items": a table of S2, "index": [...]}
#                                  "index" (optional): the items row of each item, so an object
#                                  several rows share (the reasoner shares its facts) travels once
#     other list[X] / tuple[X, ...]  {"len": [N counts], "values": [the rows' items, concatenated]}
#     tuple[X1, ..., Xk]           {"values": [N * k items, row after row]}
#     dict[K, V]                   {"len": [N counts], "names": [distinct keys], "key": [index into
#                                  names, per entry], "values": [per entry]}; where every row has
#                                  the same keys in the same order only {"names", "values"}
#     anything else                [N values], each in the field's own wire form
# where every list of numbers (counts, indices, values) is one little-endian array instead when its
# values all have the declared type (`_pack_vector`). msgpack then unpacks a few arrays and lists
# instead of a map per object, a column is checked at once (numpy, or one C-level pass over a
# list's types, `_bulk_ok`; the per-item decoders word any error) and the objects are built by one
# keyword call each (`_row_builder`), no decoder call per value. A value that fails a check is
# named by its place among the objects (``regions[3].posterior[2]``), a malformed table by its wire
# path (``regions.cols.posterior.len``).

_TABLES: dict[type, _Table] = {}


def _table(cls: type) -> _Table:
    got = _TABLES.get(cls)
    if got is None:
        got = _TABLES[cls] = _Table(cls)  # registered before its columns: a struct may nest itself
        got.build_columns()
    return got


def _columns_decoder(tp: Any, bound: Bound) -> Callable[[Any], Any]:
    table = _table(_column_item(tp, repr(tp)))
    most = bound.max_len or DEFAULT_MAX_LEN

    def columns(value: Any) -> list:
        try:
            return table.unpack(value, most)
        except _Fail as exc:
            if exc.row is not None:
                exc.segments.append(f"[{exc.row}]")
                exc.row = None
            raise

    return columns


def _plain_list(values: list) -> list:
    """`values` as msgpack takes them (plain values pass as they are)."""
    if set(map(type, values)) <= _PLAIN:
        return values
    return [_pack_value(v) for v in values]


def _bulk_checker(tp: Any) -> Callable[[list], bool] | None:
    """A check that every item of a list already is a valid, final `tp` (True), or None where items
    of `tp` must go through their decoder. False, like `_bulk_ok`, means "decode them one by one"."""
    inner, bound = _bound_of(tp)
    if inner is float:
        finite, most = bound.finite is not False, bound.max_abs
        if not finite:
            return lambda vs: set(map(type, vs)) <= {float} and (most is None or not vs or max(map(abs, vs)) <= most)
        if most is None:
            return lambda vs: _bulk_ok(vs, float)
        return lambda vs: _bulk_ok(vs, float) and (not vs or max(map(abs, vs)) <= most)
    if inner is int:
        return lambda vs: _bulk_ok(vs, int)
    if inner is bool:
        return lambda vs: set(map(type, vs)) <= {bool}
    if inner is str:
        most_len = bound.max_len or DEFAULT_MAX_LEN

        def strs(vs: list) -> bool:
            if _C is not None and type(vs) is list:
                return _C.strs_ok(vs, most_len)
            return set(map(type, vs)) <= {str} and (not vs or max(map(len, vs)) <= most_len)

        return strs
    if get_origin(inner) in (Union, types.UnionType):
        # Values of a plain type that the union's decoder returns as they are (the first option
        # taking that type is that type: `int | float` keeps an int, `float | int` would convert it).
        checks: dict[type, Callable[[list], bool]] = {}
        options = [o for o in get_args(inner) if o is not type(None)]
        for t, takers in ((bool, (bool,)), (int, (int, float)), (float, (float,)), (str, (str,))):
            first = next((o for o in options if _bound_of(o)[0] in takers), None)
            if first is t:
                check = _bulk_checker(Annotated[t, bound])
                if check is not None:
                    checks[t] = check
        if type(None) in get_args(inner):
            checks[type(None)] = lambda vs: True
        if not checks:
            return None

        def union(vs: list) -> bool:
            present = set(map(type, vs))
            if not present <= checks.keys():
                return False
            if len(present) == 1:
                return checks[present.pop()](vs)
            return all(checks[t]([v for v in vs if type(v) is t]) for t in present)

        return union
    return None


def _checked(values: list, dec: Callable[[Any], Any], bulk: Callable[[list], bool] | None) -> list:
    """`values` decoded item by item, unless `bulk` passes them as they are; a failure's `row` is
    the index of the failing item in `values`."""
    if bulk is not None and bulk(values):
        return values
    try:
        return [dec(v) for v in values]
    except _Fail:  # find which item failed only on the error path
        for i, v in enumerate(values):
            try:
                dec(v)
            except _Fail as exc:
                exc.row = i
                raise
        raise


def _as_list(value: Any, n: int | None, what: str, segment: str) -> list:
    if not isinstance(value, list):
        raise _Fail(f"list of {what}", _describe(value), segment)
    if n is not None and len(value) != n:
        raise _Fail(f"{n} {what}", f"{len(value)}", segment)
    return value


# Numbers in a column travel as one little-endian array when every value has the declared Python
# type (one buffer for numpy to check, one tolist() to build), else as a plain list that the
# per-item decoders check and convert (an int where a float is declared becomes a float).
_VECTOR_DTYPES = {float: np.dtype("<f8"), int: np.dtype("<i8"), bool: np.dtype("?")}


def _vector_kind(tp: Any) -> tuple[type, bool, float | None] | None:
    """(float, int or bool; must be finite; largest magnitude) when values of declared type `tp`
    may travel as an array, else None."""
    inner, bound = _bound_of(tp)
    return (inner, bound.finite is not False, bound.max_abs) if inner in (float, int, bool) else None


def _pack_vector(values: list, kind: tuple[type, bool, float | None] | type | None) -> Any:
    if isinstance(kind, tuple):
        kind = kind[0]
    if kind is not None and _C is not None:
        try:
            data = _C.pack(values, _VECTOR_CODES[kind])
        except OverflowError:
            return _plain_list(values)
        if data is None:
            return _plain_list(values)
        return {"dtype": _VECTOR_DTYPES[kind].str, "shape": [len(values)], "data": data}
    if kind is not None and set(map(type, values)) <= {kind}:
        try:
            arr = np.array(values, dtype=_VECTOR_DTYPES[kind])
        except OverflowError:  # an int past int64 goes as a list, and the decoder refuses it by name
            return _plain_list(values)
        return {"dtype": arr.dtype.str, "shape": [len(values)], "data": arr.tobytes()}
    return _plain_list(values)


def _vector_array(raw: dict, n: int, kind: type, segment: str) -> np.ndarray:
    """The (n,) array of a column's array map (structural failures named by `segment`)."""
    return np.frombuffer(_vector_data(raw, n, kind, segment), _VECTOR_DTYPES[kind])


_VECTOR_CODES = {float: "f", int: "i", bool: "?"}  # _columns.vector's names of the dtypes


def _vector_data(raw: dict, n: int, kind: type, segment: str) -> bytes:
    """The data bytes of a column's array map of n values of `kind`, checked against its dtype and shape."""
    dtype = _VECTOR_DTYPES[kind]
    if len(raw) != 3 or "dtype" not in raw or "shape" not in raw or "data" not in raw:
        raise _Fail("array map {dtype, shape, data} or a list", _describe(raw), segment)
    if raw["dtype"] != dtype.str:
        raise _Fail(f"dtype {dtype.str!r}", _describe(raw["dtype"]), f"{segment}.dtype")
    shape = raw["shape"]
    if type(shape) is not list or len(shape) != 1 or type(shape[0]) is not int or shape[0] != n:
        raise _Fail(f"shape [{n}]", _describe(shape), f"{segment}.shape")
    data = raw["data"]
    if type(data) is not bytes or len(data) != n * dtype.itemsize:
        raise _Fail(f"{n * dtype.itemsize} bytes for shape [{n}] of {dtype.str}",
                    f"{len(data)} bytes" if type(data) is bytes else _describe(data), f"{segment}.data")
    return data


def _vector(raw: Any, n: int, what: str, segment: str, vec: tuple[type, bool, float | None] | None,
            dec: Callable[[Any], Any], bulk: Callable[[list], bool] | None) -> list:
    """A column's `n` values as Python objects, from an array map (`vec`: `_vector_kind`) or a list;
    a value that fails its check sets `row` to its index (worded by `dec`, the per-item decoder)."""
    if vec is None or not isinstance(raw, dict):
        return _checked(_as_list(raw, n, what, segment), dec, bulk)
    kind, finite, max_abs = vec
    if _C is not None:
        fl = kind is float
        got = _C.vector(_vector_data(raw, n, kind, segment), _VECTOR_CODES[kind], fl and finite,
                        max_abs if fl else None, None, None)
        if got is not None:
            return got
    arr = _vector_array(raw, n, kind, segment)
    if kind is bool:
        bad = np.flatnonzero(arr.view(np.uint8) > 1)
        if bad.size:
            exc = _Fail("bool", f"byte {int(arr.view(np.uint8)[bad[0]])}")
            exc.row = int(bad[0])
            raise exc
    values = arr.tolist()
    if kind is float and n and ((finite and not np.isfinite(arr).all())
                                or (max_abs is not None and not float(np.abs(arr).max()) <= max_abs)):
        _checked(values, dec, None)  # names the first value out of its bounds
    return values


def _int_vector(raw: Any, n: int | None, what: str, segment: str, lo: int = 0, hi: int | None = None) -> list[int]:
    """`n` ints in [lo, hi] (counts, indices), from an array map or a list; the first bad one is named."""
    if isinstance(raw, dict):
        if n is None:
            raise _Fail(f"list of {what}", _describe(raw), segment)
        if _C is not None:
            got = _C.vector(_vector_data(raw, n, int, segment), "i", False, None, lo, hi)
            if got is not None:
                return got
        arr = _vector_array(raw, n, int, segment)
        if not n or (int(arr.min()) >= lo and (hi is None or int(arr.max()) <= hi)):
            return arr.tolist()
        value = arr.tolist()
    else:
        value = _as_list(raw, n, what, segment)
        if _bulk_ok(value, int) and (not value or (min(value) >= lo and (hi is None or max(value) <= hi))):
            return value
    for i, v in enumerate(value):
        if type(v) is not int:
            raise _Fail("int", _describe(v), f"{segment}[{i}]")
        if v < lo or (hi is not None and v > hi):
            raise _Fail(f"int in [{lo}, {hi}]" if hi is not None else f"int of at least {lo}", repr(v), f"{segment}[{i}]")
    raise AssertionError("unreachable")


def _row_of(offsets: list[int], item: int) -> int:
    """The row whose items (offsets[row] <= i < offsets[row + 1]) hold item i."""
    return bisect.bisect_right(offsets, item) - 1


class _Column:
    """One field of a table: `pack` turns the field's values (one per row) into the column's wire
    form, `unpack` checks that form and gives the values back. A failure in one row's value sets
    `_Fail.row` (its path segments relative to that row's field); a malformed column leaves it None
    (segments relative to the column)."""

    def __init__(self, name: str, tp: Any, default: Callable[[], Any] | None) -> None:
        self.name, self.tp, self.default = name, tp, default
        self.tname = _type_name(tp)

    def defaults(self, rows: int) -> list:
        return [self.default() for _ in range(rows)]


class _ValueColumn(_Column):
    def __init__(self, name: str, tp: Any, default: Callable[[], Any] | None) -> None:
        super().__init__(name, tp, default)
        self.dec, self.bulk, self.kind = _decoder(tp), _bulk_checker(tp), _vector_kind(tp)

    def pack(self, values: list) -> Any:
        return _pack_vector(values, self.kind)

    def unpack(self, raw: Any, rows: int) -> list:
        return _vector(raw, rows, f"{self.tname} values (one per row)", "", self.kind, self.dec, self.bulk)


class _FixedColumn(_Column):
    """tuple[X1, ..., Xk]: the rows' items, row after row."""

    def __init__(self, name: str, tp: Any, default: Callable[[], Any] | None) -> None:
        super().__init__(name, tp, default)
        args = get_args(tp)
        self.k = len(args)
        self.decs = [_decoder(a) for a in args]
        same = len(set(args)) == 1
        self.bulk = _bulk_checker(args[0]) if same else None
        self.kind = _vector_kind(args[0]) if same else None

    def pack(self, values: list) -> Any:
        k = self.k
        if not (set(map(type, values)) <= {tuple, list} and set(map(len, values)) <= {k}):
            bad = next(v for v in values if type(v) not in (tuple, list) or len(v) != k)
            raise ValueError(f"{self.name}: expected a {k}-tuple, got {_describe(bad)}")
        return {"values": _pack_vector(list(itertools.chain.from_iterable(values)), self.kind)}

    def unpack(self, raw: Any, rows: int) -> list:
        if not isinstance(raw, dict):
            raise _Fail("map {values}", _describe(raw))
        k = self.k
        decs = self.decs
        try:
            if self.kind is not None:
                flat = _vector(raw.get("values"), rows * k, f"items ({rows} rows of {k})", ".values", self.kind,
                               decs[0], self.bulk)
            else:  # mixed types: each position its own decoder
                flat = _as_list(raw.get("values"), rows * k, f"items ({rows} rows of {k})", ".values")
                out = []
                for j, v in enumerate(flat):
                    try:
                        out.append(decs[j % k](v))
                    except _Fail as exc:
                        exc.row = j
                        raise
                flat = out
        except _Fail as exc:
            if exc.row is None:
                raise
            exc.segments.append(f"[{exc.row % k}]")
            exc.row //= k
            raise
        if not k:
            return [() for _ in range(rows)]
        return list(zip(*[iter(flat)] * k, strict=True))


def _counts(raw: Any, rows: int, most: int, noun: str = "items") -> list[int]:
    """The offsets (rows + 1) of the rows' items from the column's "len" counts (each <= most)."""
    lens = _int_vector(raw.get("len"), rows, f"{noun} counts (one per row)", ".len")
    if _C is not None:
        got = _C.offsets(lens, most)  # the offsets, or the first row over `most`
        if type(got) is list:
            return got
        row = got
    elif lens and max(lens) > most:
        row = next(i for i, n in enumerate(lens) if n > most)
    else:
        return list(itertools.accumulate(lens, initial=0))
    exc = _Fail(f"at most {most} {noun}", f"{lens[row]} {noun}")
    exc.row = row
    raise exc


class _ListColumn(_Column):
    """list[X] / tuple[X, ...] of plain items: counts, and every row's items concatenated."""

    def __init__(self, name: str, tp: Any, default: Callable[[], Any] | None, most: int) -> None:
        super().__init__(name, tp, default)
        args = get_args(tp)
        item = args[0] if args else Any
        self.as_tuple = get_origin(tp) is tuple
        self.most = most
        self.dec, self.bulk, self.kind = _decoder(item), _bulk_checker(item), _vector_kind(item)

    def pack(self, values: list) -> Any:
        return {"len": _pack_vector(list(map(len, values)), int),
                "values": _pack_vector(list(itertools.chain.from_iterable(values)), self.kind)}

    def unpack(self, raw: Any, rows: int) -> list:
        if not isinstance(raw, dict):
            raise _Fail("map {len, values}", _describe(raw))
        offs = _counts(raw, rows, self.most)
        try:
            flat = _vector(raw.get("values"), offs[-1], "items (the counts' sum)", ".values", self.kind, self.dec,
                           self.bulk)
        except _Fail as exc:
            if exc.row is None:
                raise
            row = _row_of(offs, exc.row)
            exc.segments.append(f"[{exc.row - offs[row]}]")
            exc.row = row
            raise
        if _C is not None:
            return _C.split(flat, offs, self.as_tuple)
        out = [flat[a:b] for a, b in itertools.pairwise(offs)]
        return list(map(tuple, out)) if self.as_tuple else out


class _DictColumn(_Column):
    """dict[K, V]. Where every row has the same keys in the same order: {"names": those keys,
    "values": row after row}; else also counts and, per entry, an index into the distinct keys."""

    def __init__(self, name: str, tp: Any, default: Callable[[], Any] | None, most: int) -> None:
        super().__init__(name, tp, default)
        kt, vt = get_args(tp) or (Any, Any)
        self.most = most
        self.kdec, self.kbulk = _decoder(kt), _bulk_checker(kt)
        self.vdec, self.vbulk, self.vkind = _decoder(vt), _bulk_checker(vt), _vector_kind(vt)

    def pack(self, values: list) -> Any:
        flat = _pack_vector(list(itertools.chain.from_iterable(map(dict.values, values))), self.vkind)
        first = list(values[0]) if values else []
        if all(map(first.__eq__, map(list, values))):
            return {"names": _plain_list(first), "values": flat}
        names: dict[Any, int] = {}
        key = [names.setdefault(k, len(names)) for d in values for k in d]
        return {"len": _pack_vector(list(map(len, values)), int), "names": _plain_list(list(names)),
                "key": _pack_vector(key, int), "values": flat}

    def unpack(self, raw: Any, rows: int) -> list:
        if not isinstance(raw, dict):
            raise _Fail("map {names, values} or {len, names, key, values}", _describe(raw))
        names = _as_list(raw.get("names"), None, "keys", ".names")
        uniform = "key" not in raw and "len" not in raw
        if uniform:
            width = len(names)
            if width > self.most:
                exc = _Fail(f"at most {self.most} entries", f"{width} entries")
                if not rows:
                    raise _Fail(f"at most {self.most} keys", f"{width}", ".names")
                exc.row = 0
                raise exc
            total = rows * width
            key = list(range(width)) * rows
            offs = list(range(0, total + 1, width)) if width else [0] * (rows + 1)
        else:
            offs = _counts(raw, rows, self.most, "entries")
            total = offs[-1]
            if len(names) > total:
                raise _Fail(f"at most {total} distinct keys (the entries)", f"{len(names)}", ".names")
            key = _int_vector(raw.get("key"), total, "key indices (one per entry)", ".key", 0, len(names) - 1)
        try:
            names = _checked(names, self.kdec, self.kbulk)
        except _Fail as exc:
            entry = exc.row if uniform and rows else key.index(exc.row) if exc.row in key else None
            if entry is None:  # a key no entry uses
                exc.segments.append(f".names[{exc.row}]")
                exc.row = None
                raise exc from None
            exc.segments.append(".<key>")
            exc.row = _row_of(offs, entry)
            raise
        try:
            values = _vector(raw.get("values"), total, "values (one per entry)", ".values", self.vkind, self.vdec,
                             self.vbulk)
        except _Fail as exc:
            if exc.row is None:
                raise
            exc.segments.append(f".{_short(names[key[exc.row]])}")
            exc.row = _row_of(offs, exc.row)
            raise
        if uniform:
            if len(set(names)) != len(names):
                raise _Fail("distinct keys", f"{len(names) - len(set(names))} repeated", ".names")
            if not width:
                return [{} for _ in range(rows)]
            if _C is not None:
                return _C.uniform_dicts(names, values, rows)
            return list(map(dict, map(zip, itertools.repeat(names, rows), zip(*[iter(values)] * width, strict=True))))
        keys = list(map(names.__getitem__, key))
        if _C is not None:
            out = _C.keyed_dicts(keys, values, offs)
        else:
            out = [dict(zip(keys[a:b], values[a:b], strict=True)) for a, b in itertools.pairwise(offs)]
        if sum(map(len, out)) != total:
            row = next(i for i, d in enumerate(out) if len(d) != offs[i + 1] - offs[i])
            exc = _Fail("distinct keys", f"{offs[row + 1] - offs[row] - len(out[row])} repeated")
            exc.row = row
            raise exc
        return out


class _ItemsColumn(_Column):
    """list[S2] / tuple[S2, ...] of dataclasses: counts and a table of the items (each once)."""

    def __init__(self, name: str, tp: Any, default: Callable[[], Any] | None, most: int) -> None:
        super().__init__(name, tp, default)
        self.as_tuple = get_origin(tp) is tuple
        self.most = most
        self.sub = _table(get_args(tp)[0])

    def pack(self, values: list) -> Any:
        flat = list(itertools.chain.from_iterable(values))
        ids = list(map(id, flat))
        unique = dict(zip(ids, flat, strict=True))  # each object once, in the order of its first use
        out = {"len": _pack_vector(list(map(len, values)), int)}
        if len(unique) < len(flat):
            position = dict(zip(unique, range(len(unique)), strict=True))
            out["items"] = self.sub.pack(list(unique.values()))
            out["index"] = _pack_vector(list(map(position.__getitem__, ids)), int)
        else:
            out["items"] = self.sub.pack(flat)
        return out

    def unpack(self, raw: Any, rows: int) -> list:
        if not isinstance(raw, dict):
            raise _Fail("map {len, items}", _describe(raw))
        offs = _counts(raw, rows, self.most)
        total = offs[-1]
        index = raw.get("index", _MISSING)
        if index is not _MISSING:
            index = _int_vector(index, total, "item indices (one per item)", ".index")
        try:
            items = self.sub.unpack(raw.get("items"), total, None if index is not _MISSING else total)
        except _Fail as exc:
            if exc.row is None:
                exc.segments.append(".items")
                raise
            entry = exc.row
            if index is not _MISSING:
                try:
                    entry = index.index(exc.row)
                except ValueError:  # an item no row uses
                    exc.segments.append(f".items[{exc.row}]")
                    exc.row = None
                    raise exc from None
            row = _row_of(offs, entry)
            exc.segments.append(f"[{entry - offs[row]}]")
            exc.row = row
            raise
        if index is not _MISSING:
            if index and max(index) >= len(items):
                j = next(i for i, v in enumerate(index) if v >= len(items))
                raise _Fail(f"an item index below {len(items)}", repr(index[j]), f".index[{j}]")
            items = list(map(items.__getitem__, index))
        if _C is not None:
            return _C.split(items, offs, self.as_tuple)
        out = [items[a:b] for a, b in itertools.pairwise(offs)]
        return list(map(tuple, out)) if self.as_tuple else out


class _Table:
    """The column table of dataclass `cls`: `pack(objects)` -> wire map, `unpack(map)` -> objects."""

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.columns: list[_Column] = []

    def build_columns(self) -> None:
        cls = self.cls
        hints = _hints(cls)
        for f in dataclasses.fields(cls):
            if not f.init:
                raise TypeError(f"{cls.__name__}.{f.name}: a column table needs every field in __init__")
            tp = hints[f.name]
            default = (f.default_factory if f.default_factory is not dataclasses.MISSING
                       else (lambda d=f.default: d) if f.default is not dataclasses.MISSING else None)
            inner, bound = _bound_of(tp)
            origin, args = get_origin(inner), get_args(inner)
            most = bound.max_len or DEFAULT_MAX_LEN
            if origin in (list, tuple) and (origin is list or (len(args) == 2 and args[1] is Ellipsis)) and args:
                if dataclasses.is_dataclass(args[0]):
                    col: _Column = _ItemsColumn(f.name, inner, default, most)
                else:
                    col = _ListColumn(f.name, inner, default, most)
            elif origin is tuple and args and args[-1] is not Ellipsis:
                col = _FixedColumn(f.name, inner, default)
            elif origin is dict:
                col = _DictColumn(f.name, inner, default, most)
            else:
                col = _ValueColumn(f.name, tp, default)
            self.columns.append(col)
        self.names = tuple(c.name for c in self.columns)
        self.make = _row_builder(cls, self.names)
        self.plain = _plain_dataclass(cls, self.names)
        self.post_init = hasattr(cls, "__post_init__")

    def pack(self, objects: list) -> dict[str, Any]:
        cls = self.cls
        if not set(map(type, objects)) <= {cls}:
            bad = next(o for o in objects if type(o) is not cls)
            if not isinstance(bad, cls):
                raise TypeError(f"column table of {cls.__name__}: got {_describe(bad)}")
        return {"rows": len(objects),
                "cols": {c.name: c.pack(list(map(operator.attrgetter(c.name), objects))) for c in self.columns}}

    def unpack(self, value: Any, most: int, exact: int | None = None) -> list:
        """The objects of table map `value`: at most `most` rows (exactly `exact`, if given)."""
        name = self.cls.__name__
        if not isinstance(value, dict):
            raise _Fail(f"column table {{rows, cols}} of {name}", _describe(value))
        rows = value.get("rows")
        if type(rows) is not int:
            raise _Fail("int row count", _describe(rows), ".rows")
        if exact is not None and rows != exact:
            raise _Fail(f"{exact} rows (the items counted)", f"{rows} rows", ".rows")
        if not 0 <= rows <= most:
            raise _Fail(f"at most {most} items", f"{rows} items", ".rows")
        cols = value.get("cols")
        if not isinstance(cols, dict):
            raise _Fail(f"map of {name} columns", _describe(cols), ".cols")
        values = []
        for col in self.columns:
            raw = cols.get(col.name, _MISSING)
            if raw is _MISSING:
                if col.default is None:
                    raise _Fail(f"{col.tname} column (field is missing)", None, f".cols.{col.name}")
                values.append(col.defaults(rows))
                continue
            try:
                values.append(col.unpack(raw, rows))
            except _Fail as exc:
                exc.segments.append(f".{col.name}" if exc.row is not None else f".cols.{col.name}")
                raise
        return self.build(rows, values)

    def build(self, rows: int, values: list[list]) -> list:
        cls = self.cls
        if not values:
            return [cls() for _ in range(rows)]
        try:
            if _C is not None and self.plain:
                return _C.objects(cls, self.names, values, self.post_init)
            return self.make(*values)
        except (TypeError, ValueError, ArithmeticError, IndexError):  # __post_init__ invariants
            for row, vals in enumerate(zip(*values, strict=True)):  # find which row failed only on the error path
                try:
                    cls(**dict(zip(self.names, vals, strict=True)))
                except (TypeError, ValueError, ArithmeticError, IndexError) as exc:
                    failed = _Fail(f"valid {cls.__name__}", str(exc)[:300])
                    failed.row = row
                    raise failed from None
            raise


def _row_builder(cls: type, names: tuple[str, ...]) -> Callable[..., list]:
    """``make(column_0, column_1, ...)`` -> [cls(name_0=column_0[i], ...) for every row i]: one
    keyword call per object (a dataclass __init__, __post_init__ included), no dict per object."""
    cols = ", ".join(f"c{i}" for i in range(len(names)))
    row = "".join(f"v{i}, " for i in range(len(names)))  # a trailing comma: one field is a 1-tuple target too
    call = ", ".join(f"{n}=v{i}" for i, n in enumerate(names))
    source = f"def make({cols}):\n    return [cls({call}) for {row} in zip({cols}, strict=True)]\n"
    scope: dict[str, Any] = {"cls": cls}
    exec(source, scope)  # noqa: S102 - the source is built from a dataclass's field names only
    return scope["make"]


def _plain_dataclass(cls: type, names: tuple[str, ...]) -> bool:
    """Whether `_columns.objects` builds `cls` objects as its __init__ would: a dataclass whose
    __init__ is the generated one, taking exactly the fields `names` (no InitVar), with object's own
    __new__ and __setattr__ (not frozen). The C builder stores each field in order, then calls
    __post_init__ where the class has one, as that __init__ does."""
    params = getattr(cls, "__dataclass_params__", None)
    init = cls.__dict__.get("__init__")
    code = getattr(init, "__code__", None)
    if params is None or not params.init or params.frozen or code is None or code.co_filename != "<string>":
        return False
    if cls.__new__ is not object.__new__ or cls.__setattr__ is not object.__setattr__:
        return False
    return tuple(inspect.signature(init).parameters)[1:] == names


def _array_decoder(bound: Bound) -> Callable[[Any], Any]:
    max_shape = bound.max_shape
    finite = bool(bound.finite)
    unit = _UNIT_WIRE.get(bound.unit_wire) if bound.unit_wire else None

    def array(value: Any) -> np.ndarray:
        if not isinstance(value, dict) or set(value) != {"dtype", "shape", "data"}:
            raise _Fail("array map {dtype, shape, data}", _describe(value))
        dtype, shape, data = value["dtype"], value["shape"], value["data"]
        if not isinstance(dtype, str) or dtype not in _ALLOWED_DTYPES:
            raise _Fail(f"one of {sorted(_ALLOWED_DTYPES)}", _describe(dtype), ".dtype")
        if not isinstance(shape, list) or len(shape) > _MAX_NDIM or not all(
            isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape
        ):
            raise _Fail(f"list of at most {_MAX_NDIM} non-negative ints", _describe(shape), ".shape")
        if max_shape is not None:
            if len(shape) != len(max_shape):
                raise _Fail(f"{len(max_shape)} dimensions", f"shape {_short(shape)}", ".shape")
            for i, (d, most) in enumerate(zip(shape, max_shape, strict=True)):
                if d > most:
                    raise _Fail(f"dimension {i} of at most {most}", f"shape {_short(shape)}", ".shape")
        elif any(d > DEFAULT_MAX_DIM for d in shape):
            raise _Fail(f"dimensions of at most {DEFAULT_MAX_DIM}", f"shape {_short(shape)}", ".shape")
        if not isinstance(data, bytes):
            raise _Fail("bytes", _describe(data), ".data")
        dt = np.dtype(dtype)
        # Exact integer products: numpy's int64 product of [2**32, 2**32, 3] wraps to 0. The product
        # over max(d, 1) also bounds the strides numpy derives for an empty array.
        if math.prod(max(d, 1) for d in shape) * dt.itemsize > MAX_MESSAGE_BYTES:
            raise _Fail(f"an array of at most {MAX_MESSAGE_BYTES} bytes", f"shape {_short(shape)} of {dtype}", ".shape")
        expected = math.prod(shape) * dt.itemsize
        if len(data) != expected:
            raise _Fail(f"{expected} bytes for shape {shape} of {dtype}", f"{len(data)} bytes", ".data")
        arr = np.frombuffer(data, dtype=dt).reshape(shape)
        if unit is not None and dt == unit[0]:
            out = arr.astype(np.float32)
            out *= np.float32(1.0 / unit[1])
            return out
        if finite and dt.kind == "f" and not _all_finite(arr):
            raise _Fail("finite values", f"{int(arr.size - np.isfinite(arr).sum())} NaN / inf", ".data")
        return arr

    return array


def _all_finite(arr: np.ndarray) -> bool:
    if arr.dtype.itemsize == 2:  # float16: numpy's isfinite is ~10x slower than this exponent test
        return not arr.size or int((arr.view(np.uint16) & 0x7C00).max()) < 0x7C00
    return bool(np.isfinite(arr).all())


def _type_name(tp: Any) -> str:
    tp, _ = _bound_of(tp)
    if tp is np.ndarray:
        return "array"
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def decode(data: bytes) -> Any:
    """msgpack bytes -> typed message. Raises only `SchemaError` (see the module's limits)."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise SchemaError("?", "<bytes>", "bytes", _describe(data))
    size = data.nbytes if isinstance(data, memoryview) else len(data)
    if size > MAX_MESSAGE_BYTES:
        raise SchemaError("?", "<bytes>", f"a message of at most {MAX_MESSAGE_BYTES} bytes", f"{size} bytes")
    try:
        wire = msgpack.unpackb(data if isinstance(data, bytes) else bytes(data), raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for bad input
        raise SchemaError("?", "<bytes>", "one complete msgpack map",
                          f"undecodable bytes ({type(exc).__name__}: {str(exc)[:80]})") from None
    if not isinstance(wire, dict):
        raise SchemaError("?", "<root>", "msgpack map", _describe(wire))
    schema = wire.get("schema")
    if not isinstance(schema, str):
        raise SchemaError("?", "schema", "schema name string", _describe(schema))
    cls = REGISTRY.get(schema)
    if cls is None:
        raise SchemaError(_short(schema), "schema", f"one of {sorted(REGISTRY)}", "unknown schema")
    version = wire.get("v")
    if not isinstance(version, int) or isinstance(version, bool):
        raise SchemaError(schema, "v", "integer major version", _describe(version))
    if version != cls.VERSION:
        raise SchemaError(schema, "v", f"major version {cls.VERSION}", f"version {_short(version)}")
    try:
        msg = _decoder(cls)(wire)
    except _Fail as exc:
        path = "".join(reversed(exc.segments)).lstrip(".") or "<root>"
        raise SchemaError(schema, path, exc.expected, exc.got) from None
    except Exception as exc:  # a decoder bug: still only SchemaError, marked so the fuzz test counts it
        raise SchemaError(schema, "<root>", "a message the decoder can check",
                          f"{type(exc).__name__}: {str(exc)[:120]}", internal=True) from None
    if cls in _embedded():
        vars(msg)[_WIRE] = bytes(data)
    return msg
