"""Exports of a PssgGraph for people and for the reasoner: JSON, Scallop facts, a PNG-ready overlay.

Pure functions (strings and arrays out, no file I/O): the CLI writes them to files.

    to_dict(graph) / to_json(graph)   plain JSON: envelope, regions (with class names), relations
    to_scallop(graph)                 Scallop program text: type declarations and probabilistic facts
    render_overlay(graph, rgb=None)   (H, W, 3) uint8 RGB: regions in the taxonomy colours, outlines,
                                      ids at the centroids, relation edges, relief hatched
"""

from __future__ import annotations

import base64
import json
import zlib
from collections.abc import Iterable
from typing import Any

import cv2
import numpy as np
from nsl_schemas.messages import RELIEF_NOT_FLAT_P, PssgGraph
from nsl_schemas.taxonomy import CLASS_NAMES, HAZARD, LANDABLE, NUM_CLASSES, PALETTE
from nsl_schemas.vocab import ATTRIBUTES, RELATIONS

__all__ = ["to_dict", "to_json", "to_scallop", "render_overlay", "EDGE_COLORS", "RELIEF_COLOR"]

RELIEF_COLOR: tuple[int, int, int] = (255, 230, 0)  # RGB of the relief hatching in the overlay

# RGB colours of relation edges in the overlay.
EDGE_COLORS: dict[str, tuple[int, int, int]] = {
    "near_to": (255, 40, 40),
    "adjacent_to": (255, 255, 255),
    "contain": (255, 220, 0),
    "on": (0, 230, 255),
    "surrounded_by": (255, 140, 0),
    "far_from": (120, 120, 255),
    "left": (200, 200, 200),
    "right": (200, 200, 200),
    "above": (200, 200, 200),
    "below": (200, 200, 200),
}


def _r(x: float, nd: int | None) -> float:
    return float(x) if nd is None else round(float(x), nd)


def to_dict(graph: PssgGraph, *, include_map: bool = False, ndigits: int | None = 4) -> dict[str, Any]:
    """PssgGraph -> JSON-ready dict. Probabilities and descriptors rounded to `ndigits` (None: exact).

    With `include_map`, `region_map` is {"shape", "dtype": "uint16", "encoding": "zlib+base64", "data"}
    of the little-endian C-order bytes.
    """
    k = graph.intrinsics
    out: dict[str, Any] = {
        "schema": graph.SCHEMA,
        "v": graph.VERSION,
        "vehicle": graph.vehicle,
        "frame_id": graph.frame_id,
        "stamp_ns": graph.stamp_ns,
        "produced_ns": graph.produced_ns,
        "gsd_m": graph.gsd_m,
        "altitude_m": graph.altitude_m,
        "build_ms": _r(graph.build_ms, 3),
        "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "width": k.width, "height": k.height},
        "regions": [
            {
                "id": r.id,
                "cls": r.cls,
                "class": CLASS_NAMES[r.cls] if 0 <= r.cls < NUM_CLASSES else "?",
                "posterior": [_r(p, ndigits) for p in r.posterior],
                "area_m2": _r(r.area_m2, 3),
                "centroid_px": [_r(v, 2) for v in r.centroid_px],
                "bbox_px": list(r.bbox_px),
                "attributes": {a: _r(p, ndigits) for a, p in r.attributes.items()},
                "descriptors": {a: _r(p, ndigits) for a, p in r.descriptors.items()},
                "age": r.age,
            }
            for r in graph.regions
        ],
        "relations": [{"name": e.name, "a": e.a, "b": e.b, "p": _r(e.p, ndigits)} for e in graph.relations],
    }
    if graph.attitude is not None:
        out["attitude"] = {"roll": graph.attitude.roll, "pitch": graph.attitude.pitch, "yaw": graph.attitude.yaw}
    if include_map:
        m = np.ascontiguousarray(graph.region_map, dtype="<u2")
        out["region_map"] = {"shape": list(m.shape), "dtype": "uint16", "encoding": "zlib+base64",
                             "data": base64.b64encode(zlib.compress(m.tobytes(), 6)).decode("ascii")}
    return out


