"""The autopilot's side of the fault matrix, run inside the vehicle namespace (tests/faults/matrix.py).

A pymavlink endpoint holding the signing key plays the autopilot on the gateway's UDP port (signed
HEARTBEATs back, every LANDING_TARGET logged with its arrival time and bearing), and a Zenoh
client with the gateway's identity logs every proposal (produced stamp, bearing). One JSON line
per event on stdout: {"t": arrival s (time.time), "kind": "target"|"proposal", ...}.
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import threading
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True, help="UDP port the gateway sends to (udpout)")
    ap.add_argument("--key", type=Path, required=True, help="MAVLink signing key file")
    ap.add_argument("--zenoh-config", type=Path, required=True, help="identity used to read proposals")
    ap.add_argument("--connect", required=True, help="router endpoint")
    ap.add_argument("--vehicle", default="uav0")
    args = ap.parse_args()

    from nsl_gateway.link import read_signing_key
    from nsl_runtime.zconfig import ZenohOptions, open_session, zenoh_config
    from nsl_schemas import Keys, decode
    from pymavlink.dialects.v20 import common as mavlink2

    lock = threading.Lock()

    def emit(event: dict) -> None:
        with lock:
            sys.stdout.write(json.dumps(event) + "\n")
            sys.stdout.flush()

    keys = Keys(args.vehicle)

    def on_proposal(sample) -> None:  # noqa: ANN001
        t = time.time()
        try:
            p = decode(sample.payload.to_bytes())
        except Exception as exc:  # a probe must not die on what it observes
            emit({"t": t, "kind": "bad_proposal", "error": str(exc)[:100]})
            return
        emit({"t": t, "kind": "proposal", "produced": p.produced_ns / 1e9, "status": p.status,
              "ax": p.angle_x, "ay": p.angle_y, "frame": p.frame_id})

    conf = zenoh_config(ZenohOptions(mode="client", connect=[args.connect], config_file=args.zenoh_config))
    while True:  # the router may not be up yet
        try:
            session = open_session(conf)
            break
        except Exception:
            time.sleep(0.5)
    session.declare_subscriber(keys.proposal, on_proposal)

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", args.port))
    sock.settimeout(0.1)
    dest: list = [None]

    class _Out:
        def write(self, buf: bytes) -> None:
            if dest[0] is not None:
                sock.sendto(bytes(buf), dest[0])

    mav = mavlink2.MAVLink(_Out(), srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    mav.signing.secret_key = read_signing_key(args.key)
    mav.signing.sign_outgoing = True
    mav.signing.link_id = 1
    mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
    last_hb = 0.0
    emit({"t": time.time(), "kind": "probe_up"})
    while True:
        try:
            data, addr = sock.recvfrom(65536)
        except TimeoutError:
            data, addr = b"", None
        now = time.time()
        if addr is not None:
            dest[0] = addr
            for m in mav.parse_buffer(data) or []:
                if m.get_type() == "LANDING_TARGET":
                    emit({"t": now, "kind": "target", "ax": m.angle_x, "ay": m.angle_y, "signed": bool(m._signed)})
        if dest[0] is not None and now - last_hb > 0.5:
            mav.heartbeat_send(2, 12, 0, 0, 4, 3)  # a PX4 quadrotor
            last_hb = now


if __name__ == "__main__":
    main()
