"""The result of calibrating one image: :class:`Calibration` and its JSON form.

Both routes (the network in ``calibrate.Calibrator`` and the classical estimator) fill it through
:func:`calibration_from_geometry`, so pitch, roll, focal, horizon border points and the zenith VP
in pixels are derived in one place (``camera.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import camera
from .jsonable import json_ready

@dataclass
class Calibration:
    """The calibration of one image. Degrees and pixels at this interface (``_deg``, ``_px``),
    the origin of pixel coordinates is the top-left corner of the ORIGINAL image.

    pitch_deg, roll_deg: official convention (``camera.py``; positive pitch looks up, positive
        roll raises the right end of the horizon), from the zenith VP and the FoV.
    vfov_deg: vertical field of view; focal_px: ``H / (2 tan(vfov / 2))``.
    zenith_vp_px: (2,) [x, y] pixels, or None when the VP is at infinity (|w| < 1e-9).
    horizon_px: (2, 2) ``[[0, y_left], [width, y_right]]``.
    up: (3,) unit up vector in the camera frame (from the zenith VP and the FoV).
    zenith_vp: (3,) unit homogeneous VP, normalized coordinates, oriented so that w >= 0.
    horizon: (3,) unit homogeneous line, normalized coordinates, oriented so that b >= 0.
    width, height: original image size in pixels.
    segments_px: (N, 4) ``[x0, y0, x1, y1]`` pixel segments that were classified.
    vline_scores, hline_scores: (N,) sigmoid probabilities of the vertical (zenith) and horizontal
        classifiers; for the classical method the hard 0/1 assignments.
    vline_labels, hline_labels: (N,) int8, 1 = the line belongs to the class (score > 0.5), else 0.
    method: "network" or "classical"; checkpoint: path of the weights or None.
    precision: "fp32" / "bf16" / "mixed" for the network, None for the classical method.
    extras: method-specific details (JSON-ready), e.g. ``num_segments_detected``.
    refined: whether the geometry comes (in part) from the line-score refinement
        (``refine.refine_calibration``; details in ``extras["refinement"]``); False for the
        network alone and the classical method.
    confidence: in [0, 1], how well the image's evidence determines the answer, for ranking
        answers, not a probability (classical: from its status and segment support,
        ``classical.result.confidence_from_evidence``; the network: the same formula on its line
        scores, ``network_calibrator.line_score_confidence``), or None where a method has none.
    focal_source: where the focal came from: ``"estimated"`` (by the method), ``"given"``
        (``--focal-px`` / ``--vfov-deg``, :class:`KnownFocal`) or ``"exif"`` (the file's EXIF).
    """

    pitch_deg: float
    roll_deg: float
    vfov_deg: float
    focal_px: float
    zenith_vp_px: np.ndarray | None
    horizon_px: np.ndarray
    up: np.ndarray
    zenith_vp: np.ndarray
    horizon: np.ndarray
    width: int
    height: int
    segments_px: np.ndarray
    vline_scores: np.ndarray
    hline_scores: np.ndarray
    vline_labels: np.ndarray
    hline_labels: np.ndarray
    method: str
    checkpoint: str | None = None
    precision: str | None = None
    image: str | None = None
    extras: dict = field(default_factory=dict)
    refined: bool = False
    confidence: float | None = None
    focal_source: str = "estimated"

    @property
    def pitch(self) -> float:
        """Pitch in radians."""
        return math.radians(self.pitch_deg)

    @property
    def roll(self) -> float:
        """Roll in radians."""
        return math.radians(self.roll_deg)

    @property
    def vfov(self) -> float:
        """Vertical FoV in radians."""
        return math.radians(self.vfov_deg)

    @property
    def status(self) -> str:
        """``"ok"``, the classical estimator's fallback status (``classical.Estimate.status``) or,
        for the network, its line status: ``"no_lines"`` (no segment: the answer comes from the
        image alone) or ``"few_lines"`` (1-2 segments)."""
        return str(self.extras.get("classical_status", self.extras.get("line_status", "ok")))

    def to_json_dict(self, include_lines: bool = False) -> dict:
        """A JSON-ready dict (finite floats or None, no numpy types).

        Always: image, width, height, pitch_deg, roll_deg, vfov_deg, focal_px, focal_source,
        confidence, status, horizon_px, zenith_vp_px, up, zenith_vp, horizon, method, checkpoint, precision, refined, num_lines,
        num_vertical_lines, num_horizontal_lines and the extras. With ``include_lines`` also
        segments_px, vline_scores, hline_scores, vline_labels, hline_labels.
        """
        out = {
            "image": self.image,
            "width": int(self.width),
            "height": int(self.height),
            "pitch_deg": self.pitch_deg,
            "roll_deg": self.roll_deg,
            "vfov_deg": self.vfov_deg,
            "focal_px": self.focal_px,
            "focal_source": self.focal_source,
            "confidence": self.confidence,
            "status": self.status,
            "horizon_px": self.horizon_px,
            "zenith_vp_px": self.zenith_vp_px,
            "up": self.up,
            "zenith_vp": self.zenith_vp,
            "horizon": self.horizon,
            "method": self.method,
            "checkpoint": self.checkpoint,
            "precision": self.precision,
            "refined": bool(self.refined),
            "num_lines": int(len(self.segments_px)),
            "num_vertical_lines": int(np.sum(self.vline_labels == 1)),
            "num_horizontal_lines": int(np.sum(self.hline_labels == 1)),
        }
        for k, v in self.extras.items():
            out.setdefault(k, v)
        if include_lines:
            out.update(segments_px=self.segments_px, vline_scores=self.vline_scores, hline_scores=self.hline_scores,
                       vline_labels=self.vline_labels, hline_labels=self.hline_labels)
        return json_ready(out)


def _orient_point(v: np.ndarray) -> np.ndarray:
    v = camera.unit(v)
    return -v if v[2] < 0 else v


def _orient_line(h: np.ndarray) -> np.ndarray:
    h = camera.unit(h)
    return -h if h[1] < 0 else h


def _vp_px(v: np.ndarray, width: int, height: int) -> np.ndarray | None:
    if abs(v[2]) < 1e-9:
        return None
    return camera.normalized_to_pixels(v[:2] / v[2], width, height)


def calibration_from_geometry(zenith_vp: np.ndarray, horizon: np.ndarray, vfov: float, width: int, height: int,
                              **fields) -> Calibration:
    """Fill a :class:`Calibration` from a zenith VP, a horizon (normalized, homogeneous) and a
    vertical FoV (radians); pitch and roll from the zenith VP and the FoV. ``fields`` are the
    remaining Calibration fields (segments, scores, labels, method, ...)."""
    zvp = _orient_point(np.asarray(zenith_vp, np.float64).reshape(3))
    hl = _orient_line(np.asarray(horizon, np.float64).reshape(3))
    vfov = float(vfov)
    focal_n = float(camera.focal_normalized_from_vfov(vfov, width, height))
    up = camera.up_from_zenith_vp(zvp, focal_n)
    pitch, roll = camera.pitch_roll_from_up(up)
    up_h = camera.up_from_horizon(hl, focal_n)
    hp, hr = camera.pitch_roll_from_up(up_h)
    extras = dict(fields.pop("extras", {}) or {})
    extras.setdefault("horizon_pitch_deg", math.degrees(float(hp)))
    extras.setdefault("horizon_roll_deg", math.degrees(float(hr)))
    extras.setdefault("zenith_horizon_angle_deg",
                      math.degrees(math.acos(float(np.clip(abs(up @ up_h), 0.0, 1.0)))))
    return Calibration(
        pitch_deg=math.degrees(float(pitch)), roll_deg=math.degrees(float(roll)), vfov_deg=math.degrees(vfov),
        focal_px=float(camera.focal_px_from_vfov(vfov, height)), zenith_vp_px=_vp_px(zvp, width, height),
        horizon_px=camera.horizon_border_points_px(hl, width, height), up=up, zenith_vp=zvp, horizon=hl,
        width=int(width), height=int(height), extras=extras, **fields)


FOCAL_SOURCES = ("estimated", "given", "exif")


@dataclass(frozen=True)
class KnownFocal:
    """A focal length the caller knows: ``focal_px`` (pixels of the ORIGINAL image), or
    ``vfov_deg`` (vertical field of view), or ``exif=True`` (read from each file's EXIF,
    ``imageio.exif_focal_px``). Exactly one of the three. With it, a calibrator solves only for
    the rotation."""

    focal_px: float | None = None
    vfov_deg: float | None = None
    exif: bool = False

    def __post_init__(self):
        given = [self.focal_px is not None, self.vfov_deg is not None, bool(self.exif)]
        if sum(given) != 1:
            raise ValueError("give exactly one of focal_px, vfov_deg and exif")
        if self.focal_px is not None and not (math.isfinite(self.focal_px) and self.focal_px > 0):
            raise ValueError(f"the focal length must be a positive number of pixels, got {self.focal_px}")
        if self.vfov_deg is not None and not (math.isfinite(self.vfov_deg) and 0 < self.vfov_deg < 180):
            raise ValueError(f"the vertical FoV must lie strictly between 0 and 180 degrees, got {self.vfov_deg}")

    def resolve(self, width: int, height: int, path: str | None = None) -> tuple[float | None, str, str]:
        """-> (focal in pixels of a width x height image or None, focal_source, note): None with
        source ``"estimated"`` when ``exif`` finds no usable focal (the note says why)."""
        if self.focal_px is not None:
            return float(self.focal_px), "given", ""
        if self.vfov_deg is not None:
            return float(camera.focal_px_from_vfov(math.radians(self.vfov_deg), height)), "given", ""
        from .imageio import exif_focal_px

        if path is None:
            return None, "estimated", "no file to read EXIF from: focal estimated"
        f, how = exif_focal_px(path, width, height)
        return (f, "exif", how) if f is not None else (None, "estimated", f"{how}: focal estimated")


def with_known_focal(cal: Calibration, focal_px: float, source: str) -> Calibration:
    """The same zenith VP and horizon with the known focal: FoV, pitch, roll and up follow from
    it (``calibration_from_geometry``); the extras (and the per-line fields) are kept."""
    vfov = float(camera.vfov_from_focal_px(focal_px, cal.height))
    keep = {k: getattr(cal, k) for k in ("segments_px", "vline_scores", "hline_scores", "vline_labels", "hline_labels",
                                         "method", "checkpoint", "precision", "image", "confidence", "refined")}
    extras = {k: v for k, v in cal.extras.items() if k not in ("horizon_pitch_deg", "horizon_roll_deg", "zenith_horizon_angle_deg")}
    out = calibration_from_geometry(cal.zenith_vp, cal.horizon, vfov, cal.width, cal.height, extras=extras, **keep)
    out.focal_source = source
    return out


__all__ = ["Calibration", "FOCAL_SOURCES", "KnownFocal", "calibration_from_geometry", "with_known_focal"]
