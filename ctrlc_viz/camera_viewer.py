"""The camera viewer: one object that owns the viser server, the scene of one camera pair
(:class:`viser_scene.CameraScene`), the GUI panels (``viser_gui``) and the state they share.

Threads: viser runs GUI callbacks in its own threads (or, when Python sets a handle's value, in
the caller's). Callbacks only read widgets and queue work; ONE worker thread loads sources,
re-renders views, calibrates and redraws, and redraw requests coalesce (a request that a newer
one has overtaken is dropped), so dragging a slider never waits for a render. State shared with
the callbacks sits behind ``self._lock``.

What the sliders mean depends on the source (``view_sources``): for a fixed image (a file, a York
Urban record) they are the PREDICTION, a camera hypothesis that starts at the calibrator's
estimate; for a re-rendered source (a synthetic scene, a panorama) they are the TRUE camera, the
view is rendered from it, and the calibrator's estimate on each new view is the prediction.
"""

from __future__ import annotations

import contextlib
import io
import sys
import threading
import warnings
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ctrlc_core import camera
from ctrlc_core.data import view_sources
from ctrlc_core.imageio import LoadedImage, downscale

from .camera_overlay import DEFAULT_MAX_SIDE as OVERLAY_MAX_SIDE
from .camera_overlay import camera_pair_overlay
from .viser_gui import CameraSliders, ImagePanel, Legend, Readout, SourcePanel, SourceRequest, wrappable
from .viser_scene import CameraScene, as_camera, setup_world


REST_CAMERA = camera.CameraGeometry.from_degrees(640, 480, 0.0, 0.0, 60.0)  # where the sliders start without a camera


def open_source(request: SourceRequest):
    """A ``SourceRequest`` -> a ``view_sources`` source; one-line ``ValueError`` for bad input."""
    if request.kind == "synthetic":
        return view_sources.SyntheticSource(int(request.seed))
    if not request.path:
        raise ValueError(f"{request.kind}: no path given")
    if request.kind == "image file":
        return view_sources.image_file_source(request.path)
    if request.kind == "York Urban":
        return view_sources.york_urban_source(request.path, int(request.index))
    if request.kind == "panorama":
        return view_sources.panorama_source(request.path)
    raise ValueError(f"unknown source kind {request.kind!r}")


def start_server(host: str, port: int, label: str = "ctrlc camera viewer"):
    """A ``viser.ViserServer`` on ``host``:``port`` (viser takes the next free port when that one
    is taken: read ``get_port()``), without viser's banner: the app prints its own line."""
    import viser

    with contextlib.redirect_stdout(io.StringIO()):
        return viser.ViserServer(host=host, port=port, label=label)


def server_url(host: str, port: int) -> str:
    """The page of a server bound to ``host``:``port`` (a wildcard address: its loopback)."""
    host = {"0.0.0.0": "127.0.0.1", "": "127.0.0.1", "::": "[::1]"}.get(host, host)
    host = f"[{host}]" if ":" in host and not host.startswith("[") else host
    return f"http://{host}:{int(port)}/"


def stop_server(server) -> None:
    """Stop a server from :func:`start_server` (quietly: viser prints a line when it stops)."""
    with contextlib.redirect_stdout(io.StringIO()):
        server.stop()


class _Worker:
    """One thread for all slow work. ``submit(fn)`` queues any job; ``submit_redraw(fn)`` queues a
    redraw that is dropped when a newer redraw was asked for before it started; ``fn(token)``
    can ask ``superseded(token)`` between its stages. ``wait_idle`` waits until nothing is queued."""

    def __init__(self, on_error=None):
        self._on_error = on_error
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="camera-viewer")
        self._cond = threading.Condition()
        self._pending = 0
        self._generation = 0
        self._closed = False
        self.errors: list[BaseException] = []

    def _run(self, fn, *args) -> None:
        try:
            fn(*args)
        except BaseException as err:  # noqa: BLE001 - kept for wait_idle and reported, never raised in the pool
            self.errors.append(err)
            if self._on_error is not None:
                self._on_error(err)
        finally:
            with self._cond:
                self._pending -= 1
                self._cond.notify_all()

    def submit(self, fn) -> None:
        with self._cond:
            self._pending += 1
        self._pool.submit(self._run, fn)

    def submit_redraw(self, fn) -> None:
        with self._cond:
            self._generation += 1
            token = self._generation
            self._pending += 1
        self._pool.submit(self._run, lambda: None if self.superseded(token) else fn(token))

    def superseded(self, token: int) -> bool:
        """A newer redraw was asked for, or the worker is stopping."""
        with self._cond:
            return token != self._generation or self._closed

    def wait_idle(self, timeout: float = 30.0) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self._pending == 0, timeout)

    def stop(self, wait: bool = True) -> None:
        """Drop the queued jobs; ``wait``: also wait for the running one."""
        with self._cond:
            self._closed = True
        self._pool.shutdown(wait=wait, cancel_futures=True)


class ServedPage:
    """What an object owning a viser ``server`` bound to ``host`` tells about it."""

    server: object
    host: str

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        return server_url(self.host, self.port)

    def num_clients(self) -> int:
        return len(self.server.get_clients())


