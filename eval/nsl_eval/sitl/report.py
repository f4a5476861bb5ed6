"""What a closed-loop flight leaves: the dataflash log's precision-landing check, the track plot, the suite table.

The log check reads ArduPilot's `PL` messages (25 Hz, AC_PrecLand::Write_Precland): `LastMeasMS`
is the time of the last line of sight its estimator took, so its distinct values are the
measurements and their spacing is the rate that reached the estimator: the gateway's target
rate (100 ms at 10 Hz) when every re-projected repeat counts, the pipeline's proposal rate
when repeats are dropped as duplicates (the finding of issue 23).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["precland_log", "plot_flight", "summarize", "table", "percentile"]


def percentile(values: Sequence[float], q: float) -> float | None:
    """The q-th percentile (linear) of the finite values, None when there are none."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return float(np.percentile(v, q)) if v else None


def precland_log(path: str | Path, land_after_s: float | None = None) -> dict[str, Any]:
    """Precision-landing facts from a dataflash `.BIN` log (pymavlink's DFReader).

    Returns {"pl_messages", "measurements" (distinct LastMeasMS > 0), "interval_ms" (median and
    p90 between successive measurements), "measurement_rate_hz", "acquired_fraction_in_land"
    (PL rows with TAcq = 1 after the switch to LAND), "measurements_in_land", "land_at_s"}; times
    since the autopilot booted (TimeUS, as LastMeasMS counts). land_after_s: count from here instead of the LAND MODE message.
    """
    from pymavlink import DFReader

    log = DFReader.DFReader_binary(str(path), zero_time_base=False)
    rows: list[tuple[float, int, int]] = []
    land_at = land_after_s
    while True:
        m = log.recv_match(type=["PL", "MODE"])
        if m is None:
            break
        t = float(m.TimeUS) / 1e6
        if m.get_type() == "MODE":
            if int(getattr(m, "ModeNum", -1)) == 9 and land_at is None:
                land_at = t
            continue
        rows.append((t, int(m.TAcq), int(m.LastMeasMS)))
    meas = sorted({r[2] for r in rows if r[2] > 0})
    gaps = np.diff(meas) if len(meas) > 1 else np.array([])
    in_land = [r for r in rows if land_at is not None and r[0] >= land_at]
    land_ms = None if land_at is None else land_at * 1e3
    med = float(np.median(gaps)) if gaps.size else None
    return {
        "pl_messages": len(rows),
        "measurements": len(meas),
        "interval_ms": {"median": med, "p90": float(np.percentile(gaps, 90)) if gaps.size else None},
        "measurement_rate_hz": round(1e3 / med, 2) if med else None,
        "land_at_s": None if land_at is None else round(land_at, 2),
        "measurements_in_land": None if land_ms is None else sum(1 for x in meas if x >= land_ms),
        "acquired_fraction_in_land": round(sum(r[1] for r in in_land) / len(in_land), 3) if in_land else None,
    }


