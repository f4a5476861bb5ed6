"""`nsl secure provision`: what it writes, with which permissions, and its refusals."""

from __future__ import annotations

import hashlib
import json
import os
import stat
import subprocess
import sys

import pytest
from nsl_gateway.link import read_signing_key
from nsl_runtime.provision import (
    VEHICLE_IDENTITIES,
    access_control,
    common_name,
    default_hosts,
    host_identity,
    host_stages,
)


def _nsl(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "nsl_cli.main", *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, **(env or {})})


def test_provision_writes_a_private_pair_and_says_where(tmp_path):
    out = tmp_path / "secrets"
    res = _nsl("secure", "provision", "--out", str(out), "--router-host", "127.0.0.1", "--router-host", "gcs.local")
    assert res.returncode == 0, res.stderr
    assert str(out / "vehicle") in res.stdout and "mavlink.key" in res.stdout
    files = [p for p in out.rglob("*") if p.is_file()]
    dirs = [out, *(p for p in out.rglob("*") if p.is_dir())]
    assert {stat.S_IMODE(p.stat().st_mode) for p in files} == {0o600}
    assert {stat.S_IMODE(p.stat().st_mode) for p in dirs} == {0o700}
    names = {p.relative_to(out).as_posix() for p in files}
    for ident in VEHICLE_IDENTITIES:
        assert {f"vehicle/{ident}.pem", f"vehicle/{ident}.key", f"vehicle/{ident}.json5"} <= names
    assert {"ground/router.json5", "ground/ground.json5", "vehicle/mavlink.key", "ca/ca.key"} <= names
    assert not any(n.startswith("vehicle/ca.key") or n.startswith("ground/ca.key") for n in names)  # CA key apart
    # Each certificate names its identity and chains to the pair's CA; the router's covers both hosts.
    for part, ident in [("vehicle", "ranker"), ("ground", "router")]:
        text = subprocess.run(["openssl", "x509", "-in", str(out / part / f"{ident}.pem"), "-noout", "-subject", "-ext",
                               "subjectAltName"], capture_output=True, text=True, check=True).stdout
        assert f"CN = {common_name('uav0', ident)}" in text
        ok = subprocess.run(["openssl", "verify", "-CAfile", str(out / part / "ca.pem"), str(out / part / f"{ident}.pem")],
                            capture_output=True, text=True)
        assert ok.returncode == 0, ok.stdout + ok.stderr
    text = subprocess.run(["openssl", "x509", "-in", str(out / "ground" / "router.pem"), "-noout", "-ext", "subjectAltName"],
                          capture_output=True, text=True, check=True).stdout
    assert "IP Address:127.0.0.1" in text and "DNS:gcs.local" in text
    router = json.loads((out / "ground" / "router.json5").read_text())
    assert router["listen"]["endpoints"] == ["tls/127.0.0.1:7447"]
    assert router["transport"]["link"]["protocols"] == ["tls"] and router["transport"]["link"]["tls"]["enable_mtls"]
    assert router["access_control"]["enabled"] and router["access_control"]["default_permission"] == "deny"
    # The signing key is a passphrase whose SHA-256 is the key, as MAVProxy's `signing setup` makes it.
    passphrase = (out / "vehicle" / "mavlink.key").read_text().strip()
    assert len(passphrase) >= 40 and passphrase.replace("-", "").replace("_", "").isalnum()
    assert read_signing_key(out / "vehicle" / "mavlink.key") == hashlib.sha256(passphrase.encode()).digest()


def test_provision_refuses_to_overwrite_and_every_interface(tmp_path):
    out = tmp_path / "s"
    assert _nsl("secure", "provision", "--out", str(out)).returncode == 0
    again = _nsl("secure", "provision", "--out", str(out))
    assert again.returncode == 2 and "not empty" in again.stderr and "Traceback" not in again.stderr
    wide = _nsl("secure", "provision", "--out", str(tmp_path / "w"), "--router-host", "0.0.0.0")
    assert wide.returncode == 2 and "not 0.0.0.0" in wide.stderr and not (tmp_path / "w").exists()
    bad = _nsl("secure", "provision", "--out", str(tmp_path / "v"), "--vehicle", "uav 1")
    assert bad.returncode == 2 and "vehicle id" in bad.stderr


