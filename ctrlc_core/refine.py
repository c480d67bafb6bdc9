"""Geometric refinement of the network's output from its own line scores (``--refine``).

The network gives every line a vertical score p_v (the line converges to the zenith VP) and a
horizontal score p_h (it converges to a horizontal VP), and predicts the zenith VP, the FoV and
the horizon with separate heads. The heads regress; the scores say which image evidence each
answer rests on. This module refits the geometry to that evidence, and keeps the network's
answer where the evidence is weak.

Conventions are those of ``camera.py``: (N, 4) segments and (3,) homogeneous points and lines in
normalized image coordinates (principal point at the centre, the short side spans 2), angles in
radians unless a name ends in ``_deg``, lengths in normalized units. Scores are probabilities in
[0, 1]. The measure of fit is the classical estimator's: θ, the angle between a segment and the
direction from its midpoint to the VP (``classical.consistency``), which, unlike the algebraic
residual lᵀv, does not depend on how far the VP lies.

**Zenith VP.** The lines the network labels vertical (p_v >= ``min_score``) take part, each with
the weight w = p_v · length^``length_power`` (an expected inlier length). Two starts: the
network's zenith, and the closed-form weighted least squares of the official (unused)
``_evaluate_whls_zvp``, the v minimising Σ (w lᵀv)² with |v| = 1 for unit lines l, i.e. the
smallest eigenvector of Σ w² l lᵀ (the official takes the last right singular vector of the
stacked w·l; w enters squared). From each start, iteratively reweighted least squares of
Σ w² ρ_σ(sin θ) with the Cauchy weight 1 / (1 + sin²θ / sin²σ), σ annealed through
``robust_scales_deg`` (each step ``classical.refine_vp``: the smallest eigenvector of the
reweighted Σ w a aᵀ / |v_xy - v_w m|²). The start whose result has the larger inlier support
(Σ w over lines with θ <= ``inlier_deg``) wins; a last fit on its inliers
(``classical.consistency.refine_with_inliers``) gives the refined zenith.

**Horizontal VPs.** The lines the network labels horizontal (p_h >= ``min_score``), except those
that pass within ``zenith_exclusion_deg`` of the zenith, weighted by p_h · length: the classical
estimator's greedy extraction (``classical.hypotheses.horizontal_vps``: hypotheses from pairs of
the heaviest lines plus weighted random pairs, soft angular scoring, refit on the inliers), with
the test that every VP is orthogonal to the zenith, within ``horizon_tol_deg``, at a focal whose
vertical FoV lies within ``fov_tolerance_deg`` of the network's. Up to ``max_horizontal_vps``
VPs, each with at least ``min_horizontal_lines`` inliers and ``min_horizontal_support`` of
score-weighted length.

**FoV** (``fov_mode="search"``, the default). With the zenith refined, the classical
estimator's horizon search (``classical.horizon_search.search_focal``) on every valid segment,
length-weighted (the network's horizontal scores measured worse as weights): the focal whose
horizon, the polar of the refined zenith, carries the best-supported pair of orthogonal horizontal
directions, weighed by a prior centred on the network's FoV with std ``fov_search_sigma_log`` of
log f; its other settings are the classical estimator's defaults (FoV range 20–120°, resolved
when the near-best focals span a ratio of at most 2, the roll / pitch prior), not
``fov_tolerance_deg`` and ``fov_ratio_max``. Where it leaves the focal unresolved, where the
zenith was not refined, or where its horizon fails the guard below (``max_horizon_change``), the
step of ``fov_mode="orthogonality"`` follows (``"network"`` keeps the network's FoV). Every
horizontal direction is orthogonal to the vertical, so the zenith z and a horizontal VP h fix the
focal: zᵀ K⁻ᵀK⁻¹ h = 0 gives f² = -(z_xy · h_xy) / (z_w h_w) (no Manhattan assumption: the
horizontal VPs need not be orthogonal to each other). The classical estimator's focal resolution
(``classical.focal.focal_from_profile``) reads it off the profile max_k |cos ∠(K⁻¹z, K⁻¹h_k)| over
focals whose FoV lies within ``fov_tolerance_deg`` of the network's: the focal is taken when the
profile's minimum is within ``horizon_tol_deg`` of orthogonal and the focals within 1° of that
minimum span a ratio of at most ``fov_ratio_max``, inside the range; otherwise (a zenith near
infinity, i.e. pitch near 0, or VPs far away leave the profile flat) the network's FoV stays.

**Horizon** (``horizon_mode``). Every horizontal VP lies on the horizon, which is also the polar of
the zenith VP for the true focal, ``l ∝ K⁻ᵀK⁻¹ z``. ``"polar"``: the polar of the (refined) zenith
at the (refined) FoV: it inherits any FoV error (the horizon's height grows with f² at a given
zenith). Where the horizon search gave the FoV, ``"fused"`` and ``"vps"``
take that polar (the search's pair lies on it; the horizon through the VPs of the lines scored
horizontal, at the searched FoV, measured worse). ``"vps"``: the line through the two strongest horizontal VPs (one VP: through it,
perpendicular to the zenith's image direction): no FoV needed, but two VPs close together or far
away pin it poorly. ``"fused"`` (default): ``classical.horizon.horizon_through``'s weighted least
squares: the orientation from the zenith (its image direction, σ 0.5°) and from the VPs, the
height from the VPs, each VP weighted by its angular precision 2°/√inliers projected to the
image (a VP near infinity constrains the orientation only). ``"network"``: the horizon head's.
Where ``"fused"`` or ``"vps"`` finds no horizontal VP, or its horizon fails the guard below, and
the zenith was refined, ``horizon_fallback="polar"`` (default) takes the polar of the refined
zenith at the (refined) FoV, under the same guard; ``"network"`` keeps the horizon head's, which
then disagrees with the refined zenith. ``docs/CALIBRATE.md`` gives the measurements behind the
defaults.

**Fallback.** Each part falls back to the network's output, and says why in ``messages``:
the zenith when fewer than ``min_zenith_lines`` lines are labelled vertical or support the
refit, when their support is below ``min_zenith_support``, or when the refit moved the up
direction more than ``max_zenith_change_deg`` from the network's (at the network's FoV); the
horizon when neither the VPs nor the refined zenith's polar give one (modes ``"fused"`` /
``"vps"``; ``"polar"`` follows the zenith and the FoV), or when the new horizon is more than
``max_horizon_change`` (fraction of the image height, at the image borders) from the network's;
the FoV as above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import camera
from . import metrics as M
from .calibration import Calibration, calibration_from_geometry
from .classical import ClassicalParams, SegmentForms, consistency_sin2, refine_vp, segment_forms
from .classical.consistency import refine_with_inliers
from .classical.focal import calibrated_cos, focal_from_profile
from .classical.horizon import horizon_through
from .classical.horizon_search import HorizonSearch, search_focal
from .classical.hypotheses import horizontal_vps
from .classical.result import PRIOR_FOCAL_FACTOR, SEARCH_FOCAL_FACTOR
from .lines import normalize_segments

HORIZON_MODES = ("fused", "vps", "polar", "network")
HORIZON_FALLBACKS = ("polar", "network")
FOV_MODES = ("search", "orthogonality", "network")
_FOV_MODE_NETWORK = "fov_mode network"  # why fov_mode "network" keeps the network's FoV


@dataclass(frozen=True)
class RefineParams:
    """Parameters of the refinement (module docstring). Lengths and supports in normalized units
    (the short image side is 2), so a 100 px segment of a 480 px high image is 0.42 long."""

    min_score: float = 0.5  # lines with a score at least this take part (the network's own labels)
    length_power: float = 1.0  # weight = score * length ** length_power (squared in the least squares)
    robust_scales_deg: tuple[float, ...] = (8.0, 4.0, 2.0)  # Cauchy scale of the zenith IRLS, annealed
    inlier_deg: float = 1.5  # θ at or below which a line supports a VP
    min_zenith_lines: int = 3
    min_zenith_support: float = 0.3  # Σ score * length of the zenith's inliers
    max_zenith_change_deg: float = 20.0  # refined up direction within this of the network's
    zenith_exclusion_deg: float = 3.0  # lines this close to the zenith are not used for horizontal VPs
    fov_tolerance_deg: float = 15.0  # horizontal VPs orthogonal to the zenith at a FoV this close to the network's
    horizon_tol_deg: float = 4.0  # ... within this angle
    min_horizontal_lines: int = 3
    min_horizontal_support: float = 0.2  # Σ score * length of a horizontal VP's inliers
    max_horizontal_vps: int = 2  # the paper's two; 4 measured worse (docs/CALIBRATE.md)
    horizon_mode: str = "fused"  # one of HORIZON_MODES
    horizon_fallback: str = "polar"  # one of HORIZON_FALLBACKS: where the VPs give no horizon (module docstring)
    fov_mode: str = "search"  # one of FOV_MODES
    fov_search_sigma_log: float = 0.7  # fov_mode "search": std of log f of its prior, centred on the network's FoV (its other settings are the classical estimator's)
    fov_ratio_max: float = 1.25  # the focal is resolved when the near-best focals span at most this ratio
    max_horizon_change: float = 0.5  # largest border distance to the network's horizon, / image height (0.25 before the horizon search)
    seed: int = 0  # random pairs of the horizontal VP search

    def __post_init__(self) -> None:
        if self.horizon_mode not in HORIZON_MODES:
            raise ValueError(f"horizon_mode must be one of {HORIZON_MODES}, got {self.horizon_mode!r}")
        if self.fov_mode not in FOV_MODES:
            raise ValueError(f"fov_mode must be one of {FOV_MODES}, got {self.fov_mode!r}")
        if not (isinstance(self.fov_search_sigma_log, (int, float)) and math.isfinite(self.fov_search_sigma_log)
                and self.fov_search_sigma_log > 0):
            raise ValueError(f"fov_search_sigma_log must be a positive number, got {self.fov_search_sigma_log!r}")
        if self.horizon_fallback not in HORIZON_FALLBACKS:
            raise ValueError(f"horizon_fallback must be one of {HORIZON_FALLBACKS}, got {self.horizon_fallback!r}")

    def replace(self, **kw) -> "RefineParams":
        return RefineParams(**{**self.__dict__, **kw})

    def classical(self) -> ClassicalParams:
        """The classical parameters the reused steps read."""
        return ClassicalParams(inlier_deg=self.inlier_deg, refine_power=2.0, refine_iters=3,
                               horizon_tol_deg=self.horizon_tol_deg, min_horizontal_lines=self.min_horizontal_lines,
                               min_horizontal_support=self.min_horizontal_support,
                               max_horizontal_vps=self.max_horizontal_vps, horizon_mode="fused",
                               orthogonality_tol_deg=self.horizon_tol_deg, focal_ratio_max=self.fov_ratio_max)


DEFAULT_REFINE = RefineParams()


@dataclass
class Refinement:
    """The refined geometry of one image (normalized homogeneous, unit).

    zenith_vp (3,), horizon (3,), vfov (rad): the refined ones, or the network's where a part fell
    back (``zenith_refined``, ``horizon_refined``, ``fov_refined`` say which; ``horizon_source`` is
    the horizon's: the mode that gave it, ``"search"`` for the horizon search's polar, ``"polar"``
    for the fallback, or ``"network"``; ``fov_source`` the FoV's: ``"search"``,
    ``"orthogonality"`` or ``"network"``; ``refine_calibration`` of a calibration with a known
    focal sets it to that ``focal_source``, ``"given"`` or ``"exif"``);
    horizontal_vps (k, 3), k <= max_horizontal_vps, strongest first (empty if none was found);
    zenith_inliers (N,) bool over the
    input segments; horizontal_assignment (N,) int8, the row of horizontal_vps a segment supports
    or -1; zenith_support (Σ score · length of the inliers), horizontal_support (k,);
    zenith_change_deg: angle between the refined and the network's up direction (NaN when not
    refined); horizon_change: largest border distance between the refined and the network's
    horizon over the image height (NaN when not refined); messages: why a part fell back, or which
    fallback gave it.
    """

    zenith_vp: np.ndarray
    horizon: np.ndarray
    vfov: float
    horizontal_vps: np.ndarray
    zenith_refined: bool
    horizon_refined: bool
    fov_refined: bool
    zenith_inliers: np.ndarray
    horizontal_assignment: np.ndarray
    horizon_source: str = "network"
    fov_source: str = "network"
    zenith_support: float = 0.0
    horizontal_support: list = field(default_factory=list)
    zenith_change_deg: float = float("nan")
    horizon_change: float = float("nan")
    messages: list = field(default_factory=list)

    @property
    def refined(self) -> bool:
        """True when any part of the answer comes from the refinement."""
        return bool(self.zenith_refined or self.horizon_refined or self.fov_refined)

    def as_dict(self) -> dict:
        """JSON-ready summary (no per-line arrays)."""
        return {"zenith_refined": bool(self.zenith_refined), "horizon_refined": bool(self.horizon_refined),
                "horizon_source": self.horizon_source, "fov_source": self.fov_source,
                "fov_refined": bool(self.fov_refined), "vfov_deg": math.degrees(self.vfov),
                "zenith_lines": int(self.zenith_inliers.sum()), "zenith_support": float(self.zenith_support),
                "zenith_change_deg": float(self.zenith_change_deg), "horizon_change": float(self.horizon_change),
                "horizontal_vps": self.horizontal_vps.tolist(),
                "horizontal_lines": [int((self.horizontal_assignment == k).sum()) for k in range(len(self.horizontal_vps))],
                "horizontal_support": [float(s) for s in self.horizontal_support], "messages": list(self.messages)}


def weighted_lsq_vp(lines: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The official ``_evaluate_whls_zvp``: (N, 3) lines (any norm; normalized here), (N,) weights
    -> (3,) unit v minimising Σ (w lᵀv)², the smallest eigenvector of Σ w² l lᵀ (sign arbitrary)."""
    wl = camera.unit(np.asarray(lines, dtype=np.float64)) * np.asarray(weights, dtype=np.float64)[:, None]
    return np.linalg.eigh(wl.T @ wl)[1][:, 0]


