"""The viser training view: a hook of ``ctrlc_core.train`` (``ctrlc train --viser``).

:class:`ViserTrainView` owns the viser server (as ``camera_viewer.CameraViewer`` does): a row of
up to 8 :class:`~ctrlc_viz.viser_scene.CameraScene` pairs, one per fixed validation sample, the
ground truth and the network's current prediction side by side; a GUI panel with the step
counter (and the updates dropped), the errors of every sample (``train.previews.sample_errors``),
a slider over the run's evaluations so far ("Follow the run" shows each new one), a sample picker
and the picked sample's image with both horizons and zenith directions (``camera_overlay``).
Clicking a sample's frustum picks it too. Images are shared with the engine, never copied.

Threads: the engine calls ``on_step`` / ``on_eval`` in the training thread; they put cheap copies
on a :class:`~ctrlc_viz.live_queue.LiveQueue` and return. The queue's thread redraws (each
``CameraScene.update`` is one ``server.atomic()`` block). GUI callbacks run in viser's threads
and redraw too: ``self._lock`` (re-entrant) is held around every redraw (``_draw``, ``_show``)
and every change of the view's state, so the two never interleave.
"""

from __future__ import annotations

import dataclasses
import threading

import numpy as np

from ctrlc_core.train.previews import sample_errors

from .camera_overlay import camera_pair_overlay
from .camera_viewer import ServedPage, start_server, stop_server
from .live_queue import DEFAULT_MAXSIZE, LiveQueue
from .viser_gui import ImagePanel, Legend
from .viser_scene import CAMERA_HEIGHT, CameraScene, as_camera, setup_world

MAX_SAMPLES = 8
ROW_SPACING = 4.5  # world x between neighbouring pairs (their 6 m ground grids overlap a little)
HISTORY = 1000  # evaluations kept for the slider (a preview of 8 samples is ~0.1 MB without images)


def errors_table(samples) -> str:
    """Markdown: one row per sample with its errors (what its ground truth allows)."""
    rows = ["| # | horizon | up | pitch | roll | FoV |", "| --- | --- | --- | --- | --- | --- |"]
    for k, s in enumerate(samples):
        e = sample_errors(s)
        deg = lambda key: f"{e[key]:.2f}°" if key in e else "—"  # noqa: E731
        hor = f"{e['horizon_error']:.3f}" if "horizon_error" in e else "—"
        rows.append(f"| {k} | {hor} | {deg('up_error_deg')} | {deg('pitch_error_deg')} | "
                    f"{deg('roll_error_deg')} | {deg('fov_error_deg')} |")
    return "\n".join(rows) + "\n\nhorizon: error at the image borders / height; angles in degrees"


