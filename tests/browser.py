"""Headless-Chromium helpers for tests that look at rendered pages (Meshcat recordings).

`find_chromium()` locates the browser that `tests/setup_browser.sh` installs; `screenshot()`
renders a local HTML file to a PNG with software WebGL (SwiftShader) and no network, driving
Chromium over the DevTools protocol with real-time deadlines (`--virtual-time-budget` hung on
a loaded CI machine); the
`*_mask` helpers classify screenshot pixels by colour.
"""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

CANDIDATES = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome", "google-chrome-stable")

# Flags: headless, no sandbox (root on CI), and nothing that phones home on this closed network.
BASE_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--no-first-run",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
    "--disable-extensions",
    "--hide-scrollbars",
    "--mute-audio",
)
# WebGL with --disable-gpu: Chromium >= 137 no longer falls back to SwiftShader silently
# ("Automatic fallback to software WebGL has been deprecated"); opt in explicitly.
WEBGL_FLAGS = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader")
# Every host name fails to resolve: a page that still draws is self-contained.
OFFLINE_FLAGS = ("--host-resolver-rules=MAP * ~NOTFOUND",)


def find_chromium() -> str | None:
    for name in CANDIDATES:
        path = shutil.which(name)
        if path:
            return path
    return None


class _DevTools:
    """Chrome DevTools Protocol over `--remote-debugging-pipe` (fd 3 in, fd 4 out, NUL-framed JSON).

    A pipe needs no port and no websocket library; every wait has a real-time deadline, so a
    page that never settles fails with a message instead of hanging the test.
    """

    def __init__(self, cmd: list[str]) -> None:
        to_browser_r, self._to_browser = os.pipe()
        self._from_browser, from_browser_w = os.pipe()

        def wire_fds() -> None:  # runs in the child before exec
            os.dup2(to_browser_r, 3)
            os.dup2(from_browser_w, 4)

        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            pass_fds=(3, 4),
            preexec_fn=wire_fds,
        )
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._buffer = b""
        self._next_id = 0
        self.events: list[dict] = []

    def call(self, method: str, params: dict | None = None, *, session: str | None = None, timeout_s: float) -> dict:
        self._next_id += 1
        message: dict = {"id": self._next_id, "method": method, "params": params or {}}
        if session is not None:
            message["sessionId"] = session
        os.write(self._to_browser, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while True:
            reply = self._read(deadline, what=method)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise RuntimeError(f"DevTools {method} failed: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def _read(self, deadline: float, *, what: str) -> dict:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no DevTools reply to {what} in time")
            ready, _, _ = select.select([self._from_browser], [], [], left)
            if ready:
                chunk = os.read(self._from_browser, 1 << 20)
                if not chunk:
                    raise RuntimeError(f"chromium closed the DevTools pipe while waiting for {what}")
                self._buffer += chunk
        frame, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(frame)

    def close(self) -> str:
        """Stop the browser; return the tail of its stderr."""
        try:
            self.call("Browser.close", timeout_s=5.0)
        except (OSError, RuntimeError, TimeoutError):
            pass
        try:
            _, err = self.proc.communicate(timeout=10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        for fd in (self._to_browser, self._from_browser):
            os.close(fd)
        return err.decode(errors="replace")[-4000:]


# Resolves once the page has rendered this many animation frames (Meshcat draws in its
# requestAnimationFrame loop), so the shot shows the scene, not a half-built page.
_FRAMES_JS = """new Promise(done => { let n = 0;
  const step = () => (++n >= %d ? done(n) : requestAnimationFrame(step));
  requestAnimationFrame(step); })"""


def screenshot(
    html: Path,
    png: Path,
    *,
    chromium: str,
    profile: Path,
    size: tuple[int, int] = (1024, 768),
    frames: int = 30,
    timeout_s: float = 60.0,
    attempts: int = 2,
) -> np.ndarray:
    """Render `html` in headless Chromium to `png`; return its pixels as an (H, W, 3) uint8 array.

    Drives the browser over the DevTools protocol: open the page, wait for its load event and
    `frames` animation frames, capture. Each attempt has `timeout_s` of real time; a browser
    that stalls (software WebGL on a loaded machine) is killed and started afresh.
    """
    failures = []
    for attempt in range(attempts):
        try:
            return _screenshot_once(html, png, chromium, profile / f"attempt{attempt}", size, frames, timeout_s)
        except (RuntimeError, TimeoutError) as exc:
            failures.append(str(exc))
    raise RuntimeError(f"chromium could not screenshot {html} in {attempts} attempts:\n" + "\n---\n".join(failures))


def _screenshot_once(
    html: Path, png: Path, chromium: str, profile: Path, size: tuple[int, int], frames: int, timeout_s: float
) -> np.ndarray:
    from PIL import Image

    profile.mkdir(parents=True, exist_ok=True)
    cmd = [
        chromium,
        *BASE_FLAGS,
        *WEBGL_FLAGS,
        *OFFLINE_FLAGS,
        f"--user-data-dir={profile}",
        f"--window-size={size[0]},{size[1]}",
        "--remote-debugging-pipe",
        "about:blank",
    ]
    deadline = time.monotonic() + timeout_s
    left = lambda: max(deadline - time.monotonic(), 0.1)  # noqa: E731
    browser = _DevTools(cmd)
    try:
        target = browser.call("Target.createTarget", {"url": "about:blank"}, timeout_s=left())["targetId"]
        session = browser.call("Target.attachToTarget", {"targetId": target, "flatten": True}, timeout_s=left())[
            "sessionId"
        ]
        browser.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": size[0], "height": size[1], "deviceScaleFactor": 1, "mobile": False},
            session=session,
            timeout_s=left(),
        )
        browser.call("Page.navigate", {"url": Path(html).resolve().as_uri()}, session=session, timeout_s=left())
        result = browser.call(
            "Runtime.evaluate",
            {"expression": _FRAMES_JS % frames, "awaitPromise": True, "returnByValue": True},
            session=session,
            timeout_s=left(),
        )
        if "exceptionDetails" in result:
            raise RuntimeError(f"page script failed: {result['exceptionDetails']}")
        shot = browser.call("Page.captureScreenshot", {"format": "png"}, session=session, timeout_s=left())
    except (RuntimeError, TimeoutError) as exc:
        stderr = browser.close()
        raise RuntimeError(f"{exc}\nchromium stderr:\n{stderr}") from None
    browser.close()
    png.write_bytes(base64.b64decode(shot["data"]))
    return np.asarray(Image.open(png).convert("RGB"))


def hsv(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hue in degrees [0, 360), saturation and value in [0, 255], as int arrays."""
    from PIL import Image

    h, s, v = (np.asarray(c).astype(int) for c in Image.fromarray(pixels).convert("HSV").split())
    return h * 360 // 256, s, v


def brown_mask(pixels: np.ndarray) -> np.ndarray:
    """Wood brown/tan (the table): orange-yellow hue, moderate saturation, mid brightness."""
    h, s, v = hsv(pixels)
    return (h >= 15) & (h <= 45) & (s >= 60) & (s <= 175) & (v >= 60) & (v <= 215)


def orange_mask(pixels: np.ndarray) -> np.ndarray:
    """Saturated orange (the iiwa's link covers and the orange free box)."""
    h, s, v = hsv(pixels)
    return (h >= 5) & (h <= 40) & (s >= 180) & (v >= 120)


def blue_mask(pixels: np.ndarray) -> np.ndarray:
    """Saturated blue (the obstacle prop)."""
    h, s, v = hsv(pixels)
    return (h >= 200) & (h <= 250) & (s >= 100) & (v >= 60)
