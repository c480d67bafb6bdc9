"""The camera viewer in a real browser: headless Chromium on loopback connects and renders the scene."""

from __future__ import annotations

import time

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
                          inspect=lambda page: _largest_canvas(page).screenshot(timeout=150_000))
    finally:
        viewer.stop()
    assert seen["clients"] == 1  # the server saw the page's websocket
    assert visit.page_errors == []
    assert shot.stat().st_size > 10_000 and non_blank_fraction(visit.screenshot) > 0.05
    # the 3-D canvas alone is not blank: grid, horizon disc, two textured frustums
    assert non_blank_fraction(visit.result) > 0.05
