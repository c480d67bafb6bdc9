"""The Rerun web viewer, served on loopback by ``rerun_sinks.LoopbackViewer``, renders the label
stepper's recording in headless Chromium (software WebGL), and nothing leaves the machine."""

from __future__ import annotations

from pathlib import Path
from urllib.parse import urlparse

import cv2
import numpy as np

from apps import label_stepper
from browser import decode_png, hue_fractions, non_blank_fraction, open_page, require_chromium
from ctrlc_viz.rerun_sinks import LoopbackViewer


def colourful_fraction(png: bytes) -> float:
    """Fraction of strongly coloured pixels: the viewer's own UI is grey, the demo scene is not."""
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    return float(((hsv[..., 1] > 90) & (hsv[..., 2] > 60)).mean())


def listening_hosts(port: int) -> set:
    """Local addresses listening on ``port`` (Linux /proc/net/tcp; IPv4 hex little-endian)."""
    hosts = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            local, state = line.split()[1], line.split()[3]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:  # LISTEN
                hosts.add(".".join(str(int(addr[i:i + 2], 16)) for i in (6, 4, 2, 0)) if len(addr) == 8 else addr)
    return hosts


def _loopback(url: str) -> bool:
    return urlparse(url).hostname == "127.0.0.1" or url.startswith(("data:", "blob:"))


def test_web_viewer_renders_the_stepper_recording_on_loopback(tmp_path):
    require_chromium()
    assert label_stepper.main(["--save", str(tmp_path / "labels.rrd")]) == 0
    ready = {}

    def rendered(page) -> bool:
        if not page.evaluate("document.getElementById('the_canvas_id')?.classList.contains('visible') === true"):
            return False
        shot = decode_png(page.screenshot(timeout=120_000))
        h, w = shot.shape[:2]
        # the stepper's default blueprint: the image view fills the upper left, above the time panel
        ready["image view"] = hue_fractions(shot[int(0.05 * h):int(0.72 * h), :int(0.58 * w)])
        return ready["image view"]["blue"] > 0.03  # the scene's sky, drawn in the image view

    with LoopbackViewer(tmp_path / "labels.rrd") as viewer:
        assert listening_hosts(viewer.web_port) == {"127.0.0.1"} and listening_hosts(viewer.grpc_port) == {"127.0.0.1"}
        visit = open_page(viewer.url, screenshot=tmp_path / "viewer.png", until=rendered, timeout_s=300)
    assert non_blank_fraction(visit.screenshot) > 0.05
    assert ready["image view"]["colourful"] > 0.05, ready  # the facades and the coloured segments
    assert visit.page_errors == []
    outside = [u for u in visit.requests if not _loopback(u)]
    # the web viewer asks for fonts, release notes and telemetry; the CSP refuses every one
    assert all(not _loopback(u) for u, _ in visit.failed_requests)
    assert set(outside) <= {u for u, _ in visit.failed_requests}
    blocked = ("Content Security Policy", "Failed to fetch", "ERR_NAME_NOT_RESOLVED", "ERR_BLOCKED")
    unexplained = [e for e in visit.console_errors if not any(b in e for b in blocked)]
    assert unexplained == []
    if outside:
        assert any("Content Security Policy" in e for e in visit.console_errors)
