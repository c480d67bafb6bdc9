"""Evaluation metrics. Errors come out in degrees (they are reported to users); angles given as
inputs (pitch, roll, FoV) are radians, as everywhere in the core.

VP directions (one-to-one matching), up direction, pitch, roll and FoV errors, the horizon error
(max over the two image borders, over the image height), its AUC on [0, 0.25] and a bootstrap
interval of that AUC over the images, the cumulative curve behind it (the paper's Fig. 4),
AUC@1/5/10° (GeoCalib), how well confidences tell good horizons from bad ones (AUROC and a
reliability table), mean/median summaries and line-classification accuracy and confusion counts
(the paper's Table 3).
"""

from __future__ import annotations

from itertools import permutations

import numpy as np

from . import camera


def direction_angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3) and (M, 3) directions -> (N, M) angles in degrees between the lines they span
    (sign ignored: a VP direction is known only up to sign)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-300)
    b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-300)
    return np.degrees(np.arccos(np.clip(np.abs(a @ b.T), 0.0, 1.0)))


def matched_direction_errors_deg(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """One-to-one matching of predicted to true directions minimising the summed angle.

    (N, 3), (M, 3) with small N, M (VPs) -> (min(N, M),) angles in degrees, in predicted order.
    """
    cost = direction_angles_deg(predicted, truth)
    n, m = cost.shape
    if n == 0 or m == 0:
        return np.zeros(0)
    rows = range(n)
    best = None
    for cols in permutations(range(m), min(n, m)):
        pairs = list(zip(rows, cols)) if n <= m else list(zip(cols, rows))
        errs = np.array([cost[i, j] for i, j in pairs])
        if best is None or errs.sum() < best.sum():
            best = errs
    return best


# ---------------------------------------------------------------------------------------------
# Camera errors (the columns of the paper's tables)
# ---------------------------------------------------------------------------------------------


def up_direction_errors_deg(up_pred: np.ndarray, up_true: np.ndarray) -> np.ndarray:
    """(N, 3) and (N, 3) up vectors (any norm, oriented) -> (N,) angles between them in degrees.

    The sign counts: an up vector pointing down is 180° off. Use ``camera.up_from_zenith_vp`` (which
    orients the VP upwards) to turn a zenith VP plus focal into an up vector.
    """
    a = np.asarray(up_pred, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(up_true, dtype=np.float64).reshape(-1, 3)
    a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-300)
    b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-300)
    return np.degrees(np.arccos(np.clip((a * b).sum(axis=1), -1.0, 1.0)))


