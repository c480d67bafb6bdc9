"""The training engine (ctrlc_core.train, ``ctrlc train``) on a tiny network and tiny synthetic
scenes: the loss goes down, a killed run resumes to the same weights, two-process DDP (gloo,
through torchrun) equals one process with the same global batch, a non-finite loss stops with
the sample ids and keeps the last good checkpoint, Ctrl-C saves, configs override and are
saved, hooks receive their documented payloads, backbone weights are found without download."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from ctrlc_core import metrics as M
from ctrlc_core import train as T
from ctrlc_core.train import engine
from ctrlc_core.train.run_folder import RunLog
from ctrlc_core.model import get_config
from ctrlc_core.data import sources as S
from ctrlc_core.data.dataset import CalibrationDataset, collate
from ctrlc_core.data.synthetic import render_scene
from ctrlc_core.losses import CTRLCCriterion, LossWeights
from ctrlc_core.model import build_model
from ctrlc_core.model.checkpoint import load_model
from ctrlc_core.model.official import read_checkpoint
from conftest import requires_bf16, sigint_default

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# 4 steps per epoch, 2 epochs; a periodic checkpoint mid-epoch 0 (step 3) and at step 6.
TINY = ["model=official-tiny", "input_size=64x64", "num_lines=32", "synthetic_size=96x72", "batch_size=2",
        "epoch_size=8", "epochs=2", "val_size=4", "num_workers=0", "threads=1", "log_every=1",
        "checkpoint_every=3", "preview_every=4", "lr=1e-3", "lr_backbone=1e-3", "warmup_steps=0", "lr_drop=1",
        "progress=false"]


def tiny(out, *more) -> T.TrainConfig:
    return T.apply_overrides(T.RECIPES["cpu-small"], TINY + [f"out={out}", *more])


class Recorder:
    def __init__(self):
        self.steps, self.evals, self.checkpoints = [], [], []

    def on_step(self, info):
        self.steps.append(info)

    def on_eval(self, info):
        self.evals.append(info)

    def on_checkpoint(self, info):
        self.checkpoints.append(info)


def _env():
    return {**os.environ, "PYTHONPATH": REPO, "OMP_NUM_THREADS": "1"}


def _state(path):
    return read_checkpoint(path)["model"]


def _max_diff(a, b):
    assert a.keys() == b.keys()
    return max(float((a[k].double() - b[k].double()).abs().max()) if a[k].numel() else 0.0 for k in a)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted tiny run (8 steps, dropout on) with every hook recorded."""
    out = tmp_path_factory.mktemp("train") / "ref"
    rec = Recorder()
    result = T.train(tiny(out), hooks=[rec], echo=None)
    return out, rec, result


def _val_batch(cfg):
    """The run's validation samples, rebuilt independently of the engine's validation pass."""
    src = S.SyntheticSource(cfg.source_options())
    return [CalibrationDataset([], cfg.dataset_options()).load_record(r, np.random.default_rng([cfg.seed, 99, k]), k)
            for k, r in enumerate(src.val_records(cfg.val_size))]


def test_loss_goes_down_on_synthetic_scenes(reference):
    out, rec, result = reference
    assert result.status == "done" and result.step == 8 and result.epoch == 2
    cfg = T.load_resume_config(out)
    batch = collate(_val_batch(cfg))
    criterion = CTRLCCriterion()
    torch.manual_seed(cfg.seed)  # the engine's initialisation
    init = build_model(cfg.model_config()).eval()
    trained, _ = load_model(out / "last.pth")
    with torch.no_grad():
        before = float(criterion(init(batch["image"], batch["lines"], batch["line_mask"]), batch)[0])
        after = float(criterion(trained(batch["image"], batch["lines"], batch["line_mask"]), batch)[0])
    assert after < 0.9 * before, (before, after)
    losses = [s.loss for s in rec.steps]
    assert np.mean(losses[-3:]) < np.mean(losses[:3])


def test_checkpoints_load_for_inference_at_the_trained_size(reference):
    from ctrlc_core import calibrate as C

    out, _, _ = reference
    model, _ = load_model(out / "best.pth")
    assert model.config.input_size == (64, 64) and model.config.max_lines == 32
    calibrator, _ = C.build_calibrator(str(out / "last.pth"), "network")
    assert calibrator.options.input_size == (64, 64) and calibrator.options.num_lines == 32
    cal = calibrator.calibrate(render_scene(5, 96, 72).image)
    assert np.isfinite(cal.pitch_deg) and cal.method == "network"