def robust_vp(a: np.ndarray, b: np.ndarray, w: np.ndarray, v0: np.ndarray,
              scales_deg=DEFAULT_REFINE.robust_scales_deg, iters: int = 2) -> np.ndarray:
    """IRLS of Σ w² ρ(sin θ) with Cauchy weights 1 / (1 + sin²θ / sin²σ), σ through ``scales_deg``.
    a, b (N, 3) segment forms (``classical.segment_forms``), w (N,), v0 (3,) start -> (3,) unit VP."""
    v = camera.unit(np.asarray(v0, dtype=np.float64))
    for s in scales_deg:
        s2 = consistency_sin2(a, b, v[None])[:, 0]
        v = refine_vp(a, b, w * w / (1.0 + s2 / math.sin(math.radians(s)) ** 2), v, iters)
    return v


def _direction_change_deg(v: np.ndarray, v_ref: np.ndarray, focal_n: float) -> float:
    k_inv = np.diag([1.0 / focal_n, 1.0 / focal_n, 1.0])
    return float(M.direction_angles_deg(k_inv @ v, k_inv @ v_ref)[0, 0])


def refine_zenith(forms: SegmentForms, scores: np.ndarray, zenith_vp: np.ndarray, focal_n: float,
                  params: RefineParams = DEFAULT_REFINE):
    """The zenith step (module docstring). forms: the valid segments; scores (Nv,) their vertical
    scores; zenith_vp (3,) the network's; focal_n its normalized focal.
    -> (v (3,), inliers (Nv,) bool, support, change_deg, message or None when refined)."""
    v_net = camera.unit(np.asarray(zenith_vp, dtype=np.float64))
    sel = scores >= params.min_score
    w = np.where(sel, scores * forms.w ** params.length_power, 0.0)
    none = np.zeros(len(w), bool)
    if sel.sum() < params.min_zenith_lines:
        return v_net, none, 0.0, float("nan"), f"{int(sel.sum())} lines scored vertical (< {params.min_zenith_lines})"
    segs = SegmentForms(forms.a, forms.b, w, forms.vert_cos, forms.index)
    cp = params.classical()
    s2_in = math.sin(math.radians(params.inlier_deg)) ** 2
    best = None
    for start in (v_net, weighted_lsq_vp(forms.a[sel], w[sel])):
        start = start if start @ v_net >= 0 else -start
        v = robust_vp(forms.a[sel], forms.b[sel], w[sel], start, params.robust_scales_deg)
        support = float(w[sel][consistency_sin2(forms.a[sel], forms.b[sel], v[None])[:, 0] <= s2_in].sum())
        if best is None or support > best[1]:
            best = (v, support)
    v, inl, support = refine_with_inliers(segs, best[0], sel, cp)
    change = _direction_change_deg(v, v_net, focal_n)
    if inl.sum() < params.min_zenith_lines or support < params.min_zenith_support:
        return v_net, inl, support, float("nan"), (f"weak vertical support ({int(inl.sum())} lines, support {support:.2f}; "
                                                   f"need {params.min_zenith_lines} and {params.min_zenith_support:g})")
    if change > params.max_zenith_change_deg:
        return v_net, inl, support, float("nan"), (f"refined zenith {change:.1f}° from the network's "
                                                   f"(> {params.max_zenith_change_deg:g}°)")
    return v, inl, support, change, None


