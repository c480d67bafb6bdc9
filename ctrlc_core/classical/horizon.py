"""The horizon line from the chosen horizontal VPs, the zenith and the focal: the polar of the
zenith, the line through the VPs, or their weighted fusion (``ClassicalParams.horizon_mode``)."""

from __future__ import annotations

import numpy as np

from .. import camera
from .params import ClassicalParams


def horizon_through(points: np.ndarray, counts, zenith: np.ndarray, focal_n: float, params: ClassicalParams,
                    covs: list | None = None, focal_sigma_log: float | None = None) -> np.ndarray:
    """Horizon from the chosen horizontal VPs (k, 3) with their inlier counts, the zenith and the focal.

    ``horizon_mode="polar"``: the polar of the zenith (principal point at the centre).
    ``"vps"``: through the two VPs (one VP: through it, perpendicular to the zenith direction).
    ``"fused"``: the line l = (n, -c) with n close to the zenith's image direction n_z, fitted by
    weighted least squares: each VP v contributes (n·v_xy - c v_w) / σ_v where σ_v is its image
    displacement perpendicular to the horizon for an angular error ``horizon_vp_sigma_deg`` /
    sqrt(inliers) (it grows as (f² + ρ²) / f with the VP's distance ρ from the centre, so a VP at
    infinity only constrains the orientation); with ``covs`` (each VP's tangent covariance,
    ``consistency.vp_covariance``) the VP's own uncertainty across the horizon, sqrt(lᵀ C l) for
    the polar l of the zenith scaled to a unit normal, is added in quadrature (a VP fixed along one
    line only, by collinear segments, then hardly pulls the horizon); the orientation n = n_z + δ n_z⊥ has the prior
    δ ~ 0 with σ = ``horizon_zenith_sigma_deg`` · sqrt(ρ_z² + f²) / ρ_z. With ``focal_sigma_log``
    (the standard deviation of log f when the focal is not known well, e.g. the prior's) the offset
    also has the prior c ~ c_polar, the polar's offset f² |w_z| / ρ_z at ``focal_n``, with
    σ = 2 |c_polar| ``focal_sigma_log`` (its change with log f): the VPs move the horizon away from
    the polar only as far as their own precision warrants. Linear in (δ, c).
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
    sig_v = sig * (f * f * w * w + (xy * xy).sum(axis=1)) / f  # σ_v for unit homogeneous v
    if covs is not None:
        l0 = polar / max(np.linalg.norm(polar[:2]), 1e-12)
        sig_v = np.sqrt(sig_v**2 + np.array([max(float(l0 @ c @ l0), 0.0) for c in covs]))
    scale = 1.0 / np.maximum(sig_v, 1e-12)
    rows = np.stack([xy @ n_p, -w], axis=1) * scale[:, None]
    rhs = -(xy @ n_z) * scale
    zxy = np.linalg.norm(zenith[:2])
    sig_phi = np.radians(params.horizon_zenith_sigma_deg) * np.sqrt(zxy**2 + (f * zenith[2]) ** 2) / max(zxy, 1e-12)
    rows = np.vstack([rows, [1.0 / sig_phi, 0.0]])
    rhs = np.append(rhs, 0.0)
    if focal_sigma_log is not None:
        c_polar = -float(polar[2] / max(np.linalg.norm(polar[:2]), 1e-12))
        sig_c = max(2.0 * abs(c_polar) * focal_sigma_log, 1e-3)
        rows = np.vstack([rows, [0.0, 1.0 / sig_c]])
        rhs = np.append(rhs, c_polar / sig_c)
    sol, *_ = np.linalg.lstsq(rows, rhs, rcond=None)
    n = n_z + sol[0] * n_p
    return camera.unit(np.array([n[0], n[1], -sol[1]]))
