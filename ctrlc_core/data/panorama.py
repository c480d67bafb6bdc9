"""Perspective views cut from gravity-aligned equirectangular panoramas, with exact ground truth.

Equirectangular convention (world frame of ``camera.py``: x right, y DOWN, z forward):

* a direction d has longitude ``lon = atan2(d_x, d_z)`` (0 straight ahead, +90° to the right, x)
  and latitude ``lat = asin(-d_y / |d|)`` (+90° straight up, 0 on the horizon);
* a ``(Hp, Wp)`` panorama covers lon in [-180°, 180°) left to right and lat from +90° (top edge
  of row 0) to -90° (bottom edge of the last row); pixel centres sit at integer coordinates, so
  ``col = (lon + pi) / (2 pi) * Wp - 0.5`` and ``row = (pi/2 - lat) / pi * Hp - 0.5``. The middle
  of the image (between rows Hp/2 - 1 and Hp/2) is the horizon, and the columns wrap around.

The camera is ``R = camera.rotation_world_to_camera(pitch, roll, yaw)`` with the principal point at
(W/2, H/2) in OpenCV pixel coordinates; with that convention the optical axis points at
longitude ``-yaw`` (positive yaw turns the view left) and latitude ``pitch``. The ground truth of
a view is exactly ``CameraGeometry(width, height, pitch, roll, vfov)``.
"""

from __future__ import annotations

import cv2
import numpy as np

from .. import camera

_PAD = 4  # rows/columns of spherical continuation around the panorama (enough for Lanczos)


