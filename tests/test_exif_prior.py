"""A file's EXIF focal as the classical estimator's FoV prior (the default without a known focal):
``ClassicalParams.with_focal_prior``, ``imageio.exif_focal_prior_px`` (a crop's EXIF refused) and
``calibrate.classical_calibrate(exif_prior=...)`` with its CLI switch ``--no-exif-prior``."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from PIL import Image

from apps import cli
from ctrlc_core import calibrate as CAL
from ctrlc_core import classical as C
from ctrlc_core import imageio as IO
from ctrlc_core import lines as L
from ctrlc_core import metrics as M
from ctrlc_core.classical.focal import fov_prior_weight
from ctrlc_core.classical.params import FOCAL_PRIOR_FLOOR, FOCAL_PRIOR_SIGMA_LOG
from ctrlc_core.data.demo_scene import load_demo_scene
from ctrlc_core.preprocess import PreprocessOptions, detect_segments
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
    assert C.DEFAULT_PARAMS.replace(horizon_search_sigma_log=None).with_focal_prior(45.0).horizon_search_sigma_log is None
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


@pytest.mark.parametrize("wrong_vfov", [30.0, 90.0])
def test_orthogonal_vps_overrule_a_wrong_prior(wrong_vfov):
    cam, _, _, ls, _ = scene(seed=1)  # FoV 55°, three strong orthogonal families
    est = C.estimate_from_lines(ls, params=C.DEFAULT_PARAMS.with_focal_prior(wrong_vfov))
    assert est.evidence["focal_source"] == "manhattan"
    assert math.degrees(est.vfov) == pytest.approx(55.0, abs=1.0)
    assert M.horizon_errors(est.horizon, cam.horizon, W, H)[0] < 0.005


def test_exif_focal_prior_refuses_the_exif_of_a_crop(tmp_path):
    rgb = np.full((480, 640, 3), 128, np.uint8)
    want = 26 * math.hypot(640, 480) / math.hypot(36, 24)
    kept = tagged_jpeg(tmp_path / "resized.jpg", rgb, 26, (4032, 3024))  # a resized copy: same aspect
    turned = tagged_jpeg(tmp_path / "turned.jpg", rgb, 26, (3024, 4032))  # recorded in the other orientation
    bare = tagged_jpeg(tmp_path / "bare.jpg", rgb, 26)  # no recorded size
    cropped = tagged_jpeg(tmp_path / "cropped.jpg", rgb, 26, (4032, 2268))  # 16:9 frame, 4:3 image
    for p in (kept, turned, bare):
        assert IO.exif_focal_prior_px(p, 640, 480)[0] == pytest.approx(want)
    f, why = IO.exif_focal_prior_px(cropped, 640, 480)
    assert f is None and "aspect" in why and "not used" in why
    assert IO.exif_focal_px(cropped, 640, 480)[0] == pytest.approx(want)  # --exif still takes it as told
    assert IO.exif_focal_prior_px(tmp_path / "missing.jpg", 640, 480)[0] is None


def same_line(a, b, w, h):
    return M.horizon_errors(np.asarray(a), np.asarray(b), w, h)[0] < 1e-9


@pytest.fixture(scope="module")
def demo_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("exif_prior")
    rgb = load_demo_scene().image
    plain = d / "plain.jpg"
    cv2.imwrite(str(plain), rgb[:, :, ::-1])
    return d, rgb, plain, tagged_jpeg(d / "tagged.jpg", rgb, 50), tagged_jpeg(d / "cropped.jpg", rgb, 50, (4000, 1000))


def test_classical_calibrate_centres_its_prior_on_the_files_exif(demo_files):
    d, rgb, plain, tagged, cropped = demo_files
    loaded = IO.load_image(tagged)
    h, w = loaded.height, loaded.width
    f_px = 50 * math.hypot(w, h) / math.hypot(36, 24)
    vfov = math.degrees(2 * math.atan(h / 2 / f_px))
    with_prior = CAL.classical_calibrate(loaded)
    prior = with_prior.extras["focal_prior"]
    assert prior["source"] == "exif" and prior["focal_px"] == pytest.approx(f_px) and prior["vfov_deg"] == pytest.approx(vfov)
    assert with_prior.focal_source == "estimated"
    # the same as the estimator run by hand with that prior on the same segments
    ls = L.LineSet.from_segments_px(detect_segments(loaded, PreprocessOptions()), w, h)
    by_hand = C.estimate_from_lines(ls, seed=0, params=C.DEFAULT_PARAMS.with_focal_prior(vfov))
    assert same_line(with_prior.horizon, by_hand.horizon, w, h) and with_prior.vfov == pytest.approx(by_hand.vfov)
    off = CAL.classical_calibrate(loaded, exif_prior=False)
    assert "focal_prior" not in off.extras
    default = C.estimate_from_lines(ls, seed=0)
    assert same_line(off.horizon, default.horizon, w, h) and off.vfov == pytest.approx(default.vfov)
    assert "focal_prior" not in CAL.classical_calibrate(IO.load_image(plain)).extras
    refused = CAL.classical_calibrate(IO.load_image(cropped)).extras["focal_prior"]
    assert refused["source"] is None and "not used" in refused["note"]
    assert "focal_prior" not in CAL.classical_calibrate(rgb).extras  # an array has no EXIF


def test_cli_no_exif_prior(demo_files, capsys):
    d, _, _, tagged, _ = demo_files
    out = d / "out.jsonl"
    assert cli.main(["calibrate", str(tagged), "--method", "classical", "--json", str(out), "--no-progress"]) == 0
    rec = json.loads(out.read_text())
    assert rec["focal_source"] == "estimated" and rec["focal_prior"]["source"] == "exif"
    assert cli.main(["calibrate", str(tagged), "--method", "classical", "--no-exif-prior", "--json", str(out), "--no-progress"]) == 0
    assert "focal_prior" not in json.loads(out.read_text())
    # auto's classical route takes it too
    assert cli.main(["calibrate", str(tagged), "--json", str(out), "--no-progress"]) == 0
    rec = json.loads(out.read_text())
    assert rec["method"] == "auto:classical" and rec["focal_prior"]["source"] == "exif"
    capsys.readouterr()
