"""`nsl rules import`: admit an LLM's draft as a candidate rule file only if it passes every check.

    res = import_draft(text, "draft.md")
    res.ok, res.messages, res.code     # the candidate text, with a provenance header

Steps: take the rule file out of the answer (one fenced code block, or the whole text when there is
no fence), run `lint.check_source` on it (diagnostics point at the lines of the *draft* file), and
run the rule unit tests (`fixtures.run_fixtures`, default: the shipped tests of landing.scl).
Anything wrong is reported and nothing is written; `--strict` also refuses warnings.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

from nsl_reasoner.lint import CheckReport, Diagnostic, check_source

__all__ = ["ImportResult", "DraftError", "extract_code", "import_draft"]

_FENCE = re.compile(r"^\s*(```+|~~~+)\s*([A-Za-z0-9_+.-]*)\s*$")


class DraftError(ValueError):
    """The answer holds no usable rule file (empty, several code blocks, an unclosed fence)."""


def extract_code(text: str) -> tuple[str, int, str]:
    """(rule text, number of draft lines before it, how it was found).

    A Markdown answer must hold exactly one fenced block (``` or ~~~, any language tag); an answer
    without fences is taken whole.
    """
    if not text.strip():
        raise DraftError("the draft is empty")
    lines = text.splitlines()
    blocks: list[tuple[int, int, str]] = []  # (first code line index, end index, language)
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if m:
            fence = m.group(1)
            j = i + 1
            while j < len(lines) and not lines[j].strip().startswith(fence[:3]):
                j += 1
            if j >= len(lines):
                raise DraftError(f"line {i + 1}: the code fence {fence} is never closed")
            blocks.append((i + 1, j, m.group(2)))
            i = j + 1
        else:
            i += 1
    if not blocks:
        return text, 0, "whole file (no code fence)"
    if len(blocks) > 1:
        where = ", ".join(f"line {b[0]}" + (f" ({b[2]})" if b[2] else "") for b in blocks)
        raise DraftError(f"the draft holds {len(blocks)} code blocks (starting at {where}); keep exactly the one"
                         " with the complete rule file")
    start, end, lang = blocks[0]
    code = "\n".join(lines[start:end]) + "\n"
    if not code.strip():
        raise DraftError(f"line {start}: the code block is empty")
    return code, start, f"fenced block, lines {start + 1}-{end}" + (f" ({lang})" if lang else "")


@dataclass
class ImportResult:
    ok: bool
    code: str = ""  # the candidate file's text (with header) when ok
    messages: list[str] = field(default_factory=list)
    check: CheckReport | None = None
    passed: int = 0
    cases: int = 0
    found: str = ""


def _shift(report: CheckReport, offset: int, name: str) -> CheckReport:
    if offset == 0:
        report.source_name = name
        return report
    report.diagnostics = [Diagnostic(d.severity, d.code, d.message, None if d.line is None else d.line + offset, d.col)
                          for d in report.diagnostics]
    report.source_name = name
    return report


def import_draft(text: str, source_name: str = "<draft>", *, fixtures: list[Path] | None = None,
                 strict: bool = False) -> ImportResult:
    """Every check of the module docstring; `fixtures` None = the shipped rule tests."""
    from nsl_reasoner.fixtures import discover, run_fixtures, shipped_fixture_dir

    res = ImportResult(ok=False)
    try:
        code, offset, found = extract_code(text)
    except DraftError as e:
        res.messages.append(f"{source_name}: refused: {e}")
        return res
    res.found = found
    report = _shift(check_source(code, source_name), offset, source_name)
    res.check = report
    res.messages += [d.format(source_name) for d in report.diagnostics]
    if not report.ok:
        res.messages.append(f"{source_name}: refused: {len(report.errors)} error(s) in the rule file ({found});"
                            " fix them or ask the LLM again with these messages")
        return res
    if strict and report.warnings:
        res.messages.append(f"{source_name}: refused (--strict): {len(report.warnings)} warning(s)")
        return res
    files = discover(list(fixtures) if fixtures else [shipped_fixture_dir()])
    results, errors = run_fixtures(files, program=report.program)
    res.passed, res.cases = sum(r.passed for r in results), len(results)
    for r in results:
        if not r.passed:
            for f in r.failures:
                res.messages.append(f"test {r.fixture} region {r.region}: {f}")
    res.messages += [f"test error: {e}" for e in errors]
    if errors or res.passed < res.cases:
        res.messages.append(f"{source_name}: refused: {res.cases - res.passed} of {res.cases} rule test case(s)"
                            f" failed" + (f", {len(errors)} fixture file(s) could not run" if errors else ""))
        return res
    digest = hashlib.sha256(text.encode("utf-8")).hexdigest()[:8]
    header = (f"// Imported by `nsl rules import` from {Path(source_name).name} (sha256 {digest}, {found}).\n"
              f"// Checked: {len(report.errors)} errors, {len(report.warnings)} warnings; rule tests"
              f" {res.passed}/{res.cases} passed. Evaluate with `nsl rules eval --candidate` before deploying.\n")
    res.code = header + code
    res.ok = True
    return res