def directions_to_equirect(dirs: np.ndarray, pano_width: int, pano_height: int) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3) world directions (any norm) -> (col, row) float pixel coordinates in the panorama."""
    dirs = np.asarray(dirs, dtype=np.float64)
    lon = np.arctan2(dirs[..., 0], dirs[..., 2])
    lat = np.arctan2(-dirs[..., 1], np.hypot(dirs[..., 0], dirs[..., 2]))
    col = (lon + np.pi) / (2 * np.pi) * pano_width - 0.5
    row = (np.pi / 2 - lat) / np.pi * pano_height - 0.5
    return col, row


def equirect_to_directions(col: np.ndarray, row: np.ndarray, pano_width: int, pano_height: int) -> np.ndarray:
    """Panorama pixel coordinates -> (..., 3) unit world directions (inverse of the above)."""
    lon = (np.asarray(col, np.float64) + 0.5) / pano_width * 2 * np.pi - np.pi
    lat = np.pi / 2 - (np.asarray(row, np.float64) + 0.5) / pano_height * np.pi
    return np.stack([np.cos(lat) * np.sin(lon), -np.sin(lat), np.cos(lat) * np.cos(lon)], axis=-1)


def _ray_components(width, height, vfov, pitch, roll, yaw, dtype=np.float64) -> list[np.ndarray]:
    """x, y, z (each (H, W)) of the world directions of a view's pixel centres: the camera ray
    (K^-1 [u, v, 1]) rotated by R^T, written out as broadcasts (a (N, 3) @ (3, 3) product is
    slow in numpy for large N)."""
    f = float(camera.focal_px_from_vfov(vfov, height))
    x = ((np.arange(width) - width / 2.0) / f).astype(dtype)
    y = ((np.arange(height) - height / 2.0) / f).astype(dtype)
    r = camera.rotation_world_to_camera(pitch, roll, yaw).astype(dtype)
    return [x[None, :] * r[0, j] + (y * r[1, j] + r[2, j])[:, None] for j in range(3)]


def view_rays(width: int, height: int, vfov: float, pitch: float, roll: float, yaw: float = 0.0) -> np.ndarray:
    """(H, W, 3) world directions of the pixel centres of a view (not unit)."""
    return np.stack(_ray_components(width, height, vfov, pitch, roll, yaw), axis=-1)


def pad_equirect(pano: np.ndarray, pad: int = _PAD) -> np.ndarray:
    """Panorama with ``pad`` pixels of spherical continuation on every side: columns wrap around,
    and the rows beyond a pole are the rows next to it seen from the opposite longitude."""
    hp, wp = pano.shape[:2]
    if wp % 2 == 0:
        top = np.roll(pano[pad - 1::-1], wp // 2, axis=1)
        bottom = np.roll(pano[:hp - pad - 1:-1], wp // 2, axis=1)
    else:  # no exact opposite column: repeat the pole rows
        top = np.repeat(pano[:1], pad, axis=0)
        bottom = np.repeat(pano[-1:], pad, axis=0)
    rows = np.concatenate([top, pano, bottom], axis=0)
    return np.concatenate([rows[:, wp - pad:], rows, rows[:, :pad]], axis=1)


def equirect_maps(pano_width: int, pano_height: int, width: int, height: int, vfov: float, pitch: float, roll: float,
                  yaw: float = 0.0, pad: int = _PAD) -> tuple[np.ndarray, np.ndarray]:
    """``cv2.remap`` maps (H, W) float32 into a panorama padded by ``pad_equirect`` (the formulas
    of ``directions_to_equirect``, in float32: 1e-3 px even for 8K panoramas)."""
    dx, dy, dz = _ray_components(width, height, vfov, pitch, roll, yaw, np.float32)
    col = np.arctan2(dx, dz)
    col *= np.float32(pano_width / (2 * np.pi))
    col += np.float32(pano_width / 2 - 0.5 + pad)
    row = np.arctan2(-dy, np.hypot(dx, dz))
    row *= np.float32(-pano_height / np.pi)
    row += np.float32(pano_height / 2 - 0.5 + pad)
    return col, row


class EquirectPanorama:
    """A panorama prepared once (padded) for many views. ``pano`` (Hp, Wp[, C]), any dtype."""

    def __init__(self, pano: np.ndarray):
        pano = np.asarray(pano)
        if pano.ndim not in (2, 3) or pano.shape[0] < 2 or pano.shape[1] < 2:
            raise ValueError(f"expected an (H, W) or (H, W, C) panorama, got shape {pano.shape}")
        self.height, self.width = pano.shape[:2]
        self.padded = pad_equirect(pano)

    def view(self, width: int, height: int, vfov: float, pitch: float, roll: float, yaw: float = 0.0,
             interpolation: int = cv2.INTER_LINEAR) -> tuple[np.ndarray, camera.CameraGeometry]:
        """The pinhole view and its exact ground truth (see ``perspective_from_equirect``)."""
        if not 0.0 < vfov < np.pi:
            raise ValueError(f"vfov must lie in (0, pi) radians, got {vfov}")
        if width < 1 or height < 1:
            raise ValueError(f"view size must be positive, got {width}x{height}")
        map_x, map_y = equirect_maps(self.width, self.height, width, height, vfov, pitch, roll, yaw)
        image = cv2.remap(self.padded, map_x, map_y, interpolation, borderMode=cv2.BORDER_REPLICATE)
        return image, camera.CameraGeometry(int(width), int(height), float(pitch), float(roll), float(vfov))


def perspective_from_equirect(
    pano: np.ndarray,
    width: int,
    height: int,
    vfov: float,
    pitch: float,
    roll: float,
    yaw: float = 0.0,
    interpolation: int = cv2.INTER_LINEAR,
) -> tuple[np.ndarray, camera.CameraGeometry]:
    """Cut a pinhole view out of a (Hp, Wp[, C]) equirectangular panorama.

    width, height in pixels; vfov, pitch, roll, yaw in radians (``camera.py`` conventions).
    Returns ``(image (H, W[, C]) of the panorama's dtype, CameraGeometry)``: the exact ground truth.
    For many views of one panorama, ``EquirectPanorama(pano).view(...)`` pads it only once.
    """
    return EquirectPanorama(pano).view(width, height, vfov, pitch, roll, yaw, interpolation)
