"""CLI input bounds: image sizes read from the header before decoding (`nsl site assess`), render
sizes and frame counts (`nsl sim render`), and a tuple / time budget (`nsl scallop run`); each
refusal is one line on stderr and exit status 2."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest
from nsl_cli.images import MIN_IMAGE_SIDE, ImageFileError, check_image_file, header_size
from nsl_cli.main import app
from nsl_engine import Budget, BudgetExceededError, compile_program, run
from nsl_sim.scenario import MAX_RENDER_FRAMES, check_render_size
from typer.testing import CliRunner


def _png_header(path, w: int, h: int):
    """A PNG whose IHDR claims w x h px, followed by no image data."""
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + struct.pack(">I", 13) + b"IHDR" + ihdr
                     + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr)) + b"\x00" * 64)
    return path


def _one_line_exit_2(result, *needles):
    assert result.exit_code == 2, result.output
    text = result.output.strip()
    assert "Traceback" not in text and len(text.splitlines()) == 1, text
    for n in needles:
        assert n in text, text


@pytest.mark.parametrize("suffix,write", [
    (".png", lambda p, a: cv2.imwrite(str(p), a)),
    (".jpg", lambda p, a: cv2.imwrite(str(p), a)),
    (".bmp", lambda p, a: cv2.imwrite(str(p), a)),
])
def test_header_size_of_real_files(tmp_path, suffix, write):
    p = tmp_path / f"a{suffix}"
    write(p, np.zeros((37, 53, 3), np.uint8))
    assert header_size(p) == (53, 37)


def test_header_size_of_a_jpeg_with_exif_before_the_frame(tmp_path):
    ok, buf = cv2.imencode(".jpg", np.zeros((40, 70, 3), np.uint8))
    data = buf.tobytes()
    app1 = b"\xff\xe1" + struct.pack(">H", 2 + 100) + b"Exif\x00\x00" + b"\x00" * 94
    p = tmp_path / "exif.jpg"
    p.write_bytes(data[:2] + app1 + data[2:])
    assert header_size(p) == (70, 40)


CASES = [
    # (case, file maker, text of the refusal)
    ("1x1 image", lambda p: cv2.imwrite(str(p), np.zeros((1, 1, 3), np.uint8)), "at least 32x32"),
    ("100000x100000 header", lambda p: _png_header(p, 100_000, 100_000), "at most 8192x8192"),
    ("2**32-1 wide header", lambda p: _png_header(p, 2**32 - 1, 64), "at most 8192x8192"),
    ("not an image", lambda p: p.write_text("hello"), "not a readable image"),
    ("truncated PNG", lambda p: p.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00"), "not a readable image"),
]


@pytest.mark.parametrize("make,text", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_assess_refuses_before_decoding(tmp_path, make, text):
    p = tmp_path / "frame.png"
    make(p)
    with pytest.raises(ImageFileError, match=text):
        check_image_file(p)
    _one_line_exit_2(CliRunner().invoke(app, ["site", "assess", str(p)]), "frame.png", text)


def test_assess_takes_the_documented_minimum(tmp_path):
    p = tmp_path / "small.png"
    cv2.imwrite(str(p), np.zeros((MIN_IMAGE_SIDE, MIN_IMAGE_SIDE, 3), np.uint8))
    assert check_image_file(p) == (MIN_IMAGE_SIDE, MIN_IMAGE_SIDE)


def test_assess_refuses_a_huge_label_map_before_decoding(tmp_path):
    img = tmp_path / "a.png"
    cv2.imwrite(str(img), np.zeros((48, 64, 3), np.uint8))
    lab = _png_header(tmp_path / "a_labels.png", 100_000, 100_000)
    _one_line_exit_2(CliRunner().invoke(app, ["site", "assess", str(img), "--perception", "gt", "--labels", str(lab)]),
                     "a_labels.png", "at most 8192x8192")


@pytest.mark.parametrize("args,text", [
    (["--width", "100000"], "16..4096 px a side"),
    (["--height", "8"], "16..4096 px a side"),
    (["--frames", "100000"], f"frames must be 1..{MAX_RENDER_FRAMES}"),
    (["--frames", "0"], "frames must be 1.."),
    (["--width", "4096", "--height", "4096", "--frames", "10"], "Mpx"),
], ids=["huge width", "tiny height", "huge frame count", "no frames", "too many pixels in all"])
def test_sim_render_bounds(tmp_path, args, text):
    with pytest.raises(ValueError, match=text.replace("..", r"\.\.")):
        f = int(args[args.index("--frames") + 1]) if "--frames" in args else 5
        w = int(args[args.index("--width") + 1]) if "--width" in args else 640
        h = int(args[args.index("--height") + 1]) if "--height" in args else 480
        check_render_size(f, (h, w))
    result = CliRunner().invoke(app, ["sim", "render", "--scenario", "sil:0", "--out", str(tmp_path / "out"), *args])
    _one_line_exit_2(result, text)
    assert not (tmp_path / "out" / "scenario.json").exists()


EXPLODING = """
rel n = {0, 1, 2, 3, 4, 5, 6, 7}
rel big(a, b, c, d, e) = n(a) and n(b) and n(c) and n(d) and n(e)
rel path(a, b) = n(a) and n(b)
rel path(a, c) = path(a, b) and path(b, c)
query big
"""


def test_engine_budget_stops_an_exploding_join():
    program = compile_program(EXPLODING)
    with pytest.raises(BudgetExceededError, match=r"more than 1000 tuples \(\d+\) while evaluating a rule for `big`"):
        run(program, "unit", budget=Budget(max_tuples=1000))
    with pytest.raises(BudgetExceededError, match="time budget of 1e-09 s"):
        run(program, "topkproofs", budget=Budget(time_s=1e-9))
    assert len(run(program, "unit", budget=Budget(max_tuples=100_000)).relation("big")) == 8**5


def test_scallop_run_budget_is_a_clear_error(tmp_path):
    p = tmp_path / "explode.scl"
    p.write_text(EXPLODING)
    _one_line_exit_2(CliRunner().invoke(app, ["scallop", "run", str(p), "-p", "unit", "--max-tuples", "1000"]),
                     "explode.scl", "budget exceeded: more than 1000 tuples")
    _one_line_exit_2(CliRunner().invoke(app, ["scallop", "run", str(p), "--time-limit", "0"]), "--time-limit")
