"""Hypothesis strategies for every message type, derived from the dataclass declarations.

Fields with invariants (image shapes matching intrinsics, 20-entry posteriors) get hand-written
strategies; everything else is generated from the type hints, so a new field is covered at once.
"""

from __future__ import annotations

import dataclasses
import sys
import types
import typing
from typing import Annotated, Any, Literal, Union, get_args, get_origin, get_type_hints

import hypothesis.extra.numpy as hnp
import numpy as np
from hypothesis import strategies as st
from nsl_schemas import messages as m
from nsl_schemas.codec import Bound, _unit_fields
from nsl_schemas.taxonomy import NUM_CLASSES
from nsl_schemas.vocab import RELATIONS

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
metres = st.floats(-m.MAX_METRES, m.MAX_METRES)
small_int = st.integers(min_value=-(2**40), max_value=2**40)
text = st.text(max_size=12)


@st.composite
def intrinsics(draw, width: int | None = None, height: int | None = None) -> m.Intrinsics:
    w = width or draw(st.integers(1, 8))
    h = height or draw(st.integers(1, 8))
    pos = st.floats(0.1, 1e4)
    return m.Intrinsics(fx=draw(pos), fy=draw(pos), cx=draw(finite), cy=draw(finite), width=w, height=h)


def _u8(shape):
    return hnp.arrays(np.uint8, shape)


@st.composite
def camera_frame(draw) -> m.CameraFrame:
    h, w = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    return m.CameraFrame(
        **draw(envelope()),
        image=draw(_u8((h, w, 3))),
        intrinsics=draw(intrinsics(w, h)),
        altitude_m=draw(st.none() | metres),
        attitude=draw(st.none() | st.builds(m.Attitude, roll=finite, pitch=finite, yaw=finite)),
        source=draw(text),
    )


@st.composite
def segmenter_labels(draw) -> m.SegmenterLabels:
    h, w = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    return m.SegmenterLabels(
        **draw(envelope()),
        labels=draw(hnp.arrays(np.uint8, (h, w), elements=st.integers(0, NUM_CLASSES - 1))),
        confidence=draw(st.none() | _u8((h, w))),
        posteriors=draw(hnp.arrays(np.float16, (NUM_CLASSES, 2, 2), elements=st.floats(0, 1, width=16))),
        intrinsics=draw(intrinsics(w, h)),
        inference_ms=draw(finite),
    )


posterior = st.lists(st.floats(0, 1), min_size=NUM_CLASSES, max_size=NUM_CLASSES)
region = st.builds(
    m.Region,
    id=small_int,
    cls=st.integers(0, NUM_CLASSES - 1),
    posterior=posterior,
    area_m2=finite,
    centroid_px=st.tuples(finite, finite),
    bbox_px=st.tuples(small_int, small_int, small_int, small_int),
    attributes=st.dictionaries(text, st.floats(0, 1), max_size=3),
    descriptors=st.dictionaries(text, finite, max_size=3),
    age=st.integers(0, 100),
)


@st.composite
def pssg_graph(draw) -> m.PssgGraph:
    h, w = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    regions = draw(st.lists(region, max_size=3))
    return m.PssgGraph(
        **draw(envelope()),
        regions=regions,
        relations=draw(st.lists(st.builds(m.Relation, name=st.sampled_from(RELATIONS), a=small_int, b=small_int,
                                           p=st.floats(0, 1)), max_size=3)),
        region_map=draw(hnp.arrays(np.uint16, (h, w), elements=st.integers(0, len(regions)))),
        intrinsics=draw(intrinsics(w, h)),
        gsd_m=draw(st.floats(1e-3, 10)),
    )


@st.composite
def assessment(draw) -> m.Assessment:
    return m.Assessment(**draw(envelope()), verdicts=draw(st.lists(generic(m.RegionVerdict), max_size=2)),
                        graph=draw(pssg_graph()), provenance=draw(text), k=draw(st.integers(1, 10)))


@st.composite
def proposal(draw) -> m.Proposal:
    ok = draw(st.booleans())
    fields = {f.name: draw(for_type(_hints(m.Proposal)[f.name])) for f in dataclasses.fields(m.Proposal)
              if f.name not in ("status",) and f.name not in _ENVELOPE}
    if ok:
        fields["region_id"] = draw(small_int)
        fields["touchdown_px"] = draw(st.tuples(finite, finite))
    return m.Proposal(**draw(envelope()), status="ok" if ok else "no_safe_site", **fields)


@st.composite
def frame_thumbnail(draw) -> m.FrameThumbnail:
    w, h = draw(st.integers(1, m.MAX_THUMBNAIL_SIDE)), draw(st.integers(1, m.MAX_THUMBNAIL_SIDE))
    # SOI, an APP0 segment, a baseline SOF with the size, EOI: the header is what the message checks.
    jpeg = (b"\xff\xd8\xff\xe0\x00\x04ab\xff\xc0\x00\x11\x08" + h.to_bytes(2, "big") + w.to_bytes(2, "big")
            + b"\x03\x01\x22\x00\x02\x11\x01\x03\x11\x01" + draw(st.binary(max_size=16)) + b"\xff\xd9")
    return m.FrameThumbnail(**draw(envelope()), jpeg=jpeg, width=w, height=h, frame_width=draw(st.integers(1, 8192)),
                            frame_height=draw(st.integers(1, 8192)), altitude_m=draw(st.none() | metres))


