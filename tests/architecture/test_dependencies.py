"""The package dependency graph: pyproject files and the actual imports against the declared graph.

`GRAPH` below is the design (docs/ARCHITECTURE.md#layout points here): which NeuroSymLand
distributions each one may depend on. The tests read every package's pyproject.toml (required
dependencies and extras) and scan every module of it for imports (`ast`, also imports inside
functions), then check:

- the pyproject dependencies are exactly the declared edges (extras included), and the graph has
  no cycle, extras counted (the old `nsl-reasoner[workbench]` -> nsl-eval -> nsl-reasoner cycle);
- the engine depends on and imports no nsl package; no runtime service (`services/*`) depends,
  even transitively, on the evaluator, the simulator, the in-process pipeline or the tools;
- every import of another nsl package is declared: a module-level import by a required
  dependency; an import inside a function by a required dependency or by one of the package's
  extras (the camera's `sim://` source, the segmenter's training data). The CLI is the one
  composition root: each command imports its stage's package inside the command, so it declares
  only what its start-up needs and may import any package lazily, never at module level.

The checks are plain functions of a repository root, so the last tests run them on small
synthetic trees to show that each kind of violation is reported with the file and line.
"""

from __future__ import annotations

import ast
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# The declared graph: distribution -> the nsl distributions it requires.
GRAPH: dict[str, set[str]] = {
    "nsl-schemas": set(),
    "nsl-engine": set(),
    "nsl-runtime": {"nsl-schemas"},
    "nsl-camera": {"nsl-schemas", "nsl-runtime"},
    "nsl-segmenter": {"nsl-schemas", "nsl-runtime"},
    "nsl-pssg": {"nsl-schemas", "nsl-runtime"},
    "nsl-reasoner": {"nsl-engine", "nsl-schemas", "nsl-runtime"},
    "nsl-ranker": {"nsl-schemas", "nsl-runtime"},
    "nsl-gateway": {"nsl-schemas", "nsl-runtime"},
    "nsl-groundstation": {"nsl-schemas", "nsl-runtime"},
    "nsl-sim": {"nsl-schemas"},
    "nsl-pipeline": {"nsl-schemas", "nsl-segmenter", "nsl-pssg", "nsl-reasoner", "nsl-ranker"},
    "nsl-eval": {"nsl-schemas", "nsl-engine", "nsl-runtime", "nsl-camera", "nsl-segmenter", "nsl-pssg",
                 "nsl-reasoner", "nsl-ranker", "nsl-pipeline", "nsl-sim", "nsl-groundstation",  # the fleet bench's ground
                 "nsl-gateway"},  # the SITL closed loop drives the real gateway (nsl_eval.sitl)
    "nsl-tools": {"nsl-engine", "nsl-schemas", "nsl-runtime", "nsl-pssg", "nsl-reasoner", "nsl-eval"},
    "nsl-cli": {"nsl-schemas"},
}
# Optional features: (distribution, extra) -> the nsl distributions that extra adds.
EXTRAS: dict[tuple[str, str], set[str]] = {
    ("nsl-camera", "sim"): {"nsl-sim"},  # the `sim://` frame source
    ("nsl-segmenter", "train"): {"nsl-sim"},  # training data rendered by the simulator
}
COMPOSITION_ROOTS = {"nsl-cli"}  # may import any package, lazily (inside the command that needs it)
OFFLINE = {"nsl-sim", "nsl-eval", "nsl-pipeline", "nsl-tools"}  # never under a runtime service


@dataclass
class Package:
    """One installable package: where it is, its distribution name, its import names and edges."""

    path: Path  # the directory holding pyproject.toml, relative to the root
    name: str
    imports: set[str]  # top-level import names it provides, e.g. {"nsl_reasoner"}
    requires: set[str]  # nsl distributions in `dependencies`
    extras: dict[str, set[str]] = field(default_factory=dict)  # extra -> nsl distributions


@dataclass(frozen=True)
class Import:
    module: str  # top-level name, e.g. "nsl_eval"
    file: str  # relative to the root
    line: int
    lazy: bool  # inside a function (runs only when that function does)


def _dist(requirement: str) -> str:
    """The normalised distribution name of a PEP 508 requirement ("rerun-sdk==0.41.*" -> "rerun-sdk")."""
    return re.split(r"[\s\[<>=!~;@(]", requirement.strip(), maxsplit=1)[0].lower().replace("_", "-")


def _import_names(setuptools: dict) -> set[str]:
    pkgs = setuptools.get("packages", [])
    if isinstance(pkgs, dict):  # packages.find
        return {p.rstrip("*").rstrip(".") for p in pkgs.get("find", {}).get("include", [])}
    return {p.split(".")[0] for p in pkgs}


