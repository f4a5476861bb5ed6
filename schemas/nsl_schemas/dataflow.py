"""The pipeline definition (`pipeline.yaml`, shipped in this package): loader and validation.

    from nsl_schemas.dataflow import pipeline
    flow = pipeline()                      # the shipped definition, loaded once
    flow.stage_names                       # camera, segmenter, ..., gateway: dataflow order
    flow.requires("ranker")                # the stages whose liveliness the ranker needs
    flow.stage("segmenter").input_key("uav0")   # "nsl/uav0/camera/frame", through nsl_schemas.keys
    flow.start_order                       # ("router", "ground", "gateway", ..., "camera")

A bad file raises `DataflowError` with one line naming the file, the line and the field, e.g.
`pipeline.yaml:31: stages[2].input: 'frames' is not the name of a key; known: assessment, ...`.
"""

from __future__ import annotations

import functools
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

__all__ = ["DEFINITION_PATH", "Dataflow", "DataflowError", "Process", "StageDef", "load_dataflow", "pipeline"]

DEFINITION_PATH: Final[Path] = Path(__file__).with_name("pipeline.yaml")
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_STAGE_FIELDS = {"name", "run", "input", "queue", "outputs", "reads", "requires", "inprocess"}
_PROCESS_FIELDS = {"name", "run"}
_TOP_FIELDS = {"version", "launcher", "stages", "processes"}


class DataflowError(ValueError):
    """A pipeline definition that cannot be used; the message names file, line and field."""


@dataclass(frozen=True)
class Process:
    """Something the supervisor starts: `run` are the launcher's words for it (e.g. [ground, view])."""

    name: str
    run: tuple[str, ...]


@dataclass(frozen=True)
class StageDef(Process):
    """One dataflow stage. Keys are `nsl_schemas.keys.Keys` attribute names, not expressions."""

    input: str | None = None
    queue: int = 1
    outputs: tuple[str, ...] = ()
    reads: tuple[str, ...] = ()
    requires: tuple[str, ...] = ()
    inprocess: bool = False

    def input_key(self, vehicle: str) -> str | None:
        """The input's key expression for `vehicle`, or None for a source stage."""
        return None if self.input is None else _resolve(self.input, vehicle)

    def output_keys(self, vehicle: str) -> tuple[str, ...]:
        return tuple(_resolve(k, vehicle) for k in self.outputs)

    def read_keys(self, vehicle: str) -> tuple[str, ...]:
        return tuple(_resolve(k, vehicle) for k in self.reads)


@dataclass(frozen=True)
class Dataflow:
    """A validated pipeline definition."""

    stages: tuple[StageDef, ...]
    processes: tuple[Process, ...]
    launcher: tuple[str, ...]
    path: Path

    @property
    def stage_names(self) -> tuple[str, ...]:
        """Stage names in dataflow order (source first)."""
        return tuple(s.name for s in self.stages)

    @property
    def inprocess(self) -> tuple[str, ...]:
        """The stages the in-process pipeline composes, in dataflow order."""
        return tuple(s.name for s in self.stages if s.inprocess)

    @property
    def start_order(self) -> tuple[str, ...]:
        """What a supervisor starts first to last: the processes, then the stages downstream first."""
        return (*(p.name for p in self.processes), *reversed(self.stage_names))

    def stage(self, name: str) -> StageDef:
        for s in self.stages:
            if s.name == name:
                return s
        raise KeyError(f"{self.path.name}: no stage {name!r}; stages: {', '.join(self.stage_names)}")

    def entry(self, name: str) -> Process:
        """A stage or a process by name."""
        for p in (*self.processes, *self.stages):
            if p.name == name:
                return p
        raise KeyError(f"{self.path.name}: no stage or process {name!r}; known: {', '.join(self.start_order)}")

    def requires(self, name: str) -> tuple[str, ...]:
        """The stages whose liveliness `name` needs before it acts."""
        return self.stage(name).requires

    def argv(self, name: str, *args: str, python: str | None = None) -> list[str]:
        """The command line that starts `name`: the launcher with "{python}" replaced by `python`
        (default: this interpreter), the entry's run words, then `args`."""
        exe = sys.executable if python is None else python
        return [w.replace("{python}", exe) for w in self.launcher] + [*self.entry(name).run, *args]


