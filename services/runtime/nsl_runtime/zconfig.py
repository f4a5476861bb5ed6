"""One way to build a Zenoh config for every stage: a file, endpoints, scouting, `KEY:VALUE` overrides.

Also the two checks every session passes before it opens (docs/DESIGN.md#security): a plain
(unencrypted, unauthenticated) endpoint is allowed on loopback only, unless the caller opts out
loudly; and `open_session` turns a configuration error (busy port, missing certificate) into a
one-line ValueError and an unreachable router (not up yet, link down) into a one-line Unreachable,
which `nsl` exits with as UNAVAILABLE (75) so the supervisor waits for it instead of crash-looping.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import zenoh

__all__ = ["ZenohOptions", "zenoh_config", "open_session", "security_summary", "endpoints", "is_loopback_host",
           "PLAIN_REMOTE_ENV", "Unreachable"]

log = logging.getLogger("nsl.zenoh")

# Set to 1 to allow plain tcp/udp to a non-loopback address (a lab network you trust); logged loudly.
PLAIN_REMOTE_ENV = "NSL_INSECURE_PLAIN_ZENOH"
_PLAIN = ("tcp", "udp", "ws")


@dataclass
class ZenohOptions:
    """How a stage joins the Zenoh network.

    Defaults suit the `all` profile on one machine: a peer that listens on no fixed port and
    finds its neighbours through `connect` endpoints. Multicast scouting is off by default because
    it does not work on loopback and must not leak into a real network by surprise.
    """

    mode: Literal["peer", "client", "router"] = "peer"
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    config_file: Path | None = None
    multicast_scouting: bool = False
    overrides: list[str] = field(default_factory=list)  # "key:json_value", as zenoh examples' --cfg


def zenoh_config(opts: ZenohOptions) -> zenoh.Config:
    """Build a zenoh.Config; raises ValueError naming the bad file, override or plain remote endpoint."""
    if opts.config_file is not None:
        path = Path(opts.config_file)
        if not path.is_file():
            raise ValueError(f"zenoh config file {path} does not exist")
        try:
            conf = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own ZError
            raise ValueError(f"zenoh config file {path}: {_short(exc)}") from None
        _resolve_tls_paths(conf, path.parent)
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(opts.mode))
    if opts.connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(opts.connect)))
    if opts.listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(opts.listen)))
    elif opts.mode == "peer" and opts.config_file is None:
        # Zenoh's default peer listener is tcp/[::]:0, every interface; other peers on this host
        # still find a loopback one through gossip, nothing off the host does.
        conf.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(opts.multicast_scouting)))
    for item in opts.overrides:
        key, sep, value = item.partition(":")
        if not sep:
            raise ValueError(f"zenoh override {item!r} must be KEY:VALUE (VALUE in JSON5)")
        try:
            conf.insert_json5(key, value)
        except Exception as exc:
            raise ValueError(f"zenoh override {item!r}: {_short(exc)}") from None
    _check_plain_endpoints(conf)
    return conf


_TLS_FILES = ("root_ca_certificate", "listen_certificate", "listen_private_key", "connect_certificate",
              "connect_private_key")


def _resolve_tls_paths(conf: zenoh.Config, base: Path) -> None:
    """Relative certificate paths in a config file name files next to it (so a provisioned
    directory works wherever it is copied); Zenoh itself would resolve them against the cwd."""
    tls = _json(conf, "transport/link/tls") or {}
    for key in _TLS_FILES:
        value = tls.get(key)
        if isinstance(value, str) and value and not Path(value).expanduser().is_absolute():
            target = base / value
            if not target.is_file():
                raise ValueError(f"zenoh config {base}: transport.link.tls.{key} names {target}, which does not exist")
            conf.insert_json5(f"transport/link/tls/{key}", json.dumps(str(target.resolve())))


def endpoints(conf: zenoh.Config, which: str) -> list[str]:
    """The `which` ("listen" or "connect") endpoints of `conf` for its mode."""
    value = _json(conf, f"{which}/endpoints")
    if isinstance(value, dict):  # per-mode form {router: [...], peer: [...], client: [...]}
        value = value.get(_json(conf, "mode") or "peer")
    return [str(e) for e in (value or [])]


def _host(endpoint: str) -> tuple[str, str]:
    """`proto/host:port#meta` -> (proto, host)."""
    proto, _, rest = endpoint.partition("/")
    rest = rest.split("#", 1)[0].split("?", 1)[0]
    host = rest.rsplit(":", 1)[0].strip("[]")
    return proto.lower(), host


def is_loopback_host(host: str) -> bool:
    """True for `localhost` and loopback IP literals (127.0.0.0/8, ::1); False for "" (every interface)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _check_plain_endpoints(conf: zenoh.Config) -> None:
    plain = [e for which in ("listen", "connect") for e in endpoints(conf, which)
             if _host(e)[0] in _PLAIN and not is_loopback_host(_host(e)[1])]
    if not plain:
        return
    if os.environ.get(PLAIN_REMOTE_ENV) == "1":
        log.warning("INSECURE: plain Zenoh (no TLS, no authentication, no access control) on %s because %s=1; "
                    "anyone on that network can read and inject nsl/** data", ", ".join(plain), PLAIN_REMOTE_ENV)
        return
    raise ValueError(f"plain Zenoh endpoint {', '.join(plain)} leaves this machine: use tls/ with the files of "
                     f"`nsl secure provision` (--zenoh-config), or set {PLAIN_REMOTE_ENV}=1 to accept the risk")


