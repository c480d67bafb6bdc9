"""The 2-D overlay of a camera pair (ground truth and prediction) on their image: each camera's
horizon (the part inside the image) and its zenith VP, or the image direction of up when the VP
lies outside, in the camera's colour. Drawing only: every position comes from ``camera.py``
(``CameraGeometry.horizon_segment_px``, ``camera.vp_to_pixels``), as in the 3-D view."""

from __future__ import annotations

import numpy as np

from ctrlc_core import camera
from ctrlc_core.imageio import downscale

from . import colors, overlay

DEFAULT_MAX_SIDE = 640  # larger images are drawn on a copy at most this large (the panel is narrow)


def camera_pair_overlay(image_rgb: np.ndarray, prediction: camera.CameraGeometry | None = None,
                        gt: camera.CameraGeometry | None = None, max_side: int = DEFAULT_MAX_SIDE) -> np.ndarray:
    """(h, w, 3) uint8 RGB image (any scaled copy of the cameras' ``width`` x ``height`` image)
    -> (h', w', 3) uint8 RGB overlay at most ``max_side`` px on the long side (None: as given).
    The ground truth is drawn first, the prediction over it."""
    img = downscale(np.asarray(image_rgb)[..., :3], max_side)
    h, w = img.shape[:2]
    thickness = max(1, round(min(h, w) / 200))
    out = img
    for geo, rgb, name in ((gt, colors.GROUND_TRUTH, "GT"), (prediction, colors.PREDICTION, "pred")):
        if geo is None:
            continue
        segment = geo.horizon_segment_px
        if segment is not None:
            out = overlay.draw_polyline(out, segment * np.array([w / geo.width, h / geo.height]), rgb, thickness)
        out = overlay.draw_zenith(out, geo.zenith_vp, geo.up, geo.width, geo.height, rgb, name)
    return out
