"""Static PNG overlays (OpenCV drawing): segments coloured by label, VPs and the horizon."""

from __future__ import annotations

import cv2
import numpy as np

from ctrlc_core import camera

from . import colors


def _bgr(rgb):
    return tuple(int(c) for c in rgb[::-1])


def line_label_colors(zenith_labels: np.ndarray, horizontal_labels: np.ndarray, first_inliers=None, second_inliers=None) -> np.ndarray:
    """(N,) labels in {1, 0, -1} -> (N, 3) uint8 RGB colours of their class
    (:func:`colors.line_classes`: positives win over ignored, ignored over negative; a line
    positive for both classes is drawn as zenith)."""
    return colors.class_colors(colors.line_classes(zenith_labels, horizontal_labels, first_inliers, second_inliers))


def draw_segments(image_rgb: np.ndarray, segments_px: np.ndarray, rgb: np.ndarray, thickness: int = 2) -> np.ndarray:
    """Draw (N, 4) pixel segments in (N, 3) colours onto a copy of an RGB image."""
    canvas = np.ascontiguousarray(image_rgb[..., :3].copy())
    bgr = cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR)
    for s, c in zip(np.asarray(segments_px), np.asarray(rgb)):
        if np.all(np.isfinite(s)):
            cv2.line(bgr, (int(round(s[0])), int(round(s[1]))), (int(round(s[2])), int(round(s[3]))), _bgr(c), thickness, cv2.LINE_AA)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def draw_polyline(image_rgb: np.ndarray, points_px: np.ndarray, rgb, thickness: int = 2) -> np.ndarray:
    """Draw a segment through (2, 2) pixel points (e.g. the horizon's border points)."""
    out = image_rgb.copy()
    p = np.asarray(points_px, dtype=np.float64)
    if np.all(np.isfinite(p)):
        # clip far-away coordinates: OpenCV wants int32 and clips lines to the image itself
        p = np.clip(p, -1e6, 1e6)
        cv2.line(out, tuple(np.round(p[0]).astype(int)), tuple(np.round(p[1]).astype(int)), tuple(int(c) for c in rgb), thickness, cv2.LINE_AA)
    return out


def draw_point_or_direction(image_rgb: np.ndarray, point_px, direction_px, rgb, label: str = "") -> np.ndarray:
    """A marker at ``point_px`` when it lies in the image; otherwise an arrow from the image
    centre towards it (``direction_px`` (2,) gives the direction, for points at infinity too)."""
    out = image_rgb.copy()
    h, w = out.shape[:2]
    colour = tuple(int(c) for c in rgb)
    centre = np.array([w / 2.0, h / 2.0])
    if point_px is not None and np.all(np.isfinite(point_px)) and 0 <= point_px[0] < w and 0 <= point_px[1] < h:
        q = tuple(np.round(point_px).astype(int))
        cv2.drawMarker(out, q, colour, cv2.MARKER_TILTED_CROSS, 18, 3)
        anchor = q
    else:
        d = np.asarray(direction_px, dtype=np.float64)
        d = d / max(np.linalg.norm(d), 1e-12)
        tip = centre + d * 0.42 * min(w, h)
        cv2.arrowedLine(out, tuple(np.round(centre).astype(int)), tuple(np.round(tip).astype(int)), colour, 3, cv2.LINE_AA, tipLength=0.15)
        anchor = tuple(np.round(tip).astype(int))
    if label:
        cv2.putText(out, label, (anchor[0] + 6, anchor[1] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    return out


def draw_zenith(image_rgb: np.ndarray, zenith_vp: np.ndarray, up: np.ndarray, width: float, height: float, rgb,
                name: str = "") -> np.ndarray:
    """The zenith VP of a ``width`` x ``height`` camera drawn on ``image_rgb`` (the image or a
    scaled copy): a marker labelled "zenith VP" (or "nadir VP" when the camera looks down) where
    it falls inside, else an arrow from the centre along the image direction of ``up``, "up"."""
    h, w = image_rgb.shape[:2]
    point_px, _ = camera.vp_to_pixels(zenith_vp, width, height)
    point = point_px * np.array([w / width, h / height]) if np.all(np.isfinite(point_px)) else None
    inside = point is not None and 0 <= point[0] < w and 0 <= point[1] < h
    label = ("zenith VP" if up[2] >= 0 else "nadir VP") if inside else "up"
    return draw_point_or_direction(image_rgb, point, np.asarray(up, dtype=np.float64)[:2], rgb, f"{name} {label}".strip())


def draw_legend(image_rgb: np.ndarray, entries: list[tuple[str, tuple]]) -> np.ndarray:
    """Colour swatches and white text on a dimmed panel in the top-left corner."""
    out = image_rgb.copy()
    if not entries:
        return out
    font, scale = cv2.FONT_HERSHEY_SIMPLEX, 0.42
    width = max(cv2.getTextSize(text, font, scale, 1)[0][0] for text, _ in entries)
    x1, y1 = min(out.shape[1], 26 + width + 8), min(out.shape[0], 8 + 16 * len(entries) + 4)
    panel = out[2:y1, 2:x1]
    panel[:] = (panel.astype(np.float32) * 0.35).astype(out.dtype)  # dim what lies behind the text
    y = 18
    for text, rgb in entries:
        cv2.rectangle(out, (8, y - 10), (20, y + 2), tuple(int(c) for c in rgb), -1)
        cv2.putText(out, text, (26, y), font, scale, (255, 255, 255), 1, cv2.LINE_AA)
        y += 16
    return out


def label_overlay(image_rgb: np.ndarray, segments_px: np.ndarray, trace, horizon: np.ndarray, zenith_vp: np.ndarray,
                  is_truth: bool = True) -> np.ndarray:
    """The final labels of a :class:`~ctrlc_core.labels.PseudoVPTrace` on a dimmed grey copy of
    the image: segments by class, the two pseudo VPs, the horizon and the zenith (GT, or an
    estimate marked as NOT ground truth)."""
    from ctrlc_core import camera
    from ctrlc_core import lines as L

    h, w = image_rgb.shape[:2]
    base = cv2.cvtColor(L.to_gray_u8(image_rgb), cv2.COLOR_GRAY2RGB) // 2 + 64  # dimmed, so colours read
    rgb = line_label_colors(trace.zenith_labels, trace.horizontal_labels, trace.first_inliers, trace.second_inliers)
    out = draw_segments(base, segments_px, rgb)
    out = draw_polyline(out, camera.horizon_border_points_px(horizon, w, h), colors.HORIZON, 2)
    for vp, col, name in ((trace.first_vp, colors.HORIZONTAL_1, "VP1"), (trace.second_vp, colors.HORIZONTAL_2, "VP2")):
        if np.all(np.isfinite(vp)):
            point, direction = camera.vp_to_pixels(vp, w, h)
            out = draw_point_or_direction(out, point, direction, col, name)
    point, direction = camera.vp_to_pixels(zenith_vp, w, h)
    out = draw_point_or_direction(out, point, -direction if direction[1] > 0 else direction, colors.ZENITH_DIRECTION, "zenith")
    return draw_legend(out, [
        ("zenith lines", colors.ZENITH), ("VP1 lines", colors.HORIZONTAL_1), ("VP2 lines", colors.HORIZONTAL_2),
        ("negative", colors.NEGATIVE), ("ignored", colors.IGNORED),
        ("GT horizon" if is_truth else "ESTIMATED horizon (NOT ground truth)", colors.HORIZON),
    ])


def save_png(path, image_rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")
