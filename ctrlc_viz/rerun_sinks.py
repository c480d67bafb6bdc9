"""Where the apps' recordings go: Rerun's standard sink flags, with loopback-only serving.

``add_sink_args`` adds Rerun's own flags (``rr.script_add_args``: ``--headless``, ``--connect``,
``--url``, ``--serve``, ``--save``, ``--stdout``) plus ``--spawn`` (the native viewer, when there
is a display) and the two ports of ``--serve``. ``setup`` starts the recording:

- ``--connect [--url URL]``: stream to a running viewer; ``--stdout``: to standard output;
- ``--spawn`` with a display: a native viewer;
- otherwise (``--save PATH``, ``--headless``, no flag, or ``--spawn`` without a display): an
  ``.rrd`` file (``--save`` or the app's default path); ``finish`` prints how to open it;
- ``--serve``: the same file, then served by :class:`LoopbackViewer` on 127.0.0.1 only; with
  ``live=True`` (a training run) the loopback server starts first and the recording streams to
  it while it is also saved, so the page shows the run as it happens.

``rr.serve_grpc`` / ``rr.serve_web_viewer`` listen on every interface, so ``--serve`` runs the
bundled CLI (``rerun --serve-web --bind 127.0.0.1 ...``) with a throwaway HOME whose analytics
are disabled first, behind a small loopback proxy that adds a Content-Security-Policy: the web
viewer's own requests to outside hosts (fonts, release checks, telemetry) are refused by the
browser, so nothing leaves the machine. The server is a child process in its own process group:
:meth:`LoopbackViewer.close` ends it, and on Linux it also gets SIGTERM when this process dies.

``rerun`` is imported only when a recording starts (``ctrlc --help`` stays fast).
"""

from __future__ import annotations

import argparse
import http.client
import http.server
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from datetime import timedelta
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import quote

from .outputs import prepare_output  # noqa: F401 (the apps' --save policy; re-exported)

if TYPE_CHECKING:
    import rerun as rr

DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
LOOPBACK = "127.0.0.1"


def add_sink_args(parser: argparse.ArgumentParser, grpc_port_flag: str = "--port") -> None:
    """Rerun's standard sink flags, ``--spawn`` and the ports of ``--serve`` (the gRPC port's
    flag is ``grpc_port_flag``; its value is ``args.port`` either way)."""
    add_rerun_script_args(parser)
    parser.add_argument("--spawn", action="store_true", help="open the native Rerun viewer (needs a display; else save)")
    parser.add_argument(grpc_port_flag, dest="port", type=int, default=DEFAULT_GRPC_PORT,
                        help=f"--serve: gRPC port on 127.0.0.1 (default {DEFAULT_GRPC_PORT}; 0 = any free port)")
    parser.add_argument("--web-viewer-port", type=int, default=DEFAULT_WEB_PORT,
                        help=f"--serve: web viewer port on 127.0.0.1 (default {DEFAULT_WEB_PORT}; 0 = any free port)")


def add_rerun_script_args(parser: argparse.ArgumentParser) -> None:
    """The flags of ``rr.script_add_args`` (same names and defaults), without importing rerun."""
    parser.add_argument("--headless", action="store_true", help="open no viewer: save the recording (see --save) and print how to open it")
    parser.add_argument("--connect", dest="connect", action="store_true", help="stream to a Rerun viewer already running (at --url)")
    parser.add_argument("--serve", dest="serve", action="store_true",
                        help="serve the web viewer on 127.0.0.1 only and print its URL (nothing opens by itself)")
    parser.add_argument("--url", type=str, default=None, help="--connect: the viewer's gRPC URL (default: Rerun's local one)")
    parser.add_argument("--save", type=str, default=None, help="save the recording to this .rrd file")
    parser.add_argument("--stdout", dest="stdout", action="store_true",
                        help="Log data to standard output, to be piped into a Rerun Viewer")


def has_display() -> bool:
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


@dataclass
class Sink:
    """Where this run's recording goes: ``kind`` in {"save", "serve", "connect", "stdout",
    "spawn"}; ``path`` of the .rrd for "save" and "serve"; ``notes`` to print."""

    kind: str
    path: Path | None = None
    notes: list = field(default_factory=list)
    viewer: "LoopbackViewer | None" = None  # live --serve: the server already running