def test_config_is_saved_with_the_run_and_overrides_parse(reference, tmp_path):
    out, _, _ = reference
    cfg = tiny(out)
    saved = json.loads((out / "config.json").read_text())
    assert T.config_from_dict(saved["config"]) == cfg
    assert T.config_from_dict(read_checkpoint(out / "last.pth")["train_config"]) == cfg
    assert T.config_from_dict(read_checkpoint(out / "best.pth")["train_config"]) == cfg
    c = T.apply_overrides(T.RECIPES["paper"], ["lr=3e-4", "batch_size=8", "input_size=256x192", "aux_loss=false",
                                               "crop_sizes=640x640,640x480", "lr_drop=20,25", "model.dropout=0",
                                               "backbone_weights=none", "data=synthetic:1,panos:/x:2"])
    assert (c.lr, c.batch_size, c.input_size, c.aux_loss, c.lr_drop) == (3e-4, 8, (256, 192), False, (20, 25))
    assert c.crop_sizes == ((640, 640), (640, 480)) and c.data == ("synthetic:1", "panos:/x:2")
    assert c.model_config().dropout == 0.0 and c.model_config().backbone == "resnet50" and c.backbone_weights is None
    # the paper recipe is the official one
    p = T.RECIPES["paper"]
    assert (p.lr, p.lr_backbone, p.weight_decay, p.batch_size, p.epochs, p.lr_drop, p.lr_gamma, p.clip_max_norm) == \
        (1e-4, 1e-4, 1e-4, 48, 30, (20,), 0.1, 0.1)
    assert p.loss_weights() == LossWeights() and p.aux_loss and p.model_config() == get_config("paper")
    for bad in (["nope=1"], ["lr=fast"], ["model.nope=1"], ["precision=fp8"], ["input_size=12"], ["data=folder:/x"]):
        with pytest.raises(T.TrainError):
            T.apply_overrides(T.RECIPES["paper"], bad)


def test_hooks_receive_the_documented_payloads(reference):
    out, rec, _ = reference
    cfg = tiny(out)
    assert [s.step for s in rec.steps] == list(range(1, 9))
    s = rec.steps[-1]
    assert (s.epoch, s.step_in_epoch, s.steps_per_epoch, s.world_size) == (1, 4, 4, 1)
    assert {"loss_zvp", "loss_zvp_0", "loss_fovy", "loss_hl", "loss_vline_ce", "loss_hline_ce_0"} <= set(s.terms)
    assert set(s.lr) == {"lr", "lr_backbone"} and s.lr["lr"] == pytest.approx(1e-4)  # dropped x0.1 after epoch 1
    assert s.images_per_s > 0 and 0 <= s.data_wait <= 1
    # the JSONL log holds every step's scalars, the evals and the checkpoints
    lines = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    train_lines = [x for x in lines if x["kind"] == "train"]
    assert [x["step"] for x in train_lines] == list(range(1, 9))
    assert train_lines[-1]["loss"] == pytest.approx(s.loss) and train_lines[-1]["loss_zvp_0"] == pytest.approx(s.terms["loss_zvp_0"])
    assert [x["reason"] for x in lines if x["kind"] == "checkpoint"].count("periodic") == 2
    assert any("random init" in x.get("message", "") for x in lines if x["kind"] == "note")

    assert [(e.step, e.full) for e in rec.evals] == [(0, True), (4, False), (4, True), (8, False), (8, True)]
    assert [c.reason for c in rec.checkpoints][:2] == ["periodic", "best"]
    final = rec.evals[-1]
    assert len(final.samples) == 4 and final.metrics["n"] == 4
    val = _val_batch(cfg)
    layers = []
    for p, v in zip(final.samples, val):
        seed = int(p.sample_id.split(":")[1])
        sc = render_scene(seed, 96, 72)  # the id names the scene: its GT is the sample's GT
        assert np.array_equal(p.image, sc.image) and (p.width, p.height) == (96, 72)
        assert np.allclose(p.camera.zenith_vp, sc.zenith_vp) and np.allclose(p.zenith_vp, sc.zenith_vp)
        assert p.layers["zvp"].shape == (2, 3) and p.layers["fovy"].shape == (2,) and p.layers["vline"].shape == (2, 32)
        assert p.segments_px.shape == (32, 4) and p.line_mask.dtype == bool and p.vline_labels.dtype == np.int8
        assert np.array_equal(p.vline_labels, v["vline_labels"].numpy())
        assert p.calibration.vfov_deg == pytest.approx(np.degrees(p.layers["fovy"][-1]))
        layers.append((p.layers["hl"][-1], sc.horizon))
    # the reported horizon AUC, recomputed from the final layer's horizon head
    errors = [M.horizon_errors(h, g, 96, 72)[0] for h, g in layers]
    assert final.metrics["horizon_auc"] == pytest.approx(M.horizon_auc(np.array(errors)), abs=1e-9)
    assert rec.checkpoints[-1].path == out / "last.pth"


KILLER = """
import os, signal, sys
from ctrlc_core import train as T
class Kill:
    def on_step(self, info):
        if info.step == 7:  # mid-epoch 1; the last checkpoint is the periodic one of step 6 (mid-epoch 1 too)
            os.kill(os.getpid(), signal.SIGKILL)
T.train(T.apply_overrides(T.RECIPES["cpu-small"], sys.argv[1:]), hooks=[Kill()], echo=None)
"""