def to_json(graph: PssgGraph, *, include_map: bool = False, indent: int | None = None, ndigits: int | None = 4) -> str:
    """PssgGraph -> JSON text (see `to_dict`)."""
    return json.dumps(to_dict(graph, include_map=include_map, ndigits=ndigits), indent=indent)


def _fmt_p(p: float) -> str:
    return f"{min(max(p, 0.0), 1.0):.4f}".rstrip("0").rstrip(".") if p < 1.0 else "1.0"


def to_scallop(graph: PssgGraph, *, min_class_p: float = 0.01, min_p: float = 0.0) -> str:
    """PssgGraph -> Scallop facts in the conformance vectors' style (shared/scallop-vectors).

    region(r); cls(r, c) as one mutually exclusive set per region (classes with posterior >=
    `min_class_p`); area(r, m2 rounded); p::attribute(r) per vocab.ATTRIBUTES; p::relation(a, b) per
    vocab.RELATIONS (relations with p >= `min_p`). Every relation is declared with `type`, so rules
    may use one that has no facts in this frame.
    """
    lines = [f"// NeuroSymLand PSSG: vehicle {graph.vehicle}, frame {graph.frame_id}, "
             f"{len(graph.regions)} regions, {len(graph.relations)} relations",
             "type region(r: i32)", "type cls(r: i32, c: String)", "type area(r: i32, a: i32)"]
    lines += [f"type {a}(r: i32)" for a in ATTRIBUTES]
    lines += [f"type {rel}(a: i32, b: i32)" for rel in RELATIONS]
    if graph.regions:
        lines.append("rel region = {" + ", ".join(str(r.id) for r in graph.regions) + "}")
    for r in graph.regions:
        items = [(p, c) for c, p in enumerate(r.posterior) if p >= min_class_p]
        if not items:
            items = [(max(r.posterior), int(np.argmax(r.posterior)))]
        items.sort(key=lambda t: -t[0])
        lines.append("rel cls = {" + "; ".join(f'{_fmt_p(p)}::({r.id}, "{CLASS_NAMES[c]}")' for p, c in items) + "}")
        lines.append(f"rel area({r.id}, {int(round(r.area_m2))})")
        for a in ATTRIBUTES:
            p = r.attributes.get(a, 0.0)
            if p > 0.0:
                lines.append(f"rel {_fmt_p(p)}::{a}({r.id})")
    for e in graph.relations:
        if e.p >= min_p and e.p > 0.0:
            lines.append(f"rel {_fmt_p(e.p)}::{e.name}({e.a}, {e.b})")
    return "\n".join(lines) + "\n"


def _default_edges(graph: PssgGraph, min_p: float) -> Iterable[tuple[str, int, int, float]]:
    """near_to between a landable and a hazard region, contain and on: what an auditor checks first."""
    cls = {r.id: r.cls for r in graph.regions}
    for e in graph.relations:
        if e.p < min_p:
            continue
        if e.name == "near_to":
            if cls.get(e.a) in LANDABLE and cls.get(e.b) in HAZARD:
                yield e.name, e.a, e.b, e.p
        elif e.name in ("contain", "on"):
            yield e.name, e.a, e.b, e.p


def _draw_relief(out: np.ndarray, relief: np.ndarray | None) -> int | None:
    """Hatch and outline (in place) the cells of `relief` with P >= 0.5; returns how many (None: no cue)."""
    if relief is None:
        return None
    cells = np.asarray(relief) >= RELIEF_NOT_FLAT_P
    H, W = out.shape[:2]
    m = cv2.resize(cells.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) if cells.shape != (H, W) \
        else cells.astype(np.uint8)
    yy, xx = np.mgrid[:H, :W]
    out[(m > 0) & ((xx + yy) % 6 < 2)] = RELIEF_COLOR
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, RELIEF_COLOR, 1)
    return int(cells.sum())


