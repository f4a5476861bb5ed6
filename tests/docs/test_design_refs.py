"""Links into the docs resolve: no file cites the old numbered design sections, every
`docs/<NAME>.md#<anchor>` reference (and every relative `NAME.md#anchor` or `#anchor` link inside
docs/*.md) names a heading or an explicit `<a id>` that the document has, and docs/DESIGN.md has
the sections the rest of the tree relies on.

Anchors are GitHub's: the heading text lower-cased, punctuation other than `-` and `_` dropped,
spaces turned into `-`, repeats numbered `-1`, `-2`, ...
"""

from __future__ import annotations

import os
import re
import subprocess
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
THIS = Path(__file__).resolve()
# Split so this file does not match itself.
OLD_REF = "DESIGN " + "\u00a7"
REQUIRED = ("layout", "messages", "perception", "scene-graph", "reasoning", "ranking", "safe-zone",
            "gateway", "ground-station", "deployment", "security", "evaluation")

_SKIP_DIRS = frozenset({".git", "node_modules", "__pycache__", "out", "data", "build"})
_SKIP_SUFFIXES = frozenset({".onnx", ".so", ".png", ".jpg", ".jpeg", ".rrd", ".pt", ".npz", ".npy", ".pyc",
                            ".whl", ".gz", ".zip", ".pdf"})
_MAX_BYTES = 4_000_000

# docs/NAME.md#anchor anywhere in the tree (code, comments, READMEs).
_REPO_REF = re.compile(r"docs/([A-Za-z0-9_]+\.md)#([A-Za-z0-9_-]+)")
# A section named in prose: "see docs/DESIGN.md, Safe zone" (a docstring's form of the link).
_NAMED_REF = re.compile(r"docs/DESIGN\.md, ([A-Z][a-z]+(?: [a-z]+)?)")
# Markdown link targets inside docs/*.md: (NAME.md#anchor) or (#anchor).
_MD_LINK = re.compile(r"\]\((?![a-z]+://)([A-Za-z0-9_./-]*?\.md)?#([^)\s]+)\)")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")
_EXPLICIT = re.compile(r"<a\s+(?:id|name)=\"([^\"]+)\"")


