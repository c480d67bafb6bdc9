"""The Rerun training monitor: a hook of ``ctrlc_core.train`` (``ctrlc train --rerun``).

:class:`RerunTrainView` takes the engine's payloads (``on_step``, ``on_eval``), puts cheap copies
on a :class:`~ctrlc_viz.live_queue.LiveQueue` and returns; the queue's thread logs them with the
small functions below to the active recording (``rerun_sinks.setup``):

* ``on_step``: ``train/loss/total`` and ``train/loss/<term>`` (final decoder layer),
  ``train/layers/<term>/layer_<i>`` (every layer), ``train/lr/<group>``,
  ``train/images_per_s``, on the ``step`` timeline;
* ``on_eval``: full passes: ``val/metrics/<group>/<name>`` (grouped by unit,
  ``rerun_paths.val_metric_path``) on the ``epoch`` timeline and at their ``step``; every pass
  with samples: ``val/samples/<k>`` (the image, static), its ``horizon/{gt,pred}``,
  ``zenith/{gt,pred}`` and ``segments`` (class ids of the predicted line classes: final-layer
  scores above 0.5), and the samples' errors as a table (``val/sample_errors``), at the pass's step;
* ``train/legend``: the plots' colours (static; the plots show no legend over their curves).

Entity paths: :mod:`ctrlc_viz.rerun_paths`; layout: ``blueprints.training_blueprint``. Geometry
comes from ``ctrlc_core`` (``camera`` through ``rerun_log``, ``train.previews.sample_errors``).
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import rerun as rr

from ctrlc_core.train.previews import sample_errors

from . import colors
from . import rerun_log as RL
from . import rerun_paths as P
from .live_queue import DEFAULT_MAXSIZE, LiveQueue

_LAYER_TERM = re.compile(r"^(loss_[a-z_]+?)_(\d+)$")
SCORE_THRESHOLD = 0.5  # a line slot is drawn as vertical / horizontal when its score exceeds this


def split_term(name: str) -> tuple[str, int | None]:
    """``loss_zvp_3`` -> (``loss_zvp``, 3); ``loss_zvp`` (the final layer) -> (``loss_zvp``, None)."""
    m = _LAYER_TERM.match(name)
    return (m.group(1), int(m.group(2))) if m else (name, None)


GREY = ((120, 120, 120), "grey")  # a series no table names


def _scalar(path: str, value, rgb=None, name: str | None = None) -> None:
    """``value`` at ``path`` (not NaN); the first time, the series' colour ``rgb`` and ``name``
    (what hovering shows: the plots have no legend)."""
    if value is not None and math.isfinite(float(value)):
        if rgb is not None:
            RL.log_static_once(path, lambda: rr.SeriesLines(colors=[rgb], names=[name or path.rsplit("/", 1)[-1]]))
        rr.log(path, rr.Scalars(float(value)))


def _short(term: str) -> str:
    return term.removeprefix("loss_")


def log_step(info) -> None:
    """One ``StepInfo`` on the ``step`` timeline."""
    rr.reset_time()
    rr.set_time(P.STEP, sequence=int(info.step))
    _scalar(P.train_loss_path("total"), info.loss, colors.LOSS_SERIES["total"][0])
    final = 1 + max([layer for layer in (split_term(t)[1] for t in info.terms) if layer is not None], default=-1)
    for name, value in info.terms.items():
        term, layer = split_term(name)
        rgb = colors.LOSS_SERIES.get(term, GREY)[0]
        if layer is None:
            _scalar(P.train_loss_path(term), value, rgb, _short(term))
        layer = final if layer is None else layer
        _scalar(P.train_loss_path(term, layer), value, colors.layer_shade(rgb, layer, final + 1), f"layer {layer}")
    for group, lr in info.lr.items():
        _scalar(f"{P.TRAIN_LR}/{group}", lr, colors.LR_SERIES.get(group, GREY)[0])
    _scalar(P.TRAIN_SPEED, info.images_per_s, colors.LOSS_SERIES["total"][0])


def _metric_colour(name: str) -> tuple:
    """The plot colour of a validation metric: the tables in :mod:`colors` (the legend names them)."""
    base = name.split("/", 1)[-1]
    if base in colors.RATE_SERIES:
        return colors.RATE_SERIES[base][0]
    for key, (_, rgb, _) in colors.ERROR_SERIES.items():
        if base.startswith(key):
            return rgb
    if base.startswith("loss"):
        return colors.LOSS_SERIES.get("total" if base == "loss" else base, GREY)[0]
    return GREY[0]


def log_metrics(step: int, epoch: int, metrics: dict) -> None:
    """A full validation pass's metrics (:func:`rerun_paths.val_metric_path`: grouped by unit) at
    ``epoch`` and ``step``."""
    rr.reset_time()
    rr.set_time(P.STEP, sequence=int(step))
    rr.set_time(P.EPOCH, sequence=int(epoch))
    for name, value in metrics.items():
        if name != "n" and isinstance(value, (int, float)):
            _scalar(P.val_metric_path(name), value, _metric_colour(name))


def legend_text() -> str:
    """The training monitor's one legend (its plots show none, so that nothing covers the curves)."""
    def named(table):
        return ", ".join(f"{_short(k)} {v[-1]}" for k, v in table.items())

    errors = ", ".join(f"{label} {cname}" for key, (label, _, cname) in colors.ERROR_SERIES.items() if key != "horizon_error")
    return "\n".join([
        "### Colours",
        f"- loss (final layer): {named(colors.LOSS_SERIES)}",
        "- zvp, fovy, hl, vline_ce, hline_ce: that loss term per decoder layer, layer 0 lightest, the last darkest",
        f"- learning rate: {named(colors.LR_SERIES)}; images/s black",
        f"- val (validation passes): median errors (°) {errors}; AUC and accuracy (0–1) {named(colors.RATE_SERIES)}; "
        "horizon error median (/ image height) grey; loss as above (per-layer metrics and means: val/metrics/layers, "
        "mean_deg in the recording)",
        "- sample tiles: ground truth green, prediction orange; segments by predicted class: vertical blue, horizontal yellow, neither grey",
    ]) + "\n"


