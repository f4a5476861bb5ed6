"""Vetting a rule set before a running reasoner takes it (`nsl rules deploy`, docs/DESIGN.md#reasoning).

    vetted = vet_rules("landing.scl", text, like=current_reasoner)   # raises RulesRefused
    vetted.reasoner.assess(graph)                                    # the new set, same provenance / k

A rule set arrives from the bus, so nothing in it is trusted. It is taken only when every check
passes, in this order (the first failure is the refusal, `RulesRefused.kind`):

- `name`: a file name of at most 64 characters, `[A-Za-z0-9_][A-Za-z0-9_.-]*.scl`;
- `size`: at most `MAX_RULES_BYTES` of UTF-8;
- `bytes`: no NUL or other control character but tab, newline and carriage return (line:col given);
- `compile`: it parses, type-checks and stratifies (`nsl_engine`), with file:line:col;
- `lint`: no error of `nsl_reasoner.lint.check_source` (unknown predicates, rules that never fire,
  unreachable hazard rules, missing outputs); warnings do not refuse;
- `fixtures`: every shipped rule unit test (`rules/tests/*.yaml`, `nsl_reasoner.fixtures`) passes,
  each within `FIXTURE_BUDGET` (a set whose joins explode on a 4-region graph is refused, not run
  until the vehicle's memory is gone).

The same function runs in `nsl rules deploy` before anything is sent (so the operator sees every
diagnostic at once) and in the reasoner on what it received: one definition of "deployable". The
reasoner runs it through `vet_isolated`: in a child process with a memory and a time limit, because
the engine's budget is checked between rule applications, so one exploding join (a cross product
of a 5000-step counter) would otherwise run to its end in the vehicle's reasoner process.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Final

from nsl_engine.errors import ReasonerError
from nsl_engine.runtime import Budget

from .bridge import Reasoner, rules_identity
from .fixtures import discover, run_fixtures, shipped_fixture_dir
from .lint import LINT_ERRORS, check_source

__all__ = ["MAX_RULES_BYTES", "FIXTURE_BUDGET", "vet_isolated", "RulesRefused", "Vetted", "vet_rules", "check_name", "check_text"]

MAX_RULES_BYTES: Final[int] = 256 * 1024  # the shipped landing.scl is about 4.5 KiB
# Per fixture run: landing.scl derives a few hundred tuples on the largest shipped fixture.
FIXTURE_BUDGET: Final[Budget] = Budget(max_tuples=200_000, time_s=5.0)
_NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,59}\.scl$")
_REASON_CHARS = 1000  # a reply's reason stays one readable line, well inside the message's string bound
# Control characters a rule file never needs; tab, newline and carriage return are text.
_HOSTILE = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f\ud800-\udfff]")


class RulesRefused(ValueError):
    """A rule set that may not be deployed. kind: name, size, bytes, compile, lint or fixtures."""

    def __init__(self, kind: str, message: str, identity: str = "") -> None:
        super().__init__(message if len(message) <= _REASON_CHARS else message[: _REASON_CHARS - 3] + "...")
        self.kind = kind
        self.identity = identity  # of the offered set, when it could be computed


@dataclass(frozen=True)
class Vetted:
    """A rule set that passed every check, compiled into a reasoner ready to swap in."""

    reasoner: Reasoner
    identity: str  # `name@sha256[:8]`, what every Assessment then carries in `rules`
    warnings: tuple[str, ...]  # lint warnings, formatted (they do not refuse)
    cases: int  # fixture cases passed


def check_name(name: str) -> None:
    """Raises RulesRefused(kind="name") unless `name` is a plain `.scl` file name."""
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise RulesRefused("name", f"rule-set name {name[:80]!r} must be a plain file name matching"
                                   f" {_NAME_RE.pattern}")


def check_text(name: str, text: str) -> None:
    """Raises RulesRefused(kind="size" or "bytes") for text that is too long or holds control characters."""
    try:
        size = len(text.encode("utf-8"))
    except UnicodeEncodeError as e:  # a lone surrogate: not text
        size = -1
        bad = e.start
    else:
        bad = None
    if size > MAX_RULES_BYTES:
        raise RulesRefused("size", f"{name}: {size} bytes of rule text, more than the {MAX_RULES_BYTES} allowed")
    m = _HOSTILE.search(text) if bad is None else None
    pos = bad if bad is not None else (m.start() if m else None)
    if pos is not None:
        line = text.count("\n", 0, pos) + 1
        col = pos - (text.rfind("\n", 0, pos) + 1) + 1
        raise RulesRefused("bytes", f"{name}:{line}:{col}: character U+{ord(text[pos]):04X} is not rule text"
                                    " (control characters other than tab and newline are refused)")


def vet_rules(name: str, text: str, like: Reasoner | None = None,
              fixtures: list[Path] | None = None) -> Vetted:
    """Every check of the module docstring on `text`; the new reasoner keeps `like`'s provenance, k and facts.

    fixtures: fixture files to pass (default: the shipped `rules/tests/`). Raises RulesRefused.
    """
    check_name(name)
    check_text(name, text)
    ident = rules_identity(name, text)
    report = check_source(text, name)
    if not report.ok:
        errors = sorted(report.errors, key=lambda d: (d.line or 0, d.col or 0))
        kind = "lint" if all(d.code in LINT_ERRORS for d in errors) else "compile"
        more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
        raise RulesRefused(kind, errors[0].format(name) + more, ident)
    files = discover(list(fixtures) if fixtures is not None else [shipped_fixture_dir()])
    results, errors = run_fixtures(files, program=report.program, budget=FIXTURE_BUDGET)
    if errors:
        raise RulesRefused("fixtures", f"{name}: {errors[0]}" + (f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""),
                           ident)
    failed = [r for r in results if not r.passed]
    if failed:
        f = failed[0]
        more = f" (+{len(failed) - 1} more failing case(s))" if len(failed) > 1 else ""
        raise RulesRefused("fixtures", f"{name}: fixture {f.fixture} region {f.region}: {f.failures[0]}{more}", ident)
    same = {} if like is None else {"provenance": like.provenance, "k": like.k, "deterministic": like.deterministic,
                                    "config": like.config}
    try:
        reasoner = Reasoner(program=report.program, rules_id=ident, source=text, **same)
    except ReasonerError as e:  # lint's missing-output should have caught it; refuse rather than crash
        raise RulesRefused("lint", f"{name}: {e}", ident) from None
    return Vetted(reasoner, ident, tuple(d.format(name) for d in report.warnings), len(results))


def _vet_child(conn, name: str, text: str, max_mb: int) -> None:
    """The child of `vet_isolated`: cap the address space, vet, send back a plain tuple."""
    import os

    devnull = os.open(os.devnull, os.O_WRONLY)  # a child that runs out of memory says so through its exit
    os.dup2(devnull, 2)
    try:
        import resource

        with open("/proc/self/status", encoding="ascii") as f:
            vm_kb = next(int(line.split()[1]) for line in f if line.startswith("VmSize:"))
        cap = (vm_kb * 1024) + max_mb * 2**20  # what is mapped already (the imports) plus the allowance
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    except (ImportError, OSError, StopIteration, ValueError):  # not Linux: the time limit still holds
        pass
    try:
        v = vet_rules(name, text, fixtures=None)
        conn.send(("ok", v.identity, v.warnings, v.cases))
    except RulesRefused as e:
        conn.send(("refused", e.kind, str(e), e.identity))
    except MemoryError:
        conn.send(("refused", "budget", f"{name}: over {max_mb} MiB while running the fixtures", ""))


def vet_isolated(name: str, text: str, like: Reasoner | None = None, *, timeout_s: float = 60.0,
                 max_mb: int = 1024) -> Vetted:
    """`vet_rules` in a child process given `timeout_s` seconds and `max_mb` MiB more than its imports;
    over either it is killed and the set refused (kind "budget"). Raises RulesRefused."""
    import multiprocessing

    check_name(name)
    check_text(name, text)  # cheap, and the child need not receive a 256 KiB hostile string to say so
    ctx = multiprocessing.get_context("spawn")  # no copy of the serving process's threads or sessions
    recv, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_vet_child, args=(send, name, text, max_mb), name="nsl-vet-rules", daemon=True)
    child.start()
    send.close()
    try:
        got = recv.recv() if recv.poll(timeout_s) else None
    except EOFError:  # the child died without a word (killed by the memory cap)
        child.join(5)
        got = ("refused", "budget", f"{name}: the vetting process ended without an answer (exit code"
                                    f" {child.exitcode}): over {max_mb} MiB?", "")
    finally:
        if child.is_alive():
            child.kill()
        child.join(5)
        recv.close()
    if got is None:
        raise RulesRefused("budget", f"{name}: vetting took more than {timeout_s:g} s (the fixtures' runs explode?)",
                           rules_identity(name, text))
    if got[0] == "refused":
        raise RulesRefused(got[1], got[2], got[3])
    _, ident, warnings, cases = got
    from nsl_engine.api import compile_program

    same = {} if like is None else {"provenance": like.provenance, "k": like.k, "deterministic": like.deterministic,
                                    "config": like.config}
    # compiling is static (no run); the child already compiled, linted and ran this very text
    reasoner = Reasoner(program=compile_program(text), rules_id=ident, source=text, **same)
    return Vetted(reasoner, ident, tuple(warnings), cases)
