"""Weight-free single-image calibration from LSD line segments (the classical baseline).

From the segments alone this estimates the zenith vanishing point (VP), up to two horizontal VPs,
the horizon and the focal length (hence the vertical FoV, pitch and roll), in the spirit of
Tardif (2009) and Lu et al. (2017): exhaustive minimal sets (pairs of long segments), a robust
angular consistency score, weighted least-squares refinement and the Manhattan orthogonality
constraint. ``docs/CLASSICAL.md`` describes the algorithm, its fallbacks and its parameters.

Conventions are those of ``camera.py``: normalized image coordinates (centre origin, times
2/min(W, H), y down), the principal point is assumed at the image centre, homogeneous unit VPs
and horizon lines, radians inside.

The consistency of a segment with a VP (the measure used everywhere here) is the angle θ between
the segment's direction and the direction from its midpoint to the VP. It is well defined for
VPs at infinity and does not grow with the distance of the VP, unlike d(l, v). With the midpoint
m and unit direction d of a segment, θ comes from two dot products,
``sin θ ∝ a·v`` and ``cos θ ∝ b·v`` where ``a = (-d_y, d_x, d_y m_x - d_x m_y)`` (the segment's
line with a unit normal) and ``b = (d_x, d_y, -d·m)``, so scoring K hypotheses against N segments
is two (N, 3) @ (3, K) products.

One call: ``estimate(image, seed=0)`` or ``estimate_from_lines(lineset, seed=0)`` -> ``Estimate``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from . import camera
from . import lines as L

# statuses, best first
OK = "ok"
FOCAL_UNRESOLVED = "focal_unresolved"
NO_VERTICAL_SUPPORT = "no_vertical_support"
TOO_FEW_LINES = "too_few_lines"

ZENITH, NONE = 0, -1  # assignment codes; 1 and 2 are the rows of horizontal_vps


@dataclass(frozen=True)
class ClassicalParams:
    """Parameters of the estimator (degrees where the name says so; lengths in normalized units,
    where the short image side is 2). The defaults are the ones documented and benchmarked."""

    inlier_deg: float = 1.5  # θ at or below which a segment supports a VP
    score_deg: float = 2.0  # soft score: each segment adds length * max(0, 1 - sin²θ / sin²score_deg)
    vertical_seed_deg: float = 40.0  # zenith hypotheses come from segments this close to the image vertical
    vertical_score_deg: float = 65.0  # ... and are scored on the segments this close
    zenith_candidates: int = 1  # distinct zenith hypotheses each carried through the horizontal search
    zenith_seed_lines: int = 40  # ... the longest of them, all pairs
    max_roll_deg: float = 35.0  # prior: |roll| of a zenith hypothesis
    max_pitch_deg: float = 50.0  # prior: |pitch| of a zenith hypothesis (at the widest FoV, then at the estimated one)
    zenith_exclusion_deg: float = 3.0  # segments this consistent with the zenith are not used for horizontal VPs
    horizontal_seed_lines: int = 60  # horizontal hypotheses: all pairs of the longest remaining segments
    random_pairs: int = 512  # ... plus this many length-weighted random pairs (the seed draws them)
    max_horizontal_vps: int = 6  # distinct horizontal VPs extracted greedily before the Manhattan search
    horizon_tol_deg: float = 6.0  # a horizontal hypothesis must be this close to orthogonal to the zenith for some FoV
    orthogonality_tol_deg: float = 4.0  # Manhattan: all pairwise angles within this of 90° at the chosen focal
    swap_support_ratio: float = 0.25  # a horizontal VP may become the zenith only with this fraction of its support
    min_second_ratio: float = 0.1  # a Manhattan pair needs the weaker VP to have this fraction of the stronger's support
    fov_range_deg: tuple[float, float] = (20.0, 120.0)  # vertical FoV searched
    fov_prior_deg: float = 60.0  # used (clipped to the consistent range) when the focal is unresolved
    focal_resolve_deg: float = 1.0  # focals within this of the best orthogonality count as equally good ...
    focal_ratio_max: float = 2.0  # ... and the focal is unresolved when they span a wider ratio than this
    min_lines: int = 8  # fewer valid segments: status too_few_lines
    min_zenith_lines: int = 3  # fewer zenith inliers: status no_vertical_support
    min_zenith_support: float = 1.0  # ... or less total inlier length than this
    max_zenith_log10_nfa: float = 0.0  # ... or an inlier count this likely by chance (log10 NFA, see log10_nfa)
    min_horizontal_lines: int = 3  # a horizontal VP needs this many inliers
    min_horizontal_support: float = 0.1  # ... and this much inlier length
    refine_iters: int = 3  # reweighted least-squares iterations per VP refinement
    refine_power: float = 2.0  # refinement weights: length ** refine_power (2: endpoint-distance least squares)
    manhattan_refine: str = "horizon"  # "off", "horizon" or "all": joint refinement of an orthogonal triple and the focal (see manhattan_refine)
    horizon_mode: str = "fused"  # "fused", "vps" or "polar" (see _horizon_through)
    horizon_vp_sigma_deg: float = 2.0  # fused horizon: angular error of a horizontal VP with one inlier
    horizon_zenith_sigma_deg: float = 0.5  # fused horizon: angular error of the zenith direction

    def replace(self, **kw) -> "ClassicalParams":
        d = asdict(self)
        d.update(kw)
        return ClassicalParams(**d)


DEFAULT_PARAMS = ClassicalParams()


@dataclass
class Estimate:
    """One image's calibration. Normalized homogeneous coordinates (``camera.py``), radians.

    zenith_vp (3,) unit; horizontal_vps (k, 3) unit, k in {0, 1, 2}, strongest first; horizon (3,)
    unit line; focal_px (pixels), vfov (rad), pitch, roll (rad, official convention).
    confidence: ``zenith_support`` / ``horizontal_support`` (fraction of the total segment length
    assigned to the zenith / to the horizontal VPs, in [0, 1]), ``zenith_lines``,
    ``horizontal_lines`` (list of counts), ``focal_source`` ("manhattan" or "prior"),
    ``fov_interval_deg`` (the FoV range consistent with orthogonality, or None),
    ``orthogonality_deg`` (largest deviation from 90° among the VPs at the chosen focal, or None).
    status: ``ok``, ``focal_unresolved`` (FoV from the prior), ``no_vertical_support`` (horizon
    through two orthogonal horizontal VPs and the zenith they imply when such a pair exists, else
    an upright camera with the prior FoV), ``too_few_lines`` (upright camera, prior FoV);
    ``messages`` say why in words.
    assignment (N,) int8 per segment of ``lineset``: 0 zenith, 1 or 2 the row + 1 of
    horizontal_vps, -1 none.
    """

    zenith_vp: np.ndarray
    horizontal_vps: np.ndarray
    horizon: np.ndarray
    focal_px: float
    vfov: float
    pitch: float
    roll: float
    confidence: dict
    status: str
    assignment: np.ndarray
    lineset: L.LineSet
    messages: list = field(default_factory=list)

    @property
    def width(self) -> int:
        return self.lineset.width

    @property
    def height(self) -> int:
        return self.lineset.height

    @property
    def focal_n(self) -> float:
        return float(camera.focal_normalized_from_px(self.focal_px, self.width, self.height))

    @property
    def up(self) -> np.ndarray:
        return camera.up_from_zenith_vp(self.zenith_vp, self.focal_n)

    def as_dict(self) -> dict:
        """JSON-ready summary (degrees for angles)."""
        return {
            "status": self.status,
            "pitch_deg": float(np.degrees(self.pitch)),
            "roll_deg": float(np.degrees(self.roll)),
            "vfov_deg": float(np.degrees(self.vfov)),
            "focal_px": float(self.focal_px),
            "zenith_vp": self.zenith_vp.tolist(),
            "horizontal_vps": self.horizontal_vps.tolist(),
            "horizon": self.horizon.tolist(),
            "horizon_px": camera.horizon_border_points_px(self.horizon, self.width, self.height).tolist(),
            "confidence": self.confidence,
            "messages": list(self.messages),
        }


# ---------------------------------------------------------------------------------------------
# Segment geometry and the angular consistency measure
# ---------------------------------------------------------------------------------------------


@dataclass
class _Segs:
    """a (N, 3), b (N, 3) forms of the consistency measure; w (N,) lengths; vert_cos (N,) |cos| of
    the angle to the image vertical; index (N,) rows of the LineSet."""

    a: np.ndarray
    b: np.ndarray
    w: np.ndarray
    vert_cos: np.ndarray
    index: np.ndarray

    def take(self, sel) -> "_Segs":
        return _Segs(self.a[sel], self.b[sel], self.w[sel], self.vert_cos[sel], self.index[sel])


def _segment_forms(segments: np.ndarray) -> tuple[_Segs, np.ndarray]:
    """(N, 4) normalized segments -> (_Segs of the valid ones, (N,) valid mask)."""
    segments = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    p0, p1 = segments[:, :2], segments[:, 2:]
    delta = p1 - p0
    length = np.linalg.norm(delta, axis=1)
    valid = np.isfinite(length) & (length > 1e-9) & np.all(np.isfinite(segments), axis=1)
    idx = np.flatnonzero(valid)
    d = delta[idx] / length[idx, None]
    m = 0.5 * (p0[idx] + p1[idx])
    a = np.stack([-d[:, 1], d[:, 0], d[:, 1] * m[:, 0] - d[:, 0] * m[:, 1]], axis=1)
    b = np.stack([d[:, 0], d[:, 1], -(d * m).sum(axis=1)], axis=1)
    return _Segs(a, b, length[idx], np.abs(d[:, 1]), idx), valid


def consistency_sin2(a: np.ndarray, b: np.ndarray, points: np.ndarray) -> np.ndarray:
    """sin² of the angle between each segment and the direction from its midpoint to each point.

    a, b (N, 3) segment forms (module docstring), points (K, 3) homogeneous -> (N, K) in [0, 1].
    A point on a segment's midpoint (undefined direction) gives 1.
    """
    s = a @ points.T
    c = b @ points.T
    s2 = s * s
    den = s2 + c * c
    return np.where(den > 1e-300, s2 / np.maximum(den, 1e-300), 1.0)


def segment_vp_angles(segments: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Public form of the measure: (N, 4) normalized segments, (K, 3) points -> (N, K) angles θ in
    radians, in [0, π/2]. Invalid (zero-length) segments give π/2."""
    forms, valid = _segment_forms(segments)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    out = np.full((len(valid), len(points)), np.pi / 2)
    out[valid] = np.arcsin(np.sqrt(np.clip(consistency_sin2(forms.a, forms.b, points), 0.0, 1.0)))
    return out