def batcher():
    """One frame's rows of an entity go into one chunk even when logging it takes a while (the
    default flushes every 200 ms; each chunk carries its own schema, so one-row chunks triple the
    file size)."""
    import rerun as rr

    return rr.ChunkBatcherConfig(flush_tick=timedelta(seconds=2), flush_num_bytes=8 << 20)


def __getattr__(name: str):
    if name == "BATCHER":  # the old constant, built on first use (bench/bench_rerun_log.py)
        return batcher()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def new_recording(application_id: str) -> rr.RecordingStream:
    """The app's recording, global and thread default, in strict mode (logging errors raise).
    Rows carry only the apps' timelines (stage, layer, frame): no log_time / log_tick, which
    would add a timeline that means nothing here."""
    import rerun as rr

    rr.set_strict_mode(True)
    rec = rr.RecordingStream(application_id, make_default=True, make_thread_default=True, batcher_config=batcher())
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    return rec


def sink_path(args: argparse.Namespace, default_save: str | Path) -> Path | None:
    """The .rrd this run writes (None when it streams), before anything is opened."""
    if args.stdout or args.connect or (args.spawn and has_display() and not args.serve):
        return None
    return Path(args.save or default_save)


def setup(args: argparse.Namespace, application_id: str, blueprint, default_save: str | Path, live: bool = False,
          out=None) -> Sink:
    """A new recording and the sink the flags ask for (see the module docstring). Raises OSError
    (one line) when the .rrd cannot be created or a port of ``--serve`` is taken. ``live``:
    ``--serve`` streams to a loopback server started now (and saves the .rrd too). A missing
    folder of ``--save`` is created, and said so on ``out`` (stderr)."""
    import rerun as rr

    flag = "--save" if args.save else None
    if args.serve:  # fail before anything is written
        free_port(args.port)
        free_port(args.web_viewer_port)
    if args.serve and live:
        path = Path(args.save or default_save)
        _touch(path, flag, out)
        viewer = LoopbackViewer(None, grpc_port=args.port, web_port=args.web_viewer_port).start()
        try:
            rec = new_recording(application_id)
            rec.set_sinks(rr.GrpcSink(viewer.grpc_url), rr.FileSink(str(path)), default_blueprint=blueprint)
        except BaseException:
            viewer.close()  # never leave the server running
            raise
        return Sink("serve", path, viewer=viewer)
    rec = new_recording(application_id)
    if args.stdout:
        rec.stdout(default_blueprint=blueprint)
        return Sink("stdout")
    if args.connect:
        rec.connect_grpc(args.url, default_blueprint=blueprint)
        return Sink("connect")
    path = sink_path(args, default_save)
    if path is None:
        rec.spawn(default_blueprint=blueprint)
        return Sink("spawn")
    notes = ["no display: saving instead of --spawn"] if args.spawn and not has_display() else []
    _touch(path, flag, out)
    rec.save(str(path), default_blueprint=blueprint)
    return Sink("serve" if args.serve else "save", path, notes)


def _touch(path: Path, flag: str | None = None, out=None) -> None:
    prepare_output(path, flag, out)
    try:
        with open(path, "ab"):
            pass
    except OSError as err:
        raise OSError(f"cannot write {path}: {err.strerror or err}") from None


def rerun_cli() -> str:
    """The ``rerun`` executable of this environment: the binary bundled with the SDK
    (``rerun_cli/rerun``; the ``rerun`` script only starts it as a child), else ``rerun``."""
    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).with_name("rerun" + (".exe" if sys.platform.startswith("win") else ""))
        if binary.exists():
            return str(binary)
    except ImportError:
        pass
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else (shutil.which("rerun") or "rerun")