def sample_errors_text(step: int, errors: list[dict]) -> str:
    """Markdown: each preview sample's errors at this preview (the tiles' labels stay short)."""
    rows = ["| sample | horizon (/H) | up (°) | pitch (°) | roll (°) | FoV (°) |", "|---|---|---|---|---|---|"]
    keys = ("horizon_error", "up_error_deg", "pitch_error_deg", "roll_error_deg", "fov_error_deg")
    digits = {"horizon_error": 3}  # the angles to 0.1°
    for k, e in enumerate(errors):
        rows.append(f"| {k} | " + " | ".join(f"{e[key]:.{digits.get(key, 1)}f}" if key in e else "–" for key in keys) + " |")
    return f"### Preview samples at step {step}\n\n" + "\n".join(rows) + "\n"


def predicted_classes(sample) -> np.ndarray:
    """(M,) class ids (``colors.LINE_CLASSES``) of the valid line slots from the final layer's
    scores: vertical above the threshold, else horizontal above it, else neither."""
    mask = np.asarray(sample.line_mask, bool)
    v = (np.asarray(sample.layers["vline"][-1])[mask] > SCORE_THRESHOLD).astype(np.int8)
    h = (np.asarray(sample.layers["hline"][-1])[mask] > SCORE_THRESHOLD).astype(np.int8)
    return colors.line_classes(v, h)


