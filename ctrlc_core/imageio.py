"""The one way in for images: files and arrays -> RGB uint8, with clear one-line errors.

Every caller (calibration, the dataset, records, the benchmark builder, the apps) reads images
through :func:`load_image` or :func:`as_loaded_image`:

* missing files, folders, empty files and non-images raise :class:`ImageError`;
* truncated JPEG / PNG files are refused before decoding (OpenCV decodes them partially, the rest
  grey, and says so only on its C++ stderr), see :func:`truncation_problem`;
* images with fewer than ``min_side`` pixels per side, or more than ``MAX_PIXELS`` pixels
  (decompression bombs), are refused from the header, before decoding;
* images larger than ``max_side`` are returned as a downscaled working copy (JPEGs decoded at
  1/2, 1/4 or 1/8 size by libjpeg, other formats decoded once by Pillow and box-reduced), while
  :class:`LoadedImage` keeps the ORIGINAL size, which normalization needs;
* EXIF orientation is applied, as ``cv2.imread`` does (the official pipeline and training).
"""

from __future__ import annotations

import contextlib
import glob
import math
import warnings
from dataclasses import dataclass
from os import PathLike
from pathlib import Path

import cv2
import numpy as np

MAX_SIDE_PX = 2048  # images with a longer side are processed on a downscaled working copy
MIN_SIDE_PX = 32  # smaller images carry no usable line geometry: clear error
MAX_PIXELS = 400_000_000  # larger images (e.g. decompression bombs) are refused before decoding

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")
JPEG_MAGIC = b"\xff\xd8"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class ImageError(ValueError):
    """An image that cannot be used. The message is one line and starts with the path."""


@dataclass
class LoadedImage:
    """A decoded image. ``rgb`` (h, w, 3) uint8 is the working copy (downscaled when the original
    is larger than ``max_side``); ``width`` x ``height`` is the ORIGINAL size in pixels."""

    rgb: np.ndarray
    width: int
    height: int
    path: str | None = None

    @property
    def factor(self) -> tuple[float, float]:
        """(fx, fy): original pixels per working pixel."""
        return self.width / self.rgb.shape[1], self.height / self.rgb.shape[0]


# ---------------------------------------------------------------------------------------------
# Container checks
# ---------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _pillow_open(path: Path):
    """``PIL.Image.open`` without Pillow's decompression-bomb limit and warnings (the size is
    checked against ``MAX_PIXELS`` here)."""
    from PIL import Image

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        old = Image.MAX_IMAGE_PIXELS
        Image.MAX_IMAGE_PIXELS = None
        try:
            with Image.open(path) as im:
                yield im
        finally:
            Image.MAX_IMAGE_PIXELS = old


def pillow_loads(path: str | Path) -> bool:
    """Whether Pillow decodes the whole file without error."""
    try:
        with _pillow_open(Path(path)) as im:
            im.load()
        return True
    except Exception:
        return False


def _head_tail(path: Path) -> tuple[bytes, bytes]:
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(16)
        fh.seek(max(0, size - 4096))
        return head, fh.read()


def truncation_problem(path: str | Path, head: bytes | None = None, tail: bytes | None = None) -> str | None:
    """Why a JPEG or PNG file is incomplete, or None (also for other formats).

    A JPEG must end with its end-of-image marker and a PNG with its IEND chunk; files with
    trailing data after them (some cameras append some) are accepted when Pillow decodes them.
    ``head`` (first 16 bytes) and ``tail`` (last few KB) can be passed when already read.
    """
    path = Path(path)
    if head is None or tail is None:
        head, tail = _head_tail(path)
    if head.startswith(JPEG_MAGIC):
        if not tail.rstrip(b"\x00\r\n\t ").endswith(b"\xff\xd9") and not pillow_loads(path):
            return "truncated or corrupt JPEG (no end-of-image marker)"
    elif head.startswith(PNG_MAGIC):
        if b"IEND" not in tail[-16:] and not pillow_loads(path):
            return "truncated or corrupt PNG (no IEND chunk)"
    return None