def _files() -> list[Path]:
    """Text files of the tree: git's tracked and untracked-but-not-ignored files, else a walk."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
                             cwd=ROOT, capture_output=True, check=True, timeout=60).stdout
        paths = [ROOT / p for p in out.decode().split("\0") if p]
    except (OSError, subprocess.SubprocessError):
        paths = []
        for d, dirs, names in os.walk(ROOT):
            dirs[:] = [x for x in dirs if x not in _SKIP_DIRS and not x.startswith(".venv") and not x.endswith(".egg-info")]
            paths += [Path(d) / n for n in names]
    keep = []
    for p in paths:
        if p.resolve() == THIS or p.suffix.lower() in _SKIP_SUFFIXES or not p.is_file():
            continue
        if p.stat().st_size > _MAX_BYTES:
            continue
        keep.append(p)
    return sorted(keep)


@cache
def _text(path: Path) -> str:
    try:
        return path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        return ""  # binary


def slug(heading: str) -> str:
    """GitHub's anchor for a heading's text."""
    text = re.sub(r"`([^`]*)`", r"\1", heading)  # code spans keep their text
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)  # links keep their text
    text = re.sub(r"<[^>]+>", "", text).strip().lower()
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


@cache
def anchors(doc: Path) -> frozenset[str]:
    """Every anchor a markdown file defines: headings (outside code fences) and explicit `<a id>`."""
    found: set[str] = set()
    seen: dict[str, int] = {}
    fenced = False
    for line in _text(doc).splitlines():
        if line.lstrip().startswith(("```", "~~~")):
            fenced = not fenced
            continue
        found.update(_EXPLICIT.findall(line))
        if fenced:
            continue
        m = _HEADING.match(line)
        if m:
            base = slug(m.group(2))
            n = seen.get(base, 0)
            seen[base] = n + 1
            found.add(base if n == 0 else f"{base}-{n}")
    return frozenset(found)


def _where(path: Path, text: str, pos: int) -> str:
    return f"{path.relative_to(ROOT)}:{text.count(chr(10), 0, pos) + 1}"


def test_design_has_the_sections_the_tree_links_to():
    design = DOCS / "DESIGN.md"
    assert design.is_file(), "docs/DESIGN.md is missing"
    missing = [a for a in REQUIRED if a not in anchors(design)]
    assert not missing, f"docs/DESIGN.md lacks the sections {missing}"


def test_no_file_cites_the_old_numbered_design():
    hits = []
    for path in _files():
        text = _text(path)
        for m in re.finditer(re.escape(OLD_REF), text):
            hits.append(_where(path, text, m.start()))
    assert not hits, f"{OLD_REF}N references left (point into docs/DESIGN.md#anchor instead): {hits}"


def test_every_docs_anchor_reference_resolves():
    bad = []
    for path in _files():
        text = _text(path)
        if "docs/" not in text:
            continue
        for m in _REPO_REF.finditer(text):
            doc = DOCS / m.group(1)
            if not doc.is_file():
                bad.append(f"{_where(path, text, m.start())}: docs/{m.group(1)} does not exist")
            elif m.group(2) not in anchors(doc):
                bad.append(f"{_where(path, text, m.start())}: docs/{m.group(1)} has no section #{m.group(2)}")
    assert not bad, "\n".join(bad)


def test_every_named_design_section_exists():
    have = anchors(DOCS / "DESIGN.md")
    bad = []
    for path in _files():
        text = _text(path)
        for m in _NAMED_REF.finditer(text):
            words = m.group(1)  # "Safe zone", or "Reasoning and" where the name is one word
            if slug(words) not in have and slug(words.split()[0]) not in have:
                bad.append(f"{_where(path, text, m.start())}: docs/DESIGN.md has no section {m.group(1)!r}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("doc", sorted(DOCS.glob("*.md")), ids=lambda p: p.name)
def test_links_inside_docs_resolve(doc: Path):
    text = _text(doc)
    bad = []
    fence_spans = [m.span() for m in re.finditer(r"^```.*?^```", text, flags=re.S | re.M)]
    for m in _MD_LINK.finditer(text):
        if any(a <= m.start() < b for a, b in fence_spans):
            continue
        target = (doc.parent / m.group(1)).resolve() if m.group(1) else doc
        if not target.is_file():
            bad.append(f"{_where(doc, text, m.start())}: {m.group(1)} does not exist")
        elif m.group(2) not in anchors(target):
            bad.append(f"{_where(doc, text, m.start())}: {target.name} has no section #{m.group(2)}")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    ("heading", "anchor"),
    [
        ("Safe zone", "safe-zone"),
        ("Scene graph", "scene-graph"),
        ("SIL, perception = model (the headline)", "sil-perception--model-the-headline"),
        ("What `nsl rules check` reports", "what-nsl-rules-check-reports"),
        ("5.1 No autopilot: an independent ground station logs the stream",
         "51-no-autopilot-an-independent-ground-station-logs-the-stream"),
        ("[Reproduce](#reproduce) again", "reproduce-again"),
    ],
)
def test_slug_follows_github(heading: str, anchor: str):
    assert slug(heading) == anchor


def test_a_broken_reference_is_caught(tmp_path: Path):
    """The checker itself: a heading it must find, a repeat, an explicit id, and a miss."""
    doc = tmp_path / "X.md"
    doc.write_text("# Title\n## Part\n## Part\n<a id=\"here\"></a>\n```\n## not a heading\n```\n")
    found = anchors(doc)
    assert {"title", "part", "part-1", "here"} <= found
    assert "not-a-heading" not in found
