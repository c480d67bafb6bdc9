"""The one preprocessing path from an image to network inputs, shared by inference and training.

Official pipeline (``datasets/*_dataset.py`` of jwlee-vcl/CTRL-C), used by ``Calibrator`` and by
``data.dataset.CalibrationDataset``, so that training and inference cannot drift apart:

1. The image is a :class:`~ctrlc_core.imageio.LoadedImage`: images larger than ``max_side`` px
   are processed on a downscaled working copy, and every output is still in ORIGINAL pixel
   coordinates and normalized with the original size.
2. Network pixels: the image resized to ``input_size`` (official: 512x512, aspect not kept, OpenCV
   bilinear), scaled to [0, 1] and ImageNet-normalized. With ``keep_aspect`` the long side is
   scaled to the input size and the rest padded, with a padding mask (True on padding) that the
   backbone and the position embedding honour.
3. LSD segments of at least ``min_length_px`` (10) ORIGINAL pixels (or given segments, e.g. an
   official line file), optionally only the near-vertical subset (official ``RETURN_VERT_LINES``),
   length-weighted sampled to ``num_lines`` (512) with a validity mask, turned into unit lines
   ``p0 x p1`` in normalized coordinates of the original image. The structure tensor is applied
   inside the network.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from . import lines as L
from .imageio import MAX_SIDE_PX, LoadedImage, as_loaded_image

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


@dataclass(frozen=True)
class PreprocessOptions:
    """input_size (W, H) of the network (official INPUT_WIDTH/HEIGHT 512); num_lines (official
    NUM_INPUT_LINES 512); min_length_px (official MIN_LINE_LENGTH 10, original pixels);
    lsd_scale: ``lines.detect_segments_px`` scale on the working copy (1.0; see
    ``docs/CALIBRATE.md``); max_side: working-copy limit in pixels; seed of the line sampling
    (inference; the dataset seeds each sample by (seed, index) instead); keep_aspect: pad instead
    of squash; vertical_subset: feed only the near-vertical segments (official option; falls back
    to all when fewer than 2), within vertical_angle_deg of the image vertical."""

    input_size: tuple[int, int] = (512, 512)
    num_lines: int = L.DEFAULT_NUM_SAMPLES
    min_length_px: float = L.DEFAULT_MIN_LENGTH_PX
    lsd_scale: float = 1.0
    max_side: int = MAX_SIDE_PX
    seed: int = 0
    keep_aspect: bool = False
    vertical_subset: bool = False
    vertical_angle_deg: float = L.DEFAULT_VERTICAL_ANGLE_DEG


@dataclass
class Prepared:
    """One preprocessed image.

    pixels (3, H_in, W_in) float32 normalized; image_mask (H_in, W_in) bool, True on padding
    (all False unless ``keep_aspect``); lines (N, 3) float32 unit normalized lines; mask (N,) bool
    valid slots; index (N,) int64 row of ``segments_px`` per slot (-1 = padding); segments_px
    (M, 4) every detected segment in original pixels; width, height original size; path or None;
    image: the working copy it came from (a :class:`LoadedImage`).
    """

    pixels: np.ndarray
    image_mask: np.ndarray
    lines: np.ndarray
    mask: np.ndarray
    index: np.ndarray
    segments_px: np.ndarray
    width: int
    height: int
    path: str | None
    image: LoadedImage | None = None

    @property
    def sampled_segments_px(self) -> np.ndarray:
        """(N, 4) the segment of each slot in original pixels; zeros on padding."""
        return np.where(self.mask[:, None], self.segments_px[np.maximum(self.index, 0)], 0.0)


def network_input(rgb: np.ndarray, input_size: tuple[int, int] = (512, 512),
                  keep_aspect: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(h, w, 3) uint8 RGB -> ((3, H_in, W_in) float32 ImageNet-normalized, (H_in, W_in) bool
    padding mask). Without ``keep_aspect``: the official ``cv2.resize`` (bilinear, aspect not kept)
    + ``ToTensor`` + ``Normalize``; with it: long side to the input size (INTER_AREA when
    shrinking), top-left aligned, zero padding (the ImageNet mean) masked."""
    w_in, h_in = (int(v) for v in input_size)
    h, w = rgb.shape[:2]
    if not keep_aspect:
        resized = cv2.resize(rgb, (w_in, h_in))
        pix = (resized.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
        return np.ascontiguousarray(pix.transpose(2, 0, 1)), np.zeros((h_in, w_in), bool)
    s = min(w_in / w, h_in / h)
    rw, rh = max(1, round(w * s)), max(1, round(h * s))
    resized = cv2.resize(rgb, (rw, rh), interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
    canvas = np.zeros((h_in, w_in, 3), np.float32)
    canvas[:rh, :rw] = (resized.astype(np.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    mask = np.ones((h_in, w_in), bool)
    mask[:rh, :rw] = False
    return np.ascontiguousarray(canvas.transpose(2, 0, 1)), mask


def detect_segments(loaded: LoadedImage, options: PreprocessOptions = PreprocessOptions()) -> np.ndarray:
    """LSD on the working copy -> (M, 4) float64 segments in ORIGINAL pixels, each at least
    ``options.min_length_px`` original pixels long."""
    fx, fy = loaded.factor
    segs = L.detect_segments_px(loaded.rgb, scale=options.lsd_scale,
                                min_length_px=options.min_length_px / max(fx, fy)).astype(np.float64)
    segs *= np.array([fx, fy, fx, fy])
    return segs[L.segment_lengths(segs) > options.min_length_px] if max(fx, fy) > 1 else segs


def sample_lines(segments_px: np.ndarray, width: int, height: int, options: PreprocessOptions,
                 rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(M, 4) pixel segments of a ``width`` x ``height`` image -> the network's line slots:
    ``lines`` (N, 3) float32 unit normalized lines, ``mask`` (N,) bool, ``index`` (N,) int64 row of
    ``segments_px`` per slot (-1 on padding). Length-weighted, seeded by ``rng``; with
    ``options.vertical_subset`` only near-vertical segments are drawn (all when fewer than 2)."""
    segs = L.normalize_segments(segments_px, width, height)
    rows = np.arange(len(segs))
    if options.vertical_subset:
        keep = L.near_vertical_mask(segs, options.vertical_angle_deg)
        if keep.sum() >= 2:
            rows = rows[keep]
    sampled, mask, pick = L.sample_segments(segs[rows], options.num_lines, seed=rng)
    index = np.where(mask, rows[np.maximum(pick, 0)], -1).astype(np.int64) if len(rows) else pick.astype(np.int64)
    return L.segments_to_lines(sampled).astype(np.float32), mask, index


def preprocess(image, options: PreprocessOptions = PreprocessOptions(), rng: np.random.Generator | None = None,
               segments_px: np.ndarray | None = None) -> Prepared:
    """Image (path, array or :class:`LoadedImage`) -> network inputs (:class:`Prepared`).

    ``rng`` draws the line sample (default: ``default_rng(options.seed)``); ``segments_px``
    (M, 4) original pixels replaces LSD (e.g. an official line file). Raises
    :class:`~ctrlc_core.imageio.ImageError` for unusable images.
    """
    loaded = as_loaded_image(image, options.max_side)
    segs_px = detect_segments(loaded, options) if segments_px is None else np.asarray(segments_px, np.float64).reshape(-1, 4)
    rng = np.random.default_rng(options.seed) if rng is None else rng
    lines, mask, index = sample_lines(segs_px, loaded.width, loaded.height, options, rng)
    pixels, image_mask = network_input(loaded.rgb, options.input_size, options.keep_aspect)
    return Prepared(pixels, image_mask, lines, mask, index, segs_px, loaded.width, loaded.height, loaded.path, loaded)


__all__ = [
    "IMAGENET_MEAN", "IMAGENET_STD", "PreprocessOptions", "Prepared", "detect_segments", "network_input",
    "preprocess", "sample_lines",
]
