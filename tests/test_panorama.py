"""Equirectangular -> perspective crops: the convention and the exact ground truth."""

import cv2
import numpy as np
import pytest

from ctrlc_core import camera
from ctrlc_core.data import panorama as P

RED, GREEN = (255, 0, 0), (0, 255, 0)


def grid_pano(wp=2048, hp=1024):
    """Black panorama with the equator in red and meridians every 30° in green (2 px wide)."""
    pano = np.zeros((hp, wp, 3), np.uint8)
    for lon in np.radians(np.arange(-180, 180, 30)):
        c = (lon + np.pi) / (2 * np.pi) * wp - 0.5
        pano[:, [int(np.floor(c)) % wp, int(np.ceil(c)) % wp]] = GREEN
    pano[[hp // 2 - 1, hp // 2]] = RED
    return pano


def test_direction_pixel_round_trip_and_landmarks():
    wp, hp = 360, 180
    col, row = P.directions_to_equirect(np.array([[0, 0, 1.0], [1, 0, 0], [0, -1, 0], [0, 0, -1]]), wp, hp)
    np.testing.assert_allclose(col[:2], [wp / 2 - 0.5, 3 * wp / 4 - 0.5])  # ahead = middle, right = 3/4
    np.testing.assert_allclose(row[[0, 1]], hp / 2 - 0.5)  # the horizon between the middle rows
    assert row[2] == pytest.approx(-0.5)  # straight up: top edge of row 0
    rng = np.random.default_rng(0)
    d = camera.unit(rng.normal(size=(100, 3)))
    np.testing.assert_allclose(P.equirect_to_directions(*P.directions_to_equirect(d, wp, hp), wp, hp), d, atol=1e-12)


def test_pose_convention_optical_axis():
    # pixel (W/2, H/2) is the principal point; it looks at longitude -yaw and latitude +pitch
    rays = P.view_rays(8, 6, 1.0, np.radians(20), np.radians(5), np.radians(30))
    axis = camera.unit(rays[3, 4])
    assert np.degrees(np.arctan2(axis[0], axis[2])) == pytest.approx(-30, abs=1e-9)
    assert np.degrees(np.arcsin(-axis[1])) == pytest.approx(20, abs=1e-9)
    # positive roll raises the right end of the horizon: the right border looks lower in the world
    rays = P.view_rays(8, 6, 1.0, 0.0, np.radians(10), 0.0)
    assert -rays[3, 7, 1] < -rays[3, 0, 1]


@pytest.mark.parametrize("pitch_deg,roll_deg,vfov_deg,yaw_deg,size", [
    (15, 10, 70, 0, (256, 192)),
    (-25, -18, 50, 123, (192, 256)),
    (5, 0, 80, -170, (300, 200)),  # looks across the longitude seam
])
def test_crop_horizon_and_meridians_match_ground_truth(pitch_deg, roll_deg, vfov_deg, yaw_deg, size):
    pano = grid_pano()
    w, h = size
    view, geo = P.perspective_from_equirect(pano, w, h, np.radians(vfov_deg), np.radians(pitch_deg),
                                            np.radians(roll_deg), np.radians(yaw_deg))
    assert view.shape == (h, w, 3) and view.dtype == np.uint8
    assert geo == camera.CameraGeometry.from_degrees(w, h, pitch_deg, roll_deg, vfov_deg)
    # the equator is the GT horizon
    (x0, y0), (x1, y1) = camera.horizon_border_points_px(geo.horizon, w, h)
    ys, xs = np.nonzero((view[..., 0] > 128) & (view[..., 1] < 100))
    assert len(xs) > w / 2
    normal = np.array([y0 - y1, x1 - x0]) / np.hypot(x1 - x0, y1 - y0)
    dist = np.abs((xs - x0) * normal[0] + (ys - y0) * normal[1])
    assert dist.max() < 1.5, dist.max()
    # every meridian is a straight line through the GT zenith VP
    green = ((view[..., 1] > 128) & (view[..., 0] < 100)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(green)
    vp = geo.zenith_vp
    checked = 0
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < 40:
            continue
        pts = np.column_stack(np.nonzero(labels == k)[::-1]).astype(np.float32)
        vx, vy, cx, cy = cv2.fitLine(pts, cv2.DIST_L2, 0, 0.01, 0.01).ravel()
        centre = camera.pixels_to_normalized(np.array([cx, cy]), w, h)
        to_vp = vp[:2] - vp[2] * centre
        sin = abs(vx * to_vp[1] - vy * to_vp[0]) / np.linalg.norm(to_vp)
        assert sin < np.sin(np.radians(1.0)), (k, np.degrees(np.arcsin(sin)))
        checked += 1
    assert checked >= 1


def test_crop_is_continuous_across_the_seam_and_matches_a_rotated_panorama():
    rng = np.random.default_rng(1)
    pano = cv2.resize(rng.integers(0, 255, (32, 64, 3), dtype=np.uint8), (512, 256), interpolation=cv2.INTER_LINEAR)
    a, _ = P.perspective_from_equirect(pano, 96, 64, 1.0, 0.1, 0.05, np.radians(180))  # straddles the seam
    rolled = np.roll(pano, 256, axis=1)  # turn the world by 180°: now the same view has yaw 0
    b, _ = P.perspective_from_equirect(rolled, 96, 64, 1.0, 0.1, 0.05, 0.0)
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 2


def test_views_over_the_pole_are_clean():
    pano = np.zeros((256, 512), np.uint8)
    pano[:50] = 200  # a bright polar cap down to latitude 55°; the view (corners included) sees above 62°
    view, _ = P.perspective_from_equirect(pano, 64, 64, np.radians(40), np.radians(89.9), 0.0)
    assert view.min() >= 190  # no dark seam from the wrap-around


def test_bad_input():
    with pytest.raises(ValueError, match="vfov"):
        P.perspective_from_equirect(np.zeros((8, 16), np.uint8), 4, 4, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="panorama"):
        P.perspective_from_equirect(np.zeros((8,), np.uint8), 4, 4, 1.0, 0.0, 0.0)
