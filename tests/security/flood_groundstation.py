"""RSS of a ground-station process while a peer floods distinct keys over loopback Zenoh.

    .venv/bin/python tests/security/flood_groundstation.py --keys 80000

The ground station runs in its own process (every vehicle, headless, no outputs); a peer puts one
message on each of `--keys` distinct keys: a quarter each unknown keys of uav0, frames of new
vehicle ids, health of new stage names and proposals of new vehicle ids. Prints the process's RSS
before and after each quarter. tests/groundstation/test_flood.py checks the caps themselves.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time

_GROUND = """
import io
from nsl_groundstation.app import GroundConfig, main
from nsl_runtime import ZenohOptions
from rich.console import Console
main(GroundConfig(vehicle="all", headless=True, duration_s=3600, health_period_s=3600, raw=True),
     ZenohOptions(listen=["{endpoint}"]), console=Console(file=io.StringIO()))
"""


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--keys", type=int, default=80_000)
    args = ap.parse_args(argv)
    import zenoh
    from nsl_runtime import ZenohOptions, zenoh_config
    from nsl_schemas import Health, encode

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    ground = subprocess.Popen([sys.executable, "-c", _GROUND.format(endpoint=endpoint)], stderr=subprocess.DEVNULL,
                              env=dict(os.environ))
    try:
        time.sleep(8)  # imports and the session
        health = encode(Health(vehicle="uav0", stage="ranker", received=1, processed=1, dropped=0, errors=0))
        with zenoh.open(zenoh_config(ZenohOptions(connect=[endpoint]))) as z:
            z.put("nsl/uav0/ranker/health", health)
            time.sleep(2)
            before, after = _rss_mb(ground.pid), []
            quarter = args.keys // 4
            for q in range(4):
                for i in range(q * quarter, (q + 1) * quarter):
                    kind = i % 4
                    if kind == 0:
                        z.put(f"nsl/uav0/junk/{i}", b"x")
                    elif kind == 1:
                        z.put(f"nsl/v{i}/camera/frame", b"\x00garbage")
                    elif kind == 2:
                        z.put(f"nsl/uav0/stage{i}/health", health)
                    else:
                        z.put(f"nsl/v{i}/ranker/proposal", b"\x93")
                time.sleep(3)
                after.append(_rss_mb(ground.pid))
    finally:
        ground.terminate()
        ground.wait(10)
    steps = " / ".join(f"{(q + 1) * quarter}: {m:.0f}" for q, m in enumerate(after))
    print(f"ground station RSS {before:.0f} MB before; after distinct keys {steps} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
