"""Every shipped deployment file is used, the profiles load unedited, and two machines differ by one address."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest
from nsl_runtime.profiles import PROFILE_DIR, load_profile
from nsl_runtime.provision import provision

REPO = Path(__file__).resolve().parents[2]
DEPLOY = REPO / "deploy"


def _files_under(root: Path) -> list[Path]:
    out = []
    for d, _, names in os.walk(root, followlinks=True):
        out += [Path(d) / n for n in names]
    return sorted(out)


def _docs_text() -> str:
    docs = [REPO / "README.md", DEPLOY / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    return "\n".join(p.read_text() for p in docs if p.is_file())


def test_every_file_under_deploy_and_the_profiles_is_used():
    """A profile is used when it loads and deploy/README.md shows how to start it; any other file
    when a document or a profile names it (so no config file lies around that nothing reads)."""
    docs = _docs_text()
    profiles = "\n".join(p.read_text() for p in PROFILE_DIR.glob("*.yaml"))
    unused = []
    for f in sorted({*_files_under(DEPLOY), *_files_under(PROFILE_DIR)}):
        if f.parent.resolve() == PROFILE_DIR.resolve() and f.suffix == ".yaml":
            load_profile(f.stem, environ={})
            if f"--profile {f.stem}" not in (DEPLOY / "README.md").read_text():
                unused.append(f"{f} (a profile deploy/README.md never starts)")
            continue
        rel = f.relative_to(REPO).as_posix() if f.is_relative_to(REPO) else f.name
        if f.name != "README.md" and rel not in docs and rel not in profiles:
            unused.append(f"{rel} (named by no document or profile)")
        elif f.name == "README.md" and rel not in docs:
            unused.append(f"{rel} (linked from no document)")
    assert unused == []
    assert (DEPLOY / "profiles").resolve() == PROFILE_DIR.resolve()


@pytest.fixture(scope="module")
def secrets(tmp_path_factory) -> dict[str, Path]:
    """Two provisionings: one machine (127.0.0.1, the default) and a vehicle at 10.0.0.5."""
    root = tmp_path_factory.mktemp("secrets")
    provision(root / "local")
    provision(root / "radio", router_hosts=["10.0.0.5"])
    return {"local": root / "local", "radio": root / "radio"}


def _arg(argv: list[str], flag: str) -> list[str]:
    return [argv[i + 1] for i, a in enumerate(argv) if a == flag]


@pytest.mark.parametrize("name", sorted(p.stem for p in PROFILE_DIR.glob("*.yaml")))
def test_every_shipped_profile_loads_and_builds_unedited(name, secrets, monkeypatch):
    monkeypatch.setenv("NSL_SECRETS", str(secrets["local"]))
    prof = load_profile(name, environ={})
    specs = prof.children()
    assert specs and all("${" not in w for s in specs for w in s.argv)
    for s in specs:  # on this machine: nothing but loopback, a simulated camera, a UDP autopilot port
        for ep in _arg(s.argv, "--listen") + _arg(s.argv, "--connect"):
            assert "/127.0.0.1:" in ep, (s.name, ep)
        if s.name == "camera":
            assert _arg(s.argv, "--source")[0].startswith("sim://")
        if s.name == "gateway":
            assert _arg(s.argv, "--mavlink")[0].startswith("udpout:127.0.0.1:")


def test_edge_runs_the_router_its_stages_and_the_ground_connect_to(secrets, monkeypatch):
    monkeypatch.setenv("NSL_SECRETS", str(secrets["local"]))
    edge, ground = load_profile("edge", environ={}), load_profile("ground", environ={})
    specs = {s.name: s.argv for s in edge.children()}
    assert list(specs)[0] == "router" and "router" not in {s.name for s in ground.children()}
    assert _arg(specs["router"], "--listen") == ["tls/127.0.0.1:7447"]
    for name, argv in specs.items():
        if name != "router":  # every stage-to-stage hop goes through the router on board
            assert _arg(argv, "--connect") == ["tls/127.0.0.1:7447"] and _arg(argv, "--mode") == ["client"]
    assert _arg(ground.children()[0].argv, "--connect") == ["tls/127.0.0.1:7447"]


def test_two_machines_differ_by_the_vehicle_address_alone(secrets, monkeypatch):
    """One variable in both profiles; the provisioned files of `--router-host 10.0.0.5` fit them."""
    monkeypatch.setenv("NSL_SECRETS", str(secrets["radio"]))
    env = {"NSL_VEHICLE_ADDR": "10.0.0.5"}
    edge, ground = load_profile("edge", environ=env), load_profile("ground", environ=env)
    router = next(s.argv for s in edge.children() if s.name == "router")
    # The router listens on loopback for the stages and on the radio address for the ground.
    assert _arg(router, "--listen") == ["tls/127.0.0.1:7447", "tls/10.0.0.5:7447"]
    assert all(_arg(s.argv, "--connect") == ["tls/127.0.0.1:7447"] for s in edge.children() if s.name != "router")
    assert _arg(ground.children()[0].argv, "--connect") == ["tls/10.0.0.5:7447"]
    # ... which is what provisioning wrote: the router's config and certificate, the ground's config.
    vehicle, ground_dir = secrets["radio"] / "vehicle", secrets["radio"] / "ground"
    assert json.loads((vehicle / "router.json5").read_text())["listen"]["endpoints"] == _arg(router, "--listen")
    assert json.loads((ground_dir / "ground.json5").read_text())["connect"]["endpoints"] == ["tls/10.0.0.5:7447"]
    san = subprocess.run(["openssl", "x509", "-in", str(vehicle / "router.pem"), "-noout", "-ext", "subjectAltName"],
                         capture_output=True, text=True, check=True).stdout
    assert "IP Address:10.0.0.5" in san and "IP Address:127.0.0.1" in san  # both names the clients verify
    # Nothing else moved: every other process starts exactly as on one machine.
    local = {s.name: s.argv for p in ("edge", "ground") for s in load_profile(p, environ={}).children()}
    for s in [*edge.children(), *ground.children()]:
        if s.name != "router":
            swapped = [w.replace("tls/10.0.0.5:", "tls/127.0.0.1:") for w in s.argv]
            assert swapped == local[s.name], s.name