def plot_flight(result: dict[str, Any], view: Any, world: Any, track: list[tuple[float, float, float, float]],
                proposals: list[dict[str, Any]], path: str | Path) -> None:
    """PNG: the track over a nadir view of the scene (north up) and the height over time.

    track: (t s, north, east, down) m from the vehicle link; proposals: the camera loop's records.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from nsl_sim import Pose
    from nsl_sim.camera import project

    ax_w, ay_w, alt = result["approach_world_m"]
    top = Pose(float(ax_w), float(ay_w), float(max(alt, 15.0)), 0.0, 0.0, 0.0)
    bg = view.frame(top, 0.0)
    k = bg.intrinsics
    tr = np.array([world.world_from_ned(n, e, d) for _, n, e, d in track]) if track else np.zeros((0, 3))

    def px(points_xy: np.ndarray) -> np.ndarray:
        pts = np.column_stack([points_xy[:, 0], points_xy[:, 1], np.zeros(len(points_xy))])
        return project(k, top, pts) if len(pts) else np.zeros((0, 2))

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 5.2), gridspec_kw={"width_ratios": [1.35, 1]})
    a.imshow(bg.rgb)
    if len(tr):
        uv = px(tr[:, :2])
        a.plot(uv[:, 0], uv[:, 1], "-", color="cyan", lw=1.2, label="track")
    pts = np.array([p["point_world_m"] for p in proposals if "point_world_m" in p])
    if len(pts):
        uv = px(pts)
        a.scatter(uv[:, 0], uv[:, 1], s=8, color="yellow", alpha=0.6, label="proposed points")
    last = result.get("last_proposal")
    if last:
        uv = px(np.array([last["point_world_m"]]))
        a.scatter(uv[:, 0], uv[:, 1], marker="*", s=180, color="orange", edgecolor="k", label="last proposal")
    if result.get("target_world_m"):
        uv = px(np.array([result["target_world_m"]]))
        a.scatter(uv[:, 0], uv[:, 1], marker="P", s=150, color="magenta", edgecolor="k",
                  label="gateway's target at touchdown")
    td = np.array([result["touchdown_world_m"]])
    uv = px(td)
    a.scatter(uv[:, 0], uv[:, 1], marker="X", s=120, color="lime" if result["safe"] else "red", edgecolor="k",
              label=f"touchdown ({'safe' if result['safe'] else 'NOT safe'})")
    ring = td[0] + 2.0 * np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 60)), np.sin(np.linspace(0, 2 * np.pi, 60))])
    uvr = px(ring)
    a.plot(uvr[:, 0], uvr[:, 1], "--", color="white", lw=0.8)
    a.set_xlim(0, k.width)
    a.set_ylim(k.height, 0)
    a.set_title(f"{result['suite']}:{result['scenario']} {result['family']}, north up; 2 m ring at touchdown")
    a.legend(loc="lower left", fontsize=7)
    a.set_xticks([])
    a.set_yticks([])
    if track:
        t = np.array([r[0] for r in track])  # s since the harness's link opened, as `times_s` counts
        b.plot(t, -np.array([r[3] for r in track]), color="tab:blue", label="height (m)")
        if len(tr) and last:
            lx, ly = last["point_world_m"]
            b.plot(t, np.hypot(tr[:, 0] - lx, tr[:, 1] - ly), color="tab:orange",
                   label="horizontal distance to last proposal (m)")
        land = result.get("times_s", {}).get("land_s")
        if land is not None:
            b.axvline(land, color="k", ls=":", label="LAND")
    err, tgt = result.get("error_to_proposal_m"), result.get("error_to_target_m")
    b.set_title(f"error to target {tgt if tgt is not None else '-'} m (to last proposal "
                f"{err if err is not None else '-'} m), time to land {result['time_to_land_s']} s")
    b.set_xlabel("s since the harness connected to SITL")
    b.legend(fontsize=7)
    b.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(str(path), dpi=110)
    plt.close(fig)


def summarize(flights: list[dict[str, Any]]) -> dict[str, Any]:
    """The suite document: `flights` as given and the closed-loop table's numbers over those that flew.

    safe: touchdowns in the safe zone; violations: flights that touched down outside it where the
    open-loop SIL of the same scenario and run was safe; error_to_proposal_m and time_to_land_s:
    median and p95; pl_interval_ms: median over flights of each log's median measurement spacing.
    """
    flown = [f for f in flights if "error" not in f]
    errs = [f["error_to_proposal_m"] for f in flown if f.get("error_to_proposal_m") is not None]
    tgts = [f["error_to_target_m"] for f in flown if f.get("error_to_target_m") is not None]
    ttl = [f["time_to_land_s"] for f in flown]
    pl = [f["log"]["interval_ms"]["median"] for f in flown
          if isinstance(f.get("log"), dict) and f["log"].get("interval_ms", {}).get("median") is not None]
    violations = [f["scenario"] for f in flown if f.get("open_loop_safe") and not f["safe"]]
    # touchdowns the approach's final frame does not show, judged on a nadir view above them (`touchdown_safe`)
    nadir = [f["scenario"] for f in flown if f.get("safe_judged_on") == "nadir view"]
    # the same question at the touchdown's own time (moving agents where they are then)
    then = [f for f in flown if f.get("safe_at_touchdown") is not None]
    violations_then = [f["scenario"] for f in then if f.get("open_loop_safe") and not f["safe_at_touchdown"]]

    def rnd(v: float | None) -> float | None:
        return None if v is None else round(v, 3)

    return {
        "flights": flights,
        "summary": {
            "flights": len(flights),
            "flown": len(flown),
            "failed": [{"scenario": f["scenario"], "error": f["error"]} for f in flights if "error" in f],
            "safe": sum(1 for f in flown if f["safe"]),
            "open_loop_safe": sum(1 for f in flown if f.get("open_loop_safe")),
            "violations": violations,
            "judged_on_nadir_view": nadir,
            "safe_at_touchdown": sum(1 for f in then if f["safe_at_touchdown"]),
            "violations_at_touchdown": violations_then,
            "error_to_proposal_m": {"median": rnd(percentile(errs, 50)), "p95": rnd(percentile(errs, 95)),
                                    "n": len(errs)},
            "error_to_target_m": {"median": rnd(percentile(tgts, 50)), "p95": rnd(percentile(tgts, 95)),
                                  "n": len(tgts)},
            "time_to_land_s": {"median": rnd(percentile(ttl, 50)), "p95": rnd(percentile(ttl, 95))},
            "pl_interval_ms": {"median": rnd(percentile(pl, 50)), "max": rnd(max(pl) if pl else None)},
        },
    }


def table(doc: dict[str, Any]) -> str:
    """The suite as text: one line per flight, then the summary line."""
    lines = [f"{'scenario':>8} {'family':<12} {'safe':>5} {'open':>5} {'err m':>7} {'tgt m':>7} {'land s':>7} "
             f"{'targets':>7} {'PL meas':>7} {'PL ms':>6} {'then':>5}"]
    for f in doc["flights"]:
        if "error" in f:
            lines.append(f"{f['scenario']:>8} failed: {f['error']}")
            continue
        log = f.get("log") or {}
        iv = (log.get("interval_ms") or {}).get("median")
        err, tgt = f.get("error_to_proposal_m"), f.get("error_to_target_m")
        safe = ("yes" if f["safe"] else "NO") + ("*" if f.get("safe_judged_on") == "nadir view" else "")
        lines.append(f"{f['scenario']:>8} {f['family']:<12} {safe:>5} "
                     f"{({True: 'yes', False: 'no', None: '-'}[f.get('open_loop_safe')]):>5} "
                     f"{('-' if err is None else f'{err:.2f}'):>7} {('-' if tgt is None else f'{tgt:.2f}'):>7} "
                     f"{f['time_to_land_s']:>7.1f} "
                     f"{f['gateway']['targets_sent']:>7} {log.get('measurements', '-'):>7} "
                     f"{('-' if iv is None else f'{iv:.0f}'):>6} "
                     f"{({True: 'yes', False: 'NO', None: '-'}[f.get('safe_at_touchdown')]):>5}")
    s = doc["summary"]
    e, t, g = s["error_to_proposal_m"], s["time_to_land_s"], s.get("error_to_target_m") or {}
    lines.append(f"safe {s['safe']}/{s['flown']} flown ({s['flights']} asked; open-loop safe {s['open_loop_safe']}); "
                 f"outside the safe zone where open loop was safe: {s['violations'] or 'none'}; error to the gateway's "
                 f"target median {g.get('median')} m, p95 {g.get('p95')} m; to the last proposal "
                 f"median {e['median']} m, p95 {e['p95']} m; time to land median {t['median']} s, p95 {t['p95']} s; "
                 f"PL measurement spacing median {s['pl_interval_ms']['median']} ms; at the touchdown's own time "
                 f"(then): safe {s.get('safe_at_touchdown', '-')}, outside where open loop was safe: "
                 f"{s.get('violations_at_touchdown') or 'none'}"
                 + ("; *: outside the final frame's view, judged on a nadir view above the touchdown"
                    if s.get("judged_on_nadir_view") else ""))
    return "\n".join(lines)
