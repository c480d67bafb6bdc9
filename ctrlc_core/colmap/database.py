"""Read a COLMAP database and write priors into it, through pycolmap (the ``[colmap]`` extra).

* :func:`not_a_database`, :func:`write_blocked`, :func:`copy_database`: checks with sqlite3 alone
  (pycolmap's open changes a database: its schema, its journal) and a copy to read instead.
* :func:`read_images`: every image with its camera and its pose prior, as :class:`DatabaseImage`.
* :func:`import_images`: a new database from an image folder (``pycolmap.import_images``).
* :func:`write_priors`: focal priors into the cameras (``has_prior_focal_length``) and gravity
  into the images' pose priors (a new one, or the existing one's gravity set: its position is
  kept), in ONE ``pycolmap.DatabaseTransaction``. Existing priors stay unless told to overwrite.
"""

from __future__ import annotations

import shutil
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CAMERA_MODES = ("auto", "per-image", "per-folder", "single")


def require_pycolmap():
    """pycolmap (its log cut to errors: COLMAP logs every image at INFO), or ImportError with a
    one-line message saying how to install it."""
    try:
        import pycolmap
    except ImportError as err:
        raise ImportError("pycolmap is not installed: pip install -e '.[colmap]' (the project's colmap extra)") from err
    pycolmap.logging.minloglevel = max(int(pycolmap.logging.minloglevel), 2)
    return pycolmap


def not_a_database(path: str | Path) -> str | None:
    """Why ``path`` is not a COLMAP database, read with sqlite3 in read-only mode (pycolmap's open
    would add its tables to any SQLite file and switch it to WAL), or None."""
    path = Path(path)
    if not path.is_file():
        return "not a file"
    try:
        con = sqlite3.connect(path.resolve().as_uri() + "?mode=ro&immutable=1", uri=True, timeout=5)  # no -wal / -shm made
        try:
            tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        finally:
            con.close()
    except sqlite3.Error as err:
        return f"not a readable SQLite database ({err})"
    missing = sorted({"cameras", "images"} - tables)
    return f"not a COLMAP database (no {', '.join(missing)} table)" if missing else None


def write_blocked(path: str | Path) -> str | None:
    """Why ``path`` cannot be written now (another process holds it), or None."""
    try:
        con = sqlite3.connect(str(path), timeout=2)
        try:
            con.execute("BEGIN IMMEDIATE")
            con.execute("ROLLBACK")
        finally:
            con.close()
    except sqlite3.Error as err:
        return str(err)
    return None


def copy_database(path: str | Path, folder: str | Path) -> Path:
    """A copy of a database (and its -wal / -shm files) in ``folder``, for a run that must not touch it."""
    path = Path(path)
    target = Path(folder) / path.name
    for suffix in ("", "-wal", "-shm"):
        if Path(f"{path}{suffix}").exists():
            shutil.copy2(f"{path}{suffix}", f"{target}{suffix}")
    return target


@dataclass
class DatabaseImage:
    """One image of a database: ids, its file name (relative to the image folder), its camera's
    size, focal (pixels) and ``has_prior_focal_length``, and its pose prior's gravity (3,) or None."""

    image_id: int
    name: str
    camera_id: int
    width: int
    height: int
    focal_px: float
    has_prior_focal: bool
    gravity: np.ndarray | None = None
    has_pose_prior: bool = False


@dataclass
class WriteSummary:
    """What :func:`write_priors` did: ids of the cameras and images written, and those kept."""

    focal_written: list[int] = field(default_factory=list)
    focal_kept: list[int] = field(default_factory=list)
    gravity_written: list[int] = field(default_factory=list)
    gravity_kept: list[int] = field(default_factory=list)


def _prior_by_image(db) -> dict[int, object]:
    pycolmap = require_pycolmap()
    out = {}
    for prior in db.read_all_pose_priors():
        data = prior.corr_data_id
        if data.sensor_id.type == pycolmap.SensorType.CAMERA:
            out[int(data.id)] = prior
    return out


