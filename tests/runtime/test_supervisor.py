"""The supervisor with real child processes: restart with back-off, clean stop, finished children."""

from __future__ import annotations

import sys
import threading
import time

import pytest
from nsl_runtime.profiles import ProfileError, load_profile
from nsl_runtime.supervisor import ChildSpec, Supervisor


def _py(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_crashing_child_is_restarted_with_backoff(tmp_path):
    marker = tmp_path / "runs"
    code = f"import pathlib,sys; p=pathlib.Path({str(marker)!r}); n=len(p.read_text()) if p.exists() else 0; p.write_text('x'*(n+1)); sys.exit(1 if n < 2 else 0)"
    events: list[str] = []
    sup = Supervisor([ChildSpec("flaky", _py(code))], on_event=events.append, max_backoff_s=0.2)
    assert sup.run(poll_s=0.02) == 0
    assert marker.read_text() == "xxx"  # two crashes, then a clean exit
    assert sum("restarting" in e for e in events) == 2
    assert sup.children[0].restarts == 2


def test_stop_terminates_every_child():
    sup = Supervisor([ChildSpec("a", _py("import time; time.sleep(60)")), ChildSpec("b", _py("import time; time.sleep(60)"))],
                     on_event=lambda e: None, grace_s=2)
    t = threading.Thread(target=sup.run, daemon=True)
    t.start()
    deadline = time.monotonic() + 10
    while (sup.pid("a") is None or sup.pid("b") is None) and time.monotonic() < deadline:
        time.sleep(0.05)
    procs = [c.proc for c in sup.children]
    sup.stop.set()
    t.join(10)
    assert not t.is_alive()
    assert all(p.poll() is not None for p in procs)


def test_child_ignoring_sigterm_is_killed():
    code = "import signal,time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('up', flush=True); time.sleep(60)"
    events: list[str] = []
    sup = Supervisor([ChildSpec("stubborn", _py(code))], on_event=events.append, grace_s=0.5)
    t = threading.Thread(target=sup.run, daemon=True)
    t.start()
    time.sleep(1.0)
    sup.stop.set()
    t.join(10)
    assert any("killed" in e for e in events)


def test_ends_run_child_finishing_ends_the_run():
    sup = Supervisor([ChildSpec("forever", _py("import time; time.sleep(60)")),
                      ChildSpec("budget", _py("pass"), ends_run=True)], on_event=lambda e: None, grace_s=2)
    assert sup.run(poll_s=0.02) == 0
    assert sup.children[0].proc.poll() is not None


def test_all_profile_is_a_full_mesh_without_router():
    prof = load_profile("all")
    specs = {s.name: s.argv for s in prof.children()}
    assert "router" not in specs
    seg = specs["segmenter"]
    assert seg[seg.index("--listen") + 1] == "tcp/127.0.0.1:7451"
    connects = [seg[i + 1] for i, a in enumerate(seg) if a == "--connect"]
    assert "tcp/127.0.0.1:7451" not in connects and len(connects) == len(specs) - 1
    assert list(specs)[-1] == "camera"  # the source starts last


def test_edge_profile_connects_every_stage_to_the_router_it_runs(tmp_path, monkeypatch):
    from nsl_runtime.provision import provision

    provision(tmp_path / "secrets")
    monkeypatch.setenv("NSL_SECRETS", str(tmp_path / "secrets"))
    prof = load_profile("edge", environ={})
    specs = prof.children()
    router = specs[0]
    assert router.name == "router" and router.ready_ports == (7447,)  # on board, started first, awaited
    assert router.argv[router.argv.index("--listen") + 1] == "tls/127.0.0.1:7447"
    assert router.argv[router.argv.index("--zenoh-config") + 1] == str(tmp_path / "secrets" / "vehicle" / "router.json5")
    for spec in specs[1:]:
        argv = spec.argv
        assert argv[argv.index("--connect") + 1] == prof.router
        assert argv[argv.index("--mode") + 1] == "client"
        # Secured: each stage joins with its own identity's TLS config, the gateway signs.
        assert argv[argv.index("--zenoh-config") + 1] == str(tmp_path / "secrets" / "vehicle" / f"{spec.name}.json5")
        if spec.name == "gateway":
            assert argv[argv.index("--signing-key") + 1] == str(tmp_path / "secrets" / "vehicle" / "mavlink.key")


def test_secured_profile_without_credentials_says_how_to_get_them(tmp_path, monkeypatch):
    monkeypatch.setenv("NSL_SECRETS", str(tmp_path / "none"))
    with pytest.raises(ProfileError, match="nsl secure provision"):
        load_profile("ground").children()


@pytest.mark.parametrize("text,error", [
    ("stages: [1, 2]", "'stages' mapping"),
    ("stages: {nonsense: {}}", "unknown stage 'nonsense'"),
    ("stages: {camera: {args: 3}}", "args must be a list"),
    ("mode: mesh\nstages: {camera: {}}", "mode must be"),
    ("stages: {camera: {}\n", "not valid YAML"),
])
def test_bad_profiles_are_refused_with_the_reason(tmp_path, text, error):
    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(ProfileError, match=error):
        load_profile(str(path))


def test_unknown_profile_lists_known_ones():
    with pytest.raises(ProfileError, match="known: all, edge, ground"):
        load_profile("moon")


def test_unavailable_child_is_reported_once_and_retried_until_it_comes_up(tmp_path):
    """Exit 75 (a device not there yet) is waited for: one message, quiet retries with back-off,
    never given up on (here 7 tries, more than max_restarts), then the run goes on."""
    from nsl_runtime.supervisor import UNAVAILABLE

    marker = tmp_path / "tries"
    code = (f"import pathlib,sys,time; p=pathlib.Path({str(marker)!r}); n=len(p.read_text()) if p.exists() else 0; "
            f"p.write_text('x'*(n+1)); print('no /dev/video7', file=sys.stderr) if n < 6 else time.sleep(60); "
            f"sys.exit({UNAVAILABLE})")
    events: list[str] = []
    sup = Supervisor([ChildSpec("camera", _py(code))], on_event=events.append, max_backoff_s=0.05,
                     stable_after_s=0.5, max_restarts=2, grace_s=1)
    t = threading.Thread(target=sup.run, kwargs={"poll_s": 0.01}, daemon=True)
    t.start()
    deadline = time.monotonic() + 30
    while not any(" is up " in e for e in events) and time.monotonic() < deadline:
        time.sleep(0.05)
    states = sup.health()
    sup.stop.set()
    t.join(10)
    assert marker.read_text() == "x" * 7
    waiting = [e for e in events if e.startswith("camera: unavailable")]
    assert len(waiting) == 1 and "no /dev/video7" in waiting[0], events
    assert sum(e.startswith("started camera") for e in events) == 1  # the retries are not announced
    assert any("camera is up" in e and "after 7 tries" in e for e in events), events
    assert states == {"camera": "up"} and not sup.failed


def test_children_after_a_router_start_once_it_listens(tmp_path):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    log = tmp_path / "order"
    router = (f"import socket,time,pathlib; time.sleep(1.0); s=socket.socket(); s.bind(('127.0.0.1', {port})); "
              f"s.listen(); pathlib.Path({str(log)!r}).open('a').write('router\\n'); time.sleep(60)")
    stage = f"import pathlib; pathlib.Path({str(log)!r}).open('a').write('stage\\n')"
    sup = Supervisor([ChildSpec("router", _py(router), ready_ports=(port,)), ChildSpec("stage", _py(stage), ends_run=True)],
                     on_event=lambda e: None, grace_s=1)
    assert sup.run(poll_s=0.02) == 0
    assert log.read_text().split() == ["router", "stage"]
