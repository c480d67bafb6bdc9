"""Behaviour of the CTRL-C network that needs no fixture: shapes, masking, zero lines,
freezing, configs, structure tensor, strict checkpoint loading."""

from __future__ import annotations

import math
import sys
import types
from collections import OrderedDict

import pytest
import torch
import torchvision

from ctrlc_core.model.backbone import Backbone, FrozenBatchNorm2d
from ctrlc_core.model.configs import ModelConfig, config_names, get_config
from ctrlc_core.model.ctrlc import CTRLC, HEAD_KEYS, structure_tensor
from ctrlc_core.model.official import (CheckpointError, build_model_from_official_checkpoint,
                                       load_official_state_dict)

B, N, H, W = 2, 7, 64, 96  # feature map 2 x 3


def _lines(b=B, n=N, seed=0):
    g = torch.Generator().manual_seed(seed)
    lines = torch.randn(b, n, 3, generator=g)
    return lines / lines.norm(dim=-1, keepdim=True)


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return CTRLC(get_config("official-tiny")).eval()


@pytest.fixture(scope="module")
def images():
    return torch.randn(B, 3, H, W, generator=torch.Generator().manual_seed(1))


def _assert_finite(out):
    for k in HEAD_KEYS:
        assert torch.isfinite(getattr(out, k)).all(), k
        if out.layers is not None:
            assert torch.isfinite(out.layers[k]).all(), k


def test_output_shapes_and_ranges(model, images):
    cfg = model.config
    with torch.no_grad():
        out = model(images, _lines(), torch.ones(B, N, dtype=torch.bool), return_attention=True)
    L, nh, t = cfg.dec_layers, cfg.nheads, 3 + N
    assert out.zvp.shape == (B, 3) and out.fovy.shape == (B, 1) and out.hl.shape == (B, 3)
    assert out.vline_logits.shape == (B, N, 1) and out.hline_logits.shape == (B, N, 1)
    assert {k: tuple(v.shape) for k, v in out.layers.items()} == {
        "zvp": (L, B, 3), "fovy": (L, B, 1), "hl": (L, B, 3),
        "vline_logits": (L, B, N, 1), "hline_logits": (L, B, N, 1)}
    # layer first, like the per-layer outputs
    assert out.attention["enc_self"].shape == (cfg.enc_layers, B, nh, 2, 3, 2, 3)
    assert out.attention["dec_self"].shape == (L, B, nh, t, t)
    assert out.attention["dec_cross"].shape == (L, B, nh, t, 2, 3)
    # probabilities over the source axes
    one = torch.ones(())
    assert torch.allclose(out.attention["enc_self"].sum((-2, -1)), one, atol=1e-5)
    assert torch.allclose(out.attention["dec_self"].sum(-1), one, atol=1e-5)
    assert torch.allclose(out.attention["dec_cross"].sum((-2, -1)), one, atol=1e-5)
    assert torch.allclose(out.zvp.norm(dim=-1), torch.ones(B)) and torch.allclose(out.hl.norm(dim=-1), torch.ones(B))
    assert ((out.fovy > 0) & (out.fovy < math.pi)).all()
    off = out.official_outputs()
    assert len(off["aux_outputs"]) == L - 1
    assert off["pred_zvp"] is out.zvp
    assert out.official_attention()["dec_cross_attns"].shape == (B, L, t, 2, 3)


def test_return_layers_false_gives_same_final(model, images):
    lines, mask = _lines(), torch.ones(B, N, 1)
    with torch.no_grad():
        a = model(images, lines, mask)
        b = model(images, lines, mask, return_layers=False)
    assert b.layers is None and "aux_outputs" not in b.official_outputs()
    for k in HEAD_KEYS:
        assert torch.allclose(getattr(a, k), getattr(b, k), atol=1e-6)


