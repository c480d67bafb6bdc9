"""The estimator's parameters (``ClassicalParams``, ``DEFAULT_PARAMS``), its status values and the
per-segment assignment codes."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

# statuses, best first
OK = "ok"
FOCAL_UNRESOLVED = "focal_unresolved"
NO_VERTICAL_SUPPORT = "no_vertical_support"
TOO_FEW_LINES = "too_few_lines"

ZENITH, NONE = 0, -1  # assignment codes; 1 and 2 are the rows of horizontal_vps


@dataclass(frozen=True)
class ClassicalParams:
    """Parameters of the estimator (degrees where the name says so; lengths in normalized units,
    where the short image side is 2). The defaults are the ones documented and benchmarked."""

    inlier_deg: float = 1.5  # θ at or below which a segment supports a VP
    score_deg: float = 2.0  # soft score: each segment adds length * max(0, 1 - sin²θ / sin²score_deg)
    vertical_seed_deg: float = 40.0  # zenith hypotheses come from segments this close to the image vertical
    vertical_score_deg: float = 65.0  # ... and are scored on the segments this close
    zenith_candidates: int = 1  # distinct zenith hypotheses each carried through the horizontal search
    zenith_seed_lines: int = 40  # ... the longest of them, all pairs
    max_roll_deg: float = 35.0  # prior: |roll| of a zenith hypothesis
    max_pitch_deg: float = 50.0  # prior: |pitch| of a zenith hypothesis (at the widest FoV, then at the estimated one)
    zenith_exclusion_deg: float = 3.0  # segments this consistent with the zenith are not used for horizontal VPs
    horizontal_seed_lines: int = 60  # horizontal hypotheses: all pairs of the longest remaining segments
    random_pairs: int = 512  # ... plus this many length-weighted random pairs (the seed draws them)
    max_horizontal_vps: int = 10  # distinct horizontal VPs extracted greedily before the Manhattan search (6 before 2026-12-21)
    horizon_tol_deg: float = 6.0  # a horizontal hypothesis must be this close to orthogonal to the zenith for some FoV
    orthogonality_tol_deg: float = 4.0  # Manhattan: all pairwise angles within this of 90° at the chosen focal
    swap_support_ratio: float = 0.25  # a horizontal VP may become the zenith only with this fraction of its support
    min_second_ratio: float = 0.1  # a Manhattan pair needs the weaker VP to have this fraction of the stronger's support
    fov_range_deg: tuple[float, float] = (20.0, 120.0)  # vertical FoV searched
    fov_prior_deg: float = 60.0  # used (clipped to the consistent range) when the focal is unresolved
    fov_prior_sigma_log: float | None = 0.25  # ... with this standard deviation of log f (a FoV uniform over 40-80° has 0.24): the fused horizon's offset prior (None: none)
    focal_choice_sigma_log: float | None = 0.7  # Manhattan choice: support times the FoV prior's weight at the implied focal, this std of log f (None: support alone)
    unresolved_choice_weight: float = 0.5  # ... and the weight of a candidate that leaves the focal unresolved (the prior answers for it)
    fov_prior_floor: float = 0.0  # the prior's weight in the choice and the search never falls below this (> 0 for a prior that may be wrong: an EXIF focal)
    horizon_search_sigma_log: float | None = 1.0  # horizon search (horizon_search.py) for one horizontal VP or none, or an unresolved focal: the FoV prior's std of log f (None: off)
    horizon_search_focals: int = 48  # ... focals searched over fov_range_deg
    horizon_search_azimuths: int = 360  # ... horizontal directions per focal (over 180°)
    horizon_search_resolve: float = 0.05  # ... unresolved when the focals within this fraction of the chosen focal's pair score span more than focal_ratio_max
    focal_resolve_deg: float = 1.0  # focals within this of the best orthogonality count as equally good ...
    focal_ratio_max: float = 2.0  # ... and the focal is unresolved when they span a wider ratio than this
    segment_sigma_px: float = 1.0  # endpoint noise of a segment across its direction (pixels): the VPs' covariances (fused horizon)
    min_lines: int = 8  # fewer valid segments: status too_few_lines
    min_zenith_lines: int = 3  # fewer zenith inliers: status no_vertical_support
    min_zenith_support: float = 1.0  # ... or less total inlier length than this
    max_zenith_log10_nfa: float = 0.0  # ... or an inlier count this likely by chance (log10 NFA, see consistency.log10_nfa)
    min_horizontal_lines: int = 3  # a horizontal VP needs this many inliers
    min_horizontal_support: float = 0.1  # ... and this much inlier length
    refine_iters: int = 3  # reweighted least-squares iterations per VP refinement
    refine_power: float = 2.0  # refinement weights: length ** refine_power (2: endpoint-distance least squares)
    manhattan_refine: str = "horizon"  # "off", "horizon" or "all": joint refinement of an orthogonal triple and the focal (see refine.manhattan_refine)
    horizon_mode: str = "fused"  # "fused", "vps" or "polar" (see horizon.horizon_through)
    horizon_vp_sigma_deg: float = 2.0  # fused horizon: angular error of a horizontal VP with one inlier
    horizon_zenith_sigma_deg: float = 0.5  # fused horizon: angular error of the zenith direction

    def __post_init__(self):
        if self.horizon_mode not in ("fused", "vps", "polar"):
            raise ValueError(f"horizon_mode must be 'fused', 'vps' or 'polar', got {self.horizon_mode!r}")
        if self.manhattan_refine not in ("off", "horizon", "all"):
            raise ValueError(f"manhattan_refine must be 'off', 'horizon' or 'all', got {self.manhattan_refine!r}")
        for name in ("focal_choice_sigma_log", "horizon_search_sigma_log"):
            s = getattr(self, name)
            if s is not None and not (isinstance(s, (int, float)) and math.isfinite(s) and s > 0):
                raise ValueError(f"{name} must be None or a positive number, got {s!r}")
        if not (isinstance(self.horizon_search_focals, int) and self.horizon_search_focals >= 3):
            raise ValueError(f"horizon_search_focals must be an integer >= 3, got {self.horizon_search_focals!r}")
        if not (isinstance(self.horizon_search_azimuths, int) and self.horizon_search_azimuths >= 4 and self.horizon_search_azimuths % 2 == 0):
            raise ValueError(f"horizon_search_azimuths must be an even integer >= 4, got {self.horizon_search_azimuths!r}")
        if not (isinstance(self.horizon_search_resolve, (int, float)) and 0.0 <= self.horizon_search_resolve < 1.0):
            raise ValueError(f"horizon_search_resolve must be in [0, 1), got {self.horizon_search_resolve!r}")
        if not (isinstance(self.fov_prior_floor, (int, float)) and 0.0 <= self.fov_prior_floor < 1.0):
            raise ValueError(f"fov_prior_floor must be in [0, 1), got {self.fov_prior_floor!r}")
        if not (isinstance(self.unresolved_choice_weight, (int, float)) and 0.0 <= self.unresolved_choice_weight <= 1.0):
            raise ValueError(f"unresolved_choice_weight must be in [0, 1], got {self.unresolved_choice_weight!r}")

    def with_focal_prior(self, vfov_deg: float, sigma_log: float | None = None, floor: float | None = None) -> "ClassicalParams":
        """These settings with a FoV prior of one image (its EXIF focal): centred on ``vfov_deg``
        (clipped to the searched range), std ``sigma_log`` of log f (default
        ``FOCAL_PRIOR_SIGMA_LOG``) in the Manhattan choice and the horizon search (where they weigh
        by the prior) and the fused horizon (never wider there than before), and the weight ``floor`` (default
        ``FOCAL_PRIOR_FLOOR``), so that strong evidence still overrules a wrong prior.
        Measured in docs/BENCHMARKS.md, "An EXIF focal as the FoV prior"."""
        sigma = FOCAL_PRIOR_SIGMA_LOG if sigma_log is None else sigma_log
        lo, hi = self.fov_range_deg
        return self.replace(fov_prior_deg=float(min(max(vfov_deg, lo), hi)),
                            focal_choice_sigma_log=None if self.focal_choice_sigma_log is None else sigma,
                            horizon_search_sigma_log=None if self.horizon_search_sigma_log is None else sigma,
                            fov_prior_sigma_log=sigma if self.fov_prior_sigma_log is None else min(sigma, self.fov_prior_sigma_log),
                            fov_prior_floor=FOCAL_PRIOR_FLOOR if floor is None else floor)

    def replace(self, **kw) -> "ClassicalParams":
        d = asdict(self)
        d.update(kw)
        return ClassicalParams(**d)


FOCAL_PRIOR_SIGMA_LOG = 0.2  # ClassicalParams.with_focal_prior: an EXIF focal's prior, std of log f ...
FOCAL_PRIOR_FLOOR = 0.1  # ... and the floor of its weight
DEFAULT_PARAMS = ClassicalParams()
