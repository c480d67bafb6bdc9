"""Synthetic Manhattan scenes: determinism, exact ground truth, edges that are real and visible."""

import cv2
import numpy as np
import pytest

from ctrlc_core import camera
from ctrlc_core import lines as L
from ctrlc_core.data.synthetic import AXIS_X, AXIS_Z, NO_VP, VERTICAL, render_scene


def _vp_sines(scene, vps_index=None):
    """Sine of the angle between each edge and the direction from its midpoint to its VP
    (normalized coordinates; works for VPs at infinity). ``vps_index`` overrides the labels."""
    idx = scene.edge_vp_index if vps_index is None else vps_index
    e = camera.pixels_to_normalized(scene.edges_px.reshape(-1, 2, 2), scene.width, scene.height)
    d, m = e[:, 1] - e[:, 0], e.mean(axis=1)
    v = scene.vps[idx]
    to_vp = v[:, :2] - v[:, 2:3] * m
    cross = d[:, 0] * to_vp[:, 1] - d[:, 1] * to_vp[:, 0]
    return np.abs(cross) / (np.linalg.norm(d, axis=1) * np.linalg.norm(to_vp, axis=1))


def test_same_seed_same_scene_other_seed_other_scene():
    a, b, c = render_scene(3, 160, 120), render_scene(3, 160, 120), render_scene(4, 160, 120)
    assert np.array_equal(a.image, b.image)
    assert np.array_equal(a.edges_px, b.edges_px) and np.array_equal(a.edge_vp_index, b.edge_vp_index)
    assert (a.pitch, a.roll, a.yaw, a.vfov) == (b.pitch, b.roll, b.yaw, b.vfov)
    assert not np.array_equal(a.image, c.image)


@pytest.mark.parametrize("seed,size", [(0, (256, 256)), (1, (320, 240)), (2, (240, 320)), (5, (200, 100))])
def test_ground_truth_is_the_camera_module_geometry(seed, size):
    w, h = size
    s = render_scene(seed, w, h)
    assert s.image.shape == (h, w, 3) and s.image.dtype == np.uint8
    geo = camera.CameraGeometry(w, h, s.pitch, s.roll, s.vfov)
    assert s.camera == geo
    np.testing.assert_allclose(s.zenith_vp, geo.zenith_vp, atol=1e-12)
    np.testing.assert_allclose(s.horizon, geo.horizon, atol=1e-12)
    np.testing.assert_allclose(s.R, camera.rotation_world_to_camera(s.pitch, s.roll, s.yaw), atol=1e-12)
    np.testing.assert_allclose(s.K, camera.intrinsics_px(geo.focal_px, w, h), atol=1e-12)
    assert s.focal_px == pytest.approx(geo.focal_px)
    # GSV sampling ranges
    assert np.radians(40) <= s.vfov <= np.radians(80)
    assert np.radians(-30) <= s.pitch <= np.radians(40) and abs(s.roll) <= np.radians(20)
    # the horizontal VPs lie on the horizon
    for v in s.horizontal_vps:
        assert abs(v @ s.horizon) / (np.linalg.norm(v) * np.linalg.norm(s.horizon)) < 1e-9
    # back-projected with K^-1 the three VPs are orthogonal directions
    k_inv = np.linalg.inv(camera.intrinsics_normalized(geo.focal_n))
    dirs = camera.unit(s.vps @ k_inv.T)
    gram = dirs @ dirs.T
    np.testing.assert_allclose(np.abs(gram), np.eye(3), atol=1e-9)
    # the zenith direction is the official up vector
    np.testing.assert_allclose(camera.orient_up(dirs[0]), geo.up, atol=1e-9)


def test_explicit_camera_is_used_exactly():
    s = render_scene(7, 200, 150, pitch=0.1, roll=-0.2, vfov=1.0, yaw=0.3)
    assert (s.pitch, s.roll, s.vfov, s.yaw) == (0.1, -0.2, 1.0, 0.3)
    assert s.focal_px == pytest.approx(150 / (2 * np.tan(0.5)))