def _resolve(key_name: str, vehicle: str) -> str:
    from .keys import Keys

    return getattr(Keys(vehicle), key_name)


def _key_names() -> tuple[str, ...]:
    """The names a definition may use for keys: the plain key attributes of `Keys`."""
    from .keys import Keys

    k = Keys("v")
    return tuple(sorted(n for n, v in vars(k).items()
                        if isinstance(v, str) and v.startswith("nsl/v/") and "*" not in v and n != "root"))


# ------------------------------------------------------------------------------ loading
class _Doc:
    """YAML composed with line numbers: values as plain Python, `line(path)` for error messages."""

    def __init__(self, path: Path, text: str) -> None:
        import yaml

        self.path = path
        self.lines: dict[str, int] = {}
        try:
            node = yaml.compose(text, Loader=yaml.SafeLoader)
        except yaml.YAMLError as exc:
            mark = getattr(exc, "problem_mark", None)
            where = f"{path}:{mark.line + 1}" if mark is not None else str(path)
            problem = getattr(exc, "problem", None) or str(exc)
            raise DataflowError(f"{where}: not valid YAML: {problem}") from None
        self.value = None if node is None else self._build(node, "")

    def _build(self, node: Any, at: str) -> Any:
        import yaml

        self.lines.setdefault(at, node.start_mark.line + 1)  # a mapping key's own line wins
        if isinstance(node, yaml.MappingNode):
            out: dict[str, Any] = {}
            for k, v in node.value:
                key = str(k.value)
                sub = f"{at}.{key}" if at else key
                self.lines[sub] = k.start_mark.line + 1
                if key in out:
                    raise DataflowError(f"{self.path}:{k.start_mark.line + 1}: {sub}: given twice")
                out[key] = self._build(v, sub)
            return out
        if isinstance(node, yaml.SequenceNode):
            return [self._build(v, f"{at}[{i}]") for i, v in enumerate(node.value)]
        loader = yaml.SafeLoader("")
        try:
            return loader.construct_object(node, deep=True)
        finally:
            loader.dispose()

    def fail(self, at: str, message: str) -> DataflowError:
        probe = at
        while probe and probe not in self.lines:
            probe = probe.rsplit(".", 1)[0] if "." in probe else ""
        line = self.lines.get(probe)
        return DataflowError(f"{self.path}{f':{line}' if line else ''}: {at}: {message}")


def _words(doc: _Doc, value: Any, at: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(w, str) and w for w in value):
        raise doc.fail(at, f"must be a non-empty list of words, got {value!r}")
    return tuple(value)


