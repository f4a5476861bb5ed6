"""Bridge between the probabilistic scene graph and the rule set (pure: no I/O but reading rules).

PSSG -> facts (`graph_facts`):
- `<class>(r)` for each class whose posterior is at least `min_fact_prob`, p = posterior; the class
  facts of one region form a mutually exclusive set (a region has one class);
- `<attribute>(r)` for every attribute the rules use, p = the region's attribute probability
  (never pruned when a rule negates that attribute: a missing fact would make `not a(r)` certain;
  an attribute the PSSG did not provide gets p = 0.5, "unknown");
- `<relation>(a, b)` for every relation the rules use, p = the graph's probability; pairs below
  `min_fact_prob` are dropped unless a rule negates the relation;
- certain facts `region(r)`, `area_m2(r, floor(area))`, `landable_pct(r, round(100 * landable mass))`.
DetFOL (`deterministic=True`): the same facts without probabilities, kept when p >= the rule file's
`detfol_threshold_pct` / 100 (default 0.5), evaluated under `unit`.

Results -> `nsl_schemas.messages.Assessment`: one `RegionVerdict` per region with P(hazard),
P(safe), P(landable) and the top-k proofs of hazard and safe (rule names + input facts).
"""

from __future__ import annotations

import dataclasses
import gc
import hashlib
import math
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from nsl_engine.api import InputFact, Result, compile_program, run
from nsl_engine.compiler import BNeg, CompiledProgram
from nsl_engine.errors import ReasonerError
from nsl_engine.provenance import accelerator, flatten_rules
from nsl_engine.runtime import Budget
from nsl_schemas.messages import Assessment, Fact, Proof, PssgGraph, RegionVerdict, RelationTable
from nsl_schemas.taxonomy import CLASS_NAMES, LANDABLE
from nsl_schemas.vocab import ATTRIBUTES, RELATIONS

__all__ = [
    "DEFAULT_RULES",
    "load_rules",
    "rules_identity",
    "graph_facts",
    "grouped_facts",
    "assess",
    "verdicts_from_result",
    "Reasoner",
    "BridgeConfig",
]

DEFAULT_RULES = "landing.scl"
UNKNOWN_ATTRIBUTE_PROB = 0.5
_LANDABLE_IDS = tuple(sorted(LANDABLE))


def _plain_dataclass(cls: type, names: tuple[str, ...]) -> bool:
    """True when building `cls` is only setting `names` in order (what the C `proofs` may then do directly)."""
    return (dataclasses.is_dataclass(cls) and tuple(f.name for f in dataclasses.fields(cls)) == names
            and not hasattr(cls, "__post_init__") and "__slots__" not in vars(cls)
            and cls.__new__ is object.__new__ and cls.__setattr__ is object.__setattr__)


_PROOF_FIELDS = ("prob", "rules", "facts")
_FACT_FIELDS = ("pred", "args", "p", "negated")
_PLAIN_MESSAGES = _plain_dataclass(Proof, _PROOF_FIELDS) and _plain_dataclass(Fact, _FACT_FIELDS)


def load_rules(path: str | Path | None = None) -> tuple[str, str]:
    """(source text, identity) of a rule file; None = the shipped `landing.scl` (package data)."""
    if path is None:
        text = resources.files("nsl_reasoner.rules").joinpath(DEFAULT_RULES).read_text(encoding="utf-8")
        return text, rules_identity(DEFAULT_RULES, text)
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ReasonerError(f"cannot read rule file {p}: {e.strerror or e}") from None
    return text, rules_identity(p.name, text)


def rules_identity(name: str, text: str) -> str:
    """`landing.scl@1a2b3c4d`: file name and the first 8 hex digits of the content's SHA-256."""
    return f"{name}@{hashlib.sha256(text.encode('utf-8')).hexdigest()[:8]}"


@dataclass(frozen=True)
class BridgeConfig:
    """How a graph becomes facts. Probabilities are in [0, 1]."""

    min_fact_prob: float = 0.01  # positive-only facts below this are not emitted (speed; < 1 % effect)
    detfol_threshold: float | None = None  # None: the rule file's `detfol_threshold_pct` / 100, else 0.5