def _focal_grid(vfov: float, width: int, height: int, tol_deg: float, n: int = 48) -> np.ndarray:
    lo = max(math.radians(5.0), vfov - math.radians(tol_deg))
    hi = min(math.radians(170.0), vfov + math.radians(tol_deg))
    f = camera.focal_normalized_from_vfov(np.array([hi, lo]), width, height)
    return np.geomspace(f[0], f[1], n)


def refine_horizontal(forms: SegmentForms, scores: np.ndarray, zenith_vp: np.ndarray, vfov: float, width: int,
                      height: int, params: RefineParams = DEFAULT_REFINE) -> list:
    """The horizontal step (module docstring): forms of the valid segments, scores (Nv,) their
    horizontal scores, the zenith VP (3,) and the network's vertical FoV (rad) of a width x height
    image -> list of (vp (3,), inliers (Nv,) bool, support), strongest first."""
    sel = scores >= params.min_score
    s2_ex = math.sin(math.radians(params.zenith_exclusion_deg)) ** 2
    usable = sel & (consistency_sin2(forms.a, forms.b, np.asarray(zenith_vp, np.float64)[None])[:, 0] > s2_ex)
    if usable.sum() < max(2, params.min_horizontal_lines):
        return []
    w = np.where(sel, scores * forms.w ** params.length_power, 0.0)
    segs = SegmentForms(forms.a, forms.b, w, forms.vert_cos, forms.index)
    lines = forms.a / np.linalg.norm(forms.a, axis=1, keepdims=True)
    grid = _focal_grid(vfov, width, height, params.fov_tolerance_deg)
    rng = np.random.default_rng(params.seed)
    return horizontal_vps(segs, lines, zenith_vp, usable, grid, params.classical(), rng)


