"""The angular consistency of segments with VPs: segment forms, sin²θ, soft scores, inliers and
assignment, the single-VP least-squares refinement and the NFA of an inlier count.

θ is the angle between a segment's direction and the direction from its midpoint to the VP
(package docstring); ``a`` and ``b`` are the (N, 3) forms with sin θ ∝ a·v and cos θ ∝ b·v.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import camera
from .params import NONE, ClassicalParams


@dataclass
class SegmentForms:
    """a (N, 3), b (N, 3) forms of the consistency measure; w (N,) lengths; vert_cos (N,) |cos| of
    the angle to the image vertical; index (N,) rows of the LineSet."""

    a: np.ndarray
    b: np.ndarray
    w: np.ndarray
    vert_cos: np.ndarray
    index: np.ndarray

    def take(self, sel) -> "SegmentForms":
        return SegmentForms(self.a[sel], self.b[sel], self.w[sel], self.vert_cos[sel], self.index[sel])


def segment_forms(segments: np.ndarray) -> tuple[SegmentForms, np.ndarray]:
    """(N, 4) normalized segments -> (SegmentForms of the valid ones, (N,) valid mask)."""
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
    return SegmentForms(a, b, length[idx], np.abs(d[:, 1]), idx), valid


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
    forms, valid = segment_forms(segments)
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


def refine_with_inliers(segs: SegmentForms, v: np.ndarray, usable: np.ndarray, params: ClassicalParams):
    """Inliers of v (3,) among the usable (N,) segments, refit, twice -> (v, inlier mask (N,), support)."""
    s2_in = np.sin(np.radians(params.inlier_deg)) ** 2
    inl = usable & (consistency_sin2(segs.a, segs.b, v[None])[:, 0] <= s2_in)
    for _ in range(2):
        if inl.sum() < 2:
            break
        v = refine_vp(segs.a[inl], segs.b[inl], segs.w[inl] ** params.refine_power, v, params.refine_iters)
        inl = usable & (consistency_sin2(segs.a, segs.b, v[None])[:, 0] <= s2_in)
    return v, inl, float(segs.w[inl].sum())


def assign(segs: SegmentForms, vps: np.ndarray, params: ClassicalParams) -> np.ndarray:
    """(Nv,) int8 code of each valid segment: the row of ``vps`` (k, 3) (zenith first) it is
    closest to by the consistency angle, if within ``inlier_deg``, else -1."""
    if len(vps) == 0:
        return np.full(len(segs.w), NONE, dtype=np.int8)
    s2 = consistency_sin2(segs.a, segs.b, np.asarray(vps).reshape(-1, 3))
    best = np.argmin(s2, axis=1)
    ok = s2[np.arange(len(best)), best] <= np.sin(np.radians(params.inlier_deg)) ** 2
    return np.where(ok, best, NONE).astype(np.int8)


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


def soft_scores(segs: SegmentForms, hyp: np.ndarray, sin2_score: float) -> np.ndarray:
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


def weighted_sum(w: np.ndarray, m: np.ndarray) -> np.ndarray:
    """(N,) @ (N, K) without BLAS threads (see ``_products``) -> (K,) float64."""
    return np.einsum("i,ik->k", w.astype(np.float32), m).astype(np.float64)


def log10_nfa(k: int, n: int, p: float, n_tests: int) -> float:
    """log10 of the number of false alarms of a VP with k inliers among n segments: n_tests times
    the probability that a Binomial(n, p) reaches k (p: chance that a segment of random direction
    passes within the inlier angle). Below 0 (NFA < 1) the support is unlikely to be chance."""
    if k <= 0:
        return math.log10(max(n_tests, 1))
    if k > n:
        return -math.inf
    lp, lq = math.log(p), math.log1p(-p)
    terms = [math.lgamma(n + 1) - math.lgamma(j + 1) - math.lgamma(n - j + 1) + j * lp + (n - j) * lq for j in range(k, n + 1)]
    m = max(terms)
    log_tail = m + math.log(sum(math.exp(t - m) for t in terms))
    return (math.log(max(n_tests, 1)) + log_tail) / math.log(10)


def tangent_basis(v: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal basis of the plane orthogonal to the unit vector v (3,)."""
    u, _, _ = np.linalg.svd(np.asarray(v, dtype=np.float64).reshape(3, 1))
    return u[:, 1:]


def vp_covariance(segs: SegmentForms, inliers: np.ndarray, v: np.ndarray, sigma_n: float) -> np.ndarray:
    """Covariance (3, 3) of a unit homogeneous VP v fitted to its inlier segments, in the plane
    tangent to v (rank 2; its square root is an angle on the sphere of homogeneous points).

    Each segment's angle θ_i to v has the noise σ_i = sqrt(2) σ / L_i of two endpoints displaced
    by σ (``sigma_n``, normalized units) across a segment of length L_i; with ∂ sin θ_i / ∂v =
    a_i / |v_xy - v_w m_i| the Fisher information is J = Σ a_i a_iᵀ / (|v_xy - v_w m_i|² σ_i²),
    and the covariance is (Tᵀ J T)⁻¹ in the tangent basis T, scaled up by the residual χ² per
    degree of freedom when the residuals are larger than that noise. Segments on one line (or on
    nearly parallel, nearly coincident lines) leave J almost singular along that line: the VP's
    position along it is undetermined, and the covariance says so (an inverse with an eigenvalue
    floor of 1e-12 of the trace keeps it finite). Fewer than two inliers: an isotropic covariance of 1.
    """
    v = camera.unit(np.asarray(v, dtype=np.float64))
    t = tangent_basis(v)
    sel = np.flatnonzero(inliers)
    if len(sel) < 2:
        return t @ t.T
    a, b, w = segs.a[sel], segs.b[sel], segs.w[sel]
    s, c = a @ v, b @ v
    den = np.maximum(s * s + c * c, 1e-300)  # = |v_xy - v_w m|² for the unit-normal forms a, b
    prec = w * w / (2.0 * sigma_n * sigma_n)  # 1 / σ_i²
    at = a @ t
    info = (at * (prec / den)[:, None]).T @ at
    if len(sel) > 2:
        chi2 = float((prec * s * s / den).sum()) / (len(sel) - 2)
        info /= max(1.0, chi2)
    vals, vecs = np.linalg.eigh(info)
    vals = np.maximum(vals, 1e-12 * max(vals.sum(), 1e-300))
    cov_t = (vecs / vals) @ vecs.T
    return t @ cov_t @ t.T