class _ProgramInfo:
    """What the bridge needs to know about a compiled rule set."""

    def __init__(self, program: CompiledProgram) -> None:
        self.program = program
        rels = program.relations
        used: set[str] = set()
        negated: set[str] = set()
        for rule in program.rules:
            for lit in rule.body:
                rel = getattr(lit, "rel", None)
                if rel is not None:
                    used.add(rel)
                    if isinstance(lit, BNeg):
                        negated.add(rel)
        self.classes = [(i, n) for i, n in enumerate(CLASS_NAMES) if n in used and _arity(rels, n) == 1]
        self.attributes = [a for a in ATTRIBUTES if a in used and _arity(rels, a) == 1]
        self.relations = {r for r in RELATIONS if r in used and _arity(rels, r) == 2}
        self.negated = negated
        self.has_region = _arity(rels, "region") == 1
        self.has_area = _arity(rels, "area_m2") == 2
        self.has_landable_pct = _arity(rels, "landable_pct") == 2
        pct = [f.values[0] for f in program.facts if f.rel == "detfol_threshold_pct" and len(f.values) == 1]
        self.detfol_threshold = pct[0] / 100.0 if pct else 0.5
        # proofs in the assessment name the `r_...` rules (and the verdict relation's own rule when
        # no such rule is involved); only those rule names are tracked during evaluation
        self.explained_rules = {i for i, (n, r) in enumerate(zip(program.rule_names, _rule_heads(program),
                                                                  strict=True))
                                if n.startswith("r_") or r in ("hazard", "safe", "landable")}


def _rule_heads(program: CompiledProgram) -> list[str]:
    heads = [""] * len(program.rule_names)
    for rule in program.rules:
        if rule.rule_id >= 0:
            heads[rule.rule_id] = rule.head
    return heads


def _arity(rels, name: str) -> int:
    info = rels.get(name)
    return -1 if info is None else info.arity


def graph_facts(graph: PssgGraph, program: CompiledProgram, *, deterministic: bool = False,
                config: BridgeConfig | None = None, info: _ProgramInfo | None = None) -> list[InputFact]:
    """The input facts of one graph for a rule set (see the module docstring), as `InputFact`s."""
    grouped = grouped_facts(graph, program, deterministic=deterministic, config=config, info=info)
    return [InputFact(*f) for facts in grouped.values() for f in facts]


def grouped_facts(graph: PssgGraph, program: CompiledProgram, *, deterministic: bool = False,
                  config: BridgeConfig | None = None, info: _ProgramInfo | None = None) -> dict[str, list[tuple]]:
    """`graph_facts` as {relation: [(relation, values, prob, group)]}, the runtime's own input form."""
    cfg = config or BridgeConfig()
    info = info or _ProgramInfo(program)
    floor = cfg.min_fact_prob
    threshold = cfg.detfol_threshold if cfg.detfol_threshold is not None else info.detfol_threshold
    out: dict[str, list[tuple]] = {}

    def bucket(name: str) -> list:
        lst = out.get(name)
        if lst is None:
            lst = out[name] = []
        return lst

    region_l = bucket("region") if info.has_region else None
    area_l = bucket("area_m2") if info.has_area else None
    pct_l = bucket("landable_pct") if info.has_landable_pct else None
    class_l = [(cid, name, bucket(name), name in info.negated) for cid, name in info.classes]
    attr_l = [(name, bucket(name), name in info.negated) for name in info.attributes]
    _region_facts(graph.regions, deterministic, floor, threshold, region_l, area_l, pct_l, class_l, attr_l)
    _relation_facts(graph.relations, {r: bucket(r) for r in info.relations}, deterministic, floor, threshold,
                    info.negated)
    return out


