"""Zenoh links do not leave the machine by accident (nsl_runtime.zconfig): plain endpoints beyond
loopback are refused unless opted into loudly, peers listen on loopback by default, and
configuration errors come out as one line."""

from __future__ import annotations

import json
import logging
import socket

import pytest
from nsl_runtime.provision import provision
from nsl_runtime.zconfig import PLAIN_REMOTE_ENV, ZenohOptions, open_session, security_summary, zenoh_config


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("opts", [
    ZenohOptions(mode="client", connect=["tcp/10.1.2.3:7447"]),
    ZenohOptions(mode="peer", listen=["tcp/0.0.0.0:7450"]),
    ZenohOptions(mode="router"),  # Zenoh's own default: tcp/[::]:7447
    ZenohOptions(mode="peer", connect=["udp/192.168.1.5:7447"]),
])
def test_plain_endpoint_beyond_loopback_is_refused(opts, monkeypatch):
    monkeypatch.delenv(PLAIN_REMOTE_ENV, raising=False)
    with pytest.raises(ValueError, match="leaves this machine"):
        zenoh_config(opts)


def test_opting_into_plain_remote_is_logged_as_insecure(monkeypatch, caplog):
    monkeypatch.setenv(PLAIN_REMOTE_ENV, "1")
    with caplog.at_level(logging.WARNING, logger="nsl.zenoh"):
        conf = zenoh_config(ZenohOptions(mode="client", connect=["tcp/10.1.2.3:7447"]))
    assert any(r.message.startswith("INSECURE: plain Zenoh") for r in caplog.records)
    assert "INSECURE" in security_summary(conf)


def test_peer_listens_on_loopback_by_default():
    conf = zenoh_config(ZenohOptions(mode="peer", connect=["tcp/127.0.0.1:7450"]))
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert security_summary(conf).startswith("plain tcp on loopback")


def test_provisioned_config_resolves_its_certificates_and_says_mutual_tls(tmp_path):
    provision(tmp_path / "s")
    conf = zenoh_config(ZenohOptions(mode="client", config_file=tmp_path / "s" / "vehicle" / "ranker.json5"))
    tls = json.loads(conf.get_json("transport/link/tls"))
    assert tls["connect_certificate"] == str((tmp_path / "s" / "vehicle" / "ranker.pem").resolve())
    assert security_summary(conf) == "mutual TLS"
    router = zenoh_config(ZenohOptions(mode="router", config_file=tmp_path / "s" / "ground" / "router.json5"))
    assert security_summary(router) == "mutual TLS, access control on"


def test_missing_certificate_is_named(tmp_path):
    provision(tmp_path / "s")
    (tmp_path / "s" / "vehicle" / "camera.pem").unlink()
    with pytest.raises(ValueError, match="camera.pem, which does not exist"):
        zenoh_config(ZenohOptions(mode="client", config_file=tmp_path / "s" / "vehicle" / "camera.json5"))


def test_busy_port_is_a_one_line_value_error_and_an_absent_router_is_not():
    port = _port()
    with open_session(zenoh_config(ZenohOptions(listen=[f"tcp/127.0.0.1:{port}"]))):
        with pytest.raises(ValueError) as err:
            open_session(zenoh_config(ZenohOptions(listen=[f"tcp/127.0.0.1:{port}"])))
    assert "Address already in use" in str(err.value) and "\n" not in str(err.value) and ".rs:" not in str(err.value)
    # Nothing listens here: a router that is not up yet is worth retrying, so not a config error.
    with pytest.raises(Exception) as err2:
        open_session(zenoh_config(ZenohOptions(mode="client", connect=[f"tcp/127.0.0.1:{_port()}"])))
    assert not isinstance(err2.value, ValueError)