@st.composite
def assessment_digest(draw) -> m.AssessmentDigest:
    import zlib

    n, h, w = draw(st.integers(0, 4)), draw(st.integers(0, 6)), draw(st.integers(0, 6))
    prob = hnp.arrays(np.float32, n, elements=st.floats(0, 1, width=32))
    rmap = draw(hnp.arrays(np.uint16, (h, w), elements=st.integers(0, n)))
    return m.AssessmentDigest(
        **draw(envelope()), intrinsics=draw(intrinsics()), gsd_m=draw(st.floats(1e-3, 10)),
        region_id=draw(hnp.arrays(np.int64, n)), cls=draw(hnp.arrays(np.uint8, n, elements=st.integers(0, NUM_CLASSES - 1))),
        area_m2=draw(hnp.arrays(np.float32, n, elements=st.floats(0, 1e6, width=32))),
        centroid_px=draw(hnp.arrays(np.float32, (n, 2), elements=st.floats(-1e4, 1e4, width=32))),
        bbox_px=draw(hnp.arrays(np.int32, (n, 4))), hazard=draw(prob), safe=draw(prob), landable=draw(prob),
        map_shape=(h, w), region_map_zlib=zlib.compress(rmap.tobytes(), draw(st.integers(0, 9))),
        verdicts=draw(st.lists(generic(m.RegionVerdict), max_size=2)), rules=draw(text),
    )


_ENVELOPE = {f.name for f in dataclasses.fields(m.Message)}


def envelope():
    return st.fixed_dictionaries(
        {"vehicle": text, "frame_id": small_int, "stamp_ns": st.integers(0, 2**63 - 1), "produced_ns": st.integers(0, 2**63 - 1)}
    )


def _hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls, vars(sys.modules[cls.__module__]), include_extras=True)


def for_type(tp: Any) -> st.SearchStrategy:
    origin = get_origin(tp)
    if origin is Annotated:  # values within the field's declared Bound
        inner, *meta = get_args(tp)
        bound = next((b for b in meta if isinstance(b, Bound)), Bound())
        if inner is float and bound.max_abs is not None:
            return st.floats(-bound.max_abs, bound.max_abs)
        return for_type(inner)
    if origin in (Union, types.UnionType):
        return st.one_of([for_type(a) for a in get_args(tp)])
    if origin is Literal:
        return st.sampled_from(get_args(tp))
    if tp is type(None):
        return st.none()
    if tp is int:
        return small_int
    if tp is float:
        return finite
    if tp is str:
        return text
    if tp is bool:
        return st.booleans()
    if origin is list:
        return st.lists(for_type(get_args(tp)[0]), max_size=3)
    if origin is tuple:
        return st.tuples(*[for_type(a) for a in get_args(tp)])
    if origin is dict:
        k, v = get_args(tp)
        return st.dictionaries(for_type(k), for_type(v), max_size=3)
    if dataclasses.is_dataclass(tp):
        return generic(tp)
    raise NotImplementedError(f"no strategy for {tp!r}")


def generic(cls: type) -> st.SearchStrategy:
    hints = _hints(cls)
    return st.builds(cls, **{f.name: for_type(hints[f.name]) for f in dataclasses.fields(cls) if f.init})


SPECIAL = {
    m.CameraFrame: camera_frame(),
    m.SegmenterLabels: segmenter_labels(),
    m.PssgGraph: pssg_graph(),
    m.Assessment: assessment(),
    m.Proposal: proposal(),
    m.FrameThumbnail: frame_thumbnail(),
    m.AssessmentDigest: assessment_digest(),
}


def message(cls: type) -> st.SearchStrategy:
    return SPECIAL[cls] if cls in SPECIAL else generic(cls)


def assert_equal(a: Any, b: Any, path: str = "", atol: float | None = None) -> None:
    """Deep equality that compares arrays by dtype, shape and bytes; a field that travels quantized
    (`Bound.unit_wire`) must come back as float32 within its half step plus float32 rounding (`atol`)."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), path
        if atol is not None:
            assert b.dtype == np.float32 and a.shape == b.shape, path
            assert np.all(np.abs(a.astype(np.float64) - b) <= atol), path
            return
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), path
    elif dataclasses.is_dataclass(a):
        assert type(a) is type(b), path
        units = _unit_fields(type(a)) if getattr(type(a), "SCHEMA", "") else {}
        for f in dataclasses.fields(a):
            step = {"u1": 1 / 255, "u2": 1 / 65535}.get(units.get(f.name, ""))
            assert_equal(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}", None if step is None else step)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_equal(x, y, f"{path}[{i}]")
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            assert_equal(a[k], b[k], f"{path}.{k}")
    else:
        assert a == b and type(a) is type(b), f"{path}: {a!r} != {b!r}"


__all__ = ["message", "assert_equal", "typing"]