def security_summary(conf: zenoh.Config) -> str:
    """One line for the log: how this session's links are protected."""
    eps = endpoints(conf, "listen") + endpoints(conf, "connect")
    tls = _json(conf, "transport/link/tls") or {}
    acl = _json(conf, "access_control") or {}
    protos = sorted({_host(e)[0] for e in eps})
    if eps and all(p in ("tls", "quic") for p in protos):
        auth = "mutual TLS" if tls.get("enable_mtls") else "TLS, server authenticated only"
        return auth + (", access control on" if acl.get("enabled") else "")
    if all(is_loopback_host(_host(e)[1]) for e in eps):
        return "plain tcp on loopback: no encryption, authentication or access control (local use only)"
    return "plain tcp beyond loopback: INSECURE (no encryption, authentication or access control)"


def _json(conf: zenoh.Config, key: str):
    try:
        return json.loads(conf.get_json(key))
    except Exception:
        return None


_CONFIG_ERRORS = ("address already in use", "cannot assign requested address", "missing tls", "certificate",
                  "private key", "no such file", "permission denied", "invalid", "access_control")


class Unreachable(RuntimeError):
    """None of a session's connect endpoints answered (the router is not up yet, or the link is
    down): unlike a configuration error, trying again later can succeed."""


def open_session(conf: zenoh.Config) -> zenoh.Session:
    """`zenoh.open`, with a configuration error (a port in use, a missing or bad certificate, a bad
    access-control list) raised as a one-line ValueError: retrying cannot fix those, so a supervisor
    must not restart on them. Endpoints that do not answer raise a one-line Unreachable. Anything
    else is re-raised unchanged."""
    try:
        return zenoh.open(conf)
    except Exception as exc:
        text = _short(exc)
        if any(s in text.lower() for s in _CONFIG_ERRORS):
            raise ValueError(f"zenoh: {text}") from None
        if "unable to connect" in text.lower():
            eps = ", ".join(endpoints(conf, "connect")) or "its connect endpoints"
            raise Unreachable(f"zenoh: cannot reach {eps} (not up yet, or the link is down)") from None
        raise


def _short(exc: BaseException) -> str:
    """Zenoh's messages without the Rust source locations (` at /root/.cargo/...rs:61.`)."""
    text = re.sub(r"\s*at \S+\.rs:\d+\.?", "", str(exc)).replace("[", "").replace("]", "")
    return " ".join(text.split()).rstrip(". ") or type(exc).__name__