@pytest.mark.parametrize("attention", [False, True])
def test_zero_lines(model, images, attention):
    with torch.no_grad():
        for out in (model(images, return_attention=attention),
                    model(images, torch.zeros(B, 0, 3), torch.zeros(B, 0, dtype=torch.bool),
                          return_attention=attention)):
            _assert_finite(out)
            assert out.vline_logits.shape == (B, 0, 1) and out.layers["hline_logits"].shape[2] == 0
            if attention:
                assert out.attention["dec_self"].shape[-2:] == (3, 3)


@pytest.mark.parametrize("attention", [False, True])
def test_all_lines_masked_equals_no_lines(model, images, attention):
    with torch.no_grad():
        masked = model(images, _lines(), torch.zeros(B, N, 1), return_attention=attention)
        none = model(images, return_attention=attention)
    _assert_finite(masked)
    for k in ("zvp", "fovy", "hl"):
        assert torch.allclose(getattr(masked, k), getattr(none, k), atol=1e-5)


def test_padded_lines_do_not_influence_valid_outputs(model, images):
    lines = _lines()
    mask = torch.ones(B, N, dtype=torch.bool)
    mask[1, 4:] = False
    other = lines.clone()
    other[1, 4:] = _lines(seed=5)[1, 4:]
    with torch.no_grad():
        a, b = model(images, lines, mask), model(images, other, mask)
        c = model(images[1:], lines[1:, :4])  # the same sample without the padded slots
    for k in ("zvp", "fovy", "hl"):
        assert torch.allclose(getattr(a, k), getattr(b, k), atol=1e-6)
        assert torch.allclose(getattr(a, k)[1:], getattr(c, k), atol=1e-5)
    assert torch.allclose(a.vline_logits[1, :4], b.vline_logits[1, :4], atol=1e-6)
    assert torch.allclose(a.vline_logits[1:, :4], c.vline_logits, atol=1e-5)


def test_image_mask_all_valid_equals_none(model, images):
    lines = _lines()
    with torch.no_grad():
        a = model(images, lines)
        b = model(images, lines, image_mask=torch.zeros(B, H, W, dtype=torch.bool))
    for k in HEAD_KEYS:
        assert torch.allclose(getattr(a, k), getattr(b, k), atol=1e-5)


def test_channels_last_same_outputs(model, images):
    cl = CTRLC(get_config("official-tiny", channels_last=True)).eval()
    cl.load_state_dict(model.state_dict())
    with torch.no_grad():
        a, b = model(images, _lines()), cl(images, _lines())
    for k in HEAD_KEYS:
        assert torch.allclose(getattr(a, k), getattr(b, k), atol=1e-4)


def test_frozen_parameters_as_official():
    model = CTRLC(get_config("official-tiny"))
    body = model.backbone[0].body
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())
    assert all(isinstance(body.get_submodule(n), FrozenBatchNorm2d) for n in ("bn1", "layer1.0.bn1", "layer4.1.bn2"))
    for name, p in body.named_parameters():
        trainable = any(k in name for k in ("layer2", "layer3", "layer4"))
        assert p.requires_grad == trainable, name
    assert all(p.requires_grad for n, p in model.named_parameters() if not n.startswith("backbone."))
    # batch-norm statistics are buffers, never parameters
    assert not any("bn" in n or "downsample.1" in n for n, _ in model.named_parameters())
    frozen_all = Backbone("resnet18", train_backbone=False)
    assert not any(p.requires_grad for p in frozen_all.parameters())


def test_gradients_flow_in_training_mode(images):
    torch.manual_seed(0)
    model = CTRLC(get_config("official-tiny")).train()
    out = model(images, _lines(), torch.ones(B, N, 1))
    loss = sum(v.sum() for v in out.layers.values())
    loss.backward()
    for n, p in model.named_parameters():
        if p.requires_grad:
            assert p.grad is not None and torch.isfinite(p.grad).all(), n
        else:
            assert p.grad is None, n
    assert model.backbone[0].body.layer2[0].conv1.weight.grad.abs().sum() > 0


