"""Image sources of the viewers: fixed images keep their camera, re-rendered ones follow the camera asked for."""

from __future__ import annotations

import numpy as np
import pytest

from ctrlc_core import camera
from ctrlc_core.data import view_sources as vs
from ctrlc_core.data.formats import load_york_urban
from ctrlc_core.data.panorama import perspective_from_equirect
from ctrlc_core.data.synthetic import render_scene
from ctrlc_core.imageio import ImageError, load_image


def test_synthetic_source_starts_at_the_seeds_camera_and_renders_any_other():
    src = vs.SyntheticSource(4)
    first = render_scene(seed=4, width=640, height=480)
    assert src.regenerates and src.initial == camera.CameraGeometry(640, 480, first.pitch, first.roll, first.vfov, first.yaw)
    view = src.view(0.1, -0.2, 1.1, 0.5)
    assert view.gt == camera.CameraGeometry(640, 480, 0.1, -0.2, 1.1, 0.5)
    assert np.array_equal(view.image, render_scene(seed=4, width=640, height=480, pitch=0.1, roll=-0.2, vfov=1.1, yaw=0.5).image)


def test_panorama_source_crops_at_the_camera(panorama_dir):
    path = sorted(panorama_dir.glob("*.jpg"))[0]
    src = vs.panorama_source(path)
    assert src.regenerates and src.initial.pitch == 0 and np.isclose(np.degrees(src.initial.vfov), 60)
    view = src.view(0.2, 0.1, 0.9, -1.0)
    image, geo = perspective_from_equirect(load_image(path, max_side=None).rgb, 640, 480, 0.9, 0.2, 0.1, -1.0)
    assert np.array_equal(view.image, image)
    assert view.gt == camera.CameraGeometry(640, 480, geo.pitch, geo.roll, geo.vfov, -1.0)


def test_york_urban_source_has_the_records_gt_and_says_how_far_the_centred_horizon_is(yud_dir):
    src = vs.york_urban_source(yud_dir / "gt.csv", 3)
    rec = load_york_urban(yud_dir / "gt.csv")[3]
    assert not src.regenerates and src.view(0.0, 0.0, 1.0).gt is src.gt
    assert np.allclose([src.gt.pitch, src.gt.roll, src.gt.vfov], [rec.pitch, rec.roll, rec.vfov])
    assert np.allclose(src.gt.up, rec.up)
    shift = np.abs(camera.horizon_border_points_px(rec.horizon, 640, 480) - src.gt.horizon_px).max()
    assert f"within {shift:.1f} px of the exact one" in src.note and 0.5 < shift < 30
    with pytest.raises(ValueError, match=r"index 51 out of range \(0\.\.50\)"):
        vs.york_urban_source(yud_dir / "gt.csv", 51)


def test_loaders_fail_with_one_line(tmp_path):
    (tmp_path / "flat.png").write_bytes(b"")
    with pytest.raises(ImageError, match="empty file"):
        vs.image_file_source(tmp_path / "flat.png")
    import cv2

    cv2.imwrite(str(tmp_path / "wide.png"), np.zeros((100, 150, 3), np.uint8))
    with pytest.raises(ValueError, match=r"not an equirectangular panorama \(150x100 px, expected 2:1\)"):
        vs.panorama_source(tmp_path / "wide.png")
    with pytest.raises(ValueError, match="no_such.csv"):
        vs.york_urban_source(tmp_path / "no_such.csv", 0)


def test_fixed_image_source_keeps_the_original_size(tmp_path):
    import cv2

    cv2.imwrite(str(tmp_path / "big.png"), np.full((1500, 4500, 3), 90, np.uint8))
    src = vs.image_file_source(tmp_path / "big.png")
    assert (src.width, src.height) == (4500, 1500) and max(src.image.shape[:2]) <= 2048 and src.gt is None