def load_packages(root: Path) -> dict[str, Package]:
    """Every package under `root` (each pyproject.toml but the workspace's own), by distribution name."""
    out: dict[str, Package] = {}
    for f in sorted(root.glob("**/pyproject.toml")):
        rel = f.parent.relative_to(root)
        if rel == Path(".") or any(p.startswith(".") or p in ("build", "node_modules") for p in rel.parts):
            continue
        data = tomllib.loads(f.read_text(encoding="utf-8"))
        project = data["project"]
        nsl = lambda reqs: {d for d in map(_dist, reqs) if d.startswith("nsl-")}  # noqa: E731
        pkg = Package(rel, project["name"], _import_names(data.get("tool", {}).get("setuptools", {})),
                      nsl(project.get("dependencies", [])),
                      {k: nsl(v) for k, v in project.get("optional-dependencies", {}).items()})
        assert pkg.name not in out, f"two packages named {pkg.name}: {out[pkg.name].path} and {rel}"
        out[pkg.name] = pkg
    return out


class _Imports(ast.NodeVisitor):
    def __init__(self, file: str) -> None:
        self.file = file
        self.depth = 0
        self.found: list[Import] = []

    def _function(self, node: ast.AST) -> None:
        self.depth += 1
        self.generic_visit(node)
        self.depth -= 1

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function

    def _add(self, name: str, node: ast.stmt) -> None:
        self.found.append(Import(name.split(".")[0], self.file, node.lineno, self.depth > 0))

    def visit_Import(self, node: ast.Import) -> None:
        for alias in node.names:
            self._add(alias.name, node)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if node.level == 0 and node.module:
            self._add(node.module, node)


def scan_imports(root: Path, pkg: Package) -> list[Import]:
    """Every import of an `nsl_*` module in the package's Python files (tests and build scripts aside)."""
    found: list[Import] = []
    base = root / pkg.path
    for py in sorted(base.rglob("*.py")):
        rel = py.relative_to(base)
        if py.name == "setup.py" or any(p in ("build", "tests") or p.startswith(".") or p.endswith(".egg-info")
                                        for p in rel.parts[:-1]):
            continue
        v = _Imports(str(py.relative_to(root)))
        v.visit(ast.parse(py.read_text(encoding="utf-8"), filename=str(py)))
        found += [i for i in v.found if i.module.startswith("nsl_")]
    return found


def _owners(pkgs: dict[str, Package]) -> dict[str, str]:
    return {name: p.name for p in pkgs.values() for name in p.imports}