def test_killed_run_resumes_to_the_same_weights(reference, tmp_path):
    ref_out, _, _ = reference
    out = tmp_path / "killed"
    args = TINY + [f"out={out}", "num_workers=1"]  # workers or not: the same batches
    with open(tmp_path / "killed.log", "wb") as log:  # a file, not a pipe: no orphan can hold it open
        proc = subprocess.run([sys.executable, "-c", KILLER, *args], env=_env(), cwd=REPO, stdout=log, stderr=log, timeout=600)
    assert proc.returncode == -signal.SIGKILL, (tmp_path / "killed.log").read_text()[-2000:]
    ckpt = read_checkpoint(out / "last.pth")
    assert (ckpt["step"], ckpt["epoch"], ckpt["step_in_epoch"]) == (6, 1, 2)
    at_kill = ckpt["model"]
    result = T.train(T.load_resume_config(out), resume=out, echo=None)
    assert result.step == 8
    ref, resumed = _state(ref_out / "last.pth"), _state(out / "last.pth")
    assert _max_diff(ref, resumed) <= 1e-6
    assert _max_diff(ref, at_kill) > 1e-4  # the resumed run did train on
    log = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert [x["kind"] for x in log].count("resume") == 1


def test_resume_takes_the_new_schedule(reference, tmp_path):
    """A resume may change the schedule (here: two more epochs, the drop moved to epoch 3): the
    position is restored, the lr follows the new config, not the one saved with the scheduler."""
    import shutil

    ref_out, _, _ = reference
    out = tmp_path / "longer"
    shutil.copytree(ref_out, out)
    cfg = T.apply_overrides(T.load_resume_config(out), [f"out={out}", "epochs=4", "lr_drop=3", "lr_gamma=0.5"])
    result = T.train(cfg, resume=out, echo=None)
    assert result.step == 16
    log = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    lrs = {x["step"]: x["lr"] for x in log if x["kind"] == "train"}
    # 4 steps per epoch, no warm-up: steps 1-12 (epochs 0-2) at 1e-3 (the saved run had dropped at
    # epoch 1), steps 13-16 at 5e-4; the log reports the lr each step used
    assert lrs[9] == pytest.approx(1e-3) and lrs[12] == pytest.approx(1e-3)
    assert lrs[13] == pytest.approx(5e-4) and lrs[16] == pytest.approx(5e-4)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_process_ddp_equals_one_process(tmp_path):
    common = TINY + ["batch_size=4", "epochs=1", "max_steps=2", "val_size=2", "model.dropout=0", "preview_every=0",
                     "checkpoint_every=0"]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(_free_port()), "-m", "apps.cli", "train", "--out", str(tmp_path / "ddp"),
           *[f"--set={s}" for s in common]]
    proc = subprocess.run(cmd, env=_env(), cwd=REPO, capture_output=True, timeout=600)
    assert proc.returncode == 0, proc.stderr.decode()[-3000:]
    single = T.train(T.apply_overrides(T.RECIPES["cpu-small"], common + [f"out={tmp_path / 'one'}"]), echo=None)
    assert single.step == 2
    log = [json.loads(x) for x in (tmp_path / "ddp" / "log.jsonl").read_text().splitlines()]
    start = [x for x in log if x["kind"] == "start"]
    assert len(start) == 1 and start[0]["world_size"] == 2  # rank 0 alone writes
    one = [json.loads(x) for x in (tmp_path / "one" / "log.jsonl").read_text().splitlines()]
    ddp_loss = [x["loss"] for x in log if x["kind"] == "train"]
    one_loss = [x["loss"] for x in one if x["kind"] == "train"]
    # rank r takes every second index of the same shuffle: the two ranks' batches of 2 are the
    # single process's batch of 4, so the loss averaged over ranks is the 4-image loss
    assert ddp_loss == pytest.approx(one_loss, rel=1e-5)
    # float32 reduction order differs between the two; Adam amplifies it where gradients are
    # near zero (~1e-5 measured with a normalized backbone). Unsynchronized gradients would differ
    # by a whole step, ~lr = 1e-3.
    assert _max_diff(_state(tmp_path / "ddp" / "last.pth"), _state(tmp_path / "one" / "last.pth")) <= 1e-4


def test_non_finite_loss_stops_naming_the_samples(tmp_path, monkeypatch):
    calls = []

    class Poisoned(CTRLCCriterion):
        def forward(self, outputs, targets):
            total, terms = super().forward(outputs, targets)
            if torch.is_grad_enabled():
                calls.append(list(targets["sample_id"]))
                if len(calls) == 3:
                    return total * float("nan"), terms
            return total, terms

    monkeypatch.setattr(engine, "CTRLCCriterion", Poisoned)
    cfg = tiny(tmp_path / "nan", "checkpoint_every=2", "val_size=0", "preview_every=0")
    with pytest.raises(T.NonFiniteLossError) as err:
        T.train(cfg, echo=None)
    assert err.value.step == 3 and err.value.sample_ids == calls[2]
    # the ids are the samples the data order puts at step 3, computed independently
    ds = S.MixedDataset([S.SyntheticSource(cfg.source_options())], [1.0], 8, cfg.dataset_options(), cfg.seed)
    keys = list(S.EpochSampler(8, seed=cfg.seed))[4:6]
    assert err.value.sample_ids == [ds[k]["sample_id"] for k in keys]
    assert all(i in str(err.value) for i in calls[2])
    ckpt = read_checkpoint(tmp_path / "nan" / "last.pth")
    assert ckpt["step"] == 2 and err.value.checkpoint == str(tmp_path / "nan" / "last.pth")
    load_model(tmp_path / "nan" / "last.pth")
    stop = [json.loads(x) for x in (tmp_path / "nan" / "log.jsonl").read_text().splitlines()][-1]
    assert stop["kind"] == "stop" and stop["sample_ids"] == calls[2]