def refine_vp(a: np.ndarray, b: np.ndarray, w: np.ndarray, v0: np.ndarray, iters: int = 3) -> np.ndarray:
    """Weighted least squares for one VP: minimise Σ w sin²θ by reweighting.

    With the current v, sin²θ_i = (a_i·v)² / |v_xy - v_w m_i|², so each pass takes the smallest
    eigenvector of Σ w_i a_i a_iᵀ / |v_xy - v_w m_i|² (the denominators from the previous v).
    a, b (N, 3), w (N,) weights, v0 (3,) -> (3,) unit VP with the sign of v0.
    """
    v = camera.unit(np.asarray(v0, dtype=np.float64))
    if len(a) < 2:
        return v
    for _ in range(max(1, iters)):
        s, c = a @ v, b @ v
        den = np.maximum(s * s + c * c, 1e-12)
        m = (a * (w / den)[:, None]).T @ a
        vals, vecs = np.linalg.eigh(m)
        new = vecs[:, 0]
        v = new if new @ v >= 0 else -new
    return v


# ---------------------------------------------------------------------------------------------
# Focal length from orthogonality
# ---------------------------------------------------------------------------------------------


def calibrated_cos(p: np.ndarray, q: np.ndarray, focal_n: np.ndarray) -> np.ndarray:
    """|cos| of the 3-D angle between the directions K⁻¹p and K⁻¹q, K = diag(f, f, 1) (principal
    point at the centre). p (..., 3), q (..., 3) broadcastable, focal_n (G,) -> (..., G)."""
    p = np.asarray(p, dtype=np.float64)[..., None, :]
    q = np.asarray(q, dtype=np.float64)[..., None, :]
    g = 1.0 / np.asarray(focal_n, dtype=np.float64) ** 2
    pq = (p[..., 0] * q[..., 0] + p[..., 1] * q[..., 1]) * g + p[..., 2] * q[..., 2]
    pp = (p[..., 0] ** 2 + p[..., 1] ** 2) * g + p[..., 2] ** 2
    qq = (q[..., 0] ** 2 + q[..., 1] ** 2) * g + q[..., 2] ** 2
    return np.abs(pq) / np.sqrt(np.maximum(pp * qq, 1e-300))


