"""Shared helpers for the PSSG tests: hand-built class maps with known geometry."""

from __future__ import annotations

import numpy as np
from nsl_pssg import PssgBuilder, PssgConfig, from_labels
from nsl_pssg.synthetic import default_intrinsics
from nsl_schemas.taxonomy import CLASS_ID

C = CLASS_ID


def canvas(h: int, w: int, cls: str) -> np.ndarray:
    return np.full((h, w), C[cls], np.uint8)


def build(labels: np.ndarray, gsd: float | np.ndarray = 0.1, builder: PssgBuilder | None = None, *, noise: float = 0.0,
          stamp_ns: int = 0, frame_id: int = 0, **cfg):
    """One frame through a builder (a new one with PssgConfig(**cfg) unless given): (graph, builder)."""
    b = builder or PssgBuilder(PssgConfig(**cfg))
    k = default_intrinsics(labels.shape[0], labels.shape[1])
    g = b.build(labels, from_labels(labels, noise=noise), gsd, k, frame_id=frame_id, stamp_ns=stamp_ns)
    return g, b


def frame_map(graph) -> np.ndarray:
    """The graph's region map at frame resolution (the message may carry the coarser work grid)."""
    rm = graph.region_map
    s_y, s_x = graph.intrinsics.height // rm.shape[0], graph.intrinsics.width // rm.shape[1]
    assert (rm.shape[0] * s_y, rm.shape[1] * s_x) == (graph.intrinsics.height, graph.intrinsics.width)
    return rm.repeat(s_y, axis=0).repeat(s_x, axis=1)


def region_at(graph, y: int, x: int):
    """The Region covering frame pixel (y, x)."""
    k = int(frame_map(graph)[y, x])
    assert k > 0, f"no region at ({y}, {x})"
    return graph.regions[k - 1]


def rel(graph, name: str, a: int, b: int) -> float | None:
    """Probability of relation name(a, b) by region ids, or None when not emitted."""
    for e in graph.relations:
        if e.name == name and e.a == a and e.b == b:
            return e.p
    return None
