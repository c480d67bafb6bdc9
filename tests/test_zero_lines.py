"""Images where LSD finds no segment, or only one or two, on the network route: every entry point
answers with the network's image-only result and a line status, in every precision."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from apps import attention_inspector, cli, label_stepper
from ctrlc_core import calibrate as C
from ctrlc_core import precision as PR
from ctrlc_core.model import CTRLC, get_config
from ctrlc_core.model import checkpoint as CK
from ctrlc_core.preprocess import PreprocessOptions
from ctrlc_viz.viser_scene import as_camera
from rrd import entities, logged_at, read_rows


def _flat(h=480, w=640):
    return np.full((h, w, 3), 128, np.uint8)


def _two_segments(h=480, w=640):
    """Two flat halves, darker on the right: LSD finds the one vertical step edge (or two pieces)."""
    img = _flat(h, w)
    img[:, w // 2:] = 90
    return img


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("zero_lines")
    torch.manual_seed(0)
    CK.save_checkpoint(CTRLC(get_config("official-tiny")).eval(), d / "tiny.pt")
    cv2.imwrite(str(d / "flat.png"), _flat())
    cv2.imwrite(str(d / "two.png"), _two_segments())
    return d


@pytest.fixture(scope="module")
def tiny_model():
    torch.manual_seed(0)
    return CTRLC(get_config("official-tiny")).eval()


@pytest.mark.parametrize("precision", ["fp32", "bf16", "mixed"])
@pytest.mark.parametrize("bf16", ["auto", "off"])  # native bf16 where the CPU has it; the fp32 fallback everywhere
@pytest.mark.parametrize("refine", [False, True])
def test_network_answers_flat_and_nearly_flat_images(tiny_model, monkeypatch, precision, bf16, refine):
    monkeypatch.setenv(PR.BF16_ENV, bf16)
    cal = C.Calibrator(tiny_model, precision=precision, refine=refine)
    assert len(cal.prepare(_flat()).segments_px) == 0  # really nothing for LSD
    flat, few = cal.calibrate_batch([_flat(), _two_segments()])
    assert flat.status == flat.extras["line_status"] == "no_lines" and len(flat.segments_px) == 0
    assert 1 <= len(few.segments_px) <= 2 and few.status == "few_lines"
    for r in (flat, few):
        assert all(np.isfinite([r.pitch_deg, r.roll_deg, r.vfov_deg, r.focal_px])) and r.precision == cal.precision
        json.dumps(r.to_json_dict(include_lines=True), allow_nan=False)
    # the image-only answer is the network's on that image: a batch of one gives the same
    alone = cal.calibrate(_flat())
    assert alone.pitch_deg == pytest.approx(flat.pitch_deg, abs=1e-3 if precision == "fp32" else 0.05)
    layers = cal.calibrate_layers([cal.prepare(_flat())])[0]
    assert [c.status for c in layers] == ["no_lines"] * tiny_model.config.dec_layers
    ins = cal.inspect(_flat())
    assert ins.calibration.status == "no_lines" and (ins.slot_segment == -1).all()
    as_camera(flat)  # the camera viewer's conversion


def test_cli_calibrate_and_evaluate_flat_images(files, tmp_path, capsys):
    rc = cli.main(["calibrate", str(files / "flat.png"), str(files / "two.png"), "--method", "network", "--checkpoint", str(files / "tiny.pt"),
                   "--refine", "--json", "-", "--no-progress"])
    assert rc == 0
    recs = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [r["status"] for r in recs] == ["no_lines", "few_lines"] and recs[0]["num_lines"] == 0
    rc = cli.main(["calibrate", str(files / "flat.png"), "--method", "network", "--checkpoint", str(files / "tiny.pt"), "--no-progress"])
    assert rc == 0 and "no_lines" in capsys.readouterr().out
    gt = tmp_path / "gt.csv"  # an HLW list: a level horizon through the centre of each image
    gt.write_text("".join(f"{files / n},-320,0,320,0\n" for n in ("flat.png", "two.png")))
    rc = cli.main(["evaluate", str(gt), "--format", "hlw", "--method", "network", "--checkpoint", str(files / "tiny.pt"), "--json",
                   str(tmp_path / "e.json"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 0, err
    lines = [json.loads(x) for x in (tmp_path / "e.json").read_text().splitlines()]
    assert [r["status"] for r in lines[:-1]] == ["no_lines", "few_lines"]  # one row per image, then the summary
    assert lines[-1]["summary"]["n"] == 2 and lines[-1]["summary"]["status"] == {"no_lines": 1, "few_lines": 1}
    assert lines[-1]["precision"] == "fp32" and lines[-1]["method_precisions"] == {"network": "fp32"}


def test_inspector_and_stepper_on_a_flat_image(files, tmp_path):
    assert attention_inspector.main([str(files / "flat.png"), "--checkpoint", str(files / "tiny.pt"),
                                     "--save", str(tmp_path / "a.rrd")]) == 0
    rows = read_rows(tmp_path / "a.rrd")
    assert "/image" in entities(rows)
    assert "none: no line segment was found" in logged_at(rows, "/text", "TextDocument:text", "layer", 0)[0]
    assert label_stepper.main([str(files / "flat.png"), "--checkpoint", str(files / "tiny.pt"),
                               "--save", str(tmp_path / "s.rrd")]) == 0
    assert {"/image", "/image/horizon/estimate", "/image/zenith/estimate"} <= entities(read_rows(tmp_path / "s.rrd"))


def test_sampling_no_segment_gives_padding_only():
    from ctrlc_core.preprocess import sample_lines

    for vertical_subset in (False, True):
        lines, mask, index = sample_lines(np.zeros((0, 4)), 640, 480, PreprocessOptions(vertical_subset=vertical_subset),
                                          np.random.default_rng(0))
        assert lines.shape == (512, 3) and not mask.any() and (index == -1).all()
