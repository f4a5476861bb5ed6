"""Headless Chromium driven over the DevTools protocol on a pipe (`--remote-debugging-pipe`), so
the web viewer can be rendered and screenshotted with no extra Python package.

Chromium reads NUL-terminated JSON commands on its fd 3 and writes replies and events on fd 4.
Debian's `chromium` package is enough: `apt-get install -y chromium`.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

__all__ = ["APT_LINE", "find_chromium", "Browser"]

APT_LINE = "apt-get install -y chromium"


def find_chromium() -> str | None:
    """The Chromium executable on PATH (Debian names it `chromium`), or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    return None


class Browser:
    """One headless Chromium with one page; `with Browser() as b: b.goto(url); b.screenshot(path)`.

    Software rendering (SwiftShader) so it runs without a GPU or display. `size` is the window in
    CSS px (the screenshot's size at device scale 1).
    """

    def __init__(self, executable: str | None = None, size: tuple[int, int] = (1600, 1000)) -> None:
        exe = executable or find_chromium()
        if exe is None:
            raise FileNotFoundError(f"no chromium on PATH ({APT_LINE})")
        self._profile = tempfile.TemporaryDirectory(prefix="nsl-chromium-")
        cmd_r, self._cmd_w = os.pipe()
        self._resp_r, resp_w = os.pipe()

        def child_fds() -> None:  # in the child, before exec: the protocol's fixed fd 3 / fd 4
            os.dup2(cmd_r, 3)
            os.dup2(resp_w, 4)

        args = [exe, "--headless=new", "--remote-debugging-pipe", "--no-sandbox", "--no-first-run",
                "--no-default-browser-check", "--disable-extensions", "--hide-scrollbars", "--mute-audio",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                # A headless page is never "visible": keep its frames and timers running at full rate.
                "--disable-background-timer-throttling", "--disable-renderer-backgrounding",
                "--disable-backgrounding-occluded-windows",
                f"--window-size={size[0]},{size[1]}", f"--user-data-dir={self._profile.name}", "about:blank"]
        # 3 and 4 are kept too: the child closes the fds it was not passed after `child_fds` ran.
        self.proc = subprocess.Popen(args, pass_fds=(cmd_r, resp_w, 3, 4), preexec_fn=child_fds,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(cmd_r)
        os.close(resp_w)
        self._next_id = 0
        self._replies: dict[int, dict] = {}
        self._cond = threading.Condition()
        self._write = threading.Lock()
        self.session: str | None = None
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.session = self._attach()
        # The window size includes no browser chrome in headless mode, but pin the viewport anyway.
        self.page("Emulation.setDeviceMetricsOverride",
                  {"width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False})

    def _read(self) -> None:
        buf = b""
        while True:
            try:
                chunk = os.read(self._resp_r, 1 << 16)
            except OSError:
                chunk = b""
            if not chunk:
                with self._cond:
                    self._cond.notify_all()
                return
            buf += chunk
            while b"\0" in buf:
                raw, buf = buf.split(b"\0", 1)
                msg = json.loads(raw)
                if msg.get("method") == "Page.screencastFrame":  # acked, or Chromium stops sending frames
                    self._send({"id": -1, "method": "Page.screencastFrameAck", "sessionId": msg.get("sessionId"),
                                "params": {"sessionId": msg["params"]["sessionId"]}})
                elif "id" in msg:
                    with self._cond:
                        self._replies[msg["id"]] = msg
                        self._cond.notify_all()

    def call(self, method: str, params: dict | None = None, *, session: str | None = None,
             timeout: float = 60.0) -> dict:
        """Sends one DevTools command and waits for its result; raises RuntimeError on an error reply."""
        with self._cond:
            self._next_id += 1
            mid = self._next_id
        msg: dict = {"id": mid, "method": method, "params": params or {}}
        if session is not None:
            msg["sessionId"] = session
        self._send(msg)
        end = time.monotonic() + timeout
        with self._cond:
            while mid not in self._replies:
                left = end - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise RuntimeError(f"chromium: no reply to {method} (exit code {self.proc.poll()})")
                self._cond.wait(min(left, 0.5))
            reply = self._replies.pop(mid)
        if "error" in reply:
            raise RuntimeError(f"chromium: {method}: {reply['error'].get('message')}")
        return reply.get("result", {})

    def _send(self, msg: dict) -> None:
        with self._write:
            os.write(self._cmd_w, json.dumps(msg).encode() + b"\0")

    def _attach(self) -> str:
        targets = self.call("Target.getTargets")["targetInfos"]
        page = next(t for t in targets if t["type"] == "page")
        return self.call("Target.attachToTarget", {"targetId": page["targetId"], "flatten": True})["sessionId"]

    def page(self, method: str, params: dict | None = None, timeout: float = 60.0) -> dict:
        return self.call(method, params, session=self.session, timeout=timeout)

    def goto(self, url: str) -> None:
        """Opens `url` and keeps the page producing frames.

        A headless page paints only when asked: without a consumer of its frames, requestAnimationFrame
        runs about once a second and the Rerun viewer (which ingests data between frames) nearly
        stalls. A tiny screencast (acked frame by frame in the reader) keeps it at its frame rate.
        """
        self.page("Page.navigate", {"url": url})
        for _ in range(40):  # right after a navigation the new document may not take it yet
            try:
                self.page("Page.startScreencast", {"format": "jpeg", "quality": 5, "maxWidth": 64, "maxHeight": 40,
                                                   "everyNthFrame": 1})
                return
            except RuntimeError:
                time.sleep(0.25)
        raise RuntimeError(f"chromium: could not start the screencast that keeps {url} painting")

    def screenshot(self, path: Path | None = None) -> bytes:
        """The page as PNG bytes (also written to `path` when given)."""
        png = base64.b64decode(self.page("Page.captureScreenshot", {"format": "png"}, timeout=180.0)["data"])
        if path is not None:
            Path(path).write_bytes(png)
        return png

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout=5.0)
        except RuntimeError:
            pass
        try:
            self.proc.wait(5.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        os.close(self._cmd_w)
        self._reader.join(2.0)
        os.close(self._resp_r)
        self._profile.cleanup()

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
