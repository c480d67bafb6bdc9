"""The two live training views in headless Chromium DURING a short run (the docs' screenshots
are made by the same functions: docs/make_train_view_images.py)."""

from __future__ import annotations

import sys
from pathlib import Path

from browser import non_blank_fraction, require_chromium
from test_rerun_web_viewer import colourful_fraction

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "docs"))

import make_train_view_images as shots  # noqa: E402


def test_rerun_monitor_renders_live_during_a_run(tmp_path):
    require_chromium()
    visit = shots.shoot_rerun(tmp_path / "rerun.png", settle_s=25.0)
    assert visit.step_at_shot >= 12  # the page opened while the run logged
    assert non_blank_fraction(visit.screenshot) > 0.05
    assert colourful_fraction(visit.screenshot) > 0.01  # the synthetic scenes and the coloured curves
    assert visit.page_errors == []


def test_viser_view_renders_during_a_run(tmp_path):
    require_chromium()
    visit = shots.shoot_viser(tmp_path / "viser.png")
    assert visit.clients == 1
    assert non_blank_fraction(visit.screenshot) > 0.05 and visit.page_errors == []
