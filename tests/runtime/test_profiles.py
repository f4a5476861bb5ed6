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


# ------------------------------------------------------------------ replicas, cores and hosts
REPLICATED = """\
name: rep
vehicle: uav0
mode: peer
vars:
  n: 2
  hosts: ""
hosts: "${hosts}"
stages:
  segmenter: {listen: "tcp/127.0.0.1:7551", replicas: "${n}", cpus: [0, 0]}
  pssg:      {listen: "tcp/127.0.0.1:7552"}
  reasoner:  {listen: "tcp/127.0.0.1:7553"}
  camera:    {listen: "tcp/127.0.0.1:7550"}
"""


def _flag(argv: list[str], flag: str) -> list[str]:
    return [argv[i + 1] for i, a in enumerate(argv) if a == flag]


def test_replicas_start_one_supervised_replica_process_each(tmp_path):
    from nsl_runtime.replica import numbered_replica_id

    prof = load_profile(_write(tmp_path, REPLICATED), environ={})
    specs = {s.name: s for s in prof.children()}
    assert [n for n in specs if n.startswith("segmenter")] == ["segmenter-r0", "segmenter-r1"]
    for i in (0, 1):
        spec = specs[f"segmenter-r{i}"]
        argv = spec.argv
        assert spec.restart  # supervised as every stage: restarted with back-off, exit 75 waited for
        assert argv[:3] == ["taskset", "-c", "0"] and argv[3:6] == [sys.executable, "-m", "nsl_cli.main"]
        assert argv[6:9] == ["stage", "run", "segmenter"] and "--replica" in argv
        assert _flag(argv, "--replica-id") == [numbered_replica_id(i)]
    # Peers: replica 0 listens where the stage would, replica 1 connects to it and to every other listener.
    r0, r1 = specs["segmenter-r0"].argv, specs["segmenter-r1"].argv
    assert _flag(r0, "--listen") == ["tcp/127.0.0.1:7551"] and "tcp/127.0.0.1:7551" not in _flag(r0, "--connect")
    assert _flag(r1, "--listen") == [] and set(_flag(r1, "--connect")) == {f"tcp/127.0.0.1:755{i}" for i in range(4)}
    # --only names the stage, and every replica starts; a variable sets the count.
    assert [s.name for s in prof.children(only={"segmenter"})] == ["segmenter-r0", "segmenter-r1"]
    one = load_profile(_write(tmp_path, REPLICATED.replace("cpus: [0, 0]", "cpus: \"0\"")), sets={"n": "1"}, environ={})
    assert [s.name for s in one.children(only={"segmenter"})] == ["segmenter-r0"]  # still a replica: another board may join
    # A stage pinned without replicas: one entry, the cores of its one process.
    pinned = load_profile(_write(tmp_path, PROFILE.replace("${fps}\"]}", "${fps}\"], cpus: [[0]]}")), environ={})
    assert _camera(pinned)[:3] == ["taskset", "-c", "0"]


def test_hosts_from_a_variable_group_stages_into_one_process(tmp_path):
    prof = load_profile(_write(tmp_path, REPLICATED), sets={"hosts": "pssg+reasoner"}, environ={})
    assert prof.hosts == [["pssg", "reasoner"]]
    names = [s.name for s in prof.children()]
    assert "pssg+reasoner" in names and "pssg" not in names and "reasoner" not in names
    assert load_profile(_write(tmp_path, REPLICATED), environ={}).hosts == []  # "": a process per stage


@pytest.mark.parametrize("stage_line,hosts,error", [
    # replicas: only where `nsl stage run STAGE --replica` exists, a whole number
    ('pssg: {replicas: 2}', "", r"stages.pssg.replicas: only segmenter can run as replicas, not pssg \(its tracker keeps regions across frames\)"),
    ('camera: {replicas: 2}', "", r"stages.camera.replicas: only segmenter .* not camera \(it is the source"),
    ('segmenter: {replicas: 0}', "", r"stages.segmenter.replicas must be a whole number from 1 to 64, got 0"),
    ('segmenter: {replicas: two}', "", r"stages.segmenter.replicas must be a whole number from 1 to 64, got 'two'"),
    ('segmenter: {replicas: true}', "", r"stages.segmenter.replicas must be a whole number"),
    ('segmenter: {replica: 2}', "", r"stages.segmenter: unknown field 'replica'; a stage takes listen, args, replicas, cpus"),
    ('segmenter: 3', "", r"stages.segmenter must be a mapping"),
    # cpus: one entry per replica (or per process), each a core or a list of cores
    ('segmenter: {replicas: 2, cpus: [0]}', "", r"stages.segmenter.cpus: 1 entries for 2 replicas; one core or list of cores per replica"),
    ('segmenter: {cpus: [0, 1]}', "", r"stages.segmenter.cpus: 2 entries for 1 process; .* e.g. \[1\], or \[\[0, 1\]\]"),
    ('segmenter: {replicas: 2, cpus: [0, -1]}', "", r"stages.segmenter.cpus\[1\] must be a core number"),
    ('segmenter: {replicas: 2, cpus: "0,x"}', "", r"stages.segmenter.cpus\[1\] must be a core number .* got \['x'\]"),
    ('segmenter: {cpus: []}', "", r"stages.segmenter.cpus must be a list with one core"),
    ('segmenter: {cpus: "0,1"}', "", r"stages.segmenter.cpus: 2 entries for 1 process; .* e.g. 1, or 0\+1 for two cores"),
    # hosts: stages of the profile that a host can hold, one place each, no replicas or cores inside
    ('segmenter: {}', "[[segmenter, camera]]", r"hosts\[0\]: camera cannot run in a stage host; it holds segmenter, pssg"),
    ('segmenter: {}', "3", r"hosts must be a list of stage-name lists"),
    ('segmenter: {}', "[[]]", r"hosts must be a list of stage-name lists"),
])
def test_bad_replicas_cores_and_hosts_are_refused_naming_the_field(tmp_path, stage_line, hosts, error):
    text = f"name: bad\nstages:\n  {stage_line}\n" + ("" if stage_line.startswith("camera") else "  camera: {}\n")
    if hosts:
        text += f"hosts: {hosts}\n"
    with pytest.raises(ProfileError, match=error):
        load_profile(_write(tmp_path, text), environ={})