def test_structure_tensor_orders():
    l = torch.tensor([[2.0, 3.0, 5.0]])
    assert structure_tensor(l, "official").tolist() == [[4, 6, 9, 15, 25, 10]]
    assert structure_tensor(l, "paper").tolist() == [[4, 6, 10, 9, 15, 25]]
    with pytest.raises(ValueError):
        structure_tensor(l, "other")
    assert CTRLC(get_config("official-tiny", use_structure_tensor=False)).input_line_proj.in_features == 3


def test_configs():
    assert set(config_names()) >= {"paper", "cpu-small", "official-tiny"}
    paper = get_config("paper")
    assert (paper.backbone, paper.hidden_dim, paper.nheads, paper.enc_layers, paper.dec_layers,
            paper.dim_feedforward, paper.num_queries, paper.pre_norm, paper.pos_normalize) == \
        ("resnet50", 256, 8, 6, 6, 2048, 3, False, True)
    assert get_config("paper", dropout=0.0).dropout == 0.0 and paper.dropout == 0.1
    with pytest.raises(ValueError):
        get_config("nope")
    for bad in ({"backbone": "vgg"}, {"hidden_dim": 66, "nheads": 4}, {"num_queries": 4},
                {"structure_tensor_order": "x"}):
        with pytest.raises(ValueError):
            ModelConfig(**bad)


# ---------------------------------------------------------------- strict checkpoint loading

@pytest.fixture(scope="module")
def tiny_state(model):
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_load_roundtrip_and_checkpoint_dict(model, tiny_state, images):
    other = CTRLC(get_config("official-tiny")).eval()
    half = {k: v.half() for k, v in tiny_state.items()}
    load_official_state_dict(other, {"model": half, "epoch": 3})
    assert all(v.dtype == torch.float32 for v in other.state_dict().values())
    load_official_state_dict(other, {"module." + k: v for k, v in tiny_state.items()})
    with torch.no_grad():
        assert torch.equal(other(images, _lines()).zvp, model(images, _lines()).zvp)


def test_missing_key_raises(tiny_state):
    state = dict(tiny_state)
    del state["transformer.decoder.norm.weight"]
    with pytest.raises(CheckpointError, match=r"missing.*transformer\.decoder\.norm\.weight") as e:
        load_official_state_dict(CTRLC(get_config("official-tiny")), state)
    assert e.value.missing == ["transformer.decoder.norm.weight"] and isinstance(e.value, ValueError)


def test_unexpected_key_raises(tiny_state):
    state = dict(tiny_state, **{"class_embed.weight": torch.zeros(2, 64)})
    with pytest.raises(CheckpointError, match=r"unexpected.*class_embed\.weight") as e:
        load_official_state_dict(CTRLC(get_config("official-tiny")), state)
    assert e.value.unexpected == ["class_embed.weight"] and not e.value.missing


def test_wrong_shape_raises(tiny_state):
    state = dict(tiny_state, **{"query_embed.weight": torch.zeros(4, 64), "hl_embed.bias": torch.zeros(2)})
    with pytest.raises(CheckpointError, match=r"query_embed\.weight \(checkpoint \(4, 64\) vs model \(3, 64\)\)") as e:
        load_official_state_dict(CTRLC(get_config("official-tiny")), state)
    assert {m[0] for m in e.value.mismatched} == {"hl_embed.bias", "query_embed.weight"}


def test_all_problems_reported_at_once(tiny_state):
    state = dict(tiny_state)
    del state["zvp_embed.bias"]
    state["extra"] = torch.zeros(1)
    state["fovy_embed.weight"] = torch.zeros(1, 65)
    with pytest.raises(CheckpointError) as e:
        load_official_state_dict(CTRLC(get_config("official-tiny")), state)
    msg = str(e.value)
    assert "zvp_embed.bias" in msg and "extra" in msg and "fovy_embed.weight" in msg


def test_paper_order_refused_for_official_weights(tiny_state):
    with pytest.raises(CheckpointError, match="structure_tensor_order"):
        load_official_state_dict(CTRLC(get_config("official-tiny", structure_tensor_order="paper")), tiny_state)


