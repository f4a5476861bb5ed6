"""`nsl site assess`: user errors name the file and exit non-zero without a traceback."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from nsl_cli.main import app
from typer.testing import CliRunner


@pytest.fixture
def runner() -> CliRunner:
    return CliRunner()


def _png(path, h=48, w=64):
    cv2.imwrite(str(path), np.full((h, w, 3), 90, np.uint8))
    return path


def _fails(result, *needles):
    out = result.output
    assert result.exit_code == 2, out
    assert "Traceback" not in out
    for n in needles:
        assert n in out, out


def test_no_images(runner):
    _fails(runner.invoke(app, ["site", "assess"]), "no images given")


def test_missing_file(runner, tmp_path):
    a = _png(tmp_path / "a.png")
    _fails(runner.invoke(app, ["site", "assess", str(a), str(tmp_path / "b.png")]), "b.png: no such file")


def test_unreadable_file(runner, tmp_path):
    a = _png(tmp_path / "a.png")
    bad = tmp_path / "notes.png"
    bad.write_text("this is not an image")
    _fails(runner.invoke(app, ["site", "assess", str(a), str(bad)]), "notes.png: not a readable image")


def test_directory_is_not_an_image(runner, tmp_path):
    _fails(runner.invoke(app, ["site", "assess", str(tmp_path)]), "is a directory")


def test_frames_of_different_sizes(runner, tmp_path):
    a = _png(tmp_path / "a.png")
    b = _png(tmp_path / "b.png", h=40)
    _fails(runner.invoke(app, ["site", "assess", str(a), str(b)]), "b.png: is 64x40 px but", "a.png is 64x48 px")


@pytest.mark.parametrize("args, needle", [
    (["--mission", "fastest"], "--mission must be safe, emergency or rescue"),
    (["--perception", "magic"], "--perception must be model or gt"),
    (["--hfov", "0"], "--hfov must be"),
    (["--altitude", "-3"], "--altitude must be a positive"),
    (["--target", "12"], "--target must be X,Y"),
    (["--perception", "gt"], "--perception gt needs --labels"),
])
def test_bad_options(runner, tmp_path, args, needle):
    a = _png(tmp_path / "a.png")
    _fails(runner.invoke(app, ["site", "assess", str(a), *args]), needle)


def test_gt_labels_must_match(runner, tmp_path):
    a = _png(tmp_path / "a.png")
    lab = tmp_path / "a_labels.png"
    cv2.imwrite(str(lab), np.zeros((10, 10), np.uint8))
    _fails(runner.invoke(app, ["site", "assess", str(a), "--perception", "gt", "--labels", str(lab)]),
           "a_labels.png: is 10x10 px but the images are 64x48 px")


def test_bad_missions_file(runner, tmp_path):
    a = _png(tmp_path / "a.png")
    m = tmp_path / "m.yaml"
    m.write_text("window:\n  frames: zero\n")
    _fails(runner.invoke(app, ["site", "assess", str(a), "--missions", str(m)]), "m.yaml: window.frames must be an integer")


# -- end to end on a rendered SIL scenario --------------------------------------------------------

SIL_INDEX = 7  # sports ground: open grass with people and goals around it


@pytest.fixture(scope="module")
def sil_scene(tmp_path_factory):
    out = tmp_path_factory.mktemp("sil")
    # Half the default resolution keeps the render and the pipeline quick; the scene is the same.
    res = CliRunner().invoke(app, ["sim", "render", "--scenario", f"sil:{SIL_INDEX}", "--out", str(out),
                                   "--width", "320", "--height", "240"])
    assert res.exit_code == 0, res.output
    return out


def _scene_args(out):
    import json

    doc = json.loads((out / "scenario.json").read_text())
    frames = [out / f["rgb"] for f in doc["frames"]]
    labels = [a for f in doc["frames"] for a in ("--labels", str(out / f["labels"]))]
    return doc, [str(f) for f in frames], labels


def test_assess_on_a_sil_scenario_lands_in_the_safe_zone(runner, sil_scene, tmp_path):
    import json

    doc, frames, labels = _scene_args(sil_scene)
    png = tmp_path / "decision.png"
    alt = f"{doc['frames'][-1]['altitude_m']:.2f}"
    res = runner.invoke(app, ["site", "assess", *frames, "--perception", "gt", *labels, "--altitude", alt,
                              "--png", str(png), "--json", "-"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    p = out["proposal"]
    assert p["status"] == "ok", p["reasons"]
    x, y = (int(round(v)) for v in p["touchdown_px"])
    safe = cv2.imread(str(sil_scene / doc["safe_mask"]), cv2.IMREAD_GRAYSCALE) > 0
    assert safe[y, x], f"touchdown ({x}, {y}) outside the ground-truth safe zone; reasons: {p['reasons']}"
    assert len(out["frames"]) == 5 and set(out["timings_ms_median"]) >= {"segmenter", "pssg", "reasoner", "ranker"}
    pic = cv2.imread(str(png))
    assert pic is not None and pic.shape[1] == 320 and pic.shape[0] > 240  # the frame plus the reasons panel


def test_assess_prints_the_proposal_and_its_reasons(runner, sil_scene):
    doc, frames, labels = _scene_args(sil_scene)
    res = runner.invoke(app, ["site", "assess", *frames, "--perception", "gt", *labels, "--altitude", "19", "--reasons", "3"])
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert lines[4].startswith("frame_04.png: mission safe: land in region ")
    assert lines[5] == "reasons:" and lines[6].startswith("  - mission safe: region ")
    assert any(ln.startswith("timing (median ms per frame): segmenter") for ln in lines)


def test_assess_with_the_shipped_model_runs_end_to_end(runner, sil_scene, tmp_path):
    """Model perception: whatever the (possibly untrained) model sees, the answer is explicit."""
    from nsl_segmenter.core import DEFAULT_MODEL_PATH

    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip("no shipped segmenter model")
    import json

    _, frames, _ = _scene_args(sil_scene)
    png = tmp_path / "model.png"
    res = runner.invoke(app, ["site", "assess", *frames[-2:], "--altitude", "19", "--json", "-", "--png", str(png)])
    assert res.exit_code == 0, res.output
    p = json.loads(res.stdout)["proposal"]
    assert p["status"] in ("ok", "no_safe_site") and p["reasons"]
    assert cv2.imread(str(png)) is not None


def test_label_map_with_unknown_class_ids(runner, tmp_path):
    a = _png(tmp_path / "a.png")
    lab = tmp_path / "a_labels.png"
    cv2.imwrite(str(lab), np.full((48, 64), 77, np.uint8))
    _fails(runner.invoke(app, ["site", "assess", str(a), "--perception", "gt", "--labels", str(lab), "--altitude", "20"]),
           "a_labels.png:", "class ids must be in [0, 19]")


def test_model_file_that_does_not_exist(runner, tmp_path):
    a = _png(tmp_path / "a.png")
    _fails(runner.invoke(app, ["site", "assess", str(a), "--model", str(tmp_path / "none.onnx")]), "none.onnx: no such file")
