"""The pipeline: segments -> zenith candidates -> horizontal VPs and the Manhattan choice per
candidate -> focal -> the zenith's role -> the horizon search (one VP or an unresolved focal) ->
refinement -> horizon (``estimate_from_lines``), and ``estimate`` from an image (LSD first). The
package docstring gives the overview."""

from __future__ import annotations

import numpy as np

from .. import camera
from .. import lines as L
from .consistency import SegmentForms, assign, consistency_sin2, segment_forms, vp_covariance
from .fallbacks import no_vertical_support, upright_estimate
from .focal import focal_from_profile, focal_grid, fov_interval_deg, orthogonality_deg
from .horizon import horizon_through
from .horizon_search import search_focal
from .hypotheses import horizontal_vps, zenith_candidates
from .manhattan import manhattan_choice, zenith_role
from .params import DEFAULT_PARAMS, FOCAL_UNRESOLVED, NONE, OK, TOO_FEW_LINES, ClassicalParams
from .refine import manhattan_refine
from .result import Estimate


def _orient_zenith(v: np.ndarray) -> np.ndarray:
    """The zenith VP (3,) with the sign that makes its homogeneous w positive (unchanged when
    |w| <= 1e-12, a zenith at infinity)."""
    return v * (np.sign(v[2]) if abs(v[2]) > 1e-12 else 1.0)


def _solve_given_zenith(segs: SegmentForms, lines: np.ndarray, zenith: np.ndarray, grid: np.ndarray, params: ClassicalParams,
                        rng: np.random.Generator, f_prior: float | None):
    """Horizontal VPs and the Manhattan choice for one zenith -> (found, chosen, profile)."""
    s2_ex = np.sin(np.radians(params.zenith_exclusion_deg)) ** 2
    usable = consistency_sin2(segs.a, segs.b, zenith[None])[:, 0] > s2_ex
    found = horizontal_vps(segs, lines, zenith, usable, grid, params, rng)
    chosen, profile = manhattan_choice(zenith, found, grid, params, f_prior)
    return found, chosen, profile


