"""docs/ARCHITECTURE.md's layout table matches the folders: every row's path exists, every package
row names the distribution its pyproject.toml declares and an import package that is there, and
every top-level folder and every `services/*` package has a row."""

from __future__ import annotations

import re
import subprocess
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_ROW = re.compile(r"^\| `([^`]+)/` \| (?:`([^`]+)` \(`([^`]+)`\))? *\|")


def _rows() -> dict[str, tuple[str | None, str | None]]:
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    section = text.split("## Layout", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        m = _ROW.match(line)
        if m:
            rows[m.group(1)] = (m.group(2), m.group(3))
    assert rows, "no layout table under '## Layout' in docs/ARCHITECTURE.md"
    return rows


def _top_level_folders() -> set[str]:
    """Top-level folders holding files git tracks (or would track): not venvs, caches or data."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                         cwd=ROOT, capture_output=True, check=True, timeout=60).stdout.decode()
    return {p.split("/", 1)[0] for p in out.split("\0") if "/" in p and not p.startswith(".")}


def test_every_row_is_a_folder_with_the_package_it_names():
    bad = []
    for path, (dist, module) in _rows().items():
        folder = ROOT / path
        if not folder.is_dir():
            bad.append(f"{path}/: no such folder")
            continue
        if dist is None:
            continue
        project = folder / "pyproject.toml"
        if not project.is_file():
            bad.append(f"{path}/: names {dist} but has no pyproject.toml")
            continue
        name = tomllib.loads(project.read_text(encoding="utf-8"))["project"]["name"]
        if name != dist:
            bad.append(f"{path}/: the table says {dist}, pyproject.toml says {name}")
        if not (folder / module).is_dir():
            bad.append(f"{path}/: no import package {module}/")
    assert not bad, "\n".join(bad)


def test_every_folder_and_package_has_a_row():
    rows = set(_rows())
    wanted = _top_level_folders() - {"services"}
    wanted |= {f"services/{p.parent.name}" for p in (ROOT / "services").glob("*/pyproject.toml")}
    missing = sorted(wanted - rows)
    assert not missing, f"docs/ARCHITECTURE.md's layout table has no row for {missing}"
