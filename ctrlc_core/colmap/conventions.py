"""COLMAP's conventions for gravity and quarter turns, and ours mapped onto them. Pure numpy.

COLMAP (``colmap/geometry/pose_prior.h``, ``sensor/bitmap.cc``):

* The camera frame is x right, y down, z forward, in the pixel grid AS STORED in the file: COLMAP
  reads images without applying their EXIF orientation (``oiio:reorient = 0``).
* ``PosePrior.gravity`` is the direction of gravity (down), a unit vector in that camera frame.
  An upright camera has gravity (0, 1, 0). COLMAP's import writes it from the EXIF orientation
  tag (``GravityFromExifOrientation``: 1 -> (0, 1, 0), 3 -> (0, -1, 0), 6 -> (1, 0, 0),
  8 -> (-1, 0, 0); the mirrored tags have none). No covariance goes with it.
* ``ComputeRot90FromGravity(g)`` is the number k of 90° counter-clockwise turns of the image
  (``Bitmap.Rot90(k)``, ``np.rot90(image, k)``) after which gravity points down the image; its
  feature extraction turns an image that way when it imports it with a gravity from its EXIF
  tag (not the images already in a database).
* A camera's ``has_prior_focal_length`` marks ``focal_length`` as trusted (calibrated two-view
  geometry, no focal search at registration); focal lengths are in pixels.

Ours (``camera.py``): the same camera frame (x right, y down, z forward) on the image as it is
shown, i.e. after its EXIF orientation, as ``cv2.imread`` and the official code read it. ``up``
is the unit up vector there, so gravity is ``-up``. Where the two pixel grids differ (an EXIF
orientation, or an image turned upright before estimation), :func:`rotate_direction` carries a
direction across the quarter turns. ``tests/test_colmap.py`` checks these against pycolmap's own
``compute_rot90_from_gravity`` and against the gravity COLMAP's import writes from EXIF tags.
"""

from __future__ import annotations

import numpy as np

EXIF_ORIENTATION_GRAVITY = {1: (0.0, 1.0, 0.0), 3: (0.0, -1.0, 0.0), 6: (1.0, 0.0, 0.0), 8: (-1.0, 0.0, 0.0)}  # COLMAP's
# where the displayed image's down points in the stored grid, for every tag (the mirrored ones too:
# a mirror about the vertical keeps an image upright, so a quarter-turn count still makes it so)
EXIF_ORIENTATION_DOWN = {1: (0, 1), 2: (0, 1), 3: (0, -1), 4: (0, -1), 5: (1, 0), 6: (1, 0), 7: (-1, 0), 8: (-1, 0)}


def gravity_from_up(up: np.ndarray) -> np.ndarray:
    """(..., 3) up vectors in the camera frame -> (..., 3) unit gravity (down) in the same frame."""
    up = np.asarray(up, dtype=np.float64)
    return -up / np.linalg.norm(up, axis=-1, keepdims=True)


def rotate_direction(direction: np.ndarray, k: int) -> np.ndarray:
    """A camera-frame direction (..., 3) of an image -> the same direction in the frame of that
    image turned k times by 90° counter-clockwise (``np.rot90(image, k)``, COLMAP's
    ``Bitmap::Rot90(k)``). One turn maps (x, y, z) to (y, -x, z); k may be negative."""
    d = np.array(direction, dtype=np.float64)
    x, y = d[..., 0].copy(), d[..., 1].copy()
    k = int(k) % 4
    if k == 1:
        d[..., 0], d[..., 1] = y, -x
    elif k == 2:
        d[..., 0], d[..., 1] = -x, -y
    elif k == 3:
        d[..., 0], d[..., 1] = -y, x
    return d


def rot90_from_gravity(gravity: np.ndarray) -> int:
    """COLMAP's ``ComputeRot90FromGravity``: the k in {0, 1, 2, 3} of counter-clockwise quarter
    turns after which ``gravity`` (3,) points (closest to) down the image."""
    angle = np.arctan2(gravity[1], gravity[0])
    return int(np.round((angle - np.pi / 2) / (np.pi / 2))) % 4


def gravity_from_exif_orientation(orientation: int) -> np.ndarray | None:
    """COLMAP's ``GravityFromExifOrientation``: gravity (3,) in the stored pixel grid of an image
    whose EXIF orientation tag is ``orientation``, or None for the mirrored tags (2, 4, 5, 7) and
    unknown values (COLMAP writes none then)."""
    g = EXIF_ORIENTATION_GRAVITY.get(int(orientation))
    return None if g is None else np.array(g)


def upright_rot90_from_exif_orientation(orientation: int) -> int | None:
    """The counter-clockwise quarter turns of the stored grid after which the image shown by
    ``orientation`` (1-8) stands upright (mirrored for 2, 4, 5, 7), or None for unknown values."""
    down = EXIF_ORIENTATION_DOWN.get(int(orientation))
    return None if down is None else rot90_from_gravity(np.array([down[0], down[1], 0.0]))


def roll_deg_of_gravity(gravity: np.ndarray) -> float:
    """The roll (degrees, official sign: positive raises the horizon's right end) of a camera with
    this gravity (3,): the angle of gravity's image-plane part from straight down, in (-180, 180].
    Near ±90°: a portrait shot held sideways (or a landscape one turned)."""
    return float(np.degrees(np.arctan2(gravity[0], gravity[1])))


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(...,) angles in degrees between direction arrays (..., 3)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c = (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1))
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
