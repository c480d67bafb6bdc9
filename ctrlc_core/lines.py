"""Line segments: LSD detection, normalization, line equations, structure tensors, sampling.

Segments are ``(N, 4)`` arrays ``[x0, y0, x1, y1]``; in pixels when the name says ``_px``,
otherwise in normalized coordinates (``camera.py``). Line equations are unit ``(N, 3)`` homogeneous
vectors ``l = p0 × p1``. Everything follows the official CTRL-C data pipeline unless noted.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import camera
from .imageio import to_rgb_u8

DEFAULT_MIN_LENGTH_PX = 10.0  # official MIN_LINE_LENGTH
DEFAULT_NUM_SAMPLES = 512  # official NUM_INPUT_LINES
DEFAULT_VERTICAL_ANGLE_DEG = 22.5  # official VERT_LINE_ANGLE

DEFAULT_LSD_SCALE = 0.8  # LSD's own Gaussian down-scaling (OpenCV and pylsd default)

_LSD: dict = {}


def to_gray_u8(image: np.ndarray) -> np.ndarray:
    """Any image ``to_rgb_u8`` takes -> (H, W) uint8 grayscale."""
    img = np.asarray(image)
    if img.ndim == 2 and img.dtype == np.uint8:
        return np.ascontiguousarray(img)
    return cv2.cvtColor(to_rgb_u8(img), cv2.COLOR_RGB2GRAY)


def _detector(lsd_scale: float):
    if lsd_scale not in _LSD:
        _LSD[lsd_scale] = cv2.createLineSegmentDetector(cv2.LSD_REFINE_STD, lsd_scale)
    return _LSD[lsd_scale]


def detect_segments_px(image: np.ndarray, scale: float = 1.0, min_length_px: float = DEFAULT_MIN_LENGTH_PX,
                       lsd_scale: float = DEFAULT_LSD_SCALE) -> np.ndarray:
    """OpenCV LSD on the grayscale image -> (N, 4) float32 pixel segments, longer than ``min_length_px``.

    ``scale`` resizes the image before detection (e.g. 0.5 for speed); the segments are mapped back
    to the original pixel grid. ``lsd_scale`` is LSD's own scale parameter (the official ECD/HLW
    loaders call pylsd with ``scale=0.5``; pass ``lsd_scale=0.5`` to match them). Returns an empty
    (0, 4) array when nothing is found.
    """
    gray = to_gray_u8(image)
    if gray.shape[0] < 2 or gray.shape[1] < 2:
        return np.zeros((0, 4), np.float32)
    if scale != 1.0:
        if scale <= 0:
            raise ValueError(f"scale must be positive, got {scale}")
        gray = cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    found = _detector(float(lsd_scale)).detect(gray)[0]
    if found is None:
        return np.zeros((0, 4), np.float32)
    segs = found.reshape(-1, 4).astype(np.float32)  # OpenCV 4 gives (N,1,4), OpenCV 5 (N,4)
    if scale != 1.0:
        segs /= scale
    return segs[segment_lengths(segs) > min_length_px]


def segment_lengths(segs: np.ndarray) -> np.ndarray:
    """(N, 4) -> (N,) Euclidean lengths (NaN for NaN input)."""
    segs = np.asarray(segs)
    return np.linalg.norm(segs[:, 2:4] - segs[:, 0:2], axis=1)


def normalize_segments(segs_px: np.ndarray, width: float, height: float) -> np.ndarray:
    """(N, 4) pixel segments -> (N, 4) normalized segments (centre origin, times 2/min(W, H))."""
    segs_px = np.asarray(segs_px, dtype=np.float64).reshape(-1, 4)
    return camera.pixels_to_normalized(segs_px.reshape(-1, 2, 2), width, height).reshape(-1, 4)


def segments_to_lines(segs: np.ndarray) -> np.ndarray:
    """(N, 4) segments -> (N, 3) unit lines ``p0 × p1``. Degenerate segments give zero rows."""
    segs = np.asarray(segs, dtype=np.float64).reshape(-1, 4)
    ones = np.ones((len(segs), 1))
    p0 = np.concatenate([segs[:, :2], ones], axis=1)
    p1 = np.concatenate([segs[:, 2:], ones], axis=1)
    lines = camera.unit(np.cross(p0, p1))
    return np.where(np.isfinite(lines), lines, 0.0)


def line_image_crossings_px(lines: np.ndarray, width: float, height: float) -> np.ndarray:
    """(N, 3) normalized lines -> (N, 2, 2) pixel end points of each line's chord through the image
    rectangle [0, W] x [0, H] (the whole line drawn across the image). NaN rows for lines that
    miss the image, and for zero or non-finite lines."""
    lines = np.asarray(lines, dtype=np.float64).reshape(-1, 3)
    # l_n . p_n = 0 with p_n = N p_px  =>  (N^T l_n) . p_px = 0
    a, b, c = (lines @ camera.normalization_matrix(width, height)).T
    with np.errstate(divide="ignore", invalid="ignore"):
        # crossings with x = 0, x = W (solve for y) and y = 0, y = H (solve for x)
        ys = np.stack([-c / b, -(c + a * width) / b], axis=1)
        xs = np.stack([-c / a, -(c + b * height) / a], axis=1)
    pts = np.concatenate([
        np.stack([np.broadcast_to([0.0, width], ys.shape), ys], axis=-1),
        np.stack([xs, np.broadcast_to([0.0, height], xs.shape)], axis=-1),
    ], axis=1)  # (N, 4, 2)
    tol = 1e-9 * max(width, height)
    inside = np.all(np.isfinite(pts), axis=-1) & (pts[..., 0] >= -tol) & (pts[..., 0] <= width + tol) \
        & (pts[..., 1] >= -tol) & (pts[..., 1] <= height + tol)
    # the chord's ends: the two inside crossings farthest apart along the line direction (b, -a)
    t = pts @ np.stack([b, -a], axis=1)[:, :, None]  # (N, 4, 1)
    t = np.where(inside, t[..., 0], np.nan)
    out = np.full((len(lines), 2, 2), np.nan)
    ok = np.sum(inside, axis=1) >= 2
    if ok.any():
        rows = np.flatnonzero(ok)
        lo, hi = np.nanargmin(t[rows], axis=1), np.nanargmax(t[rows], axis=1)
        out[rows, 0], out[rows, 1] = pts[rows, lo], pts[rows, hi]
        out[rows[lo == hi]] = np.nan  # touches a corner only
    return out


def structure_tensor(lines: np.ndarray, order: str = "paper") -> np.ndarray:
    """(..., 3) lines (a, b, c) -> (..., 6) entries of the symmetric tensor l lᵀ.

    ``order="paper"``: (a², ab, ac, b², bc, c²) as in the paper (Eq. 1).
    ``order="official"``: (a², ab, b², bc, c², ca), the order of the official code, which official
    ``input_line_proj`` weights expect.
    """
    a, b, c = lines[..., 0], lines[..., 1], lines[..., 2]
    if order == "paper":
        parts = [a * a, a * b, a * c, b * b, b * c, c * c]
    elif order == "official":
        parts = [a * a, a * b, b * b, b * c, c * c, c * a]
    else:
        raise ValueError(f"order must be 'paper' or 'official', got {order!r}")
    if type(lines).__module__.startswith("torch"):
        import torch

        return torch.stack(parts, dim=-1)
    return np.stack(parts, axis=-1)


def sample_segments(segs: np.ndarray, num_samples: int = DEFAULT_NUM_SAMPLES, seed: int | np.random.Generator | None = 0):
    """Length-weighted sampling to exactly ``num_samples`` rows, as the official ``sample_segs_np``.

    With fewer segments than ``num_samples`` all are kept in order and the rest is zero padding;
    otherwise ``num_samples`` indices are drawn with replacement, with probability proportional to
    length. Seeded and deterministic.

    Returns ``(sampled (num_samples, 4), mask (num_samples,) bool, index (num_samples,) int64)``
    where ``index`` is -1 on padding.
    """
    segs = np.asarray(segs, dtype=np.float64).reshape(-1, 4)
    n = len(segs)
    sampled = np.zeros((num_samples, 4))
    mask = np.zeros(num_samples, dtype=bool)
    index = np.full(num_samples, -1, dtype=np.int64)
    if n == 0:
        return sampled, mask, index
    if n < num_samples:
        sampled[:n], mask[:n], index[:n] = segs, True, np.arange(n)
        return sampled, mask, index
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    lengths = np.nan_to_num(segment_lengths(segs))
    total = lengths.sum()
    p = lengths / total if total > 0 else None
    index = rng.choice(n, num_samples, replace=True, p=p)
    return segs[index], np.ones(num_samples, dtype=bool), index


def near_vertical_mask(segs: np.ndarray, max_angle_deg: float = DEFAULT_VERTICAL_ANGLE_DEG) -> np.ndarray:
    """(N,) bool: segments within ``max_angle_deg`` of the image vertical (official ``sample_vert_segs_np``)."""
    lines = segments_to_lines(segs)
    theta = np.arctan2(np.abs(lines[:, 1]), np.abs(lines[:, 0]))
    return theta < np.radians(max_angle_deg)


def near_vertical_segments(segs: np.ndarray, max_angle_deg: float = DEFAULT_VERTICAL_ANGLE_DEG) -> np.ndarray:
    """The official near-vertical subset; like the official code it falls back to all segments
    when fewer than 2 are near-vertical."""
    segs = np.asarray(segs).reshape(-1, 4)
    sub = segs[near_vertical_mask(segs, max_angle_deg)]
    return sub if len(sub) >= 2 else segs


@dataclass
class LineSet:
    """Segments of one image with everything derived from them.

    segments_px (N, 4) pixels; segments (N, 4) normalized; lines (N, 3) unit normalized lines;
    lengths (N,) normalized lengths; width, height of the image in pixels.
    """

    segments_px: np.ndarray
    segments: np.ndarray
    lines: np.ndarray
    lengths: np.ndarray
    width: int
    height: int

    def __len__(self) -> int:
        return len(self.lines)

    @classmethod
    def from_segments_px(cls, segments_px: np.ndarray, width: int, height: int) -> "LineSet":
        segments_px = np.asarray(segments_px, dtype=np.float64).reshape(-1, 4)
        segs = normalize_segments(segments_px, width, height)
        return cls(segments_px, segs, segments_to_lines(segs), segment_lengths(segs), int(width), int(height))

    def subset(self, index: np.ndarray) -> "LineSet":
        return LineSet(self.segments_px[index], self.segments[index], self.lines[index], self.lengths[index], self.width, self.height)


def extract_lines(image: np.ndarray, scale: float = 1.0, min_length_px: float = DEFAULT_MIN_LENGTH_PX,
                  lsd_scale: float = DEFAULT_LSD_SCALE) -> LineSet:
    """LSD on ``image`` -> ``LineSet`` in the project's normalized coordinates."""
    height, width = np.asarray(image).shape[:2]
    return LineSet.from_segments_px(detect_segments_px(image, scale, min_length_px, lsd_scale), width, height)
