"""Write docs/images/camera_viewer.png: the camera viewer's default page (the synthetic scene of
seed 0), as headless Chromium shows it (the tests' harness, tests/browser.py).

    .venv/bin/python docs/make_camera_viewer_screenshot.py [--out docs/images/camera_viewer.png]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from browser import non_blank_fraction, open_page, viser_ready  # noqa: E402

from ctrlc_viz.camera_viewer import CameraViewer  # noqa: E402

SETTLE_S = 5.0  # after the client connected and the canvas exists: textures arrive, SwiftShader draws


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=REPO / "docs" / "images" / "camera_viewer.png")
    args = p.parse_args()
    viewer = CameraViewer(port=0)
    try:
        viewer.wait_idle()
        visit = open_page(viewer.url, screenshot=args.out, until=viser_ready(viewer.num_clients, SETTLE_S), timeout_s=180,
                          viewport=(1400, 1000))  # a 1000 px window: the panel must fit
    finally:
        viewer.stop()
    print(f"wrote {args.out}: {non_blank_fraction(visit.screenshot):.2f} non-blank, page errors {visit.page_errors}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
