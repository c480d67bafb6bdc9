import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from ctrlc_core import camera
from ctrlc_core.data.formats import read_official_list, read_york_urban_csv
from ctrlc_core.labels import point_line_distance

angles = st.floats(-89.0, 89.0)
fovs = st.floats(10.0, 150.0)
aspects = st.floats(0.5, 2.0)


def _size(aspect: float) -> tuple[int, int]:
    height = 480
    return max(2, int(round(height * aspect))), height


@settings(max_examples=300, deadline=None)
@given(pitch=angles, roll=angles, vfov=fovs, aspect=aspects)
def test_round_trips(pitch, roll, vfov, aspect):
    width, height = _size(aspect)
    cam = camera.CameraGeometry.from_degrees(width, height, pitch, roll, vfov)
    p, r = np.radians(pitch), np.radians(roll)

    # FoV <-> focal (px and normalized)
    assert np.isclose(camera.vfov_from_focal_px(cam.focal_px, height), cam.vfov)
    assert np.isclose(camera.vfov_from_focal_normalized(cam.focal_n, width, height), cam.vfov)
    # up <-> pitch, roll
    assert np.allclose(camera.pitch_roll_from_up(cam.up), (p, r), atol=1e-9)
    # zenith VP <-> up, horizon <-> up, both back to pitch and roll through the FoV
    assert np.allclose(camera.up_from_zenith_vp(cam.zenith_vp, cam.focal_n), cam.up, atol=1e-9)
    assert np.allclose(camera.up_from_zenith_vp(-cam.zenith_vp, cam.focal_n), cam.up, atol=1e-9)
    assert np.allclose(camera.up_from_horizon(-cam.horizon, cam.focal_n), cam.up, atol=1e-9)
    assert np.allclose(camera.pitch_roll_from_zenith_vp(cam.zenith_vp, cam.vfov, width, height), (p, r), atol=1e-8)
    assert np.allclose(camera.pitch_roll_from_horizon(cam.horizon, cam.vfov, width, height), (p, r), atol=1e-8)
    # horizon <-> its border points in pixels
    border = cam.horizon_px
    assert border[0, 0] == 0 and border[1, 0] == width
    back = camera.horizon_from_border_points_px(border, width, height)
    assert abs(abs(back @ cam.horizon) - 1.0) < 1e-9
    # the zenith VP is the pole of the horizon: horizon = K^-T K^-1 zenith
    k_n = camera.intrinsics_normalized(cam.focal_n)
    assert abs(abs(camera.horizon_from_zenith_vp(cam.zenith_vp, k_n) @ cam.horizon) - 1.0) < 1e-9


@settings(max_examples=100, deadline=None)
@given(pitch=angles, roll=angles, yaw=st.floats(-180, 180))
def test_proper_rotation_matches_official_matrix(pitch, roll, yaw):
    p, r, y = np.radians([pitch, roll, yaw])
    rot = camera.rotation_world_to_camera(p, r, y)
    assert np.isclose(np.linalg.det(rot), 1.0)
    assert np.allclose(rot @ rot.T, np.eye(3))
    official = camera.official_rotation(p, r, y)
    assert np.allclose(rot @ [0.0, -1.0, 0.0], official[:, 1])
    assert np.allclose(official[:, 1], camera.up_from_pitch_roll(p, r))


def test_sign_conventions():
    # looking up (pitch > 0): the zenith VP is above the image, the horizon below the centre
    cam = camera.CameraGeometry.from_degrees(640, 480, 10.0, 0.0, 60.0)
    assert cam.zenith_vp_px[1] < 0
    assert np.all(cam.horizon_px[:, 1] > 240)
    # roll > 0: the right end of the horizon rises on screen
    cam = camera.CameraGeometry.from_degrees(640, 480, 0.0, 10.0, 60.0)
    assert cam.horizon_px[1, 1] < cam.horizon_px[0, 1]
    # non-square: the normalized short side spans [-1, 1]
    assert np.allclose(camera.pixels_to_normalized([[0, 0], [640, 480]], 640, 480), [[-4 / 3, -1], [4 / 3, 1]])
    assert np.allclose(camera.pixels_to_normalized([[0, 0], [480, 640]], 480, 640), [[-1, -4 / 3], [1, 4 / 3]])


