"""`nsl sitl` user errors: one line on stderr, exit 2, before anything starts."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

NSL = [sys.executable, "-m", "nsl_cli.main"]


def _nsl(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    code = "import sys; from nsl_cli.main import main; sys.argv[0] = 'nsl'; main()"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **(env or {})})


def _one_error_line(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), r.stderr
    assert "Traceback" not in r.stderr
    return lines[0]


def test_missing_binary_is_one_line_naming_the_path_and_how(tmp_path: Path) -> None:
    missing = tmp_path / "nope" / "arducopter"
    line = _one_error_line(_nsl("sitl", "fly", "--scenario", "sil:7", "--sitl-binary", str(missing)))
    assert str(missing) in line and "--sitl-binary" in line and "NSL_SITL_BINARY" in line


def test_binary_from_the_environment_must_be_executable(tmp_path: Path) -> None:
    f = tmp_path / "arducopter"
    f.write_text("not a program")
    f.chmod(stat.S_IRUSR | stat.S_IWUSR)
    line = _one_error_line(_nsl("sitl", "suite", "--scenario", "sil:0-1", env={"NSL_SITL_BINARY": str(f)}))
    assert "not executable" in line and "$NSL_SITL_BINARY" in line


@pytest.mark.parametrize("args, needle", [
    (["fly", "--scenario", "sil:0-3"], "must name one scenario"),
    (["fly", "--scenario", "sil:99"], "outside suite"),
    (["fly", "--size", "12x12"], "--size"),
    (["suite", "--scenario", "nosuch:1"], "unknown suite"),
])
def test_bad_options(args: list[str], needle: str, tmp_path: Path) -> None:
    fake = tmp_path / "arducopter"
    fake.write_text("#!/bin/sh\nexit 1\n")
    fake.chmod(0o755)
    assert needle in _one_error_line(_nsl("sitl", *args, "--sitl-binary", str(fake)))


def test_bad_flight_setting_exits_2(tmp_path: Path) -> None:
    fake = tmp_path / "arducopter"
    fake.write_text("#!/bin/sh\nexit 1\n")
    fake.chmod(0o755)
    assert "PLND_LAG" in _one_error_line(_nsl("sitl", "fly", "--lag", "0.9", "--sitl-binary", str(fake)))


def test_a_binary_that_dies_is_reported_as_a_failed_flight(tmp_path: Path) -> None:
    fake = tmp_path / "arducopter"
    fake.write_text("#!/bin/sh\necho 'bad things happened' >&2\nexit 7\n")
    fake.chmod(0o755)
    r = _nsl("sitl", "fly", "--scenario", "sil:7", "--size", "120x160", "--no-open-loop", "--sitl-binary", str(fake))
    if "private network namespace" in r.stderr:
        pytest.skip(f"no unprivileged network namespace here: {r.stderr.strip()}")
    assert r.returncode == 1, (r.stdout, r.stderr)
    assert "exited with code 7" in r.stderr and "bad things happened" in r.stderr and "Traceback" not in r.stderr


def test_missions_file_is_checked_before_the_flight(tmp_path: Path) -> None:
    fake = tmp_path / "arducopter"
    fake.write_text("#!/bin/sh\nexit 1\n")
    fake.chmod(0o755)
    missing = tmp_path / "none.yaml"
    line = _one_error_line(_nsl("sitl", "fly", "--missions", str(missing), "--sitl-binary", str(fake)))
    assert "--missions" in line and "no such file" in line
    bad = tmp_path / "m.yaml"
    bad.write_text("proposal:\n  hold_margin: -1\n")
    line = _one_error_line(_nsl("sitl", "suite", "--scenario", "sil:0-1", "--missions", str(bad), "--sitl-binary",
                                str(fake)))
    assert "proposal.hold_margin" in line and str(bad) in line
