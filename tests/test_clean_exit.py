"""Processes end cleanly: SIGTERM and SIGHUP stop every serving app as Ctrl-C does (exit code as
for Ctrl-C, the ports it served free and no child process left within 5 s), the rerun server
dies with its parent, and the apps' other ways of ending: a missing output folder is created
and said so, and the sink flags need no ``import rerun``.

Each app runs as a subprocess on free loopback ports (``--port 0``); its listening sockets and
children are read with psutil while it serves."""

from __future__ import annotations

import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import types
import urllib.request
from urllib.parse import unquote

import pytest

from conftest import REPO, sigint_default

psutil = pytest.importorskip("psutil", reason="psutil (installed with rerun-sdk) lists the app's sockets and children")

LOOPBACK = "127.0.0.1"
STOP_WITHIN_S = 5.0
TRAIN_STOP_WITHIN_S = 30.0  # training: the step in flight and the checkpoint, then the views
START_TIMEOUT_S = 240.0
STOP_SIGNALS = [pytest.param(signal.SIGTERM, id="SIGTERM"), pytest.param(signal.SIGHUP, id="SIGHUP")]


def _default_signals() -> None:
    """``preexec_fn``: the child starts with SIGINT, SIGTERM and SIGHUP at their default action
    (a shell running the suite in the background, or nohup, would pass some ignored)."""
    sigint_default()
    for sig in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)


