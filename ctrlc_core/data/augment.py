"""Photometric and lens augmentation of training images, numpy and OpenCV only.

``Augmentation.parse("color,blur,noise")`` (or ``"all"``, or ``""`` for none) names the ops; each
runs with probability ``probability``, its strength drawn from its range, in the order light
takes: lens, then sensor, then file. Every op keeps the image size and the principal point, so the
ground-truth camera (zenith VP, horizon, FoV) stays the record's:

* ``distortion``: radial, x_d = x_u (1 + k1 r_u^2) with r in units of the half-diagonal,
  k1 in [0, 0.06] (content pushed outwards, at most ~6% at the corners): straight lines bend a
  little, as through an uncalibrated lens; the camera of the record is the undistorted one. The
  other sign would need content from outside the frame (a mirrored or smeared border would add
  segments of its own), so it is not drawn;
* ``resolution``: down to 40-90% of the size and back up (detail lost, geometry kept);
* ``blur``: Gaussian, sigma 0.5-1.8 px;
* ``color``: brightness and contrast x0.75-1.25, saturation x0.7-1.3, gamma 0.8-1.25;
* ``vignette``: brightness x(1 - a (r / r_corner)^2), a in [0.15, 0.45];
* ``noise``: Gaussian, sigma 2-8 grey levels;
* ``jpeg``: re-encoded at quality 30-90.

Training applies it to training samples only (``data.sources.MixedDataset``); validation and
inference never see it. ``bench/`` measures which ops move validation (issue 24).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

OPS = ("distortion", "resolution", "blur", "color", "vignette", "noise", "jpeg")  # the order they run in
GEOMETRIC = ("distortion",)  # ops that move pixels (records with precomputed line files skip them)


def radial_distortion(image: np.ndarray, k1: float) -> np.ndarray:
    """The image through a radial lens x_d = x_u (1 + k1 r_u^2) about the centre (r in units of the
    half-diagonal): each output pixel samples the undistorted image where its inverse lands (two
    fixed-point steps of r_u = r_d / (1 + k1 r_u^2): off by ~1 px at a 1000 px half-diagonal and
    |k1| = 0.06). For k1 < 0 the border samples outside the image (reflected)."""
    h, w = image.shape[:2]
    cx, cy, half = (w - 1) / 2.0, (h - 1) / 2.0, 0.5 * float(np.hypot(w, h))
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    xd, yd = (xs - cx) / half, (ys - cy) / half
    rd2 = xd * xd + yd * yd
    ru2 = rd2 / (1.0 + k1 * rd2) ** 2  # r_u ~ r_d / (1 + k1 r_d^2), then one refinement below
    scale = 1.0 / (1.0 + k1 * ru2)
    map_x, map_y = (xd * scale * half + cx).astype(np.float32), (yd * scale * half + cy).astype(np.float32)
    return cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)


def _resolution(image, rng):
    h, w = image.shape[:2]
    s = rng.uniform(0.4, 0.9)
    small = cv2.resize(image, (max(8, int(round(w * s))), max(8, int(round(h * s)))), interpolation=cv2.INTER_AREA)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _color(image, rng):
    x = image.astype(np.float32) / 255.0
    grey = x.mean(axis=2, keepdims=True)
    x = grey + rng.uniform(0.7, 1.3) * (x - grey)  # saturation
    x = x.mean() + rng.uniform(0.75, 1.25) * (x - x.mean())  # contrast
    x = x * rng.uniform(0.75, 1.25)  # brightness
    x = np.clip(x, 0.0, 1.0) ** rng.uniform(0.8, 1.25)  # gamma
    return np.clip(x * 255.0 + 0.5, 0, 255).astype(np.uint8)


def _vignette(image, rng):
    h, w = image.shape[:2]
    ys, xs = np.ogrid[0:h, 0:w]
    r2 = ((xs - (w - 1) / 2.0) ** 2 + (ys - (h - 1) / 2.0) ** 2) / (((w - 1) / 2.0) ** 2 + ((h - 1) / 2.0) ** 2)
    gain = (1.0 - rng.uniform(0.15, 0.45) * r2).astype(np.float32)[..., None]
    return np.clip(image.astype(np.float32) * gain + 0.5, 0, 255).astype(np.uint8)


def _noise(image, rng):
    noisy = image.astype(np.float32) + rng.normal(0.0, rng.uniform(2.0, 8.0), image.shape).astype(np.float32)
    return np.clip(noisy + 0.5, 0, 255).astype(np.uint8)


def _jpeg(image, rng):
    ok, data = cv2.imencode(".jpg", np.ascontiguousarray(image[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 91))])
    return cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1].copy() if ok else image


_APPLY = {
    "distortion": lambda im, rng: radial_distortion(im, float(rng.uniform(0.0, 0.06))),
    "resolution": _resolution,
    "blur": lambda im, rng: cv2.GaussianBlur(im, (0, 0), float(rng.uniform(0.5, 1.8))),
    "color": _color,
    "vignette": _vignette,
    "noise": _noise,
    "jpeg": _jpeg,
}


@dataclass(frozen=True)
class Augmentation:
    """Which ops (:data:`OPS`) run, each with ``probability``. Empty: the identity."""

    ops: tuple[str, ...] = ()
    probability: float = 0.5

    def __post_init__(self):
        unknown = [op for op in self.ops if op not in OPS]
        if unknown:
            raise ValueError(f"unknown augmentation {unknown[0]!r}: choose from {', '.join(OPS)} or all")
        if not 0.0 <= self.probability <= 1.0:
            raise ValueError(f"the augmentation probability must lie in [0, 1], got {self.probability}")

    @classmethod
    def parse(cls, text: str, probability: float = 0.5) -> "Augmentation":
        """``""`` or ``"none"``: none; ``"all"``: every op; else a comma-separated list."""
        text = (text or "").strip().lower()
        if text in ("", "none"):
            return cls((), probability)
        names = OPS if text == "all" else tuple(dict.fromkeys(t.strip() for t in text.split(",") if t.strip()))
        return cls(tuple(op for op in OPS if op in names) + tuple(op for op in names if op not in OPS), probability)

    def __bool__(self) -> bool:
        return bool(self.ops) and self.probability > 0.0

    def __call__(self, image: np.ndarray, rng: np.random.Generator, geometric: bool = True) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> the augmented copy (same size). One draw per op decides whether it
        runs, whatever the others do, so that adding an op leaves the others' draws alone.
        ``geometric=False`` skips the ops that move pixels (:data:`GEOMETRIC`)."""
        out = np.asarray(image)
        for op in OPS:
            run = rng.uniform() < self.probability
            sub = np.random.default_rng(rng.integers(2**63))
            if op in self.ops and run and (geometric or op not in GEOMETRIC):
                out = _APPLY[op](out, sub)
        return np.ascontiguousarray(out, dtype=np.uint8)
