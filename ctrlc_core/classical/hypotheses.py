"""VP hypotheses from minimal sets (pairs of segments): the roll / pitch prior on a zenith, the
ranked zenith candidates and the greedy extraction of distinct horizontal VPs.

``lines`` (N, 3) are the unit image lines of the valid segments (rows of ``SegmentForms``).
"""

from __future__ import annotations

import numpy as np

from .consistency import SegmentForms, log10_nfa, refine_with_inliers, soft_scores, weighted_sum
from .focal import calibrated_cos
from .params import ClassicalParams


def _all_pairs(n: int) -> np.ndarray:
    i, j = np.triu_indices(n, k=1)
    return np.stack([i, j], axis=1)


def _random_pairs(w: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    n = len(w)
    if n < 2 or k <= 0 or not np.isfinite(w).all() or w.sum() <= 0:
        return np.zeros((0, 2), dtype=np.int64)
    p = w / w.sum()
    i = rng.choice(n, k, p=p)
    j = rng.choice(n, k, p=p)
    keep = i != j
    return np.stack([i[keep], j[keep]], axis=1)


def _intersections(lines: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    if len(pairs) == 0:
        return np.zeros((0, 3))
    v = np.cross(lines[pairs[:, 0]], lines[pairs[:, 1]])
    nrm = np.linalg.norm(v, axis=1)
    ok = nrm > 1e-12
    return v[ok] / nrm[ok, None]


def _greedy(w: np.ndarray, kappa: np.ndarray, n_max: int, tries: int, too_weak, take) -> list:
    """Greedy extraction of distinct VPs from K scored hypotheses.

    w (n,) lengths and kappa (n, K) soft scores (``soft_scores``) of the n scored segments. Up to
    ``tries`` times, while fewer than ``n_max`` items are taken: the untried hypothesis with the
    best length-weighted score over the segments not yet claimed (the search ends when
    ``too_weak(score)``) goes to ``take(k, free)`` (k its column, free (n,) the unclaimed mask),
    which returns None to reject it or (item, claimed (n,) mask). -> the items taken, in order.
    """
    free = np.ones(len(w), bool)
    out = []
    tried = np.zeros(kappa.shape[1], bool)
    for _ in range(tries):
        if len(out) >= n_max:
            break
        score = np.where(tried, -1.0, weighted_sum(w * free, kappa))
        k = int(np.argmax(score))
        if too_weak(score[k]):
            break
        tried[k] = True
        got = take(k, free)
        if got is None:
            continue
        out.append(got[0])
        free &= ~got[1]
    return out


def zenith_prior_ok(v: np.ndarray, params: ClassicalParams, focal_n: float) -> np.ndarray:
    """(K, 3) zenith hypotheses -> (K,) whether |roll| <= max_roll_deg and |pitch| <= max_pitch_deg
    at the normalized focal ``focal_n`` (pass the smallest focal of the range, the widest FoV,
    to check the pitch for every FoV at once)."""
    xy = np.abs(v[:, :2])
    w = np.abs(v[:, 2])
    roll_ok = np.arctan2(xy[:, 0], xy[:, 1]) <= np.radians(params.max_roll_deg)
    # |pitch| <= max  <=>  distance of the VP from the centre >= f cot(max_pitch)
    dist_ok = np.hypot(xy[:, 0], xy[:, 1]) >= focal_n / np.tan(np.radians(params.max_pitch_deg)) * w
    return roll_ok & dist_ok


def zenith_candidates(segs: SegmentForms, lines: np.ndarray, params: ClassicalParams, f_min: float) -> list:
    """Up to ``params.zenith_candidates`` distinct refined zenith hypotheses, best first ->
    list of (v (3,), inlier mask (N,), support, log10 NFA of its inlier count)."""
    n = len(segs.w)
    cand = np.flatnonzero(segs.vert_cos >= np.cos(np.radians(params.vertical_seed_deg)))
    if len(cand) < 2:
        return []
    cand = cand[np.argsort(-segs.w[cand], kind="stable")[: params.zenith_seed_lines]]
    hyp = _intersections(lines[cand], _all_pairs(len(cand)))
    if len(hyp) == 0:
        return []
    hyp = hyp[zenith_prior_ok(hyp, params, f_min)]
    if len(hyp) == 0:
        return []
    # segments far from vertical cannot support a zenith that satisfies the prior
    scored = segs.vert_cos >= np.cos(np.radians(params.vertical_score_deg))
    sub = segs.take(scored)
    kappa = soft_scores(sub, hyp, np.sin(np.radians(params.score_deg)) ** 2)
    p = min(0.5, params.inlier_deg / params.vertical_score_deg)  # a random direction within ±inlier_deg of the VP's

    def take(k, free):  # the zenith's inliers are sought among all segments
        v, inl, support = refine_with_inliers(segs, hyp[k], np.ones(n, bool), params)
        if not zenith_prior_ok(v[None], params, f_min)[0]:
            return None
        k_in = int((inl & scored).sum())
        # the two segments that made the hypothesis pass through it by construction: not evidence
        return (v, inl, support, log10_nfa(k_in - 2, int(scored.sum()) - 2, p, len(hyp))), inl[scored]

    return _greedy(sub.w, kappa, params.zenith_candidates, 3 * params.zenith_candidates, lambda score: score <= 0, take)


def horizontal_vps(segs: SegmentForms, lines: np.ndarray, zenith: np.ndarray | None, usable: np.ndarray, grid: np.ndarray,
                   params: ClassicalParams, rng: np.random.Generator):
    """Greedy distinct horizontal VPs among the usable (N,) segments, each within ``horizon_tol_deg``
    of orthogonal to ``zenith`` (3,) at some focal of ``grid`` (G,) (no test when zenith is None)
    -> list of (vp (3,), inlier mask (N,), support), in the order extracted (best soft score first)."""
    idx = np.flatnonzero(usable)
    if len(idx) < 2:
        return []
    seeds = idx[np.argsort(-segs.w[idx], kind="stable")[: params.horizontal_seed_lines]]
    pairs = np.concatenate([seeds[_all_pairs(len(seeds))], idx[_random_pairs(segs.w[idx], params.random_pairs, rng)]])
    hyp = _intersections(lines, pairs)
    if len(hyp) == 0:
        return []
    sin_h = np.sin(np.radians(params.horizon_tol_deg))
    coarse = grid[:: max(1, len(grid) // 24)]
    if zenith is not None:  # no zenith: every hypothesis is admissible (the horizon-only fallback)
        hyp = hyp[calibrated_cos(hyp, zenith, coarse).min(axis=1) <= sin_h]
    if len(hyp) == 0:
        return []
    sub = segs.take(idx)
    kappa = soft_scores(sub, hyp, np.sin(np.radians(params.score_deg)) ** 2)

    def take(k, free):  # inliers only among the segments not yet claimed
        usable_now = np.zeros(len(segs.w), bool)
        usable_now[idx[free]] = True
        v, inl, support = refine_with_inliers(segs, hyp[k], usable_now, params)
        if zenith is not None and calibrated_cos(v, zenith, coarse).min() > sin_h:
            return None
        if inl.sum() < params.min_horizontal_lines or support < params.min_horizontal_support:
            return None
        return (v, inl, support), inl[idx]

    return _greedy(sub.w, kappa, params.max_horizontal_vps, params.max_horizontal_vps * 2,
                   lambda score: score < params.min_horizontal_support, take)