class App:
    """An app in a subprocess; its output (stdout and stderr together) read by a thread, so that
    waiting for a line never blocks past its timeout."""

    def __init__(self, *args: str, env: dict | None = None):
        env = {**os.environ, "RERUN_ANALYTICS": "off", "PYTHONPATH": str(REPO), **(env or {})}
        self.proc = subprocess.Popen([sys.executable, *args], cwd=REPO, env=env, preexec_fn=_default_signals,
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self._lines: queue.Queue = queue.Queue()
        self._out: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._out.append(line)
            self._lines.put(line)
        self._lines.put(None)

    def output(self) -> str:
        if self.proc.poll() is not None:
            self._reader.join(10)
        return "".join(self._out)

    def wait_for(self, pattern: str, timeout: float = START_TIMEOUT_S) -> re.Match:
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                pytest.fail(f"no line matching {pattern!r} within {timeout:g} s:\n{self.output()}")
            try:
                line = self._lines.get(timeout=remaining)
            except queue.Empty:
                continue
            if line is None:
                pytest.fail(f"the app exited ({self.proc.wait()}) before {pattern!r}:\n{self.output()}")
            match = re.search(pattern, line)
            if match:
                return match

    def tree(self) -> list:
        """The app's process and its children (the rerun server)."""
        p = psutil.Process(self.proc.pid)
        return [p, *p.children(recursive=True)]

    def listening(self) -> set[tuple[str, int]]:
        """(address, port) of every socket the app or a child listens on."""
        found = set()
        for p in self.tree():
            for c in p.net_connections(kind="inet"):
                if c.status == psutil.CONN_LISTEN:
                    found.add((c.laddr.ip, c.laddr.port))
        return found

    def kill(self) -> None:
        """Clean up after a failed test: the app and whatever it left."""
        try:
            procs = self.tree()
        except psutil.NoSuchProcess:
            procs = []
        for p in reversed(procs):
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(30)


def _alive(p) -> bool:
    try:
        return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def port_free(port: int) -> bool:
    """Nothing accepts on ``port`` and a new server could bind it (as servers do, SO_REUSEADDR:
    the served connections may linger in TIME_WAIT)."""
    with socket.socket() as s:
        s.settimeout(1.0)
        if s.connect_ex((LOOPBACK, port)) == 0:
            return False
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((LOOPBACK, port))
        except OSError:
            return False
    return True


def _get(url: str) -> int:
    with urllib.request.urlopen(url, timeout=30) as page:
        return page.status


def stop_and_check(app: App, sig: int, expected_code: int, children: int | None = None,
                   within_s: float = STOP_WITHIN_S) -> str:
    """Send ``sig`` to a serving app; within ``within_s`` it must exit with ``expected_code``,
    every port it listened on must be free and no child left running. -> its output."""
    procs = app.tree()
    kids = procs[1:]
    if children is not None:
        assert len(kids) == children, [k.cmdline() for k in kids]
    listening = app.listening()
    assert listening and {ip for ip, _ in listening} == {LOOPBACK}, listening  # served on loopback only
    ports = sorted(port for _, port in listening)
    start = time.monotonic()
    app.proc.send_signal(sig)
    try:
        code = app.proc.wait(within_s)
    except subprocess.TimeoutExpired:
        pytest.fail(f"still running {within_s:g} s after {signal.Signals(sig).name}:\n{app.output()}")
    while True:
        busy = [p for p in ports if not port_free(p)]
        left = [k for k in kids if _alive(k)]
        if not busy and not left:
            break
        if time.monotonic() - start > within_s:
            pytest.fail(f"{within_s:g} s after {signal.Signals(sig).name}: ports {busy} still taken, "
                        f"children left: {[k.pid for k in left]}\n{app.output()}")
        time.sleep(0.1)
    out = app.output()
    assert code == expected_code, out
    assert "Traceback" not in out, out
    return out


def _rerun_ports(url: str) -> set[int]:
    """The web and gRPC ports in a printed web-viewer URL."""
    return {int(p) for p in re.findall(r"127\.0\.0\.1:(\d+)", unquote(url))}


# ---------------------------------------------------------------------------------------------
# The serving apps
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("sig", [pytest.param(signal.SIGINT, id="SIGINT (reference)"), *STOP_SIGNALS])
def test_label_stepper_serve_stops_on(sig, tmp_path):
    app = App("-m", "apps.label_stepper", "--synthetic", "3", "--size", "160x120", "--serve", "--port", "0",
              "--web-viewer-port", "0", "--save", str(tmp_path / "served.rrd"))
    try:
        url = app.wait_for(r"serving on 127\.0\.0\.1 only: open (\S+)").group(1)
        hint = app.wait_for(r"\(Ctrl-C stops\)").string
        assert _get(url) == 200
        assert _rerun_ports(url) <= {port for _, port in app.listening()}
        # the SSH hint forwards every port the page uses (the page's and its data's)
        tunnels = {(int(a), int(b)) for a, b in re.findall(r"-L (\d+):127\.0\.0\.1:(\d+)", hint)}
        assert {a for a, b in tunnels if a == b} == _rerun_ports(url)
        out = stop_and_check(app, sig, expected_code=0, children=1)  # the rerun server
    finally:
        app.kill()
    assert out.rstrip().endswith("stopped")
    assert (tmp_path / "served.rrd").stat().st_size > 0


def test_a_hung_up_terminal_stops_the_stepper_as_ctrl_c(tmp_path):
    """SIGHUP as a terminal sends it: the app's stdout and stderr are that terminal, gone by then
    (writes would fail with EIO); it still exits 0 with the port free and no child left."""
    import pty

    master, slave = pty.openpty()
    args = [sys.executable, "-m", "apps.label_stepper", "--synthetic", "3", "--size", "160x120", "--serve", "--port", "0",
            "--web-viewer-port", "0", "--save", str(tmp_path / "served.rrd")]
    env = {**os.environ, "RERUN_ANALYTICS": "off", "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(args, cwd=REPO, env=env, preexec_fn=_default_signals, stdin=subprocess.DEVNULL,
                            stdout=slave, stderr=slave)
    os.close(slave)
    seen, deadline = b"", time.monotonic() + START_TIMEOUT_S
    try:
        while b"(Ctrl-C stops)" not in seen:
            assert time.monotonic() < deadline and proc.poll() is None, seen.decode(errors="replace")
            try:
                seen += os.read(master, 4096)
            except OSError:
                break
        tree = [psutil.Process(proc.pid), *psutil.Process(proc.pid).children(recursive=True)]
        ports = sorted({c.laddr.port for p in tree for c in p.net_connections(kind="inet") if c.status == psutil.CONN_LISTEN})
        os.close(master)  # the terminal is gone ...
        master = None
        proc.send_signal(signal.SIGHUP)  # ... and says so
        assert proc.wait(STOP_WITHIN_S) == 0
        start = time.monotonic()
        while [p for p in ports if not port_free(p)] or [k for k in tree[1:] if _alive(k)]:
            assert time.monotonic() - start < STOP_WITHIN_S, ports
            time.sleep(0.1)
    finally:
        if master is not None:
            os.close(master)
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    assert (tmp_path / "served.rrd").stat().st_size > 0


@pytest.mark.parametrize("sig", STOP_SIGNALS)
def test_attention_inspector_serve_stops_on(sig, tmp_path):
    app = App("-m", "apps.attention_inspector", "--untrained", "--config", "official-tiny", "--serve", "--port", "0",
              "--web-viewer-port", "0", "--save", str(tmp_path / "served.rrd"))
    try:
        url = app.wait_for(r"serving on 127\.0\.0\.1 only: open (\S+)").group(1)
        app.wait_for(r"\(Ctrl-C stops\)")
        assert _get(url) == 200
        out = stop_and_check(app, sig, expected_code=0, children=1)
    finally:
        app.kill()
    assert out.rstrip().endswith("stopped")


@pytest.mark.parametrize("sig", STOP_SIGNALS)
def test_camera_viewer_stops_on(sig):
    app = App("-m", "apps.camera_viewer", "--port", "0", "--exit-after", "600")
    try:
        url = app.wait_for(r"camera viewer: (http://127\.0\.0\.1:\d+/)").group(1)
        assert _get(url) == 200
        out = stop_and_check(app, sig, expected_code=0, children=0)
    finally:
        app.kill()
    assert out.rstrip().endswith("camera viewer: stopped")


def _train(out_dir, *flags: str) -> App:
    from test_train_views import FAST

    return App("-m", "apps.cli", "train", "--out", str(out_dir), "--rerun", "--serve", "--rerun-port", "0",
               "--web-viewer-port", "0", "--viser", "--port", "0", *[f"--set={s}" for s in FAST], *flags)


@pytest.mark.parametrize("sig", STOP_SIGNALS)
def test_train_views_holding_after_the_run_stop_on(sig, tmp_path):
    """After a successful run ``--serve`` holds the views; the signal ends the hold (exit 0)."""
    app = _train(tmp_path / "run")
    try:
        app.wait_for(r"ctrlc train: done at step")
        url = app.wait_for(r"^serving on 127\.0\.0\.1 only: open (\S+)").group(1)
        app.wait_for(r"\(Ctrl-C stops\)")
        assert _get(url) == 200
        stop_and_check(app, sig, expected_code=0, children=1)
    finally:
        app.kill()


@pytest.mark.parametrize("sig", STOP_SIGNALS)
def test_train_views_during_training_stop_on(sig, tmp_path):
    """During training the signal is the engine's stop request (finish the step, save, exit 130),
    then the views close: the rerun server and the viser port are gone too."""
    app = _train(tmp_path / "run", "--set=epochs=100000")
    try:
        app.wait_for(r"rerun view: serving on 127\.0\.0\.1 only, live: open")
        app.wait_for(r"epoch 0 step 0: val")  # inside the training loop
        # the step in flight finishes and is saved first: more time than a server alone needs
        out = stop_and_check(app, sig, expected_code=130, children=1, within_s=TRAIN_STOP_WITHIN_S)
    finally:
        app.kill()
    assert "ctrlc train: interrupted at step" in out and (tmp_path / "run" / "last.pth").is_file()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux only")
def test_the_rerun_server_dies_with_a_killed_parent(tmp_path):
    app = App("-m", "apps.label_stepper", "--synthetic", "3", "--size", "160x120", "--serve", "--port", "0",
              "--web-viewer-port", "0", "--save", str(tmp_path / "served.rrd"),
              env={"TMPDIR": str(tmp_path)})  # the killed app cannot remove its viewer's temporary home
    try:
        url = app.wait_for(r"serving on 127\.0\.0\.1 only: open (\S+)").group(1)
        server = app.tree()[1:]
        assert len(server) == 1
        app.proc.kill()  # SIGKILL: no finally runs in the app
        app.proc.wait(30)
        deadline = time.monotonic() + STOP_WITHIN_S
        while (_alive(server[0]) or not all(port_free(p) for p in _rerun_ports(url))) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(server[0])
        assert all(port_free(p) for p in _rerun_ports(url))
    finally:
        app.kill()


def test_stop_signals_follow_the_sigint_handler_in_force():
    """In the process: SIGTERM raises KeyboardInterrupt; under another SIGINT handler (the
    training engine's stop request) SIGHUP calls that handler; afterwards both are restored."""
    from apps.signals import interrupt_exit_code, stop_signals_as_ctrl_c

    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGHUP)}
    if any(h is not signal.SIG_DFL for h in before.values()):
        pytest.skip(f"this test process runs with non-default SIGTERM / SIGHUP handlers: {before}")
    if threading.current_thread() is not threading.main_thread():
        pytest.skip("signal handlers are installed from the main thread only")
    with stop_signals_as_ctrl_c():
        assert all(signal.getsignal(s) is not signal.SIG_DFL for s in before)  # else the signals below would kill pytest
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler runs at the next bytecode
        assert interrupt_exit_code() == 128 + signal.SIGTERM == 143  # as a shell reports a SIGTERM
        got = []
        saved = signal.signal(signal.SIGINT, lambda signum, frame: got.append(signum))
        try:
            os.kill(os.getpid(), signal.SIGHUP)
            deadline = time.monotonic() + 5
            while not got and time.monotonic() < deadline:
                time.sleep(0.01)
        finally:
            signal.signal(signal.SIGINT, saved)
        assert got == [signal.SIGHUP] and interrupt_exit_code() == 129
    assert {s: signal.getsignal(s) for s in before} == before


