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


def _cursor(state: bytes, timeline: str) -> int | None:
    """The time cursor on ``timeline`` in the viewer's own state (its encoded GetViewerStateResponse:
    a recording's current_time is TimeCursor { timeline { name }, time_type, time { time } }, one
    varint; a timeline's time range, TimeRange { start, end }, has two)."""
    name = timeline.encode()
    m = re.search(rb"\n" + bytes([len(name) + 2]) + rb"\n" + bytes([len(name)]) + re.escape(name) + rb"\x10\x01\x1a\x02\x08([\x00-\x7f])",
                  state)
    return m.group(1)[0] if m else None


def _open_demo(path: Path, *more: str) -> dict:
    """Serve ``path`` with ``ctrlc view`` (plus ``more``), wait until the page draws the image view
    (and, with ``--at``, until open_at.js has sent its requests), then read the screenshot, the
    script's status and the viewer's cursor."""
    proc, url = _serve(path, "--port", "0", *more)
    out = {"url": url}
    try:
        def ready(page) -> bool:
            if not page.evaluate("document.getElementById('the_canvas_id')?.classList.contains('visible') === true"):
                return False
            status = page.evaluate("window.__ctrlcOpenAt || null")
            if more and (status is None or status["sent"] < 3):
                return False
            page.wait_for_timeout(2000)
            page.mouse.move(300, 300)  # a frame after the last request
            page.wait_for_timeout(1000)
            shot = decode_png(page.screenshot(timeout=120_000))
            h, w = shot.shape[:2]
            view = shot[int(0.05 * h):int(0.72 * h), :int(0.58 * w)]
            if hue_fractions(view)["blue"] <= 0.03:  # the demo scene's sky: the recording is drawn
                return False
            out.update(view=view, status=status, state=bytes(page.evaluate("Array.from(window._handle.viewer_state())")))
            return True

        visit = open_page(url, until=ready, timeout_s=300)
        assert visit.page_errors == []
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
    return out


def test_ctrlc_view_at_opens_the_recording_at_that_stage(tmp_path):
    """``--at stage=3`` opens the stepper's recording at stage 3 (all pairwise candidates), paused,
    where a plain open shows the last stage (final labels): the viewer's cursor says so, and the
    image view differs."""
    require_chromium()
    import numpy as np

    assert label_stepper.main(["--headless", "--save", str(tmp_path / "labels.rrd")]) == 0
    at3 = _open_demo(tmp_path / "labels.rrd", "--at", "stage=3")
    assert at3["url"].endswith("#when=stage@3")
    assert at3["status"]["error"] is None and _cursor(at3["state"], "stage") == 3
    last = _open_demo(tmp_path / "labels.rrd")
    assert _cursor(last["state"], "stage") == 9
    a, b = at3["view"].astype(int), last["view"].astype(int)
    assert a.shape == b.shape and np.mean(np.abs(a - b).max(axis=-1) > 40) > 0.01


def test_apps_print_where_they_open(tmp_path, capsys):
    assert label_stepper.main(["--headless", "--save", str(tmp_path / "labels.rrd"), "--stage", "4"]) == 0
    assert "view " + str(tmp_path / "labels.rrd") + " --at stage=4" in capsys.readouterr().out
    assert label_stepper.main(["--headless", "--save", str(tmp_path / "l2.rrd"), "--stage", "5", "--last-stage", "3"]) == 2
    assert "--stage 5 is after --last-stage 3" in capsys.readouterr().err
    assert cli.main(["view", str(tmp_path / "labels.rrd"), "--at", "stage"]) == 2
    assert "expected TIMELINE=N" in capsys.readouterr().err
    from apps import attention_inspector

    assert attention_inspector.main(["--headless", "--save", str(tmp_path / "att.rrd"), "--layer", "1"]) == 0
    assert "view " + str(tmp_path / "att.rrd") + " --at layer=1" in capsys.readouterr().out
    assert attention_inspector.main(["--headless", "--save", str(tmp_path / "att.rrd"), "--layer", "99"]) == 2
    assert "--layer must lie in 0.." in capsys.readouterr().err


def test_the_proxy_adds_the_open_at_script_to_the_page_only(tmp_path, capsys):
    """Without a browser: the page (at / and /index.html, with a query) loads web/open_at.js, the
    script is served, a HEAD of the page gives the edited length, other files pass unchanged."""
    import urllib.request

    from ctrlc_viz.rerun_sinks import OPEN_AT_SCRIPT, LoopbackViewer

    assert label_stepper.main(["--headless", "--save", str(tmp_path / "labels.rrd")]) == 0
    with LoopbackViewer(tmp_path / "labels.rrd", open_at=("stage", 3)) as viewer:
        assert viewer.url.endswith("#when=stage@3")
        base = f"http://127.0.0.1:{viewer.web_port}"
        tag = f'<script src="{OPEN_AT_SCRIPT}"></script>'.encode()
        pages = [urllib.request.urlopen(base + path).read() for path in ("/", "/index.html?x=1")]
        assert all(page.count(tag) == 1 for page in pages)
        head = urllib.request.urlopen(urllib.request.Request(base + "/", method="HEAD"))
        assert int(head.headers["Content-Length"]) == len(pages[0])
        script = urllib.request.urlopen(base + "/" + OPEN_AT_SCRIPT).read()
        assert script == (REPO / "ctrlc_viz" / "web" / "open_at.js").read_bytes()
        js = urllib.request.urlopen(base + "/re_viewer.js").read()
        assert tag not in js and b"viewer_control" in js  # the viewer's own API, which the script calls
    assert cli.main(["view", str(tmp_path / "labels.rrd"), "--at", "stage=³"]) == 2
    assert cli.main(["view", str(tmp_path / "labels.rrd"), "--at", "stage=99999999999999999999"]) == 2
    assert capsys.readouterr().err.count("expected TIMELINE=N") == 2
