"""``ctrlc view FILE.rrd``: a saved recording served to the web viewer through the loopback-only
proxy; the page renders it in headless Chromium; SIGTERM stops it cleanly; bad input is one line."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from browser import decode_png, hue_fractions, open_page, require_chromium

from apps import cli, label_stepper

REPO = Path(__file__).resolve().parents[1]


def _serve(path: Path, *more: str) -> tuple[subprocess.Popen, str]:
    env = {**os.environ, "RERUN_ANALYTICS": "off"}
    proc = subprocess.Popen([sys.executable, "-m", "apps.cli", "view", str(path), *more], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 120
    for line in proc.stdout:
        m = re.search(r"open (http://127\.0\.0\.1:\d+/\S+)", line)
        if m:
            return proc, m.group(1)
        if time.monotonic() > deadline:
            break
    proc.kill()
    raise AssertionError("ctrlc view printed no URL")


def test_ctrlc_view_serves_the_demo_recording(tmp_path):
    require_chromium()
    assert label_stepper.main(["--headless", "--save", str(tmp_path / "labels.rrd")]) == 0
    proc, url = _serve(tmp_path / "labels.rrd", "--port", "0")
    try:
        assert url.startswith("http://127.0.0.1:")
        seen = {}

        def rendered(page) -> bool:
            if not page.evaluate("document.getElementById('the_canvas_id')?.classList.contains('visible') === true"):
                return False
            shot = decode_png(page.screenshot(timeout=120_000))
            h, w = shot.shape[:2]
            seen.update(hue_fractions(shot[int(0.05 * h):int(0.72 * h), :int(0.58 * w)]))  # the image view
            return seen["blue"] > 0.03  # the demo scene's sky

        visit = open_page(url, until=rendered, timeout_s=300)
        assert visit.page_errors == [] and seen["colourful"] > 0.05
    finally:
        proc.send_signal(signal.SIGTERM)
        rest = proc.communicate(timeout=60)[0]
    assert proc.returncode == 0 and "stopped" in rest


def test_ctrlc_view_bad_input_is_one_line(tmp_path, capsys):
    assert cli.main(["view", str(tmp_path / "none.rrd")]) == 2
    (tmp_path / "x.rrd").write_text("not a recording")
    assert cli.main(["view", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "no such recording" in err[0] and "not a Rerun recording" in err[1]
    assert label_stepper.main(["--headless", "--save", str(tmp_path / "labels.rrd")]) == 0
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert cli.main(["view", str(tmp_path / "labels.rrd"), "--port", str(port), "--strict-port"]) == 2
    assert f"port {port} on 127.0.0.1 is in use" in capsys.readouterr().err