def search_fov(forms: SegmentForms, zenith_vp: np.ndarray, vfov: float, width: int, height: int,
               params: RefineParams = DEFAULT_REFINE) -> HorizonSearch | None:
    """The FoV step of ``fov_mode="search"`` (module docstring): the horizon search on the valid
    segments ``forms`` (length-weighted) for the refined zenith VP (3,), its prior centred on the
    network's vertical FoV ``vfov`` (rad) with std ``params.fov_search_sigma_log``, the classical
    estimator's other search settings -> the search (its ``focal_n``, the pair's VPs) or None when
    the focal is left unresolved."""
    cp = ClassicalParams(horizon_search_sigma_log=params.fov_search_sigma_log, zenith_exclusion_deg=params.zenith_exclusion_deg)
    f_net = float(camera.focal_normalized_from_vfov(vfov, width, height))
    return search_focal(forms, np.asarray(zenith_vp, np.float64), f_net, cp, width, height)


def refine_fov(zenith_vp: np.ndarray, hvps: np.ndarray, vfov: float, width: int, height: int,
               params: RefineParams = DEFAULT_REFINE):
    """The FoV step (module docstring): zenith VP (3,), horizontal VPs (k, 3), the network's
    vertical FoV (rad) -> (vfov (rad), message or None when refined)."""
    if len(hvps) == 0:
        return vfov, "no horizontal VP"
    grid = _focal_grid(vfov, width, height, params.fov_tolerance_deg, n=96)
    profile = calibrated_cos(np.asarray(hvps, np.float64), np.asarray(zenith_vp, np.float64)[None], grid).max(axis=0)
    f_net = float(camera.focal_normalized_from_vfov(vfov, width, height))
    f, source, _ = focal_from_profile(profile, grid, f_net, params.classical())
    if source != "manhattan":
        return vfov, "the zenith and the horizontal VPs leave the focal unresolved"
    return float(camera.vfov_from_focal_normalized(f, width, height)), None