def test_a_replicated_or_pinned_stage_cannot_sit_in_a_host(tmp_path):
    prof = load_profile(_write(tmp_path, REPLICATED), sets={"hosts": "segmenter+pssg"}, environ={})
    with pytest.raises(ProfileError, match=r"profile rep: stages.segmenter.replicas: stage segmenter runs in the host "
                                           r"segmenter\+pssg, which is one process"):
        prof.children()


def test_cores_this_machine_lacks_are_refused_when_the_stack_starts(tmp_path):
    import os

    missing = max(os.sched_getaffinity(0)) + 1
    prof = load_profile(_write(tmp_path, REPLICATED.replace("cpus: [0, 0]", f"cpus: [0, {missing}]")), environ={})
    with pytest.raises(ProfileError, match=rf"profile rep: stages.segmenter.cpus: core {missing} is not one this machine"):
        prof.children()


def test_stack_up_refuses_a_bad_replica_count_in_one_line(tmp_path):
    path = _write(tmp_path, REPLICATED)
    res = subprocess.run([sys.executable, "-m", "nsl_cli.main", "stack", "up", "--profile", path, "--set", "n=many"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines() == [
        f"error: {path}: stages.segmenter.replicas must be a whole number from 1 to 64, got 'many'"]


def test_a_secured_host_runs_with_its_host_identity_and_says_how_to_issue_a_missing_one(tmp_path):
    from nsl_runtime.provision import provision

    provision(tmp_path / "s")
    prof = load_profile("edge", sets={"hosts": "reasoner+pssg"}, environ={})
    prof.secrets = str(tmp_path / "s" / "vehicle")
    (host,) = prof.children(only={"pssg"})
    assert host.name == "pssg+reasoner" and host.argv[host.argv.index("host") + 1] == "pssg,reasoner"
    assert _flag(host.argv, "--zenoh-config") == [str(tmp_path / "s" / "vehicle" / "host-pssg-reasoner.json5")]
    # Replicas of a secured profile all run with the segmenter's identity.
    prof = load_profile("edge", sets={"replicas": "2"}, environ={})
    prof.secrets = str(tmp_path / "s" / "vehicle")
    reps = prof.children(only={"segmenter"})
    assert [_flag(r.argv, "--zenoh-config") for r in reps] == [[str(tmp_path / "s" / "vehicle" / "segmenter.json5")]] * 2
    # A group nobody provisioned: the message names the command that issues it.
    prof = load_profile("edge", sets={"hosts": "segmenter+ranker"}, environ={})
    prof.secrets = str(tmp_path / "s" / "vehicle")
    with pytest.raises(ProfileError, match=r"host-segmenter-ranker.json5 for the stage host segmenter\+ranker; "
                                           r"run `nsl secure host segmenter,ranker`"):
        prof.children(only={"ranker"})


def test_the_recorder_of_a_secured_stack_joins_as_a_stage_not_as_the_router(tmp_path):
    from nsl_cli.commands.stack import recorder_spec
    from nsl_runtime.provision import provision

    provision(tmp_path / "s")
    prof = load_profile("edge", sets={"replicas": "2", "cpus": "0,0"}, environ={})
    prof.secrets = str(tmp_path / "s" / "vehicle")
    specs = prof.children(only={"router", "segmenter"})
    assert [s.name for s in specs] == ["router", "segmenter-r0", "segmenter-r1"]
    rec = recorder_spec(specs, "uav0", tmp_path / "rec").argv
    assert rec[:3] == [sys.executable, "-m", "nsl_cli.main"]  # not under the replica's taskset
    assert _flag(rec, "--mode") == ["client"] and _flag(rec, "--connect") == ["tls/127.0.0.1:7447"]
    assert _flag(rec, "--zenoh-config") == [str(tmp_path / "s" / "vehicle" / "segmenter.json5")]
    assert "--listen" not in rec
