"""viser adapter: a gravity-aligned y-up world and the 3-D scene of one camera pair.

:func:`setup_world` sets the world's up direction (+y) explicitly, so viser's orbit controls, grid
and the camera poses agree with ``camera.rotation_camera_to_world``. :class:`CameraScene` owns the
scene nodes of one pair (ground truth and prediction) under a name prefix, at a world offset, and
redraws both in one call. Every position and orientation comes from ``ctrlc_core.camera``:

* each camera is a frame (its axes: x right, y down, z forward) posed by ``CameraGeometry.wxyz``;
* its frustum has the camera's vertical FoV and aspect and is textured with the image; its image
  plane lies at depth ``IMAGE_PLANE_HALF_SIDE * focal_n``, so every image plane is the same size
  and the frustum's depth shows the focal length;
* the up vector (world up seen from the camera, ``CameraGeometry.up``) is an arrow; at the GT
  camera a second arrow shows the prediction's up, seen from the same (GT) camera;
* the zenith VP is a ray from the camera centre through the image plane
  (``camera.image_plane_crossing``), with a dot where it crosses it;
* the horizon is drawn on the image plane (``CameraGeometry.horizon_segment_px`` through
  ``CameraGeometry.image_plane_points``): it is where the image plane cuts the translucent horizon
  disc at camera height, for either camera.

The only numbers decided here are display sizes, in the display world's metres (the constants
below). One image does not fix yaw: by default every camera is drawn facing world -z (yaw 0),
and with ``show_yaw=True`` at its geometry's yaw (a prediction then takes the GT's yaw).
"""

from __future__ import annotations

import dataclasses
import threading
from dataclasses import dataclass

import numpy as np

from ctrlc_core import camera
from ctrlc_core.imageio import downscale

from . import colors

IMAGE_PLANE_HALF_SIDE = 0.35  # half the short side of every image plane (m)
CAMERA_HEIGHT = 1.6  # the cameras' height above the ground grid (m)
PAIR_SPACING = 1.6  # between the GT camera (left) and the prediction (right), along world x (m)
UP_ARROW_LENGTH = 0.5
ZENITH_RAY_LENGTH = 1.8  # the zenith ray ends here when its VP is farther away (or at infinity)
ZENITH_RAY_BEYOND = 1.4  # otherwise it goes on to this multiple of its distance to the VP
HORIZON_DISC_RADIUS = 2.6
GROUND_SIZE = (6.0, 5.0)
TEXTURE_MAX_SIDE = 640  # frustum textures are sent at most this large (640x480 views as they are)
ROLES = ("gt", "prediction")


def setup_world(server) -> None:
    """The display world is the y-up world of ``camera.rotation_camera_to_world``: tell viser
    (its default is +z), hide its z-up world axes and look at the cameras from behind and above."""
    server.scene.set_up_direction("+y")
    server.scene.world_axes.visible = False
    server.initial_camera.position = (0.3, 2.25, 2.4)
    server.initial_camera.look_at = (0.0, 1.5, -0.7)


def as_camera(camera_like) -> camera.CameraGeometry | None:
    """None, a ``CameraGeometry`` (camera parameters) or a ``Calibration`` -> ``CameraGeometry``
    (a Calibration's pitch, roll and vertical FoV at its image size)."""
    if camera_like is None or isinstance(camera_like, camera.CameraGeometry):
        return camera_like
    if all(hasattr(camera_like, a) for a in ("pitch", "roll", "vfov", "width", "height")):
        c = camera_like
        return camera.CameraGeometry(int(c.width), int(c.height), float(c.pitch), float(c.roll), float(c.vfov))
    raise TypeError(f"expected a CameraGeometry or a Calibration, got {type(camera_like).__name__}")


