"""Image sources for interactive viewers: an image and its ground truth for the camera asked for.

A source either holds a FIXED image (an image file, a York Urban record) whose camera is whatever
it is, or REGENERATES its image for any camera (a synthetic scene re-rendered, a panorama
re-cropped), so that the ground truth is exactly the camera asked for. Both kinds answer
``view(pitch, roll, vfov, yaw) -> View``; ``regenerates`` says which kind it is and ``initial``
is the source's own camera (its ground truth, or None for an image without one).

The loaders take their records from ``records.py`` and raise its one-line ``ValueError``
subclasses (``imageio.ImageError`` for images, ``records.PanoramaError``,
``formats.DatasetFormatError`` for record files).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import camera
from ..imageio import load_image
from .records import camera_of, load_panorama, york_urban_record
from .panorama import EquirectPanorama
from .splits import sample_camera
from .synthetic import render_scene

VIEW_WIDTH, VIEW_HEIGHT = 640, 480  # the size of regenerated views
PANORAMA_INITIAL_VFOV = np.radians(60.0)
PANORAMA_ASPECT_TOLERANCE = 0.05  # equirectangular panoramas are 2:1 within this relative tolerance


@dataclass(frozen=True)
class View:
    """image (h, w, 3) uint8 RGB (a working copy, possibly downscaled); width x height: the size in
    pixels that the geometry refers to (the original image); gt: the true camera or None."""

    image: np.ndarray
    width: int
    height: int
    gt: camera.CameraGeometry | None


@dataclass
class FixedImageSource:
    """An image whose camera does not change: ``view`` ignores the camera it is given."""

    name: str
    image: np.ndarray
    width: int
    height: int
    gt: camera.CameraGeometry | None = None
    note: str = ""
    regenerates = False

    @property
    def initial(self) -> camera.CameraGeometry | None:
        return self.gt

    def view(self, pitch: float, roll: float, vfov: float, yaw: float = 0.0) -> View:
        return View(self.image, self.width, self.height, self.gt)


@dataclass
class SyntheticSource:
    """A procedural street (``synthetic.render_scene``) re-rendered at every camera; the same
    seed keeps the same city. ``initial`` is the camera the seed draws."""

    seed: int = 0
    width: int = VIEW_WIDTH
    height: int = VIEW_HEIGHT
    note: str = ""
    regenerates = True
    initial: camera.CameraGeometry = field(init=False)

    def __post_init__(self):
        pitch, roll, yaw, vfov = sample_camera(np.random.default_rng(self.seed))  # as render_scene draws it
        self.initial = camera.CameraGeometry(self.width, self.height, pitch, roll, vfov, yaw)

    @property
    def name(self) -> str:
        return f"synthetic scene, seed {self.seed}"

    def view(self, pitch: float, roll: float, vfov: float, yaw: float = 0.0) -> View:
        geo = camera.CameraGeometry(self.width, self.height, float(pitch), float(roll), float(vfov), float(yaw))
        scene = render_scene(seed=self.seed, width=self.width, height=self.height, pitch=geo.pitch, roll=geo.roll,
                             vfov=geo.vfov, yaw=geo.yaw, edges=False)
        return View(scene.image, self.width, self.height, geo)


@dataclass
class PanoramaSource:
    """Perspective crops of a gravity-aligned equirectangular panorama (``panorama.EquirectPanorama``)
    at every camera; ``initial`` looks at the horizon straight ahead with a 60° vertical FoV."""

    name: str
    pano: EquirectPanorama
    width: int = VIEW_WIDTH
    height: int = VIEW_HEIGHT
    note: str = ""
    regenerates = True

    @property
    def initial(self) -> camera.CameraGeometry:
        return camera.CameraGeometry(self.width, self.height, 0.0, 0.0, float(PANORAMA_INITIAL_VFOV), 0.0)

    def view(self, pitch: float, roll: float, vfov: float, yaw: float = 0.0) -> View:
        image, geo = self.pano.view(self.width, self.height, float(vfov), float(pitch), float(roll), float(yaw))
        return View(image, self.width, self.height, camera.CameraGeometry(geo.width, geo.height, geo.pitch, geo.roll, geo.vfov, float(yaw)))


# ---------------------------------------------------------------------------------------------
# Loaders (one-line ValueErrors)
# ---------------------------------------------------------------------------------------------


def image_file_source(path: str | Path) -> FixedImageSource:
    """An image file without ground truth (``imageio.load_image``: a working copy of at most
    2048 px, the original size kept)."""
    loaded = load_image(path)
    return FixedImageSource(f"image {Path(path).name}", loaded.rgb, loaded.width, loaded.height)


def york_urban_source(gt_csv: str | Path, index: int) -> FixedImageSource:
    """Record ``index`` (0-based position in the file) of a York Urban ``gt.csv`` (or database
    root), with its ground truth: pitch and roll from the true up vector (relative to the optical
    axis), the vertical FoV from the true focal length.

    York Urban's principal point is not the image centre, while this project's camera (and
    CTRL-C's) puts it there. The GT camera is drawn with the centre, as evaluation scores pitch,
    roll and FoV (``records.camera_of``); ``note`` says how far its horizon lies from the exact
    one (true K).
    """
    rec = york_urban_record(gt_csv, index)
    loaded = load_image(rec.image_path)
    width, height = rec.width, rec.height
    gt = camera_of(rec)
    exact = camera.horizon_border_points_px(rec.horizon, width, height)
    shift = float(np.abs(exact - gt.horizon_px)[:, 1].max())
    cx, cy = camera.normalized_to_pixels(rec.K_n[:2, 2], width, height)
    note = (f"York Urban principal point ({cx:.1f}, {cy:.1f}) px, drawn at the centre ({width / 2:g}, {height / 2:g}) "
            f"as CTRL-C models it: the GT horizon shown is within {shift:.1f} px of the exact one")
    return FixedImageSource(f"York Urban {rec.name} (record {index})", loaded.rgb, loaded.width, loaded.height, gt, note)


def panorama_source(path: str | Path, width: int = VIEW_WIDTH, height: int = VIEW_HEIGHT) -> PanoramaSource:
    """A gravity-aligned equirectangular panorama file (2:1 within ``PANORAMA_ASPECT_TOLERANCE``)."""
    return PanoramaSource(f"panorama {Path(path).name}", load_panorama(path, PANORAMA_ASPECT_TOLERANCE), width, height)
