"""The web viewer as an operator sees it: the real ground station serves a frame over loopback Zenoh
to Rerun's web viewer, headless Chromium renders it, and the picture is checked: not blank, the
legend's verdict colours present, the chosen site's colour where the camera and the graph are.

Needs Debian's `chromium` (`apt-get install -y chromium`); skipped with that reason without it.
"""

from __future__ import annotations

import io
import os
import threading
from pathlib import Path

import pytest
import zenoh
from nsl_groundstation import translate as tr
from nsl_groundstation.app import GroundConfig, main
from nsl_groundstation.recorder import Outputs
from nsl_runtime import ZenohOptions
from nsl_schemas import Keys, encode
from rich.console import Console

from .chromium import APT_LINE, Browser, find_chromium
from .conftest import free_port
from .scene import GRASS, frame_messages, side_messages, why_answer
from .test_app import Vehicle, _wait
from .webview import viewer_url, wait_for_colours

pytestmark = pytest.mark.skipif(find_chromium() is None,
                                reason=f"no chromium on PATH: the web viewer test needs Debian's chromium ({APT_LINE})")

def serve_why(vehicle_side: Vehicle, vehicle: str, frame_id: int) -> list[str]:
    """A why queryable on the vehicle's session (as the ranker declares it); returns the questions asked."""
    asked: list[str] = []

    def on_query(query: zenoh.Query) -> None:
        params = dict(p.split("=", 1) for p in str(query.selector.parameters).split(";") if "=" in p)
        asked.append(f"{params.get('question')} {params.get('region')}")
        answer = why_answer(vehicle, frame_id, int(params["region"]), params.get("question", "why"))
        query.reply(Keys(vehicle).why, encode(answer))

    vehicle_side.queryables.append(vehicle_side.session.declare_queryable(Keys(vehicle).why, on_query))
    return asked


@pytest.fixture
def served(endpoint, tmp_path):
    """The ground station serving one frame of the scene (with the ranker's why answers) to the web viewer."""
    grpc_port, web_port = free_port(), free_port()
    cfg = GroundConfig(vehicle="uav0", raw=True, outputs=Outputs(serve=True, grpc_port=grpc_port, web_port=web_port),
                       max_rate_hz=2.0, health_period_s=0.5, why_period_s=0.2)
    stop, ready = threading.Event(), threading.Event()
    result: dict = {}
    thread = threading.Thread(target=lambda: result.setdefault("stats", main(
        cfg, ZenohOptions(listen=[endpoint]), stop, console=Console(file=io.StringIO()), ready=ready)), daemon=True)
    thread.start()
    assert ready.wait(15), "ground station did not come up"
    vehicle = Vehicle(endpoint)
    try:
        asked = serve_why(vehicle, "uav0", 1)
        for msg in side_messages("uav0")[:-1]:
            vehicle.publish(msg)
        for msg in frame_messages(1, "uav0"):
            vehicle.publish(msg)
        assert _wait(lambda: len(asked) >= 1), "the ground station never asked the ranker why"
        vehicle.publish(frame_messages(1, "uav0")[-1])  # the proposal again: its why document now has the answer
        yield viewer_url(web_port, grpc_port), asked
    finally:
        vehicle.close()
        stop.set()
        thread.join(30)
    assert "stats" in result and result["stats"].render_errors == 0


def test_web_viewer_shows_the_verdict_colours_of_the_legend(served, tmp_path):
    url, asked = served
    assert f"why {GRASS}" in asked
    shot = Path(os.environ.get("NSL_WEBVIEW_SHOT", tmp_path / "webview.png"))
    want = {"chosen": (tr.CHOSEN_RGB, 200), "hazard": (tr.HAZARD_RGB, 100), "runner-up": (tr.RUNNER_UP_RGB, 20),
            "rejected": (tr.REJECTED_RGB, 20)}
    with Browser(size=(1600, 1000)) as browser:
        rgb, counts = wait_for_colours(browser, url, want, save=shot)
    assert rgb.std() > 10, f"the screenshot is blank (pixel std {rgb.std():.1f}); see {shot}"
    for name, (_, least) in want.items():
        assert counts[name] >= least, f"{name}: {counts[name]} px of its legend colour, want >= {least}: {counts}; see {shot}"
    # The chosen site's colour is on the camera (left half of the page) and on the graph (middle third).
    from .webview import colour_pixels

    w = rgb.shape[1]
    left, middle = rgb[:, : w // 2], rgb[:, w // 3: 2 * w // 3]
    assert colour_pixels(left, tr.CHOSEN_RGB) > 50 and colour_pixels(middle, tr.CHOSEN_RGB) > 50, counts