def test_ctrl_c_saves_a_loadable_checkpoint(tmp_path):
    out = tmp_path / "sigint"
    flags = ["--epochs", "100", "--checkpoint-every", "0", "--preview-every", "0", "--val-size", "0"]  # one flag per field
    mine = {f.lstrip("-").replace("-", "_") for f in flags[::2]}
    args = [f"--set={s}" for s in TINY if s.split("=")[0] not in mine] + ["--out", str(out), *flags]
    proc = subprocess.Popen([sys.executable, "-m", "apps.cli", "train", *args], env=_env(), cwd=REPO, preexec_fn=sigint_default,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    log = out / "log.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and '"kind": "train"' in log.read_text():
            break
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=300)
    stderr = stderr.decode()
    assert proc.returncode == 130, stderr[-2000:]
    assert "Traceback" not in stderr and "interrupted at step" in stderr
    model, _ = load_model(out / "last.pth")
    ckpt = read_checkpoint(out / "last.pth")
    assert ckpt["step"] >= 1 and ckpt["optimizer"]["state"]
    assert [x["reason"] for x in map(json.loads, log.read_text().splitlines()) if x["kind"] == "checkpoint"] == ["interrupted"]
    assert T.load_resume_config(out).epochs == 100


@requires_bf16
def test_bf16_autocast_trains_on_cpu(tmp_path):
    r = T.train(tiny(tmp_path / "bf16", "precision=bf16", "max_steps=2", "val_size=0", "preview_every=0"), echo=None)
    assert r.status == "max_steps" and r.step == 2
    lines = [json.loads(x) for x in (tmp_path / "bf16" / "log.jsonl").read_text().splitlines()]
    assert all(np.isfinite(x["loss"]) for x in lines if x["kind"] == "train")
    assert [x["precision"] for x in lines if x["kind"] == "start"] == ["bf16"]


def test_bf16_without_bf16_kernels_trains_in_fp32_and_says_so(tmp_path, monkeypatch):
    """The fallback on every machine: no bf16 kernels (forced) -> the same steps as an fp32 run."""
    common = ("max_steps=2", "val_size=0", "preview_every=0")
    monkeypatch.setenv("CTRLC_BF16", "off")
    r = T.train(tiny(tmp_path / "fallback", "precision=bf16", *common), echo=None)
    monkeypatch.delenv("CTRLC_BF16")
    ref = T.train(tiny(tmp_path / "fp32", "precision=fp32", *common), echo=None)
    assert r.status == ref.status == "max_steps"
    log = [json.loads(x) for x in (tmp_path / "fallback" / "log.jsonl").read_text().splitlines()]
    assert [x["precision"] for x in log if x["kind"] == "start"] == ["fp32"]
    assert [x["config"]["precision"] for x in log if x["kind"] == "start"] == ["bf16"]  # what was asked stays recorded
    notes = [x["message"] for x in log if x["kind"] == "note" and "bf16" in x["message"]]
    assert len(notes) == 1 and "runs as fp32" in notes[0] and "\n" not in notes[0]
    ref_log = [json.loads(x) for x in (tmp_path / "fp32" / "log.jsonl").read_text().splitlines()]
    losses = [x["loss"] for x in log if x["kind"] == "train"]
    assert losses == [x["loss"] for x in ref_log if x["kind"] == "train"]  # fp32 itself, step for step


def test_backbone_weights_from_a_file_or_the_cache_never_downloaded(tmp_path, monkeypatch):
    import torchvision

    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "home"))
    cfg = T.apply_overrides(T.RECIPES["cpu-small"], ["model=official-tiny"])
    path, note = T.resolve_backbone_weights(cfg)
    assert path is None and "random init" in note
    torch.manual_seed(1)
    state = torchvision.models.resnet18(weights=None).state_dict()
    cached = tmp_path / "home" / "hub" / "checkpoints" / T.standard_backbone_file("resnet18")
    cached.parent.mkdir(parents=True)
    torch.save(state, cached)
    path, note = T.resolve_backbone_weights(cfg)
    assert path == str(cached) and "cache" in note
    model = build_model(cfg.model_config(), pretrained_backbone=path)
    assert torch.equal(model.backbone[0].body.layer3[0].conv1.weight, state["layer3.0.conv1.weight"])
    given = T.apply_overrides(cfg, [f"backbone_weights={tmp_path / 'missing.pth'}"])
    with pytest.raises(T.TrainError, match="not found"):
        T.resolve_backbone_weights(given)