def test_vp_at_infinity_is_homogeneous():
    cam = camera.CameraGeometry.from_degrees(640, 480, 0.0, 12.0, 60.0)
    vp = cam.zenith_vp
    assert np.all(np.isfinite(vp)) and abs(vp[2]) < 1e-15 and np.isclose(np.linalg.norm(vp), 1.0)
    assert cam.zenith_vp_px is None
    assert np.all(np.isnan(camera.dehomogenize(vp)))
    assert np.allclose(camera.pitch_roll_from_zenith_vp(vp, cam.vfov, 640, 480), (0.0, np.radians(12.0)))


def test_horizon_border_y_torch_matches_numpy_and_is_finite_when_vertical():
    lines = np.array([[0.1, 0.9, -0.2], [0.3, -0.8, 0.1], [1.0, 0.0, 0.3]])
    left_np, right_np = camera.horizon_border_y(lines)
    left_t, right_t = camera.horizon_border_y(torch.tensor(lines))
    assert np.allclose(left_t.numpy(), left_np) and np.allclose(right_t.numpy(), right_np)
    assert np.all(np.isfinite(left_np)) and np.all(np.isfinite(right_np))
    # the line's sign does not matter
    assert np.allclose(camera.horizon_border_y(-lines[:2])[0], left_np[:2])


def test_official_gsv_list_pseudo_vps_lie_on_the_horizon(official_fixture_dir):
    rows = read_official_list(official_fixture_dir / "gsv_test_20210313.csv")
    assert len(rows) == 1333

    def angles_deg(roll_sign: float) -> np.ndarray:
        out = []
        for row in rows:
            cam = camera.CameraGeometry.from_focal_px(640, 640, np.radians(row.pitch_deg), roll_sign * np.radians(row.roll_deg), row.focal_px)
            pts = np.concatenate([camera.pixels_to_normalized(row.pseudo_vps_px, 640, 640), np.ones((2, 1))], axis=1)
            out.append(np.degrees(np.arcsin(point_line_distance(cam.horizon, pts)[0])))
        return np.concatenate(out)

    ours = angles_deg(1.0)
    flipped = angles_deg(-1.0)
    assert np.median(ours) < 1.5
    assert np.median(flipped) > 3 * np.median(ours)
    # FoV column agrees with the focal column through our vfov <-> focal conversion
    assert max(abs(np.degrees(camera.vfov_from_focal_px(r.focal_px, 640)) - r.vfov_deg) for r in rows) < 1e-6


def test_york_urban_horizon_from_zenith_matches_horizontal_vps(yud_dir):
    records = read_york_urban_csv(yud_dir / "gt.csv")
    assert len(records) == 51
    worst_px = 0.0
    for rec in records:
        through_vps = camera.unit(np.cross(*rec.horizontal_vps))
        a = camera.horizon_border_points_px(rec.horizon, rec.width, rec.height)
        b = camera.horizon_border_points_px(through_vps, rec.width, rec.height)
        worst_px = max(worst_px, float(np.abs(a - b).max()))
        # and the zenith direction is recovered from its VP
        assert abs(abs(rec.direction_from_point(rec.zenith_vp) @ rec.zenith_dir) - 1.0) < 1e-12
    assert worst_px < 0.05


# ---------------------------------------------------------------------------------------------
# The y-up world pose, quaternions, horizontal FoV, the image plane (the viewers' geometry)
# ---------------------------------------------------------------------------------------------


