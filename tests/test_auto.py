"""``method="auto"`` (ctrlc_core/auto.py): the classical answer wherever the classical estimator
can use the segments, the refined network's where it finds too few; one image load and one LSD
pass; confidences in [0, 1] on every route; the default of ctrlc calibrate."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from apps import cli
from ctrlc_core import calibrate as C
from ctrlc_core.auto import AutoCalibrator, choose
from ctrlc_core.data.demo_scene import load_demo_scene
from ctrlc_core.model import CTRLC, get_config
from ctrlc_core.model.checkpoint import SHIPPED_ENV


@pytest.fixture(scope="module")
def network():
    torch.manual_seed(0)
    model = CTRLC(get_config("official-tiny")).eval()
    return C.Calibrator(model, refine=True), C.Calibrator(model)


def test_auto_keeps_the_classical_answer_where_it_exists(network):
    refined, _ = network
    calls = []
    real = refined.calibrate_prepared
    refined.calibrate_prepared = lambda prepared: calls.append(len(prepared)) or real(prepared)
    try:
        image = load_demo_scene().image
        auto = AutoCalibrator(refined).calibrate(image)
    finally:
        refined.calibrate_prepared = real
    alone = C.ClassicalCalibrator(refined.options).calibrate(image)  # its own load and LSD
    assert auto.method == "auto:classical" and calls == []  # the network did not run
    assert np.allclose(auto.horizon, alone.horizon) and np.allclose(auto.zenith_vp, alone.zenith_vp)
    assert auto.confidence == pytest.approx(alone.confidence) and 0.0 <= auto.confidence <= 1.0
    assert auto.extras["auto"]["route"] == "classical" and set(auto.extras["auto"]["candidates"]) == {"classical"}


def test_auto_lets_the_refined_network_answer_an_image_without_segments(network):
    refined, _ = network
    flat = np.full((240, 320, 3), 120, np.uint8)
    auto = AutoCalibrator(refined).calibrate(flat)
    assert auto.method == "auto:network" and auto.status == "no_lines"
    net = refined.calibrate(flat)
    assert np.allclose(auto.horizon, net.horizon) and auto.vfov == pytest.approx(net.vfov)
    cands = auto.extras["auto"]["candidates"]
    assert cands["classical"]["status"] == "too_few_lines" and cands["network"]["status"] == "no_lines"
    assert auto.confidence == 0.0  # no segment supports it


def test_choose_and_no_network():
    assert choose("too_few_lines", True) == "network" and choose("too_few_lines", False) == "classical"
    assert choose("no_vertical_support", True) == "classical" and choose("ok", True) == "classical"
    alone = AutoCalibrator(None).calibrate(np.full((240, 320, 3), 120, np.uint8))
    assert alone.method == "auto:classical" and alone.status == "too_few_lines"


def test_the_network_confidence_is_its_line_evidence(network):
    """The classical formula on the network's line classes, with the focal factor of a focal no
    orthogonality checked (0.5), or 1 with a known focal."""
    refined, plain = network
    image = load_demo_scene().image
    cal = plain.calibrate(image)
    segs = cal.segments_px.astype(np.float64)
    scale = 2.0 / min(cal.width, cal.height)  # normalized units: the short side spans 2
    lengths = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1]) * scale
    lv, lh = lengths[cal.vline_scores > 0.5].sum(), lengths[cal.hline_scores > 0.5].sum()
    evidence = (1 - np.exp(-lv / 2.0)) * (0.5 + 0.5 * (1 - np.exp(-lh / 2.0)))
    assert evidence > 0.1 and cal.confidence == pytest.approx(0.5 * evidence)
    # the same line scores; a focal the refinement resolved from the segments raises the focal factor to 0.75
    ref = refined.calibrate(image)
    resolved = ref.extras["refinement"]["fov_source"] != "network"
    assert ref.confidence == pytest.approx(cal.confidence * (1.5 if resolved else 1.0))
    torch.manual_seed(0)  # the fixture's weights
    known = C.Calibrator(CTRLC(get_config("official-tiny")).eval(), focal=C.KnownFocal(vfov_deg=50.0)).calibrate(image)
    assert np.array_equal(known.vline_scores, cal.vline_scores)
    assert known.focal_source == "given" and known.confidence == pytest.approx(evidence)
    torch.manual_seed(0)
    no_exif = C.Calibrator(CTRLC(get_config("official-tiny")).eval(), focal=C.KnownFocal(exif=True)).calibrate(image)
    assert no_exif.focal_source == "estimated" and no_exif.confidence == pytest.approx(0.5 * evidence)  # an array: no EXIF


def test_auto_is_the_default_of_ctrlc_calibrate(tmp_path, monkeypatch, capsys):
    image = tmp_path / "demo.png"
    cv2.imwrite(str(image), load_demo_scene().image[..., ::-1])
    out = tmp_path / "a.jsonl"
    assert cli.main(["calibrate", str(image), "--json", str(out), "--no-progress"]) == 0
    row = json.loads(out.read_text().splitlines()[0])
    assert row["method"] == "auto:classical" and 0.0 <= row["confidence"] <= 1.0 and row["auto"]["route"] == "classical"
    monkeypatch.setenv(SHIPPED_ENV, "none")  # no weights at all: auto is the classical estimator, and says so
    assert cli.main(["calibrate", str(image), "--json", str(out), "--no-progress"]) == 0
    assert "the classical estimator answers alone" in capsys.readouterr().err


def test_what_the_user_names_for_the_network_is_checked_at_once(monkeypatch):
    """Auto loads the shipped network lazily only with the default device and precision: a device
    the user names fails now, not at the first image that needs the network."""
    from ctrlc_core.model.checkpoint import shipped_checkpoint

    if shipped_checkpoint() is None or torch.cuda.is_available():
        pytest.skip("needs the shipped weights and a machine without CUDA")
    with pytest.raises(ValueError, match="`device=cuda` requested but CUDA is not available"):
        C.build_calibrator(device="cuda")
    lazy, _ = C.build_calibrator()
    assert lazy._network is None and lazy.has_network  # the default: nothing loaded yet
