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
``pitch_error_deg``, ``roll_error_deg``, ``fov_error_deg``, ``time_s`` (the method call only),
``status`` and ``confidence`` (the prediction's, None where it has none). ``EvalResult.summary``
has mean / median of each, the horizon AUC on [0, 0.25] and its 95% bootstrap interval over the
images, AUC@1/5/10° of up, pitch, roll and FoV, the status counts and, where the predictions carry
a confidence, ``confidence``: how well it tells the horizons within 0.05 of the image height from
the others (``metrics.confidence_reliability``: AUROC and a table by confidence bin).

Line classification (the paper's Table 3), where the prediction has segments and scores (a
``Calibration``) and the ground truth implies labels: the vertical class against labels of the
segments by the TRUE zenith VP (``labels.convergence_labels``: d(l, v) <= sin 2° positive, >= sin 5°
negative, ignored between), for every record with a zenith; the horizontal class against the
record's horizontal VPs (York Urban's true ones, the official lists' pseudo VPs), where it has
them. Rows hold the confusion counts (``vline_tp`` ...) and the per-image accuracy; the summary
pools the counts over the images (``vline_classification``, ``hline_classification``).
``refined`` counts the images whose answer the line-score refinement changed (None where it did
not run).

Several methods at once (``run_methods``): each :class:`EvalMethod` is a calibrator run once per
image, scored as it is and/or after ``refine.refine_calibration`` (network alone against network
+ refinement from the same forward), optionally at every decoder layer (the paper's Table 5).
``csv_rows`` gives the per-image errors; ``report.py`` turns the summaries into tables and lines.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from . import camera
from . import labels as LB
from . import lines as L
from . import metrics as M
from .data.formats import ImageRecord, records_from_york_urban  # noqa: F401 (part of this module's API)
from .data.records import sized_record

ERROR_KEYS = ("horizon_error", "up_error_deg", "zenith_error_deg", "pitch_error_deg", "roll_error_deg", "fov_error_deg")
LINE_CLASSES = ("vline", "hline")  # vertical (zenith) and horizontal line classes
CONFUSION = ("tp", "fp", "tn", "fn")


EvalRecord = ImageRecord  # the ground truth of one image; one record type for loading and evaluation


def _get(pred, key):
    v = getattr(pred, key, None)
    if v is None and isinstance(pred, dict):
        v = pred.get(key)
    return v


def image_errors(pred, rec: EvalRecord, line_labels: bool = True) -> dict:
    """The per-image errors of one prediction against one record (NaN where either side lacks it);
    with ``line_labels`` also its line classes against labels from the record's truth."""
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
    if line_labels:
        out.update(line_label_counts(pred, rec))
    return out


def line_label_counts(pred, rec: EvalRecord) -> dict:
    """The prediction's line classes against labels from the record's ground truth (module
    docstring) -> {"vline_tp", ..., "vline_accuracy", "hline_tp", ...}; a class without labels
    (no GT, or no segments and scores in the prediction) is left out."""
    segs_px, out = _get(pred, "segments_px"), {}
    if segs_px is None or rec.width is None:
        return out
    lines = L.segments_to_lines(L.normalize_segments(segs_px, rec.width, rec.height))
    truth = {}
    if rec.zenith_vp is not None:
        truth["vline"] = LB.convergence_labels(lines, rec.zenith_vp)[:, 0]
    if rec.horizontal_vps is not None and len(rec.horizontal_vps):
        truth["hline"] = LB.label_against_any(lines, rec.horizontal_vps)
    for cls, lab in truth.items():
        scores = _get(pred, f"{cls}_scores")
        if scores is None:
            continue
        counts = M.line_confusion(scores, lab)
        out.update({f"{cls}_{k}": v for k, v in counts.items()})
        out[f"{cls}_accuracy"] = M.classification_from_confusion(counts)["accuracy"]
    return out


@dataclass
class EvalResult:
    """rows: one dict per image (name, the ERROR_KEYS, time_s, status); summary: see module doc."""

    rows: list
    summary: dict

    def column(self, key: str) -> np.ndarray:
        return np.array([r.get(key, np.nan) for r in self.rows], dtype=np.float64)


def summarize(rows: list, intervals: bool = True) -> dict:
    """Summary of per-image rows (module docstring). Uses only the finite values of each column.
    ``intervals=False`` leaves out the bootstrap intervals of the AUCs (NaN)."""
    interval = M.horizon_auc_interval if intervals else (lambda e: (float("nan"), float("nan")))
    col = lambda k: np.array([r.get(k, np.nan) for r in rows], dtype=np.float64)
    out: dict = {"n": len(rows)}
    for k in ERROR_KEYS + ("time_s",):
        out[k] = M.mean_median(col(k))
    hor = col("horizon_error")
    hor = hor[np.isfinite(hor)]
    out["horizon_auc"] = M.horizon_auc(hor) if len(hor) else float("nan")
    out["horizon_auc_interval"] = interval(hor)
    alt = col("horizon_error_nonorthogonal")
    alt = alt[np.isfinite(alt)]
    if len(alt):  # the second ground-truth horizon (York Urban, definition (b)), beside the first
        out["horizon_error_nonorthogonal"] = M.mean_median(alt)
        out["horizon_auc_nonorthogonal"] = M.horizon_auc(alt)
        out["horizon_auc_nonorthogonal_interval"] = interval(alt)
    for k in ("up_error_deg", "pitch_error_deg", "roll_error_deg", "fov_error_deg"):
        e = col(k)
        e = e[np.isfinite(e)]
        out[k.replace("_error_deg", "_auc")] = M.auc_at_deg(e) if len(e) else {}
    for cls in LINE_CLASSES:
        pooled = {k: int(sum(r.get(f"{cls}_{k}", 0) for r in rows)) for k in CONFUSION}
        out[f"{cls}_classification"] = M.classification_from_confusion(pooled)
    ran = [r for r in rows if r.get("refined") is not None]
    out["refined"] = int(sum(bool(r["refined"]) for r in ran)) if ran else None
    out["status"] = dict(Counter(str(r.get("status")) for r in rows))
    conf = np.array([np.nan if r.get("confidence") is None else r["confidence"] for r in rows], dtype=np.float64)
    if np.isfinite(conf).any():  # training's validation has none: nothing to compute
        reliability = M.confidence_reliability(conf, col("horizon_error"))
        if reliability["n"]:  # confidences and horizon truth on the same images
            out["confidence"] = reliability
    return out


def evaluate_predictions(predictions: list, records: list, times: list | None = None, line_labels: bool = True,
                         intervals: bool = True) -> EvalResult:
    """Score precomputed predictions (one per record, same order). ``line_labels=False`` skips the
    line classes (labels from the truth: the costly part), ``intervals=False`` the bootstrap
    intervals; training's validation needs neither (it has its samples' labels)."""
    if len(predictions) != len(records):
        raise ValueError(f"{len(predictions)} predictions for {len(records)} records")
    rows = []
    for i, (pred, rec) in enumerate(zip(predictions, records)):
        row = {"name": rec.name, **image_errors(pred, rec, line_labels)}
        row["time_s"] = float(times[i]) if times is not None else float("nan")
        row["status"] = _get(pred, "status")
        conf = _get(pred, "confidence")
        row["confidence"] = None if conf is None else float(conf)
        if "refinement" in (_get(pred, "extras") or {}):  # the refinement ran: did it change the answer?
            row["refined"] = bool(_get(pred, "refined"))
        rows.append(row)
    return EvalResult(rows, summarize(rows, intervals))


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


@dataclass
class EvalMethod:
    """A calibrator to run on every image (``calibrate.Calibrator`` or ``ClassicalCalibrator``:
    ``options``, ``prepare``, ``calibrate_prepared`` and, for ``layers``, ``calibrate_layers``)
    and what to score from its one answer per image: ``variants`` maps a label to None (the
    answer as it is) or to ``refine.RefineParams`` (the answer after ``refine_calibration``).
    ``layers``: also score every decoder layer (network only)."""

    calibrator: object
    variants: dict
    layers: bool = False


@dataclass
class EvaluationRun:
    """What :func:`run_methods` returns: per label an :class:`EvalResult` (``results``, in the
    order of the methods and their variants) and, for methods run with ``layers``, one
    :class:`EvalResult` per decoder layer (``layer_results``); ``records`` the scored records
    (the same images for every label); ``errors`` one line per image left out."""

    results: dict = field(default_factory=dict)
    layer_results: dict = field(default_factory=dict)
    records: list = field(default_factory=list)
    errors: list = field(default_factory=list)

    def curves(self) -> dict:
        """label -> (N,) horizon errors, for the cumulative curves."""
        return {label: r.column("horizon_error") for label, r in self.results.items()}


def run_methods(records: Iterable, methods: list, progress: Callable | None = None) -> EvaluationRun:
    """Run every method on every record's image and score each variant (:class:`EvalMethod`).

    Each image is read once (``imageio.as_loaded_image`` with the first method's ``max_side``; the
    record learns its size there) and calibrated once per method; a refined variant reuses that
    answer, so "network" and "network+refine" see the same forward and the same segments. Times
    cover the method's preprocessing (LSD included) and its forward (with ``layers``, the
    per-layer results too), plus the refinement for a refined variant. An image that cannot be read or that one method cannot calibrate is left
    out for all (its one-line reason in ``errors``), so every label is scored on the same
    images. ``progress``, when given, is called once per record."""
    from .imageio import ImageError, as_loaded_image
    from .refine import refine_calibration

    if not methods:
        raise ValueError("no method to evaluate")
    max_side = methods[0].calibrator.options.max_side
    preds = {label: [] for m in methods for label in m.variants}
    times = {label: [] for label in preds}
    layer_preds = {label: [] for m in methods if m.layers for label in m.variants}
    run = EvaluationRun()
    for rec in records:
        try:
            loaded = as_loaded_image(rec.image_path if rec.image is None else rec.image, max_side)
            rec = sized_record(rec.with_size(loaded.width, loaded.height))
            got = {}
            for m in methods:
                t = time.perf_counter()
                prepared = m.calibrator.prepare(loaded)
                if m.layers:
                    layers = m.calibrator.calibrate_layers([prepared])[0]
                    cal = layers[-1]
                else:
                    layers, cal = None, m.calibrator.calibrate_prepared([prepared])[0]
                base = time.perf_counter() - t
                for label, params in m.variants.items():
                    t = time.perf_counter()
                    out = cal if params is None else refine_calibration(cal, params)
                    lay = None
                    if layers is not None:
                        lay = layers if params is None else [refine_calibration(c, params) for c in layers]
                    got[label] = (out, base + (time.perf_counter() - t if params is not None else 0.0), lay)
        except (ImageError, ValueError, OSError) as err:
            run.errors.append(str(err))
            if progress:
                progress()
            continue
        run.records.append(rec)
        for label, (out, dt, lay) in got.items():
            out.image = str(rec.image_path) if rec.image_path is not None else rec.name
            preds[label].append(out)
            times[label].append(dt)
            if lay is not None:
                layer_preds[label].append(lay)
        if progress:
            progress()
    if not run.records:
        return run
    for label in preds:
        run.results[label] = evaluate_predictions(preds[label], run.records, times[label])
    for label, per_image in layer_preds.items():
        n_layers = min(len(x) for x in per_image)
        run.layer_results[label] = [evaluate_predictions([x[k] for x in per_image], run.records) for k in range(n_layers)]
    return run


CSV_COLUMNS = ("method", "name") + ERROR_KEYS + ("time_s", "status", "confidence", "refined") + tuple(
    f"{c}_{k}" for c in LINE_CLASSES for k in CONFUSION + ("accuracy",))


def csv_rows(results: dict) -> list[dict]:
    """label -> EvalResult -> flat rows with ``CSV_COLUMNS`` (one per method and image; empty
    strings where a value does not exist)."""
    out = []
    for label, res in results.items():
        for r in res.rows:
            row = {"method": label, **r}
            out.append({k: ("" if row.get(k) is None or (isinstance(row.get(k), float) and not np.isfinite(row[k]))
                            else row[k]) for k in CSV_COLUMNS})
    return out
