"""Rule unit tests: small hand-written PSSG graphs (YAML or JSON) with the verdicts they must get.

A fixture file holds one graph and what the rules must conclude about its regions:

    name: near_person                        # optional; default the file name
    description: grass beside a person
    provenance: topkproofs                   # optional (default topkproofs, k 3)
    k: 3
    regions:
      - id: 1
        class: grass                         # all posterior mass on one class, or
        # posterior: {grass: 0.9, dirt: 0.1} # a posterior over class names (sums to 1)
        area_m2: 120                         # default 100
        attributes: {is_stable_surface: 0.3} # the rest default to DEFAULT_ATTRIBUTES
      - {id: 2, class: person, area_m2: 1}
    relations:                               # "name(a, b): p", {name, a, b, p} or [name, a, b, p];
      - "near_to(1, 2): 0.95"                # symmetric relations get their reverse pair added
    expect:
      - region: 1
        hazard: ">= 0.8"                     # ">= x", "<= x", "> x", "< x", [lo, hi] or a number (+-1e-6)
        safe: "<= 0.2"
        landable: ">= 0.9"
        fires: [r_hazard_near_person]        # each must fire on region 1 (see below)
        not_fires: [r_hazard_small]          # none may fire on region 1
    fire_weight: 0.5                         # optional (default FIRE_WEIGHT)

A rule *fires* on a region when one of the region's retained hazard proofs (top-k) names it with a
proof probability of at least `fire_weight`; weaker proofs (e.g. `not is_stable_surface(r)` 0.02 on
good paving) are the noise floor of `topkproofs`, not a firing. `nsl rules stats` counts triggers
the same way.

The graph goes through the real bridge (`nsl_reasoner.bridge.Reasoner`), so a fixture tests what
the deployed reasoner would say about such a scene, proofs included. Region ids are integers.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nsl_schemas.messages import Assessment, Intrinsics, PssgGraph, Region, Relation
from nsl_schemas.taxonomy import CLASS_ID, CLASS_NAMES, NUM_CLASSES
from nsl_schemas.vocab import ATTRIBUTES, RELATIONS, SYMMETRIC_RELATIONS

__all__ = ["FixtureError", "Fixture", "Expectation", "CaseResult", "DEFAULT_ATTRIBUTES", "load_fixture",
           "fixture_graph", "run_fixture", "FIRE_WEIGHT", "run_fixtures", "shipped_fixture_dir", "discover", "coverage"]

# A clean surface unless the fixture says otherwise: every attribute likely, nothing moving.
DEFAULT_ATTRIBUTES: dict[str, float] = {a: (0.01 if a == "is_moving" else 0.98) for a in ATTRIBUTES}
DEFAULT_AREA_M2 = 100.0
_REL_RE = re.compile(r"^\s*([A-Za-z_][A-Za-z_0-9]*)\s*\(\s*(-?\d+)\s*,\s*(-?\d+)\s*\)\s*:?\s*([0-9.eE+-]+)?\s*$")
_BOUND_RE = re.compile(r"^\s*(>=|<=|>|<|==)?\s*([0-9.eE+-]+)\s*$")
_KEYS = {"name", "description", "provenance", "k", "regions", "relations", "expect", "fire_weight"}
FIRE_WEIGHT = 0.5
_REGION_KEYS = {"id", "class", "posterior", "area_m2", "attributes"}
_EXPECT_KEYS = {"region", "hazard", "safe", "landable", "fires", "not_fires", "note"}


class FixtureError(ValueError):
    """A fixture file that cannot be read or does not follow the format; the message names file and field."""


@dataclass(frozen=True)
class Bound:
    op: str  # >= <= > < ==
    value: float
    text: str

    def holds(self, x: float) -> bool:
        if self.op == ">=":
            return x >= self.value - 1e-9
        if self.op == "<=":
            return x <= self.value + 1e-9
        if self.op == ">":
            return x > self.value
        if self.op == "<":
            return x < self.value
        return abs(x - self.value) <= 1e-6


@dataclass(frozen=True)
class Expectation:
    region: int
    bounds: dict[str, tuple[Bound, ...]]  # "hazard" | "safe" | "landable" -> bounds
    fires: tuple[str, ...] = ()
    not_fires: tuple[str, ...] = ()


@dataclass
class Fixture:
    name: str
    path: Path | None
    description: str
    graph: PssgGraph
    expectations: list[Expectation]
    provenance: str = "topkproofs"
    k: int = 3
    fire_weight: float = FIRE_WEIGHT


@dataclass
class CaseResult:
    """One expectation checked: `failures` empty when it passed."""

    fixture: str
    path: str
    region: int
    failures: list[str] = field(default_factory=list)
    observed: dict[str, float] = field(default_factory=dict)
    proofs: list[str] = field(default_factory=list)  # the region's hazard proofs, rendered
    fired: list[str] = field(default_factory=list)  # rules that fired (proofs >= the fire weight)
    expected_fires: tuple[str, ...] = ()

    @property
    def passed(self) -> bool:
        return not self.failures

    def to_json(self) -> dict:
        return {"fixture": self.fixture, "path": self.path, "region": self.region, "passed": self.passed,
                "failures": self.failures, "observed": self.observed, "fired": self.fired, "proofs": self.proofs}


def shipped_fixture_dir() -> Path:
    """`services/reasoner/rules/tests/`: the unit tests of the shipped landing.scl."""
    from importlib import resources

    return Path(str(resources.files("nsl_reasoner.rules").joinpath("tests")))


def discover(paths: list[Path]) -> list[Path]:
    """Fixture files of the given files and folders (*.yaml, *.yml, *.json in a folder), sorted."""
    out: list[Path] = []
    for p in paths:
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.suffix in (".yaml", ".yml", ".json") and q.is_file())
        else:
            out.append(p)
    return out


def _fail(where: str, msg: str) -> FixtureError:
    return FixtureError(f"{where}: {msg}")


def load_fixture(path: Path) -> Fixture:
    """Read and validate one fixture file (YAML, or JSON by extension)."""
    where = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise _fail(where, f"cannot read: {getattr(e, 'strerror', None) or e}") from None
    try:
        if path.suffix == ".json":
            doc = json.loads(text)
        else:
            import yaml

            doc = yaml.safe_load(text)
    except Exception as e:  # yaml.YAMLError / json.JSONDecodeError: both say line and column
        raise _fail(where, f"not valid {'JSON' if path.suffix == '.json' else 'YAML'}: {e}") from None
    return parse_fixture(doc, where, path)


def parse_fixture(doc: Any, where: str, path: Path | None = None) -> Fixture:
    if not isinstance(doc, dict):
        raise _fail(where, "a fixture is a mapping with `regions`, `relations` and `expect`")
    unknown = set(doc) - _KEYS
    if unknown:
        raise _fail(where, f"unknown key(s) {', '.join(sorted(unknown))}; known: {', '.join(sorted(_KEYS))}")
    name = str(doc.get("name") or (path.stem if path else "fixture"))
    regions_doc = doc.get("regions")
    if not isinstance(regions_doc, list) or not regions_doc:
        raise _fail(where, "`regions` must be a non-empty list")
    regions: list[Region] = []
    ids: set[int] = set()
    for i, rd in enumerate(regions_doc):
        regions.append(_region(rd, f"{where}: regions[{i}]"))
        if regions[-1].id in ids:
            raise _fail(where, f"regions[{i}]: region id {regions[-1].id} appears twice")
        ids.add(regions[-1].id)
    relations: list[Relation] = []
    seen: set[tuple[str, int, int]] = set()
    for i, rel in enumerate(doc.get("relations") or []):
        r = _relation(rel, f"{where}: relations[{i}]", ids)
        pairs = [(r.name, r.a, r.b)]
        if r.name in SYMMETRIC_RELATIONS:
            pairs.append((r.name, r.b, r.a))
        for key in pairs:
            if key not in seen:
                seen.add(key)
                relations.append(Relation(name=key[0], a=key[1], b=key[2], p=r.p))
    exp_doc = doc.get("expect")
    if not isinstance(exp_doc, list) or not exp_doc:
        raise _fail(where, "`expect` must be a non-empty list of {region, hazard / safe / landable bounds, fires}")
    expectations = [_expectation(e, f"{where}: expect[{i}]", ids) for i, e in enumerate(exp_doc)]
    prov = str(doc.get("provenance", "topkproofs"))
    k = doc.get("k", 3)
    if not isinstance(k, int) or k < 1:
        raise _fail(where, f"`k` must be a positive integer, got {k!r}")
    fw = _prob(doc.get("fire_weight", FIRE_WEIGHT), f"{where}: fire_weight")
    graph = fixture_graph(regions, relations)
    return Fixture(name, path, str(doc.get("description", "")), graph, expectations, prov, k, fw)


def fixture_graph(regions: list[Region], relations: list[Relation], frame_id: int = 0) -> PssgGraph:
    """A PssgGraph around hand-made regions (no image: a 1x1 region map, 100x100 px intrinsics)."""
    import numpy as np

    return PssgGraph(frame_id=frame_id, regions=regions, relations=relations,
                     region_map=np.zeros((1, 1), dtype=np.uint16),
                     intrinsics=Intrinsics(fx=100.0, fy=100.0, cx=50.0, cy=50.0, width=100, height=100), gsd_m=0.1)


def _region(rd: Any, where: str) -> Region:
    if not isinstance(rd, dict):
        raise _fail(where, "a region is a mapping with `id` and `class` or `posterior`")
    unknown = set(rd) - _REGION_KEYS
    if unknown:
        raise _fail(where, f"unknown key(s) {', '.join(sorted(unknown))}; known: {', '.join(sorted(_REGION_KEYS))}")
    rid = rd.get("id")
    if not isinstance(rid, int) or isinstance(rid, bool):
        raise _fail(where, f"`id` must be an integer region id, got {rid!r}")
    post = [0.0] * NUM_CLASSES
    if ("class" in rd) == ("posterior" in rd):
        raise _fail(where, "give exactly one of `class` (a class name) and `posterior` ({class name: p})")
    if "class" in rd:
        post[_class_id(rd["class"], where)] = 1.0
    else:
        pd = rd["posterior"]
        if not isinstance(pd, dict) or not pd:
            raise _fail(where, "`posterior` must map class names to probabilities")
        for cname, p in pd.items():
            post[_class_id(cname, where)] = _prob(p, f"{where}: posterior.{cname}")
        total = sum(post)
        if abs(total - 1.0) > 0.01:
            raise _fail(where, f"posterior sums to {total:.3f}, not 1")
    area = rd.get("area_m2", DEFAULT_AREA_M2)
    if not isinstance(area, (int, float)) or isinstance(area, bool) or area < 0:
        raise _fail(where, f"`area_m2` must be a non-negative number, got {area!r}")
    attrs = dict(DEFAULT_ATTRIBUTES)
    given = rd.get("attributes") or {}
    if not isinstance(given, dict):
        raise _fail(where, "`attributes` must map attribute names to probabilities")
    for a, p in given.items():
        if a not in ATTRIBUTES:
            raise _fail(where, f"unknown attribute {a!r}; known: {', '.join(ATTRIBUTES)}")
        attrs[a] = _prob(p, f"{where}: attributes.{a}")
    cls = max(range(NUM_CLASSES), key=lambda c: post[c])
    return Region(id=rid, cls=cls, posterior=post, area_m2=float(area), centroid_px=(50.0, 50.0),
                  bbox_px=(0, 0, 1, 1), attributes=attrs, age=5)


def _class_id(name: Any, where: str) -> int:
    if not isinstance(name, str) or name not in CLASS_ID:
        raise _fail(where, f"unknown class {name!r}; classes: {', '.join(CLASS_NAMES)}")
    return CLASS_ID[name]


def _prob(p: Any, where: str) -> float:
    if not isinstance(p, (int, float)) or isinstance(p, bool) or not (0.0 <= float(p) <= 1.0) or math.isnan(p):
        raise _fail(where, f"a probability in [0, 1] is needed, got {p!r}")
    return float(p)


def _relation(rel: Any, where: str, ids: set[int]) -> Relation:
    if isinstance(rel, str):
        m = _REL_RE.match(rel)
        if not m:
            raise _fail(where, f"cannot read {rel!r}; write \"near_to(1, 2): 0.9\"")
        name, a, b, p = m.group(1), int(m.group(2)), int(m.group(3)), m.group(4)
        p = 1.0 if p is None else float(p)
    elif isinstance(rel, dict) and len(rel) == 1 and isinstance(next(iter(rel)), str):
        # YAML reads `- near_to(1, 2): 0.9` (no quotes) as a one-key mapping
        (k, v), = rel.items()
        return _relation(f"{k}: {v}", where, ids)
    elif isinstance(rel, dict):
        name, a, b, p = rel.get("name"), rel.get("a"), rel.get("b"), rel.get("p", 1.0)
    elif isinstance(rel, list) and len(rel) in (3, 4):
        name, a, b = rel[0], rel[1], rel[2]
        p = rel[3] if len(rel) == 4 else 1.0
    else:
        raise _fail(where, f"cannot read relation {rel!r}; write \"near_to(1, 2): 0.9\"")
    if name not in RELATIONS:
        raise _fail(where, f"unknown relation {name!r}; relations: {', '.join(RELATIONS)}")
    for v in (a, b):
        if not isinstance(v, int) or v not in ids:
            raise _fail(where, f"{name}({a}, {b}): {v!r} is not a region id of this fixture")
    return Relation(name=name, a=a, b=b, p=_prob(p, where))


def _bounds(spec: Any, where: str) -> tuple[Bound, ...]:
    if isinstance(spec, bool):
        raise _fail(where, f"cannot read bound {spec!r}")
    if isinstance(spec, (int, float)):
        return (Bound("==", float(spec), f"== {spec}"),)
    if isinstance(spec, list) and len(spec) == 2 and all(isinstance(v, (int, float)) for v in spec):
        lo, hi = float(spec[0]), float(spec[1])
        if lo > hi:
            raise _fail(where, f"empty interval [{lo}, {hi}]")
        return (Bound(">=", lo, f">= {lo}"), Bound("<=", hi, f"<= {hi}"))
    if isinstance(spec, str):
        m = _BOUND_RE.match(spec)
        if m:
            op = m.group(1) or "=="
            return (Bound(op, float(m.group(2)), f"{op} {m.group(2)}"),)
    raise _fail(where, f"cannot read bound {spec!r}; write \">= 0.8\", \"<= 0.2\" or [0.1, 0.3]")


def _names(v: Any, where: str) -> tuple[str, ...]:
    if v is None:
        return ()
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise _fail(where, "a rule name or a list of rule names is needed")
    return tuple(v)


def _expectation(e: Any, where: str, ids: set[int]) -> Expectation:
    if not isinstance(e, dict):
        raise _fail(where, "an expectation is a mapping with `region` and bounds")
    unknown = set(e) - _EXPECT_KEYS
    if unknown:
        raise _fail(where, f"unknown key(s) {', '.join(sorted(unknown))}; known: {', '.join(sorted(_EXPECT_KEYS))}")
    rid = e.get("region")
    if rid not in ids:
        raise _fail(where, f"`region` {rid!r} is not a region id of this fixture")
    bounds = {k: _bounds(e[k], f"{where}: {k}") for k in ("hazard", "safe", "landable") if k in e}
    fires = _names(e.get("fires"), f"{where}: fires")
    not_fires = _names(e.get("not_fires"), f"{where}: not_fires")
    if not bounds and not fires and not not_fires:
        raise _fail(where, "expects nothing: give hazard / safe / landable bounds or fires / not_fires")
    return Expectation(int(rid), bounds, fires, not_fires)


def run_fixture(fx: Fixture, reasoner_for) -> list[CaseResult]:
    """Check one fixture. `reasoner_for(provenance, k)` gives a `bridge.Reasoner` for the rule set under test."""
    assessment: Assessment = reasoner_for(fx.provenance, fx.k).assess(fx.graph)
    verdicts = {v.id: v for v in assessment.verdicts}
    out = []
    for ex in fx.expectations:
        v = verdicts[ex.region]
        res = CaseResult(fx.name, str(fx.path) if fx.path else fx.name, ex.region, expected_fires=ex.fires)
        res.observed = {"hazard": v.hazard, "safe": v.safe, "landable": v.landable}
        res.proofs = [f"{p.prob:.3f} {' <- '.join(p.rules) or '(unnamed)'}: "
                      + ", ".join(f"{'not ' if f.negated else ''}{f.pred}({', '.join(map(str, f.args))}) {f.p:.2f}"
                                  for f in p.facts) for p in v.hazard_proofs]
        fired = list(dict.fromkeys(r for p in v.hazard_proofs if p.prob >= fx.fire_weight for r in p.rules))
        res.fired = fired
        for what, bounds in ex.bounds.items():
            x = res.observed[what]
            for b in bounds:
                if not b.holds(x):
                    res.failures.append(f"P({what}) = {x:.4f}, expected {b.text}")
        for r in ex.fires:
            if r not in fired:
                res.failures.append(f"`{r}` must fire (a hazard proof >= {fx.fire_weight:g} naming it) but the"
                                    f" rules that fired are {', '.join(fired) or '(none)'}")
        for r in ex.not_fires:
            if r in fired:
                res.failures.append(f"`{r}` must not fire but a hazard proof >= {fx.fire_weight:g} names it")
        out.append(res)
    return out


def run_fixtures(paths: list[Path], rules: str | Path | None = None, *, program=None,
                 budget=None) -> tuple[list[CaseResult], list[str]]:
    """Run fixture files against a rule file (None = shipped landing.scl) or a compiled `program`.

    budget: an `nsl_engine.Budget` for each fixture's run (a set over it fails that fixture).

    Returns the case results and, per fixture file that could not be run, an error line
    (`FixtureError`, or a reasoner error such as a rule set without `hazard`).
    """
    from nsl_engine.api import compile_program
    from nsl_engine.errors import ReasonerError

    from .bridge import Reasoner, load_rules

    if program is None:
        text, ident = load_rules(rules)
        program = compile_program(text)
    else:
        ident = "<program>"
    cache: dict[tuple[str, int], Any] = {}

    def reasoner_for(provenance: str, k: int):
        key = (provenance, k)
        if key not in cache:
            cache[key] = Reasoner(program=program, provenance=provenance, k=k, rules_id=ident, budget=budget)
        return cache[key]

    results: list[CaseResult] = []
    errors: list[str] = []
    for p in paths:
        try:
            fx = load_fixture(p)
            results += run_fixture(fx, reasoner_for)
        except FixtureError as e:
            errors.append(str(e))
        except ReasonerError as e:
            errors.append(f"{p}: the rule set cannot assess this fixture: {e}")
    return results, errors


def coverage(results: list[CaseResult], hazard_rules: list[str]) -> tuple[list[str], list[str]]:
    """(covered, uncovered) named hazard rules: covered = a passing case expects it to fire."""
    covered = {r for c in results if c.passed for r in c.expected_fires}
    return [r for r in hazard_rules if r in covered], [r for r in hazard_rules if r not in covered]