# ---------------------------------------------------------------------------------------------
# Output folders, and the sink flags without rerun
# ---------------------------------------------------------------------------------------------


def test_prepare_output_creates_the_folder_and_says_so_once(tmp_path, capsys):
    from ctrlc_viz import outputs

    target = tmp_path / "a" / "b" / "x.rrd"
    assert outputs.prepare_output(target, "--save") == target and target.parent.is_dir()
    assert capsys.readouterr().err == f"created folder {tmp_path / 'a'} for --save\n"
    outputs.prepare_output(target, "--save")  # exists now: nothing said
    outputs.prepare_output(tmp_path / "quiet" / "x.rrd")  # an app's default path: created quietly
    assert capsys.readouterr().err == "" and (tmp_path / "quiet").is_dir()
    (tmp_path / "file").write_text("x")
    with pytest.raises(OSError, match=r"cannot create folder .*file.* for --png: ") as info:
        outputs.prepare_output(tmp_path / "file" / "x.png", "--png")
    assert "\n" not in str(info.value)


def test_train_views_save_into_a_new_folder_says_so(tmp_path, monkeypatch, capsys):
    from apps import cli
    from ctrlc_core import train as T
    from test_train_views import FAST

    result = types.SimpleNamespace(status="done", step=4, epoch=1, checkpoint="last.pth", run_dir=str(tmp_path / "run"))
    monkeypatch.setattr(T, "train", lambda cfg, hooks=(), **kw: result)
    save = tmp_path / "new" / "deeper" / "live.rrd"
    assert cli.main(["train", "--out", str(tmp_path / "run"), "--rerun", "--save", str(save), *[f"--set={s}" for s in FAST]]) == 0
    err = capsys.readouterr().err
    assert f"created folder {tmp_path / 'new'} for --save\n" in err
    assert save.parent.is_dir()


def test_sink_flags_are_rerun_s_own_and_need_no_import_of_rerun():
    """``ctrlc --help`` adds the training views' flags: importing them must not import rerun;
    the flags are those of ``rr.script_add_args`` (same names, destinations and defaults)."""
    code = ("import sys, argparse; import apps.train_views as tv, ctrlc_viz.rerun_sinks as rs; "
            "tv.add_view_args(argparse.ArgumentParser()); print('rerun' in sys.modules)")
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.strip() == "False", done.stderr

    import argparse

    import rerun as rr

    from ctrlc_viz import rerun_sinks

    theirs, ours = argparse.ArgumentParser(), argparse.ArgumentParser()
    rr.script_add_args(theirs)
    rerun_sinks.add_rerun_script_args(ours)

    def flags(p):
        return {(tuple(a.option_strings), a.dest, a.default, a.nargs, a.type) for a in p._actions}

    assert flags(ours) == flags(theirs)
