"""Headless Chromium for the viewer tests (Debian's package, driven through Playwright's CDP client).

Tests call :func:`require_chromium` (it skips with a reason where Chromium or Playwright is
absent; ``.ci/run`` installs Chromium) and :func:`open_page`, which loads a page served on
loopback, waits in real time for it to render, and returns what the page did: console errors,
page errors and a screenshot. Nothing leaves the machine: every host name but 127.0.0.1 resolves
to nothing, and background networking is off.
"""

from __future__ import annotations

import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
    # WebGL through the software rasterizer (the Rerun web viewer and viser need it)
    "--enable-unsafe-swiftshader",
    "--use-angle=swiftshader",
    "--ignore-gpu-blocklist",
]


def chromium_path() -> str | None:
    """The Chromium executable: ``$CTRLC_CHROMIUM``, else ``chromium`` on PATH, else None."""
    return os.environ.get("CTRLC_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")


def require_chromium() -> str:
    """The Chromium path, or skip the test with a reason."""
    path = chromium_path()
    if path is None:
        pytest.skip("headless Chromium not found (apt-get install chromium; .ci/run installs it)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.skip("playwright (the dev extra) is not installed")
    return path


@dataclass
class PageVisit:
    """What happened while a page was open: console messages of type error, uncaught page errors,
    the final screenshot (PNG bytes), anything ``inspect`` returned, and every request the page
    made (``requests``: URLs) with those that failed (``failed_requests``: (URL, reason))."""

    console_errors: list = field(default_factory=list)
    page_errors: list = field(default_factory=list)
    screenshot: bytes = b""
    result: object = None
    requests: list = field(default_factory=list)
    failed_requests: list = field(default_factory=list)


def open_page(url: str, screenshot: Path | None = None, wait_s: float = 10.0, until=None, timeout_s: float = 60.0,
              viewport: tuple[int, int] = (1280, 800), inspect=None) -> PageVisit:
    """Open ``url`` in headless Chromium and wait in real time: ``wait_s`` seconds, or until
    ``until(page)`` returns true (polled every 0.5 s, at most ``timeout_s``). Then take a screenshot
    (written to ``screenshot`` when given) and call ``inspect(page)`` (its result is kept)."""
    from playwright.sync_api import sync_playwright

    visit = PageVisit()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=require_chromium(), headless=True, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
            page.on("console", lambda m: visit.console_errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: visit.page_errors.append(str(e)))
            page.on("request", lambda r: visit.requests.append(r.url))
            page.on("requestfailed", lambda r: visit.failed_requests.append((r.url, r.failure)))
            page.goto(url, wait_until="load", timeout=timeout_s * 1000)
            start = time.monotonic()
            if until is None:
                page.wait_for_timeout(wait_s * 1000)
            else:
                while not until(page):
                    if time.monotonic() - start > timeout_s:
                        raise TimeoutError(f"{url}: the page did not get ready within {timeout_s:g} s")
                    page.wait_for_timeout(500)
            visit.screenshot = page.screenshot(timeout=timeout_s * 1000)  # a busy wasm page can take a while
            if screenshot is not None:
                Path(screenshot).parent.mkdir(parents=True, exist_ok=True)
                Path(screenshot).write_bytes(visit.screenshot)
            if inspect is not None:
                visit.result = inspect(page)
        finally:
            browser.close()
    return visit


def non_blank_fraction(png: bytes, threshold: int = 12) -> float:
    """Fraction of pixels of a PNG that differ from its most common colour by more than
    ``threshold`` (0 for a blank page)."""
    import cv2
    import numpy as np

    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).astype(np.int16)
    flat = img.reshape(-1, 3)
    values, counts = np.unique(flat, axis=0, return_counts=True)
    background = values[np.argmax(counts)]
    return float((np.abs(flat - background).max(axis=1) > threshold).mean())


def viser_ready(num_clients, settle_s: float):
    """An ``until`` for :func:`open_page` on a viser page: a client is connected and a canvas
    exists, ``settle_s`` seconds have passed since (textures arrive, SwiftShader draws); then the
    "software WebGL" notice is closed."""
    since = []

    def ready(page) -> bool:
        if num_clients() < 1 or page.query_selector("canvas") is None:
            return False
        since.append(time.monotonic())
        if time.monotonic() - since[0] < settle_s:
            return False
        for button in page.query_selector_all(".mantine-Notification-closeButton"):
            button.click()
        page.wait_for_timeout(1000)
        return True

    return ready


HUES = {"orange": (8, 20), "yellow": (21, 35), "green": (60, 85), "blue": (95, 125)}  # OpenCV hue (0-180)


def hue_fractions(image_bgr) -> dict:
    """Fractions of strongly coloured pixels (saturation > 100, value > 80, OpenCV scales) of a
    BGR image: ``colourful`` over all hues, then one per named hue range of ``HUES``."""
    import cv2
    import numpy as np

    hsv = cv2.cvtColor(np.ascontiguousarray(image_bgr), cv2.COLOR_BGR2HSV).astype(np.int16)
    strong = (hsv[..., 1] > 100) & (hsv[..., 2] > 80)
    out = {"colourful": float(strong.mean())}
    for name, (lo, hi) in HUES.items():
        out[name] = float((strong & (hsv[..., 0] >= lo) & (hsv[..., 0] <= hi)).mean())
    return out


def decode_png(png: bytes):
    """PNG bytes -> BGR uint8 image."""
    import cv2
    import numpy as np

    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