@pytest.mark.parametrize("seed,size", [(0, (512, 512)), (6, (640, 480)), (8, (300, 400))])
def test_every_labelled_edge_points_at_its_true_vp(seed, size):
    s = render_scene(seed, *size)
    w, h = size
    assert np.all(s.edges_px[:, [0, 2]] >= 0) and np.all(s.edges_px[:, [0, 2]] <= w - 1)
    assert np.all(s.edges_px[:, [1, 3]] >= 0) and np.all(s.edges_px[:, [1, 3]] <= h - 1)
    assert np.all(np.linalg.norm(s.edges_px[:, 2:] - s.edges_px[:, :2], axis=1) >= 10 - 1e-9)
    labelled = s.edge_vp_index >= 0
    assert labelled.sum() > 20
    sub = type(s)(**{**s.__dict__, "edges_px": s.edges_px[labelled], "edge_vp_index": s.edge_vp_index[labelled]})
    assert _vp_sines(sub).max() < 1e-9
    # the check discriminates: the other horizontal VP is far off for most x-axis edges
    on_x = sub.edge_vp_index == AXIS_X
    if on_x.sum() >= 5:
        wrong = np.where(on_x, AXIS_Z, sub.edge_vp_index)
        assert np.median(_vp_sines(sub, wrong)[on_x]) > 1e-3


def test_edge_counts_and_labels():
    counts = [len(render_scene(seed).edges_px) for seed in range(8)]
    assert np.median(counts) > 50
    s = render_scene(2)
    assert set(np.unique(s.edge_vp_index)) <= {VERTICAL, AXIS_X, AXIS_Z, NO_VP}
    assert {VERTICAL, AXIS_X, AXIS_Z} <= set(np.unique(s.edge_vp_index))


def test_without_clutter_every_edge_is_manhattan():
    for seed in range(4):
        s = render_scene(seed, 256, 256, clutter=False)
        assert len(s.edges_px) and np.all(s.edge_vp_index >= 0)


def _lsd_found_fraction(image, edges_px, tol_px=2.0, tol_deg=3.0):
    """Fraction of edges (> 20 px) whose midpoint lies within tol_px of a parallel LSD segment."""
    segs = L.detect_segments_px(image).astype(np.float64)
    gt = edges_px[np.linalg.norm(edges_px[:, 2:] - edges_px[:, :2], axis=1) > 20]
    mid = (gt[:, :2] + gt[:, 2:]) / 2
    d = camera.unit(gt[:, 2:] - gt[:, :2])
    sl = np.linalg.norm(segs[:, 2:] - segs[:, :2], axis=1)
    sd = (segs[:, 2:] - segs[:, :2]) / sl[:, None]
    t = np.clip(((mid[:, None] - segs[None, :, :2]) * sd[None]).sum(-1), 0, sl[None])
    dist = np.linalg.norm(mid[:, None] - (segs[None, :, :2] + t[..., None] * sd[None]), axis=-1)
    parallel = np.abs((d[:, None] * sd[None]).sum(-1)) > np.cos(np.radians(tol_deg))
    return float(((dist < tol_px) & parallel).any(axis=1).mean())


def test_rendered_edges_are_visible_in_the_image():
    """Most ground-truth edges are found by LSD where they are said to be: this fails if edges
    are listed that are occluded, not drawn or misplaced (shifted by 5 px they are not found)."""
    found, shifted = [], []
    for seed in range(4):
        s = render_scene(seed, noise=False)
        found.append(_lsd_found_fraction(s.image, s.edges_px))
        e = s.edges_px.reshape(-1, 2, 2)
        normal = camera.unit(e[:, 1] - e[:, 0])[:, ::-1] * np.array([1.0, -1.0])
        shifted.append(_lsd_found_fraction(s.image, (e + 5.0 * normal[:, None]).reshape(-1, 4)))
    assert np.mean(found) > 0.7, found
    assert np.mean(shifted) < 0.35, shifted


def _canvas(w=200, h=150):
    from ctrlc_core.data.raster import Canvas

    f = 100.0
    return Canvas(w, h, camera.intrinsics_px(f, w, h), np.eye(3), np.zeros(3))


