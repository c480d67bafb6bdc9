"""The horizon search: with the zenith fixed, the focal whose horizon carries the best-supported
pair of orthogonal horizontal directions (horizon-first, after Simon et al. 2018 and Zhai et al. 2016).

For a normalized focal f the horizon is the polar of the zenith VP z, and its points are the
images K d(φ) of the horizontal directions d(φ) = cos φ e₁ + sin φ e₂ (e₁, e₂ orthonormal and
orthogonal to the camera's up K⁻¹z, φ the azimuth in [0, π)). S(f, φ) is the length-weighted soft
support (``consistency.soft_scores``) of the point at azimuth φ from the segments not consistent
with the zenith, and a Manhattan pair at φ and φ + 90° scores S(f, φ) + S(f, φ + 90°). Every
segment votes, not only those that ``hypotheses.horizontal_vps`` grouped into a VP, so a second
direction too weak to be a VP of its own still fixes the focal; and a lone VP that is not
horizontal (a rail, a roof) no longer sets it by itself. The best pair score per focal is
weighed by the FoV prior exp(−½ (log(f / f_prior) / σ)²), σ = ``horizon_search_sigma_log``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import camera
from .consistency import SegmentForms, consistency_sin2, soft_scores, weighted_sum
from .focal import contiguous_run, focal_grid, fov_prior_weight, vertex_in_log_f
from .hypotheses import zenith_prior_ok
from .params import ClassicalParams


@dataclass
class HorizonSearch:
    """focal_n the chosen normalized focal; vps (2, 3) the pair's unit VPs on its horizon,
    stronger first; support (2,) their soft supports (normalized length); grid (G,) the searched
    focals (those at which the zenith satisfies the roll / pitch prior), scores (G,) the weighed
    best pair score at each and interval (lo, hi) the grid indices of the focals about as good as
    the chosen one (at least its two neighbours)."""

    focal_n: float
    vps: np.ndarray
    support: np.ndarray
    grid: np.ndarray
    scores: np.ndarray
    interval: tuple[int, int]


def horizon_points(zenith: np.ndarray, focal_n: float, azimuths: np.ndarray) -> np.ndarray:
    """The images (T, 3), unit homogeneous, of the horizontal directions at ``azimuths`` (T,)
    (radians) for the zenith VP (3,) at the normalized focal ``focal_n``: points of the zenith's polar."""
    up = camera.unit(np.array([zenith[0] / focal_n, zenith[1] / focal_n, zenith[2]], dtype=np.float64))
    e1 = camera.unit(np.cross(up, [0.0, 0.0, 1.0]) if abs(up[2]) < 0.99 else np.cross(up, [1.0, 0.0, 0.0]))
    e2 = np.cross(up, e1)
    d = np.cos(azimuths)[:, None] * e1 + np.sin(azimuths)[:, None] * e2
    return camera.unit(np.stack([focal_n * d[:, 0], focal_n * d[:, 1], d[:, 2]], axis=1))


def horizon_support(segs: SegmentForms, zenith: np.ndarray, focals: np.ndarray, azimuths: np.ndarray,
                    params: ClassicalParams) -> np.ndarray:
    """S (G, T): the soft support of the segments ``segs`` for the horizon point at each azimuth
    (T,) at each normalized focal (G,) (module docstring)."""
    sin2 = np.sin(np.radians(params.score_deg)) ** 2
    return np.stack([weighted_sum(segs.w, soft_scores(segs, horizon_points(zenith, f, azimuths), sin2)) for f in focals])


def search_focal(segs: SegmentForms, zenith: np.ndarray, f_prior: float, params: ClassicalParams,
                 width: int, height: int) -> HorizonSearch | None:
    """The horizon search for the zenith VP (3,) on the valid segments of a width x height image:
    ``horizon_search_focals`` focals over the FoV range (the best one refined by a parabola in
    log f), ``horizon_search_azimuths`` azimuths, only at the focals where the zenith satisfies
    the roll / pitch prior (``hypotheses.zenith_prior_ok``). None when no segment supports any
    pair, or when the focals whose unweighed pair score is within ``horizon_search_resolve`` of the
    chosen focal's reach the end of the focals searched or span a wider ratio than
    ``focal_ratio_max`` (the focal is not resolved: e.g. one direction alone, or VPs at infinity
    with the zenith at infinity)."""
    s2_ex = np.sin(np.radians(params.zenith_exclusion_deg)) ** 2
    usable = segs.take(consistency_sin2(segs.a, segs.b, np.asarray(zenith, np.float64)[None])[:, 0] > s2_ex)
    if len(usable.w) < 2:
        return None
    t = params.horizon_search_azimuths
    azimuths = np.arange(t) * (np.pi / t)
    grid = focal_grid(params, width, height, params.horizon_search_focals)
    grid = grid[zenith_prior_ok(np.asarray(zenith, np.float64)[None], params, grid)]  # a run of the smallest focals
    if len(grid) < 3:
        return None
    s = horizon_support(usable, zenith, grid, azimuths, params)
    pair = (s + np.roll(s, -(t // 2), axis=1)).max(axis=1)
    scores = pair * fov_prior_weight(grid, f_prior, params.horizon_search_sigma_log, params.fov_prior_floor)
    k = int(np.argmax(scores))
    if scores[k] <= 0:
        return None
    lo, hi = contiguous_run(pair >= (1.0 - params.horizon_search_resolve) * pair[k], k)  # about as good, unweighed
    if lo == 0 or hi == len(grid) - 1 or grid[hi] / grid[lo] > params.focal_ratio_max:
        return None  # the horizon's support leaves the focal free
    f = vertex_in_log_f(grid, scores, k)
    at_f = horizon_support(usable, zenith, np.array([f]), azimuths, params)[0]
    both = at_f + np.roll(at_f, -(t // 2))
    i = int(np.argmax(both))
    pair_az = np.array([azimuths[i], azimuths[(i + t // 2) % t]])
    sup = np.array([at_f[i], at_f[(i + t // 2) % t]])
    order = np.argsort(-sup, kind="stable")
    interval = (min(lo, k - 1), max(hi, k + 1))  # at least the parabola's neighbours
    return HorizonSearch(f, horizon_points(zenith, f, pair_az[order]), sup[order], grid, scores, interval)
