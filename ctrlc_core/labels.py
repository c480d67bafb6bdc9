"""Convergence labels for line classification and the paper's pseudo horizontal VPs (§3.3).

All points and lines are homogeneous ``(..., 3)`` in normalized image coordinates (``camera.py``);
points may be at infinity (z = 0). The distance between a line l and a point v is the official
one, ``d(l, v) = |vᵀl| / (‖l‖‖v‖)``, which is also what the official loss thresholds (as |cos|).

``trace_labels`` runs the whole label pipeline and returns a ``PseudoVPTrace`` holding every
stage as plain arrays, for tests, the training data and the label stepper.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import camera
from . import lines as L

POSITIVE_THRESHOLD = float(np.sin(np.radians(2.0)))  # δ0: d <= δ0 -> label 1
NEGATIVE_THRESHOLD = float(np.sin(np.radians(5.0)))  # δ1: d >= δ1 -> label 0
HORIZON_THRESHOLD = float(np.sin(np.radians(2.5)))  # δ: candidates this close to the GT horizon
# Random line pairs -> candidate intersections. The paper gives no count. 2048 keeps the whole
# trace under 5 ms for 512 lines on 2 cores, and on York Urban the pseudo VPs are about as
# accurate as with 1024 or 4096 pairs (median 1.77° against 1.65° and 1.75°; docs/BENCHMARKS.md).
# With ~30% of the lines on one VP, ~180 of the pairs fall inside each family.
DEFAULT_NUM_PAIRS = 2048
INFINITY_EPS = 1e-9  # |z| of a unit homogeneous point below this: at infinity
DEGENERATE_EPS = 1e-9  # ‖l_i × l_j‖ below this: the two lines coincide, no intersection

POSITIVE, NEGATIVE, IGNORE = 1, 0, -1

_EPS = 1e-12


def point_line_distance(lines: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``d(l, v) = |vᵀl| / (‖l‖‖v‖)`` for every pair: (N, 3) lines, (M, 3) points -> (N, M).

    Zero lines or points give distance 1 (the largest), so they never count as converging.
    """
    lines = np.asarray(lines, dtype=np.float64).reshape(-1, 3)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    ln = np.linalg.norm(lines, axis=1)
    pn = np.linalg.norm(points, axis=1)
    d = np.abs(lines @ points.T) / np.maximum(np.outer(ln, pn), _EPS)
    d = np.where(np.outer(ln > _EPS, pn > _EPS), d, 1.0)
    return np.minimum(d, 1.0)


def classify_distance(d: np.ndarray, positive: float = POSITIVE_THRESHOLD, negative: float = NEGATIVE_THRESHOLD) -> np.ndarray:
    """Distances -> int8 labels: 1 if d <= δ0, 0 if d >= δ1, -1 (ignored) in between or NaN."""
    d = np.asarray(d, dtype=np.float64)
    labels = np.full(d.shape, IGNORE, dtype=np.int8)
    labels[d <= positive] = POSITIVE
    labels[d >= negative] = NEGATIVE
    return labels


def convergence_labels(lines: np.ndarray, points: np.ndarray, positive: float = POSITIVE_THRESHOLD, negative: float = NEGATIVE_THRESHOLD) -> np.ndarray:
    """c(l, v) in {1, 0, -1} for N lines and M points -> (N, M) int8."""
    return classify_distance(point_line_distance(lines, points), positive, negative)


