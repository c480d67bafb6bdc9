"""The two live training views in headless Chromium DURING a short run (the docs' screenshots
are made by the same functions: docs/make_train_view_images.py). Each test looks where the
content must be, not at the page as a whole: a page that shows only the GUI panel, or only the
plots, fails."""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
from browser import decode_png, hue_fractions, non_blank_fraction, require_chromium

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "docs"))

import make_train_view_images as shots  # noqa: E402


def test_rerun_monitor_renders_live_during_a_run(tmp_path):
    require_chromium()
    visit = shots.shoot_rerun(tmp_path / "rerun.png", settle_s=25.0)
    assert visit.step_at_shot >= 12  # the page opened while the run logged
    assert visit.page_errors == []
    page = decode_png(visit.screenshot)
    h, w = page.shape[:2]
    # training_blueprint(4): the plots fill the left column, the 4 sample tiles a 2x2 grid on the
    # right, over the legend and error panels (row shares 4 : 1.3, between the top bar and the time panel)
    top, bottom, left = int(0.05 * h), int(0.95 * h), int(0.42 * w)
    bottom = top + int((bottom - top) * 4 / 5.3)  # the grid's bottom
    mid_x, mid_y = (left + w) // 2, (top + bottom) // 2
    tiles = {"sample 0": page[top:mid_y, left:mid_x], "sample 1": page[top:mid_y, mid_x:],
             "sample 2": page[mid_y:bottom, left:mid_x], "sample 3": page[mid_y:bottom, mid_x:]}
    for name, tile in tiles.items():
        seen = hue_fractions(tile)
        assert seen["colourful"] > 0.02, (name, seen)  # the synthetic scene and its line classes
        assert seen["orange"] > 0.003, (name, seen)  # the predicted horizon (colors.PREDICTION)
    plots = hue_fractions(page[top:bottom, :int(0.38 * w)])
    assert plots["colourful"] > 0.003, plots  # the loss, learning-rate and speed curves


def test_viser_view_renders_during_a_run(tmp_path):
    require_chromium()
    visit = shots.shoot_viser(tmp_path / "viser.png")
    assert visit.clients == 1
    assert visit.page_errors == []
    page = decode_png(visit.screenshot)
    canvas, panel = visit.result["canvas"], visit.result["panel"]
    assert canvas and panel and panel["x"] > canvas["x"] + 0.5 * canvas["width"]  # the GUI floats on the right
    # the 3-D view: left of the GUI panel, above the orientation gizmo in the lower left corner
    view = page[int(canvas["y"]):int(canvas["y"] + 0.85 * canvas["height"]), int(canvas["x"]):int(panel["x"]) - 4]
    assert non_blank_fraction(cv2.imencode(".png", view)[1].tobytes()) > 0.02  # the ground grid at least
    pixels = {name: fraction * view.shape[0] * view.shape[1] for name, fraction in hue_fractions(view).items()}
    assert pixels["green"] > 150, pixels  # the true cameras (colors.GROUND_TRUTH)
    assert pixels["orange"] > 150, pixels  # the predicted cameras (colors.PREDICTION)
    assert pixels["blue"] > 300, pixels  # the frustums' textures: the scenes' skies
