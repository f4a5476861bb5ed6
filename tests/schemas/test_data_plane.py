"""The codec's fast paths (bulk checks, spliced embedded messages, uint16 posteriors) keep every
check and word each error as the per-item decoders did (the texts below are the old decoder's)."""

from __future__ import annotations

import dataclasses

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
    SegmenterLabels,
    decode,
    encode,
)
from nsl_schemas.messages import NUM_CLASSES, POSTERIOR_ATOL
from nsl_schemas.vocab import ATTRIBUTES

from .wire import wire_set

_K = Intrinsics(fx=100.0, fy=100.0, cx=3.5, cy=2.5, width=8, height=6)


def _region(i: int) -> Region:
    post = [0.01] * NUM_CLASSES
    post[1] = 1.0 - 0.01 * (NUM_CLASSES - 1)
    return Region(id=i, cls=1, posterior=post, area_m2=12.5, centroid_px=(2.5, 3.0), bbox_px=(0, 0, 4, 3),
                  attributes={a: 0.5 for a in ATTRIBUTES}, descriptors={"solidity": 0.9, "extent": 0.8}, age=2)


def _graph() -> PssgGraph:
    rmap = np.zeros((6, 8), np.uint16)
    rmap[:3, :4], rmap[3:, 4:] = 1, 2
    return PssgGraph(frame_id=3, stamp_ns=11, regions=[_region(1), _region(2)], relations=[], region_map=rmap,
                     intrinsics=_K, gsd_m=0.05, altitude_m=20.0)


def _assessment(graph: PssgGraph) -> Assessment:
    fact = Fact(pred="near_to", args=[1, 2], p=0.9)
    v = RegionVerdict(id=1, hazard=0.2, safe=0.7, landable=0.8, hazard_proofs=[Proof(prob=0.2, rules=["r"], facts=[fact])])
    return Assessment(frame_id=graph.frame_id, stamp_ns=graph.stamp_ns, verdicts=[v], graph=graph)


def _with(msg, path: tuple, value) -> bytes:
    wire = msgpack.unpackb(encode(msg), raw=False)
    wire_set(wire, path, value)
    return msgpack.packb(wire, use_bin_type=True)


# Lists of structs travel as column tables (`Bound(columns=True)`): a value's wire path is its
# column, but the error names its place among the objects, as the per-item decoder worded it.
_R = ("regions", "cols")
_FACTS = ("verdicts", "cols", "hazard_proofs", "items", "cols", "facts", "items", "cols")

BAD = [
    # (id, message, wire path, value, the exact error)
    ("NaN in a float list", "graph", (*_R, "posterior", "values", 2), float("nan"),
     "nsl.pssg.graph: field 'regions[0].posterior[2]': expected finite float, got nan"),
    ("str in a float list", "graph", (*_R, "posterior", "values", NUM_CLASSES), "a",
     "nsl.pssg.graph: field 'regions[1].posterior[0]': expected finite float, got str 'a'"),
    ("inf in a float map", "graph", (*_R, "attributes", "values", 0), float("inf"),
     f"nsl.pssg.graph: field 'regions[0].attributes.{ATTRIBUTES[0]}': expected finite float, got inf"),
    ("key past its bound", "graph", (*_R, "descriptors", "names", 0), "k" * 5000,
     "nsl.pssg.graph: field 'regions[0].descriptors.<key>': expected str of at most 4096, got length 5000"),
    ("float in an int tuple", "graph", (*_R, "bbox_px", "values", 1), 1.5,
     "nsl.pssg.graph: field 'regions[0].bbox_px[1]': expected int, got float 1.5"),
    ("NaN in a float tuple", "graph", (*_R, "centroid_px", "values", 1), float("nan"),
     "nsl.pssg.graph: field 'regions[0].centroid_px[1]': expected finite float, got nan"),
    ("NaN in a union list", "assessment", (*_FACTS, "args", "values", 0), float("nan"),
     "nsl.reasoner.assessment: field 'verdicts[0].hazard_proofs[0].facts[0].args[0]': expected finite float, got nan"),
    ("nil inside the embedded graph", "assessment", ("graph", *_R, "posterior", "values", 5), None,
     "nsl.reasoner.assessment: field 'graph.regions[0].posterior[5]': expected finite float, got NoneType None"),
    ("embedded graph breaks its invariant", "assessment", ("graph", "gsd_m"), -1.0,
     "nsl.reasoner.assessment: field 'graph': expected valid PssgGraph, got gsd_m must be positive, got -1.0"),
]