def log_sample(k: int, sample, image_sent: bool) -> bool:
    """The k-th preview sample at the current time: its image once (static), GT and predicted
    horizon and zenith (short labels: the errors go to :func:`sample_errors_text`), the line
    classes. Drawn in the shown image's pixels (the stored working copy may be smaller than the
    original: normalized geometry does not care). -> image sent."""
    base = P.val_sample_path(k)
    if sample.image is None:
        iw, ih = int(sample.width), int(sample.height)
    else:
        ih, iw = np.asarray(sample.image).shape[:2]
        if not image_sent:
            RL.log_image(np.asarray(sample.image), path=base, static=True)
            image_sent = True
    bounds = RL.view_bounds(iw, ih)
    cal = sample.calibration
    if sample.horizon is not None:
        RL.log_horizon(P.horizon_path("gt", base), sample.horizon, iw, ih, colors.GROUND_TRUTH, "GT")
    RL.log_horizon(P.horizon_path("pred", base), cal.horizon, iw, ih, colors.PREDICTION, "pred")
    if sample.zenith_vp is not None:
        RL.log_far_points(P.zenith_path("gt", base), sample.zenith_vp, iw, ih, bounds, [colors.GROUND_TRUTH], radii=5.0)
    RL.log_far_points(P.zenith_path("pred", base), cal.zenith_vp, iw, ih, bounds, [colors.PREDICTION], radii=5.0)
    mask = np.asarray(sample.line_mask, bool)
    segs = np.asarray(sample.segments_px, np.float64)[mask] * np.array([iw / sample.width, ih / sample.height] * 2)
    RL.log_segments(segs, path=f"{base}/segments", class_ids=predicted_classes(sample), radius=1.0)
    return image_sent


class RerunTrainView:
    """The hook. Logs to the recording active when it is made (``rerun_sinks.setup`` first).
    ``close()`` drains the queue; ``dropped`` counts updates the full queue dropped."""

    def __init__(self, maxsize: int = DEFAULT_MAXSIZE, on_error=None):
        self.recording = rr.get_data_recording()
        self._images: set = set()
        self._samples_at: int | None = None
        self.lossless = False  # replay: wait for room in the queue instead of dropping
        self.queue = LiveQueue(self._handle, maxsize, "rerun view", on_error)

    @property
    def dropped(self) -> int:
        return self.queue.dropped

    def on_step(self, info) -> None:
        self.queue.put(("step", dataclasses.replace(info, terms=dict(info.terms), lr=dict(info.lr))), wait=self.lossless)

    def on_eval(self, info) -> None:
        self.queue.put(("eval", dataclasses.replace(info, metrics=dict(info.metrics), samples=list(info.samples))), wait=self.lossless)

    def _handle(self, item) -> None:
        kind, info = item
        # this thread logs to the run's recording (not ``with recording``: leaving the block
        # would finalize the .rrd)
        rr.set_thread_local_data_recording(self.recording)
        RL.log_static_once(P.TRAIN_LEGEND, lambda: rr.TextDocument(legend_text(), media_type=rr.MediaType.MARKDOWN))
        if kind == "step":
            log_step(info)
            return
        if info.full:
            log_metrics(info.step, info.epoch, info.metrics)
        if info.samples and info.step != self._samples_at:  # a preview and a full pass at one step: once
            rr.reset_time()
            rr.set_time(P.STEP, sequence=int(info.step))
            for k, s in enumerate(info.samples):
                if log_sample(k, s, k in self._images):
                    self._images.add(k)
            rr.log(P.VAL_SAMPLE_ERRORS, rr.TextDocument(sample_errors_text(info.step, [sample_errors(s) for s in info.samples]),
                                                        media_type=rr.MediaType.MARKDOWN))
            self._samples_at = info.step

    def wait_idle(self, timeout: float = 60.0) -> bool:
        return self.queue.wait_idle(timeout)

    def close(self, timeout: float = 30.0) -> bool:
        """Drain and stop the viewer thread, then flush the recording."""
        done = self.queue.close(timeout)
        self.recording.flush()
        return done
