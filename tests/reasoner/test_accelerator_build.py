"""The C accelerator records the SHA-256 of the `_topk.c` it was built from and is refused once that
source has changed: a stale module never runs (one RuntimeWarning, then the pure-Python path; the
suite's filterwarnings make that warning an error)."""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest
from nsl_engine import provenance as P

ENGINE = Path(P.__file__).resolve().parent
CC = (sysconfig.get_config_var("CC") or "cc").split()[0]


def test_the_accelerator_is_built_from_this_source():
    if P._topk is None:
        if shutil.which(CC) is None:
            pytest.skip(f"no C compiler: {P.ACCELERATOR_STATUS}")
        pytest.fail(f"a C compiler is present but the accelerator is not in use: {P.ACCELERATOR_STATUS}")
    assert P.ACCELERATOR_STATUS == "built"
    assert P._topk.SOURCE_SHA256 == hashlib.sha256((ENGINE / "_topk.c").read_bytes()).hexdigest()


def _import_copy(root: Path, *warn: str) -> subprocess.CompletedProcess:
    code = ("import nsl_engine.provenance as P; "
            "print(P.__file__); print(P._topk is not None); print(P.ACCELERATOR_STATUS)")
    # PYTHONPATH comes before the editable install's finder, so this imports the copy under `root`
    return subprocess.run([sys.executable, *warn, "-c", code], capture_output=True, text=True, timeout=60,
                          env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"})


@pytest.mark.skipif(P._topk is None, reason="C accelerator not built")
def test_a_stale_module_is_refused(tmp_path):
    pkg = tmp_path / "nsl_engine"
    shutil.copytree(ENGINE, pkg, ignore=shutil.ignore_patterns("__pycache__"))
    ok = _import_copy(tmp_path)
    assert ok.returncode == 0, ok.stderr
    where, loaded, status = ok.stdout.split("\n")[:3]
    assert Path(where).parent == pkg and loaded == "True" and status == "built"

    (pkg / "_topk.c").write_text((pkg / "_topk.c").read_text() + "\n/* changed after the build */\n")
    stale = _import_copy(tmp_path)
    assert stale.returncode == 0, stale.stderr
    _, loaded, status = stale.stdout.split("\n")[:3]
    assert loaded == "False" and status.startswith("nsl_engine._topk is stale")
    assert stale.stderr.count("RuntimeWarning") == 1 and "using the pure-Python path" in stale.stderr

    strict = _import_copy(tmp_path, "-W", "error:nsl_engine._topk is stale:RuntimeWarning")
    assert strict.returncode != 0 and "nsl_engine._topk is stale" in strict.stderr
