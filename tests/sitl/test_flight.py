"""One short closed-loop flight with ArduCopter SITL, when a binary is found (skipped otherwise).

The binary: $NSL_SITL_BINARY, else the default path of `nsl_eval.sitl.process` (ArduPilot's
build output at /work/sitl/ardupilot). Checks issue 23's "done when" on one scenario: the copter
lands on the point the gateway steers it to, and ArduPilot's dataflash log shows the gateway's
repeats reaching its estimator at the gateway's rate, not at the proposal rate.
"""

from __future__ import annotations

import pytest
from nsl_eval.sitl import FlightConfig, SitlError, find_binary, fly


def _binary() -> str:
    try:
        return str(find_binary())
    except SitlError as exc:
        pytest.skip(f"no ArduCopter SITL binary: {exc}")


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_short_closed_loop_flight_lands_on_the_proposal(tmp_path) -> None:
    binary = _binary()
    # ground-truth perception and small frames keep the pipeline well inside the proposal validity
    # on a loaded machine; the gateway, ArduPilot and the flight are the real ones
    cfg = FlightConfig(index=7, binary=binary, perception="gt", size=(240, 320), settle_s=2.0, min_proposals=3,
                       validity_s=2.0, plot=str(tmp_path / "track.png"), keep_dir=str(tmp_path / "sitl"))
    r = fly(cfg)
    assert r["gateway"]["error"] is None and r["pipeline"]["error"] is None
    assert r["gateway"]["autopilot"] == "ardupilot" and r["gateway"]["targets_sent"] > 50
    # Whether this one touchdown is safe is not asserted: one flight on a loaded machine is not a
    # rate (issue 23; the suite's table in docs/RESULTS.md is that figure). This flight checks the
    # loop itself: the autopilot lands where the gateway steers it, at the gateway's rate, on a site
    # the ranker holds. The error to the point steered to at touchdown is bounded by the 2 m disk's
    # scale here; the suite's median (docs/RESULTS.md) is the precision figure.
    assert r["error_to_target_m"] is not None and r["error_to_target_m"] < 2.0, r["error_to_target_m"]
    # the ranker held its site through the descent in a good share of the frames after LAND
    land = r["times_s"]["land_s"] - r["times_s"]["approach_start_s"]
    after = [p for p in r["proposals"] if p["t_s"] >= land and p["status"] == "ok"]
    assert after and sum(p["held"] for p in after) >= 0.3 * len(after), [(p["t_s"], p["held"]) for p in after]
    log = r["log"]
    # every 10 Hz repeat is a new measurement: spacing ~100 ms, one per LANDING_TARGET sent (not one per
    # proposal: a pipeline slower than the target rate would show its own, longer spacing)
    assert log["interval_ms"]["median"] == pytest.approx(100, abs=25), log
    assert log["measurements"] >= 0.9 * r["gateway"]["targets_sent"], (log, r["gateway"]["targets_sent"])
    # PL rows go on after touchdown until the log ends, unacquired: a quiet run gave 0.70
    assert log["acquired_fraction_in_land"] > 0.5, log
    assert (tmp_path / "track.png").stat().st_size > 10_000