def finish(sink: Sink, args: argparse.Namespace, out=None, open_at: tuple[str, int] | None = None) -> int:
    """Close the recording; for a saved file print how to open it; for ``--serve`` serve it on
    loopback, print the URL and block until Ctrl-C. ``open_at=(timeline, time)``: the URL and the
    hint open the recording there. -> the app's exit code: 0, or 2 with a one-line error when the
    server cannot start (the recording stays saved)."""
    try:
        _finish(sink, args, out or sys.stdout, open_at)
    except OSError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def _finish(sink: Sink, args: argparse.Namespace, out, open_at) -> None:
    import rerun as rr

    rr.disconnect()  # flushes and finishes the file
    for note in sink.notes:
        print(f"note: {note}", file=out)
    if sink.kind == "save":
        print(f"wrote {sink.path}\n{open_hint(sink.path, open_at)}", file=out)
    elif sink.kind == "serve":
        print(f"wrote {sink.path}", file=out)
        viewer = sink.viewer or LoopbackViewer(sink.path, grpc_port=args.port, web_port=args.web_viewer_port)
        viewer.open_at = open_at
        serve_until_stopped(viewer, out)


def _command(name: str) -> str:
    """How to call the console script ``name`` of this environment as the user can type it:
    its bare name when that is what PATH finds, else its path (relative to the working folder
    when inside it)."""
    import shutil

    exe = Path(sys.executable).parent / name
    found = shutil.which(name)
    if found and exe.exists() and Path(found).resolve() == exe.resolve():
        return name
    if not exe.exists():
        return name
    try:
        return str(exe.absolute().relative_to(Path.cwd()))
    except ValueError:
        return str(exe.absolute())


def open_hint(path, open_at: tuple[str, int] | None = None) -> str:
    """How to look at a saved recording: ``ctrlc view`` serves it to the web viewer on loopback
    (no display needed; ``--at`` opens it at ``open_at``); Rerun's native viewer needs one."""
    at = f" --at {open_at[0]}={int(open_at[1])}" if open_at else ""
    return (f"open it with: {_command('ctrlc')} view {path}{at}   (the web viewer on 127.0.0.1; with a display, "
            f"{_command('rerun')} {path} opens Rerun's native viewer)")


def serve_until_stopped(viewer: "LoopbackViewer", out=None) -> None:
    """Start ``viewer``, print its URL and what to do with it, and serve until Ctrl-C (or a
    signal acting as one) or until the server dies. Raises OSError when it cannot start."""
    out = out or sys.stdout
    with viewer:
        print(f"serving on 127.0.0.1 only: open {viewer.url}\n"
              f"in a browser on this machine; from another one, tunnel both ports (the page {viewer.web_port}, its data "
              f"{viewer.grpc_port}): ssh -L {viewer.web_port}:127.0.0.1:{viewer.web_port} -L {viewer.grpc_port}:127.0.0.1:"
              f"{viewer.grpc_port} THIS_HOST (Ctrl-C stops)", file=out, flush=True)
        try:
            while viewer.alive():
                time.sleep(0.5)
            print("the rerun server stopped", file=out)
        except KeyboardInterrupt:
            print("stopped", file=out)


# ---------------------------------------------------------------------------------------------
# Loopback-only web viewer
# ---------------------------------------------------------------------------------------------


def free_port(port: int = 0, host: str = LOOPBACK) -> int:
    """``port`` if it can be bound on ``host`` (any free port for 0); OSError otherwise."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError:
            raise OSError(f"port {port} on {host} is in use (pass 0 for any free port)") from None
        return s.getsockname()[1]


def _wait_for_port(port: int, proc: subprocess.Popen, timeout_s: float) -> None:
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        if proc.poll() is not None:
            raise OSError(f"the rerun server exited with code {proc.returncode}")
        try:
            with socket.create_connection((LOOPBACK, port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise OSError(f"the rerun server did not listen on port {port} within {timeout_s:g} s")


def content_security_policy(grpc_port: int) -> str:
    """Same origin plus the loopback gRPC proxy; nothing else may be fetched."""
    return ("default-src 'self'; script-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval' blob:; "
            "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; font-src 'self' data:; "
            f"worker-src 'self' blob:; connect-src 'self' http://{LOOPBACK}:{grpc_port}")


_HOP_BY_HOP = {"connection", "keep-alive", "transfer-encoding", "content-length", "content-security-policy", "server", "date"}


OPEN_AT_SCRIPT = "ctrlc-open-at.js"  # served beside the viewer's page, which loads it (see web/open_at.js)
_PAGES = ("/", "/index.html")


def _open_at_js() -> bytes:
    return (Path(__file__).with_name("web") / "open_at.js").read_bytes()


def _with_open_at(page: bytes) -> bytes:
    """The viewer's page with ``web/open_at.js`` loaded at its end (it acts on a ``#when=`` fragment only)."""
    tag = f'<script src="{OPEN_AT_SCRIPT}"></script>'.encode()
    return page.replace(b"</body>", tag + b"</body>", 1) if b"</body>" in page else page + tag