def _cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle of the graph as a path a -> ... -> a, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(edges.get(n, ())):
            if state.get(m) == 1:
                return stack[stack.index(m):] + [m]
            if m not in state and (c := visit(m)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(edges):
        if n not in state and (c := visit(n)):
            return c
    return None


def _closure(edges: dict[str, set[str]], start: str) -> set[str]:
    seen: set[str] = set()
    todo = list(edges.get(start, ()))
    while todo:
        n = todo.pop()
        if n not in seen:
            seen.add(n)
            todo += edges.get(n, ())
    return seen


def graph_problems(pkgs: dict[str, Package], graph: dict[str, set[str]],
                   extras: dict[tuple[str, str], set[str]]) -> list[str]:
    """Where the pyproject files differ from the declared graph, and cycles (extras counted)."""
    out = []
    for name in sorted(set(pkgs) - set(graph)):
        out.append(f"{pkgs[name].path}/pyproject.toml: package {name} is not in the declared graph")
    for name in sorted(set(graph) - set(pkgs)):
        out.append(f"the declared graph names {name}, which no pyproject.toml defines")
    for name, pkg in sorted(pkgs.items()):
        want = graph.get(name, set())
        where = f"{pkg.path}/pyproject.toml"
        for d in sorted(pkg.requires - want):
            out.append(f"{where}: {name} requires {d}, an edge the declared graph does not have")
        for d in sorted(want - pkg.requires):
            out.append(f"{where}: {name} does not require {d}, which the declared graph says it does")
        for extra, deps in sorted(pkg.extras.items()):
            for d in sorted(deps - extras.get((name, extra), set())):
                out.append(f"{where}: extra [{extra}] of {name} adds {d}, an edge the declared graph does not have")
    for (name, extra), deps in sorted(extras.items()):
        if name in pkgs and not deps <= pkgs[name].extras.get(extra, set()):
            out.append(f"{pkgs[name].path}/pyproject.toml: extra [{extra}] of {name} lacks {sorted(deps)}")
    edges = {n: set(p.requires).union(*p.extras.values()) for n, p in pkgs.items()}
    if cycle := _cycle(edges):
        out.append("dependency cycle (extras counted): " + " -> ".join(cycle))
    return out


def layering_problems(pkgs: dict[str, Package], root: Path) -> list[str]:
    """The engine stands alone; runtime services never reach offline packages, even transitively."""
    out = []
    edges = {n: p.requires for n, p in pkgs.items()}
    for name, pkg in sorted(pkgs.items()):
        if name == "nsl-engine":
            deps = pkg.requires.union(*pkg.extras.values())
            if deps:
                out.append(f"{pkg.path}/pyproject.toml: the engine depends on {sorted(deps)}; it must stand alone")
            out += [f"{i.file}:{i.line}: the engine imports {i.module}; it must import no nsl package"
                    for i in scan_imports(root, pkg) if i.module not in pkg.imports]
        elif pkg.path.parts[0] == "services":
            if bad := _closure(edges, name) & OFFLINE:
                out.append(f"{pkg.path}/pyproject.toml: runtime service {name} depends on {sorted(bad)}"
                           " (evaluation, simulator, pipeline or tools)")
    return out


def import_problems(pkgs: dict[str, Package], root: Path) -> list[str]:
    """Imports of nsl packages that the importing package's pyproject does not declare."""
    owners = _owners(pkgs)
    out = []
    for name, pkg in sorted(pkgs.items()):
        optional = set().union(*pkg.extras.values())
        for i in scan_imports(root, pkg):
            dist = owners.get(i.module)
            if dist is None:
                out.append(f"{i.file}:{i.line}: imports {i.module}, which no package provides")
            elif dist == name or dist in pkg.requires:
                continue
            elif i.lazy and (dist in optional or name in COMPOSITION_ROOTS):
                continue
            elif dist in optional or name in COMPOSITION_ROOTS:
                out.append(f"{i.file}:{i.line}: imports {i.module} ({dist}, optional for {name}) at module level;"
                           " import it inside the function that needs it")
            else:
                out.append(f"{i.file}:{i.line}: imports {i.module}, but {pkg.path}/pyproject.toml does not"
                           f" declare {dist}")
    return out


# ----------------------------------------------------------------------------------- the repository


@pytest.fixture(scope="module")
def packages() -> dict[str, Package]:
    return load_packages(ROOT)


def test_every_package_is_found(packages):
    assert {"nsl-engine", "nsl-reasoner", "nsl-tools", "nsl-eval", "nsl-cli"} <= set(packages)
    assert packages["nsl-tools"].imports == {"nsl_rulebench"}
    assert packages["nsl-engine"].imports == {"nsl_engine"}


def test_the_declared_graph_has_no_cycle():
    edges = {n: set(d) for n, d in GRAPH.items()}
    for (n, _extra), deps in EXTRAS.items():
        edges[n] |= deps
    assert _cycle(edges) is None


def test_pyproject_dependencies_match_the_declared_graph(packages):
    problems = graph_problems(packages, GRAPH, EXTRAS)
    assert not problems, "\n".join(problems)


def test_the_engine_stands_alone_and_services_stay_online(packages):
    problems = layering_problems(packages, ROOT)
    assert not problems, "\n".join(problems)


def test_every_nsl_import_is_declared(packages):
    problems = import_problems(packages, ROOT)
    assert not problems, "\n".join(problems)


def test_the_scan_sees_lazy_imports(packages):
    """Imports inside functions count: the reasoner's stage shell and the CLI's commands have them."""
    cli = scan_imports(ROOT, packages["nsl-cli"])
    assert any(i.module == "nsl_reasoner" and i.lazy for i in cli)
    assert not any(i.lazy for i in scan_imports(ROOT, packages["nsl-engine"]))


# ----------------------------------------------------------------------------------- the checks fail


def _write(root: Path, rel: str, text: str) -> None:
    p = root / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text, encoding="utf-8")


def _pyproject(name: str, module: str, deps: list[str], extras: dict[str, list[str]] | None = None) -> str:
    lines = ["[project]", f'name = "{name}"', f"dependencies = {deps!r}".replace("'", '"')]
    if extras:
        lines.append("[project.optional-dependencies]")
        lines += [f"{k} = {v!r}".replace("'", '"') for k, v in extras.items()]
    lines += ["[tool.setuptools.packages.find]", f'include = ["{module}*"]']
    return "\n".join(lines) + "\n"