def _region_facts(regions: list, deterministic: bool, floor: float, threshold: float, region_l: list | None,
                  area_l: list | None, pct_l: list | None, class_l: list, attr_l: list) -> None:
    """The per-region facts (region, area, landable share, classes, attributes) into their buckets.

    class_l: [(class id, name, bucket, negated)]; attr_l: [(name, bucket, negated)]. Each bucket
    gets its facts in region order; values are Python ints and floats whatever the graph holds
    (numpy scalars from an in-process PSSG). One comprehension per bucket, not one append per fact:
    this is a large part of a frame's Python time.
    """
    if not regions:
        return
    ids = [int(r.id) for r in regions]
    keys = [(rid,) for rid in ids]
    if region_l is not None:
        region_l += [("region", key, None, None) for key in keys]
    if area_l is not None:
        area_l += [("area_m2", (rid, int(math.floor(r.area_m2))), None, None) for rid, r in zip(ids, regions, strict=True)]
    posts = [list(map(float, r.posterior)) for r in regions] if class_l or pct_l is not None else []
    if pct_l is not None:
        lids = _LANDABLE_IDS
        pct_l += [("landable_pct", (rid, int(round(100.0 * sum([post[c] for c in lids])))), None, None)
                  for rid, post in zip(ids, posts, strict=True)]
    if deterministic:
        for cid, name, lst, _neg in class_l:
            lst += [(name, key, None, None) for key, post in zip(keys, posts, strict=True) if post[cid] >= threshold]
    else:
        groups = [("class", rid) for rid in ids]
        for cid, name, lst, neg in class_l:
            if neg:  # a missing fact would make `not <class>(r)` certain
                lst += [(name, key, post[cid], g) for key, post, g in zip(keys, posts, groups, strict=True)]
            else:
                lst += [(name, key, p, g) for key, post, g in zip(keys, posts, groups, strict=True) if (p := post[cid]) >= floor]
    if attr_l:
        unknown = UNKNOWN_ATTRIBUTE_PROB
        attrs = [r.attributes for r in regions]
        for name, lst, neg in attr_l:
            col = [float(a.get(name, unknown)) for a in attrs]
            if deterministic:
                lst += [(name, key, None, None) for key, p in zip(keys, col, strict=True) if p >= threshold]
            elif neg:
                lst += [(name, key, p, None) for key, p in zip(keys, col, strict=True)]
            else:
                lst += [(name, key, p, None) for key, p in zip(keys, col, strict=True) if p >= floor]


def _relation_facts(table: RelationTable, rel_lists: dict[str, list], deterministic: bool, floor: float,
                    threshold: float, negated: frozenset[str] | set[str]) -> None:
    """Append the relation facts the program reads to their buckets, in graph order.

    Works on the graph's columns: only the relations the program reads become tuples. A graph
    listing a pair twice keeps the first; below `floor` (or, deterministic, below `threshold`) a
    relation is no fact unless the program negates it.
    """
    if not len(table) or not rel_lists:
        return
    codes = np.asarray([RELATIONS.index(r) for r in rel_lists], np.uint8)
    idx = np.flatnonzero(np.isin(table.code, codes))
    if idx.size == 0:
        return
    code, a, b = table.code[idx], table.a[idx], table.b[idx]
    order = np.lexsort((b, a, code))  # stable: the first of equal keys keeps the lowest row
    dup = np.zeros(idx.size, bool)
    same = (code[order][1:] == code[order][:-1]) & (a[order][1:] == a[order][:-1]) & (b[order][1:] == b[order][:-1])
    dup[order[1:][same]] = True
    p = table.p[idx]
    if deterministic:
        keep = p >= threshold
    else:
        neg = np.asarray([RELATIONS.index(r) for r in rel_lists if r in negated], np.uint8)
        keep = (p >= floor) | np.isin(code, neg)
    keep &= ~dup
    for c, x, y, q in zip(code[keep].tolist(), a[keep].tolist(), b[keep].tolist(), p[keep].tolist(), strict=True):
        name = RELATIONS[c]
        rel_lists[name].append((name, (x, y), None if deterministic else q, None))


