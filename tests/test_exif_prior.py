"""A file's EXIF focal as the classical estimator's FoV prior (the default without a known focal):
``ClassicalParams.with_focal_prior``, ``imageio.exif_focal`` (the EXIF of a crop, a digital zoom or
a panorama refused) and ``calibrate.classical_calibrate(exif_prior=...)`` with its CLI switch
``--no-exif-prior``."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from PIL import Image

from apps import cli
from ctrlc_core import calibrate as CAL
from ctrlc_core import camera
from ctrlc_core import classical as C
from ctrlc_core import imageio as IO
from ctrlc_core import metrics as M
from ctrlc_core.calibration import KnownFocal
from ctrlc_core.classical.focal import fov_prior_weight
from ctrlc_core.classical.params import FOCAL_PRIOR_FLOOR, FOCAL_PRIOR_SIGMA_LOG
from test_classical import H, W, lineset_from_normalized, manhattan_vps, scene, segments_towards

EXIF_IFD, FOCAL_35MM, PIXEL_X, PIXEL_Y = 0x8769, 0xA405, 0xA002, 0xA003


def tagged_jpeg(path, rgb, f35, recorded=None):
    exif = Image.Exif()
    ifd = exif.get_ifd(EXIF_IFD)
    ifd[FOCAL_35MM] = f35
    if recorded is not None:
        ifd[PIXEL_X], ifd[PIXEL_Y] = recorded
    Image.fromarray(rgb).save(path, quality=95, exif=exif)
    return path


def test_with_focal_prior_sets_the_centre_the_width_and_the_floor():
    p = C.DEFAULT_PARAMS.with_focal_prior(45.0)
    assert p.fov_prior_deg == 45.0 and p.fov_prior_floor == FOCAL_PRIOR_FLOOR
    assert p.focal_choice_sigma_log == p.horizon_search_sigma_log == FOCAL_PRIOR_SIGMA_LOG
    assert p.fov_prior_sigma_log == min(FOCAL_PRIOR_SIGMA_LOG, C.DEFAULT_PARAMS.fov_prior_sigma_log)
    assert C.DEFAULT_PARAMS.with_focal_prior(170.0).fov_prior_deg == C.DEFAULT_PARAMS.fov_range_deg[1]  # clipped
    off = C.DEFAULT_PARAMS.replace(horizon_search_sigma_log=None, focal_choice_sigma_log=None).with_focal_prior(45.0)
    assert off.horizon_search_sigma_log is None and off.focal_choice_sigma_log is None  # what was off stays off
    # the weight: 1 at the prior, the floor far from it, the Gaussian in log f between
    f = np.array([1.0, 1.0 * math.exp(0.2), 100.0])
    w = fov_prior_weight(f, 1.0, 0.2, 0.1)
    assert w == pytest.approx([1.0, 0.1 + 0.9 * math.exp(-0.5), 0.1])
    with pytest.raises(ValueError, match="fov_prior_floor"):
        C.DEFAULT_PARAMS.replace(fov_prior_floor=1.0)


def test_the_prior_sets_an_unresolved_focal_and_with_it_the_horizon():
    # pitch 15°, FoV 40°, only vertical segments: nothing fixes the focal, and the horizon (the
    # zenith's polar) moves with it. The default prior (60°) puts it 0.2 H off; the true one on it.
    rng = np.random.default_rng(0)
    cam, z, _ = manhattan_vps(15.0, -4.0, 40.0, 30.0)
    ls = lineset_from_normalized(segments_towards(z, 60, rng, 0.2))
    free = C.estimate_from_lines(ls)
    prior = C.estimate_from_lines(ls, params=C.DEFAULT_PARAMS.with_focal_prior(40.0))
    assert free.status == prior.status == C.FOCAL_UNRESOLVED
    assert math.degrees(free.vfov) == pytest.approx(60.0) and math.degrees(prior.vfov) == pytest.approx(40.0)
    assert M.horizon_errors(free.horizon, cam.horizon, W, H)[0] > 0.15
    assert M.horizon_errors(prior.horizon, cam.horizon, W, H)[0] < 0.01
    assert any("FoV prior 40°" in m for m in prior.messages)
    odd = C.estimate_from_lines(ls, params=C.DEFAULT_PARAMS.with_focal_prior(53.0595))
    assert any("FoV prior 53.1°" in m for m in odd.messages)


@pytest.mark.parametrize("wrong_vfov", [30.0, 90.0])
def test_orthogonal_vps_overrule_a_wrong_prior(wrong_vfov):
    cam, _, _, ls, _ = scene(seed=1)  # FoV 55°, three strong orthogonal families
    est = C.estimate_from_lines(ls, params=C.DEFAULT_PARAMS.with_focal_prior(wrong_vfov))
    assert est.evidence["focal_source"] == "manhattan"
    assert math.degrees(est.vfov) == pytest.approx(55.0, abs=1.0)
    assert M.horizon_errors(est.horizon, cam.horizon, W, H)[0] < 0.005


def test_exif_focal_refuses_the_exif_of_a_crop_a_zoom_or_a_panorama(tmp_path):
    rgb = np.full((480, 640, 3), 128, np.uint8)
    want = 26 * math.hypot(640, 480) / math.hypot(36, 24)
    kept = tagged_jpeg(tmp_path / "resized.jpg", rgb, 26, (4032, 3024))  # a resized copy: same aspect
    turned = tagged_jpeg(tmp_path / "turned.jpg", rgb, 26, (3024, 4032))  # recorded in the other orientation
    bare = tagged_jpeg(tmp_path / "bare.jpg", rgb, 26)  # no recorded size
    for p in (kept, turned, bare):
        e = IO.exif_focal(p, 640, 480)
        assert e.focal_px == pytest.approx(want) and not e.refused
    cropped = tagged_jpeg(tmp_path / "cropped.jpg", rgb, 26, (4032, 2268))  # 16:9 frame, 4:3 image
    e = IO.exif_focal(cropped, 640, 480)
    assert e.focal_px is None and e.refused and "aspect ratio" in e.how and "not used" in e.how
    assert IO.exif_focal_px(cropped, 640, 480)[0] is None
    tags = {FOCAL_35MM: 26}
    assert IO.exif_focal_problem(tags, 640, 480) is None
    assert "digital zoom 2" in IO.exif_focal_problem({**tags, 0xA404: 2.0}, 640, 480)
    assert IO.exif_focal_problem({**tags, 0xA404: 1.0}, 640, 480) is None
    assert "panorama" in IO.exif_focal_problem(tags, 3000, 1000)
    missing = IO.exif_focal(tmp_path / "missing.jpg", 640, 480)
    assert missing.focal_px is None and not missing.refused


def vertical_lines_image(seed=0):
    """A 640x480 drawing of 40 segments towards the zenith VP of a camera pitched 15° with a 40°
    FoV, nothing else: the lines leave the focal unresolved -> (RGB uint8, the camera)."""
    rng = np.random.default_rng(seed)
    cam, z, _ = manhattan_vps(15.0, -4.0, 40.0, 30.0)
    px = camera.normalized_to_pixels(segments_towards(z, 40, rng, 0.0, (0.3, 0.8)).reshape(-1, 2), W, H).reshape(-1, 4)
    img = np.full((H, W, 3), 235, np.uint8)
    for x1, y1, x2, y2 in np.rint(px).astype(int):
        cv2.line(img, (int(x1), int(y1)), (int(x2), int(y2)), (30, 30, 30), 2, cv2.LINE_AA)
    return img, cam


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("exif_prior")
    rgb, cam = vertical_lines_image()
    f35 = round(float(camera.focal_px_from_vfov(math.radians(40.0), H)) * math.hypot(36, 24) / math.hypot(W, H))  # 36 mm
    tagged = tagged_jpeg(d / "tagged.jpg", rgb, f35)
    cropped = tagged_jpeg(d / "cropped.jpg", rgb, f35, (4000, 1000))
    plain = d / "plain.jpg"
    Image.fromarray(rgb).save(plain, quality=95)
    return d, cam, f35, tagged, plain, cropped


def test_classical_calibrate_takes_the_files_exif_focal_where_the_lines_leave_it_open(files):
    d, cam, f35, tagged, plain, cropped = files
    f_px = f35 * math.hypot(W, H) / math.hypot(36, 24)
    vfov = math.degrees(2 * math.atan(H / 2 / f_px))  # 39.7°, the true FoV 40°
    with_prior = CAL.classical_calibrate(IO.load_image(tagged))
    prior = with_prior.extras["focal_prior"]
    assert prior["source"] == "exif" and prior["focal_px"] == pytest.approx(f_px) and prior["vfov_deg"] == pytest.approx(vfov)
    assert with_prior.focal_source == "estimated" and with_prior.status == "focal_unresolved"
    assert with_prior.vfov_deg == pytest.approx(vfov, abs=0.01)
    assert M.horizon_errors(np.asarray(with_prior.horizon), cam.horizon, W, H)[0] < 0.02
    without = {"switched off": CAL.classical_calibrate(IO.load_image(tagged), exif_prior=False),
               "no EXIF": CAL.classical_calibrate(IO.load_image(plain)),
               "a crop's EXIF": CAL.classical_calibrate(IO.load_image(cropped)),
               "an array": CAL.classical_calibrate(IO.load_image(tagged).rgb)}
    for why, cal in without.items():
        assert cal.vfov_deg == pytest.approx(C.DEFAULT_PARAMS.fov_prior_deg), why  # the default prior, 60°
        assert M.horizon_errors(np.asarray(cal.horizon), cam.horizon, W, H)[0] > 0.15, why
        assert ("focal_prior" in cal.extras) == (why == "a crop's EXIF"), why
    refused = without["a crop's EXIF"].extras["focal_prior"]
    assert refused["source"] is None and "not used" in refused["note"]
    # a known focal wins, and --exif refuses a crop's EXIF as the prior does
    known = CAL.ClassicalCalibrator(focal=KnownFocal(vfov_deg=50.0)).calibrate(IO.load_image(tagged))
    assert "focal_prior" not in known.extras and known.vfov_deg == pytest.approx(50.0)
    crop_known = CAL.ClassicalCalibrator(focal=KnownFocal(exif=True)).calibrate(IO.load_image(cropped))
    assert crop_known.focal_source == "estimated" and "not used" in crop_known.extras["focal_note"]


def test_cli_no_exif_prior(files, capsys):
    d, _, _, tagged, _, _ = files
    out = d / "out.jsonl"
    assert cli.main(["calibrate", str(tagged), "--method", "classical", "--json", str(out), "--no-progress"]) == 0
    rec = json.loads(out.read_text())
    assert rec["focal_source"] == "estimated" and rec["focal_prior"]["source"] == "exif"
    assert rec["vfov_deg"] == pytest.approx(rec["focal_prior"]["vfov_deg"], abs=0.01)
    assert cli.main(["calibrate", str(tagged), "--method", "classical", "--no-exif-prior", "--json", str(out), "--no-progress"]) == 0
    rec = json.loads(out.read_text())
    assert "focal_prior" not in rec and rec["vfov_deg"] == pytest.approx(60.0)
    # auto's classical route takes it too
    assert cli.main(["calibrate", str(tagged), "--json", str(out), "--no-progress"]) == 0
    rec = json.loads(out.read_text())
    assert rec["method"] == "auto:classical" and rec["focal_prior"]["source"] == "exif"
    assert rec["vfov_deg"] == pytest.approx(rec["focal_prior"]["vfov_deg"], abs=0.01)
    capsys.readouterr()


def test_autos_network_answers_take_a_usable_exif_focal(tmp_path):
    # a flat image: too few segments for the classical estimator, so the network answers
    flat = np.full((480, 640, 3), 120, np.uint8)
    tagged = tagged_jpeg(tmp_path / "flat.jpg", flat, 36)
    vfov = math.degrees(2 * math.atan(480 / 2 / (36 * math.hypot(640, 480) / math.hypot(36, 24))))
    auto, _ = CAL.build_calibrator(method="auto")
    cal = auto.calibrate(IO.load_image(tagged))
    assert cal.method == "auto:network" and cal.focal_source == "exif" and cal.vfov_deg == pytest.approx(vfov)
    off, _ = CAL.build_calibrator(method="auto", exif_prior=False)
    plain = off.calibrate(IO.load_image(tagged))
    assert plain.method == "auto:network" and plain.focal_source == "estimated" and abs(plain.vfov_deg - vfov) > 1.0
    network, _ = CAL.build_calibrator(method="network")  # the network route alone keeps its own FoV
    assert network.calibrate(IO.load_image(tagged)).vfov_deg == pytest.approx(plain.vfov_deg)
