"""MAVLink signing by default: a given key signs, a link that leaves the machine needs a key or the
explicit, loudly logged insecure switch (nsl_gateway.signing)."""

from __future__ import annotations

import logging
import os

import pytest
from nsl_gateway.signing import signing_policy
from nsl_runtime.provision import provision


@pytest.fixture(scope="module")
def key_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("sig") / "secrets"
    provision(out)
    return out / "vehicle" / "mavlink.key"


def test_provisioned_key_signs_and_is_private(key_file):
    assert oct(os.stat(key_file).st_mode & 0o777) == "0o600"
    policy = signing_policy("/dev/ttyACM0,57600", key_file, insecure=False)
    assert policy.key is not None and len(policy.key) == 32 and "signing on" in policy.note


@pytest.mark.parametrize("url", ["/dev/ttyACM0,57600", "udpout:10.0.0.9:14550", "udpin:0.0.0.0:14550",
                                 "tcp:autopilot.local:5760"])
def test_no_key_beyond_loopback_is_refused(url):
    with pytest.raises(ValueError, match="leaves this machine and no --signing-key"):
        signing_policy(url, None, insecure=False)


def test_no_key_on_loopback_runs_unsigned_with_a_warning(caplog):
    with caplog.at_level(logging.WARNING, logger="nsl.gateway.signing"):
        policy = signing_policy("udpout:127.0.0.1:14550", None, insecure=False)
    assert policy.key is None
    assert any(r.levelno == logging.WARNING and "signing off on loopback" in r.message for r in caplog.records)


def test_insecure_switch_opts_out_loudly(caplog):
    with caplog.at_level(logging.WARNING, logger="nsl.gateway.signing"):
        policy = signing_policy("/dev/ttyACM0,57600", None, insecure=True)
    assert policy.key is None
    assert any(r.levelno == logging.ERROR and r.message.startswith("INSECURE: MAVLink signing OFF")
               for r in caplog.records)


def test_key_and_insecure_switch_contradict(key_file):
    with pytest.raises(ValueError, match="contradict"):
        signing_policy("/dev/ttyACM0,57600", key_file, insecure=True)


def test_a_key_others_can_read_is_warned_about(tmp_path, key_file, caplog):
    loose = tmp_path / "loose.key"
    loose.write_bytes(key_file.read_bytes())
    loose.chmod(0o644)
    with caplog.at_level(logging.WARNING, logger="nsl.gateway.signing"):
        signing_policy("udpout:127.0.0.1:14550", loose, insecure=False)
    assert any("readable by others" in r.message for r in caplog.records)