def image_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) from the file header without decoding, as the image reads (an EXIF
    orientation that turns it by 90 degrees swaps them), or None if unknown."""
    try:
        with _pillow_open(Path(path)) as im:
            w, h = im.size
            turned = im.getexif().get(0x0112, 1) in (5, 6, 7, 8)  # Orientation: transposed / rotated 90
            return (h, w) if turned else (w, h)
    except Exception:
        return None


# ---------------------------------------------------------------------------------------------
# Decoding
# ---------------------------------------------------------------------------------------------


def check_size(width: int, height: int, name, min_side: int = MIN_SIDE_PX) -> None:
    """Raise :class:`ImageError` when a side is shorter than ``min_side`` pixels."""
    if min(width, height) < min_side:
        raise ImageError(f"{name}: image too small ({width}x{height} px; need at least {min_side} px per side)")


def downscale(rgb: np.ndarray, max_side: int | None) -> np.ndarray:
    """(h, w, C) image -> a copy whose long side is at most ``max_side`` (INTER_AREA), or itself."""
    h, w = rgb.shape[:2]
    if max_side and max(h, w) > max_side:
        s = max_side / max(h, w)
        rgb = cv2.resize(rgb, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(rgb)


def _load_reduced_with_pillow(path: Path, max_side: int, orient: bool = True) -> np.ndarray | None:
    """A large non-JPEG image decoded by Pillow (one full-size buffer, where OpenCV's PNG
    decoder holds two) and box-reduced by an integer factor to a long side >= ``max_side``;
    EXIF orientation applied as ``cv2.imread`` does (unless ``orient`` is False). RGB uint8, or
    None if Pillow cannot."""
    try:
        from PIL import ImageOps

        with _pillow_open(path) as im:
            if orient and im.getexif().get(0x0112, 1) != 1:  # EXIF orientation (a copy only then)
                im = ImageOps.exif_transpose(im)
            if im.mode != "RGB":
                im = im.convert("RGB")
            factor = max(1, max(im.size) // max_side)
            if factor > 1:
                im = im.reduce(factor)
            return np.asarray(im, dtype=np.uint8).copy()
    except Exception:
        return None


_REDUCED_FLAGS = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
                  8: cv2.IMREAD_REDUCED_COLOR_8}


def load_image(path: str | PathLike, max_side: int | None = MAX_SIDE_PX, min_side: int = MIN_SIDE_PX,
               orient: bool = True) -> LoadedImage:
    """Read an image file as RGB uint8 (module docstring for the checks).

    ``max_side``: the working copy's long side at most (about) this many pixels; None keeps the
    full size. ``orient=False`` keeps the pixel grid as stored, ignoring the EXIF orientation (as
    COLMAP reads images). Raises :class:`ImageError` with a one-line message that starts with the path.
    """
    p = Path(path)
    if not p.exists():
        raise ImageError(f"{p}: file not found")
    if not p.is_file():
        raise ImageError(f"{p}: not a file")
    if p.stat().st_size == 0:
        raise ImageError(f"{p}: empty file")
    head, tail = _head_tail(p)
    problem = truncation_problem(p, head, tail)
    if problem:
        raise ImageError(f"{p}: {problem}")
    wh = image_size(p)
    if wh is not None and wh[0] * wh[1] > MAX_PIXELS:
        raise ImageError(f"{p}: image too large ({wh[0]}x{wh[1]} px > {MAX_PIXELS // 1_000_000} Mpx)")
    is_jpeg = head.startswith(JPEG_MAGIC)
    big = wh is not None and bool(max_side) and max(wh) > 2 * max_side
    if big and not is_jpeg:
        rgb = _load_reduced_with_pillow(p, max_side, orient)  # OpenCV's PNG decoder needs ~2x the image
        if rgb is not None:
            w, h = wh if (rgb.shape[1] > rgb.shape[0]) == (wh[0] > wh[1]) else (wh[1], wh[0])
            check_size(int(w), int(h), p, min_side)
            return LoadedImage(downscale(rgb, max_side), int(w), int(h), str(p))
    flag = cv2.IMREAD_COLOR
    if big and is_jpeg:
        flag = _REDUCED_FLAGS[max(r for r in (1, 2, 4, 8) if max(wh) / r >= max_side)]
    if not orient:
        flag |= cv2.IMREAD_IGNORE_ORIENTATION
    data = np.fromfile(p, dtype=np.uint8)
    bgr = cv2.imdecode(data, flag)  # EXIF orientation applied, as cv2.imread (official, training)
    del data
    if bgr is None:
        raise ImageError(f"{p}: not a readable image")
    if bgr.ndim == 2:
        bgr = cv2.cvtColor(bgr, cv2.COLOR_GRAY2BGR)
    if wh is None or flag & ~cv2.IMREAD_IGNORE_ORIENTATION == cv2.IMREAD_COLOR:
        wh = (bgr.shape[1], bgr.shape[0])
    elif (bgr.shape[1] > bgr.shape[0]) != (wh[0] > wh[1]):  # rotated by its EXIF orientation
        wh = (wh[1], wh[0])
    width, height = int(wh[0]), int(wh[1])
    check_size(width, height, p, min_side)
    bgr = downscale(bgr, max_side)  # before the colour conversion: no second full-size copy
    return LoadedImage(np.ascontiguousarray(bgr[..., ::-1]), width, height, str(p))


def read_rgb(path: str | PathLike, min_side: int = MIN_SIDE_PX) -> np.ndarray:
    """An image file at full size -> (H, W, 3) uint8 RGB; raises :class:`ImageError`."""
    return load_image(path, max_side=None, min_side=min_side).rgb


# ---------------------------------------------------------------------------------------------
# Arrays
# ---------------------------------------------------------------------------------------------


def to_rgb_u8(image: np.ndarray) -> np.ndarray:
    """Any image array -> (H, W, 3) uint8 RGB.

    Accepts (H, W), (H, W, 1), (H, W, 3) RGB and (H, W, 4) RGBA; uint8, uint16 (scaled by 1/257),
    bool, other integer types and floats (assumed in [0, 1] when max <= 1, else [0, 255]).
    Raises :class:`ImageError` for other shapes.
    """
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if not (img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 3)):
        what = "channels" if img.ndim == 3 else "image"
        raise ImageError(f"expected an (H, W) or (H, W, 1|3|4) image, got shape {img.shape} (unsupported {what})")
    if img.dtype == np.uint16:
        img = (img.astype(np.float32) / 257.0).round().astype(np.uint8)
    elif np.issubdtype(img.dtype, np.floating):
        f = np.nan_to_num(img.astype(np.float32))
        f = f * 255.0 if f.size and f.max() <= 1.0 else f
        img = np.clip(f, 0, 255).round().astype(np.uint8)
    elif img.dtype == np.bool_:
        img = img.astype(np.uint8) * 255
    elif img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.ascontiguousarray(img)


def as_loaded_image(image, max_side: int | None = MAX_SIDE_PX, min_side: int = MIN_SIDE_PX) -> LoadedImage:
    """A path, an image array (any :func:`to_rgb_u8` takes) or a :class:`LoadedImage` ->
    :class:`LoadedImage`."""
    if isinstance(image, LoadedImage):
        return image
    if isinstance(image, (str, PathLike)):
        return load_image(image, max_side, min_side)
    rgb = to_rgb_u8(image)
    h, w = rgb.shape[:2]
    check_size(w, h, "image", min_side)
    return LoadedImage(downscale(rgb, max_side), w, h, None)


# ---------------------------------------------------------------------------------------------
# Many files
# ---------------------------------------------------------------------------------------------


def is_image_path(path: str | Path) -> bool:
    """Whether the name ends in one of ``IMAGE_SUFFIXES`` (case-insensitive)."""
    return Path(path).suffix.lower() in IMAGE_SUFFIXES


def expand_inputs(args: list[str]) -> list[tuple[str, str | None]]:
    """Files, folders and globs -> ``[(path, error or None)]`` in order. A folder gives its image
    files (sorted, not recursive); a glob that matches nothing, or an empty folder, gives an
    error entry; a missing file is kept (it fails with 'file not found' when loaded)."""
    out: list[tuple[str, str | None]] = []
    for a in args:
        p = Path(a)
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.is_file() and is_image_path(f))
            if not files:
                out.append((a, f"{a}: no image files in this folder"))
            out.extend((str(f), None) for f in files)
        elif not p.exists() and glob.has_magic(a):
            matches = sorted(glob.glob(a))
            if not matches:
                out.append((a, f"{a}: no files match"))
            out.extend((m, None) for m in matches if not Path(m).is_dir())
        else:
            out.append((a, None))
    return out


__all__ = [
    "IMAGE_SUFFIXES", "expand_inputs", "is_image_path",
    "ImageError", "LoadedImage", "MAX_PIXELS", "MAX_SIDE_PX", "MIN_SIDE_PX", "as_loaded_image", "check_size",
    "downscale", "image_size", "load_image", "pillow_loads", "read_rgb", "to_rgb_u8", "truncation_problem",
]


# ---------------------------------------------------------------------------------------------
# EXIF focal length
# ---------------------------------------------------------------------------------------------

_EXIF_IFD = 0x8769
_FOCAL_LENGTH, _FOCAL_35MM = 0x920A, 0xA405
_PLANE_X_RES, _PLANE_Y_RES, _PLANE_UNIT = 0xA20E, 0xA20F, 0xA210
_PIXEL_X, _PIXEL_Y = 0xA002, 0xA003
_UNIT_MM = {2: 25.4, 3: 10.0, 4: 1.0, 5: 1e-3}  # FocalPlaneResolutionUnit: inch, cm, mm, µm
FILM_DIAGONAL_MM = float(np.hypot(36.0, 24.0))  # the 35 mm frame the equivalent focal length refers to


def _positive_tag(tags: dict, key: int) -> float | None:
    """An EXIF tag's value as a positive finite number, or None (absent, zero, unreadable)."""
    try:
        v = float(tags.get(key))
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return v if np.isfinite(v) and v > 0 else None


