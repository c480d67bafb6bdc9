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


def test_the_panel_fits_a_1000_px_window_with_a_long_panorama_name(tmp_path):
    """At 1400x1000: nothing of the panel runs past the window's right edge (a long file name
    wraps), and the 2-D image ends above the window's bottom (the folded Legend below it)."""
    require_chromium()
    from ctrlc_viz.viser_gui import SourceRequest

    rng = np.random.default_rng(0)
    pano = np.full((512, 1024, 3), 200, np.uint8)
    for _ in range(60):  # some structure for the calibrator
        x = int(rng.integers(0, 1024))
        cv2.line(pano, (x, 100), (x, 400), tuple(int(c) for c in rng.integers(0, 255, 3)), 3)
    path = tmp_path / ("All4Gis__EquirectangularViewer__Project_example_images_with_a_very_long_name_" + "x" * 30 + ".jpg")
    cv2.imwrite(str(path), pano)
    viewer = CameraViewer(source=SourceRequest("panorama", path=str(path)), port=0)

    def layout(page):
        return page.evaluate("""() => ({w: innerWidth, h: innerHeight, scroll: document.documentElement.scrollWidth,
            strong: [...document.querySelectorAll('strong')].map(e => e.getBoundingClientRect().right),
            images: [...document.querySelectorAll('img')].filter(e => e.getBoundingClientRect().width > 200).map(e => {
                // where the image can be seen: inside every scrolling or clipping box around it
                let bottom = innerHeight;
                for (let a = e.parentElement; a; a = a.parentElement) {
                    const o = getComputedStyle(a).overflowY;
                    if (o !== 'visible') bottom = Math.min(bottom, a.getBoundingClientRect().bottom);
                }
                return {...e.getBoundingClientRect().toJSON(), visible_bottom: bottom};
            })})""")

    try:
        assert viewer.wait_idle()
        seen = {}

        def ready(page) -> bool:
            if viewer.num_clients() != 1 or not layout(page)["images"]:
                return False
            seen.setdefault("since", time.monotonic())
            return time.monotonic() - seen["since"] > SETTLE_S

        visit = open_page(viewer.url, until=ready, timeout_s=150, viewport=(1400, 1000), inspect=layout)
    finally:
        viewer.stop()
    box = visit.result
    assert box["scroll"] <= box["w"] and max(box["strong"]) <= box["w"], box  # the name wraps inside the panel
    (image,) = box["images"]  # the 2-D overlay
    assert image["right"] <= box["w"] and image["bottom"] <= image["visible_bottom"] <= box["h"], box