def _proxy_handler(upstream_port: int, csp: str):
    class Handler(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 (http.server's naming)
            self._forward(send_body=True)

        def do_HEAD(self):  # noqa: N802
            self._forward(send_body=False)

        def _send(self, status: int, headers: list, body: bytes, send_body: bool) -> None:
            self.send_response(status)
            for k, v in headers:
                if k.lower() not in _HOP_BY_HOP:
                    self.send_header(k, v)
            self.send_header("Content-Security-Policy", csp)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            if send_body:
                self.wfile.write(body)

        def _forward(self, send_body: bool) -> None:
            route = self.path.split("?", 1)[0].split("#", 1)[0]
            if route == "/" + OPEN_AT_SCRIPT:
                self._send(200, [("Content-Type", "text/javascript; charset=utf-8"), ("Cache-Control", "no-cache")],
                           _open_at_js(), send_body)
                return
            page = route in _PAGES
            conn = http.client.HTTPConnection(LOOPBACK, upstream_port, timeout=60)
            try:
                keep = ("accept",) if page else ("accept", "accept-encoding", "range")  # the page: whole and plain, to edit
                headers = {k: v for k, v in self.headers.items() if k.lower() in keep}
                conn.request("GET" if page else self.command, self.path, headers=headers)  # HEAD of the page: its edited length
                resp = conn.getresponse()
                body = resp.read()
                length = str(len(body))
                if page and resp.status == 200 and not resp.getheader("Content-Encoding"):
                    body = _with_open_at(body)
                    length = str(len(body))
                elif self.command == "HEAD":
                    length = resp.getheader("Content-Length") or "0"
                self.send_response(resp.status)
                for k, v in resp.getheaders():
                    if k.lower() not in _HOP_BY_HOP:
                        self.send_header(k, v)
                self.send_header("Content-Security-Policy", csp)
                self.send_header("Content-Length", length)
                self.end_headers()
                if send_body:
                    self.wfile.write(body)
            except (OSError, http.client.HTTPException):
                self.send_error(502, "rerun web viewer unreachable")
            finally:
                conn.close()

        def log_message(self, *args):  # quiet
            pass

    return Handler


def _die_with_parent():
    """A ``preexec_fn`` (Linux; None elsewhere or off the main thread) under which the child gets
    SIGTERM when this process dies, however it dies. PR_SET_PDEATHSIG follows the thread that
    forks, hence the main thread only."""
    if not sys.platform.startswith("linux") or threading.current_thread() is not threading.main_thread():
        return None
    import ctypes

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent = os.getpid()

    def preexec():
        prctl(1, signal.SIGTERM, 0, 0, 0)  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died before the line above
            os._exit(1)

    return preexec


def _stop_group(proc: subprocess.Popen) -> None:
    """Terminate the process group ``proc`` leads (then kill it if it lingers)."""
    for sig, wait in ((signal.SIGTERM, 10), (signal.SIGKILL, 10)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait)
            break
        except subprocess.TimeoutExpired:
            continue
    proc.poll()


class LoopbackViewer:
    """Serve an .rrd to the Rerun web viewer on 127.0.0.1 only (see the module docstring).

    ``with LoopbackViewer(path) as v: print(v.url)``; ``grpc_port`` / ``web_port`` 0 pick free
    ports; ``open_at=(timeline, time)``: :attr:`url` opens the recording there. Raises OSError (one line) when a port is taken or the server does not start.
    ``rrd_path=None``: a live server with no file; a recording streams to it at :attr:`grpc_url`.
    """

    def __init__(self, rrd_path: str | Path | None, grpc_port: int = 0, web_port: int = 0, start_timeout_s: float = 30.0,
                 open_at: tuple[str, int] | None = None):
        self.rrd_path = None if rrd_path is None else Path(rrd_path)
        self.open_at = open_at  # (timeline, sequence time): where :attr:`url` opens
        self.grpc_port = free_port(grpc_port)
        self.web_port = free_port(web_port)
        self.start_timeout_s = start_timeout_s
        self._home = None
        self._proc = None
        self._proxy = None

    @property
    def url(self) -> str:
        """The page to open: the web viewer, connected to the loopback gRPC proxy (at ``open_at``)."""
        return self.url_at(*self.open_at) if self.open_at else self.url_at()

    @property
    def grpc_url(self) -> str:
        """Where recordings stream to (``rr.GrpcSink``) and the web viewer reads from."""
        return f"rerun+http://{LOOPBACK}:{self.grpc_port}/proxy"

    def url_at(self, timeline: str | None = None, value: int | None = None) -> str:
        """The page; with ``timeline`` and ``value`` (a sequence time >= 0) it opens there, paused
        (the page's ``#when=TIMELINE@VALUE``, which ``web/open_at.js`` hands to the viewer)."""
        page = f"http://{LOOPBACK}:{self.web_port}/?url=" + quote(self.grpc_url, safe="")
        if timeline is None:
            return page
        if value is None or not 0 <= int(value) < 2**63:
            raise ValueError(f"the time to open at must be a sequence index in [0, 2^63), got {value}")
        return page + f"#when={quote(str(timeline), safe='')}@{int(value)}"

    def start(self) -> "LoopbackViewer":
        if self._proc is not None:  # already serving (a live sink started it)
            return self
        if self.rrd_path is not None and not self.rrd_path.is_file():
            raise OSError(f"{self.rrd_path}: no such recording")
        self._home = tempfile.mkdtemp(prefix="ctrlc-rerun-home-")
        env = {**os.environ, "HOME": self._home, "XDG_CONFIG_HOME": f"{self._home}/.config",
               "XDG_DATA_HOME": f"{self._home}/.local/share", "XDG_CACHE_HOME": f"{self._home}/.cache", "RERUN_ANALYTICS": "off"}
        cli = rerun_cli()
        subprocess.run([cli, "analytics", "disable"], env=env, capture_output=True, timeout=60, check=False)
        internal = free_port(0)
        self._log = open(Path(self._home) / "rerun.log", "wb")
        self._proc = subprocess.Popen([cli, "--serve-web", "--bind", LOOPBACK, "--port", str(self.grpc_port),
                                       "--web-viewer-port", str(internal), *([] if self.rrd_path is None else [str(self.rrd_path)])],
                                      env=env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                      start_new_session=True,  # its own process group: close() ends all of it
                                      preexec_fn=_die_with_parent())
        try:
            _wait_for_port(internal, self._proc, self.start_timeout_s)
            _wait_for_port(self.grpc_port, self._proc, self.start_timeout_s)
            self._proxy = http.server.ThreadingHTTPServer((LOOPBACK, self.web_port),
                                                          _proxy_handler(internal, content_security_policy(self.grpc_port)))
        except BaseException:
            self.close()
            raise
        self._proxy.daemon_threads = True
        threading.Thread(target=self._proxy.serve_forever, daemon=True).start()
        return self

    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def close(self) -> None:
        """Stop the server (first: a second Ctrl-C / SIGTERM meanwhile must not leave it running),
        then the proxy."""
        try:
            if self._proc is not None:
                proc, self._proc = self._proc, None
                try:
                    _stop_group(proc)
                finally:
                    if proc.poll() is None:  # interrupted while stopping it
                        try:
                            os.killpg(proc.pid, signal.SIGKILL)
                        except OSError:
                            pass
                    self._log.close()
        finally:
            if self._proxy is not None:
                proxy, self._proxy = self._proxy, None
                proxy.shutdown()
                proxy.server_close()
            if self._home is not None:
                shutil.rmtree(self._home, ignore_errors=True)
                self._home = None

    def __enter__(self) -> "LoopbackViewer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()