def focal_px_from_exif_tags(tags: dict, width: int, height: int) -> tuple[float | None, str]:
    """The focal length in pixels of a ``width`` x ``height`` image (as displayed: after the
    EXIF orientation) from its EXIF tags (tag number -> value) -> (focal_px or None, how).

    1. ``FocalLengthIn35mmFilm``: the focal of a 36x24 mm frame with the same field of view,
       matched along the DIAGONAL (the usual crop-factor convention): f_px = f35 · hypot(W, H) /
       hypot(36, 24).
    2. Else ``FocalLength`` (mm) with ``FocalPlaneXResolution`` / ``FocalPlaneYResolution`` (pixels
       per ``FocalPlaneResolutionUnit`` on the sensor, at ``PixelXDimension`` x ``PixelYDimension``
       when given): f_px = f_mm · pixels per mm, scaled by the image's long side over the recorded
       one (a resized copy). Rotation-safe: both use the long side or the diagonal.
    """
    def num(key):
        return _positive_tag(tags, key)

    f35 = num(_FOCAL_35MM)
    if f35 is not None:
        return f35 * float(np.hypot(width, height)) / FILM_DIAGONAL_MM, f"EXIF FocalLengthIn35mmFilm {f35:g} mm (diagonal)"
    f_mm, unit = num(_FOCAL_LENGTH), _UNIT_MM.get(int(num(_PLANE_UNIT) or 2))
    res = [r for r in (num(_PLANE_X_RES), num(_PLANE_Y_RES)) if r is not None]
    if f_mm is not None and res and unit is not None:
        px_per_mm = res[0] / unit
        recorded = max(num(_PIXEL_X) or 0.0, num(_PIXEL_Y) or 0.0)
        scale = max(width, height) / recorded if recorded > 0 else 1.0
        return f_mm * px_per_mm * scale, f"EXIF FocalLength {f_mm:g} mm at {px_per_mm:g} px/mm on the focal plane"
    if f_mm is not None:
        return None, f"EXIF FocalLength {f_mm:g} mm but neither a 35 mm equivalent nor the focal-plane resolution"
    return None, "no focal length in EXIF"


