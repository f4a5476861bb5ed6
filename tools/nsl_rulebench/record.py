"""Assessments as JSON lines: what `nsl rules eval --record` writes and `nsl rules stats` reads.

One line per Assessment message:

    {"schema": "nsl.reasoner.assessment", "v": 1, "vehicle": "uav0", "frame_id": 4, "stamp_ns": ..,
     "provenance": "topkproofs", "k": 3, "rules": "landing.scl@1a2b3c4d", "reason_ms": 93.1,
     "verdicts": [{"id": 12, "hazard": 0.83, "safe": 0.1, "landable": 0.97,
                   "hazard_proofs": [{"prob": 0.83, "rules": ["r_hazard_near_person"],
                                      "facts": [{"pred": "near_to", "args": [12, 31], "p": 0.91, "negated": false}]}],
                   "safe_proofs": [...]}],
     "graph": {"gsd_m": .., "regions": [{"id", "cls", "class", "posterior", "area_m2", "attributes", ..}],
               "relations": [{"name", "a", "b", "p"}]},
     "context": {"scenario": 3, "run": 0, "frame": 4, "role": "candidate"}}      # optional

`graph` is `nsl_pssg.export.to_dict` of the assessment's graph without the region map (the
recorder needs nsl_pssg; reading back does not). `context` is free-form, for the evaluator.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from nsl_schemas.messages import Assessment, Fact, Intrinsics, Proof, PssgGraph, Region, RegionVerdict, Relation
from nsl_schemas.taxonomy import NUM_CLASSES

__all__ = ["assessment_to_dict", "assessment_from_dict", "AssessmentRecorder", "RecordingReasoner",
           "read_jsonl", "RecordError"]


class RecordError(ValueError):
    """A recording line that is not an Assessment in the JSON-lines form; names the file and line."""


def _proof_dict(p: Proof) -> dict:
    return {"prob": p.prob, "rules": list(p.rules),
            "facts": [{"pred": f.pred, "args": list(f.args), "p": f.p, "negated": f.negated} for f in p.facts]}


def _graph_dict(graph: PssgGraph) -> dict:
    try:
        from nsl_pssg.export import to_dict
    except ImportError:  # pragma: no cover - the pipeline that produced the graph has nsl_pssg
        return {"gsd_m": graph.gsd_m, "frame_id": graph.frame_id,
                "regions": [{"id": r.id, "cls": r.cls, "posterior": list(r.posterior), "area_m2": r.area_m2,
                             "centroid_px": list(r.centroid_px), "bbox_px": list(r.bbox_px),
                             "attributes": dict(r.attributes), "age": r.age} for r in graph.regions],
                "relations": [{"name": e.name, "a": e.a, "b": e.b, "p": e.p} for e in graph.relations]}
    return to_dict(graph, include_map=False)


def assessment_to_dict(a: Assessment, context: dict | None = None, *, with_graph: bool = True) -> dict:
    d: dict[str, Any] = {
        "schema": a.SCHEMA, "v": a.VERSION, "vehicle": a.vehicle, "frame_id": a.frame_id, "stamp_ns": a.stamp_ns,
        "produced_ns": a.produced_ns, "provenance": a.provenance, "k": a.k, "rules": a.rules,
        "reason_ms": round(a.reason_ms, 3),
        "verdicts": [{"id": v.id, "hazard": v.hazard, "safe": v.safe, "landable": v.landable,
                      "hazard_proofs": [_proof_dict(p) for p in v.hazard_proofs],
                      "safe_proofs": [_proof_dict(p) for p in v.safe_proofs]} for v in a.verdicts],
    }
    if with_graph:
        d["graph"] = _graph_dict(a.graph)
    if context:
        d["context"] = context
    return d


def _proof(d: dict) -> Proof:
    return Proof(prob=float(d["prob"]), rules=[str(r) for r in d.get("rules", [])],
                 facts=[Fact(pred=str(f["pred"]), args=list(f["args"]), p=float(f["p"]),
                             negated=bool(f.get("negated", False))) for f in d.get("facts", [])])


def graph_from_dict(g: dict, frame_id: int = 0, vehicle: str = "uav0") -> PssgGraph:
    """A PssgGraph from its JSON form (no region map: a 1x1 zero map)."""
    import numpy as np

    regions = []
    for r in g.get("regions", []):
        post = [float(x) for x in r.get("posterior", [])] or [0.0] * NUM_CLASSES
        regions.append(Region(id=int(r["id"]), cls=int(r.get("cls", 0)), posterior=post,
                              area_m2=float(r.get("area_m2", 0.0)),
                              centroid_px=tuple(r.get("centroid_px", (0.0, 0.0))),  # type: ignore[arg-type]
                              bbox_px=tuple(r.get("bbox_px", (0, 0, 1, 1))),  # type: ignore[arg-type]
                              attributes={k: float(v) for k, v in r.get("attributes", {}).items()},
                              descriptors={k: float(v) for k, v in r.get("descriptors", {}).items()},
                              age=int(r.get("age", 1))))
    rels = [Relation(name=str(e["name"]), a=int(e["a"]), b=int(e["b"]), p=float(e["p"])) for e in g.get("relations", [])]
    k = g.get("intrinsics") or {"fx": 100.0, "fy": 100.0, "cx": 50.0, "cy": 50.0, "width": 100, "height": 100}
    return PssgGraph(vehicle=vehicle, frame_id=frame_id, regions=regions, relations=rels,
                     region_map=np.zeros((1, 1), dtype=np.uint16), intrinsics=Intrinsics(**k),
                     gsd_m=float(g.get("gsd_m") or 0.1), altitude_m=g.get("altitude_m"))


def assessment_from_dict(d: dict) -> Assessment:
    if d.get("schema") != Assessment.SCHEMA:
        raise RecordError(f"schema is {d.get('schema')!r}, not {Assessment.SCHEMA!r}")
    verdicts = [RegionVerdict(id=int(v["id"]), hazard=float(v["hazard"]), safe=float(v["safe"]),
                              landable=float(v.get("landable", 0.0)),
                              hazard_proofs=[_proof(p) for p in v.get("hazard_proofs", [])],
                              safe_proofs=[_proof(p) for p in v.get("safe_proofs", [])]) for v in d["verdicts"]]
    graph = graph_from_dict(d.get("graph") or {}, int(d.get("frame_id", 0)), str(d.get("vehicle", "uav0")))
    return Assessment(vehicle=str(d.get("vehicle", "uav0")), frame_id=int(d.get("frame_id", 0)),
                      stamp_ns=int(d.get("stamp_ns", 0)), verdicts=verdicts, graph=graph,
                      provenance=str(d.get("provenance", "topkproofs")), k=int(d.get("k", 3)),
                      rules=str(d.get("rules", "")), reason_ms=float(d.get("reason_ms", 0.0)))


def read_jsonl(path: Path) -> Iterator[tuple[Assessment, dict]]:
    """(Assessment, context) per line of a recording; RecordError names the line that is wrong."""
    try:
        fh = open(path, encoding="utf-8")
    except OSError as e:
        raise RecordError(f"{path}: cannot read: {e.strerror or e}") from None
    with fh:
        for n, line in enumerate(fh, 1):
            if not line.strip():
                continue
            try:
                d = json.loads(line)
                yield assessment_from_dict(d), dict(d.get("context") or {})
            except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
                what = f"missing field {e}" if isinstance(e, KeyError) else str(e)
                raise RecordError(f"{path}:{n}: not an Assessment line: {what}") from None


class AssessmentRecorder:
    """Appends Assessments to a JSON-lines file (or an open text stream). Use as a context manager."""

    def __init__(self, target: str | Path | IO[str], *, with_graph: bool = True) -> None:
        self._own = not hasattr(target, "write")
        self._fh: IO[str] = open(target, "w", encoding="utf-8") if self._own else target  # type: ignore[assignment]
        self.with_graph = with_graph
        self.count = 0

    def write(self, a: Assessment, context: dict | None = None) -> None:
        self._fh.write(json.dumps(assessment_to_dict(a, context, with_graph=self.with_graph)) + "\n")
        self.count += 1

    def close(self) -> None:
        if self._own:
            self._fh.close()
        else:
            self._fh.flush()

    def __enter__(self) -> AssessmentRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RecordingReasoner:
    """Wraps a reasoner stage (`bridge.Reasoner`) and hands every Assessment to `sink(assessment)`.

    `Pipeline(reasoner=RecordingReasoner(Reasoner(), recorder.write))` records a pipeline run.
    """

    def __init__(self, reasoner: Any, sink) -> None:
        self.reasoner = reasoner
        self.sink = sink

    def assess(self, graph: PssgGraph) -> Assessment:
        a = self.reasoner.assess(graph)
        self.sink(a)
        return a

    def __getattr__(self, name: str) -> Any:
        return getattr(self.reasoner, name)
