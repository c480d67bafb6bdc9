"""Several views of one procedural street scene, with exact poses and intrinsics, for
structure-from-motion (``bench/colmap_priors.py``, ``tests/test_colmap.py``).

The city of ``synthetic.render_scene(seed)`` is laid out around the seed's camera position (the
anchor); :func:`render_views` walks a camera along the road from there, looking at the facades
of one side, each view with its own pitch, roll, small yaw change and (optionally) FoV. World
frame of ``synthetic.py``: x right, y DOWN along gravity, z forward, metres; a view's camera maps
a world point X to ``R (X - position)``, so gravity in its camera frame is ``R @ (0, 1, 0)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .synthetic import SyntheticScene, render_scene

GRAVITY_WORLD = np.array([0.0, 1.0, 0.0])  # y down


@dataclass(frozen=True)
class ViewTruth:
    """The true camera of one view: R (3, 3) world->camera, position (3,) metres, focal_px, size."""

    name: str
    R: np.ndarray
    position: np.ndarray
    focal_px: float
    width: int
    height: int

    @property
    def gravity(self) -> np.ndarray:
        """(3,) unit gravity (down) in the camera frame (x right, y down, z forward)."""
        return self.R @ GRAVITY_WORLD


@dataclass(frozen=True)
class MultiViewScene:
    seed: int
    views: tuple[SyntheticScene, ...]

    @property
    def names(self) -> list[str]:
        return [f"view_{i:03d}.png" for i in range(len(self.views))]

    @property
    def truth(self) -> dict[str, ViewTruth]:
        return {name: ViewTruth(name, v.R, v.position, v.focal_px, v.width, v.height) for name, v in zip(self.names, self.views)}

    def write_images(self, folder: str | Path) -> list[Path]:
        """The views as PNG files ``view_000.png``... in ``folder`` (created)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        paths = []
        for name, view in zip(self.names, self.views):
            path = folder / name
            if not cv2.imwrite(str(path), np.ascontiguousarray(view.image[..., ::-1])):
                raise OSError(f"{path}: cannot write")
            paths.append(path)
        return paths


def render_views(seed: int, n_views: int = 12, width: int = 640, height: int = 480, *, spacing_m: float = 1.0,
                 lateral_m: float = 1.5,
                 vfov_deg: tuple[float, float] = (55.0, 55.0), pitch_deg: tuple[float, float] = (-5.0, 15.0),
                 roll_deg: tuple[float, float] = (-10.0, 10.0), yaw_deg: float = 70.0, yaw_jitter_deg: float = 8.0,
                 noise: bool = False, path_seed: int = 0) -> MultiViewScene:
    """``n_views`` views of the city of ``seed``: positions every ``spacing_m`` along the road
    (world +z) from the anchor, in a zig-zag ``lateral_m`` wide across it (so that the camera
    centres span a plane and a similarity fitted to them fixes the rotation), ±0.25 m sideways
    and ±0.15 m height jitter, yaw ``yaw_deg``
    ± ``yaw_jitter_deg`` (positive: towards world -x), pitch, roll and vertical FoV uniform in
    their ranges (degrees). ``path_seed`` draws the jitter. No clutter, and no sensor noise by
    default: ``render_scene``'s noise is one tile at a random offset, the same texture in every
    view, which feature matching would take for scene structure."""
    if n_views < 2:
        raise ValueError(f"n_views must be at least 2, got {n_views}")
    anchor = render_scene(seed, 16, 16, clutter=False, edges=False).position
    rng = np.random.default_rng(path_seed)
    views = []
    for i in range(n_views):
        offset = np.array([lateral_m * (i % 2 - 0.5) + rng.uniform(-0.25, 0.25), rng.uniform(-0.15, 0.15), spacing_m * i])
        pitch, roll = np.radians(rng.uniform(*pitch_deg)), np.radians(rng.uniform(*roll_deg))
        yaw = np.radians(yaw_deg + rng.uniform(-yaw_jitter_deg, yaw_jitter_deg))
        vfov = np.radians(rng.uniform(*vfov_deg))
        views.append(render_scene(seed, width, height, pitch=pitch, roll=roll, vfov=vfov, yaw=yaw, clutter=False,
                                  noise=noise, edges=False, position=anchor + offset))
    return MultiViewScene(int(seed), tuple(views))
