"""The camera viewer in a real browser: headless Chromium on loopback connects and renders the scene."""

from __future__ import annotations

import time

import cv2
import numpy as np
from browser import non_blank_fraction, open_page, require_chromium

from ctrlc_viz.camera_viewer import CameraViewer

SETTLE_S = 3.0  # after the client connected and the canvas exists: textures arrive, SwiftShader draws


def _largest_canvas(page):
    canvases = [(c, c.bounding_box()) for c in page.query_selector_all("canvas")]
    canvases = [(c, b) for c, b in canvases if b]
    return max(canvases, key=lambda cb: cb[1]["width"] * cb[1]["height"])[0] if canvases else None


def test_a_browser_connects_and_the_scene_renders(tmp_path):
    require_chromium()
    viewer = CameraViewer(port=0)  # the default: the synthetic scene of seed 0
    try:
        assert viewer.wait_idle()
        seen = {}

        def ready(page) -> bool:
            canvas = _largest_canvas(page)
            if viewer.num_clients() != 1 or canvas is None or canvas.bounding_box()["width"] < 300:
                return False
            seen.setdefault("since", time.monotonic())
            seen["clients"] = viewer.num_clients()
            return time.monotonic() - seen["since"] > SETTLE_S

        shot = tmp_path / "camera_viewer.png"
        visit = open_page(viewer.url, screenshot=shot, until=ready, timeout_s=150, viewport=(1024, 700),
                          inspect=lambda page: _largest_canvas(page).bounding_box())
    finally:
        viewer.stop()
    assert seen["clients"] == 1  # the server saw the page's websocket
    assert visit.page_errors == []
    assert shot.stat().st_size > 10_000 and non_blank_fraction(visit.screenshot) > 0.05
    # the 3-D view alone is not blank: the canvas spans the page under the GUI panel (right) and a
    # notice (top left), so look at its lower left part: grid, horizon disc, two textured frustums
    page = cv2.imdecode(np.frombuffer(visit.screenshot, np.uint8), cv2.IMREAD_COLOR)
    box = visit.result
    x0, y0, w, h = max(0, int(box["x"])), max(0, int(box["y"])), int(box["width"]), int(box["height"])
    view = page[y0 + int(0.3 * h):y0 + h, x0:x0 + int(0.6 * w)]
    assert view.size and non_blank_fraction(cv2.imencode(".png", view)[1].tobytes()) > 0.05