def angle_errors_deg(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Absolute differences of angles given in RADIANS (pitch, roll, FoV) -> degrees, wrapped to
    [0, 180] so that a roll of +179° against -179° is 2° off. Shapes broadcast."""
    d = np.asarray(pred, dtype=np.float64) - np.asarray(true, dtype=np.float64)
    d = (d + np.pi) % (2.0 * np.pi) - np.pi
    return np.degrees(np.abs(d))


def horizon_errors(pred_horizon: np.ndarray, true_horizon: np.ndarray, width: float, height: float) -> np.ndarray:
    """Horizon error of each image: the larger of the vertical distances between the two lines at
    the left and right image borders (x = 0 and x = W pixels), divided by the image height.

    (N, 3) and (N, 3) normalized homogeneous lines (``camera.py``) -> (N,) unitless. Border
    points come from ``camera.horizon_border_points_px`` (near-vertical lines give large finite
    values, as in the official code).
    """
    p = camera.horizon_border_points_px(np.asarray(pred_horizon, dtype=np.float64).reshape(-1, 3), width, height)
    t = camera.horizon_border_points_px(np.asarray(true_horizon, dtype=np.float64).reshape(-1, 3), width, height)
    return np.abs(p[..., 1] - t[..., 1]).max(axis=-1) / float(height)


def horizon_curve(errors: np.ndarray, max_error: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """The cumulative horizon-error curve of the horizon benchmarks (the paper's Fig. 4): the
    errors sorted and clipped at ``max_error``, x = [e_1 … e_n, max_error], y = [1/n … 1, 1]
    (the fraction of images with an error up to x). (N,) -> two (N + 1,) arrays; empty -> empty."""
    e = np.sort(np.minimum(np.asarray(errors, dtype=np.float64).reshape(-1), max_error))
    n = len(e)
    if n == 0:
        return np.zeros(0), np.zeros(0)
    return np.append(e, max_error), np.append(np.arange(1, n + 1) / n, 1.0)


def horizon_auc(errors: np.ndarray, max_error: float = 0.25) -> float:
    """Area under the cumulative horizon-error curve on [0, max_error], normalized to [0, 1].

    As the horizon benchmarks compute it: AUC = trapezoid(y, x) / max_error over
    ``horizon_curve``. (The curve starts at the smallest error, not at 0; this is the published
    protocol.) Empty input -> NaN.
    """
    x, y = horizon_curve(errors, max_error)
    if len(x) == 0:
        return float("nan")
    return float(np.trapezoid(y, x) / max_error)


def _horizon_aucs(errors: np.ndarray, max_error: float) -> np.ndarray:
    """:func:`horizon_auc` of each row of (R, n) errors at once -> (R,) (the bootstrap's inner
    loop, vectorised: the trapezoids of the sorted, clipped errors with y = i/n, then the last
    step to ``max_error`` at y = 1)."""
    e = np.sort(np.minimum(errors, max_error), axis=1)
    n = e.shape[1]
    y = np.arange(1, n + 1) / n
    area = ((e[:, 1:] - e[:, :-1]) * (y[1:] + y[:-1]) / 2.0).sum(axis=1) + (max_error - e[:, -1])
    return area / max_error


def horizon_auc_interval(errors: np.ndarray, level: float = 0.95, resamples: int = 2000, seed: int = 0,
                         max_error: float = 0.25) -> tuple[float, float]:
    """Percentile bootstrap interval of ``horizon_auc`` over the images: how much the AUC of this
    many images moves with which images were drawn. (N,) errors (non-finite ones are left out)
    -> (low, high) in [0, 1]; deterministic per seed. Fewer than 2 finite errors -> (NaN, NaN).
    """
    if not 0.0 < level < 1.0 or resamples < 1:
        raise ValueError(f"need 0 < level < 1 and resamples >= 1, got level={level}, resamples={resamples}")
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    e = e[np.isfinite(e)]
    n = len(e)
    if n < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    aucs = np.empty(resamples)
    chunk = max(1, 2_000_000 // n)  # bounded memory for the index draws
    for start in range(0, resamples, chunk):
        draws = rng.integers(0, n, size=(min(chunk, resamples - start), n))
        aucs[start:start + len(draws)] = _horizon_aucs(e[draws], max_error)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(aucs, [tail, 100.0 - tail])
    return float(low), float(high)


def horizon_auc_change_interval(before: np.ndarray, after: np.ndarray, level: float = 0.95, resamples: int = 2000,
                                seed: int = 0, max_error: float = 0.25) -> tuple[float, float, float]:
    """The AUC change from ``before`` to ``after``, two methods' (N,) horizon errors on the SAME
    images, with its paired percentile bootstrap (the same images drawn for both, so what the
    images share cancels: far tighter than comparing two intervals). A non-finite error on one
    side (that method gave no horizon) counts as a miss (``max_error``), so a method is not
    favoured for failing; images without an error on either side (no true horizon) are left out.
    -> (change, low, high), AUC fractions, the change on those same images; deterministic per seed."""
    if not 0.0 < level < 1.0 or resamples < 1:
        raise ValueError(f"need 0 < level < 1 and resamples >= 1, got level={level}, resamples={resamples}")
    a = np.asarray(before, dtype=np.float64).reshape(-1)
    b = np.asarray(after, dtype=np.float64).reshape(-1)
    if a.shape != b.shape:
        raise ValueError(f"paired errors need the same images, got {a.shape} and {b.shape}")
    keep = np.isfinite(a) | np.isfinite(b)
    a, b = np.where(np.isfinite(a), a, max_error)[keep], np.where(np.isfinite(b), b, max_error)[keep]
    n = len(a)
    if n < 2:
        return float("nan"), float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    changes = np.empty(resamples)
    chunk = max(1, 1_000_000 // n)
    for start in range(0, resamples, chunk):
        draws = rng.integers(0, n, size=(min(chunk, resamples - start), n))
        changes[start:start + len(draws)] = _horizon_aucs(b[draws], max_error) - _horizon_aucs(a[draws], max_error)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(changes, [tail, 100.0 - tail])
    return horizon_auc(b, max_error) - horizon_auc(a, max_error), float(low), float(high)


def auc_at_deg(errors_deg: np.ndarray, thresholds=(1.0, 5.0, 10.0)) -> dict:
    """AUC of the recall curve up to each threshold (degrees), as GeoCalib reports for roll,
    pitch and FoV (the pose AUC of SuperGlue): recall r_i = i/n at the sorted errors, the curve
    starts at (0, 0), is cut at the threshold, and its area is divided by the threshold.

    -> {threshold: auc in [0, 1]}. Empty input gives NaN.
    """
    e = np.sort(np.asarray(errors_deg, dtype=np.float64).reshape(-1))
    n = len(e)
    out = {}
    for t in thresholds:
        t = float(t)
        if n == 0:
            out[t] = float("nan")
            continue
        x = np.concatenate([[0.0], e])
        y = np.concatenate([[0.0], np.arange(1, n + 1) / n])
        k = int(np.searchsorted(x, t))  # points with error < t
        xs = np.append(x[:k], t)
        ys = np.append(y[:k], y[k - 1])
        out[t] = float(np.trapezoid(ys, xs) / t)
    return out


CONFIDENCE_BINS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)  # the reliability table's bins of confidence


def confidence_reliability(confidence: np.ndarray, errors: np.ndarray, tolerance: float = 0.05,
                           edges=CONFIDENCE_BINS) -> dict:
    """How well per-image confidences (N,) in [0, 1] tell the good answers from the bad: an answer
    is good when its horizon error (N,) (``horizon_errors``, / image height) is at most
    ``tolerance``. Pairs where either value is not finite are left out.

    -> {"tolerance", "n", "good" (the share of good answers), "auroc" (the chance that a good
    answer has a higher confidence than a bad one, ties counted half: the Mann-Whitney U over
    both counts; NaN when either kind is missing), "bins": per confidence bin [lo, hi) (the last
    one closed; a confidence outside the edges counts in ``n`` but in no bin), {"lo", "hi", "n",
    "good" (share, NaN when empty), "horizon_auc"}}."""
    from scipy.stats import mannwhitneyu

    c = np.asarray(confidence, dtype=np.float64).reshape(-1)
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    if c.shape != e.shape:
        raise ValueError(f"{len(c)} confidences for {len(e)} errors")
    keep = np.isfinite(c) & np.isfinite(e)
    c, e = c[keep], e[keep]
    good = e <= tolerance
    auroc = float("nan")
    if good.any() and not good.all():
        auroc = float(mannwhitneyu(c[good], c[~good]).statistic / (good.sum() * (~good).sum()))
    bins = []
    for k, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        m = (c >= lo) & ((c <= hi) if k == len(edges) - 2 else (c < hi))
        bins.append({"lo": float(lo), "hi": float(hi), "n": int(m.sum()),
                     "good": float(good[m].mean()) if m.any() else float("nan"), "horizon_auc": horizon_auc(e[m])})
    return {"tolerance": float(tolerance), "n": int(len(c)), "good": float(good.mean()) if len(c) else float("nan"),
            "auroc": auroc, "bins": bins}


def mean_median(errors: np.ndarray) -> dict:
    """{"mean", "median", "n"} of finite errors (NaN where none)."""
    e = np.asarray(errors, dtype=np.float64).reshape(-1)
    e = e[np.isfinite(e)]
    if len(e) == 0:
        return {"mean": float("nan"), "median": float("nan"), "n": 0}
    return {"mean": float(e.mean()), "median": float(np.median(e)), "n": int(len(e))}


def line_confusion(scores: np.ndarray, labels: np.ndarray, threshold: float = 0.5, ignore: int = -1) -> dict:
    """Confusion counts of a binary line classifier: scores (N,) probabilities or 0/1
    predictions (positive when >= ``threshold``), labels (N,) in {1, 0, ``ignore``}; lines
    labelled ``ignore`` or with NaN scores are left out. -> {"tp", "fp", "tn", "fn"} ints (they
    add over images, so pooled accuracies are exact)."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    y = np.asarray(labels).reshape(-1)
    keep = (y != ignore) & np.isfinite(s)
    pred = s[keep] >= threshold
    truth = y[keep] == 1
    return {"tp": int((pred & truth).sum()), "fp": int((pred & ~truth).sum()),
            "tn": int((~pred & ~truth).sum()), "fn": int((~pred & truth).sum())}


def classification_from_confusion(c: dict) -> dict:
    """{"tp", "fp", "tn", "fn"} -> {"accuracy", "precision", "recall", "n"} (NaN where undefined)."""
    tp, fp, tn, fn = (int(c[k]) for k in ("tp", "fp", "tn", "fn"))
    n = tp + fp + tn + fn
    nan = float("nan")
    return {"accuracy": (tp + tn) / n if n else nan, "precision": tp / (tp + fp) if tp + fp else nan,
            "recall": tp / (tp + fn) if tp + fn else nan, "n": n}


def line_classification_accuracy(scores: np.ndarray, labels: np.ndarray, threshold: float = 0.5, ignore: int = -1) -> dict:
    """Accuracy of a binary line classifier (the paper's Table 3: vertical or horizontal lines).

    scores (N,) probabilities or 0/1 predictions, labels (N,) in {1, 0, ``ignore``}; a line is
    predicted positive when its score is >= ``threshold``. Lines labelled ``ignore`` (or NaN
    scores) are left out. -> {"accuracy", "precision", "recall", "n"} (NaN where undefined).
    """
    return classification_from_confusion(line_confusion(scores, labels, threshold, ignore))
