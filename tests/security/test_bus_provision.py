"""`nsl secure provision`: what it writes, with which permissions, and its refusals."""

from __future__ import annotations

import hashlib
import json
import os
import stat
import subprocess
import sys

from nsl_gateway.link import read_signing_key
from nsl_runtime.provision import VEHICLE_IDENTITIES, access_control, common_name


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
    acl = access_control("uav3")
    rules = {r["id"]: r for r in acl["rules"]}
    writers = {}
    for pol in acl["policies"]:
        for rid in pol["rules"]:
            r = rules[rid]
            if r["permission"] == "allow" and "put" in r["messages"] and "ingress" in r["flows"]:
                for k in r["key_exprs"]:
                    writers.setdefault(k, set()).update(pol["subjects"])
    assert writers["nsl/uav3/ranker/**"] == {"uav3_ranker"}
    assert writers["nsl/uav3/mission/**"] == {"uav3_ground"}
    assert all(len(w) == 1 for w in writers.values()), writers
