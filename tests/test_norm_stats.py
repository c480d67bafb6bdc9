"""The backbone's frozen batch-norm statistics (``model.backbone.estimate_norm_statistics``,
``TrainConfig.norm_stats``): a ResNet with identity norms has no normalization, so the scale of
its features compounds the scale of its weights; the estimate makes every norm's output zero-mean, unit-variance on the
images it saw, and a run starts with it only when asked or when the norms are the identity."""

from __future__ import annotations

import torch

from ctrlc_core import train as T
from ctrlc_core.model.backbone import Backbone, FrozenBatchNorm2d, estimate_norm_statistics, frozen_norms, norms_are_identity
from ctrlc_core.model.official import read_checkpoint


def _images(n=6, size=64):
    g = torch.Generator().manual_seed(0)
    base = torch.rand(n, 3, size, size, generator=g)
    return (base - 0.45) / 0.225  # ImageNet-normalized-like


def test_the_estimate_normalizes_every_frozen_norm_and_tames_the_features():
    torch.manual_seed(0)
    backbone = Backbone("resnet18", dilation=True).eval()
    images = _images()
    assert norms_are_identity(backbone)
    with torch.no_grad():
        for conv in backbone.modules():
            if isinstance(conv, torch.nn.Conv2d):
                conv.weight.mul_(2.0)  # weights grown by training, as in the demo network
        before = backbone(images)[0]
    assert float(before.std()) > 1e3  # no normalization: the scale compounds with depth
    assert estimate_norm_statistics(backbone, images) == len(frozen_norms(backbone)) == 20
    assert not norms_are_identity(backbone)
    outputs = []
    # clone: the in-place ReLU after a norm would change what was recorded
    hooks = [m.register_forward_hook(lambda m, a, out: outputs.append(out.clone())) for m in frozen_norms(backbone)]
    with torch.no_grad():
        after = backbone(images)[0]
    for h in hooks:
        h.remove()
    for out in outputs:  # each norm's own output, recorded independently of the estimate
        mean, var = out.mean(dim=(0, 2, 3)), out.var(dim=(0, 2, 3), unbiased=False)
        live = var > 1e-6  # channels that are all zero after a ReLU stay 0
        assert torch.allclose(mean[live], torch.zeros_like(mean[live]), atol=1e-3)
        assert torch.allclose(var[live], torch.ones_like(var[live]), atol=1e-2)
    assert float(after.std()) < 10


def test_a_pretrained_looking_backbone_is_not_identity():
    norm = FrozenBatchNorm2d(4)
    assert norms_are_identity(norm)
    norm.running_var[2] = 0.5
    assert not norms_are_identity(norm)


def _norm_state(path):
    state = read_checkpoint(path)["model"]
    return {k: v for k, v in state.items() if k.startswith("backbone.0.") and k.endswith("running_var")}


def test_a_run_from_random_init_estimates_the_statistics_and_keep_does_not(tmp_path):
    base = ["model=official-tiny", "input_size=64x64", "num_lines=32", "synthetic_size=96x72", "batch_size=2",
            "epoch_size=4", "epochs=1", "val_size=0", "num_workers=0", "threads=1", "progress=false"]
    runs = {}
    for mode in ("auto", "keep"):
        cfg = T.apply_overrides(T.RECIPES["cpu-small"], base + [f"norm_stats={mode}", f"out={tmp_path / mode}"])
        assert T.train(cfg, echo=None).status == "done"
        runs[mode] = _norm_state(tmp_path / mode / "last.pth")
        log = (tmp_path / mode / "log.jsonl").read_text()
        assert ("frozen norms estimated from 4 training images (its frozen norms were the identity)" in log) == (mode == "auto")
    assert all(bool((v == 1).all()) for v in runs["keep"].values())
    assert not any(bool((v == 1).all()) for v in runs["auto"].values())
    # a fine-tune from that run: its norms are no longer the identity, so auto keeps them
    cfg = T.apply_overrides(T.RECIPES["cpu-small"], base + [f"init_weights={tmp_path / 'auto' / 'last.pth'}",
                                                            f"out={tmp_path / 'again'}"])
    T.train(cfg, echo=None)
    again = _norm_state(tmp_path / "again" / "last.pth")
    assert all(torch.equal(again[k], runs["auto"][k]) for k in again)
    assert "frozen norms estimated" not in (tmp_path / "again" / "log.jsonl").read_text()
