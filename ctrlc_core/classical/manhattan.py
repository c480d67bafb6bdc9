"""The Manhattan choice: which of the found horizontal VPs form, with the zenith, the most
supported set orthogonal at some focal of the grid, and which VP of that set is the zenith.

VPs are normalized homogeneous (3,); ``found`` is the list of (vp, inlier mask, support) of
``hypotheses.horizontal_vps``.
"""

from __future__ import annotations

import numpy as np

from .. import camera
from .focal import equally_good_interval, focal_profile, fov_prior_weight
from .hypotheses import zenith_prior_ok
from .params import ClassicalParams


def focal_plausibility(profile: np.ndarray, grid: np.ndarray, f_prior: float, params: ClassicalParams) -> float:
    """The weight of a candidate's support in the Manhattan choice, from its orthogonality
    ``profile`` (G,) over the focal ``grid`` (G,). The focals within ``focal_resolve_deg`` of the
    best orthogonality count as equally good (``focal.equally_good_interval``, as in
    ``focal.focal_from_profile``). When they span a ratio wider than ``focal_ratio_max`` the
    candidate leaves the focal free (a flat profile, e.g. a zenith at infinity):
    ``unresolved_choice_weight``. Otherwise the FoV prior's weight
    exp(-½ (log(f / f_prior) / σ)²) at the best focal f (at the grid's end when it implies one
    beyond the range), σ = ``focal_choice_sigma_log``."""
    lo, hi = equally_good_interval(profile, params.focal_resolve_deg)
    if grid[hi] / grid[lo] > params.focal_ratio_max:
        return params.unresolved_choice_weight
    return float(fov_prior_weight(grid[int(np.argmin(profile))], f_prior, params.focal_choice_sigma_log, params.fov_prior_floor))


def manhattan_choice(zenith: np.ndarray, found: list, grid: np.ndarray, params: ClassicalParams, f_prior: float | None = None):
    """Best Manhattan-consistent choice among the found horizontal VPs: a single VP, or a pair
    whose three VPs (with the zenith) are pairwise orthogonal within the tolerance at some focal
    in range and whose weaker VP has at least ``min_second_ratio`` of the stronger's support.

    Each candidate scores its summed support times ``focal_plausibility``: the FoV prior's weight
    at the focal its orthogonality implies (``params.focal_choice_sigma_log`` around the normalized
    focal ``f_prior``), or ``params.unresolved_choice_weight`` when it leaves the focal free. A VP
    that is not horizontal still fixes a focal with the zenith, usually an implausible one, so a
    weaker VP at a plausible focal can win. Without ``f_prior`` (the focal is given) or with
    ``focal_choice_sigma_log`` None, the score is the support alone and the single VP is the first
    found. -> (indices into found, profile (G,) or None)."""
    if not found:
        return [], None
    sin_tol = np.sin(np.radians(params.orthogonality_tol_deg))
    weighed = f_prior is not None and params.focal_choice_sigma_log is not None
    weight = (lambda prof: focal_plausibility(prof, grid, f_prior, params)) if weighed else (lambda prof: 1.0)  # noqa: E731
    singles = range(len(found)) if weighed else range(1)
    best, best_score, best_profile = None, -1.0, None
    for i in singles:  # one VP alone: its angle to the zenith may still fix the focal
        prof = focal_profile(np.stack([zenith, found[i][0]]), grid)
        score = found[i][2] * weight(prof)
        if score > best_score:
            best, best_score, best_profile = [i], score, prof
    for i in range(len(found)):
        for j in range(i + 1, len(found)):
            si, sj = found[i][2], found[j][2]
            if si + sj <= best_score or min(si, sj) < params.min_second_ratio * max(si, sj):
                continue
            prof = focal_profile(np.stack([zenith, found[i][0], found[j][0]]), grid)
            if prof.min() > sin_tol:
                continue
            score = (si + sj) * weight(prof)
            if score > best_score:
                best, best_score, best_profile = [i, j], score, prof
    return best, best_profile


def verticality(v: np.ndarray, focal_n: float) -> np.ndarray:
    """|cos| of the angle between the 3-D direction K⁻¹v and the camera's y axis, (K, 3) -> (K,)."""
    d = camera.unit(np.concatenate([v[:, :2] / focal_n, v[:, 2:3]], axis=1))
    return np.abs(d[:, 1])


def zenith_role(zenith: np.ndarray, hvps: list, z_support: float, h_sup: list, focal_n: float, focal_source: str,
                params: ClassicalParams) -> tuple[int, bool]:
    """Which VP of the chosen set is the zenith, at the chosen normalized focal ``focal_n``.

    The zenith is the VP closest to the camera's vertical (a steep street VP can look more
    "vertical" in the image than the true zenith when the camera pitches up), among those that
    satisfy the roll / pitch prior at ``focal_n`` and have at least ``swap_support_ratio`` of the
    zenith hypothesis' support; a horizontal VP takes the role only when the focal is resolved
    (``focal_source`` "manhattan" or "given") or when the hypothesis fails the prior. zenith (3,) the
    hypothesis, hvps the chosen horizontal VPs (3,), z_support and h_sup their supports.
    -> (k, prior_ok): k = 0 keeps the hypothesis, k >= 1 makes hvps[k - 1] the zenith; prior_ok
    whether the hypothesis satisfies the prior (when k = 0 and it does not, it is rejected).
    """
    cands = [zenith] + hvps
    ok = zenith_prior_ok(np.stack(cands), params, focal_n)
    vert = verticality(np.stack(cands), focal_n)
    sup = np.array([z_support] + h_sup)
    eligible = [k for k in range(1, len(cands)) if ok[k] and sup[k] >= params.swap_support_ratio * z_support]
    k = max(eligible, key=lambda k: vert[k]) if eligible else 0
    swap = k > 0 and ((focal_source in ("manhattan", "given") and vert[k] > vert[0]) or not ok[0])
    return (k if swap else 0), bool(ok[0])
