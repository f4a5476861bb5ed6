"""`nsl sim` command line: outputs and user errors (clear message, exit code 2, no traceback)."""

from __future__ import annotations

import json
import os

import pytest
from nsl_cli.main import app
from typer.testing import CliRunner

runner = CliRunner()


def test_render_writes_frames_and_ground_truth(tmp_path):
    out = tmp_path / "sc"
    r = runner.invoke(app, ["sim", "render", "--scenario", "sil:4", "--out", str(out), "--frames", "2",
                            "--width", "128", "--height", "96"])
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "scenario.json").read_text())
    assert doc["family"] == "construction_site" and len(doc["frames"]) == 2
    assert {"fx", "fy", "cx", "cy"} <= set(doc["frames"][0]["intrinsics"])
    for name in ("frame_00.png", "frame_01.png", "labels_01.png", "safe_mask.png", "obstacle_boundary.png"):
        assert (out / name).stat().st_size > 0


def test_preview_sheet(tmp_path):
    out = tmp_path / "sheet.png"
    r = runner.invoke(app, ["sim", "preview", "--scenario", "val:0-1", "--out", str(out), "--width", "96",
                            "--image-width", "128", "--image-height", "96"])
    assert r.exit_code == 0, r.output
    assert out.stat().st_size > 0


@pytest.mark.parametrize("args,needle", [
    (["render", "--scenario", "nope:0"], "unknown suite"),
    (["render", "--scenario", "sil:72"], "outside suite"),
    (["render", "--scenario", "val:-3"], "not an index"),
    (["preview", "--scenario", "nope"], "unknown suite"),
    (["preview", "--scenario", "sil:70-74"], "outside suite"),
])
def test_user_errors(tmp_path, args, needle):
    extra = ["--out", str(tmp_path / ("x.png" if args[0] == "preview" else "x"))]
    r = runner.invoke(app, ["sim", *args, *extra])
    assert r.exit_code == 2
    assert needle in r.stderr
    assert "Traceback" not in r.output + r.stderr


def test_unwritable_output(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = runner.invoke(app, ["sim", "render", "--scenario", "sil:0", "--out", str(blocker / "sub")])
    assert r.exit_code == 2 and "output folder" in r.stderr
    if os.geteuid() != 0:  # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        r = runner.invoke(app, ["sim", "render", "--scenario", "sil:0", "--out", str(ro)])
        assert r.exit_code == 2 and "not writable" in r.stderr
