"""The shipped demo checkpoint (weights/) and ``ctrlc export-checkpoint``: the file loads strictly,
stays small, beats a trivial upright camera on scenes with exact ground truth, is the default
route without --checkpoint; an fp16 export round-trips to fp16 precision."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from apps import cli
from ctrlc_core.data.records import record_from_camera
from ctrlc_core import camera
from ctrlc_core import evaluate as E
from ctrlc_core.auto import AutoCalibrator
from ctrlc_core.calibrate import Calibrator, ClassicalCalibrator, UprightCalibrator, build_calibrator
from ctrlc_core.data.synthetic import render_scene
from ctrlc_core.model import CTRLC, get_config
from ctrlc_core.model import checkpoint as CK
from ctrlc_core.model.card import read_card
from ctrlc_core.model.official import read_checkpoint

MAX_BYTES = 30 * 2**20


@pytest.fixture(scope="module")
def shipped():
    path = CK.shipped_checkpoint()
    assert path is not None, f"the shipped demo checkpoint is missing: {CK.WEIGHTS_DIR / CK.SHIPPED_CHECKPOINT_NAME}"
    return path


def test_shipped_file_is_small_and_loads_strictly(shipped):
    assert shipped == CK.WEIGHTS_DIR / CK.SHIPPED_CHECKPOINT_NAME and shipped.parent.name == "weights"
    assert shipped.stat().st_size <= MAX_BYTES
    obj = read_checkpoint(shipped)
    assert obj["format"] == CK.CHECKPOINT_FORMAT and "optimizer" not in obj  # weights only
    model, described = CK.load_model(shipped)
    assert described == "checkpoint config"
    # strict: the stored keys are exactly a freshly built network's, with the same shapes
    fresh = CTRLC(model.config).state_dict()
    assert set(obj["model"]) == set(fresh)
    assert all(obj["model"][k].shape == v.shape for k, v in fresh.items())
    assert all(v.dtype == torch.float32 for v in model.state_dict().values() if v.is_floating_point())
    prov = CK.checkpoint_provenance(shipped)
    assert prov["train_config"]["model"] == "cpu-small" and model.config.backbone == "resnet18"
    assert tuple(model.config.input_size) == tuple(prov["train_config"]["input_size"])
    assert model.config.max_lines == prov["train_config"]["num_lines"]
    card = read_card(shipped)  # the model card beside it describes this very file
    assert card is not None and card["file"] == shipped.name and card["size_bytes"] == shipped.stat().st_size


def _scenes(n=8):
    """Rendered streets with exact ground truth (seeds the training streams do not draw as such)."""
    return [record_from_camera(f"s{seed}", sc.camera, image=sc.image)
            for seed, sc in ((s, render_scene(s, 320, 240)) for s in range(9100, 9100 + n))]


def test_shipped_network_beats_an_upright_camera(shipped):
    records = _scenes()
    net, _ = build_calibrator(shipped, "network")
    run = E.run_methods(records, [E.EvalMethod(net, {"network": None}), E.EvalMethod(UprightCalibrator(60.0), {"upright": None})])
    assert len(run.records) == len(records) and not run.errors
    upright = run.results["upright"].column("horizon_error")
    # the upright camera's horizon is the centre row; its error, computed here from the GT border points
    for rec, err in zip(run.records, upright):
        gt = camera.horizon_border_points_px(rec.horizon, rec.width, rec.height)
        assert err == pytest.approx(np.max(np.abs(gt[:, 1] - rec.height / 2)) / rec.height, abs=1e-9)
    network = run.results["network"].column("horizon_error")
    assert np.mean(network) < np.mean(upright), (network, upright)
    assert run.results["network"].summary["up_error_deg"]["mean"] < run.results["upright"].summary["up_error_deg"]["mean"]


def test_no_checkpoint_means_auto_with_the_shipped_network(shipped, monkeypatch):
    cal, notes = build_calibrator()  # auto: the classical estimator, the shipped network where it finds too few segments
    assert isinstance(cal, AutoCalibrator) and cal.checkpoint == str(shipped) and cal.has_network
    assert len(notes) == 1 and "shipped demo network" in notes[0] and shipped.name in notes[0]
    assert cal._network is None and isinstance(cal.network, Calibrator)  # loaded when first needed
    assert cal.network.checkpoint == str(shipped) and cal.network.refine is not None
    net, notes = build_calibrator(method="network")  # the shipped network alone
    assert isinstance(net, Calibrator) and net.checkpoint == str(shipped) and "shipped demo weights" in notes[0]
    cal, notes = build_calibrator(method="classical")  # stays available
    assert isinstance(cal, ClassicalCalibrator) and notes == []
    monkeypatch.setenv(CK.SHIPPED_ENV, "none")  # an install without weights/: auto is the classical estimator
    assert CK.shipped_checkpoint() is None
    cal, notes = build_calibrator()
    assert isinstance(cal, AutoCalibrator) and not cal.has_network and "answers alone" in notes[0]
    with pytest.raises(ValueError, match="`checkpoint=PATH`"):  # the parameter; the CLI spells it --checkpoint
        build_calibrator(method="network")


def _small_model(seed=0):
    torch.manual_seed(seed)
    model = CTRLC(get_config("official-tiny", input_size=(128, 96), max_lines=32)).eval()
    with torch.no_grad():  # a non-trivial value in every buffer too (frozen batch norms)
        for name, buf in model.named_buffers():
            if buf.is_floating_point():
                buf.uniform_(0.5, 1.5)
    return model


def _forward(model):
    g = torch.Generator().manual_seed(1)
    images = torch.randn(1, 3, 96, 128, generator=g)
    lines = torch.nn.functional.normalize(torch.randn(1, 32, 3, generator=g), dim=-1)
    with torch.no_grad():
        out = model(images, lines)
    return torch.cat([out.zvp.ravel(), out.fovy.ravel(), out.hl.ravel(), out.vline_logits.ravel()])


def test_fp16_export_round_trip(tmp_path):
    model = _small_model()
    src = tmp_path / "best.pth"
    CK.save_checkpoint(model, src, train_config={"model": "official-tiny"}, step=7, epoch=1, optimizer={"state": {}})
    out = tmp_path / "w.pth"
    prov = CK.export_checkpoint(src, out, fp16=True, provenance={"note": "test"})
    assert prov["step"] == 7 and prov["note"] == "test" and prov["torch"] == str(torch.__version__)
    stored = read_checkpoint(out)
    assert "optimizer" not in stored and stored["weights_dtype"] == "float16"
    assert all(v.dtype == torch.float16 for v in stored["model"].values() if v.is_floating_point())
    loaded, _ = CK.load_model(out)
    assert loaded.config == model.config  # input_size and max_lines included
    # the reference: the source weights rounded to fp16 here, independently of the export
    ref = _small_model()
    ref.load_state_dict({k: v.half().float() if v.is_floating_point() else v for k, v in model.state_dict().items()})
    for k, v in loaded.state_dict().items():
        assert v.dtype == model.state_dict()[k].dtype
        torch.testing.assert_close(v, ref.state_dict()[k], rtol=0, atol=0)
        torch.testing.assert_close(v, model.state_dict()[k], rtol=1e-3, atol=1e-4)  # fp16 precision
    got, want, exact = _forward(loaded), _forward(ref), _forward(model)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-6)
    assert 0 < (got - exact).abs().max() < 5e-2  # fp16 rounding moves the outputs, a little
    # fp32 export: bit-identical weights
    CK.export_checkpoint(src, tmp_path / "w32.pth")
    loaded32, _ = CK.load_model(tmp_path / "w32.pth")
    torch.testing.assert_close(_forward(loaded32), exact, rtol=0, atol=0)


def test_cli_export_of_a_run_folder_writes_weights_and_card(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    model = _small_model()
    cfg = {"model": "cpu-small", "data": ["synthetic:1"], "batch_size": 4, "out": str(run)}
    CK.save_checkpoint(model, run / "best.pth", train_config=cfg, step=20, epoch=2)
    CK.save_checkpoint(_small_model(1), run / "last.pth", train_config=cfg, step=30, epoch=3)
    rows = [{"kind": "note", "time": 100.0, "message": "backbone resnet18: random init (no --backbone-weights)"},
            {"kind": "start", "time": 100.0, "config": cfg, "step": 0, "epoch": 0},
            {"kind": "train", "time": 160.0, "step": 10, "epoch": 1, "loss": 3.0, "loss_zvp": 0.5, "images_per_s": 2.0},
            {"kind": "eval", "time": 170.0, "step": 20, "epoch": 2, "val/n": 4, "val/horizon_auc": 0.4},
            {"kind": "resume", "time": 1000.0, "step": 20, "epoch": 2},
            {"kind": "train", "time": 1030.0, "step": 30, "epoch": 3, "loss": 2.0, "loss_zvp": 0.25, "images_per_s": 4.0},
            {"kind": "eval", "time": 1040.0, "step": 30, "epoch": 3, "val/n": 4, "val/horizon_auc": 0.3}]
    (run / "log.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    (run / "config.json").write_text(json.dumps({"config": cfg, "world_size": 1}))
    out = tmp_path / "weights" / "demo.pth"
    out.parent.mkdir()
    assert cli.main(["export-checkpoint", str(run), str(out), "--fp16"]) == 0
    prov = CK.checkpoint_provenance(out)
    assert prov["source"] == "best.pth" and prov["step"] == 20  # a run folder: its best checkpoint
    t = prov["log_summary"]
    assert t["steps"] == 30 and t["images_seen"] == 120 and t["wall_s"] == pytest.approx(70 + 40)  # two segments
    assert t["best_val"]["step"] == 20 and t["final_train"]["loss"] == 2.0 and t["images_per_s"] == 3.0
    assert prov["train_command"].startswith("ctrlc train --config cpu-small --data synthetic:1 --out")
    assert "--batch-size 4" in prov["train_command"]
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["file"] == "demo.pth" and card["weights_dtype"] == "float16" and card["metrics"] is None
    assert card["num_parameters"] == sum(p.numel() for p in model.parameters())
    md = out.with_suffix(".md").read_text()
    assert "random init" in md and "Not measured yet" in md
    assert "from random init" in CK.shipped_note(out)  # the note reads the card
    capsys.readouterr()
    for argv, msg in ((["export-checkpoint", str(tmp_path / "nothing"), str(out)], "no such run folder"),
                      (["export-checkpoint", str(run), str(tmp_path / "x.pt")], "must end in .pth"),
                      (["export-checkpoint", str(run / "config.json"), str(tmp_path / "x.pth")], "not a readable"),
                      (["export-checkpoint", str(run), str(out), "--log", str(tmp_path / "no.jsonl")], "--log")):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0], err
    assert not (tmp_path / "x.pth").exists()


def test_export_refuses_a_checkpoint_of_another_format(tmp_path):
    model = _small_model()
    torch.save({"model": model.state_dict(), "config": dataclasses.asdict(model.config)}, tmp_path / "other.pth")
    CK.load_model(tmp_path / "other.pth")  # loadable ...
    with pytest.raises(CK.CheckpointLoadError, match="not a checkpoint of this project"):  # ... but not ours to export
        CK.export_checkpoint(tmp_path / "other.pth", tmp_path / "o.pth")
    assert not (tmp_path / "o.pth").exists()


def test_the_cards_text_follows_the_run_it_describes():
    """The opening paragraph names the run's preset, its device and where it started, and the
    attention grid its config gives."""
    from ctrlc_core.model.card import what_it_is

    cfg = dataclasses.asdict(get_config("cpu-small", input_size=(256, 256), dilation=True))
    text = what_it_is(cfg, {"config": {"model": "cpu-small", "init_weights": "parent.pth"}, "device": "cuda:0"})
    assert "`cpu-small` preset" in text and "layer4 dilated" in text and "16x16 attention cells" in text
    assert "trained on a GPU, fine-tuned from `parent.pth`" in text and "random initialization" not in text
    text = what_it_is(get_config("paper").__dict__ | {"input_size": (512, 512)}, {"config": {"model": "paper"}, "device": "cpu"})
    assert "`paper` preset: ResNet-50" in text and "16x16 attention cells" in text and "a CPU with no GPU" in text
    assert "random initialization" in text and "an unrecorded device" in what_it_is(cfg)


def test_the_shipped_note_counts_the_panoramas_its_card_names(tmp_path):
    """The note printed with the shipped weights takes the training panoramas' count from the
    card beside the file (the last run's data note), and says no number without one."""
    ckpt = tmp_path / "w.pth"
    ckpt.write_bytes(b"")
    notes = ["data: 200 per epoch from synthetic scenes 640x480, gsv cameras",
             "data: 600 per epoch from ../shared/data/panoramas: 7 training + 2 held-out panoramas, crops 640x640"]
    ckpt.with_suffix(".json").write_text(json.dumps({"training": {"notes": notes}}))
    assert "on synthetic scenes and crops of 7 real panoramas;" in CK.shipped_note(ckpt)
    ckpt.with_suffix(".json").write_text(json.dumps({"training": {"notes": notes[:1]}}))
    assert "on synthetic scenes and real panoramas;" in CK.shipped_note(ckpt)


def test_calibrate_with_refine_raises_the_confidence_where_the_search_fixed_the_focal(shipped):
    """Through the calibrator, as `ctrlc calibrate --refine` runs: the shipped network on the demo
    scene, whose FoV the horizon search resolves; the refined answer's confidence carries the
    focal factor 0.75 instead of the network's 0.5, the same line scores, and a known focal keeps
    its factor of 1."""
    from ctrlc_core.calibration import KnownFocal
    from ctrlc_core.data.demo_scene import load_demo_scene
    from ctrlc_core.network_calibrator import Calibrator

    image = load_demo_scene().image
    plain = Calibrator.from_checkpoint(shipped).calibrate(image)
    refined = Calibrator.from_checkpoint(shipped, refine=True).calibrate(image)
    assert refined.extras["refinement"]["fov_source"] == "search"
    assert np.array_equal(refined.vline_scores, plain.vline_scores)
    assert refined.confidence == pytest.approx(plain.confidence * 1.5) and 0.0 < refined.confidence <= 1.0
    known = Calibrator.from_checkpoint(shipped, refine=True, focal=KnownFocal(vfov_deg=50.0)).calibrate(image)
    known_plain = Calibrator.from_checkpoint(shipped, focal=KnownFocal(vfov_deg=50.0)).calibrate(image)
    assert known.extras["refinement"]["fov_source"] == "given" and known.confidence == pytest.approx(known_plain.confidence)