def test_occluded_parts_of_an_edge_are_dropped():
    from ctrlc_core.data.raster import visible_edges

    cv = _canvas()
    wall = np.array([[[-10, -5, 10], [10, -5, 10], [10, 5, 10], [-10, 5, 10]]], float)  # z = 10 m, id 5
    post = np.array([[[-1, -5, 5], [1, -5, 5], [1, 5, 5], [-1, 5, 5]]], float)  # nearer, id 6, x in [-1, 1]
    cv.fill(cv.polygons(wall)[0], (100, 100, 100), 5)
    cv.fill(cv.polygons(post)[0], (200, 200, 200), 6)
    # a horizontal edge on the wall at y = 2 m crossing behind the post; another on a surface never drawn
    p0 = np.array([[-8.0, 2.0, 10.0], [-8.0, 1.0, 10.0]])
    p1 = np.array([[8.0, 2.0, 10.0], [8.0, 1.0, 10.0]])
    segs, src = visible_edges(cv, p0, p1, np.array([[5, -1], [9, -1]]), np.array([1.0, 1.0]))
    assert list(src) == [0, 0]
    xs = np.sort(segs[:, [0, 2]], axis=1)
    # the post spans x = 100 +- 100 * 1 / 5 = [80, 120] px; the wall edge is seen from 20 to 80 and 120 to 180 px
    np.testing.assert_allclose(xs[np.argsort(xs[:, 0])], [[20, 80], [120, 180]], atol=1.6)
    np.testing.assert_allclose(segs[:, [1, 3]], 75 + 100 * 2 / 10, atol=1e-9)


def test_near_plane_and_image_clipping_keep_edges_on_their_lines():
    from ctrlc_core.data.raster import visible_edges

    cv = _canvas()
    cv.ids[:] = 1
    p0 = np.array([[1.0, 1.0, -5.0], [-30.0, 0.5, 4.0]])  # starts behind the camera; leaves the image
    p1 = np.array([[1.0, 1.0, 20.0], [30.0, 0.5, 4.0]])
    segs, src = visible_edges(cv, p0, p1, np.array([[1, -1], [1, -1]]), np.ones(2))
    assert sorted(src) == [0, 1]
    s0, s1 = segs[np.argsort(src)]
    # edge 0 lies on the image line through the VP of +z (the principal point) and (x, y) = (1, 1) m
    for x, y in (s0[:2], s0[2:]):
        assert abs((x - 100) - (y - 75)) < 1e-9
    assert min(s0[0], s0[2]) >= 0 and max(s0[0], s0[2]) <= 199 and max(s0[1], s0[3]) <= 149
    np.testing.assert_allclose(sorted([s1[0], s1[2]]), [0, 199], atol=1e-9)
    np.testing.assert_allclose([s1[1], s1[3]], 75 + 100 * 0.5 / 4)


def test_features_too_thin_to_see_make_no_edges():
    from ctrlc_core.data.raster import visible_edges

    cv = _canvas()
    cv.ids[:] = 1
    p0, p1 = np.array([[-5.0, 1.0, 10.0]]), np.array([[5.0, 1.0, 10.0]])
    # 0.1 m at 10 m with f = 100 px is 1 px: dropped; 0.5 m is 5 px: kept
    assert len(visible_edges(cv, p0, p1, np.array([[1, -1]]), np.array([0.1]))[0]) == 0
    assert len(visible_edges(cv, p0, p1, np.array([[1, -1]]), np.array([0.5]))[0]) == 1


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="size"):
        render_scene(0, 4, 4)
    with pytest.raises(ValueError, match="vfov"):
        render_scene(0, 64, 64, vfov=4.0)


def test_the_city_does_not_depend_on_the_image_size():
    """Same seed and camera at two sizes: the same world, so the small image is the big one shrunk."""
    big = render_scene(12, 512, 384, noise=False)
    small = render_scene(12, 256, 192, noise=False)
    shrunk = cv2.resize(big.image, (256, 192), interpolation=cv2.INTER_AREA).astype(float)
    other = cv2.resize(render_scene(13, 512, 384, noise=False).image, (256, 192), interpolation=cv2.INTER_AREA).astype(float)
    same = np.abs(shrunk - small.image).mean()
    assert same < 6.0 and same < 0.4 * np.abs(other - small.image).mean(), same


def test_render_without_edges_gives_the_same_image_and_camera():
    full = render_scene(seed=6, width=160, height=120, pitch=0.1, roll=-0.1, vfov=1.0)
    bare = render_scene(seed=6, width=160, height=120, pitch=0.1, roll=-0.1, vfov=1.0, edges=False)
    assert np.array_equal(full.image, bare.image) and full.camera == bare.camera and len(full.edges_px) > 0
    assert bare.edges_px.shape == (0, 4) and bare.edge_vp_index.shape == (0,)