def route_line(cal) -> str:
    """Which route answered and how sure it is: ``auto:classical, confidence 0.97 (the classical
    estimator answered (ok); the only route run)``, or with the candidates when several ran:
    ``...; candidates: classical too_few_lines 0.00, network ok 0.46)``."""
    conf = f", confidence {cal.confidence:.2f}" if cal.confidence is not None else ""
    auto = cal.extras.get("auto") if cal.extras else None
    if not auto:
        return f"{cal.method}{conf}"
    if len(auto["candidates"]) < 2:  # the one candidate is the answer: said once
        return f"{cal.method}{conf} ({auto['why']}; the only route run)"
    cands = ", ".join(f"{k} {c['status']} {c['confidence']:.2f}" if c.get("confidence") is not None else f"{k} {c['status']}"
                      for k, c in auto["candidates"].items())
    return f"{cal.method}{conf} ({auto['why']}; candidates: {cands})"


class CameraViewer(ServedPage):
    """The viewer. ``source`` is a ``view_sources`` source already loaded, or a ``SourceRequest``
    (default: the synthetic scene of seed 0); ``request`` fills the source panel's fields for a
    loaded source. ``calibrator`` is anything with ``calibrate(image) -> Calibration`` (default:
    ``build_calibrator()``: auto); ``notes`` are shown in the GUI (a core note's `` `parameter` `` in
    plain words here; the app passes them spelled as its flags). ``server``: one
    already started with :func:`start_server` (else it starts one on ``host``:``port``)."""

    def __init__(self, source=None, calibrator=None, notes=(), host: str = "127.0.0.1", port: int = 8080,
                 request: SourceRequest | None = None, server=None):
        if calibrator is None:
            from ctrlc_core.calibrate import build_calibrator

            calibrator, notes = build_calibrator()
            notes = [n.replace("`", "") for n in notes]
        self.calibrator = calibrator
        self.notes = list(notes)
        self._stopping = False
        self.server = start_server(host, port) if server is None else server  # a server given is owned from now on
        self.host = host
        self._lock = threading.Lock()
        self._source = None
        self._estimate: camera.CameraGeometry | None = None  # the calibrator's, for a fixed image
        self._estimate_text = ""  # its readout line: the estimate and which route gave it
        self._prediction: camera.CameraGeometry | None = None  # the last drawn prediction
        self._frames = 0
        self._frame_cond = threading.Condition()
        self._worker = _Worker(self._report)
        self.last_readout = ""
        self._display = (None, None)  # (image, its copy for the 2-D panel)

        setup_world(self.server)
        self.scene = CameraScene(self.server, "/pair")
        gui = self.server.gui
        gui.configure_theme(control_width="large")  # table rows on one line: the panels fit a 1000 px window
        if isinstance(source, SourceRequest):
            request = source
        request = request or SourceRequest()
        loaded = gui.add_markdown("")  # what is loaded, above the folders: the source picker starts folded
        with gui.add_folder("Image source", expand_by_default=False):  # so that all fits a 1000 px window
            self.source_panel = SourcePanel(gui, request, self.load, status=loaded)
        with gui.add_folder("Camera"):
            self.sliders = CameraSliders(gui, self.request_redraw, self.snap_to_prediction, self.snap_to_gt)
            self.sliders.auto_calibrate.on_update(lambda _: self.request_redraw())
        with gui.add_folder("Readout"):  # the answer first, then the 2-D image: one folder, so that all fits a 1000 px window
            self.readout = Readout(gui)
            self.image_panel = ImagePanel(gui)
        with gui.add_folder("Legend", expand_by_default=False):
            self.legend = Legend(gui)
        if source is None or isinstance(source, SourceRequest):
            self.load(request)
        else:
            self._worker.submit(lambda: self._use_source(source))

    # -- server ------------------------------------------------------------------------------

    def stop(self) -> None:
        """Stop serving at once (the port is free), then let a running job end; queued ones are dropped."""
        self._stopping = True
        # a job that was running draws into the stopped server: viser warns that nothing is delivered
        warnings.filterwarnings("ignore", message="Queued a .* on a closed connection", category=UserWarning)
        self._worker.stop(wait=False)
        try:
            stop_server(self.server)
        finally:
            self._worker.stop()

    # -- work --------------------------------------------------------------------------------

    def _report(self, err: BaseException) -> None:
        """An unexpected error in the worker: one line on stderr and in the source panel (none
        while stopping: a job that outlives the server may fail)."""
        if self._stopping:
            return
        line = f"{type(err).__name__}: {' '.join(str(err).split())}"
        print(f"camera viewer: error: {line}", file=sys.stderr, flush=True)
        self.source_panel.set_status(f"**error:** {line}")

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """Wait until every queued load and redraw has run (tests, scripts). Raises the first
        error a job raised."""
        done = self._worker.wait_idle(timeout)
        if self._worker.errors:
            raise self._worker.errors[0]
        return done

    @property
    def frames(self) -> int:
        """How many times the scene and the 2-D overlay were redrawn."""
        with self._frame_cond:
            return self._frames

    def wait_frame(self, after: int, timeout: float = 10.0) -> bool:
        """Wait until more than ``after`` redraws happened (the bench times a slider change so)."""
        with self._frame_cond:
            return self._frame_cond.wait_for(lambda: self._frames > after, timeout)

    def load(self, request: SourceRequest) -> None:
        """Load a source in the worker; errors go to the source panel's status line."""
        self.source_panel.set_status("loading…")

        def job():
            try:
                source = open_source(request)
            except ValueError as err:
                self.source_panel.set_status(f"**could not load:** {' '.join(str(err).split())}")
                return
            self._use_source(source)
        self._worker.submit(job)

    def _use_source(self, source) -> None:
        estimate, problem, cal = None, "", None
        if not source.regenerates:
            try:
                cal = self.calibrator.calibrate(LoadedImage(source.image, source.width, source.height))
                estimate = as_camera(cal)
            except Exception as err:  # noqa: BLE001 - shown in the GUI; the sliders start at the GT or at rest
                problem = f"the calibrator failed on this image: {' '.join(str(err).split())}"
        if self._stopping:  # the server is gone
            return
        with self._lock:
            self._source, self._estimate, self._prediction = source, estimate, None
            self._estimate_text = self._estimate_line(estimate, cal)
        self.sliders.set_mode(source.regenerates, source.initial is not None, estimate is not None or source.regenerates)
        method = getattr(self.calibrator, "method", "calibrator")
        if source.regenerates:
            self.legend.set("ground truth: the sliders' camera", f"prediction: the {method} estimate of each view", self.notes)
        else:
            self.legend.set("ground truth" if source.initial is not None else "ground truth (none for this image)",
                            f"prediction: the sliders (start: the {method} estimate)", self.notes)
        start = source.initial if source.regenerates else (estimate or source.initial or REST_CAMERA)
        inside = self.sliders.set(start)  # queues the first redraw
        lines = [f"**{wrappable(source.name)}**"] + [line for line in (source.note, problem) if line]  # the calibrator's notes: Legend
        if not inside:
            lines.append("the starting camera lies outside the sliders' ranges: shown clamped")
        self.source_panel.set_status("\n\n".join(lines))

    def request_redraw(self) -> None:
        self._worker.submit_redraw(self._redraw)

    def _redraw(self, token: int) -> None:
        pitch, roll, vfov, yaw = self.sliders.values()
        calibrate = bool(self.sliders.auto_calibrate.value)
        with self._lock:
            source, estimate = self._source, self._estimate
        if source is None:
            return
        view = source.view(pitch, roll, vfov, yaw)
        if not source.regenerates:
            prediction = camera.CameraGeometry(view.width, view.height, pitch, roll, vfov)
            self._show(view, prediction, view.gt, [self._estimate_text])
            return
        self._show(view, None, view.gt, pending=calibrate)
        if calibrate and not self._worker.superseded(token):
            cal = self.calibrator.calibrate(LoadedImage(view.image, view.width, view.height))
            if not self._worker.superseded(token):
                self._show(view, as_camera(cal), view.gt, [route_line(cal)])

    def _estimate_line(self, estimate, cal=None) -> str:
        if estimate is None:
            return ""
        method = getattr(self.calibrator, "method", "calibrator")
        text = (f"{method} estimate: pitch {np.degrees(estimate.pitch):+.2f}°, roll "
                f"{np.degrees(estimate.roll):+.2f}°, vertical FoV {np.degrees(estimate.vfov):.2f}°")
        return text + (f"; {route_line(cal)}" if cal is not None else "")

    def _display_copy(self, image):
        """The image at most ``OVERLAY_MAX_SIDE`` px for the 2-D panel, downscaled once per image."""
        if self._display[0] is not image:
            self._display = (image, downscale(image, OVERLAY_MAX_SIDE))
        return self._display[1]

    def _show(self, view, prediction, gt, lines=(), pending: bool = False) -> None:
        """Redraw the 3-D pair, the 2-D overlay and the readout together (not once stopping)."""
        if self._stopping:
            return
        with self.server.atomic():
            prediction, gt = self.scene.update(prediction, gt, view.image)
            self.image_panel.set(camera_pair_overlay(self._display_copy(view.image), prediction, gt, max_side=None))
            text = self.readout.set(prediction, gt, [line for line in lines if line], pending=pending)
        with self._lock:
            self._prediction = prediction
        with self._frame_cond:
            self.last_readout = text
            self._frames += 1
            self._frame_cond.notify_all()

    # -- snapping ----------------------------------------------------------------------------

    def snap_to_prediction(self) -> None:
        with self._lock:
            source, geo = self._source, (self._prediction if self._source and self._source.regenerates else self._estimate)
        if source is not None and geo is not None:
            self.sliders.set(geo, keep_yaw=True)

    def snap_to_gt(self) -> None:
        with self._lock:
            source = self._source
        if source is not None and source.initial is not None:
            self.sliders.set(source.initial)