class ViserTrainView(ServedPage):
    """``ViserTrainView(host="127.0.0.1", port=8080)``; ``url``, ``num_clients()``, ``select(k)``,
    ``wait_idle()``, ``close()``; ``scenes`` (one CameraScene per sample so far), ``step``."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, maxsize: int = DEFAULT_MAXSIZE, on_error=None,
                 title: str = "ctrlc train"):
        self.host = host
        self.server = start_server(host, port, label=title)
        setup_world(self.server)
        self._aim(MAX_SAMPLES)
        self._lock = threading.RLock()  # the queue thread and viser's callback threads redraw
        self._latest = None  # the last EvalInfo with samples
        self._selected = 0
        self.scenes: list[CameraScene] = []
        self.step = 0
        gui = self.server.gui
        gui.configure_theme(control_width="large")
        self.title = gui.add_markdown(f"**{title}**: waiting for the first evaluation…")
        self.counter = gui.add_markdown("step 0")
        self._history: list = []  # every evaluation with samples so far (at most HISTORY), oldest first
        self._quiet = 0  # > 0 while the viewer thread moves the slider itself
        self.follow = gui.add_checkbox("Follow the run", True, hint="show each new evaluation as it arrives")
        self.history = gui.add_slider("Evaluation", min=0, max=1, step=1, initial_value=0, disabled=True,
                                      hint="earlier evaluations of this run (previews and full passes)")
        self.history.on_update(lambda _: self._history_moved())
        self.picker = gui.add_dropdown("Sample", ("0",), initial_value="0", hint="or click a camera in the scene")
        self.picker.on_update(lambda _: self.select(int(self.picker.value)))
        with gui.add_folder("Image: GT (green) and prediction (orange)"):
            self.caption = gui.add_markdown("")
            self.image = ImagePanel(gui)
        with gui.add_folder("Errors of the final layer"):
            self.errors = gui.add_markdown("")
        with gui.add_folder("Legend", expand_by_default=False):
            Legend(gui).set("ground truth", "prediction (network, final decoder layer)")
        self.lossless = False  # replay: wait for room in the queue instead of dropping
        self.queue = LiveQueue(self._handle, maxsize, "viser view", on_error)

    # -- hook --------------------------------------------------------------------------------

    @property
    def dropped(self) -> int:
        return self.queue.dropped

    def on_step(self, info) -> None:
        self.queue.put(("step", info.step, info.epoch), wait=self.lossless)

    def on_eval(self, info) -> None:
        if info.samples:
            self.queue.put(("eval", dataclasses.replace(info, metrics=dict(info.metrics), samples=list(info.samples[:MAX_SAMPLES]))), wait=self.lossless)

    def _handle(self, item) -> None:
        if item[0] == "step":
            self.step = item[1]
            self.counter.content = self._counter(f"step {item[1]} (epoch {item[2]})")
            return
        info = item[1]
        with self._lock:
            self._history = (self._history + [info])[-HISTORY:]
            last = len(self._history) - 1
            self.step = max(self.step, info.step)
            self.counter.content = self._counter(f"step {self.step}")
            self._quiet += 1
            try:
                self.history.max = max(1, last)
                self.history.disabled = last < 1
                if self.follow.value:
                    self.history.value = last
            finally:
                self._quiet -= 1
            if self.follow.value or self._latest is None:
                self._draw(info)

    def _aim(self, n: int) -> None:
        """Where a new page's camera starts: behind and above the middle of a row of n pairs."""
        middle, width = (n - 1) * ROW_SPACING / 2 + 0.07 * n * ROW_SPACING, n * ROW_SPACING  # the GUI covers the right
        self.server.initial_camera.position = (middle, 1.5 + 0.2 * width, 0.6 * width + 1.0)
        self.server.initial_camera.look_at = (middle, 1.4, -0.5)

    def _counter(self, text: str) -> str:
        return text + (f" · {self.dropped} updates dropped (the view fell behind)" if self.dropped else "")

    def _history_moved(self) -> None:
        with self._lock:
            if self._quiet:
                return
            k = min(int(self.history.value), len(self._history) - 1)
            info = self._history[k] if k >= 0 else None
            if info is not None:
                self.follow.value = k == len(self._history) - 1 and self.follow.value
                self._draw(info)

    def _draw(self, info) -> None:
        """Show one evaluation: every sample's camera pair, the errors, the picked image."""
        with self._lock:
            self._draw_locked(info)

    def _draw_locked(self, info) -> None:
        for k in range(len(self.scenes), len(info.samples)):
            scene = CameraScene(self.server, f"/samples/{k}", offset=(k * ROW_SPACING, 0.0, 0.0))
            self.server.scene.add_label(f"/samples/{k}/title", f"sample {k}", position=(0.0, CAMERA_HEIGHT + 1.0, 0.0),
                                        anchor="bottom-center", font_screen_scale=1.3)  # the number the table and picker use
            for nodes in scene.nodes.values():
                nodes.frustum.on_click(lambda _, k=k: self.select(k))
            self.scenes.append(scene)
        for scene, s in zip(self.scenes, info.samples):
            scene.update(s.calibration, s.camera, s.image)
        first = self._latest is None
        self._latest = info
        kind = "validation pass" if info.full else "preview"
        self.title.content = f"**{kind} at step {info.step}** (epoch {info.epoch}), {len(info.samples)} samples"
        self.errors.content = errors_table(info.samples)
        if first:
            self.picker.options = tuple(str(k) for k in range(len(info.samples)))
            self._aim(len(info.samples))
        self._show(self._selected)

    def shown(self):
        """The evaluation on screen (an ``EvalInfo``), or None."""
        with self._lock:
            return self._latest

    def select(self, k: int) -> None:
        """Show sample ``k``'s image with both horizons (and pick it in the dropdown)."""
        with self._lock:
            self._selected = int(k)
            if str(k) != self.picker.value and str(k) in self.picker.options:
                self.picker.value = str(k)
            self._show(k)

    def _show(self, k: int) -> None:
        with self._lock:
            info = self._latest
            if info is None or not 0 <= k < len(info.samples):
                return
            s = info.samples[k]
            image = s.image if s.image is not None else np.zeros((s.height, s.width, 3), np.uint8)
            self.image.set(camera_pair_overlay(image, as_camera(s.calibration), s.camera))
            self.caption.content = f"sample {k}: `{s.sample_id}`"

    def wait_idle(self, timeout: float = 60.0) -> bool:
        return self.queue.wait_idle(timeout)

    def close(self, timeout: float = 30.0) -> bool:
        done = self.queue.close(timeout)
        stop_server(self.server)
        return done
