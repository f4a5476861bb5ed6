"""Profile variables: `${name}` in endpoints and arguments, set by --set, NSL_NAME or the default."""

from __future__ import annotations

import subprocess
import sys

import pytest
from nsl_runtime.profiles import ProfileError, load_profile, parse_sets

PROFILE = """\
name: vars
vehicle: uav0
mode: peer
vars:
  camera: sim://sil/0
  fps: 5
  port: 7460
stages:
  camera: {listen: "tcp/127.0.0.1:${port}", args: ["--source", "${camera}", "--fps", "${fps}"]}
"""


def _write(tmp_path, text: str = PROFILE) -> str:
    path = tmp_path / "vars.yaml"
    path.write_text(text)
    return str(path)


def _camera(prof) -> list[str]:
    return next(s.argv for s in prof.children() if s.name == "camera")


def test_set_beats_the_environment_which_beats_the_default(tmp_path):
    path = _write(tmp_path)
    prof = load_profile(path, sets={"camera": "0"}, environ={"NSL_CAMERA": "/dev/video2", "NSL_FPS": "2"})
    argv = _camera(prof)
    assert argv[argv.index("--source") + 1] == "0" and argv[argv.index("--fps") + 1] == "2"
    assert argv[argv.index("--listen") + 1] == "tcp/127.0.0.1:7460"
    origins = {v.name: v.origin for v in prof.variables}
    assert origins == {"camera": "--set", "fps": "NSL_FPS", "port": "default"}
    # An empty environment variable is unset, and port_offset still moves a substituted port.
    prof = load_profile(path, environ={"NSL_CAMERA": ""})
    prof.port_offset = 10
    assert _camera(prof)[_camera(prof).index("--listen") + 1] == "tcp/127.0.0.1:7470"


@pytest.mark.parametrize("text,sets,error", [
    (PROFILE, {"camrea": "0"}, "--set camrea: profile vars has no such variable; its variables: camera, fps, port"),
    (PROFILE.replace("${fps}", "${rate}"), {}, r"stages.camera.args\[3\] uses \$\{rate\}, which is not in vars"),
    ("vars: [a]\nstages: {camera: {}}", {}, "vars must be a mapping"),
    ("vars: {Camera: x}\nstages: {camera: {}}", {}, "not a variable name"),
    ("vars: {camera: [1]}\nstages: {camera: {}}", {}, "must be a string or a number"),
    ("router_listen: 3\nstages: {camera: {}}", {}, "router_listen must be an endpoint or a list"),
])
def test_bad_variables_are_refused_with_the_reason(tmp_path, text, sets, error):
    with pytest.raises(ProfileError, match=error):
        load_profile(_write(tmp_path, text), sets=sets, environ={})


def test_parse_sets():
    assert parse_sets(["camera=0", "mavlink=/dev/ttyACM0,57600", "x=a=b"]) == {
        "camera": "0", "mavlink": "/dev/ttyACM0,57600", "x": "a=b"}
    with pytest.raises(ProfileError, match="expected NAME=VALUE"):
        parse_sets(["camera"])


def test_stack_up_refuses_an_unknown_variable_in_one_line():
    res = subprocess.run([sys.executable, "-m", "nsl_cli.main", "stack", "up", "--profile", "all", "--set", "camra=0"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines() == [
        "error: --set camra: profile all has no such variable; its variables: camera, fps, mavlink"]
