"""The focal length from orthogonality: the calibrated angle between VPs, the searched focal grid,
the orthogonality profile over it, its consistent interval and the focal it resolves (or the prior).

Focals are normalized (``camera.py``: the short image side is 2); the principal point is the centre.
"""

from __future__ import annotations

import numpy as np

from .. import camera
from .params import ClassicalParams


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


def focal_grid(params: ClassicalParams, width: int, height: int, n: int) -> np.ndarray:
    """(n,) normalized focals, geometric steps, increasing: the vertical FoV range
    ``fov_range_deg`` of a width x height image, widest FoV first."""
    lo, hi = np.radians(params.fov_range_deg[0]), np.radians(params.fov_range_deg[1])
    f_hi = float(camera.focal_normalized_from_vfov(lo, width, height))
    f_lo = float(camera.focal_normalized_from_vfov(hi, width, height))
    return np.geomspace(f_lo, f_hi, n)


def focal_profile(points: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """(P, 3) mutually orthogonal VPs -> (G,) largest |cos| over all pairs at each focal."""
    pi, pj = np.triu_indices(len(points), k=1)
    return calibrated_cos(points[pi], points[pj], grid).max(axis=0)


def contiguous_run(ok: np.ndarray, k: int) -> tuple[int, int]:
    """Index range (lo, hi) of the run of True in ``ok`` (G,) bool that contains index k."""
    lo = hi = k
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    while hi < len(ok) - 1 and ok[hi + 1]:
        hi += 1
    return lo, hi


def consistent_interval(profile: np.ndarray, sin_tol: float):
    """Grid index range (lo, hi) around the profile's minimum where it stays <= sin_tol, or None."""
    best = int(np.argmin(profile))
    if profile[best] > sin_tol:
        return None
    return contiguous_run(profile <= sin_tol, best)


def equally_good_interval(profile: np.ndarray, resolve_deg: float):
    """Grid index range (lo, hi) around the profile's minimum of the focals whose orthogonality
    is within ``resolve_deg`` of the best (the focals that count as equally good)."""
    best_deg = float(np.degrees(np.arcsin(min(1.0, profile.min()))))
    return consistent_interval(profile, np.sin(np.radians(min(89.0, best_deg + resolve_deg))))


def fov_prior_weight(focal_n, f_prior: float, sigma_log: float, floor: float = 0.0):
    """The FoV prior's weight floor + (1 - floor) exp(-½ (log(f / f_prior) / σ)²) of normalized
    focals (any shape); ``floor`` > 0 bounds what a wrong prior (an EXIF focal) can overrule."""
    return floor + (1.0 - floor) * np.exp(-0.5 * (np.log(np.asarray(focal_n, dtype=np.float64) / f_prior) / sigma_log) ** 2)


def vertex_in_log_f(grid: np.ndarray, values: np.ndarray, k: int) -> float:
    """The focal at the extremum of the parabola through ``values`` (G,) at grid indices k - 1, k,
    k + 1 of the increasing focal ``grid`` (G,), in log f, within one step of grid[k]; grid[k] at
    the grid's ends or where the three values are not curved (k the argmin or argmax)."""
    f = float(grid[k])
    if 0 < k < len(grid) - 1:
        y0, y1, y2 = values[k - 1], values[k], values[k + 1]
        den = y0 - 2 * y1 + y2
        if den != 0:
            t = float(np.clip(0.5 * (y0 - y2) / den, -1.0, 1.0))
            f = float(np.exp(np.log(grid[k]) + t * (np.log(grid[k + 1]) - np.log(grid[k]))))
    return f


def focal_from_profile(profile, grid: np.ndarray, f_prior: float, params: ClassicalParams, given: bool = False):
    """-> (focal_n, source "manhattan" | "prior" | "given", (lo, hi) grid interval of the consistent focals or None).

    Consistent: the best orthogonality is within ``orthogonality_tol_deg``. Resolved: the focals
    whose orthogonality is within ``focal_resolve_deg`` of the best form a bounded interval no
    wider than the ratio ``focal_ratio_max``; otherwise the prior, clipped to the consistent interval.
    ``given``: the focal is known (``f_prior`` is it, ``grid`` its single value): returned as it
    is, with the interval (0, 0) when the VPs are orthogonal at it, else None.
    """
    iv = None if profile is None else consistent_interval(profile, np.sin(np.radians(params.orthogonality_tol_deg)))
    if given:
        return f_prior, "given", iv
    if iv is None:
        return f_prior, "prior", None
    lo, hi = equally_good_interval(profile, params.focal_resolve_deg)
    if lo > 0 and hi < len(grid) - 1 and grid[hi] / grid[lo] <= params.focal_ratio_max:
        return vertex_in_log_f(grid, profile, int(np.argmin(profile))), "manhattan", iv
    return float(np.clip(f_prior, grid[iv[0]], grid[iv[1]])), "prior", iv


def fov_interval_deg(iv, grid: np.ndarray, width: int, height: int):
    """The grid interval ``iv`` = (lo, hi) of consistent focals (``focal_from_profile``) as the
    vertical FoV range (narrowest, widest) in degrees of a width x height image, or None for None."""
    if iv is None:
        return None
    return (float(np.degrees(camera.vfov_from_focal_normalized(grid[iv[1]], width, height))),
            float(np.degrees(camera.vfov_from_focal_normalized(grid[iv[0]], width, height))))


def orthogonality_deg(points: np.ndarray, focal_n: float) -> float:
    """Largest deviation from 90° in degrees among the pairwise 3-D angles of the VPs (P, 3),
    P >= 2, at the normalized focal ``focal_n``."""
    return float(np.degrees(np.arcsin(min(1.0, focal_profile(points, np.array([focal_n]))[0]))))

