"""Camera conventions and the conversions between pitch, roll, FoV, focal, up vector,
zenith vanishing point (VP), horizon line and the horizon's border points.

The one convention of the project (it is the official CTRL-C one, so official checkpoints
and CSV files work unchanged):

* Normalized image coordinates: ``x_n = (x_px - W/2) * s`` and ``y_n = (y_px - H/2) * s`` with
  ``s = 2 / min(W, H)``. The principal point is the image centre; pixel (0, 0) is the top-left
  corner. For a non-square image the short side spans [-1, 1] and the long side spans
  ``[-max(W,H)/min(W,H), +max(W,H)/min(W,H)]``.
* Camera frame: looks down +z, x points right and y points down in the image.
* Focal length: ``f_px`` in pixels, ``f = f_px * s`` normalized. FoV is the VERTICAL field of
  view, ``vfov = 2 atan(H / (2 f_px))``, radians inside the code.
* Pitch and roll (radians), official order: ``R_off = Rz(roll) @ Rx(pitch) @ Ry(yaw)``; its
  second row is negated and the up vector is its second column, which gives
  ``up = (-sin(roll) cos(pitch), -cos(roll) cos(pitch), sin(pitch))``. Positive pitch means the
  camera looks up (the zenith VP lies above the image); positive roll turns the horizon
  counter-clockwise on screen (its right end rises).
* The same pose as a proper rotation (what the renderers use): world frame with x right,
  y DOWN (along gravity), z forward at zero pose, and
  ``R_world_to_cam = Rz(-roll) @ Rx(-pitch) @ Ry(yaw)``, so that ``up = R @ (0, -1, 0)``.
  Positive yaw turns the optical axis to the left (towards world -x).
* For 3-D viewers the same pose in a gravity-aligned y-UP world (x right, y up, z backward:
  at zero pose the camera looks down -z, as in OpenGL / three.js / viser with up +y): that world
  is the y-down one turned 180° about x, so ``R_cam_to_world_up = diag(1, -1, -1) @ R_world_to_cam^T
  = Ry(yaw) @ Rx(pitch) @ Rz(-roll) @ diag(1, -1, -1)`` and ``R_cam_to_world_up @ up = (0, 1, 0)``.
  The camera frame itself stays x right, y down, z forward (viser's frustums use it too).
* Zenith VP (homogeneous, normalized): ``K up = (f up_x, f up_y, up_z)`` with ``K = diag(f, f, 1)``.
  It is kept homogeneous and unit-norm, so pitch 0 (VP at infinity) never divides by zero.
  The official code instead stores ``f * up / up_z`` (clamped at 1e-7); the direction is the same.
* Horizon (homogeneous line, normalized): ``K^-T up ∝ (up_x, up_y, f up_z)``, unit-norm. Its
  border points are where it meets x = ±W/2 px (the official loss uses x_n = ±1, which is the
  border only for square or portrait images; see ``horizon_border_y``).
* Ranges: ``pitch_roll_from_up`` inverts ``up_from_pitch_roll`` for every up vector, with pitch
  in [-90°, 90°] and roll in (-180°, 180°] (at pitch ±90° the roll is undefined and returned as 0).
  A VP or a line has no sign, so what is recovered from a zenith VP or a horizon alone
  (``up_from_zenith_vp``, ``up_from_horizon``, ``orient_up``) assumes an upright camera, |roll| < 90°.

Angles are radians unless a name ends in ``_deg``. Homogeneous points and lines are
``(..., 3)`` arrays. Functions broadcast over leading dimensions. A few functions also
accept torch tensors (the losses need them); those say so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

EPS = 1e-12

# ---------------------------------------------------------------------------------------------
# Image coordinates
# ---------------------------------------------------------------------------------------------


def normalization_scale(width: float, height: float) -> float:
    """``s = 2 / min(W, H)``: pixels to normalized units."""
    return 2.0 / min(float(width), float(height))


def normalization_matrix(width: float, height: float) -> np.ndarray:
    """(3, 3) matrix N with ``p_n = N @ p_px`` for homogeneous points (lines map by ``N^-T``)."""
    s = normalization_scale(width, height)
    return np.array([[s, 0.0, -s * width / 2.0], [0.0, s, -s * height / 2.0], [0.0, 0.0, 1.0]])


def pixels_to_normalized(points_px: np.ndarray, width: float, height: float) -> np.ndarray:
    """(..., 2) pixel coordinates -> (..., 2) normalized coordinates."""
    points_px = np.asarray(points_px, dtype=np.float64)
    s = normalization_scale(width, height)
    return (points_px - np.array([width / 2.0, height / 2.0])) * s


def normalized_to_pixels(points_n: np.ndarray, width: float, height: float) -> np.ndarray:
    """(..., 2) normalized coordinates -> (..., 2) pixel coordinates."""
    points_n = np.asarray(points_n, dtype=np.float64)
    s = normalization_scale(width, height)
    return points_n / s + np.array([width / 2.0, height / 2.0])


def homogeneous_points_px_to_normalized(points_px: np.ndarray, width: float, height: float) -> np.ndarray:
    """(..., 3) homogeneous pixel points (may be at infinity) -> (..., 3) normalized, unit-norm."""
    return unit(np.asarray(points_px, dtype=np.float64) @ normalization_matrix(width, height).T)


def homogeneous_lines_px_to_normalized(lines_px: np.ndarray, width: float, height: float) -> np.ndarray:
    """(..., 3) homogeneous pixel lines -> (..., 3) normalized lines, unit-norm (``l_n = N^-T l_px``)."""
    n_inv = np.linalg.inv(normalization_matrix(width, height))
    return unit(np.asarray(lines_px, dtype=np.float64) @ n_inv)


def unit(v: np.ndarray, axis: int = -1) -> np.ndarray:
    """Scale vectors to unit norm; zero vectors stay zero (no division by zero)."""
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    return v / np.maximum(n, EPS)


def dehomogenize(points: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    """(..., 3) -> (..., 2) Euclidean points; points at infinity (|z| <= eps) become NaN."""
    points = np.asarray(points, dtype=np.float64)
    z = points[..., 2:3]
    finite = np.abs(z) > eps
    safe = np.where(finite, z, 1.0)
    return np.where(finite, points[..., :2] / safe, np.nan)


# ---------------------------------------------------------------------------------------------
# Focal length and field of view
# ---------------------------------------------------------------------------------------------


def focal_px_from_vfov(vfov: np.ndarray, height: float) -> np.ndarray:
    """Vertical FoV (rad) and image height (px) -> focal length (px)."""
    return height / (2.0 * np.tan(np.asarray(vfov, dtype=np.float64) / 2.0))


def vfov_from_focal_px(focal_px: np.ndarray, height: float) -> np.ndarray:
    """Focal length (px) and image height (px) -> vertical FoV (rad)."""
    return 2.0 * np.arctan(height / (2.0 * np.asarray(focal_px, dtype=np.float64)))


def focal_normalized_from_px(focal_px: np.ndarray, width: float, height: float) -> np.ndarray:
    return np.asarray(focal_px, dtype=np.float64) * normalization_scale(width, height)


def focal_px_from_normalized(focal_n: np.ndarray, width: float, height: float) -> np.ndarray:
    return np.asarray(focal_n, dtype=np.float64) / normalization_scale(width, height)


def focal_normalized_from_vfov(vfov: np.ndarray, width: float, height: float) -> np.ndarray:
    """Vertical FoV (rad) -> normalized focal. For a landscape image this is ``1 / tan(vfov/2)``."""
    return focal_normalized_from_px(focal_px_from_vfov(vfov, height), width, height)


def vfov_from_focal_normalized(focal_n: np.ndarray, width: float, height: float) -> np.ndarray:
    return vfov_from_focal_px(focal_px_from_normalized(focal_n, width, height), height)


def hfov_from_vfov(vfov: np.ndarray, width: float, height: float) -> np.ndarray:
    """Vertical FoV (rad) -> horizontal FoV (rad) of a W x H image (square pixels, centred
    principal point): ``tan(hfov / 2) = (W / H) tan(vfov / 2)``."""
    return 2.0 * np.arctan(float(width) / float(height) * np.tan(np.asarray(vfov, dtype=np.float64) / 2.0))


def vfov_from_hfov(hfov: np.ndarray, width: float, height: float) -> np.ndarray:
    """Horizontal FoV (rad) -> vertical FoV (rad); inverse of ``hfov_from_vfov``."""
    return 2.0 * np.arctan(float(height) / float(width) * np.tan(np.asarray(hfov, dtype=np.float64) / 2.0))


def intrinsics_normalized(focal_n: float) -> np.ndarray:
    """(3, 3) ``K = diag(f, f, 1)`` in normalized coordinates (principal point at the origin)."""
    return np.diag([float(focal_n), float(focal_n), 1.0])


def intrinsics_px(focal_px: float, width: float, height: float, cx: float | None = None, cy: float | None = None) -> np.ndarray:
    """(3, 3) pixel intrinsics; the principal point defaults to the image centre (W/2, H/2)."""
    cx = width / 2.0 if cx is None else cx
    cy = height / 2.0 if cy is None else cy
    return np.array([[focal_px, 0.0, cx], [0.0, focal_px, cy], [0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# Rotations
# ---------------------------------------------------------------------------------------------


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def official_rotation(pitch: float, roll: float, yaw: float = 0.0) -> np.ndarray:
    """The official CTRL-C matrix ``Rz(roll) Rx(pitch) Ry(yaw)`` with its second row negated.

    Not a rotation (det = -1): it maps a y-up world to the y-down camera. Its second column is
    the up vector. Kept to document and test the official convention.
    """
    r = _rz(roll) @ _rx(pitch) @ _ry(yaw)
    r[1, :] = -r[1, :]
    return r


def rotation_world_to_camera(pitch: float, roll: float, yaw: float = 0.0) -> np.ndarray:
    """(3, 3) proper rotation from the y-down world (x right, y gravity, z forward at rest) to
    the camera. ``R @ (0, -1, 0)`` is the official up vector for the same pitch and roll."""
    return _rz(-roll) @ _rx(-pitch) @ _ry(yaw)


Y_DOWN_TO_Y_UP = np.diag([1.0, -1.0, -1.0])  # the y-down world -> the y-up world (180° about x)
WORLD_UP = np.array([0.0, 1.0, 0.0])  # up in the y-up world


def rotation_camera_to_world(pitch: float, roll: float, yaw: float = 0.0) -> np.ndarray:
    """(3, 3) proper rotation from the camera frame (x right, y down, z forward) to the
    gravity-aligned y-UP world (x right, y up; at zero pose the camera looks down -z).

    ``diag(1, -1, -1) @ rotation_world_to_camera(pitch, roll, yaw).T``; it maps the camera's up
    vector (``up_from_pitch_roll``) to (0, 1, 0) and the optical axis to
    ``(-sin(yaw) cos(pitch), sin(pitch), -cos(yaw) cos(pitch))``: positive pitch looks up,
    positive yaw turns left (counter-clockwise seen from above, right-handed about +y).
    """
    return Y_DOWN_TO_Y_UP @ rotation_world_to_camera(pitch, roll, yaw).T


def quaternion_wxyz_from_matrix(rotation: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (w, x, y, z) with w >= 0 (the
    form viser takes as ``wxyz``). Through scipy's ``Rotation``."""
    from scipy.spatial.transform import Rotation

    r = np.asarray(rotation, dtype=np.float64)
    xyzw = Rotation.from_matrix(r.reshape(-1, 3, 3)).as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    wxyz *= np.where(wxyz[:, :1] < 0.0, -1.0, 1.0)
    return wxyz.reshape(r.shape[:-2] + (4,))


