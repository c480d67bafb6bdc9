"""The result of one calibration: ``Estimate`` (VPs, horizon, focal, angles, status, per-segment
assignment) and its JSON-ready summary."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import camera
from .. import lines as L
from .params import FOCAL_UNRESOLVED, NO_VERTICAL_SUPPORT, OK

LENGTH_SCALE = 2.0  # confidence: assigned segment length (normalized) at which a VP's evidence reaches 1 - 1/e
PRIOR_FOCAL_FACTOR = 0.5  # confidence: the focal's factor for the FoV prior, and for the network route's regressed focal
SEARCH_FOCAL_FACTOR = 0.75  # ... for one horizontal VP or the horizon search, and for the refinement's resolved focal


def confidence_from_evidence(status: str, evidence: dict) -> float:
    """One number in [0, 1] that ranks answers by how much the segments determine them (not a
    probability; not fitted to any benchmark). The product of

    * the zenith's evidence 1 - exp(-L_z / LENGTH_SCALE) (L_z its assigned segment length,
      normalized units; ``LENGTH_SCALE`` = 2, one short image side of segments, gives 0.63);
    * the horizontal VPs' evidence 0.5 + 0.5 (1 - exp(-L_h / LENGTH_SCALE)), L_h their summed
      length (the horizon is still the zenith's polar without them);
    * the focal: 1 when orthogonality fixed it between the zenith and two horizontal VPs or when
      it was given, 0.75 with one horizontal VP or from the horizon search, 0.5
      (``PRIOR_FOCAL_FACTOR``) from the FoV prior.

    Without a zenith (``no_vertical_support``): 0.25 × the horizontal evidence when two
    horizontal VPs gave the horizon, else 0; ``too_few_lines``: 0.
    """
    grow = lambda length: 1.0 - float(np.exp(-max(float(length), 0.0) / LENGTH_SCALE))  # noqa: E731
    h_len = sum(evidence.get("horizontal_length") or [])
    if status == NO_VERTICAL_SUPPORT:
        return 0.25 * grow(h_len) if h_len > 0 else 0.0
    if status not in (OK, FOCAL_UNRESOLVED):
        return 0.0
    source, n_h = evidence.get("focal_source"), len(evidence.get("horizontal_lines") or [])
    focal = (1.0 if source == "given" or (source == "manhattan" and n_h >= 2)
             else SEARCH_FOCAL_FACTOR if source in ("manhattan", "horizon") else PRIOR_FOCAL_FACTOR)
    return float(grow(evidence.get("zenith_length", 0.0)) * (0.5 + 0.5 * grow(h_len)) * focal)


@dataclass
class Estimate:
    """One image's calibration. Normalized homogeneous coordinates (``camera.py``), radians.

    zenith_vp (3,) unit; horizontal_vps (k, 3) unit, k in {0, 1, 2}, strongest first; horizon (3,)
    unit line; focal_px (pixels), vfov (rad), pitch, roll (rad, official convention).
    evidence: ``zenith_support`` / ``horizontal_support`` (fraction of the total segment length
    assigned to the zenith / to the horizontal VPs, in [0, 1]), ``zenith_lines``,
    ``horizontal_lines`` (list of counts), ``zenith_length`` / ``horizontal_length`` (assigned
    segment length, normalized units: the short image side is 2; a list per horizontal VP),
    ``focal_source`` ("manhattan", "horizon" (the horizon search), "prior" or "given"),
    ``fov_interval_deg`` (the FoV range consistent with orthogonality; after the horizon search, the FoVs
    about as good as its answer; or None),
    ``orthogonality_deg`` (largest deviation from 90° among the VPs at the chosen focal, or None).
    confidence (property): one number in [0, 1] from the status and the evidence
    (:func:`confidence_from_evidence`), for ranking answers. status: ``ok``, ``focal_unresolved`` (FoV from the prior), ``no_vertical_support`` (horizon
    through two horizontal VPs and the zenith they imply when such a pair exists, else
    an upright camera with the prior FoV), ``too_few_lines`` (upright camera, prior FoV);
    ``messages`` say why in words.
    assignment (N,) int8 per segment of ``lineset``: 0 zenith, 1 or 2 the row + 1 of
    horizontal_vps, -1 none.
    """

    zenith_vp: np.ndarray
    horizontal_vps: np.ndarray
    horizon: np.ndarray
    focal_px: float
    vfov: float
    pitch: float
    roll: float
    evidence: dict
    status: str
    assignment: np.ndarray
    lineset: L.LineSet
    messages: list = field(default_factory=list)

    @property
    def confidence(self) -> float:
        return confidence_from_evidence(self.status, self.evidence)

    @property
    def width(self) -> int:
        return self.lineset.width

    @property
    def height(self) -> int:
        return self.lineset.height

    @property
    def focal_n(self) -> float:
        return float(camera.focal_normalized_from_px(self.focal_px, self.width, self.height))

    @property
    def up(self) -> np.ndarray:
        return camera.up_from_zenith_vp(self.zenith_vp, self.focal_n)

    def as_dict(self) -> dict:
        """JSON-ready summary (degrees for angles)."""
        return {
            "status": self.status,
            "pitch_deg": float(np.degrees(self.pitch)),
            "roll_deg": float(np.degrees(self.roll)),
            "vfov_deg": float(np.degrees(self.vfov)),
            "focal_px": float(self.focal_px),
            "zenith_vp": self.zenith_vp.tolist(),
            "horizontal_vps": self.horizontal_vps.tolist(),
            "horizon": self.horizon.tolist(),
            "horizon_px": camera.horizon_border_points_px(self.horizon, self.width, self.height).tolist(),
            "confidence": self.confidence,
            "evidence": self.evidence,
            "messages": list(self.messages),
        }
