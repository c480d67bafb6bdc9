"""Run a calibration method over images with ground truth and score it.

A *method* is any callable ``image (H, W, 3) uint8 RGB -> prediction`` where the prediction has
the attributes of ``classical.Estimate`` that exist for it: ``zenith_vp`` (3,) and ``horizon`` (3,)
in normalized homogeneous coordinates (``camera.py``, principal point at the image centre),
``vfov``, ``pitch``, ``roll`` in radians, optionally ``status``. Missing or None attributes give
NaN errors for the metrics that need them.

Ground truth is a ``data.formats.ImageRecord`` (``EvalRecord`` is the same class): only what
exists is scored. York Urban records carry the true
principal point, so their ``zenith_vp`` / ``horizon`` are the true ones in the project's
normalized coordinates, and the horizon is compared in pixels at the true image borders
(``metrics.horizon_errors``) whatever principal point the method assumed.

Per-image errors (``EvalResult.rows``): ``horizon_error`` (max over the two borders / height,
against the record's ``horizon``; for York Urban that is definition (a), the image of the plane
orthogonal to the zenith of ``gt.csv``), ``horizon_error_nonorthogonal`` (the same against the
record's second horizon where it has one: York Urban's definition (b), the line through the two
horizontal VPs of ``gt_nonorthogonal.csv``; the summary then adds ``horizon_auc_nonorthogonal``),
``up_error_deg`` (predicted up = ``camera.up_from_zenith_vp(zenith_vp, predicted focal)`` against the
true up), ``zenith_error_deg`` (the predicted zenith VP back-projected with the TRUE intrinsics
against the true zenith direction: the VP position alone, free of the focal estimate),
``pitch_error_deg``, ``roll_error_deg``, ``fov_error_deg``, ``time_s`` (the method call only), and
``status``. ``EvalResult.summary`` has mean / median of each, the horizon AUC on [0, 0.25] and its
95% bootstrap interval over the images, AUC@1/5/10° of pitch, roll and FoV, and the status counts.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np

from . import camera
from . import metrics as M
from .data.formats import ImageRecord, records_from_york_urban  # noqa: F401 (part of this module's API)

ERROR_KEYS = ("horizon_error", "up_error_deg", "zenith_error_deg", "pitch_error_deg", "roll_error_deg", "fov_error_deg")


EvalRecord = ImageRecord  # the ground truth of one image; one record type for loading and evaluation


def record_from_camera(name: str, geo: camera.CameraGeometry, image: np.ndarray | None = None, **meta) -> ImageRecord:
    """A record with exact ground truth from a ``CameraGeometry`` (synthetic or panorama crops)."""
    return ImageRecord(name=name, width=geo.width, height=geo.height, zenith_vp=geo.zenith_vp, horizon=geo.horizon,
                       vfov=geo.vfov, focal_px=geo.focal_px, pitch=geo.pitch, roll=geo.roll, up=geo.up, image=image,
                       meta=dict(meta))


def record_from_image_record(rec: ImageRecord, image: np.ndarray | None = None) -> ImageRecord:
    """A loader's record, ready to score: its size must be known (``with_size``), which also fills
    in the true up vector. The principal point is the image centre unless ``K_n`` says otherwise."""
    if rec.width is None or rec.height is None:
        raise ValueError(f"{rec.image_path}: image size unknown (call with_size first)")
    rec.with_size(rec.width, rec.height)
    if image is not None:
        rec.image = image
    return rec


def _get(pred, key):
    v = getattr(pred, key, None)
    if v is None and isinstance(pred, dict):
        v = pred.get(key)
    return v


def image_errors(pred, rec: EvalRecord) -> dict:
    """The per-image errors of one prediction against one record (NaN where either side lacks it)."""
    nan = float("nan")
    out = dict.fromkeys(ERROR_KEYS, nan)
    zvp, hor, vfov = _get(pred, "zenith_vp"), _get(pred, "horizon"), _get(pred, "vfov")
    pitch, roll = _get(pred, "pitch"), _get(pred, "roll")
    w, h = rec.width, rec.height
    if hor is not None and rec.horizon is not None:
        out["horizon_error"] = float(M.horizon_errors(np.asarray(hor), rec.horizon, w, h)[0])
    if rec.horizon_nonorthogonal is not None:  # York Urban's second definition: only where the record has it
        out["horizon_error_nonorthogonal"] = (float(M.horizon_errors(np.asarray(hor), rec.horizon_nonorthogonal, w, h)[0])
                                              if hor is not None else nan)
    true_up = rec.up
    if true_up is None and rec.pitch is not None and rec.roll is not None:
        true_up = camera.up_from_pitch_roll(rec.pitch, rec.roll)
    if zvp is not None and true_up is not None:
        zvp = np.asarray(zvp, dtype=np.float64)
        if vfov is not None and np.isfinite(vfov):
            f_n = float(camera.focal_normalized_from_vfov(vfov, w, h))
            out["up_error_deg"] = float(M.up_direction_errors_deg(camera.up_from_zenith_vp(zvp, f_n), true_up)[0])
        k_true = rec.intrinsics_n
        if k_true is not None:
            d = camera.unit(np.linalg.solve(k_true, zvp))
            out["zenith_error_deg"] = float(M.direction_angles_deg(d, true_up)[0, 0])
    if pitch is not None and rec.pitch is not None:
        out["pitch_error_deg"] = float(M.angle_errors_deg(pitch, rec.pitch))
    if roll is not None and rec.roll is not None:
        out["roll_error_deg"] = float(M.angle_errors_deg(roll, rec.roll))
    if vfov is not None and rec.vfov is not None:
        out["fov_error_deg"] = float(M.angle_errors_deg(vfov, rec.vfov))
    return out


@dataclass
class EvalResult:
    """rows: one dict per image (name, the ERROR_KEYS, time_s, status); summary: see module doc."""

    rows: list
    summary: dict

    def column(self, key: str) -> np.ndarray:
        return np.array([r.get(key, np.nan) for r in self.rows], dtype=np.float64)


def summarize(rows: list) -> dict:
    """Summary of per-image rows (module docstring). Uses only the finite values of each column."""
    col = lambda k: np.array([r.get(k, np.nan) for r in rows], dtype=np.float64)
    out: dict = {"n": len(rows)}
    for k in ERROR_KEYS + ("time_s",):
        out[k] = M.mean_median(col(k))
    hor = col("horizon_error")
    hor = hor[np.isfinite(hor)]
    out["horizon_auc"] = M.horizon_auc(hor) if len(hor) else float("nan")
    out["horizon_auc_interval"] = M.horizon_auc_interval(hor)
    alt = col("horizon_error_nonorthogonal")
    alt = alt[np.isfinite(alt)]
    if len(alt):  # the second ground-truth horizon (York Urban, definition (b)), beside the first
        out["horizon_error_nonorthogonal"] = M.mean_median(alt)
        out["horizon_auc_nonorthogonal"] = M.horizon_auc(alt)
        out["horizon_auc_nonorthogonal_interval"] = M.horizon_auc_interval(alt)
    for k in ("pitch_error_deg", "roll_error_deg", "fov_error_deg"):
        e = col(k)
        e = e[np.isfinite(e)]
        out[k.replace("_error_deg", "_auc")] = M.auc_at_deg(e) if len(e) else {}
    out["status"] = dict(Counter(str(r.get("status")) for r in rows))
    return out


def evaluate_predictions(predictions: list, records: list, times: list | None = None) -> EvalResult:
    """Score precomputed predictions (one per record, same order)."""
    if len(predictions) != len(records):
        raise ValueError(f"{len(predictions)} predictions for {len(records)} records")
    rows = []
    for i, (pred, rec) in enumerate(zip(predictions, records)):
        row = {"name": rec.name, **image_errors(pred, rec)}
        row["time_s"] = float(times[i]) if times is not None else float("nan")
        row["status"] = _get(pred, "status")
        rows.append(row)
    return EvalResult(rows, summarize(rows))


def evaluate(method: Callable, records: list, repeats: int = 1) -> EvalResult:
    """Run ``method(image)`` on each record's image (loading not timed) and score it. With
    ``repeats`` > 1 each call is repeated and its median time kept (the first result is scored)."""
    preds, times = [], []
    for rec in records:
        img = rec.load_image()
        ts = []
        for r in range(max(1, repeats)):
            t = time.perf_counter()
            out = method(img)
            ts.append(time.perf_counter() - t)
            if r == 0:
                preds.append(out)
        times.append(float(np.median(ts)))
    return evaluate_predictions(preds, records, times)


def format_summary(name: str, s: dict) -> str:
    """One table row: horizon AUC, up / zenith / pitch / roll / FoV mean and median, ms per image."""
    mm = lambda k: f"{s[k]['mean']:.2f} / {s[k]['median']:.2f}"
    return (f"| {name} | {s['n']} | {s['horizon_auc'] * 100:.2f} | {mm('up_error_deg')} | {mm('zenith_error_deg')} | "
            f"{mm('pitch_error_deg')} | {mm('roll_error_deg')} | {mm('fov_error_deg')} | {s['time_s']['median'] * 1000:.1f} |")


TABLE_HEADER = ("| method | n | horizon AUC % | up ° mean / median | zenith ° mean / median | pitch ° | roll ° | FoV ° | ms / image (median) |\n"
                "|---|---|---|---|---|---|---|---|---|")