def refine_lines(segments: np.ndarray, vline_scores: np.ndarray, hline_scores: np.ndarray, zenith_vp: np.ndarray,
                 horizon: np.ndarray, vfov: float, width: int, height: int,
                 params: RefineParams = DEFAULT_REFINE) -> Refinement:
    """Refine the network's zenith VP (3,) and horizon (3,) (normalized homogeneous) of a width x
    height image with vertical FoV ``vfov`` (rad) from its N segments (N, 4) (normalized) and
    their vertical / horizontal scores (N,) each. -> :class:`Refinement` (module docstring)."""
    segments = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    n = len(segments)
    pv = np.nan_to_num(np.asarray(vline_scores, dtype=np.float64).reshape(-1))
    ph = np.nan_to_num(np.asarray(hline_scores, dtype=np.float64).reshape(-1))
    if len(pv) != n or len(ph) != n:
        raise ValueError(f"{n} segments but {len(pv)} vertical and {len(ph)} horizontal scores")
    z_net = camera.unit(np.asarray(zenith_vp, dtype=np.float64).reshape(3))
    h_net = camera.unit(np.asarray(horizon, dtype=np.float64).reshape(3))
    focal_n = float(camera.focal_normalized_from_vfov(vfov, width, height))
    forms, _ = segment_forms(segments)
    messages: list[str] = []

    z, inl, z_support, z_change, why = refine_zenith(forms, pv[forms.index], z_net, focal_n, params)
    if why:
        messages.append(f"zenith: network's kept: {why}")
    zenith_inliers = np.zeros(n, bool)
    zenith_inliers[forms.index[inl]] = True

    found = refine_horizontal(forms, ph[forms.index], z, vfov, width, height, params)
    hvps = np.array([f[0] for f in found]).reshape(-1, 3)
    assignment = np.full(n, -1, np.int8)
    for k in range(len(found) - 1, -1, -1):  # the stronger VP wins a line both claim
        assignment[forms.index[found[k][1]]] = k

    def change(line: np.ndarray) -> float:  # border distance to the network's horizon, / height
        return float(M.horizon_errors(line, h_net, width, height)[0])

    fov, f_why, fov_source, searched, s_why = vfov, _FOV_MODE_NETWORK, "network", None, None
    if params.fov_mode == "search":
        s_why = "no horizon search: the zenith was not refined" if why else None
        if why is None:
            searched = search_fov(forms, z, vfov, width, height, params)
            s_why = "the horizon search left the focal unresolved" if searched is None else None
        if searched is not None:  # its horizon answers to the guard, like every refined horizon
            s_change = change(camera.horizon_from_zenith_vp(z, camera.intrinsics_normalized(searched.focal_n)))
            if not s_change <= params.max_horizon_change:
                s_why = f"the horizon search's horizon is {s_change:.3f} H from the network's (> {params.max_horizon_change:g})"
                searched = None
        if searched is not None:
            fov, f_why, fov_source = float(camera.vfov_from_focal_normalized(searched.focal_n, width, height)), None, "search"
    if searched is None and params.fov_mode != "network":
        fov, f_why = refine_fov(z, hvps, vfov, width, height, params)
        fov_source = "network" if f_why else "orthogonality"
        if s_why:
            if f_why:
                f_why = f"{s_why}; {f_why}"
            else:
                messages.append(f"FoV: from the zenith's orthogonality to the horizontal VPs ({s_why})")
    if f_why:
        messages.append(f"FoV: network's kept: {f_why}")
    focal_n = float(camera.focal_normalized_from_vfov(fov, width, height))

    mode = params.horizon_mode
    polar = camera.horizon_from_zenith_vp(z, camera.intrinsics_normalized(focal_n))

    h, h_why, h_source = h_net, None, mode
    if mode == "polar":
        if why and f_why:
            h_why = "follows the zenith and the FoV"
        else:
            h = polar
    elif mode in ("fused", "vps"):
        if searched is not None:  # the search's pair lies on the polar at its focal
            h, h_source = polar, "search"
        elif not found:
            h_why = "no horizontal VP with enough support"
        else:
            h = horizon_through(hvps, [int(f[1].sum()) for f in found], z, focal_n, params.classical().replace(horizon_mode=mode))
    else:
        h_why = "horizon_mode network"
    h_change = float("nan")
    if h_why is None:
        h_change = change(h)
        if not h_change <= params.max_horizon_change:
            h_why = f"refined horizon {h_change:.3f} H from the network's (> {params.max_horizon_change:g})"
            h, h_change = h_net, float("nan")
    if h_why and mode in ("fused", "vps") and params.horizon_fallback == "polar" and why is None and searched is None:
        polar_change = change(polar)
        if polar_change <= params.max_horizon_change:
            messages.append(f"horizon: the refined zenith's polar at the FoV, in place of the VPs' ({h_why})")
            h, h_change, h_why, h_source = polar, polar_change, None, "polar"
        else:
            h_why += f"; the refined zenith's polar is {polar_change:.3f} H from the network's (> {params.max_horizon_change:g}) too"
    if h_why:
        messages.append(f"horizon: network's kept: {h_why}")
        h_source = "network"
    return Refinement(zenith_vp=z, horizon=h, vfov=fov, horizontal_vps=hvps, zenith_refined=why is None,
                      horizon_refined=h_why is None, fov_refined=f_why is None, horizon_source=h_source, fov_source=fov_source,
                      zenith_inliers=zenith_inliers, horizontal_assignment=assignment, zenith_support=float(z_support),
                      horizontal_support=[float(f[2]) for f in found], zenith_change_deg=float(z_change),
                      horizon_change=h_change, messages=messages)


