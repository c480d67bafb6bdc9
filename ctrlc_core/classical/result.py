"""The result of one calibration: ``Estimate`` (VPs, horizon, focal, angles, status, per-segment
assignment) and its JSON-ready summary."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import camera
from .. import lines as L


@dataclass
class Estimate:
    """One image's calibration. Normalized homogeneous coordinates (``camera.py``), radians.

    zenith_vp (3,) unit; horizontal_vps (k, 3) unit, k in {0, 1, 2}, strongest first; horizon (3,)
    unit line; focal_px (pixels), vfov (rad), pitch, roll (rad, official convention).
    confidence: ``zenith_support`` / ``horizontal_support`` (fraction of the total segment length
    assigned to the zenith / to the horizontal VPs, in [0, 1]), ``zenith_lines``,
    ``horizontal_lines`` (list of counts), ``focal_source`` ("manhattan" or "prior"),
    ``fov_interval_deg`` (the FoV range consistent with orthogonality, or None),
    ``orthogonality_deg`` (largest deviation from 90° among the VPs at the chosen focal, or None).
    status: ``ok``, ``focal_unresolved`` (FoV from the prior), ``no_vertical_support`` (horizon
    through two orthogonal horizontal VPs and the zenith they imply when such a pair exists, else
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
    confidence: dict
    status: str
    assignment: np.ndarray
    lineset: L.LineSet
    messages: list = field(default_factory=list)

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
            "messages": list(self.messages),
        }
