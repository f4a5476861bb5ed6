"""How far the web viewer runs behind live: the ground station serves a pipeline at its frame rate,
headless Chromium shows it, and every `--every` s the viewer's own store is read back.

    .venv/bin/python -m tests.groundstation.measure_latency --minutes 3 [--max-rate 2 --thumbnail 320 | --unbounded]

A "vehicle" publishes one real pipeline frame (a simulated scenario through the in-process
pipeline: camera frame, labels, graph, assessment, proposal, at 480 x 640 px) over loopback Zenoh at
`--fps`, each time as a new frame (new id, stamps of now); the ground station (`--raw`: every
stream) logs it to Rerun and serves the web viewer. The probe asks the page for the recording it
has ingested (`WebHandle.save_recording()`), and the latency is the wall time at the probe's start minus
the newest row in it (a row id's first 8 bytes are its creation time, ns). Prints one line per
probe and a JSON summary (`--json`).
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import io
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

_SAVE_JS = """(() => { const b = window._handle ? window._handle.save_recording() : null;
  if (!b) return ''; let s = ''; const n = 0x8000;
  for (let i = 0; i < b.length; i += n) s += String.fromCharCode.apply(null, b.subarray(i, i + n));
  return btoa(s); })()"""


def newest_row_ns(rrd: bytes) -> tuple[int, int]:
    """(newest row's creation time in ns, rows) of an .rrd's chunks (0, 0 for none)."""
    from rerun.chunk import RrdReader

    with tempfile.NamedTemporaryFile(suffix=".rrd") as f:
        f.write(rrd)
        f.flush()
        newest, rows = 0, 0
        for chunk in RrdReader(f.name).stream().collect().stream():
            ids = chunk.to_record_batch().column("rerun.controls.RowId").to_pylist()
            rows += len(ids)
            newest = max([newest, *(int.from_bytes(v[:8], "big") for v in ids)])
        return newest, rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=3.0)
    ap.add_argument("--fps", type=float, default=5.0, help="frames a second the vehicle publishes")
    ap.add_argument("--max-rate", type=float, default=2.0, help="the ground station's --max-rate")
    ap.add_argument("--thumbnail", type=int, default=320, help="the ground station's --thumbnail (0: full size)")
    ap.add_argument("--unbounded", action="store_true", help="no rate bound, full-size images (the old view)")
    ap.add_argument("--every", type=float, default=20.0, help="seconds between probes")
    ap.add_argument("--scenario", default="sil:12")
    ap.add_argument("--size", default="1600x1000", help="browser window W x H (CSS px)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--save", type=Path, default=None, help="no browser: record to this .rrd and report what a "
                    "viewer would have to ingest (rows and bytes a second)")
    ap.add_argument("--shots", type=Path, default=None, help="also save a screenshot per probe here (the viewer's "
                    "top bar shows its own latency estimate)")
    args = ap.parse_args(argv)

    from nsl_groundstation.app import GroundConfig
    from nsl_groundstation.app import main as ground_main
    from nsl_groundstation.recorder import Outputs
    from nsl_groundstation.translate import TranslateConfig
    from nsl_runtime import ZenohOptions
    from rich.console import Console

    from .chromium import Browser
    from .conftest import free_port
    from .make_screenshot import frame_messages
    from .test_app import Vehicle
    from .webview import viewer_url

    suite, index = args.scenario.split(":")
    frame = [m for m in frame_messages(suite, int(index)) if m.SCHEMA != "nsl.ranker.why"]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    grpc_port, web_port = free_port(), free_port()
    max_rate = None if args.unbounded else args.max_rate
    thumb = None if args.unbounded or not args.thumbnail else args.thumbnail
    outputs = Outputs(save=args.save) if args.save else Outputs(serve=True, grpc_port=grpc_port, web_port=web_port)
    cfg = GroundConfig(vehicle="uav0", raw=True, outputs=outputs,
                       max_rate_hz=max_rate, why_period_s=None, translate=TranslateConfig(thumbnail_width=thumb))
    stop, ready = threading.Event(), threading.Event()
    out: dict = {}
    console = Console(file=io.StringIO())
    ground = threading.Thread(target=lambda: out.setdefault("stats", ground_main(
        cfg, ZenohOptions(listen=[endpoint]), stop, console=console, ready=ready)), daemon=True)
    ground.start()
    if not ready.wait(20):
        raise SystemExit("ground station did not come up")
    vehicle = Vehicle(endpoint)
    published = [0]

    def publish() -> None:
        period, t_next, fid = 1.0 / args.fps, time.monotonic(), 1000
        while not stop.is_set():
            now_ns = time.time_ns()
            for m in frame:
                vehicle.publish(dataclasses.replace(m, frame_id=fid, stamp_ns=now_ns, produced_ns=time.time_ns()))
            published[0] += 1
            fid += 1
            t_next += period
            stop.wait(max(0.0, t_next - time.monotonic()))

    pub = threading.Thread(target=publish, daemon=True)
    probes = []
    t0 = time.monotonic()
    if args.save is not None:
        pub.start()
        time.sleep(args.minutes * 60.0)
        stop.set()
        pub.join(10)
        vehicle.close()
        ground.join(30)
        _, rows = newest_row_ns(args.save.read_bytes())
        secs = args.minutes * 60.0
        stats = out.get("stats")
        doc = {"config": {"fps": args.fps, "max_rate_hz": max_rate, "thumbnail_px": thumb, "seconds": secs},
               "published_frames": published[0], "rows": rows, "rows_per_s": round(rows / secs, 1),
               "bytes": args.save.stat().st_size, "kB_per_s": round(args.save.stat().st_size / secs / 1024, 1),
               "MB_per_10_min": round(args.save.stat().st_size / secs * 600 / 2**20, 1),
               "thinned": dict(stats.thinned) if stats else None, "inbox_dropped": stats.dropped if stats else None}
        print(json.dumps(doc))
        if args.json is not None:
            args.json.write_text(json.dumps(doc, indent=1))
        return 0
    try:
        with Browser(size=tuple(int(x) for x in args.size.split("x"))) as browser:
            browser.goto(viewer_url(web_port, grpc_port))
            pub.start()
            end = t0 + args.minutes * 60.0
            while time.monotonic() < end:
                time.sleep(args.every)
                # The page's store is read as the call starts (its one JS thread then saves it, ingesting
                # nothing meanwhile): latency counts to the start, and the stall it causes shows up in
                # the next probe.
                probe_ns = time.time_ns()
                r = browser.page("Runtime.evaluate", {"expression": _SAVE_JS, "returnByValue": True}, timeout=120.0)
                probe_s = (time.time_ns() - probe_ns) / 1e9
                if args.shots is not None:
                    args.shots.mkdir(parents=True, exist_ok=True)
                    wall = time.strftime("%H%M%S", time.gmtime(probe_ns / 1e9))
                    browser.screenshot(args.shots / f"t{time.monotonic() - t0:06.1f}_utc{wall}.png")
                text = r.get("result", {}).get("value") or ""
                try:
                    data = base64.b64decode(text + "=" * (-len(text) % 4))
                    newest, rows = newest_row_ns(data) if data else (0, 0)
                except (ValueError, RuntimeError) as exc:  # a store caught mid-write: say so, probe again
                    print(json.dumps({"t_s": round(time.monotonic() - t0, 1), "error": str(exc)[:200],
                                      "chars": len(text)}), flush=True)
                    continue
                lat = (probe_ns - newest) / 1e9 if newest else None
                p = {"t_s": round(time.monotonic() - t0, 1), "latency_s": None if lat is None else round(lat, 2),
                     "viewer_rrd_mb": round(len(data) / 2**20, 1), "rows": rows, "published_frames": published[0],
                     "probe_s": round(probe_s, 2)}
                probes.append(p)
                print(json.dumps(p), flush=True)
    finally:
        stop.set()
        pub.join(10)
        vehicle.close()
        ground.join(30)
    stats = out.get("stats")
    summary = {"config": {"fps": args.fps, "max_rate_hz": max_rate, "thumbnail_px": thumb, "minutes": args.minutes},
               "probes": probes, "thinned": dict(stats.thinned) if stats else None,
               "received": sum(stats.received.values()) if stats else None}
    print(json.dumps({k: v for k, v in summary.items() if k != "probes"}), file=sys.stderr)
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
