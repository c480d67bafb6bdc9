"""Screenshots of the two Rerun apps for the README: docs/images/label_stepper.png and
docs/images/attention_inspector.png.

    RERUN_ANALYTICS=off .venv/bin/python docs/make_rerun_images.py

Each app writes its recording (embedded demo scene; the inspector runs the shipped demo weights,
weights/ctrlc-cpu-small-demo.pth, as its text panel says), the recording is served on loopback (``rerun_sinks.LoopbackViewer``) and
headless Chromium (``tests/browser.py``) waits in real time for the web viewer to draw it. The
stepper's picture opens its recording at stage 5 (the candidates' support), as ``--stage 5`` or
``ctrlc view --at stage=5`` do.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from apps import attention_inspector, label_stepper  # noqa: E402
from browser import open_page  # noqa: E402
from ctrlc_viz.rerun_sinks import LoopbackViewer  # noqa: E402

VIEWPORT = (1600, 1000)
OUT = REPO / "docs" / "images"


def _canvas_visible(page) -> bool:
    return page.evaluate("document.getElementById('the_canvas_id')?.classList.contains('visible') === true")


def shoot(rrd: Path, png: Path, settle_s: float = 40.0, open_at: tuple[str, int] | None = None) -> None:
    """Open the recording (at ``open_at``), wait for the viewer to draw it and save a screenshot."""

    def after(page):
        page.wait_for_timeout(settle_s * 1000)
        page.mouse.move(5, VIEWPORT[1] // 2)  # a frame drawn after the seek, no tooltip over the views
        page.wait_for_timeout(1000)
        page.screenshot(path=str(png), timeout=180_000)

    with LoopbackViewer(rrd, open_at=open_at) as viewer:
        open_page(viewer.url, until=_canvas_visible, timeout_s=300, viewport=VIEWPORT, inspect=after)
    print(f"wrote {png}")


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        stepper, inspector = Path(tmp) / "labels.rrd", Path(tmp) / "attention.rrd"
        assert label_stepper.main(["--save", str(stepper)]) == 0
        assert attention_inspector.main(["--save", str(inspector)]) == 0
        shoot(stepper, OUT / "label_stepper.png", open_at=("stage", 5))
        shoot(inspector, OUT / "attention_inspector.png")


if __name__ == "__main__":
    main()