def test_official_checkpoint_file_with_yacs_cfg(tmp_path, model, tiny_state, images, monkeypatch):
    # Official checkpoints pickle a yacs CfgNode under "cfg"; fake that class for saving only.
    yacs, yacs_config = types.ModuleType("yacs"), types.ModuleType("yacs.config")

    class CfgNode(dict):
        def __init__(self, d=None):
            super().__init__(d or {})
            self.__dict__["__immutable__"] = False

    CfgNode.__module__, CfgNode.__qualname__ = "yacs.config", "CfgNode"
    yacs_config.CfgNode = CfgNode
    monkeypatch.setitem(sys.modules, "yacs", yacs)
    monkeypatch.setitem(sys.modules, "yacs.config", yacs_config)
    path = tmp_path / "checkpoint.pth"
    torch.save({"model": tiny_state, "epoch": 29, "cfg": CfgNode({"MODELS": CfgNode({"BACKBONE": "resnet18"})}),
                "optimizer": {"state": {}, "param_groups": [{"lr": 1e-4, "params": [0]}]}}, path)
    monkeypatch.delitem(sys.modules, "yacs.config")
    monkeypatch.delitem(sys.modules, "yacs")

    loaded = build_model_from_official_checkpoint(path, "official-tiny")
    assert not loaded.training
    with torch.no_grad():
        assert torch.equal(loaded(images, _lines()).hl, model(images, _lines()).hl)
    with pytest.raises(CheckpointError):  # wrong config: shapes differ everywhere
        build_model_from_official_checkpoint(path, "cpu-small")


def test_pretrained_backbone_from_local_file(tmp_path):
    torch.manual_seed(0)
    ref = torchvision.models.resnet18(weights=None)  # BatchNorm2d: has num_batches_tracked, fc.*
    ref.bn1.running_mean.uniform_()
    path = tmp_path / "resnet18.pth"
    torch.save(ref.state_dict(), path)
    bb = Backbone("resnet18", pretrained_path=path)
    assert torch.equal(bb.body.bn1.running_mean, ref.bn1.running_mean)
    assert torch.equal(bb.body.layer3[1].conv2.weight, ref.layer3[1].conv2.weight)
    assert not bb.body.conv1.weight.requires_grad and bb.body.layer2[0].conv1.weight.requires_grad
    ref.eval()
    x = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        feats, mask = bb(x)
        expect = torch.nn.Sequential(OrderedDict((n, getattr(ref, n)) for n in
                                                 ("conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4")))(x)
    assert mask is None and torch.allclose(feats, expect, atol=1e-5)


@pytest.mark.parametrize("name", ["resnet18", "resnet50"])
def test_a_three_stage_backbone_is_torchvisions_up_to_layer3(tmp_path, name):
    """backbone_layers=3: the same weights as far as layer3 (torchvision's file loads, its layer4
    ignored), torchvision's layer3 features (stride 16, half layer4's channels), no layer4 keys;
    the network runs on them with a 16-pixel attention grid; dilation is refused."""
    torch.manual_seed(0)
    ref = getattr(torchvision.models, name)(weights=None).eval()
    path = tmp_path / f"{name}.pth"
    torch.save(ref.state_dict(), path)
    bb = Backbone(name, pretrained_path=path, layers=3).eval()
    assert not any(k.startswith("layer4") for k in bb.body.state_dict())
    x = torch.randn(1, 3, 96, 128)
    with torch.no_grad():
        got, _ = bb(x)
        want = torch.nn.Sequential(*list(ref.children())[:-3])(x)  # up to layer3
    assert got.shape == want.shape == (1, bb.num_channels, 6, 8)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-4 * want.abs().max().item())
    config = get_config("official-tiny", backbone=name, backbone_layers=3, input_size=(128, 96))
    assert (config.num_channels, config.feature_stride) == (bb.num_channels, 16)
    net = CTRLC(config).eval()
    assert not any(".layer4." in k for k in net.state_dict())
    with torch.no_grad():
        out = net(torch.randn(1, 3, 96, 128), torch.zeros(1, 0, 3), torch.zeros(1, 0, dtype=torch.bool), return_attention=True)
    assert torch.isfinite(out.zvp).all() and out.attention["dec_cross"].shape[-2:] == (6, 8)
    with pytest.raises(ValueError, match="dilation acts on layer4"):
        get_config("cpu-small", backbone_layers=3, dilation=True)
    with pytest.raises(ValueError, match="backbone_layers must be 3 or 4"):
        get_config("cpu-small", backbone_layers=2)