def label_against_any(lines: np.ndarray, points: np.ndarray, positive: float = POSITIVE_THRESHOLD, negative: float = NEGATIVE_THRESHOLD) -> np.ndarray:
    """c^h: one label per line against a set of points -> (N,) int8.

    This is the max of the per-point labels under the order negative < ignored < positive,
    which equals thresholding the minimum distance, as the official loss does. With no points,
    every line is ignored (-1): nothing is known.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n = len(np.asarray(lines).reshape(-1, 3))
    if len(points) == 0:
        return np.full(n, IGNORE, dtype=np.int8)
    return classify_distance(point_line_distance(lines, points).min(axis=1), positive, negative)


# The stages of one trace as the debugger shows them, numbered 1..9 everywhere (console, timeline, text):
# the segments and their lines, then the seven steps of §3.3.
TRACE_STAGES = (
    "LSD segments",
    "line equations across the image",
    "all pairwise candidates",
    "candidates near the horizon",
    "support m_i of each candidate",
    "first VP and its inliers",
    "lines removed",
    "second VP and its inliers",
    "final labels",
)


@dataclass
class PseudoVPTrace:
    """Every stage of the label pipeline for one image (N lines, K candidates). Plain data.

    Inputs: ``lines`` (N, 3) unit lines, ``lengths`` (N,) segment lengths, ``valid`` (N,) lines that
    are finite and non-degenerate (others take no part and are labelled -1), ``zenith_vp`` (3,),
    ``horizon`` (3,) and the thresholds in ``params``.

    1. ``pair_index`` (K, 2) sampled line pairs and ``candidates`` (K, 3) their unit intersections;
       ``candidate_valid`` (K,) false where the two lines coincide; ``candidate_at_infinity`` (K,).
    2. ``horizon_distance`` (K,) d(horizon, candidate) and ``near_horizon`` (K,) <= δ.
    3. ``support`` (K,) m_i, the summed length of candidate i's inlier lines (0 if not near the
       horizon) and ``inlier_count`` (K,). Inliers are valid lines with d(l, v_i) <=
       ``inlier_threshold``. ``near_inliers`` (N, K_near) holds the inlier set of every candidate
       near the horizon, one column per entry of ``near_index`` (K_near,) = the candidates with
       ``near_horizon``, in order; :meth:`candidate_inliers` gives any candidate's set.
    4. ``first_index`` (-1 if none), ``first_vp`` (3,) (NaN if none) and ``first_inliers`` (N,).
    5. ``removed`` (N,): the lines taken out before the second search (= first inliers);
       ``second_excluded`` (K,): the candidates built from a removed line, which the second search
       skips (it also skips every candidate not near the horizon).
    6. ``second_support`` (K,) m_i and ``second_inlier_count`` (K,) over the remaining lines (0 for
       excluded candidates and those not near the horizon); ``second_index``, ``second_vp``,
       ``second_inliers`` (N,).
    7. ``zenith_distance`` (N,), ``zenith_labels`` (N,) c^z, ``horizontal_distance`` (N,) min over
       the found VPs, ``horizontal_labels`` (N,) c^h; ``zenith_ignore`` / ``horizontal_ignore``.

    ``segments`` (N, 4) ``[x0, y0, x1, y1]`` normalized: the segments the lines came from, when the
    caller gave them (else None), so that a viewer needs nothing beside the trace.

    ``status`` is ``"ok"`` (two VPs), ``"one_vp"``, ``"too_few_lines"``, ``"no_candidates"`` or
    ``"no_candidate_near_horizon"``; ``messages`` says in words what happened.
    """

    lines: np.ndarray
    lengths: np.ndarray
    valid: np.ndarray
    zenith_vp: np.ndarray
    horizon: np.ndarray
    params: dict
    pair_index: np.ndarray
    candidates: np.ndarray
    candidate_valid: np.ndarray
    candidate_at_infinity: np.ndarray
    horizon_distance: np.ndarray
    near_horizon: np.ndarray
    support: np.ndarray
    inlier_count: np.ndarray
    first_index: int
    first_vp: np.ndarray
    first_inliers: np.ndarray
    removed: np.ndarray
    second_support: np.ndarray
    second_index: int
    second_vp: np.ndarray
    second_inliers: np.ndarray
    zenith_distance: np.ndarray
    zenith_labels: np.ndarray
    horizontal_distance: np.ndarray
    horizontal_labels: np.ndarray
    status: str
    messages: list = field(default_factory=list)
    near_index: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    near_inliers: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    second_excluded: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    second_inlier_count: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    segments: np.ndarray | None = None

    @property
    def horizontal_vps(self) -> np.ndarray:
        """(M, 3) the pseudo horizontal VPs found, M in {0, 1, 2}."""
        vps = [v for v, i in ((self.first_vp, self.first_index), (self.second_vp, self.second_index)) if i >= 0]
        return np.array(vps).reshape(-1, 3)

    def candidate_inliers(self, index: int) -> np.ndarray:
        """(N,) bool: the inlier lines of candidate ``index`` (d(l, v) <= the inlier threshold,
        valid lines only), for any candidate: stored for those near the horizon, recomputed (one
        (N,) product) for the others; none for a degenerate candidate."""
        index = int(index)
        if not 0 <= index < len(self.candidates):
            raise IndexError(f"candidate {index} out of range (0..{len(self.candidates) - 1})")
        col = np.searchsorted(self.near_index, index)
        if col < len(self.near_index) and self.near_index[col] == index:
            return self.near_inliers[:, col].copy()
        if not self.candidate_valid[index]:
            return np.zeros(len(self.lines), dtype=bool)
        safe = np.where(self.valid[:, None], np.nan_to_num(self.lines), 0.0)
        d = point_line_distance(safe, self.candidates[index])[:, 0]
        return self.valid & (d <= self.params["inlier_threshold"])

    @property
    def zenith_ignore(self) -> np.ndarray:
        return self.zenith_labels == IGNORE

    @property
    def horizontal_ignore(self) -> np.ndarray:
        return self.horizontal_labels == IGNORE

    def label_counts(self) -> dict:
        """Counts of each label for c^z and c^h over all N lines."""
        out = {}
        for name, lab in (("zenith", self.zenith_labels), ("horizontal", self.horizontal_labels)):
            out[name] = {"positive": int((lab == POSITIVE).sum()), "negative": int((lab == NEGATIVE).sum()), "ignored": int((lab == IGNORE).sum())}
        return out

    def summary(self) -> list[str]:
        """One line per stage of :data:`TRACE_STAGES`, numbered as the stepper's timeline and text
        panel number them, then the status; for printing."""
        k = len(self.candidates)
        counts = self.label_counts()
        details = [
            f"{len(self.lines)} segments ({int(self.valid.sum())} valid)",
            f"{int(self.valid.sum())} lines l = p0 x p1",
            f"{k} random pairs -> {int(self.candidate_valid.sum())} intersections ({int((self.candidate_at_infinity & self.candidate_valid).sum())} at infinity)",
            f"{int(self.near_horizon.sum())} within d <= sin {np.degrees(np.arcsin(self.params['horizon_threshold'])):.1f}°",
            f"best m_i = {self.support.max() if k else 0.0:.3f} ({int(self.inlier_count.max()) if k else 0} inliers)",
            f"candidate {self.first_index}, {int(self.first_inliers.sum())} inliers" if self.first_index >= 0 else "none",
            f"{int(self.removed.sum())}",
            f"candidate {self.second_index}, {int(self.second_inliers.sum())} inliers" if self.second_index >= 0 else "none",
            f"zenith {counts['zenith']}, horizontal {counts['horizontal']}",
        ]
        lines = [f"{n}. {title}: {detail}" for n, (title, detail) in enumerate(zip(TRACE_STAGES, details), start=1)]
        return lines + [f"status: {self.status}" + (f" ({'; '.join(self.messages)})" if self.messages else "")]


def valid_lines_mask(lines: np.ndarray) -> np.ndarray:
    """(N,) finite, non-zero lines."""
    lines = np.asarray(lines, dtype=np.float64).reshape(-1, 3)
    return np.all(np.isfinite(lines), axis=1) & (np.linalg.norm(np.nan_to_num(lines), axis=1) > _EPS)


def sample_pairs(valid_index: np.ndarray, num_pairs: int, rng: np.random.Generator) -> np.ndarray:
    """(K, 2) random pairs of distinct entries of ``valid_index`` (uniform, with replacement)."""
    n = len(valid_index)
    if n < 2 or num_pairs <= 0:
        return np.zeros((0, 2), dtype=np.int64)
    i = rng.integers(0, n, num_pairs)
    j = rng.integers(0, n - 1, num_pairs)
    j = j + (j >= i)  # uniform over j != i
    return np.stack([valid_index[i], valid_index[j]], axis=1)


def _best_column(support: np.ndarray, lengths: np.ndarray, dist: np.ndarray, inliers: np.ndarray) -> int:
    """Index of the largest support m_i. The paper leaves ties open, and they are common (many
    candidates share one inlier set); among tied candidates we take the one whose inliers pass
    closest, by the length-weighted sum of d(l, v)."""
    tied = np.flatnonzero(support >= support.max() * (1.0 - 1e-12))
    if len(tied) == 1:
        return int(tied[0])
    residual = lengths @ np.where(inliers[:, tied], dist[:, tied], 0.0)
    return int(tied[np.argmin(residual)])


def pseudo_vp_trace(segments_n: np.ndarray, zenith_vp: np.ndarray, horizon: np.ndarray, focal_n: float | None = None,
                    num_pairs: int = DEFAULT_NUM_PAIRS, seed: int | np.random.Generator | None = 0) -> PseudoVPTrace:
    """THE label pipeline of training, the benchmark builder and the label stepper: the pseudo
    horizontal VPs of one image traced on ALL its segments (``segments_n`` (N, 4) normalized, not
    the line slots' resample), with its focal (``focal_n``: the angular horizon test) where known.
    ``seed``: the image's generator (the dataset's, after its line sampling)."""
    segments_n = np.asarray(segments_n, dtype=np.float64).reshape(-1, 4)
    return trace_labels(L.segments_to_lines(segments_n), L.segment_lengths(segments_n), zenith_vp, horizon,
                        num_pairs=num_pairs, seed=seed, focal_n=focal_n, segments=segments_n)


def trace_labels(
    lines: np.ndarray,
    lengths: np.ndarray,
    zenith_vp: np.ndarray,
    horizon: np.ndarray,
    num_pairs: int = DEFAULT_NUM_PAIRS,
    seed: int | np.random.Generator | None = 0,
    horizon_threshold: float = HORIZON_THRESHOLD,
    inlier_threshold: float = POSITIVE_THRESHOLD,
    positive: float = POSITIVE_THRESHOLD,
    negative: float = NEGATIVE_THRESHOLD,
    focal_n: float | None = None,
    segments: np.ndarray | None = None,
) -> PseudoVPTrace:
    """The label pipeline of §3.3 for one image with known zenith VP and horizon.

    lines (N, 3) and lengths (N,) of the segments (normalized units; NaN or zero lines allowed),
    zenith_vp (3,), horizon (3,) homogeneous normalized. ``num_pairs`` random pairs give the
    candidates; ``inlier_threshold`` (default δ0 = sin 2°) decides which lines support a candidate.

    ``focal_n`` (normalized focal), when given, makes the horizon test angular: the distance
    between the candidate's 3-D direction ``K⁻¹v`` and the horizon plane (normal ``Kᵀh``). This is
    what the official generator measured: every pseudo VP in the official GSV test list lies within
    2.5° of its horizon by this measure (max 2.499°), but only 84% by the uncalibrated d(h, v).
    Without it the test uses d(h, v) in normalized coordinates. Inliers and labels always use
    d(l, v) in normalized coordinates, as the official loss does.

    ``segments`` (N, 4), optional: the normalized segments of the lines, kept in the trace.

    Raises ValueError when ``lengths`` (or ``segments``) does not have one entry per line. Lines
    with a NaN, infinite, zero or negative length are invalid, like NaN or zero lines.
    """
    lines = np.asarray(lines, dtype=np.float64).reshape(-1, 3)
    n = len(lines)
    lengths = np.asarray(lengths, dtype=np.float64)
    if lengths.shape != (n,):
        raise ValueError(f"lengths must have shape ({n},), one per line; got {lengths.shape}")
    if segments is not None:
        segments = np.asarray(segments, dtype=np.float64)
        if segments.shape != (n, 4):
            raise ValueError(f"segments must have shape ({n}, 4), one per line; got {segments.shape}")
    zenith_vp = np.asarray(zenith_vp, dtype=np.float64).reshape(3)
    horizon = np.asarray(horizon, dtype=np.float64).reshape(3)
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    params = dict(num_pairs=num_pairs, focal_n=focal_n, horizon_threshold=horizon_threshold, inlier_threshold=inlier_threshold, positive=positive, negative=negative)
    messages: list[str] = []

    valid = valid_lines_mask(lines) & np.isfinite(lengths) & (lengths > 0)
    if (~valid).any():
        messages.append(f"{int((~valid).sum())} NaN, zero or non-finite-length lines ignored")
    safe_lines = np.where(valid[:, None], camera.unit(np.nan_to_num(lines)), 0.0)
    safe_lengths = np.where(valid, lengths, 0.0)

    # 1. candidates from random pairs
    pairs = sample_pairs(np.flatnonzero(valid), num_pairs, rng)
    raw = np.cross(safe_lines[pairs[:, 0]], safe_lines[pairs[:, 1]]) if len(pairs) else np.zeros((0, 3))
    raw_norm = np.linalg.norm(raw, axis=1)
    candidate_valid = raw_norm > DEGENERATE_EPS
    candidates = raw / np.maximum(raw_norm, _EPS)[:, None]
    at_infinity = np.abs(candidates[:, 2]) < INFINITY_EPS

    # 2. near the horizon
    if focal_n is None:
        horizon_distance = point_line_distance(horizon, candidates)[0]
    else:
        k_n = camera.intrinsics_normalized(focal_n)
        horizon_distance = point_line_distance(k_n.T @ horizon, candidates @ np.linalg.inv(k_n).T)[0]
    near = candidate_valid & (horizon_distance <= horizon_threshold)

    # 3. support m_i of the candidates near the horizon
    k = len(candidates)
    support = np.zeros(k)
    inlier_count = np.zeros(k, dtype=np.int64)
    near_idx = np.flatnonzero(near)
    dist_near = np.abs(safe_lines @ candidates[near_idx].T)  # (N, Kn) d(l, v): lines, candidates unit
    if not valid.all():
        dist_near[~valid] = np.inf  # zero rows would otherwise be at distance 0
    inliers_near = dist_near <= inlier_threshold
    inliers_f = inliers_near.astype(np.float64)  # once, so both supports are BLAS products
    support[near_idx], inlier_count[near_idx] = np.stack([safe_lengths, valid.astype(np.float64)]) @ inliers_f

    # 4. first VP
    first_index, first_vp, first_inliers = -1, np.full(3, np.nan), np.zeros(n, dtype=bool)
    if len(near_idx) and support[near_idx].max() > 0:
        col = _best_column(support[near_idx], safe_lengths, dist_near, inliers_near)
        first_index, first_vp, first_inliers = int(near_idx[col]), candidates[near_idx[col]], inliers_near[:, col].copy()

    # 5. remove its lines; 6. second VP over the remaining lines
    removed = first_inliers.copy()
    second_excluded = (removed[pairs[:, 0]] | removed[pairs[:, 1]]) if len(pairs) else np.zeros(0, dtype=bool)
    second_support = np.zeros(k)
    second_inlier_count = np.zeros(k, dtype=np.int64)
    second_index, second_vp, second_inliers = -1, np.full(3, np.nan), np.zeros(n, dtype=bool)
    if first_index >= 0:
        keep = valid & ~removed
        usable = ~second_excluded[near_idx]
        m2, c2 = np.where(usable, np.stack([safe_lengths * keep, keep.astype(np.float64)]) @ inliers_f, 0.0)
        second_support[near_idx], second_inlier_count[near_idx] = m2, c2
        if second_support[near_idx].max() > 0:
            col = _best_column(second_support[near_idx], safe_lengths * keep, dist_near, inliers_near)
            second_index, second_vp = int(near_idx[col]), candidates[near_idx[col]]
            second_inliers = inliers_near[:, col] & keep

    # 7. labels
    zenith_distance = point_line_distance(safe_lines, zenith_vp)[:, 0]
    zenith_labels = classify_distance(zenith_distance, positive, negative)
    found = np.array([v for v, i in ((first_vp, first_index), (second_vp, second_index)) if i >= 0]).reshape(-1, 3)
    if len(found):
        horizontal_distance = point_line_distance(safe_lines, found).min(axis=1)
        horizontal_labels = classify_distance(horizontal_distance, positive, negative)
    else:
        horizontal_distance = np.full(n, np.nan)
        horizontal_labels = np.full(n, IGNORE, dtype=np.int8)
    zenith_labels[~valid] = IGNORE
    horizontal_labels[~valid] = IGNORE

    # what happened
    if int(valid.sum()) < 2:
        status = "too_few_lines"
        messages.append(f"{int(valid.sum())} valid lines: no pair to intersect")
    elif not candidate_valid.any():
        status = "no_candidates"
        messages.append("every sampled pair is the same line: no intersection")
    elif first_index < 0:
        status = "no_candidate_near_horizon"
        messages.append(f"none of {int(candidate_valid.sum())} candidates lies within the horizon threshold")
    elif second_index < 0:
        status = "one_vp"
        messages.append("no candidate keeps support after removing the first VP's lines")
    else:
        status = "ok"
    if candidate_valid.any() and (at_infinity | ~candidate_valid).all():
        messages.append("all lines are parallel: every intersection is at infinity")

    return PseudoVPTrace(
        lines=lines, lengths=lengths, valid=valid, zenith_vp=zenith_vp, horizon=horizon, params=params,
        pair_index=pairs, candidates=candidates, candidate_valid=candidate_valid, candidate_at_infinity=at_infinity,
        horizon_distance=horizon_distance, near_horizon=near, support=support, inlier_count=inlier_count,
        first_index=first_index, first_vp=first_vp, first_inliers=first_inliers, removed=removed,
        second_support=second_support, second_index=second_index, second_vp=second_vp, second_inliers=second_inliers,
        zenith_distance=zenith_distance, zenith_labels=zenith_labels,
        horizontal_distance=horizontal_distance, horizontal_labels=horizontal_labels,
        status=status, messages=messages, near_index=near_idx, near_inliers=inliers_near,
        second_excluded=second_excluded, second_inlier_count=second_inlier_count, segments=segments,
    )


def reference_pseudo_vps_loop(lines, lengths, horizon, pairs, horizon_threshold=HORIZON_THRESHOLD, inlier_threshold=POSITIVE_THRESHOLD):
    """Plain per-pair, per-line Python loop over the same pairs: the slow reference that the
    vectorised ``trace_labels`` is tested and benchmarked against. Returns (first_index, second_index)."""
    import math

    lines = [tuple(map(float, l)) for l in np.asarray(lines, dtype=np.float64).reshape(-1, 3)]
    lengths = [float(x) for x in lengths]
    h = tuple(map(float, horizon))

    def dist(l, v, vn):
        return abs(l[0] * v[0] + l[1] * v[1] + l[2] * v[2]) / max(math.sqrt(l[0] ** 2 + l[1] ** 2 + l[2] ** 2) * vn, _EPS)

    cands = []  # (pair index, point, inlier list)
    for k, (i, j) in enumerate(np.asarray(pairs).tolist()):
        a, b = lines[i], lines[j]
        v = (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])
        vn = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
        if vn <= DEGENERATE_EPS or dist(h, v, vn) > horizon_threshold:
            continue
        inl = [dist(l, v, vn) <= inlier_threshold for l in lines]
        cands.append((k, i, j, inl))

    def best(removed):
        best_k, best_m = -1, 0.0
        for k, i, j, inl in cands:
            if removed[i] or removed[j]:
                continue
            m = sum(w for w, x, r in zip(lengths, inl, removed) if x and not r)
            if m > best_m:
                best_k, best_m = k, m
        return best_k

    none = [False] * len(lines)
    first = best(none)
    if first < 0:
        return -1, -1
    removed = next(inl for k, _, _, inl in cands if k == first)
    return first, best(removed)
