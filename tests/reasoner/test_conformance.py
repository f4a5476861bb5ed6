"""Conformance with the reference Scallop interpreter (scli 0.2.5).

Every vector in `tests/reasoner/vectors/` (a copy of `../shared/scallop-vectors/`, so that a clean
clone can run it) under the six settings: unit, minmaxprob, addmultprob, topkproofs k = 1, 3, 5.
Where the reference printed a result, we must derive exactly the same tuples with probabilities
within 1e-9; where a vector has no reference output for a setting, the run must still succeed with
probabilities in [0, 1]. Every case runs on both paths of the engine: with the C accelerator and
pure Python (`NSL_REASONER_PURE=1`); the C cases fail, rather than skip, when the accelerator is
not in use, unless the machine has no C compiler to build it with.
"""

from __future__ import annotations

import json
import shutil
import sysconfig
from pathlib import Path

import pytest
from nsl_engine import provenance, run_source

VECTORS = Path(__file__).resolve().parent / "vectors"
SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "scallop-vectors"
SETTINGS = [("unit", None), ("minmaxprob", None), ("addmultprob", None),
            ("topkproofs", 1), ("topkproofs", 3), ("topkproofs", 5)]
TOLERANCE = 1e-9
PATHS = ["c", "python"]
_CAN_BUILD = shutil.which(sysconfig.get_config_var("CC").split()[0] if sysconfig.get_config_var("CC") else "cc")


@pytest.fixture(params=PATHS)
def path(request, monkeypatch) -> str:
    """The engine path a case runs on; the C path needs the accelerator built and current."""
    if request.param == "python":
        monkeypatch.setenv("NSL_REASONER_PURE", "1")
    else:
        monkeypatch.delenv("NSL_REASONER_PURE", raising=False)
        if provenance.accelerator() is None:
            if not _CAN_BUILD:
                pytest.skip(f"no C compiler, so no accelerator: {provenance.ACCELERATOR_STATUS}")
            pytest.fail(f"the C accelerator is not in use: {provenance.ACCELERATOR_STATUS}")
    return request.param


def _run(source: str, prov: str, k: int, path: str):
    res = run_source(source, prov, k)
    assert getattr(res.db.provenance, "accelerated", False) == (path == "c" and prov == "topkproofs")
    return res


def _cases():
    present, missing = [], []
    for scl in sorted(VECTORS.glob("*.scl")):
        expected = json.loads(scl.with_suffix("").with_suffix(".expected.json").read_text())
        by_setting = {(e["provenance"], e["k"]): e for e in expected}
        for setting in SETTINGS:
            case_id = f"{scl.stem}-{setting[0]}{setting[1] or ''}"
            if setting in by_setting:
                present.append(pytest.param(scl, by_setting[setting], id=case_id))
            else:
                missing.append(pytest.param(scl, setting, id=case_id))
    return present, missing


PRESENT, MISSING = _cases()


def test_vectors_are_present():
    assert len(list(VECTORS.glob("*.scl"))) >= 41
    assert len(PRESENT) >= 200


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/scallop-vectors not present (clean clone)")
def test_in_repo_copy_matches_shared():
    for src in sorted(SHARED.iterdir()):
        if src.suffix in (".scl", ".json"):
            copy = VECTORS / src.name
            assert copy.is_file(), f"{src.name} missing from tests/reasoner/vectors"
            assert copy.read_bytes() == src.read_bytes(), f"{src.name} differs from ../shared"


@pytest.mark.parametrize("scl,expected", PRESENT)
def test_vector_matches_reference(scl: Path, expected: dict, path: str):
    res = _run(scl.read_text(), expected["provenance"], expected["k"] or 3, path)
    for rel, rows in expected["output"].items():
        got = {tuple(d.tuple): d.prob for d in res.relation(rel, with_proofs=False)}
        want = {tuple(r["tuple"]): r["prob"] for r in rows}
        assert set(got) == set(want), f"{rel}: tuples differ: extra {set(got) - set(want)}, missing {set(want) - set(got)}"
        for t, p in want.items():
            assert abs(got[t] - p) <= TOLERANCE, f"{rel}{t}: got {got[t]!r}, reference {p!r}"


@pytest.mark.parametrize("scl,setting", MISSING)
def test_vector_runs_where_reference_is_absent(scl: Path, setting: tuple, path: str):
    prov, k = setting
    res = _run(scl.read_text(), prov, k or 3, path)
    for rel in res.outputs:
        for d in res.relation(rel, with_proofs=False):
            assert 0.0 <= d.prob <= 1.0 + 1e-12
