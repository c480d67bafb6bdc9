"""The network route end to end through ``Calibrator``, and ``Calibrator.inspect``, checked against
the official tiny fixture's stored outputs and attention, converted to pitch, roll, FoV and horizon
here by plain formulas (not ``camera.py``); and the feature grid's mapping onto the image."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ctrlc_core.calibrate import Calibrator, FeatureGrid
from ctrlc_core.model.ctrlc import CTRLC, QUERY_NAMES
from ctrlc_core.model.official import load_official_state_dict
from ctrlc_core.preprocess import Prepared

from conftest import requires_bf16

WIDTH, HEIGHT = 640, 512  # the original size the fixture's images are declared to have


@pytest.fixture(scope="module")
def tiny(official_fixture_dir):
    with np.load(official_fixture_dir / "ctrlc_official_tiny.npz") as z:
        npz = {k: z[k] for k in z.files}
    model = CTRLC("official-tiny")
    load_official_state_dict(model, {k[6:]: torch.from_numpy(v) for k, v in npz.items() if k.startswith("state/")})
    return model.eval(), npz


def _prepared(npz, i: int) -> Prepared:
    mask = npz["input/line_mask"][i, :, 0] > 0
    n = len(mask)
    segments = np.stack([np.arange(n) * 10.0, np.zeros(n), np.arange(n) * 10.0 + 5, np.full(n, 50.0)], axis=1)
    return Prepared(pixels=npz["input/image"][i], image_mask=np.zeros(npz["input/image"].shape[2:], bool),
                    lines=npz["input/lines"][i], mask=mask, index=np.where(mask, np.arange(n), -1),
                    segments_px=segments, width=WIDTH, height=HEIGHT, path=f"fixture{i}")


def _expected(zvp, fovy, hl):
    """Pitch, roll, vfov (degrees) and horizon end points (pixels) from raw network outputs, by
    the formulas of the official convention written out here."""
    s = 2.0 / min(WIDTH, HEIGHT)
    f_n = HEIGHT / (2.0 * math.tan(fovy / 2.0)) * s
    up = np.array([zvp[0] / f_n, zvp[1] / f_n, zvp[2]])
    up /= np.linalg.norm(up)
    if up[1] > 0:  # up points up in the image (y down)
        up = -up
    pitch, roll = math.degrees(math.asin(up[2])), math.degrees(math.atan2(-up[0], -up[1]))
    a, b, c = hl
    x = WIDTH / 2.0 * s
    ys = [(-a * xb - c) / b for xb in (-x, x)]
    horizon = np.array([[0.0, ys[0] / s + HEIGHT / 2.0], [WIDTH, ys[1] / s + HEIGHT / 2.0]])
    return pitch, roll, math.degrees(fovy), horizon


def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def test_calibrator_reproduces_the_official_outputs(tiny):
    model, npz = tiny
    cal = Calibrator(model)
    results = cal.calibrate_prepared([_prepared(npz, 0), _prepared(npz, 1)])
    for i, res in enumerate(results):
        pitch, roll, vfov, horizon = _expected(npz["output/pred_zvp"][i], float(npz["output/pred_fovy"][i, 0]), npz["output/pred_hl"][i])
        assert res.pitch_deg == pytest.approx(pitch, abs=1e-3)
        assert res.roll_deg == pytest.approx(roll, abs=1e-3)
        assert res.vfov_deg == pytest.approx(vfov, abs=1e-3)
        np.testing.assert_allclose(res.horizon_px, horizon, atol=1e-2)
        valid = npz["input/line_mask"][i, :, 0] > 0
        np.testing.assert_allclose(res.vline_scores, _sigmoid(npz["output/pred_vline_logits"][i, valid, 0]), atol=1e-5)
        np.testing.assert_allclose(res.hline_scores, _sigmoid(npz["output/pred_hline_logits"][i, valid, 0]), atol=1e-5)
    # the two images differ, so a network that ignored its input would fail above
    assert abs(results[0].pitch_deg - results[1].pitch_deg) + abs(results[0].vfov_deg - results[1].vfov_deg) > 1e-3


@pytest.mark.parametrize("precision", ["fp32", pytest.param("bf16", marks=requires_bf16)])
def test_inspect_gives_every_layer_and_the_official_attention(tiny, precision):
    model, npz = tiny
    cal = Calibrator(model, precision=precision)
    i = 1  # the image with padded line slots
    ins = cal.inspect(_prepared(npz, i))
    n_tokens, n_lines = 27, 24
    assert ins.num_layers == 2 and ins.query_names == QUERY_NAMES == ("zenith", "fov", "horizon")
    assert ins.attention["dec_self"].shape == (2, 4, n_tokens, n_tokens)
    assert ins.attention["dec_cross"].shape == (2, 4, n_tokens, 4, 5)
    assert ins.layers["vline"].shape == (2, n_lines) and ins.layers["zvp"].shape == (2, 3)
    tol = 1e-5 if precision == "fp32" else 2e-2
    np.testing.assert_allclose(ins.attention["dec_cross"].mean(1), npz["attention/dec_cross_attns"][i], atol=tol)
    np.testing.assert_allclose(ins.attention["dec_self"].mean(1), npz["attention/dec_self_attns"][i], atol=tol)
    # layer 0 is the official aux output, the last layer the final output and calibration
    for k, key in (("zvp", "pred_zvp"), ("hl", "pred_hl")):
        np.testing.assert_allclose(ins.layers[k][0], npz[f"output/aux0/{key}"][i], atol=tol)
        np.testing.assert_allclose(ins.layers[k][-1], npz[f"output/{key}"][i], atol=tol)
    # the explicit attention path rounds differently from the fast path (bf16: float32 attention)
    final = cal.calibrate_prepared([_prepared(npz, i)])[0]
    deg_tol = 1e-4 if precision == "fp32" else 0.5
    assert ins.calibration.pitch_deg == pytest.approx(final.pitch_deg, abs=deg_tol)
    assert ins.layer_calibrations[-1].pitch_deg == ins.calibration.pitch_deg
    assert ins.layer_calibrations[0].pitch_deg != pytest.approx(ins.calibration.pitch_deg, abs=1e-3)
    # line slots -> segments, and the queries' attention to lines
    np.testing.assert_array_equal(ins.slot_segment[:16], np.arange(16))
    assert np.all(ins.slot_segment[16:] == -1)
    to_lines = ins.query_to_lines("horizon", layer=0)
    assert to_lines.shape == (n_lines,) and np.all(to_lines[16:] == 0)
    np.testing.assert_allclose(ins.cross_attention("zenith", layer=1), ins.attention["dec_cross"][1, :, 0].mean(0))
    # the grid: 4 x 5 cells over a 160 x 128 input declared to be a 640 x 512 image
    assert ins.grid.shape == (4, 5) and ins.grid.cell_size_px == pytest.approx((128.0, 128.0))


def test_inspect_runs_on_an_image_file(tiny, tmp_path):
    import cv2

    from ctrlc_core.data.demo_scene import load_demo_scene

    model, _ = tiny
    scene = load_demo_scene()
    path = tmp_path / "scene.png"
    cv2.imwrite(str(path), scene.image[:, :, ::-1])
    ins = Calibrator(model).inspect(str(path))
    h, w = scene.image.shape[:2]
    assert ins.grid.image_size == (w, h) and ins.grid.shape == (16, 16)
    assert ins.grid.cell_size_px == pytest.approx((w / 16, h / 16))
    assert ins.prepared.mask.sum() > 0 and ins.calibration.width == w


@pytest.mark.parametrize("dilation,cells", [(False, 8), (True, 16)])
def test_a_dilated_network_gives_the_inspector_a_grid_twice_as_fine(dilation, cells):
    """cpu-small at its 256x256 input: 8x8 attention cells, 16x16 with layer4 dilated, as the
    model card says (``card.grid_text``); the heat maps cover the image either way."""
    from ctrlc_core.data.demo_scene import load_demo_scene
    from ctrlc_core.model import get_config
    from ctrlc_core.model.card import grid_text

    config = get_config("cpu-small", input_size=(256, 256), max_lines=64, dilation=dilation)
    torch.manual_seed(0)
    ins = Calibrator(CTRLC(config).eval()).inspect(load_demo_scene().image)
    assert ins.grid.shape == (cells, cells) == ins.attention["dec_cross"].shape[-2:]
    assert grid_text({"input_size": list(config.input_size), "dilation": dilation}) == f"{cells}x{cells}"
    w, h = ins.grid.image_size
    assert ins.grid.cell_size_px == pytest.approx((w / cells, h / cells))


def test_feature_grid_lights_the_hot_cell_in_the_image():
    grid = FeatureGrid(shape=(4, 5), input_size=(160, 128), content_size=(160, 128), image_size=(500, 300))
    hot = np.zeros((4, 5))
    hot[2, 3] = 1.0
    img = grid.to_image(hot)
    assert img.shape == (300, 500)
    x0, y0, x1, y1 = grid.cell_bounds_px()[2, 3]
    assert (x0, y0, x1, y1) == pytest.approx((300.0, 150.0, 400.0, 225.0))
    ys, xs = np.nonzero(img > 0.5)
    assert xs.min() == 300 and xs.max() == 399 and ys.min() == 150 and ys.max() == 224
    assert img.sum() == pytest.approx(100 * 75)
    # a scaled copy, and linear interpolation peaking at the cell centre
    small = grid.to_image(hot, size=(250, 150))
    assert small.shape == (150, 250) and np.argwhere(small > 0.5).mean(0) == pytest.approx([93.5, 174.5], abs=1.0)
    smooth = grid.to_image(hot, interpolation="linear")
    assert np.unravel_index(np.argmax(smooth), smooth.shape) == pytest.approx((187, 350), abs=1)


def test_feature_grid_with_a_padded_input():
    """An aspect-keeping input: a 300 x 100 image fills the top 43 of 128 input rows."""
    grid = FeatureGrid(shape=(4, 4), input_size=(128, 128), content_size=(128, 43), image_size=(300, 100))
    cw, ch = grid.cell_size_px
    assert cw == pytest.approx(300 / 4) and ch == pytest.approx(32 * 100 / 43)
    hot = np.zeros((4, 4))
    hot[0, 1] = 1.0
    img = grid.to_image(hot)
    ys, xs = np.nonzero(img > 0.5)
    assert xs.min() == 75 and xs.max() == 149 and ys.min() == 0 and ys.max() == math.floor(ch - 0.5)  # pixel centres inside the cell
