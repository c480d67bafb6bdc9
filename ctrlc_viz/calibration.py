"""PNG overlay of one :class:`ctrlc_core.calibrate.Calibration`: the classified segments, the
horizon, the zenith VP (or an arrow along the up direction when the VP is off the image) and a
legend with pitch, roll and FoV. Drawing only; the geometry comes from the Calibration and
``camera.vp_to_pixels`` (through ``overlay.draw_zenith``)."""

from __future__ import annotations

import cv2
import numpy as np

from . import colors, overlay

DEFAULT_MAX_SIDE = 2048  # overlays of larger images are drawn on a downscaled copy


def calibration_overlay(image_rgb: np.ndarray, cal, max_side: int = DEFAULT_MAX_SIDE) -> np.ndarray:
    """(h, w, 3) uint8 RGB image (the original or any scaled copy of it) and a Calibration of the
    original (``cal.width`` x ``cal.height`` px) -> (h', w', 3) uint8 RGB overlay, at most
    ``max_side`` px on the long side."""
    img = np.ascontiguousarray(np.asarray(image_rgb)[..., :3])
    if img.ndim != 3:
        img = np.repeat(np.asarray(image_rgb)[..., None], 3, axis=2)
    h, w = img.shape[:2]
    if max_side and max(h, w) > max_side:
        s = max_side / max(h, w)
        img = cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
        h, w = img.shape[:2]
    sx, sy = w / cal.width, h / cal.height
    scale = np.array([sx, sy, sx, sy])

    segs = np.asarray(cal.segments_px, dtype=np.float64).reshape(-1, 4) * scale
    rgb = overlay.line_label_colors(np.asarray(cal.vline_labels), np.asarray(cal.hline_labels))
    thickness = max(1, round(min(h, w) / 320))
    out = overlay.draw_segments(img, segs, rgb, thickness=thickness)

    horizon = np.asarray(cal.horizon_px, dtype=np.float64) * np.array([sx, sy])
    out = overlay.draw_polyline(out, horizon, colors.HORIZON, thickness=thickness + 1)

    out = overlay.draw_zenith(out, cal.zenith_vp, cal.up, cal.width, cal.height, colors.ZENITH_DIRECTION)

    text = f"pitch {cal.pitch_deg:+.2f}  roll {cal.roll_deg:+.2f}  vfov {cal.vfov_deg:.1f} deg  ({cal.method})"
    out = overlay.draw_legend(out, [
        (text, colors.HORIZON),
        ("vertical (zenith) lines", colors.ZENITH),
        ("horizontal lines", colors.HORIZONTAL),
        ("other lines", colors.NEGATIVE),
        ("zenith VP / up direction", colors.ZENITH_DIRECTION),
    ])
    return out


def save_calibration_overlay(path, image_rgb: np.ndarray, cal, max_side: int = DEFAULT_MAX_SIDE) -> None:
    """Draw :func:`calibration_overlay` and write it as PNG to ``path``."""
    overlay.save_png(path, calibration_overlay(image_rgb, cal, max_side))
