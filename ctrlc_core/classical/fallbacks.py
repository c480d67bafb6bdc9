"""The answers without a supported zenith: the horizon through two horizontal VPs (the
zenith implied), else an upright camera with the prior FoV."""

from __future__ import annotations

import numpy as np

from .. import camera
from .. import lines as L
from .consistency import SegmentForms, assign
from .focal import calibrated_cos, focal_from_profile, fov_interval_deg, orthogonality_deg
from .hypotheses import horizontal_vps, zenith_prior_ok
from .params import NO_VERTICAL_SUPPORT, NONE, ClassicalParams
from .result import Estimate


def upright_estimate(lineset: L.LineSet, f_prior: float, params: ClassicalParams, status: str, messages: list,
                     why: str = "", given: bool = False) -> Estimate:
    """An upright camera (pitch = roll = 0) with the normalized focal ``f_prior`` (the FoV prior
    of ``params``, or the known focal when ``given``), no VP support, every segment unassigned.
    Appends to ``messages`` that this was assumed, after ``why``."""
    width, height = lineset.width, lineset.height
    messages.append(f"{why}upright camera" + (" with the given focal" if given else f" and FoV prior {params.fov_prior_deg:.3g}°") + " assumed")
    assignment = np.full(len(lineset), NONE, dtype=np.int8)
    f = f_prior
    zenith = camera.zenith_vp_from_up(camera.up_from_pitch_roll(0.0, 0.0), f)
    horizon = camera.horizon_from_zenith_vp(zenith, camera.intrinsics_normalized(f))
    vfov = float(camera.vfov_from_focal_normalized(f, width, height))
    conf = dict(zenith_support=0.0, horizontal_support=0.0, zenith_lines=0, horizontal_lines=[], zenith_length=0.0, horizontal_length=[],
                focal_source="given" if given else "prior", fov_interval_deg=None, orthogonality_deg=None)
    return Estimate(zenith, np.zeros((0, 3)), horizon, float(camera.focal_px_from_normalized(f, width, height)),
                    vfov, 0.0, 0.0, conf, status, assignment, lineset, messages)


def horizon_only(segs: SegmentForms, lines: np.ndarray, grid: np.ndarray, f_prior: float, params: ClassicalParams,
                 rng: np.random.Generator, lineset: L.LineSet, messages: list, given: bool = False):
    """Fallback without vertical support: the pair of VPs that can be two horizontal directions
    (their line within ``max_roll_deg`` of the image horizontal, the zenith they imply within the
    roll / pitch prior): the strongest pair orthogonal (within the tolerance) at some focal of the
    grid, else the strongest pair at all. Its line is the horizon and the zenith is implied. The
    two need not be orthogonal: horizontal lines of any two azimuths (ridges, shores, walls that
    are not at right angles) have their VPs on the horizon; orthogonality is preferred (Manhattan
    evidence against clutter) and fixes the focal when it can (``focal_from_profile``, else the
    prior or the given focal). segs and lines (N, 3) the valid
    segments, grid (G,) the normalized focals, f_prior the normalized prior focal (``given``: the
    known focal, ``grid`` its single value); appends to ``messages``. -> Estimate or None."""
    width, height = lineset.width, lineset.height
    found = horizontal_vps(segs, lines, None, np.ones(len(segs.w), bool), grid, params, rng)
    sin_tol = np.sin(np.radians(params.orthogonality_tol_deg))
    best = None
    for i in range(len(found)):
        for j in range(i + 1, len(found)):
            (vi, ii, si), (vj, ij, sj) = found[i], found[j]
            if min(si, sj) < params.min_second_ratio * max(si, sj):
                continue
            h = camera.unit(np.cross(vi, vj))
            if np.degrees(np.arctan2(abs(h[0]), abs(h[1]))) > params.max_roll_deg:
                continue
            prof = calibrated_cos(vi, vj, grid)
            key = (bool(prof.min() <= sin_tol), si + sj)  # an orthogonal pair first, then the strongest
            if best is None or key > best[0]:
                best = (key, i, j, prof)
    if best is None:
        return None
    _, i, j, prof = best
    f, source, iv = focal_from_profile(prof, grid, f_prior, params, given)
    vi, vj = found[i][0], found[j][0]
    horizon = camera.unit(np.cross(vi, vj))
    up = camera.up_from_horizon(horizon, f)
    zenith = camera.zenith_vp_from_up(up, f)
    if not zenith_prior_ok(zenith[None], params, f)[0]:
        return None
    messages.append("horizon through two horizontal VPs, zenith implied" + ("" if source != "prior" else f"; focal unresolved: FoV prior {params.fov_prior_deg:.3g}°"))
    vfov = float(camera.vfov_from_focal_normalized(f, width, height))
    pitch, roll = camera.pitch_roll_from_up(up)
    assignment = np.full(len(lineset), NONE, dtype=np.int8)
    codes = assign(segs, np.stack([vi, vj]), params)
    assignment[segs.index] = np.where(codes >= 0, codes + 1, NONE)
    total = float(segs.w.sum())
    conf = dict(zenith_support=0.0, horizontal_support=float(segs.w[codes >= 0].sum() / total), zenith_lines=0,
                horizontal_lines=[int((codes == 0).sum()), int((codes == 1).sum())], zenith_length=0.0,
                horizontal_length=[float(segs.w[codes == 0].sum()), float(segs.w[codes == 1].sum())], focal_source=source,
                fov_interval_deg=fov_interval_deg(iv, grid, width, height), orthogonality_deg=orthogonality_deg(np.stack([vi, vj]), f))
    return Estimate(zenith, np.stack([vi, vj]), horizon, float(camera.focal_px_from_normalized(f, width, height)), vfov,
                    float(pitch), float(roll), conf, NO_VERTICAL_SUPPORT, assignment, lineset, messages)


def no_vertical_support(segs: SegmentForms, lines: np.ndarray, grid: np.ndarray, f_prior: float, params: ClassicalParams,
                        rng: np.random.Generator, lineset: L.LineSet, messages: list, given: bool = False) -> Estimate:
    """Status ``no_vertical_support``: ``horizon_only`` when it finds a pair, else ``upright_estimate``."""
    est = horizon_only(segs, lines, grid, f_prior, params, rng, lineset, messages, given)
    if est is not None:
        return est
    return upright_estimate(lineset, f_prior, params, NO_VERTICAL_SUPPORT, messages, given=given)