def render_overlay(
    graph: PssgGraph,
    rgb: np.ndarray | None = None,
    *,
    alpha: float = 0.55,
    relations: Iterable[str] | None = None,
    min_p: float = 0.5,
    show_ids: bool = True,
) -> np.ndarray:
    """PssgGraph -> (H, W, 3) uint8 RGB audit image.

    Regions are filled with their class colour (taxonomy.PALETTE) over `rgb` (blended by `alpha`)
    or black, outlined, and labelled with their id at the centroid. Edges (centroid to centroid,
    colour by relation, see EDGE_COLORS, thickness by probability) show relations with p >= `min_p`:
    by default near_to from landable to hazard regions plus contain and on; pass `relations` to
    choose the relation names instead. Cells the graph's relief cue calls not flat (P >= 0.5: a
    slope over 10 deg or a step) are hatched in RELIEF_COLOR and outlined. A footer names the frame and counts.
    """
    rm = graph.region_map
    fw, fh = graph.intrinsics.width, graph.intrinsics.height
    if rm.shape != (fh, fw) and rm.shape[0] and fh % rm.shape[0] == 0 and fw % rm.shape[1] == 0:
        # A work-grid map: draw at frame size, where centroids (frame px) and the rgb live.
        rm = rm.repeat(fh // rm.shape[0], axis=0).repeat(fw // rm.shape[1], axis=1)
    H, W = rm.shape
    lut = np.zeros((len(graph.regions) + 1, 3), np.uint8)
    if graph.regions:
        lut[1:] = PALETTE[np.clip([r.cls for r in graph.regions], 0, NUM_CLASSES - 1)]
    col = lut[rm]
    if rgb is not None:
        if rgb.shape[:2] != (H, W):
            rgb = cv2.resize(rgb, (W, H), interpolation=cv2.INTER_AREA)
        base = rgb if rgb.ndim == 3 else np.repeat(rgb[:, :, None], 3, axis=2)
        out = cv2.addWeighted(base.astype(np.uint8), 1.0 - alpha, col, alpha, 0.0)
    else:
        out = col.copy()
    edge = np.zeros((H, W), bool)
    edge[:, 1:] |= rm[:, 1:] != rm[:, :-1]
    edge[1:, :] |= rm[1:, :] != rm[:-1, :]
    out[edge] = (20, 20, 20)
    n_relief = _draw_relief(out, graph.relief)

    centre = {r.id: (int(round(r.centroid_px[0])), int(round(r.centroid_px[1]))) for r in graph.regions}
    if relations is None:
        edges = list(_default_edges(graph, min_p))
    else:
        wanted = set(relations)
        edges = [(e.name, e.a, e.b, e.p) for e in graph.relations if e.name in wanted and e.p >= min_p]
    for name, a, b, p in edges:
        if a in centre and b in centre and centre[a] != centre[b]:
            cv2.line(out, centre[a], centre[b], EDGE_COLORS.get(name, (255, 255, 255)), 1 + int(2 * p),
                     cv2.LINE_AA)
    if show_ids:
        scale = max(0.3, min(H, W) / 1200.0)
        for rid, (x, y) in centre.items():
            text = str(rid)
            (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
            org = (min(max(x - tw // 2, 0), W - tw), min(max(y + th // 2, th), H - 1))
            cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    footer = (f"frame {graph.frame_id}  {len(graph.regions)} regions  {len(graph.relations)} relations  "
              f"gsd {graph.gsd_m:.3f} m/px  {graph.build_ms:.1f} ms"
              + ("" if n_relief is None else f"  relief {n_relief} cells"))
    fs = max(0.35, min(H, W) / 1100.0)
    cv2.putText(out, footer, (4, H - 6), cv2.FONT_HERSHEY_SIMPLEX, fs, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, footer, (4, H - 6), cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 255, 255), 1, cv2.LINE_AA)
    return out