class _ProofBuilder:
    """Proof messages straight from top-k clauses, sharing one Fact message per input literal."""

    def __init__(self, result: Result) -> None:
        db = result.db
        self.names = db.program.rule_names
        self.fact_rel = db.fact_rel
        self.fact_values = db.fact_values
        self.probs = db.provenance.fact_probs
        n = len(self.probs)
        # Fact messages by fact id, built on first use (lists: cheaper than a dict keyed by (id, negated))
        self._pos: list[Fact | None] = [None] * n
        self._neg: list[Fact | None] = [None] * n
        self.rules: dict[tuple, list[str]] = {}
        # The C accelerator builds the same messages from the same caches (docs/RESULTS.md: it buys
        # about a sixth of a frame); `_c_args` are its arguments after the tag.
        c = accelerator() if db.provenance.accelerated else None
        self._c = c.proofs if c is not None else None
        self._c_args = (self._pos, self._neg, self.fact_rel, self.fact_values, self.probs, self.rules, self.rule_names,
                        Proof, _PROOF_FIELDS, Fact, _FACT_FIELDS, _PLAIN_MESSAGES)

    def fact(self, fid: int, negated: bool) -> Fact:
        cache = self._neg if negated else self._pos
        msg = cache[fid]
        if msg is None:
            msg = cache[fid] = Fact(pred=self.fact_rel[fid], args=list(self.fact_values[fid]), p=self.probs[fid],
                                    negated=negated)
        return msg

    def rule_names(self, chain) -> list[str]:
        hit = self.rules.get(chain)  # chains are small nested tuples of rule ids: cheap to hash, often repeated
        if hit is None:
            names = [self.names[r] for r in reversed(flatten_rules(chain))]
            named = [n for n in names if n.startswith("r_")]
            hit = self.rules[chain] = named or names[:1]
        return hit

    def proofs(self, tag) -> list[Proof]:
        """One Proof per clause, in the tag's order; its facts by ascending fact id (`not` where negated)."""
        if self._c is not None:
            return self._c(tag, *self._c_args)
        pos_msgs, fact, rule_names = self._pos, self.fact, self.rule_names
        out = []
        for p, pos, neg, _g, chain in tag:
            if neg:
                facts = [fact(f, f in neg) for f in sorted(pos | neg)]
            else:
                facts = [m if (m := pos_msgs[f]) is not None else fact(f, False) for f in sorted(pos)]
            out.append(Proof(prob=p, rules=rule_names(chain), facts=facts))
        return out


def verdicts_from_result(graph: PssgGraph, result: Result) -> list[RegionVerdict]:
    """One verdict per graph region, in graph order (0 and no proofs where a relation has no tuple for it)."""
    db = result.db
    prov = db.provenance
    recover = prov.recover
    builder = _ProofBuilder(result) if prov.tracks_proofs else None
    c_proofs = builder._c if builder is not None else None
    c_args = builder._c_args if builder is not None else ()
    py_proofs = builder.proofs if builder is not None else None

    def proofs(tag) -> list[Proof]:
        if tag is None or builder is None:
            return []
        return c_proofs(tag, *c_args) if c_proofs is not None else py_proofs(tag)

    def rel(name: str) -> dict:
        return {t[0]: tag for t, tag in db.relations.get(name, {}).items()}

    hazard, safe, landable = rel("hazard"), rel("safe"), rel("landable")
    verdicts = []
    append = verdicts.append
    for reg in graph.regions:
        rid = int(reg.id)
        h, s, lnd = hazard.get(rid), safe.get(rid), landable.get(rid)
        append(RegionVerdict(id=rid, hazard=0.0 if h is None else recover(h), safe=0.0 if s is None else recover(s),
                             landable=0.0 if lnd is None else recover(lnd), hazard_proofs=proofs(h),
                             safe_proofs=proofs(s)))
    return verdicts