def test_acl_gives_each_key_one_writer():
    """One identity per key, and beside it only the stage hosts that run that very stage."""
    hosts = [host_identity(g) for g in default_hosts()]
    acl = access_control("uav3", hosts)
    rules = {r["id"]: r for r in acl["rules"]}
    writers = {}
    for pol in acl["policies"]:
        for rid in pol["rules"]:
            r = rules[rid]
            if r["permission"] == "allow" and "put" in r["messages"] and "ingress" in r["flows"]:
                for k in r["key_exprs"]:
                    writers.setdefault(k, set()).update(pol["subjects"])
    host_subjects = {f"uav3_{h.replace('-', '_')}": host_stages(h) for h in hosts}
    assert writers["nsl/uav3/mission/**"] == {"uav3_ground"}
    assert writers["nsl/uav3/ranker/**"] == {"uav3_ranker"} | {s for s, st in host_subjects.items() if "ranker" in st}
    assert writers["nsl/uav3/camera/**"] == {"uav3_camera"} and writers["nsl/uav3/gateway/**"] == {"uav3_gateway"}
    for key, subjects in writers.items():
        alone = subjects - set(host_subjects)
        assert len(alone) == 1, (key, subjects)
        stage = next(iter(alone)).removeprefix("uav3_")
        assert all(stage in host_subjects[s] for s in subjects & set(host_subjects)), (key, subjects)


def test_a_host_identity_holds_exactly_the_union_of_its_stages_rules():
    acl = access_control("uav0", ["host-pssg-reasoner-ranker", "host-segmenter-pssg"])
    policy = {p["id"]: p["rules"] for p in acl["policies"]}
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects["uav0_host_pssg_reasoner_ranker"] == ["nsl-uav0-host-pssg-reasoner-ranker"]
    for host, stages in (("host_pssg_reasoner_ranker", ("pssg", "reasoner", "ranker")),
                         ("host_segmenter_pssg", ("segmenter", "pssg"))):
        assert set(policy[f"uav0_{host}"]) == set().union(*(policy[f"uav0_{s}"] for s in stages))
    # Refused: a name that is no host of stages a host can hold.
    for bad in ("host-camera-pssg", "host-pssg", "host-pssg-pssg", "pssg"):
        with pytest.raises(ValueError, match="not a host identity"):
            access_control("uav0", [bad])
    # A replica's token sits under its stage's own; only the segmenter (the one replicable stage) has one.
    alive = {r["id"]: r["key_exprs"] for r in acl["rules"] if r["id"].endswith("_alive")}
    assert alive["uav0_segmenter_alive"] == ["nsl/uav0/alive/segmenter", "nsl/uav0/alive/segmenter/*"]
    assert alive["uav0_pssg_alive"] == ["nsl/uav0/alive/pssg"]


def test_host_identities_are_provisioned_and_added_later_from_the_ca(tmp_path):
    out = tmp_path / "s"
    res = _nsl("secure", "provision", "--out", str(out), "--host", "segmenter,ranker")
    assert res.returncode == 0, res.stderr
    held = {p.stem for p in (out / "vehicle").glob("host-*.json5")}
    assert held == {host_identity(g) for g in default_hosts()} | {"host-segmenter-ranker"}
    assert "one process for pssg+reasoner+ranker (their rights, no more)" in res.stdout
    cert = subprocess.run(["openssl", "x509", "-in", str(out / "vehicle" / "host-pssg-reasoner-ranker.pem"), "-noout",
                           "-subject"], capture_output=True, text=True, check=True).stdout
    assert "CN = nsl-uav0-host-pssg-reasoner-ranker" in cert
    conf = json.loads((out / "vehicle" / "host-pssg-reasoner-ranker.json5").read_text())
    assert conf["transport"]["link"]["tls"]["connect_certificate"] == "host-pssg-reasoner-ranker.pem"
    # Later, from the CA: a new host identity, and both routers' rules now know it.
    res = _nsl("secure", "host", "ranker+segmenter+reasoner", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "restart the router" in res.stdout
    assert (out / "vehicle" / "host-segmenter-reasoner-ranker.key").stat().st_mode & 0o077 == 0
    for part in ("vehicle", "ground"):
        acl = json.loads((out / part / "router.json5").read_text())["access_control"]
        cns = {cn for s in acl["subjects"] for cn in s["cert_common_names"]}
        assert "nsl-uav0-host-segmenter-reasoner-ranker" in cns and "nsl-uav0-host-segmenter-ranker" in cns
    ok = subprocess.run(["openssl", "verify", "-CAfile", str(out / "vehicle" / "ca.pem"),
                         str(out / "vehicle" / "host-segmenter-reasoner-ranker.pem")], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    # Refusals, one line each: a stage no host holds, a folder without a provisioning.
    bad = _nsl("secure", "host", "camera,pssg", "--out", str(out))
    assert bad.returncode == 2 and "'camera' cannot run in a stage host" in bad.stderr and "Traceback" not in bad.stderr
    again = _nsl("secure", "host", "pssg,reasoner", "--out", str(out))  # issued by provision already
    assert again.returncode == 2 and "host-pssg-reasoner.json5 is there already" in again.stderr
    none = _nsl("secure", "host", "pssg,reasoner", "--out", str(tmp_path / "none"))
    assert none.returncode == 2 and "no ca/ca.pem" in none.stderr
