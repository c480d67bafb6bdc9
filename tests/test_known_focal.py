"""Known intrinsics (--focal-px / --vfov-deg / --exif, KnownFocal), the EXIF focal, and the
confidence / focal_source fields of Calibration and its JSON."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
import torch
from PIL import Image

from apps import cli
from ctrlc_core import calibrate as C
from ctrlc_core import camera
from ctrlc_core import imageio as IO
from ctrlc_core.calibration import KnownFocal, calibration_from_geometry, with_known_focal
from ctrlc_core.data.demo_scene import load_demo_scene
from ctrlc_core.model import CTRLC, get_config


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    d = tmp_path_factory.mktemp("known")
    rgb = load_demo_scene().image
    plain = d / "plain.jpg"
    cv2.imwrite(str(plain), rgb[:, :, ::-1])
    tagged = d / "tagged.jpg"
    exif = Image.Exif()
    exif.get_ifd(0x8769)[0xA405] = 28  # FocalLengthIn35mmFilm
    Image.fromarray(rgb).save(tagged, exif=exif)
    return d, rgb


def test_exif_tags_to_pixels_by_hand():
    w, h = 4032, 3024
    assert IO.focal_px_from_exif_tags({0xA405: 26}, w, h)[0] == pytest.approx(26 * 5040 / math.hypot(36, 24))
    # focal length 4.25 mm at 1000 px/cm (unit 3) recorded for a 4000-pixel-wide original, image now 2000 wide
    tags = {0x920A: 4.25, 0xA20E: 1000.0, 0xA210: 3, 0xA002: 4000, 0xA003: 3000}
    assert IO.focal_px_from_exif_tags(tags, 2000, 1500)[0] == pytest.approx(4.25 * 100 * 0.5)
    assert IO.focal_px_from_exif_tags({0x920A: 4.25}, w, h)[0] is None  # no sensor information
    assert IO.focal_px_from_exif_tags({}, w, h) == (None, "no focal length in EXIF")
    assert IO.focal_px_from_exif_tags({0xA405: 0}, w, h)[0] is None


def test_exif_focal_from_a_jpeg_file(demo):
    d, rgb = demo
    h, w = rgb.shape[:2]
    f, how = IO.exif_focal_px(d / "tagged.jpg", w, h)
    assert f == pytest.approx(28 * math.hypot(w, h) / math.hypot(36, 24)) and "35mm" in how.replace(" ", "")
    assert IO.exif_focal_px(d / "plain.jpg", w, h)[0] is None
    assert IO.exif_focal_px(d / "missing.jpg", w, h)[0] is None


def test_known_focal_validation_and_resolution():
    for kw in ({}, {"focal_px": 500.0, "vfov_deg": 50.0}, {"focal_px": -1.0}, {"vfov_deg": 180.0}, {"focal_px": float("nan")}):
        with pytest.raises(ValueError):
            KnownFocal(**kw)
    assert KnownFocal(focal_px=512.0).resolve(640, 480) == (512.0, "given", "")
    f, source, _ = KnownFocal(vfov_deg=60.0).resolve(640, 480)
    assert source == "given" and f == pytest.approx(240.0 / math.tan(math.radians(30.0)))
    assert KnownFocal(exif=True).resolve(640, 480, None)[:2] == (None, "estimated")


def test_with_known_focal_recomputes_the_angles_from_the_same_zenith():
    geo = camera.CameraGeometry.from_degrees(640, 480, 12.0, -4.0, 70.0)
    cal = calibration_from_geometry(geo.zenith_vp, geo.horizon, math.radians(55.0), 640, 480, segments_px=np.zeros((0, 4)),
                                    vline_scores=np.zeros(0), hline_scores=np.zeros(0), vline_labels=np.zeros(0, np.int8),
                                    hline_labels=np.zeros(0, np.int8), method="network")
    out = with_known_focal(cal, geo.focal_px, "given")
    assert out.focal_source == "given" and out.focal_px == pytest.approx(geo.focal_px)
    assert out.pitch_deg == pytest.approx(12.0, abs=1e-6) and out.roll_deg == pytest.approx(-4.0, abs=1e-6)
    assert np.allclose(out.zenith_vp, cal.zenith_vp) and np.allclose(out.horizon, cal.horizon)
    assert cal.pitch_deg != pytest.approx(12.0, abs=0.1)  # with 55° instead of 70° the pitch was off


def test_classical_route_with_a_known_focal(demo):
    d, rgb = demo
    h = rgb.shape[0]
    free = C.classical_calibrate(rgb)
    given = C.ClassicalCalibrator(focal=KnownFocal(focal_px=700.0)).calibrate(rgb)
    assert free.focal_source == "estimated" and given.focal_source == "given"
    assert given.focal_px == pytest.approx(700.0) and given.vfov_deg == pytest.approx(math.degrees(2 * math.atan(h / 1400.0)))
    assert 0.0 <= free.confidence <= 1.0 and 0.0 <= given.confidence <= 1.0
    tagged = C.ClassicalCalibrator(focal=KnownFocal(exif=True)).calibrate(IO.load_image(d / "tagged.jpg"))
    assert tagged.focal_source == "exif" and tagged.focal_px == pytest.approx(IO.exif_focal_px(d / "tagged.jpg", *rgb.shape[1::-1])[0])
    untagged = C.ClassicalCalibrator(focal=KnownFocal(exif=True)).calibrate(IO.load_image(d / "plain.jpg"))
    assert untagged.focal_source == "estimated" and "EXIF" in untagged.extras["focal_note"]


def test_network_route_with_a_known_focal(demo):
    _, rgb = demo
    torch.manual_seed(0)
    model = CTRLC(get_config("official-tiny")).eval()
    free = C.Calibrator(model).calibrate(rgb)
    given = C.Calibrator(model, focal=KnownFocal(vfov_deg=50.0)).calibrate(rgb)
    assert 0.0 <= free.confidence <= 1.0 and free.focal_source == "estimated"
    assert given.focal_source == "given" and given.vfov_deg == pytest.approx(50.0)
    assert np.allclose(given.zenith_vp, free.zenith_vp) and np.allclose(given.horizon, free.horizon)
    pitch, roll = camera.pitch_roll_from_zenith_vp(free.zenith_vp, math.radians(50.0), free.width, free.height)
    assert given.pitch_deg == pytest.approx(math.degrees(pitch)) and given.roll_deg == pytest.approx(math.degrees(roll))


def test_cli_known_focal_flags(demo, capsys):
    d, _ = demo
    out = d / "out.jsonl"
    assert cli.main(["calibrate", str(d / "plain.jpg"), "--method", "classical", "--focal-px", "650", "--json", str(out), "--no-progress"]) == 0
    rec = json.loads(out.read_text())
    assert rec["focal_source"] == "given" and rec["focal_px"] == pytest.approx(650.0)
    assert 0.0 <= rec["confidence"] <= 1.0 and rec["status"] == rec["classical_status"]
    assert cli.main(["calibrate", str(d / "tagged.jpg"), "--method", "classical", "--exif", "--json", str(out), "--no-progress"]) == 0
    assert json.loads(out.read_text())["focal_source"] == "exif"
    assert cli.main(["calibrate", str(d / "plain.jpg"), "--method", "classical", "--json", str(out), "--no-progress"]) == 0
    assert json.loads(out.read_text())["focal_source"] == "estimated"
    # the default route (the shipped network where weights/ has it) takes the given focal too
    assert cli.main(["calibrate", str(d / "plain.jpg"), "--focal-px", "650", "--json", str(out), "--no-progress"]) == 0
    rec = json.loads(out.read_text())
    assert rec["focal_source"] == "given" and rec["focal_px"] == pytest.approx(650.0)
    capsys.readouterr()
    for bad, msg in ((["--focal-px", "-3"], "positive"), (["--vfov-deg", "0"], "between 0 and 180")):
        assert cli.main(["calibrate", str(d / "plain.jpg"), *bad, "--no-progress"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0]
    assert cli.main(["calibrate", str(d / "plain.jpg"), "--focal-px", "600", "--vfov-deg", "50"]) == 2  # argparse: one or the other
    assert "not allowed with" in capsys.readouterr().err
