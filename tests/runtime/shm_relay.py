"""A one-stage host in its own process for test_shm.py: CameraFrame on the frame key -> the same
frame (frame_id + 1) on the labels key, published by `StageContext.publish`, i.e. from the
process's shared-memory pool where it has one.

usage: shm_relay.py [--client] ENDPOINT [KEY:VALUE ...]  (a client of a router at ENDPOINT, else a
peer; Zenoh overrides). Runs until SIGTERM, then prints
the pool's counters as one JSON line: {"shared": n, "plain": n, "full": n, "enabled": bool}.
"""

from __future__ import annotations

import dataclasses
import json
import sys

from nsl_runtime import Stage, ZenohOptions
from nsl_runtime import shm as shm_mod
from nsl_runtime.stage import stop_on_signals
from nsl_runtime.stagehost import run_host
from nsl_schemas import CameraFrame, Keys


def main(argv: list[str]) -> None:
    pools: list[shm_mod.ShmPool] = []
    made = shm_mod.ShmPool.for_config

    def keep(conf):  # the pool run_host makes, to report its counters
        pools.append(made(conf))
        return pools[-1]

    shm_mod.ShmPool.for_config = keep  # type: ignore[method-assign]
    keys = Keys("uav0")

    def relay(frame: CameraFrame, _ctx) -> CameraFrame:
        return dataclasses.replace(frame, frame_id=frame.frame_id + 1)

    stage = Stage("relay", keys.frame, keys.labels, (CameraFrame,), relay)
    mode = "client" if argv[:1] == ["--client"] else "peer"
    argv = argv[1:] if mode == "client" else argv
    with stop_on_signals() as stop:
        run_host([stage], "uav0", ZenohOptions(mode=mode, connect=[argv[0]], overrides=argv[1:]), stop)
    pool = pools[0]
    print(json.dumps({"shared": pool.shared, "plain": pool.plain, "full": pool.full, "enabled": pool.enabled}), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