@pytest.mark.parametrize("which,path,value,text", [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_bulk_checks_refuse_what_the_item_checks_refused(which, path, value, text):
    g = _graph()
    msg = g if which == "graph" else _assessment(g)
    with pytest.raises(SchemaError) as err:
        decode(_with(msg, path, value))
    assert str(err.value) == text
    assert not err.value.internal


@pytest.mark.parametrize("column,at,value,row,field,i", [
    ("posterior", NUM_CLASSES, 7, 1, "posterior", 0),  # an int where a float is declared becomes a float
    ("posterior", 3, 1e308, 0, "posterior", 3),  # a sum that overflows takes the item path
    ("bbox_px", 3, -(2**63), 0, "bbox_px", 3),  # the int64 range's ends are ints
])
def test_values_the_bulk_path_passes_on_decode_as_before(column, at, value, row, field, i):
    want = float(value) if column == "posterior" else value
    got = decode(_with(_graph(), (*_R, column, "values", at), value))
    assert getattr(got.regions[row], field)[i] == want
    assert type(getattr(got.regions[row], field)[i]) is type(want)


def test_an_embedded_graph_is_spliced_from_its_bytes_and_decodes_the_same():
    g = _graph()
    a = _assessment(g)
    fresh = encode(a)  # encodes the graph once, and keeps its bytes on it
    received = decode(encode(g))  # a stage that got the graph off the bus
    again = encode(dataclasses.replace(a, graph=received))  # its bytes spliced in, not re-encoded
    assert again == fresh
    back = decode(again)
    assert encode(back.graph) == encode(g)
    assert back.verdicts == _assessment(g).verdicts
    # The wire form is the one a field has always had: the graph's map without its envelope.
    nested = msgpack.unpackb(again, raw=False)["graph"]
    alone = msgpack.unpackb(encode(g), raw=False)
    assert nested == {k: v for k, v in alone.items() if k not in ("schema", "v")}
    assert isinstance(back, Assessment)


def _labels(post: np.ndarray) -> SegmenterLabels:
    h, w = 6, 8
    return SegmenterLabels(labels=np.zeros((h, w), np.uint8), confidence=np.zeros((h, w), np.uint8), posteriors=post,
                           intrinsics=_K)


def test_posteriors_travel_as_uint16_within_their_stated_precision():
    rng = np.random.default_rng(7)
    p = rng.dirichlet(np.ones(NUM_CLASSES), size=(3, 4)).transpose(2, 0, 1).astype(np.float32)
    p[0, 0, :2] = (0.0, 1.0)
    sent = encode(_labels(p))
    wire = msgpack.unpackb(sent, raw=False)["posteriors"]
    assert wire["dtype"] == "<u2" and len(wire["data"]) == 2 * p.size  # half of float32's bytes
    back = decode(sent).posteriors
    assert back.dtype == np.float32 and back.shape == p.shape
    assert float(np.abs(back - p).max()) <= POSTERIOR_ATOL
    assert (back[0, 0, 0], back[0, 0, 1]) == (0.0, 1.0)  # the ends are exact


@pytest.mark.parametrize("dtype", ["<f4", "<f2"])
def test_float_posteriors_from_an_older_sender_still_decode_and_are_checked(dtype):
    p = np.full((NUM_CLASSES, 3, 4), 1.0 / NUM_CLASSES, np.float32).astype(dtype)
    wire = msgpack.unpackb(encode(_labels(p.astype(np.float32))), raw=False)
    wire["posteriors"] = {"dtype": dtype, "shape": list(p.shape), "data": p.tobytes()}
    back = decode(msgpack.packb(wire, use_bin_type=True)).posteriors
    assert back.dtype == np.dtype(dtype) and np.array_equal(back, p)
    p[2, 1, 1] = np.nan
    wire["posteriors"]["data"] = p.tobytes()
    with pytest.raises(SchemaError, match=r"field 'posteriors.data': expected finite values, got 1 NaN / inf"):
        decode(msgpack.packb(wire, use_bin_type=True))


def test_posteriors_outside_zero_one_are_clipped_when_sent():
    p = np.zeros((NUM_CLASSES, 3, 4), np.float32)
    p[0], p[1, 0, 0], p[2, 0, 0] = 1.0, 1.5, -0.5
    back = decode(encode(_labels(p))).posteriors
    assert (back[1, 0, 0], back[2, 0, 0]) == (1.0, 0.0)


def test_labels_without_confidence_cross_the_wire_and_a_version_1_sender_is_refused_by_name():
    p = np.full((NUM_CLASSES, 3, 4), 1.0 / NUM_CLASSES, np.float32)
    msg = dataclasses.replace(_labels(p), confidence=None)
    sent = encode(msg)
    assert len(sent) < len(encode(_labels(p)))  # no (H, W) map on the wire
    back = decode(sent)
    assert back.confidence is None and np.array_equal(back.labels, msg.labels)
    wire = msgpack.unpackb(sent, raw=False)
    wire["v"] = 1
    with pytest.raises(SchemaError, match="nsl.segmenter.labels.*major version 2.*version 1"):
        decode(msgpack.packb(wire, use_bin_type=True))
    wire = msgpack.unpackb(encode(_labels(p)), raw=False)  # a map that is not (H, W) uint8
    wire["confidence"] = {"dtype": "<f4", "shape": [6, 8], "data": bytes(4 * 48)}
    with pytest.raises(SchemaError, match="confidence"):
        decode(msgpack.packb(wire, use_bin_type=True))
