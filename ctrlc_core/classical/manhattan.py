"""The Manhattan choice: which of the found horizontal VPs form, with the zenith, the most
supported set orthogonal at some focal of the grid, and how close a VP is to the camera's vertical.

VPs are normalized homogeneous (3,); ``found`` is the list of (vp, inlier mask, support) of
``hypotheses.horizontal_vps``.
"""

from __future__ import annotations

import numpy as np

from .. import camera
from .focal import focal_profile
from .params import ClassicalParams


def manhattan_choice(zenith: np.ndarray, found: list, grid: np.ndarray, params: ClassicalParams):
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
            prof = focal_profile(np.stack([zenith, found[i][0], found[j][0]]), grid)
            if prof.min() <= sin_tol:
                best, best_score, best_profile = [i, j], si + sj, prof
    if best_profile is None:  # the strongest alone; its angle to the zenith may still fix the focal
        best_profile = focal_profile(np.stack([zenith, found[best[0]][0]]), grid)
    return best, best_profile


def verticality(v: np.ndarray, focal_n: float) -> np.ndarray:
    """|cos| of the angle between the 3-D direction K⁻¹v and the camera's y axis, (K, 3) -> (K,)."""
    d = camera.unit(np.concatenate([v[:, :2] / focal_n, v[:, 2:3]], axis=1))
    return np.abs(d[:, 1])
