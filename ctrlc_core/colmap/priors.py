"""Per-image gravity and focal priors from one image each, in COLMAP's conventions. No pycolmap.

:func:`estimate_image_prior` turns one image of a COLMAP database into an :class:`ImagePrior`:
the image is read as COLMAP reads it (the stored pixel grid), turned upright by the quarter turns
its orientation metadata gives (COLMAP's gravity prior from the EXIF tag, else the file's tag),
calibrated there, and the gravity is carried back to the stored grid (``conventions.py``).
:func:`camera_focal_priors` makes one focal per COLMAP camera from its images' focals.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..calibration import with_known_focal
from ..imageio import LoadedImage, exif_orientation, load_image
from ..jsonable import json_ready
from . import conventions as cv

SIDEWAYS_ROLL_DEG = 45.0  # |roll| in the stored grid above this: the image is held sideways (or upside down)
ORIENTATION_SOURCES = ("database", "exif", "none")


@dataclass
class ImagePrior:
    """The priors of one database image.

    gravity: (3,) unit gravity (down) in COLMAP's camera frame of the stored pixel grid, or None
    (the image failed: ``error``). focal_px: in the pixels of the image's COLMAP camera.
    focal_source: ``"exif"``, ``"estimated"`` or ``"database"`` (the camera's prior, kept).
    rot90: counter-clockwise quarter turns applied before estimating (``np.rot90``), from
    ``orientation_source``: ``"database"`` (its gravity prior), ``"exif"`` (the file's tag) or
    ``"none"`` (assumed upright, ``camera.py``). confidence in [0, 1] (``Calibration``), status
    and method as ``ctrlc calibrate`` reports them.
    """

    image_id: int
    name: str
    camera_id: int
    gravity: np.ndarray | None = None
    focal_px: float | None = None
    focal_source: str = "estimated"
    rot90: int = 0
    orientation_source: str = "none"
    confidence: float | None = None
    status: str | None = None
    method: str | None = None
    pitch_deg: float | None = None
    error: str | None = None
    exif_tag: int | None = None  # the file's EXIF orientation tag
    calibration: object = field(default=None, repr=False)  # the estimate in the upright grid (for refocus)
    scale: float = field(default=1.0, repr=False)  # camera pixels per file pixel

    @property
    def ok(self) -> bool:
        return self.error is None and self.gravity is not None

    @property
    def roll_deg(self) -> float | None:
        """Roll in COLMAP's stored grid (``conventions.roll_deg_of_gravity``)."""
        return None if self.gravity is None else cv.roll_deg_of_gravity(self.gravity)

    @property
    def sideways(self) -> bool:
        """|roll| in the stored grid over ``SIDEWAYS_ROLL_DEG``: COLMAP's extraction turns it upright."""
        return self.gravity is not None and abs(self.roll_deg) > SIDEWAYS_ROLL_DEG

    @property
    def colmap_rot90(self) -> int | None:
        """The quarter turns COLMAP's feature extraction applies for this gravity."""
        return None if self.gravity is None else cv.rot90_from_gravity(self.gravity)

    def to_json_dict(self) -> dict:
        return json_ready({
            "image_id": self.image_id, "name": self.name, "camera_id": self.camera_id, "gravity": self.gravity,
            "roll_deg": self.roll_deg, "pitch_deg": self.pitch_deg, "focal_px": self.focal_px,
            "focal_source": self.focal_source, "confidence": self.confidence, "status": self.status,
            "method": self.method, "rot90": self.rot90, "orientation_source": self.orientation_source,
            "sideways": self.sideways, "colmap_rot90": self.colmap_rot90, "error": self.error,
        })


def orientation_rot90(existing_gravity: np.ndarray | None, exif_orientation: int | None) -> tuple[int, str]:
    """The quarter turns that make the stored grid upright -> (k, source): from a gravity prior
    already in the database (COLMAP writes one from the EXIF tag), else the file's EXIF tag, else
    (0, "none")."""
    if existing_gravity is not None and np.all(np.isfinite(existing_gravity)):
        return cv.rot90_from_gravity(existing_gravity), "database"
    k = cv.upright_rot90_from_exif_orientation(exif_orientation) if exif_orientation else None
    if k is not None:
        return k, "exif"
    return 0, "none"


def estimate_image_prior(path, calibrator, image_id: int, name: str, camera_id: int,
                         camera_size: tuple[int, int] | None = None, existing_gravity: np.ndarray | None = None,
                         known_focal_px: float | None = None, use_orientation: bool = True) -> ImagePrior:
    """Calibrate one image file for its COLMAP priors.

    ``calibrator``: any of ``calibrate.build_calibrator``'s (``calibrate(LoadedImage)``; built with
    ``KnownFocal(exif=True)`` it takes the EXIF focal where the file has one). ``camera_size``:
    the (width, height) of the image's COLMAP camera: focals are scaled to it when the file's
    size differs. ``existing_gravity``: the image's gravity prior in the database, if any (used
    only to turn the image upright, see :func:`orientation_rot90`). ``known_focal_px``: the
    camera's prior focal (camera pixels), kept: only the rotation is estimated.
    ``use_orientation=False`` estimates on the stored grid as it is (no quarter turn).
    Errors (unreadable image, failed estimate) come back in ``error``, one line.
    """
    prior = ImagePrior(image_id, name, camera_id)
    try:
        prior.exif_tag = exif_orientation(path)
        k, source = orientation_rot90(existing_gravity, prior.exif_tag) if use_orientation else (0, "none")
        prior.rot90, prior.orientation_source = k, source
        raw = load_image(path, calibrator.options.max_side, orient=False)
        w, h = (raw.height, raw.width) if k % 2 else (raw.width, raw.height)
        upright = LoadedImage(np.ascontiguousarray(np.rot90(raw.rgb, k)), w, h, raw.path)
        scale = 1.0
        if camera_size is not None:
            scale = float(camera_size[0]) / raw.width  # camera px per file px
            if abs(float(camera_size[1]) / raw.height - scale) > 0.01 * scale:
                raise ValueError(f"{path}: the file is {raw.width}x{raw.height} px but its COLMAP camera "
                                 f"{camera_size[0]}x{camera_size[1]}: not the same image")
        cal = calibrator.calibrate(upright)
        if known_focal_px is not None:
            cal = with_known_focal(cal, float(known_focal_px) / scale, "database")
    except Exception as err:  # one bad image must not stop the database
        prior.error = str(err) if str(err).startswith(str(path)) else f"{path}: {type(err).__name__}: {err}"
        return prior
    gravity = cv.rotate_direction(cv.gravity_from_up(cal.up), -k)
    if not (np.all(np.isfinite(gravity)) and np.isfinite(cal.focal_px) and cal.focal_px > 0):
        prior.error = f"{path}: the estimate is not finite"
        return prior
    prior.gravity = gravity
    prior.focal_px = float(cal.focal_px) * scale
    prior.focal_source = cal.focal_source
    prior.confidence = None if cal.confidence is None else float(cal.confidence)
    prior.status, prior.method, prior.pitch_deg = cal.status, cal.method, float(cal.pitch_deg)
    prior.calibration, prior.scale = cal, scale
    return prior


def refocused(prior: ImagePrior, focal_px: float, source: str) -> ImagePrior:
    """The same image's prior with its camera's focal (camera pixels; e.g. the median of a
    shared camera): the zenith VP and horizon estimated are kept, the gravity follows from them
    with this focal (``calibration.with_known_focal``), so that gravity and focal agree."""
    if not prior.ok or prior.calibration is None:
        return prior
    cal = with_known_focal(prior.calibration, float(focal_px) / prior.scale, source)
    gravity = cv.rotate_direction(cv.gravity_from_up(cal.up), -prior.rot90)
    if not np.all(np.isfinite(gravity)):
        return prior
    return replace(prior, gravity=gravity, focal_px=float(focal_px), focal_source=source, calibration=cal,
                   pitch_deg=float(cal.pitch_deg))


def camera_focal_priors(priors: list[ImagePrior]) -> dict[int, tuple[float, str, int]]:
    """One focal per COLMAP camera -> {camera_id: (focal_px, source, number of images)}: the
    median of its images' focals, those from EXIF (or the database) alone when any image has
    one. Images without an estimate are left out."""
    by_camera: dict[int, list[ImagePrior]] = {}
    for p in priors:
        if p.ok and p.focal_px is not None:
            by_camera.setdefault(p.camera_id, []).append(p)
    out = {}
    for camera_id, group in by_camera.items():
        for source in ("database", "exif", "estimated", "given"):
            chosen = [p.focal_px for p in group if p.focal_source == source]
            if chosen:
                out[camera_id] = (float(np.median(chosen)), source, len(chosen))
                break
    return out