def _qmul(a, b):
    """Hamilton product of (w, x, y, z) quaternions, written out (independent of scipy)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _axis_quat(axis, angle):
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * np.asarray(axis, float)])


@settings(max_examples=200, deadline=None)
@given(pitch=angles, roll=st.floats(-179.0, 179.0), yaw=st.floats(-180.0, 180.0))
def test_camera_to_world_in_the_y_up_world(pitch, roll, yaw):
    p, r, y = np.radians([pitch, roll, yaw])
    rot = camera.rotation_camera_to_world(p, r, y)
    assert np.isclose(np.linalg.det(rot), 1.0) and np.allclose(rot @ rot.T, np.eye(3))
    # world up seen from the camera is the up vector: written out, not from up_from_pitch_roll
    up_cam = [-np.sin(r) * np.cos(p), -np.cos(r) * np.cos(p), np.sin(p)]
    assert np.allclose(rot @ up_cam, [0.0, 1.0, 0.0], atol=1e-12)
    # the optical axis: elevation = pitch; positive yaw turns it towards -x (left); zero pose looks down -z
    assert np.allclose(rot @ [0, 0, 1], [-np.sin(y) * np.cos(p), np.sin(p), -np.cos(y) * np.cos(p)], atol=1e-12)
    # positive roll tips the camera's x axis (image right) below the horizon: the horizon rises on the right
    assert np.isclose((rot @ [1, 0, 0])[1], -np.sin(r) * np.cos(p), atol=1e-12)
    # quaternion: scipy's matrix -> (w, x, y, z) against the product of axis-angle quaternions
    # Ry(yaw) Rx(pitch) Rz(-roll) Rx(pi)
    q = _qmul(_qmul(_qmul(_axis_quat([0, 1, 0], y), _axis_quat([1, 0, 0], p)), _axis_quat([0, 0, 1], -r)), _axis_quat([1, 0, 0], np.pi))
    wxyz = camera.quaternion_wxyz_from_matrix(rot)
    assert wxyz[0] >= 0 and np.isclose(np.linalg.norm(wxyz), 1.0)
    assert np.isclose(abs(wxyz @ q), 1.0, atol=1e-9)
    assert np.allclose(camera.matrix_from_quaternion_wxyz(wxyz), rot, atol=1e-9)
    geo = camera.CameraGeometry(640, 480, p, r, 1.0, y)
    assert np.allclose(geo.wxyz, wxyz) and np.allclose(geo.camera_to_world, rot)
    # yaw moves the world pose only
    assert np.allclose(geo.horizon, camera.CameraGeometry(640, 480, p, r, 1.0).horizon)


def test_quaternions_batch_and_canonical_sign():
    rots = np.stack([camera.rotation_camera_to_world(*a) for a in np.radians([[0, 0, 0], [10, -20, 30], [-50, 170, -90]])])
    q = camera.quaternion_wxyz_from_matrix(rots)
    assert q.shape == (3, 4) and np.all(q[:, 0] >= 0)
    assert np.allclose(q[0], [0.0, 1.0, 0.0, 0.0])  # zero pose: 180° about x
    assert np.allclose(camera.matrix_from_quaternion_wxyz(-2.0 * q), rots)  # any norm, either sign


@settings(max_examples=200, deadline=None)
@given(pitch=st.floats(-89.9, 89.9), roll=st.floats(-179.9, 179.9))
def test_pitch_roll_from_up_beyond_90_degrees_of_roll(pitch, roll):
    p, r = np.radians([pitch, roll])
    up = [-np.sin(r) * np.cos(p), -np.cos(r) * np.cos(p), np.sin(p)]
    got_p, got_r = camera.pitch_roll_from_up(3.0 * np.array(up))
    assert np.isclose(got_p, p, atol=1e-9)
    assert np.isclose(np.angle(np.exp(1j * (got_r - r))), 0.0, atol=1e-9)


def test_pitch_roll_from_up_at_the_poles_and_batched():
    assert np.allclose(camera.pitch_roll_from_up(np.array([0.0, 0.0, 2.0])), (np.pi / 2, 0.0))
    assert np.allclose(camera.pitch_roll_from_up(np.array([0.0, 0.0, -1.0])), (-np.pi / 2, 0.0))
    ups = camera.up_from_pitch_roll(np.radians([10.0, -20.0, 30.0]), np.radians([0.0, 135.0, -100.0]))
    p, r = camera.pitch_roll_from_up(ups)
    assert np.allclose(np.degrees(p), [10, -20, 30]) and np.allclose(np.degrees(r), [0, 135, -100])


@settings(max_examples=100, deadline=None)
@given(vfov=fovs, aspect=aspects)
def test_horizontal_fov(vfov, aspect):
    width, height = _size(aspect)
    f_px = height / (2 * np.tan(np.radians(vfov) / 2))
    hfov = camera.hfov_from_vfov(np.radians(vfov), width, height)
    assert np.isclose(hfov, 2 * np.arctan(width / (2 * f_px)))  # the definition, through the focal length
    assert np.isclose(camera.vfov_from_hfov(hfov, width, height), np.radians(vfov))
    assert np.isclose(camera.CameraGeometry.from_degrees(width, height, 0, 0, vfov).hfov, hfov)


@settings(max_examples=200, deadline=None)
@given(pitch=st.floats(-60.0, 60.0), roll=st.floats(-45.0, 45.0), vfov=st.floats(20.0, 120.0), depth=st.floats(0.1, 3.0))
def test_image_plane_points_and_the_zenith_crossing(pitch, roll, vfov, depth):
    geo = camera.CameraGeometry.from_degrees(640, 480, pitch, roll, vfov)
    f = 480 / (2 * np.tan(np.radians(vfov) / 2))
    pts = np.array([[0.0, 0.0], [640.0, 480.0], [123.4, 56.7]])
    plane = geo.image_plane_points(pts, depth)
    assert np.allclose(plane[:, 2], depth)
    assert np.allclose(f * plane[:, :2] / plane[:, 2:] + [320, 240], pts)  # the pinhole projection
    # the horizon's border points lie on the plane through the camera centre perpendicular to up
    assert np.allclose(geo.image_plane_points(geo.horizon_px, depth) @ geo.up, 0.0, atol=1e-9)
    crossing = camera.image_plane_crossing(geo.up, depth)
    if abs(pitch) < 1e-3:  # at (nearly) zero pitch the VP is at infinity, or too far to compare
        assert (crossing is None) == (abs(geo.up[2]) < 1e-9)
        return
    assert np.allclose(camera.image_plane_crossing(-geo.up, depth), crossing)
    assert np.isclose(crossing[2], depth) and np.isclose(abs(camera.unit(crossing) @ geo.up), 1.0)
    # projected, it is the zenith VP, written out: (W/2 - f sin r / tan p, H/2 - f cos r / tan p)
    p, r = np.radians([pitch, roll])
    expected = [320 - f * np.sin(r) / np.tan(p), 240 - f * np.cos(r) / np.tan(p)]
    assert np.allclose(f * crossing[:2] / crossing[2] + [320, 240], expected, rtol=1e-7, atol=1e-6)
    assert np.allclose(geo.zenith_vp_px, expected, rtol=1e-7, atol=1e-6)


@settings(max_examples=300, deadline=None)
@given(pitch=st.floats(-60.0, 60.0), roll=st.floats(-100.0, 100.0), vfov=st.floats(20.0, 120.0), aspect=aspects)
def test_horizon_segment_in_image(pitch, roll, vfov, aspect):
    width, height = _size(aspect)
    geo = camera.CameraGeometry.from_degrees(width, height, pitch, roll, vfov)
    seg = geo.horizon_segment_px
    # brute force: points of the horizon (through its border points, or vertical) that fall inside
    a, b, c = geo.horizon @ camera.normalization_matrix(width, height)
    if abs(b) > abs(a):
        xs = np.linspace(-width, 2 * width, 300001)
        pts = np.stack([xs, -(a * xs + c) / b], axis=1)
    else:
        ys = np.linspace(-height, 2 * height, 300001)
        pts = np.stack([-(b * ys + c) / a, ys], axis=1)
    inside = pts[(pts[:, 0] >= 0) & (pts[:, 0] <= width) & (pts[:, 1] >= 0) & (pts[:, 1] <= height)]
    if len(inside) < 2:
        assert seg is None or np.linalg.norm(seg[1] - seg[0]) < 0.05 * width
        return
    assert seg is not None
    tol = 3 * 3 * max(width, height) / 300000 + 1e-6
    assert np.allclose(np.sort(seg, axis=0), np.sort(inside[[0, -1]], axis=0), atol=tol)
    assert np.allclose(seg @ [a, b] + c, 0.0, atol=1e-9 * max(width, height))
    if abs(b) > abs(a):
        assert seg[0, 0] <= seg[1, 0]  # left to right
    # where the horizon crosses both side borders inside the image it is the border points
    if np.all((geo.horizon_px[:, 1] >= 0) & (geo.horizon_px[:, 1] <= height)):
        assert np.allclose(seg, geo.horizon_px, atol=1e-6)


def test_horizon_segment_misses_the_image():
    geo = camera.CameraGeometry.from_degrees(640, 480, 60.0, 0.0, 20.0)  # the horizon far below the image
    assert geo.horizon_px[0, 1] > 480 and geo.horizon_segment_px is None
def test_vp_directions_are_the_world_axes_seen_from_the_camera():
    """The true horizontal VPs of a rendered scene are K_n R e_x and K_n R e_z: their directions
    must be ±R e_x, ±R e_z (the renderer's own rotation), pointing forward."""
    from ctrlc_core.data.synthetic import render_scene

    scene = render_scene(seed=3, width=96, height=64, pitch=0.2, roll=-0.1, vfov=1.0, yaw=0.7)
    k_n = camera.intrinsics_normalized(scene.camera.focal_n)
    dirs = camera.vp_directions(scene.horizontal_vps, k_n)
    for d, axis in zip(dirs, (scene.R[:, 0], scene.R[:, 2])):
        assert d[2] >= 0 and np.linalg.norm(d) == pytest.approx(1.0)
        assert abs(d @ axis) == pytest.approx(1.0, abs=1e-9)
    # a VP at infinity keeps its direction in the image plane
    np.testing.assert_allclose(camera.vp_directions(np.array([0.6, 0.8, 0.0]), k_n), [0.6, 0.8, 0.0], atol=1e-12)


def test_vp_to_pixels_broadcasts_like_one_vp_at_a_time():
    rng = np.random.default_rng(1)
    vps = np.concatenate([rng.normal(size=(20, 3)), [[1.0, 2.0, 0.0], [0.0, 0.0, 1.0], [0.2, 0.1, -1e-12]]])
    points, dirs = camera.vp_to_pixels(vps.reshape(23, 1, 3), 640, 480)
    assert points.shape == dirs.shape == (23, 1, 2)
    for v, p, d in zip(vps, points[:, 0], dirs[:, 0]):
        # by hand: x_px = x_n / s + W/2 with s = 2 / min(W, H)
        if abs(v[2]) > 1e-9:
            np.testing.assert_allclose(p, v[:2] / v[2] * 240 + [320, 240], rtol=1e-12)
            np.testing.assert_allclose(d, v[:2] * np.sign(v[2]) / max(np.linalg.norm(v[:2]), 1e-12), atol=1e-12)
        else:
            assert np.isnan(p).all()
            np.testing.assert_allclose(d, v[:2] / max(np.linalg.norm(v[:2]), 1e-12), atol=1e-12)


@pytest.mark.parametrize("roll_deg", [120.0, -135.0])
def test_vp_paths_fold_upside_down_cameras_as_documented(roll_deg):
    """Beyond |roll| = 90 deg the zenith-VP and horizon paths return the upright camera with the
    same VP: roll -/+ 180 deg, pitch negated (pitch_roll_from_up itself stays exact)."""
    pitch, f = np.radians(10.0), 1.5
    up = camera.up_from_pitch_roll(pitch, np.radians(roll_deg))
    assert np.allclose(np.degrees(camera.pitch_roll_from_up(up)), [10.0, roll_deg])
    folded = [-10.0, roll_deg - 180.0 if roll_deg > 0 else roll_deg + 180.0]
    for got in (camera.pitch_roll_from_up(camera.up_from_zenith_vp(camera.zenith_vp_from_up(up, f), f)),
                camera.pitch_roll_from_up(camera.up_from_horizon(camera.horizon_from_up(up, f), f))):
        assert np.allclose(np.degrees(got), folded)