def assess(graph: PssgGraph, program: CompiledProgram | str | None = None, provenance: str = "topkproofs",
           k: int = 3, *, deterministic: bool = False, config: BridgeConfig | None = None,
           rules_id: str = "") -> Assessment:
    """Pure core: a graph and a rule set (compiled, source text, or None = the shipped rules) -> Assessment."""
    if program is None or isinstance(program, str):
        text, ident = load_rules() if program is None else (program, rules_identity("<source>", program))
        program = compile_program(text)
        rules_id = rules_id or ident
    return Reasoner(program=program, provenance=provenance, k=k, deterministic=deterministic, config=config,
                    rules_id=rules_id).assess(graph)


class Reasoner:
    """The reasoner stage core: compile the rule set once, assess each graph.

    rules: path of a `.scl` file (None = the shipped landing.scl). provenance / k: as `nsl scallop run`.
    deterministic: DetFOL facts (thresholded), normally with provenance="unit" (`Reasoner.detfol()`).
    `source` is the rule text when known (read from `rules`, or given with `program`): what a hot
    swap publishes and a replay re-runs. budget: tuple / time bounds of each frame's run
    (`nsl_engine.Budget`; None = none), e.g. while vetting a rule set nobody has run yet.
    """

    def __init__(self, rules: str | Path | None = None, provenance: str = "topkproofs", k: int = 3, *,
                 deterministic: bool = False, config: BridgeConfig | None = None,
                 program: CompiledProgram | None = None, rules_id: str = "", source: str = "",
                 budget: Budget | None = None) -> None:
        from nsl_engine.provenance import PROVENANCES

        if provenance not in PROVENANCES:
            raise ReasonerError(f"unknown provenance {provenance!r}; known: {', '.join(PROVENANCES)}")
        if k < 1:
            raise ReasonerError(f"k must be at least 1, got {k}")
        if program is None:
            source, rules_id = load_rules(rules)
            program = compile_program(source)
        for name in ("hazard", "safe", "landable"):
            if name not in program.relations:
                raise ReasonerError(f"the rule set defines no `{name}` relation; the assessment needs hazard, safe"
                                    " and landable")
        self.program = program
        self.provenance = provenance
        self.k = k
        self.deterministic = deterministic
        self.config = config or BridgeConfig()
        self.rules_id = rules_id
        self.source = source
        self.budget = budget
        self._info = _ProgramInfo(program)

    @classmethod
    def detfol(cls, rules: str | Path | None = None, **kwargs) -> Reasoner:
        """The DetFOL ablation: same rules, facts thresholded at the rule file's threshold, `unit`."""
        return cls(rules, provenance="unit", deterministic=True, **kwargs)

    def facts(self, graph: PssgGraph) -> list[InputFact]:
        """The input facts this reasoner feeds the rules for `graph`."""
        return graph_facts(graph, self.program, deterministic=self.deterministic, config=self.config,
                           info=self._info)

    def evaluate(self, graph: PssgGraph, outputs: tuple[str, ...] = ("landable", "hazard", "safe")) -> Result:
        """Run the rules on one graph; the Result gives those relations with probabilities and proofs."""
        facts = grouped_facts(graph, self.program, deterministic=self.deterministic, config=self.config,
                              info=self._info)
        return run(self.program, self.provenance, self.k, outputs=list(outputs), facts=facts, check=False,
                   track_rules=self._info.explained_rules, budget=self.budget)

    def assess(self, graph: PssgGraph) -> Assessment:
        t0 = time.perf_counter()
        gc_was_enabled = gc.isenabled()
        gc.disable()  # many small acyclic objects; see runtime.evaluate
        try:
            result = self.evaluate(graph)
            verdicts = verdicts_from_result(graph, result)
            # Free the evaluation's tuples and tags while the collector is still off: alive when it is
            # switched back on, the first allocation would make it scan all of them (~15 % of the time).
            del result
            ms = (time.perf_counter() - t0) * 1e3
            out = Assessment(vehicle=graph.vehicle, frame_id=graph.frame_id, stamp_ns=graph.stamp_ns,
                             verdicts=verdicts, graph=graph, provenance=self.provenance, k=self.k,
                             rules=self.rules_id, reason_ms=ms)
        finally:
            if gc_was_enabled:
                gc.enable()
        return out
