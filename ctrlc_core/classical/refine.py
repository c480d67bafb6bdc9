"""Joint refinement of an exactly orthogonal VP triple (a rotation) and the focal on the segments
assigned to its VPs (Gauss-Newton), and the rotation-vector parametrization it uses."""

from __future__ import annotations

import numpy as np

from .. import camera
from .consistency import SegmentForms
from .params import ClassicalParams


def rotvec(x: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (3,) -> (3, 3) matrix."""
    t = float(np.linalg.norm(x))
    if t < 1e-15:
        return np.eye(3)
    k = x / t
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(t) * kx + (1.0 - np.cos(t)) * (kx @ kx)


def manhattan_refine(segs: SegmentForms, codes: np.ndarray, vps: np.ndarray, focal_n: float, fit_focal: bool,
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
        return (np.diag([f, f, 1.0]) @ (rotvec(x[:3]) @ r0)).T, f  # rows: VPs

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
