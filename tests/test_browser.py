"""The headless-browser harness itself: a page served on loopback renders and is seen."""

from __future__ import annotations

import http.server
import threading

from browser import non_blank_fraction, open_page, require_chromium


def test_open_page_sees_a_loopback_page(tmp_path):
    require_chromium()
    (tmp_path / "index.html").write_text("<html><body style='background:#fff'><div id='x' style='width:200px;height:200px;"
                                         "background:#c00'></div><script>console.error('boom')</script></body></html>")
    handler = lambda *a, **k: http.server.SimpleHTTPRequestHandler(*a, directory=str(tmp_path), **k)  # noqa: E731
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        visit = open_page(f"http://127.0.0.1:{server.server_port}/index.html", wait_s=0.5,
                          inspect=lambda page: page.eval_on_selector("#x", "e => e.offsetWidth"))
    finally:
        server.shutdown()
    assert visit.result == 200
    assert visit.console_errors[0] == "boom"  # (then the favicon 404)
    assert 0.03 < non_blank_fraction(visit.screenshot) < 0.1  # the 200x200 square of 1280x800