def read_images(path: str | Path) -> list[DatabaseImage]:
    """Every image of an existing database, ordered by image id."""
    pycolmap = require_pycolmap()
    db = pycolmap.Database.open(str(path))
    try:
        priors = _prior_by_image(db)
        cameras = {int(c.camera_id): c for c in db.read_all_cameras()}
        out = []
        for im in sorted(db.read_all_images(), key=lambda i: i.image_id):
            cam = cameras[int(im.camera_id)]
            prior = priors.get(int(im.image_id))
            g = None if prior is None or not prior.has_gravity() else np.asarray(prior.gravity, dtype=np.float64)
            out.append(DatabaseImage(int(im.image_id), str(im.name), int(im.camera_id), int(cam.width), int(cam.height),
                                     float(cam.mean_focal_length()), bool(cam.has_prior_focal_length), g, prior is not None))
        return out
    finally:
        db.close()


def import_images(path: str | Path, image_dir: str | Path, camera_mode: str = "auto") -> None:
    """Create the database ``path`` holding every image under ``image_dir`` (COLMAP's reader: EXIF
    focal as the camera's prior where the file has one, gravity from the EXIF orientation tag),
    cameras shared as ``camera_mode`` says (:data:`CAMERA_MODES`)."""
    pycolmap = require_pycolmap()
    if camera_mode not in CAMERA_MODES:
        raise ValueError(f"camera_mode must be one of {CAMERA_MODES}, got {camera_mode!r}")
    mode = getattr(pycolmap.CameraMode, camera_mode.replace("-", "_").upper())
    pycolmap.Database.open(str(path)).close()  # creates the empty schema
    pycolmap.import_images(str(path), str(image_dir), camera_mode=mode)


def write_priors(path: str | Path, gravity: dict[int, np.ndarray], focal: dict[int, float],
                 overwrite_focal: bool = False, overwrite_gravity: bool = False, replace_gravity=()) -> WriteSummary:
    """Write priors into the existing database ``path`` in one transaction.

    ``gravity``: {image_id: (3,) unit gravity in COLMAP's camera frame}; ``focal``: {camera_id:
    focal in pixels}. A camera with ``has_prior_focal_length`` keeps its focal unless
    ``overwrite_focal``, an image whose pose prior has a gravity keeps it unless
    ``overwrite_gravity`` or its id is in ``replace_gravity``. Every value is checked before the first write (ValueError), so that a
    bad one writes nothing. (pycolmap's transaction commits when it ends, error or not: callers
    hold interrupts off meanwhile, ``apps.signals.interrupts_deferred``.)
    """
    pycolmap = require_pycolmap()
    for image_id, g in gravity.items():
        g = np.asarray(g, dtype=np.float64)
        if g.shape != (3,) or not np.all(np.isfinite(g)) or abs(np.linalg.norm(g) - 1.0) > 1e-6:
            raise ValueError(f"image {image_id}: gravity must be a finite unit 3-vector, got {g}")
    for camera_id, f in focal.items():
        if not (np.isfinite(f) and f > 0):
            raise ValueError(f"camera {camera_id}: focal must be a positive number of pixels, got {f}")
    summary = WriteSummary()
    db = pycolmap.Database.open(str(path))
    try:
        cameras = {int(c.camera_id): c for c in db.read_all_cameras()}
        images = {int(i.image_id): i for i in db.read_all_images()}
        missing = sorted(set(focal) - set(cameras)) + sorted(set(gravity) - set(images))
        if missing:
            raise ValueError(f"ids not in the database: {missing}")
        priors = _prior_by_image(db)
        replace_gravity = set(replace_gravity)
        with pycolmap.DatabaseTransaction(db):
            for camera_id, f in sorted(focal.items()):
                cam = cameras[camera_id]
                if cam.has_prior_focal_length and not overwrite_focal:
                    summary.focal_kept.append(camera_id)
                    continue
                params = np.array(cam.params, dtype=np.float64)
                params[list(cam.focal_length_idxs())] = float(f)  # every focal parameter of the model (fx, fy)
                cam.params = params
                cam.has_prior_focal_length = True
                db.update_camera(cam)
                summary.focal_written.append(camera_id)
            for image_id, g in sorted(gravity.items()):
                prior = priors.get(image_id)
                if prior is not None and prior.has_gravity() and not (overwrite_gravity or image_id in replace_gravity):
                    summary.gravity_kept.append(image_id)
                    continue
                if prior is None:
                    prior = pycolmap.PosePrior()
                    prior.corr_data_id = images[image_id].data_id
                    prior.gravity = np.asarray(g, dtype=np.float64)
                    db.write_pose_prior(prior)
                else:
                    prior.gravity = np.asarray(g, dtype=np.float64)
                    db.update_pose_prior(prior)
                summary.gravity_written.append(image_id)
    finally:
        db.close()
    return summary