@pytest.fixture
def tree(tmp_path) -> Path:
    """A small repository shaped like this one: schemas, engine, one service, sim, eval, tools."""
    _write(tmp_path, "schemas/pyproject.toml", _pyproject("nsl-schemas", "nsl_schemas", []))
    _write(tmp_path, "schemas/nsl_schemas/__init__.py", "")
    _write(tmp_path, "engine/pyproject.toml", _pyproject("nsl-engine", "nsl_engine", []))
    _write(tmp_path, "engine/nsl_engine/__init__.py", "from . import api\n")
    _write(tmp_path, "services/pssg/pyproject.toml",
           _pyproject("nsl-pssg", "nsl_pssg", ["nsl-schemas"], {"sim": ["nsl-sim"]}))
    _write(tmp_path, "services/pssg/nsl_pssg/core.py",
           "from nsl_schemas import x\n\ndef demo():\n    import nsl_sim\n")
    _write(tmp_path, "sim/pyproject.toml", _pyproject("nsl-sim", "nsl_sim", ["nsl-schemas"]))
    _write(tmp_path, "sim/nsl_sim/__init__.py", "import nsl_schemas\n")
    _write(tmp_path, "eval/pyproject.toml", _pyproject("nsl-eval", "nsl_eval", ["nsl-pssg", "nsl-sim"]))
    _write(tmp_path, "eval/nsl_eval/sil.py", "import nsl_pssg\nimport nsl_sim\n")
    _write(tmp_path, "tools/pyproject.toml", _pyproject("nsl-tools", "nsl_rulebench", ["nsl-eval"]))
    _write(tmp_path, "tools/nsl_rulebench/evaluate.py", "def run():\n    from nsl_eval.sil import x\n")
    return tmp_path


SMALL_GRAPH = {"nsl-schemas": set(), "nsl-engine": set(), "nsl-pssg": {"nsl-schemas"}, "nsl-sim": {"nsl-schemas"},
               "nsl-eval": {"nsl-pssg", "nsl-sim"}, "nsl-tools": {"nsl-eval"}}
SMALL_EXTRAS = {("nsl-pssg", "sim"): {"nsl-sim"}}


def _problems(root: Path) -> list[str]:
    pkgs = load_packages(root)
    return graph_problems(pkgs, SMALL_GRAPH, SMALL_EXTRAS) + layering_problems(pkgs, root) + import_problems(pkgs, root)


def test_a_clean_tree_has_no_problem(tree):
    problems = _problems(tree)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("rel,text,expected", [
    # an undeclared import, even one inside a function
    ("services/pssg/nsl_pssg/extra.py", "def f():\n    import nsl_engine\n",
     "services/pssg/nsl_pssg/extra.py:2: imports nsl_engine, but services/pssg/pyproject.toml does not declare"
     " nsl-engine"),
    # an extra's package imported at module level: the service would load it on every start
    ("services/pssg/nsl_pssg/extra.py", "import nsl_sim\n",
     "services/pssg/nsl_pssg/extra.py:1: imports nsl_sim (nsl-sim, optional for nsl-pssg) at module level"),
    # the engine importing an nsl package
    ("engine/nsl_engine/api.py", "from nsl_schemas import taxonomy\n",
     "engine/nsl_engine/api.py:1: the engine imports nsl_schemas; it must import no nsl package"),
    # a cycle through an extra, as the old workbench extra made one
    ("services/pssg/pyproject.toml", _pyproject("nsl-pssg", "nsl_pssg", ["nsl-schemas"], {"sim": ["nsl-sim"],
                                                                                        "bench": ["nsl-eval"]}),
     "dependency cycle (extras counted): nsl-eval -> nsl-pssg -> nsl-eval"),
    # a runtime service requiring the evaluator (and so, transitively, the simulator)
    ("services/pssg/pyproject.toml", _pyproject("nsl-pssg", "nsl_pssg", ["nsl-schemas", "nsl-tools"]),
     "runtime service nsl-pssg depends on ['nsl-eval', 'nsl-sim', 'nsl-tools']"),
    # an edge in a pyproject that the declared graph does not have
    ("sim/pyproject.toml", _pyproject("nsl-sim", "nsl_sim", ["nsl-schemas", "nsl-engine"]),
     "sim/pyproject.toml: nsl-sim requires nsl-engine, an edge the declared graph does not have"),
    # a package the declared graph does not know
    ("extra/pyproject.toml", _pyproject("nsl-extra", "nsl_extra", []),
     "extra/pyproject.toml: package nsl-extra is not in the declared graph"),
])
def test_each_violation_is_reported_with_where(tree, rel, text, expected):
    _write(tree, rel, text)
    problems = _problems(tree)
    assert any(expected in p for p in problems), problems