def estimate_from_lines(lineset: L.LineSet, seed: int | np.random.Generator | None = 0, params: ClassicalParams = DEFAULT_PARAMS,
                        focal_px: float | None = None) -> Estimate:
    """Calibrate from the segments of one image (``lines.LineSet``). Deterministic per seed.

    Steps (``docs/CLASSICAL.md``): zenith hypotheses from pairs of long near-vertical segments
    under the roll / pitch prior, soft length-weighted angular scoring, refinement; for each of
    the best ``zenith_candidates`` zenith hypotheses, horizontal VPs extracted greedily from pairs
    of the remaining segments and the Manhattan choice with its focal profile; the solution with
    the largest total support wins; the VP of the triplet closest to the camera's vertical is the
    zenith; focal from the profile (or the prior); with one horizontal VP or none, or the focal
    unresolved, the horizon search (``horizon_search.search_focal``) may set the focal, the
    horizontal VPs and the horizon (the zenith's polar); with a focal resolved by orthogonality, a joint Gauss-Newton
    refinement of an exactly orthogonal triple and the focal on the assigned segments gives the
    focal, the horizontal VPs and the horizon (the polar of the refined zenith), while the reported
    zenith stays the one fitted to its own segments (``manhattan_refine="horizon"``); otherwise the
    horizon is fused from the VPs and the zenith.

    ``focal_px``: the known focal length in pixels of ``lineset``'s image (principal point at the
    centre). The focal is then fixed everywhere (hypothesis priors, orthogonality, refinement) and
    only the rotation is estimated; ``evidence["focal_source"]`` is ``"given"``.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    width, height = lineset.width, lineset.height
    segs, _ = segment_forms(lineset.segments)
    lines = segs.a / np.linalg.norm(segs.a, axis=1, keepdims=True) if len(segs.a) else np.zeros((0, 3))
    total = float(segs.w.sum())
    given = focal_px is not None
    if given:
        if not (np.isfinite(focal_px) and focal_px > 0):
            raise ValueError(f"focal_px must be a positive number of pixels, got {focal_px}")
        f_prior = float(camera.focal_normalized_from_px(float(focal_px), width, height))
        grid = np.array([f_prior])
    else:
        grid = focal_grid(params, width, height, 256)
        f_prior = float(camera.focal_normalized_from_vfov(np.radians(params.fov_prior_deg), width, height))
    messages: list[str] = []

    if len(segs.w) < params.min_lines:
        return upright_estimate(lineset, f_prior, params, TOO_FEW_LINES, messages, why=f"{len(segs.w)} valid segments (< {params.min_lines}): ", given=given)

    candidates = [(c[0], c[2], c[1]) for c in zenith_candidates(segs, lines, params, grid[0])
                  if c[1].sum() >= params.min_zenith_lines and c[2] >= params.min_zenith_support and c[3] < params.max_zenith_log10_nfa]
    if not candidates:
        messages.append(f"no zenith VP with at least {params.min_zenith_lines} segments, support {params.min_zenith_support:g} "
                        f"and an inlier count unlikely by chance (log10 NFA < {params.max_zenith_log10_nfa:g})")
        return no_vertical_support(segs, lines, grid, f_prior, params, rng, lineset, messages, given)

    best = None
    for zenith, z_support, z_inl in candidates:
        zenith = _orient_zenith(zenith)
        found, chosen, profile = _solve_given_zenith(segs, lines, zenith, grid, params, rng, None if given else f_prior)
        score = z_support + sum(found[c][2] for c in chosen)  # zenith candidates compete by support alone
        if best is None or score > best[0] * (1.0 + 1e-9):
            best = (score, zenith, z_support, z_inl, found, chosen, profile)
    _, zenith, z_support, z_inl, found, chosen, profile = best
    hvps = [found[c][0] for c in chosen]
    h_sup = [found[c][2] for c in chosen]
    sigma_n = params.segment_sigma_px * 2.0 / min(width, height)
    covs = [vp_covariance(segs, m, v, sigma_n) for v, m in [(zenith, z_inl)] + [(found[c][0], found[c][1]) for c in chosen]]

    f, focal_source, iv = focal_from_profile(profile, grid, f_prior, params, given)
    k, zenith_ok = zenith_role(zenith, hvps, z_support, h_sup, f, focal_source, params)
    if k > 0:
        messages.append("a horizontal VP is closer to the camera's vertical than the zenith hypothesis: roles swapped")
        zenith, hvps[k - 1] = hvps[k - 1], zenith
        covs[0], covs[k] = covs[k], covs[0]
        zenith = _orient_zenith(zenith)
    elif not zenith_ok:
        messages.append(f"the zenith hypothesis breaks the roll / pitch prior at the estimated FoV {np.degrees(camera.vfov_from_focal_normalized(f, width, height)):.0f}°: rejected")
        return no_vertical_support(segs, lines, grid, f_prior, params, rng, lineset, messages, given)
    if profile is None:
        messages.append("no horizontal VP with enough support")
    elif iv is None:
        messages.append("the horizontal VPs are not orthogonal to the zenith for any FoV in range")
    searched = None
    if not given and params.horizon_search_sigma_log is not None and (len(hvps) < 2 or focal_source == "prior"):
        searched = search_focal(segs, zenith, f_prior, params, width, height)
    fov_iv = fov_interval_deg(iv, grid, width, height)
    if searched is not None:  # the focal whose horizon carries the best orthogonal pair (horizon_search.py)
        f, focal_source = searched.focal_n, "horizon"
        fov_iv = fov_interval_deg(searched.interval, searched.grid, width, height)
        codes = assign(segs, np.vstack([zenith[None], searched.vps]), params)
        keep = [k for k in range(2) if (codes == k + 1).sum() >= params.min_horizontal_lines]
        hvps = [searched.vps[k] for k in keep]
        covs = covs[:1] + [vp_covariance(segs, codes == k + 1, searched.vps[k], sigma_n) for k in keep]
        messages.append(f"focal from the horizon search: FoV {np.degrees(camera.vfov_from_focal_normalized(f, width, height)):.0f}°, where the "
                        f"orthogonal pair of horizontal directions on the zenith's horizon is best supported ({len(keep)} of the 2 with "
                        f"at least {params.min_horizontal_lines} inlier segments)")
    elif focal_source == "prior":
        messages.append(f"focal unresolved: FoV prior {params.fov_prior_deg:.3g}°" + (" clipped to the consistent interval" if iv else ""))

    hvps_arr = np.array(hvps).reshape(-1, 3)
    ortho = None
    if len(hvps_arr) and searched is None:  # the search's pair is orthogonal by construction: nothing measured
        ortho = orthogonality_deg(np.vstack([zenith[None], hvps_arr]), f)
    codes = assign(segs, np.vstack([zenith[None], hvps_arr]), params)  # 0 zenith, k the row k - 1 of hvps
    refined = None
    if params.manhattan_refine != "off" and len(hvps_arr) and (focal_source == "manhattan" or (given and iv is not None)):
        tri, f_new = manhattan_refine(segs, codes, np.vstack([zenith[None], hvps_arr]), f, not given, params)
        if grid[0] <= f_new <= grid[-1]:
            f, refined = float(f_new), tri
            hvps_arr = tri[1 : 1 + len(hvps_arr)]
            if params.manhattan_refine == "all":
                zenith = _orient_zenith(tri[0])
            codes = assign(segs, np.vstack([zenith[None], hvps_arr]), params)
    assignment = np.full(len(lineset), NONE, dtype=np.int8)
    assignment[segs.index] = codes
    counts = [int((codes == k + 1).sum()) for k in range(len(hvps_arr))]
    if refined is not None:  # the refined triple is exactly orthogonal: its horizon is the polar of its zenith
        horizon = camera.horizon_from_zenith_vp(refined[0], camera.intrinsics_normalized(f))
        ortho = orthogonality_deg(np.vstack([zenith[None], hvps_arr]), f)
    elif searched is not None:  # its VPs lie on the zenith's polar by construction
        horizon = camera.horizon_from_zenith_vp(zenith, camera.intrinsics_normalized(f))
    else:
        horizon = horizon_through(hvps_arr, counts, zenith, f, params, covs[1:],
                                  params.fov_prior_sigma_log if focal_source == "prior" else None)
    vfov = float(camera.vfov_from_focal_normalized(f, width, height))
    pitch, roll = camera.pitch_roll_from_zenith_vp(zenith, vfov, width, height)
    conf = dict(zenith_support=float(segs.w[codes == 0].sum() / total), horizontal_support=float(segs.w[codes > 0].sum() / total),
                zenith_lines=int((codes == 0).sum()), horizontal_lines=counts,
                zenith_length=float(segs.w[codes == 0].sum()), horizontal_length=[float(segs.w[codes == k + 1].sum()) for k in range(len(hvps_arr))],
                focal_source=focal_source, fov_interval_deg=fov_iv, orthogonality_deg=ortho)
    status = OK if focal_source in ("manhattan", "given", "horizon") else FOCAL_UNRESOLVED
    return Estimate(zenith, hvps_arr, horizon, float(camera.focal_px_from_normalized(f, width, height)), vfov, float(pitch), float(roll),
                    conf, status, assignment, lineset, messages)


def estimate(image: np.ndarray, seed: int | np.random.Generator | None = 0, params: ClassicalParams = DEFAULT_PARAMS,
             lsd_scale: float = 1.0, min_length_px: float = L.DEFAULT_MIN_LENGTH_PX, focal_px: float | None = None) -> Estimate:
    """LSD on ``image`` ((H, W) or (H, W, C), any dtype ``lines.to_gray_u8`` takes), then
    ``estimate_from_lines`` (``focal_px``: the known focal in pixels of ``image``, or None)."""
    return estimate_from_lines(L.extract_lines(image, lsd_scale, min_length_px), seed=seed, params=params, focal_px=focal_px)