def test_cli_train_bad_input_is_one_line(tmp_path, capsys, reference):
    from apps import cli

    ref_out, _, _ = reference
    assert cli.main(["train", "--set", "nope=1"]) == 2
    assert cli.main(["train", "--data", f"panos:{tmp_path / 'none'}", "--out", str(tmp_path / "x")]) == 2
    assert cli.main(["train", "--out", str(ref_out), *[f"--set={s}" for s in TINY]]) == 2  # never overwrites a run
    assert cli.main(["train", "--resume", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) >= 4 and all(line.startswith("ctrlc train: ") for line in err[-4:])
    assert "already holds a run" in err[-2] and "Traceback" not in "".join(err)


def test_summarize_log_leaves_out_a_torn_last_line(reference, tmp_path):
    ref_out, _, _ = reference
    whole = T.summarize_log(ref_out / "log.jsonl")
    torn = tmp_path / "log.jsonl"
    text = (ref_out / "log.jsonl").read_text()
    torn.write_text(text + '{"kind": "train", "step": 9, "lo')  # killed mid-write
    assert T.summarize_log(torn) == whole
    rows = [json.loads(x) for x in text.splitlines()]
    assert whole["steps"] == max(r["step"] for r in rows if "step" in r) == 8


def test_resume_refuses_another_epoch_size(reference, tmp_path):
    import shutil

    ref_out, _, _ = reference
    out = tmp_path / "other"
    shutil.copytree(ref_out, out)
    cfg = T.apply_overrides(T.load_resume_config(out), [f"out={out}", "epochs=3", "epoch_size=12"])
    with pytest.raises(T.TrainError, match="epoch_size 12 differs from the run's 8"):
        T.train(cfg, resume=out, echo=None)



def test_a_checkpoint_runs_at_the_input_it_was_trained_on(tmp_path):
    """One input contract: the run's input_size and num_lines drive the data AND the network, the
    checkpoint carries them, and inference on it prepares images that way; the network-only
    spelling (model.input_size / model.max_lines) is refused with one line."""
    from ctrlc_core.calibrate import build_calibrator
    from ctrlc_core.data.demo_scene import load_demo_scene

    for bad in (["model.input_size=128,96"], ["model.max_lines=8"]):
        with pytest.raises(T.TrainError, match=r"set (input_size|num_lines) instead") as info:
            tiny(tmp_path / "x", *bad)
        assert "\n" not in str(info.value)
    r = T.train(tiny(tmp_path / "run", "input_size=64,64", "num_lines=32", "max_steps=1", "val_size=0",
                     "preview_every=0"), echo=None)
    assert r.status == "max_steps"
    calibrator, _ = build_calibrator(str(tmp_path / "run" / "last.pth"), "network")
    assert calibrator.options.input_size == (64, 64) and calibrator.options.num_lines == 32
    auto, _ = build_calibrator(str(tmp_path / "run" / "last.pth"))  # the default: auto's network is the same
    assert auto.network.options.input_size == (64, 64) and auto.network.options.num_lines == 32
    prepared = calibrator.prepare(load_demo_scene().image)
    assert prepared.pixels.shape == (3, 64, 64) and prepared.lines.shape == (32, 3)
    # the data pipeline of that run used the same settings
    cfg = T.load_resume_config(tmp_path / "run")
    assert cfg.dataset_options().input_size == (64, 64) and cfg.dataset_options().num_lines == 32
    bad_saved = dataclasses.replace(cfg, model_overrides={**cfg.model_overrides, "max_lines": 8})
    with pytest.raises(T.TrainError, match="model.max_lines: set num_lines instead"):
        T.validate(bad_saved)


def test_a_run_saved_with_a_network_only_input_override_resumes_at_the_networks_size(tmp_path):
    """Runs saved before the one input contract could set model.input_size / model.max_lines: the
    network was built with those, so a resume takes them for the data too, and says so."""
    out = tmp_path / "run"
    assert T.train(tiny(out, "max_steps=1", "val_size=0", "preview_every=0"), echo=None).step == 1
    ckpt = read_checkpoint(out / "last.pth")
    old = dict(ckpt["train_config"], input_size=[96, 80], num_lines=16,  # what such a run's data used
               model_overrides={"input_size": [64, 64], "max_lines": 32})  # what its network was built with
    torch.save({**ckpt, "train_config": old}, out / "last.pth")
    notes = []
    cfg = T.load_resume_config(out, notes)
    assert (cfg.input_size, cfg.num_lines, cfg.model_overrides) == ((64, 64), 32, {})
    assert len(notes) == 2 and "model.input_size=64x64" in notes[0] and "the data used 96x80" in notes[0]
    r = T.train(T.apply_overrides(cfg, ["max_steps=2"]), resume=out, echo=None)
    assert r.step == 2
    torch.save({**read_checkpoint(out / "last.pth"), "train_config": old}, out / "last.pth")
    code = subprocess.run([sys.executable, "-m", "apps.cli", "train", "--resume", str(out), "--set", "max_steps=3"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert code.returncode == 0, code.stderr
    assert "ctrlc train: the saved config set model.max_lines=32" in code.stderr


def test_a_run_stopped_on_an_epochs_last_step_validates_that_epoch_after_resume(reference, tmp_path):
    """Ctrl-C during step 4, the last of epoch 0: the checkpoint says step_in_epoch == steps per
    epoch. The resumed run must end that epoch as the uninterrupted one did: the full validation
    at step 4 (and best.pth), then epoch 1, to the same weights."""
    ref_out, ref_rec, _ = reference

    class CtrlCAtStep3:
        def on_step(self, info):
            if info.step == 3:  # read by step 4's train_step: the run stops after step 4
                os.kill(os.getpid(), signal.SIGINT)

    out = tmp_path / "run"
    r = T.train(tiny(out), hooks=[CtrlCAtStep3()], echo=None)
    assert (r.status, r.step) == ("interrupted", 4)
    ckpt = read_checkpoint(out / "last.pth")
    assert (ckpt["epoch"], ckpt["step_in_epoch"]) == (0, 4)
    assert not (out / "best.pth").exists()  # epoch 0's validation did not run yet
    rec = Recorder()
    r = T.train(T.load_resume_config(out), hooks=[rec], resume=out, echo=None)
    assert r.step == 8 and (out / "best.pth").exists()
    full = [(e.step, e.epoch) for e in rec.evals if e.full]
    assert full == [(e.step, e.epoch) for e in ref_rec.evals if e.full and e.step >= 4] == [(4, 1), (8, 2)]
    assert _max_diff(_state(ref_out / "last.pth"), _state(out / "last.pth")) <= 1e-6


def test_a_damaged_log_line_before_the_last_is_an_error_not_skipped(tmp_path):
    from ctrlc_core.jsonable import read_jsonl

    log = tmp_path / "log.jsonl"
    log.write_text('{"kind": "train", "step": 1}\n{"kind": "tra\n{"kind": "train", "step": 3}\n\n')
    with pytest.raises(ValueError, match=r"log.jsonl:2: not a JSON object"):
        read_jsonl(log)
    # an older resumed log: the torn write and the next record on one line; the record is kept
    log.write_text('{"kind": "train", "step": 1}\n{"kind": "tra{"kind": "note", "message": "x"}\n{"kind": "train", "step": 3}\n')
    assert [r["kind"] for r in read_jsonl(log)] == ["train", "note", "train"]
    log.write_text('{"kind": "train", "step": 1}\n\n{"kind": "train", "step": 2, "lo')  # torn last line
    assert read_jsonl(log) == [{"kind": "train", "step": 1}]
    # a resumed run appends after cutting the torn line off: it never ends up inside the log
    RunLog(log, None).write("note", message="resumed")
    assert [r["kind"] for r in read_jsonl(log)] == ["train", "note"]


def _panos(folder, n=6):
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        img = rng.integers(0, 255, (64, 128, 3), dtype=np.uint8)
        cv2.line(img, (0, 32), (127, 32), (255, 255, 255), 2)
        cv2.imwrite(str(folder / f"p{i}.png"), img)
    return folder


def test_the_held_out_panoramas_are_recorded_and_a_resume_checks_them(tmp_path):
    panos = _panos(tmp_path / "panos")
    out = tmp_path / "run"
    cfg = tiny(out, f"data=panos:{panos}:1", "val_fraction=0.34", "max_steps=1", "val_size=2", "preview_every=0",
               "synthetic_size=96x72", "crop_sizes=48x32")
    T.train(cfg, echo=None)
    info = json.loads((out / "config.json").read_text())
    src = S.PanoramaSource(panos, cfg.source_options())
    want = {f"panos:{panos.resolve()}": [p.name for p in src.val]}
    assert info["held_out"] == want and read_checkpoint(out / "last.pth")["held_out"] == want
    (panos / src.val[0].name).unlink()  # a held-out panorama gone: the run's validation is not what it was
    with pytest.raises(T.TrainError, match=r"held-out panoramas differ from the run's.*no longer " + src.val[0].name):
        T.train(T.apply_overrides(T.load_resume_config(out), ["max_steps=2"]), resume=out, echo=None)


def test_a_val_list_that_overlaps_the_training_data_is_refused(tmp_path):
    from ctrlc_core.data import benchmark_builder as B

    from test_benchmark_builder import room_pano

    panos = tmp_path / "panos"
    panos.mkdir()
    for k in range(3):
        cv2.imwrite(str(panos / f"room{k}.jpg"), room_pano(512, 256, seed=k)[..., ::-1])
    bench = tmp_path / "bench"
    report = B.build_benchmark(panos, bench, crops_per_pano=1, size=(96, 96), split=(1.0, 0.0, 0.0))
    assert report.rows["train"] >= 1
    listed = bench / "gsv_train.csv"
    common = ["max_steps=1", "val_size=2", "preview_every=0", "crop_sizes=48x32"]
    with pytest.raises(T.TrainError, match="shares .* image"):  # the same list twice
        T.train(tiny(tmp_path / "a", f"data=list:{listed}:1", f"val=list:{listed}", *common), echo=None)
    with pytest.raises(T.TrainError, match="trains on"):  # crops of panoramas that the panos: source trains on
        T.train(tiny(tmp_path / "b", f"data=panos:{panos}:1", f"val=list:{listed}", "val_fraction=0.01", *common),
                echo=None)
    other = tmp_path / "bench2"  # a second build of the same folder: other crops, the same panoramas
    B.build_benchmark(panos, other, crops_per_pano=1, size=(96, 96), split=(1.0, 0.0, 0.0), seed=7)
    with pytest.raises(T.TrainError, match=f"list:{listed} trains on"):
        T.train(tiny(tmp_path / "c", f"data=list:{listed}:1", f"val=list:{other / 'gsv_train.csv'}", *common), echo=None)
    assert {Path(r.name).parent.name for r in S.RecordSource(listed, S.SourceOptions()).records} == {"room0", "room1", "room2"}
    with pytest.raises(T.TrainError, match="holds out for validation"):  # the list trains on the held-out panorama
        T.train(tiny(tmp_path / "d", f"data=panos:{panos}:1,list:{listed}:1", "val_fraction=0.01", *common),
                echo=None)
    elsewhere = tmp_path / "panos2"  # builder crops of another folder validate a panos: run
    elsewhere.mkdir()
    for k in range(2):
        cv2.imwrite(str(elsewhere / f"hall{k}.jpg"), room_pano(512, 256, seed=10 + k)[..., ::-1])
    B.build_benchmark(elsewhere, tmp_path / "bench3", crops_per_pano=1, size=(96, 96), split=(1.0, 0.0, 0.0))
    r = T.train(tiny(tmp_path / "e", f"data=panos:{panos}:1", f"val=list:{tmp_path / 'bench3' / 'gsv_train.csv'}",
                     "val_fraction=0.01", *common), echo=None)
    assert r.step == 1


def test_a_max_steps_stop_on_an_epochs_last_step_is_not_validated_twice(reference, tmp_path):
    _, ref_rec, _ = reference
    out = tmp_path / "run"
    first, second = Recorder(), Recorder()
    r = T.train(tiny(out, "max_steps=4"), hooks=[first], echo=None)  # stops on epoch 0's last step, validates there
    assert (r.status, r.step) == ("max_steps", 4)
    T.train(T.apply_overrides(T.load_resume_config(out), ["max_steps=0"]), hooks=[second], resume=out, echo=None)
    steps = [e.step for e in first.evals + second.evals if e.full]
    assert steps == [e.step for e in ref_rec.evals if e.full] == [0, 4, 8]


def test_train_command_gives_back_the_config_for_every_field_type():
    """The flags are parsed by each field's annotated type (sizes, size lists, int and str lists,
    optional strings, bools): ``train_command`` writes a config so that parsing it gives it back."""
    import shlex

    cfg = T.apply_overrides(T.RECIPES["cpu-small"], [
        "input_size=96x64", "crop_sizes=64x48,80x60", "lr_drop=3,5", "data=synthetic:1,list:/tmp/x.csv:2",
        "val=list:/tmp/v.csv", "backbone_weights=/tmp/r18.pth", "aux_loss=false", "lr=2e-4", "model.dropout=0.05",
        "protocol=sun360", "out=out/x"])
    parts = shlex.split(T.train_command(cfg.to_dict(), "cpu-small"))
    assert parts[:4] == ["ctrlc", "train", "--config", "cpu-small"]
    data, val, changes, sets, rest = [], [], {}, [], parts[4:]
    for flag, value in zip(rest[::2], rest[1::2]):
        if flag == "--data":
            data.append(value)
        elif flag == "--val":
            val.append(value)
        elif flag == "--set":
            sets.append(value)
        else:
            changes[flag[2:]] = value
    back = T.apply_overrides(T.apply_overrides(T.RECIPES["cpu-small"], {**changes, "data": tuple(data), "val": tuple(val)}), sets)
    assert back == cfg
    assert (back.input_size, back.crop_sizes, back.lr_drop) == ((96, 64), ((64, 48), (80, 60)), (3, 5))
    for bad, message in (("input_size=96", "expected WxH"), ("lr_drop=a", "invalid literal"), ("aux_loss=maybe", "true or false")):
        with pytest.raises(T.TrainError, match=message):
            T.apply_overrides(T.RECIPES["cpu-small"], [bad])


def test_init_weights_fine_tunes_from_a_checkpoint(tmp_path):
    """--init-weights starts from another run's weights (then trains with a fresh optimizer); a
    missing file or another architecture is one line."""
    first = T.train(tiny(tmp_path / "a", "max_steps=2", "val_size=0", "preview_every=0"), echo=None)
    source = torch.load(first.checkpoint, map_location="cpu", weights_only=False)["model"]
    # lr 1e-12: one step moves nothing measurable, so the weights are the ones started from
    tuned = T.train(tiny(tmp_path / "b", f"init_weights={first.checkpoint}", "max_steps=1", "val_size=0", "preview_every=0",
                         "lr=1e-12", "lr_backbone=1e-12", "seed=7"), echo=None)
    weights = torch.load(tuned.checkpoint, map_location="cpu", weights_only=False)["model"]
    assert tuned.step == 1 and weights.keys() == source.keys()
    assert all(torch.allclose(weights[k].float(), source[k].float(), atol=1e-6) for k in source)
    fresh = torch.load(T.train(tiny(tmp_path / "c", "max_steps=1", "val_size=0", "preview_every=0", "lr=1e-12",
                                    "lr_backbone=1e-12", "seed=7"), echo=None).checkpoint,
                       map_location="cpu", weights_only=False)["model"]
    assert not all(torch.allclose(fresh[k].float(), source[k].float(), atol=1e-6) for k in source)
    with pytest.raises(T.TrainError, match="checkpoint not found"):
        T.train(tiny(tmp_path / "d", f"init_weights={tmp_path / 'none.pth'}", "max_steps=1", "val_size=0"), echo=None)
    with pytest.raises(T.TrainError, match="init_weights"):
        T.train(tiny(tmp_path / "e", f"init_weights={first.checkpoint}", "model.hidden_dim=16", "max_steps=1",
                     "val_size=0"), echo=None)


def test_init_layers_map_grows_and_shrinks_the_encoder_and_decoder(tmp_path):
    """init_layers=map: a deeper stack repeats the checkpoint's last layer, a shallower one keeps
    its first layers, every other tensor is copied; strict refuses another depth and says so."""
    from ctrlc_core.model.checkpoint import load_model

    source_path = T.train(tiny(tmp_path / "a", "max_steps=1", "val_size=0", "preview_every=0"), echo=None).checkpoint
    source = load_model(source_path)[0].state_dict()  # official-tiny: 2 encoder and 2 decoder layers
    model = build_model(get_config("official-tiny", enc_layers=1, dec_layers=4))
    note = engine.init_from(model, str(source_path), "map")
    assert note == ("encoder 1 layers from the checkpoint's 2 (its first 1); "
                    "decoder 4 layers from the checkpoint's 2 (layers 2-3 repeat its layer 1)")
    mine = model.state_dict()
    for k, v in mine.items():
        if ".decoder.layers." in k:
            i = int(k.split(".decoder.layers.")[1].split(".")[0])
            want = source[k.replace(f".layers.{i}.", f".layers.{min(i, 1)}.")]
        else:
            want = source[k]
        assert torch.equal(v, want.to(v.dtype)), k
    assert not any(".encoder.layers.1." in k for k in mine)
    assert engine.init_from(build_model(get_config("official-tiny")), str(source_path), "map") is None  # same depth
    with pytest.raises(T.TrainError, match="init_layers=map allows another encoder / decoder depth"):
        engine.init_from(build_model(get_config("official-tiny", dec_layers=3)), str(source_path))
    with pytest.raises(T.TrainError, match="another architecture"):  # map still needs every other shape
        engine.init_from(build_model(get_config("official-tiny", dec_layers=3, hidden_dim=16, nheads=2)), str(source_path), "map")
    run = T.train(tiny(tmp_path / "b", f"init_weights={source_path}", "init_layers=map", "model.dec_layers=3", "max_steps=1",
                       "val_size=0", "preview_every=0"), echo=None)
    assert "decoder 3 layers from the checkpoint's 2" in (tmp_path / "b" / "log.jsonl").read_text()
    assert load_model(run.checkpoint)[0].config.dec_layers == 3
    with pytest.raises(T.TrainError, match="init_layers must be strict, map or partial"):
        T.train(tiny(tmp_path / "c", "init_layers=loose", "max_steps=1", "val_size=0"), echo=None)
    # partial: a three-stage backbone takes everything but layer4 (absent) and input_proj (another shape)
    shallow = build_model(get_config("official-tiny", backbone_layers=3, dec_layers=3))
    fresh = {k: v.clone() for k, v in shallow.state_dict().items()}
    note = engine.init_from(shallow, str(source_path), "partial")
    assert note == ("decoder 3 layers from the checkpoint's 2 (layer 2 repeats its layer 1); "
                    "1 tensors keep their fresh init (input_proj.weight)")
    for k, v in shallow.state_dict().items():
        want = fresh[k] if k == "input_proj.weight" else source[k.replace(".layers.2.", ".layers.1.") if ".decoder." in k else k]
        assert torch.equal(v, want.to(v.dtype)), k
    bare = tmp_path / "bare.pth"  # an official-style state dict, no architecture named: map uses the run's
    torch.save(load_model(source_path)[0].state_dict(), bare)
    assert engine.init_from(build_model(get_config("official-tiny")), str(bare), "map") is None
    with pytest.raises(T.TrainError, match="another architecture"):  # without partial, input_proj must match
        engine.init_from(build_model(get_config("official-tiny", backbone_layers=3)), str(source_path), "map")