_DERIVED_EXTRAS = ("horizon_pitch_deg", "horizon_roll_deg", "zenith_horizon_angle_deg")


def refine_calibration(cal: Calibration, params: RefineParams = DEFAULT_REFINE) -> Calibration:
    """A network :class:`Calibration` -> the refined one (a new object; ``cal`` is unchanged):
    zenith VP, pitch, roll, horizon and FoV from :func:`refine_lines` on its segments and scores,
    the same segments and scores; ``refined`` says whether any part is refined and
    ``extras["refinement"]`` holds :meth:`Refinement.as_dict` (with the horizontal VPs). The
    confidence is ``cal``'s; where the refinement resolved the focal from the segments (the
    horizon search or orthogonality), its focal factor is the classical estimator's for the horizon
    search (``SEARCH_FOCAL_FACTOR``) in place of the regressed focal's (``PRIOR_FOCAL_FACTOR``).
    A ``cal`` with a known focal (``focal_source`` "given" or "exif") keeps it: the refinement
    runs at it (``fov_mode="network"``), and ``fov_source`` is its ``focal_source``."""
    known = cal.focal_source != "estimated"
    segs = normalize_segments(cal.segments_px, cal.width, cal.height)
    r = refine_lines(segs, cal.vline_scores, cal.hline_scores, cal.zenith_vp, cal.horizon, cal.vfov,
                     cal.width, cal.height, params.replace(fov_mode="network") if known else params)
    if known:
        r.fov_source = cal.focal_source
        kept = f"FoV: network's kept: {_FOV_MODE_NETWORK}"
        r.messages = [f"FoV: the {cal.focal_source} focal" if m == kept else m for m in r.messages]
    extras = {k: v for k, v in cal.extras.items() if k not in _DERIVED_EXTRAS}
    extras["refinement"] = r.as_dict()
    out = calibration_from_geometry(
        r.zenith_vp, r.horizon, r.vfov, cal.width, cal.height, segments_px=cal.segments_px,
        vline_scores=cal.vline_scores, hline_scores=cal.hline_scores, vline_labels=cal.vline_labels,
        hline_labels=cal.hline_labels, method=cal.method, checkpoint=cal.checkpoint, precision=cal.precision,
        image=cal.image, extras=extras, refined=r.refined)
    out.focal_source = cal.focal_source
    out.confidence = cal.confidence  # the same line scores support it ...
    if cal.confidence is not None and r.fov_source in ("search", "orthogonality"):
        out.confidence = cal.confidence * SEARCH_FOCAL_FACTOR / PRIOR_FOCAL_FACTOR  # ... and the image's segments fixed the focal
    return out


__all__ = ["DEFAULT_REFINE", "FOV_MODES", "HORIZON_FALLBACKS", "HORIZON_MODES", "RefineParams", "Refinement",
           "refine_calibration", "refine_fov", "refine_horizontal", "refine_lines", "refine_zenith", "robust_vp",
           "search_fov", "weighted_lsq_vp"]