def matrix_from_quaternion_wxyz(wxyz: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions (w, x, y, z), any norm -> (..., 3, 3) rotation matrices."""
    from scipy.spatial.transform import Rotation

    q = np.asarray(wxyz, dtype=np.float64)
    flat = q.reshape(-1, 4)
    return Rotation.from_quat(np.concatenate([flat[:, 1:], flat[:, :1]], axis=1)).as_matrix().reshape(q.shape[:-1] + (3, 3))


# ---------------------------------------------------------------------------------------------
# Up vector, zenith VP, horizon
# ---------------------------------------------------------------------------------------------


def up_from_pitch_roll(pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Pitch, roll (rad, broadcastable) -> (..., 3) unit up vector in the camera frame."""
    pitch = np.asarray(pitch, dtype=np.float64)
    roll = np.asarray(roll, dtype=np.float64)
    cp = np.cos(pitch)
    return np.stack(np.broadcast_arrays(-np.sin(roll) * cp, -np.cos(roll) * cp, np.sin(pitch)), axis=-1)


def pitch_roll_from_up(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) up vector in the camera frame (any norm; up_y < 0 when the camera is upright)
    -> (pitch, roll) in radians, pitch in [-pi/2, pi/2] and roll in (-pi, pi].

    The exact inverse of ``up_from_pitch_roll`` for every up vector, upside-down cameras
    (|roll| > 90°) included: ``cos(pitch) >= 0`` fixes the sign of the roll. At pitch ±90° (up
    along the optical axis) the roll is undefined and returned as 0. The paths through a zenith
    VP or a horizon (``pitch_roll_from_zenith_vp``, ``pitch_roll_from_horizon``) are NOT exact
    beyond |roll| = 90°: a VP or line fixes the up direction only up to sign, and ``orient_up``
    picks the sign of an upright camera, so there a roll r comes back as r -/+ 180° with the
    pitch's sign flipped.
    """
    up = unit(up)
    horizontal = np.hypot(up[..., 0], up[..., 1])
    pitch = np.arctan2(up[..., 2], horizontal)
    roll = np.where(horizontal > 1e-12, np.arctan2(-up[..., 0], -up[..., 1]), 0.0)[()]  # [()]: a 0-d input gives scalars
    return pitch, roll


def orient_up(up: np.ndarray) -> np.ndarray:
    """Pick the sign of an up direction (a VP or line fixes it only up to sign) so that it points
    up in the image (up_y <= 0). Valid for cameras with |roll| < 90°, as in all benchmarks."""
    up = np.asarray(up, dtype=np.float64)
    sign = np.where(up[..., 1:2] > 0.0, -1.0, 1.0)
    return up * sign


def zenith_vp_from_up(up: np.ndarray, focal_n: np.ndarray) -> np.ndarray:
    """(..., 3) up vector and normalized focal -> (..., 3) unit homogeneous zenith VP ``K up``."""
    up = np.asarray(up, dtype=np.float64)
    f = np.asarray(focal_n, dtype=np.float64)[..., None]
    return unit(np.concatenate([f * up[..., :2], up[..., 2:3]], axis=-1))


def up_from_zenith_vp(zenith_vp: np.ndarray, focal_n: np.ndarray) -> np.ndarray:
    """(..., 3) homogeneous zenith VP (any sign, may be at infinity) -> unit up ``K^-1 v``, oriented up."""
    v = np.asarray(zenith_vp, dtype=np.float64)
    f = np.asarray(focal_n, dtype=np.float64)[..., None]
    return orient_up(unit(np.concatenate([v[..., :2] / f, v[..., 2:3]], axis=-1)))


def horizon_from_up(up: np.ndarray, focal_n: np.ndarray) -> np.ndarray:
    """(..., 3) up vector -> (..., 3) unit horizon line ``∝ (up_x, up_y, f up_z)``, the official ``hl``."""
    up = np.asarray(up, dtype=np.float64)
    f = np.asarray(focal_n, dtype=np.float64)[..., None]
    return unit(np.concatenate([up[..., :2], f * up[..., 2:3]], axis=-1))


def up_from_horizon(horizon: np.ndarray, focal_n: np.ndarray) -> np.ndarray:
    """(..., 3) horizon line (any sign) -> unit up ``K^T l``, oriented up."""
    h = np.asarray(horizon, dtype=np.float64)
    f = np.asarray(focal_n, dtype=np.float64)[..., None]
    return orient_up(unit(np.concatenate([h[..., :2], h[..., 2:3] / f], axis=-1)))


def horizon_from_zenith_vp(zenith_vp: np.ndarray, K: np.ndarray) -> np.ndarray:
    """General pinhole: the horizon is the polar of the zenith VP w.r.t. the image of the absolute
    conic, ``l = K^-T K^-1 v``. (..., 3) point, (3, 3) K (any principal point) -> (..., 3) unit line."""
    k_inv = np.linalg.inv(np.asarray(K, dtype=np.float64))
    omega = k_inv.T @ k_inv
    return unit(np.asarray(zenith_vp, dtype=np.float64) @ omega.T)


def vp_directions(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(..., 3) homogeneous normalized points (VPs, may be at infinity) and (3, 3) normalized
    intrinsics -> (..., 3) unit 3-D directions ``K^-1 v`` in the camera frame: the points on the
    Gaussian sphere. A VP fixes its direction up to sign; the one returned looks forward (z >= 0)."""
    d = unit(np.asarray(points, dtype=np.float64) @ np.linalg.inv(np.asarray(K, dtype=np.float64)).T)
    return d * np.where(d[..., 2:3] < 0.0, -1.0, 1.0)


def pitch_roll_from_zenith_vp(zenith_vp: np.ndarray, vfov: np.ndarray, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Predicted zenith VP (normalized, homogeneous) plus vertical FoV (rad) -> (pitch, roll).
    Exact for |roll| < 90° (the up vector's sign comes from ``orient_up``; see ``pitch_roll_from_up``)."""
    return pitch_roll_from_up(up_from_zenith_vp(zenith_vp, focal_normalized_from_vfov(vfov, width, height)))


def pitch_roll_from_horizon(horizon: np.ndarray, vfov: np.ndarray, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """Horizon line (normalized) plus vertical FoV (rad) -> (pitch, roll).
    Exact for |roll| < 90° (the up vector's sign comes from ``orient_up``; see ``pitch_roll_from_up``)."""
    return pitch_roll_from_up(up_from_horizon(horizon, focal_normalized_from_vfov(vfov, width, height)))


def horizon_border_y(horizon, x_border=1.0, eps: float = 1e-6):
    """y of the horizon at x = -x_border and x = +x_border, in normalized coordinates.

    Works on numpy arrays and torch tensors, (..., 3) -> two (...,) arrays. The line's sign is
    fixed so that b >= 0 and b is clamped at eps, exactly as the official ``compute_hl``
    (which uses x_border = 1), so a near-vertical horizon (b ≈ 0) gives large but finite values.
    Pass ``x_border = W / min(W, H)`` for the true borders of a landscape image.
    """
    a, b, c = horizon[..., 0], horizon[..., 1], horizon[..., 2]
    if _is_torch(horizon):
        import torch

        flip = b < 0
        a, b, c = torch.where(flip, -a, a), torch.where(flip, -b, b), torch.where(flip, -c, c)
        b = torch.clamp(b, min=eps)
    else:
        flip = b < 0
        a, b, c = np.where(flip, -a, a), np.where(flip, -b, b), np.where(flip, -c, c)
        b = np.maximum(b, eps)
    return (a * x_border - c) / b, (-a * x_border - c) / b


def horizon_border_points_px(horizon: np.ndarray, width: float, height: float) -> np.ndarray:
    """(..., 3) normalized horizon -> (..., 2, 2) pixel points ``[[0, y_left], [W, y_right]]``."""
    s = normalization_scale(width, height)
    x_border = (width / 2.0) * s
    y_left, y_right = horizon_border_y(np.asarray(horizon, dtype=np.float64), x_border)
    y_left_px = y_left / s + height / 2.0
    y_right_px = y_right / s + height / 2.0
    zeros = np.zeros_like(y_left_px)
    left = np.stack([zeros, y_left_px], axis=-1)
    right = np.stack([zeros + width, y_right_px], axis=-1)
    return np.stack([left, right], axis=-2)


def horizon_from_border_points_px(points_px: np.ndarray, width: float, height: float) -> np.ndarray:
    """(..., 2, 2) pixel points on the horizon (e.g. HLW/ECD ground truth) -> (..., 3) normalized line."""
    p = pixels_to_normalized(points_px, width, height)
    ones = np.ones(p.shape[:-1] + (1,))
    ph = np.concatenate([p, ones], axis=-1)
    return unit(np.cross(ph[..., 0, :], ph[..., 1, :]))


def horizon_segment_in_image_px(horizon: np.ndarray, width: float, height: float) -> np.ndarray | None:
    """(3,) normalized horizon -> (2, 2) pixel end points of the part of it that lies inside
    the image rectangle [0, W] x [0, H] (left to right, or top to bottom for a vertical line),
    or None when the horizon misses the image. What a 2-D overlay shows of the horizon."""
    n = normalization_matrix(width, height)
    a, b, c = np.asarray(horizon, dtype=np.float64).reshape(3) @ n  # the line in pixels: l_px = N^T l_n
    corners = np.array([[0.0, 0.0], [width, 0.0], [width, height], [0.0, height]])
    side = corners @ np.array([a, b]) + c
    points = []
    for i in range(4):  # where the line crosses each edge of the rectangle
        p, q, sp, sq = corners[i], corners[(i + 1) % 4], side[i], side[(i + 1) % 4]
        if sp == 0.0:
            points.append(p)
        elif sp * sq < 0.0:
            points.append(p + (q - p) * (sp / (sp - sq)))
    if len(points) < 2:
        return None
    points = np.unique(np.round(np.array(points), 9), axis=0)
    if len(points) < 2:
        return None
    d = np.array([b, -a])  # along the line, then pointing right (or down when vertical)
    d = d if (d[0] > 0 or (d[0] == 0 and d[1] > 0)) else -d
    t = points @ d
    return np.stack([points[np.argmin(t)], points[np.argmax(t)]])


def image_plane_points(points_px: np.ndarray, width: float, height: float, focal_px: float, depth: float = 1.0) -> np.ndarray:
    """(..., 2) pixels -> (..., 3) camera-frame points on the image plane z = ``depth``:
    ``depth * K^-1 (x, y, 1)`` with the principal point at the image centre."""
    p = np.asarray(points_px, dtype=np.float64)
    xy = (p - np.array([width / 2.0, height / 2.0])) * (depth / float(focal_px))
    return np.concatenate([xy, np.full(p.shape[:-1] + (1,), float(depth))], axis=-1)


def image_plane_crossing(direction: np.ndarray, depth: float = 1.0, eps: float = 1e-9) -> np.ndarray | None:
    """(3,) camera-frame direction -> (3,) the point where the line through the camera centre
    along it meets the image plane z = ``depth`` (the direction's VP on that plane), or None when
    the line is parallel to the plane (a VP at infinity). Either sign of ``direction`` gives the
    same point: for the up vector this is the zenith VP, in front of the camera or behind it."""
    d = np.asarray(direction, dtype=np.float64).reshape(3)
    if abs(d[2]) < eps:
        return None
    return d * (depth / d[2])


def _is_torch(x) -> bool:
    return type(x).__module__.startswith("torch")


# ---------------------------------------------------------------------------------------------
# A camera in one object
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraGeometry:
    """Everything the project derives from (pitch, roll, vfov, image size). Radians, normalized
    coordinates; ``*_px`` fields are pixels with the origin at the top-left corner.

    ``yaw`` (default 0) changes only the world pose (``rotation``, ``camera_to_world``,
    ``wxyz``): a single image does not determine it, and nothing image-side depends on it."""

    width: int
    height: int
    pitch: float
    roll: float
    vfov: float
    yaw: float = 0.0

    @property
    def scale(self) -> float:
        return normalization_scale(self.width, self.height)

    @property
    def focal_px(self) -> float:
        return float(focal_px_from_vfov(self.vfov, self.height))

    @property
    def focal_n(self) -> float:
        return self.focal_px * self.scale

    @property
    def up(self) -> np.ndarray:
        return up_from_pitch_roll(self.pitch, self.roll)

    @property
    def zenith_vp(self) -> np.ndarray:
        return zenith_vp_from_up(self.up, self.focal_n)

    @property
    def horizon(self) -> np.ndarray:
        return horizon_from_up(self.up, self.focal_n)

    @property
    def horizon_px(self) -> np.ndarray:
        return horizon_border_points_px(self.horizon, self.width, self.height)

    @property
    def zenith_vp_px(self) -> np.ndarray | None:
        """[x, y] pixels, or None when the zenith VP is at infinity (pitch 0)."""
        v = self.zenith_vp
        if abs(v[2]) < 1e-9:
            return None
        return normalized_to_pixels(v[:2] / v[2], self.width, self.height)

    @property
    def hfov(self) -> float:
        """Horizontal field of view (rad)."""
        return float(hfov_from_vfov(self.vfov, self.width, self.height))

    @property
    def horizon_segment_px(self) -> np.ndarray | None:
        """(2, 2) end points of the horizon inside the image, or None (``horizon_segment_in_image_px``)."""
        return horizon_segment_in_image_px(self.horizon, self.width, self.height)

    @property
    def rotation(self) -> np.ndarray:
        """World (y down) -> camera: ``rotation_world_to_camera(pitch, roll, yaw)``."""
        return rotation_world_to_camera(self.pitch, self.roll, self.yaw)

    @property
    def camera_to_world(self) -> np.ndarray:
        """Camera -> gravity-aligned y-UP world (``rotation_camera_to_world``)."""
        return rotation_camera_to_world(self.pitch, self.roll, self.yaw)

    @property
    def wxyz(self) -> np.ndarray:
        """``camera_to_world`` as a unit quaternion (w, x, y, z), w >= 0 (viser's ``wxyz``)."""
        return quaternion_wxyz_from_matrix(self.camera_to_world)

    def image_plane_points(self, points_px: np.ndarray, depth: float = 1.0) -> np.ndarray:
        """(..., 2) pixels -> (..., 3) camera-frame points on the image plane z = depth."""
        return image_plane_points(points_px, self.width, self.height, self.focal_px, depth)

    @classmethod
    def from_degrees(cls, width: int, height: int, pitch_deg: float, roll_deg: float, vfov_deg: float,
                     yaw_deg: float = 0.0) -> "CameraGeometry":
        return cls(width, height, np.radians(pitch_deg), np.radians(roll_deg), np.radians(vfov_deg), np.radians(yaw_deg))

    @classmethod
    def from_focal_px(cls, width: int, height: int, pitch: float, roll: float, focal_px: float, yaw: float = 0.0) -> "CameraGeometry":
        return cls(width, height, pitch, roll, float(vfov_from_focal_px(focal_px, height)), yaw)


def vp_to_pixels(vp: np.ndarray, width: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) homogeneous normalized VPs -> (point_px (..., 2), direction_px (..., 2)).

    ``point_px`` is NaN when the VP is at infinity; ``direction_px`` is the unit image direction
    from the principal point towards the VP (for a VP at infinity its sign is arbitrary).
    """
    v = np.asarray(vp, dtype=np.float64)
    point = dehomogenize(v)
    finite = np.all(np.isfinite(point), axis=-1, keepdims=True)
    point_px = np.where(finite, normalized_to_pixels(np.where(finite, point, 0.0), width, height), np.nan)
    direction = v[..., :2] * np.where(np.abs(v[..., 2:3]) > 1e-9, np.sign(v[..., 2:3]), 1.0)
    return point_px, unit(direction)