def _names(doc: _Doc, value: Any, at: str, known: tuple[str, ...], what: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise doc.fail(at, f"must be a list of {what} names, got {value!r}")
    for i, v in enumerate(value):
        if v not in known:
            raise doc.fail(f"{at}[{i}]", f"{v!r} is not the name of {what}; known: {', '.join(known) or 'none'}")
    if len(set(value)) != len(value):
        raise doc.fail(at, f"names the same {what} twice: {value}")
    return tuple(value)


def _name(doc: _Doc, entry: dict[str, Any], at: str, seen: set[str]) -> str:
    name = entry.get("name")
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise doc.fail(f"{at}.name" if "name" in entry else at,
                       f"needs a name of lowercase letters, digits and _ (got {name!r})")
    if name in seen:
        raise doc.fail(f"{at}.name", f"{name!r} is defined twice")
    seen.add(name)
    return name


def _check_fields(doc: _Doc, entry: Any, at: str, allowed: set[str]) -> dict[str, Any]:
    if not isinstance(entry, dict):
        raise doc.fail(at, f"must be a mapping with {', '.join(sorted(allowed))}; got {entry!r}")
    unknown = sorted(set(entry) - allowed)
    if unknown:
        raise doc.fail(f"{at}.{unknown[0]}", f"unknown field; allowed: {', '.join(sorted(allowed))}")
    return entry


def parse_dataflow(text: str, path: Path) -> Dataflow:
    """Validates the definition `text` (read from `path`, which only names it in errors)."""
    doc = _Doc(path, text)
    top = doc.value
    if not isinstance(top, dict):
        raise DataflowError(f"{path}: must be a mapping with version, launcher, stages, processes")
    unknown = sorted(set(top) - _TOP_FIELDS)
    if unknown:
        raise doc.fail(unknown[0], f"unknown field; allowed: {', '.join(sorted(_TOP_FIELDS))}")
    if top.get("version") != 1:
        raise doc.fail("version", f"must be 1 (the format this loader reads), got {top.get('version')!r}")
    launcher = _words(doc, top.get("launcher"), "launcher")
    raw_stages = top.get("stages")
    if not isinstance(raw_stages, list) or not raw_stages:
        raise doc.fail("stages", "must be a non-empty list of stages")
    keys = _key_names()
    seen: set[str] = set()
    produced: dict[str, str] = {}  # key -> stage that publishes it
    stages: list[StageDef] = []
    for i, raw in enumerate(raw_stages):
        at = f"stages[{i}]"
        e = _check_fields(doc, raw, at, _STAGE_FIELDS)
        name = _name(doc, e, at, seen)
        run = _words(doc, e.get("run"), f"{at}.run")
        inp = e.get("input")
        if inp is not None:
            if inp not in keys:
                raise doc.fail(f"{at}.input", f"{inp!r} is not the name of a key; known: {', '.join(keys)}")
            if inp not in produced:
                raise doc.fail(f"{at}.input", f"{inp!r} is published by no earlier stage (stages are in dataflow order)")
        queue = e.get("queue", 1)
        if "queue" in e and inp is None:
            raise doc.fail(f"{at}.queue", "a stage without an input has no queue")
        if isinstance(queue, bool) or not isinstance(queue, int) or queue < 1:
            raise doc.fail(f"{at}.queue", f"must be an integer >= 1 (messages kept), got {queue!r}")
        outputs = _names(doc, e.get("outputs"), f"{at}.outputs", keys, "a key")
        for j, k in enumerate(outputs):
            if k in produced:
                raise doc.fail(f"{at}.outputs[{j}]", f"{k!r} is already published by stage {produced[k]!r}")
            produced[k] = name
        reads = _names(doc, e.get("reads"), f"{at}.reads", keys, "a key")
        requires = _names(doc, e.get("requires"), f"{at}.requires", tuple(s.name for s in stages), "an earlier stage")
        inprocess = e.get("inprocess", False)
        if not isinstance(inprocess, bool):
            raise doc.fail(f"{at}.inprocess", f"must be true or false, got {inprocess!r}")
        stages.append(StageDef(name=name, run=run, input=inp, queue=queue, outputs=outputs, reads=reads,
                               requires=requires, inprocess=inprocess))
    processes: list[Process] = []
    raw_procs = top.get("processes") or []
    if not isinstance(raw_procs, list):
        raise doc.fail("processes", "must be a list")
    for i, raw in enumerate(raw_procs):
        at = f"processes[{i}]"
        e = _check_fields(doc, raw, at, _PROCESS_FIELDS)
        processes.append(Process(name=_name(doc, e, at, seen), run=_words(doc, e.get("run"), f"{at}.run")))
    return Dataflow(stages=tuple(stages), processes=tuple(processes), launcher=launcher, path=path)


def load_dataflow(path: str | Path | None = None) -> Dataflow:
    """The definition at `path` (default: the shipped one); DataflowError naming file, line and field."""
    p = DEFINITION_PATH if path is None else Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise DataflowError(f"{p}: cannot read the pipeline definition: {exc}") from None
    return parse_dataflow(text, p)


@functools.cache
def pipeline() -> Dataflow:
    """The shipped definition, loaded and validated once per process."""
    return load_dataflow()