def exif_orientation(path: str | PathLike) -> int | None:
    """The EXIF orientation tag (1-8) of an image file, or None (no tag, or unreadable)."""
    try:
        with _pillow_open(Path(path)) as im:
            value = im.getexif().get(0x0112)
    except Exception:
        return None
    return int(value) if value else None


def _exif_tags(path: str | PathLike) -> dict | str:
    """The EXIF tags of an image file (tag number -> value, the Exif IFD merged in), or why not."""
    try:
        with _pillow_open(Path(path)) as im:
            exif = im.getexif()
            tags = dict(exif)
            tags.update(exif.get_ifd(_EXIF_IFD))
    except Exception as err:  # any unreadable container: no EXIF focal
        return f"EXIF not readable ({type(err).__name__})"
    return tags


_ZOOM = 0xA404  # DigitalZoomRatio
MAX_EXIF_ASPECT = 2.4  # wider images (a phone's panorama) keep the lens's focal in their EXIF, not the frame's


def exif_focal_problem(tags: dict, width: int, height: int) -> str | None:
    """Why an EXIF focal would not describe this ``width`` x ``height`` image, or None: a recorded
    frame (``PixelXDimension`` x ``PixelYDimension``) of another aspect ratio than the image's
    (more than 1%, either orientation: a crop; a resized copy keeps its aspect), a digital zoom
    above 1.01 (some cameras keep the lens's focal), or an aspect ratio above
    ``MAX_EXIF_ASPECT`` (a stitched panorama). A crop that keeps the aspect ratio and the EXIF is
    not detectable."""
    def num(key):
        return _positive_tag(tags, key) or 0.0

    aspect = max(width, height) / min(width, height)
    rec = sorted((num(_PIXEL_X), num(_PIXEL_Y)))
    if rec[0] > 0 and abs(math.log((rec[1] / rec[0]) / aspect)) > 0.01:
        return f"recorded for a {rec[1]:.0f}x{rec[0]:.0f} frame of another aspect ratio (a crop?)"
    if num(_ZOOM) > 1.01:
        return f"digital zoom {num(_ZOOM):g} recorded"
    if aspect > MAX_EXIF_ASPECT:
        return f"aspect ratio {aspect:.2f}:1 (a panorama?)"
    return None


@dataclass(frozen=True)
class ExifFocal:
    """The EXIF focal of one file: ``focal_px`` (None: none, or not used), ``how`` (where it came
    from, or why there is none), ``refused`` (the file has one that does not describe the image:
    ``exif_focal_problem``)."""

    focal_px: float | None
    how: str
    refused: bool = False


def exif_focal(path: str | PathLike, width: int, height: int) -> ExifFocal:
    """``focal_px_from_exif_tags`` on the EXIF of an image file (Pillow), unless
    ``exif_focal_problem`` finds it does not describe the ``width`` x ``height`` image."""
    tags = _exif_tags(path)
    if isinstance(tags, str):
        return ExifFocal(None, tags)
    f, how = focal_px_from_exif_tags(tags, width, height)
    problem = exif_focal_problem(tags, width, height) if f is not None else None
    return ExifFocal(None, f"{how}, but {problem}: not used", True) if problem else ExifFocal(f, how)


def exif_focal_px(path: str | PathLike, width: int, height: int) -> tuple[float | None, str]:
    """``exif_focal`` as (focal_px or None, how); (None, why) when the file has none, cannot be
    read, or has one that does not describe the image."""
    e = exif_focal(path, width, height)
    return e.focal_px, e.how
