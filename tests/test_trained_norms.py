"""Trained batch norms and a trained stem (``TrainConfig.backbone_norm="batch"``, ``train_stem``;
``model.backbone.thaw_norms``, ``train_stem_convolutions``): for a backbone without ImageNet
weights. In eval mode a thawed norm is the frozen one it replaced; in training mode it normalizes
each batch; its checkpoint loads into the frozen inference network unchanged."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from ctrlc_core import train as T
from ctrlc_core.model.backbone import Backbone, FrozenBatchNorm2d, estimate_norm_statistics, thaw_norms, train_stem_convolutions
from ctrlc_core.model.checkpoint import load_model
from ctrlc_core.model.official import read_checkpoint


def _images(n=4, size=64):
    g = torch.Generator().manual_seed(0)
    return (torch.rand(n, 3, size, size, generator=g) - 0.45) / 0.225


def _trainable(backbone):
    return {n for n, p in backbone.named_parameters() if p.requires_grad}


def test_thawed_norms_equal_the_frozen_ones_in_eval_and_normalize_batches_in_training():
    torch.manual_seed(0)
    backbone = Backbone("resnet18").eval()
    images = _images()
    estimate_norm_statistics(backbone, images[:2])  # statistics other than the identity
    with torch.no_grad():
        frozen = backbone(images)[0]
    assert thaw_norms(backbone) == 20
    assert not any(isinstance(m, FrozenBatchNorm2d) for m in backbone.modules())
    with torch.no_grad():
        thawed = backbone(images)[0]
    assert torch.allclose(thawed, frozen, rtol=1e-4, atol=1e-4)  # one scale-and-shift against (x - m) / sqrt(v + eps)

    norms = [m for m in backbone.modules() if isinstance(m, nn.BatchNorm2d)]
    outputs = []
    hooks = [m.register_forward_hook(lambda m, a, out: outputs.append(out.clone())) for m in norms]
    backbone.train()
    with torch.no_grad():
        backbone(images * 5.0 + 2.0)  # another scale: frozen statistics would not normalize it
    for h in hooks:
        h.remove()
    for out in outputs:  # each norm's own output, from the batch's statistics (weight 1, bias 0)
        mean, var = out.mean(dim=(0, 2, 3)), out.var(dim=(0, 2, 3), unbiased=False)
        assert torch.allclose(mean, torch.zeros_like(mean), atol=1e-4)
        assert torch.allclose(var, torch.ones_like(var), atol=1e-2)


def test_norms_train_where_their_convolution_does_and_the_stem_on_request():
    backbone = Backbone("resnet18")
    thaw_norms(backbone)
    official = _trainable(backbone)
    assert official and all(any(f"body.{s}." in n for s in ("layer2", "layer3", "layer4")) for n in official)
    assert "body.layer2.0.downsample.1.weight" in official and "body.layer2.0.bn1.bias" in official
    assert "body.bn1.weight" not in official and "body.layer1.0.bn1.weight" not in official

    backbone = Backbone("resnet18")
    assert train_stem_convolutions(backbone) == 1 + 4  # conv1, layer1's four convolutions
    thaw_norms(backbone)
    everything = {n for n, _ in backbone.named_parameters()}
    assert _trainable(backbone) == everything

    frozen_backbone = Backbone("resnet18", train_backbone=False)
    thaw_norms(frozen_backbone)
    assert not _trainable(frozen_backbone)


BASE = ["model=official-tiny", "input_size=64x64", "num_lines=32", "synthetic_size=96x72", "batch_size=2",
        "epoch_size=4", "epochs=1", "val_size=0", "num_workers=0", "threads=1", "progress=false"]


def test_a_run_with_trained_norms_and_stem_changes_them_and_loads_for_inference(tmp_path):
    cfg = T.apply_overrides(T.RECIPES["cpu-small"], BASE + ["backbone_norm=batch", "train_stem=true", "lr=1e-2",
                                                            "lr_backbone=1e-2", f"out={tmp_path / 'run'}"])
    assert T.train(cfg, echo=None).status == "done"
    log = (tmp_path / "run" / "log.jsonl").read_text()
    assert "conv1 and layer1 train too" in log and "its 20 norms train (batch statistics)" in log
    state = read_checkpoint(tmp_path / "run" / "last.pth")["model"]
    assert int(state["backbone.0.body.layer3.0.bn1.num_batches_tracked"]) == 2  # two training steps
    # a frozen-norm run from the same seed and data: its stem and norms keep their init and
    # estimated statistics, where the run above trained them
    frozen_cfg = T.apply_overrides(T.RECIPES["cpu-small"], BASE + [f"out={tmp_path / 'frozen'}", "lr=1e-2", "lr_backbone=1e-2"])
    T.train(frozen_cfg, echo=None)
    frozen = read_checkpoint(tmp_path / "frozen" / "last.pth")["model"]
    assert "backbone.0.body.bn1.num_batches_tracked" not in frozen
    for key in ("backbone.0.body.conv1.weight", "backbone.0.body.layer1.0.conv1.weight", "backbone.0.body.bn1.weight",
                "backbone.0.body.layer1.1.bn2.bias", "backbone.0.body.layer3.0.bn1.running_mean"):
        assert not torch.equal(state[key], frozen[key]), key  # trained (frozen: still the seeded init)
    model, _ = load_model(tmp_path / "run" / "last.pth")  # the inference network: frozen norms, strict load
    norm = model.backbone[0].body.layer3[0].bn1
    assert isinstance(norm, FrozenBatchNorm2d)
    assert torch.equal(norm.running_var, state["backbone.0.body.layer3.0.bn1.running_var"])


def test_a_resume_keeps_the_norm_mode(tmp_path):
    cfg = T.apply_overrides(T.RECIPES["cpu-small"], BASE + ["backbone_norm=batch", "epochs=2", "max_steps=2",
                                                            f"out={tmp_path / 'run'}"])
    T.train(cfg, echo=None)
    resumed = T.train(T.apply_overrides(cfg, ["max_steps=0"]), resume=tmp_path / "run", echo=None)
    assert resumed.status == "done"
    assert int(read_checkpoint(tmp_path / "run" / "last.pth")["model"]["backbone.0.body.bn1.num_batches_tracked"]) == 4
    with pytest.raises(T.TrainError, match="backbone_norm frozen differs from the run's batch"):
        T.train(T.apply_overrides(cfg, ["backbone_norm=frozen", "epochs=3", "max_steps=0"]), resume=tmp_path / "run", echo=None)


def test_bad_values_are_refused():
    with pytest.raises(T.TrainError, match="backbone_norm must be frozen or batch"):
        T.validate(T.apply_overrides(T.RECIPES["cpu-small"], ["backbone_norm=group"]))
    with pytest.raises(T.TrainError, match="train_stem needs model.train_backbone=true"):
        T.validate(T.apply_overrides(T.RECIPES["cpu-small"], ["train_stem=true", "model.train_backbone=false"]))