def focal_from_orthogonal_vps(v1: np.ndarray, v2: np.ndarray) -> float:
    """Closed form for two orthogonal finite VPs and the principal point at the centre:
    f² = -(v1·v2)_xy / (v1_w v2_w) (normalized units). NaN when not positive or not finite."""
    v1 = np.asarray(v1, dtype=np.float64)
    v2 = np.asarray(v2, dtype=np.float64)
    den = v1[2] * v2[2]
    if abs(den) < 1e-12:
        return float("nan")
    f2 = -(v1[0] * v2[0] + v1[1] * v2[1]) / den
    return float(np.sqrt(f2)) if f2 > 0 else float("nan")


def _focal_grid(params: ClassicalParams, width: int, height: int, n: int) -> np.ndarray:
    lo, hi = np.radians(params.fov_range_deg[0]), np.radians(params.fov_range_deg[1])
    f_hi = float(camera.focal_normalized_from_vfov(lo, width, height))
    f_lo = float(camera.focal_normalized_from_vfov(hi, width, height))
    return np.geomspace(f_lo, f_hi, n)


# ---------------------------------------------------------------------------------------------
# Stages
# ---------------------------------------------------------------------------------------------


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


def _products(a: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(N, 3) @ (K, 3)ᵀ in column blocks small enough that BLAS runs each on one thread: a
    multi-threaded BLAS is many times slower on products this thin (and on a busy machine)."""
    n, k = len(a), len(h)
    step = max(16, (1 << 15) // max(n, 1))
    if k <= step:
        return a @ h.T
    out = np.empty((n, k), dtype=np.result_type(a, h))
    for i in range(0, k, step):
        out[:, i : i + step] = a @ h[i : i + step].T
    return out


def _soft_scores(segs: "_Segs", hyp: np.ndarray, sin2_score: float) -> np.ndarray:
    """(N, K) float32 soft support max(0, 1 - sin²θ / sin²τ) of N segments for K hypotheses
    (float32: this is the largest array of the estimator; the scores need no more)."""
    h32 = hyp.astype(np.float32)
    s = _products(segs.a.astype(np.float32), h32)
    c = _products(segs.b.astype(np.float32), h32)
    s *= s
    c *= c
    c += s
    np.maximum(c, np.float32(1e-30), out=c)
    np.divide(s, c, out=s)
    s *= np.float32(-1.0 / sin2_score)
    s += np.float32(1.0)
    np.maximum(s, np.float32(0.0), out=s)
    return s


def _weighted_sum(w: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(N,) @ (N, K) without BLAS threads (see ``_products``) -> (K,) float64."""
    return np.einsum("i,ik->k", w.astype(np.float32), m).astype(np.float64)


def log10_nfa(k: int, n: int, p: float, n_tests: int) -> float:
    """log10 of the number of false alarms of a VP with k inliers among n segments: n_tests times
    the probability that a Binomial(n, p) reaches k (p: chance that a segment of random direction
    passes within the inlier angle). Below 0 (NFA < 1) the support is unlikely to be chance."""
    import math

    if k <= 0:
        return math.log10(max(n_tests, 1))
    if k > n:
        return -math.inf
    lp, lq = math.log(p), math.log1p(-p)
    terms = [math.lgamma(n + 1) - math.lgamma(j + 1) - math.lgamma(n - j + 1) + j * lp + (n - j) * lq for j in range(k, n + 1)]
    m = max(terms)
    log_tail = m + math.log(sum(math.exp(t - m) for t in terms))
    return (math.log(max(n_tests, 1)) + log_tail) / math.log(10)


def _zenith_prior_ok(v: np.ndarray, params: ClassicalParams, focal_n: float) -> np.ndarray:
    """(K, 3) zenith hypotheses -> (K,) whether |roll| <= max_roll_deg and |pitch| <= max_pitch_deg
    at the normalized focal ``focal_n`` (pass the smallest focal of the range, the widest FoV,
    to check the pitch for every FoV at once)."""
    xy = np.abs(v[:, :2])
    w = np.abs(v[:, 2])
    roll_ok = np.arctan2(xy[:, 0], xy[:, 1]) <= np.radians(params.max_roll_deg)
    # |pitch| <= max  <=>  distance of the VP from the centre >= f cot(max_pitch)
    dist_ok = np.hypot(xy[:, 0], xy[:, 1]) >= focal_n / np.tan(np.radians(params.max_pitch_deg)) * w
    return roll_ok & dist_ok


def _refine_with_inliers(segs: _Segs, v: np.ndarray, usable: np.ndarray, params: ClassicalParams):
    """Inliers of v among the usable segments, refit, twice -> (v, inlier mask (N,), support)."""
    s2_in = np.sin(np.radians(params.inlier_deg)) ** 2
    inl = usable & (consistency_sin2(segs.a, segs.b, v[None])[:, 0] <= s2_in)
    for _ in range(2):
        if inl.sum() < 2:
            break
        v = refine_vp(segs.a[inl], segs.b[inl], segs.w[inl] ** params.refine_power, v, params.refine_iters)
        inl = usable & (consistency_sin2(segs.a, segs.b, v[None])[:, 0] <= s2_in)
    return v, inl, float(segs.w[inl].sum())


def _zenith_candidates(segs: _Segs, lines: np.ndarray, params: ClassicalParams, f_min: float) -> list:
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
    hyp = hyp[_zenith_prior_ok(hyp, params, f_min)]
    if len(hyp) == 0:
        return []
    # segments far from vertical cannot support a zenith that satisfies the prior
    scored = segs.vert_cos >= np.cos(np.radians(params.vertical_score_deg))
    sub = segs.take(scored)
    kappa = _soft_scores(sub, hyp, np.sin(np.radians(params.score_deg)) ** 2)
    free = np.ones(len(sub.w), bool)
    out = []
    tried = np.zeros(len(hyp), bool)
    for _ in range(3 * params.zenith_candidates):
        if len(out) >= params.zenith_candidates:
            break
        score = np.where(tried, -1.0, _weighted_sum(sub.w * free, kappa))
        k = int(np.argmax(score))
        if score[k] <= 0:
            break
        tried[k] = True
        v, inl, support = _refine_with_inliers(segs, hyp[k], np.ones(n, bool), params)
        if not _zenith_prior_ok(v[None], params, f_min)[0]:
            continue
        k_in = int((inl & scored).sum())
        p = min(0.5, params.inlier_deg / params.vertical_score_deg)  # a random direction within ±inlier_deg of the VP's
        # the two segments that made the hypothesis pass through it by construction: not evidence
        out.append((v, inl, support, log10_nfa(k_in - 2, int(scored.sum()) - 2, p, len(hyp))))
        free &= ~inl[scored]
    return out


def _horizontal_vps(segs: _Segs, lines: np.ndarray, zenith: np.ndarray, usable: np.ndarray, grid: np.ndarray, params: ClassicalParams, rng: np.random.Generator):
    """Greedy distinct horizontal VPs among the usable segments -> list of (vp, inlier mask, support)."""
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
    if zenith is not None:  # no zenith: every hypothesis is admissible (the fallback of estimate_from_lines)
        hyp = hyp[calibrated_cos(hyp, zenith, coarse).min(axis=1) <= sin_h]
    if len(hyp) == 0:
        return []
    sub = segs.take(idx)
    kappa = _soft_scores(sub, hyp, np.sin(np.radians(params.score_deg)) ** 2)
    free = np.ones(len(idx), bool)
    found = []
    tried = np.zeros(len(hyp), bool)
    for _ in range(params.max_horizontal_vps * 2):
        if len(found) >= params.max_horizontal_vps:
            break
        score = np.where(tried, -1.0, _weighted_sum(sub.w * free, kappa))
        k = int(np.argmax(score))
        if score[k] < params.min_horizontal_support:
            break
        tried[k] = True
        usable_now = np.zeros(len(segs.w), bool)
        usable_now[idx[free]] = True
        v, inl, support = _refine_with_inliers(segs, hyp[k], usable_now, params)
        if zenith is not None and calibrated_cos(v, zenith, coarse).min() > sin_h:
            continue
        if inl.sum() < params.min_horizontal_lines or support < params.min_horizontal_support:
            continue
        found.append((v, inl, support))
        free &= ~inl[idx]
    return found


def _focal_profile(points: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """(P, 3) mutually orthogonal VPs -> (G,) largest |cos| over all pairs at each focal."""
    pi, pj = np.triu_indices(len(points), k=1)
    return calibrated_cos(points[pi], points[pj], grid).max(axis=0)


def _consistent_interval(profile: np.ndarray, sin_tol: float):
    """Grid index range (lo, hi) around the profile's minimum where it stays <= sin_tol, or None."""
    best = int(np.argmin(profile))
    if profile[best] > sin_tol:
        return None
    ok = profile <= sin_tol
    lo = best
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    hi = best
    while hi < len(profile) - 1 and ok[hi + 1]:
        hi += 1
    return lo, hi


def _manhattan(zenith: np.ndarray, found: list, grid: np.ndarray, params: ClassicalParams):
    """Best Manhattan-consistent choice among the found horizontal VPs, by summed support: a
    single VP, or a pair whose three VPs (with the zenith) are pairwise orthogonal within the
    tolerance at some focal in range and whose weaker VP has at least ``min_second_ratio`` of the
    stronger's support. -> (indices into found, profile (G,) or None)."""
    if not found:
        return [], None
    sin_tol = np.sin(np.radians(params.orthogonality_tol_deg))
    best, best_score = [0], found[0][2]
    best_profile = None
    for i in range(len(found)):
        for j in range(i + 1, len(found)):
            si, sj = found[i][2], found[j][2]
            if si + sj <= best_score or min(si, sj) < params.min_second_ratio * max(si, sj):
                continue
            prof = _focal_profile(np.stack([zenith, found[i][0], found[j][0]]), grid)
            if prof.min() <= sin_tol:
                best, best_score, best_profile = [i, j], si + sj, prof
    if best_profile is None:  # the strongest alone; its angle to the zenith may still fix the focal
        best_profile = _focal_profile(np.stack([zenith, found[best[0]][0]]), grid)
    return best, best_profile


def _horizon_through(points: np.ndarray, counts, zenith: np.ndarray, focal_n: float, params: ClassicalParams) -> np.ndarray:
    """Horizon from the chosen horizontal VPs (k, 3) with their inlier counts, the zenith and the focal.

    ``horizon_mode="polar"``: the polar of the zenith (principal point at the centre).
    ``"vps"``: through the two VPs (one VP: through it, perpendicular to the zenith direction).
    ``"fused"``: the line l = (n, -c) with n close to the zenith's image direction n_z, fitted by
    weighted least squares: each VP v contributes (n·v_xy - c v_w) / σ_v where σ_v is its image
    displacement perpendicular to the horizon for an angular error ``horizon_vp_sigma_deg`` /
    sqrt(inliers) (it grows as (f² + ρ²) / f with the VP's distance ρ from the centre, so a VP at
    infinity only constrains the orientation), and the orientation n = n_z + δ n_z⊥ has the prior
    δ ~ 0 with σ = ``horizon_zenith_sigma_deg`` · sqrt(ρ_z² + f²) / ρ_z. Linear in (δ, c).
    """
    polar = camera.horizon_from_zenith_vp(zenith, camera.intrinsics_normalized(focal_n))
    mode = params.horizon_mode
    if mode == "polar" or len(points) == 0:
        return polar
    n_z = polar[:2] / max(np.linalg.norm(polar[:2]), 1e-12)
    if mode == "vps":
        if len(points) >= 2:
            return camera.unit(np.cross(points[0], points[1]))
        p = points[0]
        return camera.unit(np.array([n_z[0] * p[2], n_z[1] * p[2], -(n_z[0] * p[0] + n_z[1] * p[1])]))
    n_p = np.array([-n_z[1], n_z[0]])
    f = focal_n
    pts = camera.unit(np.asarray(points, dtype=np.float64))
    xy, w = pts[:, :2], pts[:, 2]
    sig = np.radians(params.horizon_vp_sigma_deg) / np.sqrt(np.maximum(np.asarray(counts, dtype=np.float64), 1.0))
    scale = f / (sig * (f * f * w * w + (xy * xy).sum(axis=1)))  # 1/σ_v for unit homogeneous v
    rows = np.stack([xy @ n_p, -w], axis=1) * scale[:, None]
    rhs = -(xy @ n_z) * scale
    zxy = np.linalg.norm(zenith[:2])
    sig_phi = np.radians(params.horizon_zenith_sigma_deg) * np.sqrt(zxy**2 + (f * zenith[2]) ** 2) / max(zxy, 1e-12)
    rows = np.vstack([rows, [1.0 / sig_phi, 0.0]])
    rhs = np.append(rhs, 0.0)
    sol, *_ = np.linalg.lstsq(rows, rhs, rcond=None)
    n = n_z + sol[0] * n_p
    return camera.unit(np.array([n[0], n[1], -sol[1]]))


# ---------------------------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------------------------


def _solve_given_zenith(segs: _Segs, lines: np.ndarray, zenith: np.ndarray, grid: np.ndarray, params: ClassicalParams, rng: np.random.Generator):
    """Horizontal VPs and the Manhattan choice for one zenith -> (found, chosen, profile)."""
    s2_ex = np.sin(np.radians(params.zenith_exclusion_deg)) ** 2
    usable = consistency_sin2(segs.a, segs.b, zenith[None])[:, 0] > s2_ex
    found = _horizontal_vps(segs, lines, zenith, usable, grid, params, rng)
    chosen, profile = _manhattan(zenith, found, grid, params)
    return found, chosen, profile


def _focal_from_profile(profile, grid: np.ndarray, f_prior: float, params: ClassicalParams):
    """-> (focal_n, source "manhattan" | "prior", (lo, hi) grid interval of the consistent focals or None).

    Consistent: the best orthogonality is within ``orthogonality_tol_deg``. Resolved: the focals
    whose orthogonality is within ``focal_resolve_deg`` of the best form a bounded interval no
    wider than the ratio ``focal_ratio_max``; otherwise the prior, clipped to the consistent interval.
    """
    if profile is None:
        return f_prior, "prior", None
    iv = _consistent_interval(profile, np.sin(np.radians(params.orthogonality_tol_deg)))
    if iv is None:
        return f_prior, "prior", None
    best_deg = float(np.degrees(np.arcsin(min(1.0, profile.min()))))
    lo, hi = _consistent_interval(profile, np.sin(np.radians(min(89.0, best_deg + params.focal_resolve_deg))))
    if lo > 0 and hi < len(grid) - 1 and grid[hi] / grid[lo] <= params.focal_ratio_max:
        k = int(np.argmin(profile))
        f = float(grid[k])
        if 0 < k < len(grid) - 1:  # parabola through the three grid values, in log f
            y0, y1, y2 = profile[k - 1], profile[k], profile[k + 1]
            den = y0 - 2 * y1 + y2
            if den > 0:
                t = float(np.clip(0.5 * (y0 - y2) / den, -1.0, 1.0))
                f = float(np.exp(np.log(grid[k]) + t * (np.log(grid[k + 1]) - np.log(grid[k]))))
        return f, "manhattan", iv
    return float(np.clip(f_prior, grid[iv[0]], grid[iv[1]])), "prior", iv


def _verticality(v: np.ndarray, focal_n: float) -> np.ndarray:
    """|cos| of the angle between the 3-D direction K⁻¹v and the camera's y axis, (K, 3) -> (K,)."""
    d = camera.unit(np.concatenate([v[:, :2] / focal_n, v[:, 2:3]], axis=1))
    return np.abs(d[:, 1])


def _rotvec(x: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (3,) -> (3, 3) matrix."""
    t = float(np.linalg.norm(x))
    if t < 1e-15:
        return np.eye(3)
    k = x / t
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(t) * kx + (1.0 - np.cos(t)) * (kx @ kx)


def manhattan_refine(segs: _Segs, codes: np.ndarray, vps: np.ndarray, focal_n: float, fit_focal: bool,
                     params: ClassicalParams, iters: int = 5):
    """Joint refinement of an exactly orthogonal VP triple (and optionally the focal) on the
    assigned segments: Gauss-Newton (forward-difference Jacobian) on the rotation (3 parameters)
    and log f, minimising the Huber-weighted Σ w sin²θ (w = length^refine_power, Huber scale
    sin 1°), principal point at the centre. The triple starts from the rotation closest to the
    back-projected VPs (SVD); with two VPs the third is their cross product.

    codes (Nv,) the VP row of each valid segment or -1; vps (k, 3), k in {2, 3}, zenith first.
    -> ((3, 3) refined VPs, zenith first, then the rows matching vps[1:], then any implied one;
    focal_n).
    """
    vps = np.asarray(vps, dtype=np.float64).reshape(-1, 3)
    k_inv = np.diag([1.0 / focal_n, 1.0 / focal_n, 1.0])
    d = camera.unit(vps @ k_inv.T)
    if len(d) == 2:
        d = np.vstack([d, camera.unit(np.cross(d[0], d[1]))])
    u, _, vt = np.linalg.svd(d.T)
    r0 = u @ vt  # closest rotation to the (not exactly orthogonal) directions, as columns
    sel = codes >= 0
    a, b = segs.a[sel], segs.b[sel]
    w = segs.w[sel] ** params.refine_power
    which = codes[sel].astype(int)
    n_par = 4 if fit_focal else 3
    scale = np.sin(np.radians(1.0))

    def model(x):
        f = focal_n * np.exp(x[3]) if fit_focal else focal_n
        return (np.diag([f, f, 1.0]) @ (_rotvec(x[:3]) @ r0)).T, f  # rows: VPs

    def resid(x):
        v = model(x)[0][which]
        sn, cs = (a * v).sum(axis=1), (b * v).sum(axis=1)
        return sn * np.sign(cs + 1e-300) / np.sqrt(np.maximum(sn * sn + cs * cs, 1e-300))

    x = np.zeros(n_par)
    if sel.sum() < n_par + 2:
        return model(x)[0], focal_n
    h = 1e-6
    for _ in range(iters):
        r = resid(x)
        rw = w * np.minimum(1.0, scale / np.maximum(np.abs(r), 1e-300))  # Huber weights
        jac = np.empty((len(r), n_par))
        for j in range(n_par):  # forward differences: the residuals are smooth and small
            e = np.zeros(n_par)
            e[j] = h
            jac[:, j] = (resid(x + e) - r) / h
        jw = jac * rw[:, None]
        step = np.linalg.lstsq(jw.T @ jac + 1e-12 * np.eye(n_par), -(jw.T @ r), rcond=None)[0]
        x = x + step
        if np.abs(step).max() < 1e-7:
            break
    v, f = model(x)
    return v, f


def _assign(segs: _Segs, vps: np.ndarray, params: ClassicalParams) -> np.ndarray:
    """(Nv,) int8 code of each valid segment: the row of ``vps`` (zenith first) it is closest to
    by the consistency angle, if within ``inlier_deg``, else -1."""
    if len(vps) == 0:
        return np.full(len(segs.w), NONE, dtype=np.int8)
    s2 = consistency_sin2(segs.a, segs.b, np.asarray(vps).reshape(-1, 3))
    best = np.argmin(s2, axis=1)
    ok = s2[np.arange(len(best)), best] <= np.sin(np.radians(params.inlier_deg)) ** 2
    return np.where(ok, best, NONE).astype(np.int8)


def _horizon_only(segs: _Segs, lines: np.ndarray, grid: np.ndarray, f_prior: float, params: ClassicalParams,
                  rng: np.random.Generator, lineset: L.LineSet, messages: list):
    """Fallback without vertical support: the strongest pair of VPs that can be two orthogonal
    horizontal directions (their line within ``max_roll_deg`` of the image horizontal, orthogonal
    within the tolerance at some focal in range, the zenith they imply within the roll / pitch
    prior). Its line is the horizon and the zenith is implied. -> Estimate or None."""
    width, height = lineset.width, lineset.height
    found = _horizontal_vps(segs, lines, None, np.ones(len(segs.w), bool), grid, params, rng)
    sin_tol = np.sin(np.radians(params.orthogonality_tol_deg))
    best = None
    for i in range(len(found)):
        for j in range(i + 1, len(found)):
            (vi, ii, si), (vj, ij, sj) = found[i], found[j]
            if min(si, sj) < params.min_second_ratio * max(si, sj) or (best is not None and si + sj <= best[0]):
                continue
            h = camera.unit(np.cross(vi, vj))
            if np.degrees(np.arctan2(abs(h[0]), abs(h[1]))) > params.max_roll_deg:
                continue
            prof = calibrated_cos(vi, vj, grid)
            if prof.min() > sin_tol:
                continue
            best = (si + sj, i, j, prof)
    if best is None:
        return None
    _, i, j, prof = best
    f, source, iv = _focal_from_profile(prof, grid, f_prior, params)
    vi, vj = found[i][0], found[j][0]
    horizon = camera.unit(np.cross(vi, vj))
    up = camera.up_from_horizon(horizon, f)
    zenith = camera.zenith_vp_from_up(up, f)
    if not _zenith_prior_ok(zenith[None], params, f)[0]:
        return None
    messages.append("horizon through two orthogonal horizontal VPs, zenith implied" + ("" if source == "manhattan" else f"; focal unresolved: FoV prior {params.fov_prior_deg:g}°"))
    vfov = float(camera.vfov_from_focal_normalized(f, width, height))
    pitch, roll = camera.pitch_roll_from_up(up)
    assignment = np.full(len(lineset), NONE, dtype=np.int8)
    codes = _assign(segs, np.stack([vi, vj]), params)
    assignment[segs.index] = np.where(codes >= 0, codes + 1, NONE)
    total = float(segs.w.sum())
    interval = None
    if iv is not None:
        interval = (float(np.degrees(camera.vfov_from_focal_normalized(grid[iv[1]], width, height))),
                    float(np.degrees(camera.vfov_from_focal_normalized(grid[iv[0]], width, height))))
    conf = dict(zenith_support=0.0, horizontal_support=float(segs.w[codes >= 0].sum() / total), zenith_lines=0,
                horizontal_lines=[int((codes == 0).sum()), int((codes == 1).sum())], focal_source=source,
                fov_interval_deg=interval, orthogonality_deg=float(np.degrees(np.arcsin(min(1.0, calibrated_cos(vi, vj, np.array([f]))[0])))))
    return Estimate(zenith, np.stack([vi, vj]), horizon, float(camera.focal_px_from_normalized(f, width, height)), vfov,
                    float(pitch), float(roll), conf, NO_VERTICAL_SUPPORT, assignment, lineset, messages)


def estimate_from_lines(lineset: L.LineSet, seed: int | np.random.Generator | None = 0, params: ClassicalParams = DEFAULT_PARAMS) -> Estimate:
    """Calibrate from the segments of one image (``lines.LineSet``). Deterministic per seed.

    Steps (``docs/CLASSICAL.md``): zenith hypotheses from pairs of long near-vertical segments
    under the roll / pitch prior, soft length-weighted angular scoring, refinement; for each of
    the best ``zenith_candidates`` zenith hypotheses, horizontal VPs extracted greedily from pairs
    of the remaining segments and the Manhattan choice with its focal profile; the solution with
    the largest total support wins; the VP of the triplet closest to the camera's vertical is the
    zenith; focal from the profile (or the prior); with a resolved focal, a joint Gauss-Newton
    refinement of an exactly orthogonal triple and the focal on the assigned segments gives the
    focal, the horizontal VPs and the horizon (the polar of the refined zenith), while the reported
    zenith stays the one fitted to its own segments (``manhattan_refine="horizon"``); otherwise the
    horizon is fused from the VPs and the zenith.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    width, height = lineset.width, lineset.height
    n_all = len(lineset)
    segs, _ = _segment_forms(lineset.segments)
    lines = segs.a / np.linalg.norm(segs.a, axis=1, keepdims=True) if len(segs.a) else np.zeros((0, 3))
    total = float(segs.w.sum())
    grid = _focal_grid(params, width, height, 256)
    f_prior = float(camera.focal_normalized_from_vfov(np.radians(params.fov_prior_deg), width, height))
    messages: list[str] = []
    assignment = np.full(n_all, NONE, dtype=np.int8)

    def fallback(status: str) -> Estimate:
        f = f_prior
        zenith = camera.zenith_vp_from_up(camera.up_from_pitch_roll(0.0, 0.0), f)
        horizon = camera.horizon_from_zenith_vp(zenith, camera.intrinsics_normalized(f))
        vfov = float(camera.vfov_from_focal_normalized(f, width, height))
        conf = dict(zenith_support=0.0, horizontal_support=0.0, zenith_lines=0, horizontal_lines=[],
                    focal_source="prior", fov_interval_deg=None, orthogonality_deg=None)
        return Estimate(zenith, np.zeros((0, 3)), horizon, float(camera.focal_px_from_normalized(f, width, height)),
                        vfov, 0.0, 0.0, conf, status, assignment, lineset, messages)

    if len(segs.w) < params.min_lines:
        messages.append(f"{len(segs.w)} valid segments (< {params.min_lines}): upright camera and FoV prior {params.fov_prior_deg:g}° assumed")
        return fallback(TOO_FEW_LINES)

    candidates = [c[:3] for c in _zenith_candidates(segs, lines, params, grid[0])
                  if c[1].sum() >= params.min_zenith_lines and c[2] >= params.min_zenith_support and c[3] < params.max_zenith_log10_nfa]
    if not candidates:
        messages.append(f"no zenith VP with at least {params.min_zenith_lines} segments, support {params.min_zenith_support:g} "
                        f"and an inlier count unlikely by chance (log10 NFA < {params.max_zenith_log10_nfa:g})")
        est = _horizon_only(segs, lines, grid, f_prior, params, rng, lineset, messages)
        if est is not None:
            return est
        messages.append(f"upright camera and FoV prior {params.fov_prior_deg:g}° assumed")
        return fallback(NO_VERTICAL_SUPPORT)

    best = None
    for zenith, z_inl, z_support in candidates:
        zenith = zenith * (np.sign(zenith[2]) if abs(zenith[2]) > 1e-12 else 1.0)
        found, chosen, profile = _solve_given_zenith(segs, lines, zenith, grid, params, rng)
        score = z_support + sum(found[c][2] for c in chosen)
        if best is None or score > best[0] * (1.0 + 1e-9):
            best = (score, zenith, z_inl, z_support, found, chosen, profile)
    _, zenith, _, z_support, found, chosen, profile = best
    hvps = [found[c][0] for c in chosen]
    h_sup = [found[c][2] for c in chosen]

    f, focal_source, iv = _focal_from_profile(profile, grid, f_prior, params)
    # The zenith is the VP of the triplet closest to the camera's vertical (a steep street VP can
    # look more "vertical" in the image than the true zenith when the camera pitches up), among
    # those that satisfy the roll / pitch prior at the chosen focal and have at least
    # ``swap_support_ratio`` of the zenith hypothesis' support. A zenith hypothesis that fails the
    # prior at the chosen focal, with no such replacement, is rejected.
    cands = [zenith] + hvps
    ok = _zenith_prior_ok(np.stack(cands), params, f)
    vert = _verticality(np.stack(cands), f)
    sup = np.array([z_support] + h_sup)
    eligible = [k for k in range(1, len(cands)) if ok[k] and sup[k] >= params.swap_support_ratio * z_support]
    k = max(eligible, key=lambda k: vert[k]) if eligible else 0
    swap = k > 0 and ((focal_source == "manhattan" and vert[k] > vert[0]) or not ok[0])
    if swap:
        messages.append("a horizontal VP is closer to the camera's vertical than the zenith hypothesis: roles swapped")
        zenith, hvps[k - 1] = hvps[k - 1], zenith
        z_support, h_sup[k - 1] = h_sup[k - 1], z_support
        zenith = zenith * (np.sign(zenith[2]) if abs(zenith[2]) > 1e-12 else 1.0)
    elif not ok[0]:
        messages.append(f"the zenith hypothesis breaks the roll / pitch prior at the estimated FoV {np.degrees(camera.vfov_from_focal_normalized(f, width, height)):.0f}°: rejected")
        est = _horizon_only(segs, lines, grid, f_prior, params, rng, lineset, messages)
        if est is not None:
            return est
        messages.append(f"upright camera and FoV prior {params.fov_prior_deg:g}° assumed")
        return fallback(NO_VERTICAL_SUPPORT)
    if profile is None:
        messages.append("no horizontal VP with enough support")
    elif iv is None:
        messages.append("the horizontal VPs are not orthogonal to the zenith for any FoV in range")
    if focal_source == "prior":
        messages.append(f"focal unresolved: FoV prior {params.fov_prior_deg:g}°" + (" clipped to the consistent interval" if iv else ""))

    interval = None
    if iv is not None:
        interval = (float(np.degrees(camera.vfov_from_focal_normalized(grid[iv[1]], width, height))),
                    float(np.degrees(camera.vfov_from_focal_normalized(grid[iv[0]], width, height))))
    hvps_arr = np.array(hvps).reshape(-1, 3)
    ortho = None
    if len(hvps_arr):
        ortho = float(np.degrees(np.arcsin(min(1.0, _focal_profile(np.vstack([zenith[None], hvps_arr]), np.array([f]))[0]))))
    codes = _assign(segs, np.vstack([zenith[None], hvps_arr]), params)  # 0 zenith, k the row k - 1 of hvps
    refined = None
    if params.manhattan_refine != "off" and len(hvps_arr) and focal_source == "manhattan":
        tri, f_new = manhattan_refine(segs, codes, np.vstack([zenith[None], hvps_arr]), f, True, params)
        if grid[0] <= f_new <= grid[-1]:
            f, refined = float(f_new), tri
            hvps_arr = tri[1 : 1 + len(hvps_arr)]
            if params.manhattan_refine == "all":
                zenith = tri[0] * (np.sign(tri[0][2]) if abs(tri[0][2]) > 1e-12 else 1.0)
            codes = _assign(segs, np.vstack([zenith[None], hvps_arr]), params)
    assignment[segs.index] = codes
    counts = [int((codes == k + 1).sum()) for k in range(len(hvps_arr))]
    if refined is not None:  # the refined triple is exactly orthogonal: its horizon is the polar of its zenith
        horizon = camera.horizon_from_zenith_vp(refined[0], camera.intrinsics_normalized(f))
        ortho = float(np.degrees(np.arcsin(min(1.0, _focal_profile(np.vstack([zenith[None], hvps_arr]), np.array([f]))[0]))))
    else:
        horizon = _horizon_through(hvps_arr, counts, zenith, f, params)
    vfov = float(camera.vfov_from_focal_normalized(f, width, height))
    pitch, roll = camera.pitch_roll_from_zenith_vp(zenith, vfov, width, height)
    conf = dict(zenith_support=float(segs.w[codes == 0].sum() / total), horizontal_support=float(segs.w[codes > 0].sum() / total),
                zenith_lines=int((codes == 0).sum()), horizontal_lines=counts,
                focal_source=focal_source, fov_interval_deg=interval, orthogonality_deg=ortho)
    status = OK if focal_source == "manhattan" else FOCAL_UNRESOLVED
    return Estimate(zenith, hvps_arr, horizon, float(camera.focal_px_from_normalized(f, width, height)), vfov, float(pitch), float(roll),
                    conf, status, assignment, lineset, messages)


def estimate(image: np.ndarray, seed: int | np.random.Generator | None = 0, params: ClassicalParams = DEFAULT_PARAMS,
             lsd_scale: float = 1.0, min_length_px: float = L.DEFAULT_MIN_LENGTH_PX) -> Estimate:
    """LSD on ``image`` ((H, W) or (H, W, C), any dtype ``lines.to_gray_u8`` takes), then
    ``estimate_from_lines``."""
    return estimate_from_lines(L.extract_lines(image, lsd_scale, min_length_px), seed=seed, params=params)
