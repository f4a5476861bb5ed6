"""Whether the gateway's MAVLink link is signed: on whenever a key is given, required beyond loopback.

A key file is given (`nsl secure provision` writes one, and the edge profile passes it): every
message sent is signed and unsigned or wrongly signed messages from the autopilot are refused.
No key on a serial line or a network address other than loopback: a configuration error, unless
the operator opts out with the explicit insecure switch, which is logged as an error-level warning
on every start. No key on loopback (SITL on this machine): unsigned, with a warning. See
docs/SECURITY.md and docs/AUTOPILOTS.md#signing.
"""

from __future__ import annotations

import logging
import os
import stat
from dataclasses import dataclass
from pathlib import Path

from nsl_runtime.zconfig import is_loopback_host

from .link import SigningKeyError, parse_mavlink_url, read_signing_key

__all__ = ["SigningPolicy", "signing_policy"]

log = logging.getLogger("nsl.gateway.signing")


@dataclass(frozen=True)
class SigningPolicy:
    """`key` (32 bytes, or None for unsigned) and the one line that says why."""

    key: bytes | None
    note: str


def _loopback(url: str) -> bool:
    device, baud = parse_mavlink_url(url)
    if baud is not None:  # a serial line reaches a real autopilot
        return False
    return is_loopback_host(device.split(":")[1])  # "" (udpin::14550) binds every interface


def signing_policy(mavlink: str, key_file: Path | None, insecure: bool) -> SigningPolicy:
    """Decides signing for the link `mavlink` (a pymavlink URL, already validated).

    Raises ValueError with one line for a contradiction (a key and the insecure switch), an
    unreadable key, or a link that leaves the machine with neither a key nor the insecure switch.
    """
    if key_file is not None and insecure:
        raise ValueError("--signing-key and --insecure-no-signing contradict each other; pick one")
    if key_file is not None:
        try:
            key = read_signing_key(key_file)
        except SigningKeyError as exc:
            raise ValueError(f"--signing-key: {exc}") from None
        mode = os.stat(key_file).st_mode
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            log.warning("signing key %s is readable by others (mode %o); chmod 600 it", key_file, mode & 0o777)
        note = f"MAVLink 2 signing on (key {key_file}): everything sent is signed, unsigned input refused"
        log.info("%s", note)
        return SigningPolicy(key, note)
    if insecure:
        note = (f"INSECURE: MAVLink signing OFF on {mavlink} (--insecure-no-signing): anything that can write to "
                "this link can command the autopilot, and anything can inject LANDING_TARGETs in its name")
        log.error("%s", note)
        return SigningPolicy(None, note)
    if not _loopback(mavlink):
        raise ValueError(f"--mavlink {mavlink} leaves this machine and no --signing-key was given: pass the key of "
                         "`nsl secure provision` (vehicle/mavlink.key), or --insecure-no-signing to accept the risk")
    note = f"MAVLink signing off on loopback {mavlink} (no --signing-key): for a simulator on this machine only"
    log.warning("%s", note)
    return SigningPolicy(None, note)
