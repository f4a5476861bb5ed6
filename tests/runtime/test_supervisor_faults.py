"""The supervisor against real failing processes: configuration errors are not retried, crash loops
are given up on with CRITICAL health, a missing device is waited for, and a port offset keeps two
deployments apart."""

from __future__ import annotations

import sys
import threading
import time

from nsl_runtime.profiles import load_profile
from nsl_runtime.supervisor import CONFIG_ERROR, ChildSpec, Supervisor
from nsl_runtime.zconfig import ZenohOptions, open_session, zenoh_config

from .conftest import free_port


def _py(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def _nsl(*args: str) -> list[str]:
    return [sys.executable, "-m", "nsl_cli.main", *args]


def _counting(marker, code: str) -> str:
    """Python that appends one 'x' to `marker` per start, then runs `code`."""
    return f"import pathlib,sys,time; p=pathlib.Path({str(marker)!r}); p.write_text(p.read_text()+'x' if p.exists() else 'x'); {code}"


def test_config_error_stops_the_run_once_with_its_message(tmp_path):
    marker = tmp_path / "starts"
    bad = _counting(marker, "print('error: rules.scl:3: unknown relation foo', file=sys.stderr); sys.exit(2)")
    events: list[str] = []
    sup = Supervisor([ChildSpec("reasoner", _py(bad)), ChildSpec("other", _py("import time; time.sleep(60)"))],
                     on_event=events.append, max_backoff_s=0.05, grace_s=2)
    assert sup.run(poll_s=0.02) == CONFIG_ERROR
    assert marker.read_text() == "x"  # started once, never restarted
    said = [e for e in events if "configuration error" in e]
    assert len(said) == 1 and "rules.scl:3: unknown relation foo" in said[0]
    assert sup.health()["reasoner"] == "config error"
    assert sup.children[1].proc.poll() is not None  # the others were stopped


def test_bad_rule_file_is_a_config_error_of_the_real_stage(tmp_path):
    rules = tmp_path / "broken.scl"
    rules.write_text("rel broken(\n")
    events: list[str] = []
    sup = Supervisor([ChildSpec("reasoner", _nsl("stage", "run", "reasoner", "--rules", str(rules),
                                                 "--listen", f"tcp/127.0.0.1:{free_port()}"))],
                     on_event=events.append, max_backoff_s=0.05)
    assert sup.run(poll_s=0.05) == CONFIG_ERROR
    assert sup.children[0].restarts == 0
    line = next(e for e in events if "configuration error" in e)
    assert str(rules) in line and "syntax error" in line


def test_busy_port_is_a_config_error_of_the_real_stage():
    port = free_port()
    conf = zenoh_config(ZenohOptions(mode="peer", listen=[f"tcp/127.0.0.1:{port}"]))
    with open_session(conf):  # holds the port
        events: list[str] = []
        sup = Supervisor([ChildSpec("pssg", _nsl("stage", "run", "pssg", "--listen", f"tcp/127.0.0.1:{port}"))],
                         on_event=events.append, max_backoff_s=0.05)
        assert sup.run(poll_s=0.05) == CONFIG_ERROR
    assert sup.children[0].restarts == 0
    line = next(e for e in events if "configuration error" in e)
    assert f"127.0.0.1:{port}" in line and "in use" in line


def test_crash_loop_is_given_up_with_critical_health_and_others_keep_running(tmp_path):
    marker = tmp_path / "starts"
    events: list[str] = []
    sup = Supervisor([ChildSpec("ranker", _py(_counting(marker, "sys.exit(1)"))),
                      ChildSpec("gateway", _py("import time; time.sleep(60)"))],
                     on_event=events.append, max_backoff_s=0.05, max_restarts=3, window_s=60, grace_s=2)
    result: list[int] = []
    t = threading.Thread(target=lambda: result.append(sup.run(poll_s=0.02)), daemon=True)
    t.start()
    deadline = time.monotonic() + 60
    while sup.health()["ranker"] != "CRITICAL" and time.monotonic() < deadline:
        time.sleep(0.05)
    assert sup.health()["ranker"] == "CRITICAL"
    assert sup.health()["gateway"] == "up" and sup.pid("gateway") is not None
    time.sleep(0.3)  # nothing restarts it any more
    assert marker.read_text() == "x" * 4  # the first start and three restarts
    assert sum(e.startswith("CRITICAL ranker") for e in events) == 1
    sup.stop.set()
    t.join(10)
    assert result == [1]


def test_crashes_spread_beyond_the_window_are_restarted(tmp_path):
    marker = tmp_path / "starts"
    code = _counting(marker, "sys.exit(1 if len(p.read_text()) < 4 else 0)")
    sup = Supervisor([ChildSpec("flaky", _py(code))], on_event=lambda e: None, max_backoff_s=0.05,
                     max_restarts=1, window_s=0.0)  # every crash falls out of a zero-length window
    assert sup.run(poll_s=0.02) == 0
    assert marker.read_text() == "xxxx"


def test_port_offset_keeps_two_deployments_apart():
    """Two `all` deployments on one host: every endpoint of one differs from every one of the other
    (no scouting, so explicit endpoints are the only way stages meet)."""
    a, b = load_profile("all"), load_profile("all")
    b.port_offset = 100

    def endpoints(prof) -> set[str]:
        eps = set()
        for spec in prof.children():
            eps |= {spec.argv[i + 1] for i, arg in enumerate(spec.argv) if arg in ("--listen", "--connect")}
        return eps

    ea, eb = endpoints(a), endpoints(b)
    assert len(ea) == len(a.stages) and len(eb) == len(b.stages) and not ea & eb
    assert "tcp/127.0.0.1:7554" in eb  # the ranker's 7454 moved by 100


def test_missing_device_of_the_real_stage_is_waited_for_not_a_crash_loop():
    """A serial port that is not there (yet) exits UNAVAILABLE: one message, quiet retries with
    back-off, never given up on (more tries than max_restarts), the run not stopped."""
    events: list[str] = []
    sup = Supervisor([ChildSpec("gateway", _nsl("stage", "run", "gateway", "--mavlink", "/dev/nonexistent-nsl-serial,57600",
                                                "--insecure-no-signing", "--listen", f"tcp/127.0.0.1:{free_port()}"))],
                     on_event=events.append, max_backoff_s=0.05, max_restarts=1, grace_s=2)
    t = threading.Thread(target=sup.run, kwargs={"poll_s": 0.05}, daemon=True)
    t.start()
    deadline = time.monotonic() + 120  # hang guard: each try is a fresh interpreter
    while sup.children[0].restarts < 3 and time.monotonic() < deadline:
        time.sleep(0.1)
    sup.stop.set()
    t.join(10)
    assert sup.children[0].restarts >= 3 and not sup.failed
    waiting = [e for e in events if e.startswith("gateway: unavailable")]
    assert len(waiting) == 1, events
    assert "/dev/nonexistent-nsl-serial" in waiting[0] and "cannot open" in waiting[0]
    assert not any("configuration error" in e or "CRITICAL" in e for e in events)


def test_router_on_an_address_not_up_yet_waits_rather_than_stopping_the_vehicle(tmp_path):
    """The edge router listens on the radio address too; at boot that interface may not be up yet:
    exit 75 (wait and retry), one line, not a configuration error that stops every stage."""
    import subprocess

    from nsl_runtime.provision import provision
    from nsl_runtime.supervisor import UNAVAILABLE

    provision(tmp_path / "s", router_hosts=["192.0.2.1"])  # TEST-NET-1: never an address of this machine
    port = free_port()
    res = subprocess.run(_nsl("stack", "router", "--listen", f"tls/127.0.0.1:{port}", "--listen", f"tls/192.0.2.1:{port}",
                              "--zenoh-config", str(tmp_path / "s" / "vehicle" / "router.json5")),
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == UNAVAILABLE, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "192.0.2.1" in lines[0] and "not up yet" in lines[0], lines
