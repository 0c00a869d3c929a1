"""Headless-Chromium helpers for tests that look at rendered pages (Meshcat recordings).

`find_chromium()` locates the browser that `tests/setup_browser.sh` installs; `screenshot()`
renders a local HTML file to a PNG with software WebGL (SwiftShader) and no network; the
`*_mask` helpers classify screenshot pixels by colour.
"""

from __future__ import annotations

import shutil
import subprocess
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


def screenshot(
    html: Path,
    png: Path,
    *,
    chromium: str,
    profile: Path,
    size: tuple[int, int] = (1024, 768),
    virtual_time_ms: int = 5000,
    timeout_s: float = 60.0,
) -> np.ndarray:
    """Render `html` in headless Chromium to `png`; return its pixels as an (H, W, 3) uint8 array.

    `--virtual-time-budget` lets the page run its animation frames (Meshcat's WebGL render
    loop) for that much virtual time before the shot, without waiting that long for real.
    """
    from PIL import Image

    profile.mkdir(parents=True, exist_ok=True)
    cmd = [
        chromium,
        *BASE_FLAGS,
        *WEBGL_FLAGS,
        *OFFLINE_FLAGS,
        f"--user-data-dir={profile}",
        f"--window-size={size[0]},{size[1]}",
        f"--virtual-time-budget={virtual_time_ms}",
        f"--screenshot={png}",
        Path(html).resolve().as_uri(),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0 or not png.exists():
        raise RuntimeError(
            f"chromium failed (rc={proc.returncode}) for {html}:\n{proc.stderr[-4000:]}"
        )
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