@pytest.mark.parametrize("name,dilation", [("resnet18", False), ("resnet34", False), ("resnet50", False), ("resnet50", True)])
def test_own_resnet_equals_torchvisions_on_the_same_weights(name, dilation):
    """ctrlc_core.model.resnet (no torchvision import) against torchvision's ResNet itself: its
    state dict loads strictly and the features agree to float32 rounding."""
    from ctrlc_core.model.backbone import Backbone

    kwargs = {"replace_stride_with_dilation": [False, False, True]} if dilation else {}
    ref = getattr(torchvision.models, name)(weights=None, **kwargs).eval()
    g = torch.Generator().manual_seed(0)
    for m in ref.modules():  # batch norms that do something
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.normal_(0, 0.1, generator=g)
            m.running_var.uniform_(0.5, 2.0, generator=g)
            m.weight.data.uniform_(0.5, 1.5, generator=g)
            m.bias.data.normal_(0, 0.1, generator=g)
    ours = Backbone(name, dilation=dilation)
    state = {k: v for k, v in ref.state_dict().items() if not k.startswith("fc.") and "num_batches_tracked" not in k}
    ours.body.load_state_dict(state, strict=True)
    assert set(ours.body.state_dict()) == set(state)
    x = torch.randn(2, 3, 96, 128, generator=g)
    with torch.no_grad():
        want = torch.nn.Sequential(*list(ref.children())[:-2])(x)
        got, _ = ours(x)
    assert got.shape == want.shape
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-4 * want.abs().max().item())


@pytest.mark.parametrize("name", ["resnet18", "resnet34", "resnet50"])
def test_dilated_backbone_computes_the_strided_features_on_every_other_cell(name):
    """The "a trous" identity: with layer4's stride turned into dilation, the same weights give
    stride-16 features whose even rows and columns are the stride-32 features (checked against
    the strided network, itself checked against torchvision's above). For ResNet-18/34, which
    torchvision cannot dilate, this is the test of the dilation."""
    from ctrlc_core.model.backbone import Backbone

    torch.manual_seed(1)
    strided = Backbone(name).eval()
    dilated = Backbone(name, dilation=True).eval()
    dilated.load_state_dict(strided.state_dict(), strict=True)
    x = torch.randn(1, 3, 128, 192)
    with torch.no_grad():
        coarse, _ = strided(x)
        fine, _ = dilated(x)
    assert coarse.shape[-2:] == (4, 6) and fine.shape[-2:] == (8, 12)
    torch.testing.assert_close(fine[..., ::2, ::2], coarse, rtol=1e-4, atol=1e-4 * coarse.abs().max().item())
    assert not torch.allclose(fine[..., 1::2, 1::2], coarse, atol=1e-3 * coarse.abs().max().item())  # the new cells are new


@pytest.mark.parametrize("name", ["resnet18", "resnet50"])
def test_own_resnet_seeded_init_equals_torchvisions(name):
    """The same seed gives the same weights as torchvision's ResNet (same draws in the same order),
    so seeded training runs from random init are what they were with torchvision."""
    from ctrlc_core.model.backbone import FrozenBatchNorm2d
    from ctrlc_core.model.resnet import ResNetBody

    torch.manual_seed(3)
    ref = getattr(torchvision.models, name)(weights=None, norm_layer=FrozenBatchNorm2d).state_dict()
    after_ref = torch.rand(1)
    torch.manual_seed(3)
    ours = ResNetBody(name, FrozenBatchNorm2d).state_dict()
    assert torch.rand(1) == after_ref  # the global stream continues where torchvision's left it
    for k, v in ours.items():
        torch.testing.assert_close(v, ref[k], rtol=0, atol=0, msg=k)