def _disc(radius: float, n: int = 96) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A horizontal disc (y = 0) as a triangle fan, and its rim as line segments."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    rim = np.stack([radius * np.cos(t), np.zeros(n), radius * np.sin(t)], axis=1)
    vertices = np.concatenate([np.zeros((1, 3)), rim]).astype(np.float32)
    faces = np.array([[0, 1 + i, 1 + (i + 1) % n] for i in range(n)], dtype=np.uint32)
    return vertices, faces, np.stack([rim, np.roll(rim, -1, axis=0)], axis=1)


@dataclass
class CameraNodes:
    """The scene handles of one camera. ``frame`` carries the pose; the others are its children,
    in camera coordinates."""

    frame: object
    frustum: object
    horizon: object
    zenith_ray: object
    zenith_vp: object
    up: object
    label: object

    def set_visible(self, visible: bool) -> None:
        for f in dataclasses.fields(self):
            getattr(self, f.name).visible = visible


class CameraScene:
    """The scene nodes of ONE camera pair (ground truth and prediction) under ``name``, placed
    at ``offset`` in the world (several scenes can stand side by side). :meth:`update` redraws
    everything in one ``server.atomic()`` block and may be called from any thread."""

    def __init__(self, server, name: str = "/cameras", offset=(0.0, 0.0, 0.0), camera_height: float = CAMERA_HEIGHT,
                 spacing: float = PAIR_SPACING, show_yaw: bool = False):
        self.server = server
        self.show_yaw = show_yaw
        self.name = name.rstrip("/")
        self.offset = np.asarray(offset, dtype=np.float64)
        self.camera_height = float(camera_height)
        self.positions = {"gt": np.array([-spacing / 2, camera_height, 0.0]),
                          "prediction": np.array([spacing / 2, camera_height, 0.0])}  # relative to the offset
        self._lock = threading.Lock()
        self._image = None  # the last image given (identity decides whether textures are re-sent)
        self._texture = None
        self._textured = {role: None for role in ROLES}  # the image each frustum shows
        scene = server.scene
        with server.atomic():
            self.root = scene.add_frame(self.name, show_axes=False, position=self.offset)
            self.ground = scene.add_grid(f"{self.name}/ground", width=GROUND_SIZE[0], height=GROUND_SIZE[1], plane="xz",
                                         cell_size=0.25, section_size=1.0, cell_color=colors.GROUND_GRID,
                                         section_color=colors.GROUND_GRID)
            vertices, faces, rim = _disc(HORIZON_DISC_RADIUS)
            plane_at = (0.0, camera_height, 0.0)
            self.horizon_plane = scene.add_mesh_simple(f"{self.name}/horizon_plane", vertices, faces, color=colors.HORIZON_PLANE,
                                                       opacity=0.18, side="double", cast_shadow=False, receive_shadow=False,
                                                       position=plane_at)
            self.horizon_rim = scene.add_line_segments(f"{self.name}/horizon_plane_rim", rim, colors.HORIZON_PLANE,
                                                       thickness=0.01, position=plane_at)
            self.nodes = {role: self._add_camera(role, rgb) for role, rgb in
                          (("gt", colors.GROUND_TRUTH), ("prediction", colors.PREDICTION))}
            self.prediction_up_at_gt = scene.add_arrows(f"{self.name}/gt/prediction_up", np.zeros((1, 2, 3)),
                                                        colors.PREDICTION, shaft_radius=0.008, head_radius=0.02,
                                                        head_length=0.05, visible=False)

    def _add_camera(self, role: str, rgb) -> CameraNodes:
        scene, base = self.server.scene, f"{self.name}/{role}"
        nodes = CameraNodes(
            frame=scene.add_frame(base, axes_length=0.18, axes_radius=0.006, origin_radius=0.02, position=self.positions[role]),
            frustum=scene.add_camera_frustum(f"{base}/frustum", fov=1.0, aspect=4 / 3, color=rgb, thickness=0.005,
                                             format="jpeg", jpeg_quality=85, cast_shadow=False, receive_shadow=False),
            horizon=scene.add_line_segments(f"{base}/horizon", np.zeros((1, 2, 3)), rgb, thickness=6.0, thickness_units="screen"),
            zenith_ray=scene.add_line_segments(f"{base}/zenith_ray", np.zeros((1, 2, 3)), rgb, thickness=2.0,
                                               thickness_units="screen"),
            zenith_vp=scene.add_icosphere(f"{base}/zenith_vp", radius=0.025, color=rgb, cast_shadow=False, receive_shadow=False),
            up=scene.add_arrows(f"{base}/up", np.zeros((1, 2, 3)), rgb, shaft_radius=0.01, head_radius=0.025, head_length=0.06),
            label=scene.add_label(f"{base}/label", "ground truth" if role == "gt" else "prediction", anchor="bottom-center"),
        )
        nodes.set_visible(False)
        return nodes

    def update(self, prediction=None, gt=None, image: np.ndarray | None = None):
        """Redraw the pair: ``prediction`` and ``gt`` are ``CameraGeometry`` / ``Calibration`` /
        None (None hides that camera); ``image`` textures both frustums (None keeps the last one).
        Returns the two ``CameraGeometry`` drawn, ``(prediction, gt)`` (yaw as drawn)."""
        pred, true = as_camera(prediction), as_camera(gt)
        if not self.show_yaw:
            pred, true = (None if g is None else dataclasses.replace(g, yaw=0.0) for g in (pred, true))
        elif pred is not None and true is not None:
            pred = dataclasses.replace(pred, yaw=true.yaw)
        with self._lock, self.server.atomic():
            if image is not None and image is not self._image:
                self._image, self._texture = image, downscale(np.asarray(image)[..., :3], TEXTURE_MAX_SIDE)
            for role, geo in (("gt", true), ("prediction", pred)):
                if geo is None:
                    self.nodes[role].set_visible(False)
                else:
                    self._draw(self.nodes[role], role, geo)
            both = pred is not None and true is not None
            if both:
                self.prediction_up_at_gt.points = np.array([[[0.0, 0.0, 0.0], UP_ARROW_LENGTH * pred.up]])
            self.prediction_up_at_gt.visible = both
        return pred, true

    def _draw(self, nodes: CameraNodes, role: str, geo: camera.CameraGeometry) -> None:
        depth = IMAGE_PLANE_HALF_SIDE * geo.focal_n
        nodes.frame.position = self.positions[role]
        nodes.frame.wxyz = geo.wxyz
        f = nodes.frustum
        f.fov, f.aspect = geo.vfov, geo.width / geo.height
        f.scale = depth / f.compute_canonical_frustum_size()[2]  # viser sizes frustums by volume: pin the depth
        if self._textured[role] is not self._image:  # a hidden camera catches up when it shows again
            f.image, self._textured[role] = self._texture, self._image
        segment = geo.horizon_segment_px
        if segment is not None:
            nodes.horizon.points = geo.image_plane_points(segment, depth)[None]
        crossing = camera.image_plane_crossing(geo.up, depth)
        if crossing is None:
            end = ZENITH_RAY_LENGTH * geo.up
        else:
            distance = float(np.linalg.norm(crossing))
            end = crossing * min(ZENITH_RAY_BEYOND, ZENITH_RAY_LENGTH / distance)
            nodes.zenith_vp.position = crossing
        nodes.zenith_ray.points = np.array([[[0.0, 0.0, 0.0], end]])
        nodes.up.points = np.array([[[0.0, 0.0, 0.0], UP_ARROW_LENGTH * geo.up]])
        nodes.label.position = (UP_ARROW_LENGTH + 0.12) * geo.up
        nodes.set_visible(True)
        nodes.horizon.visible = segment is not None
        nodes.zenith_vp.visible = crossing is not None and float(np.linalg.norm(crossing)) <= ZENITH_RAY_LENGTH

    def remove(self) -> None:
        """Remove every node of this pair from the scene."""
        with self._lock, self.server.atomic():
            self.root.remove()
