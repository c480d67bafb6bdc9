"""Weight-free single-image calibration from LSD line segments (the classical baseline).

From the segments alone this estimates the zenith vanishing point (VP), up to two horizontal VPs,
the horizon and the focal length (hence the vertical FoV, pitch and roll), in the spirit of
Tardif (2009) and Lu et al. (2017): exhaustive minimal sets (pairs of long segments), a robust
angular consistency score, weighted least-squares refinement and the Manhattan orthogonality
constraint. ``docs/CLASSICAL.md`` describes the algorithm, its fallbacks and its parameters.

Conventions are those of ``camera.py``: normalized image coordinates (centre origin, times
2/min(W, H), y down), the principal point is assumed at the image centre, homogeneous unit VPs
and horizon lines, radians inside.

The consistency of a segment with a VP (the measure used everywhere here) is the angle θ between
the segment's direction and the direction from its midpoint to the VP. It is well defined for
VPs at infinity and does not grow with the distance of the VP, unlike d(l, v). With the midpoint
m and unit direction d of a segment, θ comes from two dot products,
``sin θ ∝ a·v`` and ``cos θ ∝ b·v`` where ``a = (-d_y, d_x, d_y m_x - d_x m_y)`` (the segment's
line with a unit normal) and ``b = (d_x, d_y, -d·m)``, so scoring K hypotheses against N segments
is two (N, 3) @ (3, K) products.

One call: ``estimate(image, seed=0)`` or ``estimate_from_lines(lineset, seed=0)`` -> ``Estimate``.

Modules, one job each:

- ``params``: ``ClassicalParams``, ``DEFAULT_PARAMS``, the statuses and the assignment codes;
- ``result``: ``Estimate``, the calibration of one image;
- ``consistency``: the segment forms a, b, sin²θ, soft scores, inliers and assignment, the
  single-VP refinement ``refine_vp`` and the NFA of an inlier count;
- ``focal``: the calibrated angle between VPs, the focal grid, the orthogonality profile and the
  focal it resolves;
- ``hypotheses``: VP hypotheses from pairs of segments, the roll / pitch prior, and the greedy
  extraction of the zenith candidates and of the horizontal VPs;
- ``manhattan``: the choice of the horizontal VPs orthogonal with the zenith, and which VP of
  that set is the zenith;
- ``horizon_search``: with one horizontal VP or none, or an unresolved focal, the focal whose
  horizon (the zenith's polar) carries the best-supported orthogonal pair of horizontal directions;
- ``refine``: the joint Gauss-Newton refinement of an orthogonal triple and the focal;
- ``horizon``: the horizon through the chosen VPs;
- ``fallbacks``: without a supported zenith, the horizon-only answer or an upright camera;
- ``pipeline``: ``estimate_from_lines`` and ``estimate``, the steps above in order.
"""

from .consistency import (SegmentForms, consistency_sin2, log10_nfa, refine_vp, segment_forms,
                          segment_vp_angles)
from .focal import calibrated_cos, focal_from_orthogonal_vps
from .params import (DEFAULT_PARAMS, FOCAL_UNRESOLVED, NO_VERTICAL_SUPPORT, NONE, OK, TOO_FEW_LINES,
                     ZENITH, ClassicalParams)
from .pipeline import estimate, estimate_from_lines
from .refine import manhattan_refine
from .result import Estimate

__all__ = [
    "DEFAULT_PARAMS", "FOCAL_UNRESOLVED", "NO_VERTICAL_SUPPORT", "NONE", "OK", "TOO_FEW_LINES", "ZENITH",
    "ClassicalParams", "Estimate", "SegmentForms", "calibrated_cos", "consistency_sin2", "estimate",
    "estimate_from_lines", "focal_from_orthogonal_vps", "log10_nfa", "manhattan_refine", "refine_vp",
    "segment_forms", "segment_vp_angles",
]
