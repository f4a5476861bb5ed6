"""Exports: JSON, Scallop facts, the audit overlay, and the schema message round trip."""

from __future__ import annotations

import base64
import json
import zlib

import numpy as np
import pytest
from nsl_pssg.export import render_overlay, to_dict, to_json, to_scallop
from nsl_pssg.synthetic import demo_scene
from nsl_schemas import decode, encode
from nsl_schemas.taxonomy import CLASS_NAMES, PALETTE
from nsl_schemas.vocab import ATTRIBUTES, RELATIONS

from .conftest import C, build, canvas, region_at


@pytest.fixture(scope="module")
def demo_graph():
    return build(demo_scene(), 0.09)[0]


def test_message_round_trips_through_the_codec(demo_graph):
    back = decode(encode(demo_graph))
    assert back.regions == demo_graph.regions
    assert back.relations == demo_graph.relations
    assert np.array_equal(back.region_map, demo_graph.region_map)
    assert back.gsd_m == demo_graph.gsd_m


def test_json_export(demo_graph):
    d = json.loads(to_json(demo_graph, include_map=True))
    assert d["schema"] == "nsl.pssg.graph" and len(d["regions"]) == len(demo_graph.regions)
    r0 = d["regions"][0]
    assert r0["class"] == CLASS_NAMES[r0["cls"]] and set(r0["attributes"]) == set(ATTRIBUTES)
    assert len(d["relations"]) == len(demo_graph.relations)
    m = d["region_map"]
    rm = np.frombuffer(zlib.decompress(base64.b64decode(m["data"])), "<u2").reshape(m["shape"])
    assert np.array_equal(rm, demo_graph.region_map)
    assert "region_map" not in to_dict(demo_graph)


def test_scallop_facts():
    lab = canvas(100, 100, "grass")
    lab[40:50, 40:50] = C["person"]
    g, _ = build(lab, 0.1, work_scale=1)
    lawn, person = region_at(g, 0, 0), region_at(g, 45, 45)
    text = to_scallop(g)
    for name in RELATIONS + ATTRIBUTES:
        assert f"type {name}(" in text
    assert f"rel region = {{{lawn.id}, {person.id}}}" in text or f"rel region = {{{person.id}, {lawn.id}}}" in text
    assert f'::({person.id}, "person")' in text
    assert f"rel 1.0::contain({lawn.id}, {person.id})" in text
    assert f"::near_to({lawn.id}, {person.id})" in text
    assert f"rel area({lawn.id}, 99)" in text
    # One exclusive class set per region, most probable class first.
    cls_lines = [ln for ln in text.splitlines() if ln.startswith("rel cls = {")]
    assert len(cls_lines) == 2 and all(";" in ln or ln.count("::") == 1 for ln in cls_lines)


def test_overlay_colours_regions_and_draws_edges(demo_graph):
    img = render_overlay(demo_graph)
    frame = (demo_graph.intrinsics.height, demo_graph.intrinsics.width)
    assert img.shape == (*frame, 3) and img.dtype == np.uint8  # drawn at frame size, not on the work grid
    # Interior pixels away from text and edges keep their class colour.
    pool = region_at(demo_graph, 70, 175)
    assert tuple(img[70, 175]) == tuple(PALETTE[pool.cls])
    plain = render_overlay(demo_graph, relations=(), show_ids=False)
    assert (img != plain).any()  # edges and ids were drawn
    rgb = np.full((*frame, 3), 128, np.uint8)
    blended = render_overlay(demo_graph, rgb=rgb, relations=(), show_ids=False, alpha=0.5)
    expected = (0.5 * 128 + 0.5 * PALETTE[pool.cls].astype(float)).round()
    assert np.abs(blended[70, 175].astype(float) - expected).max() <= 1.0


def test_empty_region_list_renders():
    g, _ = build(canvas(40, 40, "grass"), 0.1, absorb_small=False, min_area_m2=1e9, split_area_m2=1e12)
    assert g.regions == [] and g.relations == []
    assert (g.region_map == 0).all()
    assert render_overlay(g).shape == (40, 40, 3)
    assert "rel region" not in to_scallop(g)
    assert json.loads(to_json(g))["regions"] == []
