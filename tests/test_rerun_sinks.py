"""Where recordings go: the default .rrd, --spawn without a display, and --serve on loopback only."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from apps import label_stepper
from conftest import REPO, sigint_default
from ctrlc_viz.rerun_sinks import LoopbackViewer


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}").exists() and "zombie" not in Path(f"/proc/{pid}/status").read_text().lower()


def test_no_sink_flag_saves_the_default_file_and_says_how_to_open_it(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert label_stepper.main(["--synthetic", "3", "--size", "160x120"]) == 0
    out = capsys.readouterr().out
    assert (tmp_path / "out" / "label_stepper.rrd").stat().st_size > 0
    import re
    import shutil

    hint = re.search(r"open it with: (\S+) view out/label_stepper.rrd ", out)  # ctrlc view, as this environment calls it
    assert hint and (shutil.which(hint.group(1)) or Path(hint.group(1)).is_file())


def test_spawn_without_a_display_saves_instead(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert label_stepper.main(["--synthetic", "3", "--size", "160x120", "--spawn", "--save", str(tmp_path / "s.rrd")]) == 0
    out = capsys.readouterr().out
    assert "no display: saving instead of --spawn" in out and (tmp_path / "s.rrd").stat().st_size > 0


def test_loopback_viewer_adds_a_csp_and_stops_its_server(tmp_path):
    assert label_stepper.main(["--synthetic", "3", "--size", "160x120", "--save", str(tmp_path / "v.rrd")]) == 0
    with LoopbackViewer(tmp_path / "v.rrd") as viewer:
        pid = viewer._proc.pid
        assert viewer.url.startswith(f"http://127.0.0.1:{viewer.web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{viewer.grpc_port}")
        with urllib.request.urlopen(f"http://127.0.0.1:{viewer.web_port}/", timeout=30) as resp:
            body = resp.read()
            csp = resp.headers["Content-Security-Policy"]
        assert b"re_viewer.js" in body
        assert "default-src 'self'" in csp and f"connect-src 'self' http://127.0.0.1:{viewer.grpc_port}" in csp
        assert "https:" not in csp and "*" not in csp
    assert not _alive(pid)


def test_serve_flag_prints_a_loopback_url_and_stops_on_ctrl_c(tmp_path):
    env = {**os.environ, "RERUN_ANALYTICS": "off", "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "apps.label_stepper", "--synthetic", "3", "--size", "160x120", "--serve",
           "--port", "0", "--web-viewer-port", "0", "--save", str(tmp_path / "served.rrd")]
    proc = subprocess.Popen(cmd, cwd=REPO, preexec_fn=sigint_default, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    url, lines = None, []
    try:
        start = time.monotonic()
        while url is None and time.monotonic() - start < 240:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "serving on 127.0.0.1 only: open " in line:
                url = line.split("open ", 1)[1].strip()
        assert url is not None, "".join(lines)
        assert url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url, timeout=30) as resp:
            assert resp.status == 200
        proc.send_signal(signal.SIGINT)
        assert proc.wait(60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    rest = proc.stdout.read()
    assert "stopped" in rest
    # no rerun server of this recording is left
    leftovers = [p for p in Path("/proc").iterdir() if p.name.isdigit() and str(tmp_path / "served.rrd") in _cmdline(p)]
    assert leftovers == []


def _cmdline(p: Path) -> str:
    try:
        return (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


@pytest.mark.parametrize("flag", ["--port", "--web-viewer-port"])
def test_a_taken_port_is_a_one_line_error(tmp_path, flag):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(OSError, match=f"port {port} on 127.0.0.1 is in use"):
            LoopbackViewer(tmp_path / "x.rrd", **{"grpc_port" if flag == "--port" else "web_port": port})


def test_serve_on_a_taken_port_fails_before_writing(tmp_path, capsys):
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        rc = label_stepper.main(["--synthetic", "3", "--size", "160x120", "--serve", "--web-viewer-port", str(port),
                                 "--save", str(tmp_path / "never.rrd")])
    assert rc == 2 and not (tmp_path / "never.rrd").exists()
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"port {port}" in err
