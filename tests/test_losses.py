"""CTRL-C losses: hand-computed values, gradients of every term, degenerate horizons, and
agreement with a re-derivation of the official SetCriterion."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from ctrlc_core.losses import (CTRLCCriterion, LossWeights, consistency_loss, fovy_loss, hl_loss,
                               horizon_borders, line_bce_loss, line_class_targets, zvp_loss)

D = torch.float64


def _sp(x):  # softplus = BCE-with-logits against target 0
    return math.log1p(math.exp(x))


def _line_at(s):
    """Unit line whose |cos| with the point (0,0,1) is s."""
    return [math.sqrt(1 - s * s), 0.0, s]


def test_thresholds_are_sin2_sin5():
    c = CTRLCCriterion()
    assert c.pos_thresh == pytest.approx(math.sin(math.radians(2)), abs=1e-7)
    assert c.neg_thresh == pytest.approx(math.sin(math.radians(5)), abs=1e-7)


def test_zvp_loss_value_and_sign_invariance():
    pred = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]])
    target = torch.tensor([[0.0, math.sin(0.3), math.cos(0.3)], [0.0, -math.sin(0.5), -math.cos(0.5)]])
    expect = ((1 - math.cos(0.3)) + (1 - math.cos(0.5))) / 2
    assert zvp_loss(pred, target).item() == pytest.approx(expect, abs=1e-6)
    assert zvp_loss(pred, -target).item() == pytest.approx(expect, abs=1e-6)


def test_fovy_loss_value():
    assert fovy_loss(torch.tensor([[1.0], [0.5]]), torch.tensor([[0.8], [0.9]])).item() == pytest.approx(0.3)


def test_horizon_borders_and_hl_loss_values():
    left, right = horizon_borders(torch.tensor([[0.1, 1.0, -0.3], [-0.2, -1.0, 0.0]]))
    assert left.flatten().tolist() == pytest.approx([0.4, 0.2])  # y at x=-1: (a - c)/b
    assert right.flatten().tolist() == pytest.approx([0.2, -0.2])  # y at x=+1: (-a - c)/b
    pred = torch.tensor([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])  # y = 0; sign of b irrelevant
    target = torch.tensor([[0.1, 1.0, -0.3], [-0.4, -2.0, 0.0]])  # normalised inside
    assert hl_loss(pred, target).item() == pytest.approx((0.4 + 0.2) / 2, abs=1e-6)


@pytest.mark.parametrize("pred", [[1.0, 0.0, 0.0], [1.0, -1e-9, 0.1], [0.6, 1e-12, -0.8], [0.0, 0.0, 0.0]])
def test_degenerate_horizon_is_finite(pred):
    p = torch.tensor([pred], requires_grad=True)
    for target in ([[0.0, 1.0, 0.2]], [[1.0, 0.0, 0.0]]):
        loss = hl_loss(p, torch.tensor(target))
        (g,) = torch.autograd.grad(loss, p)
        assert torch.isfinite(loss) and torch.isfinite(g).all()


def test_vline_labels_and_loss_value():
    s = [math.sin(math.radians(a)) for a in (1.0, 3.0, 10.0, 0.5)]
    lines = torch.tensor([[_line_at(x) for x in s]])  # positive, ignored, negative, invalid
    zvp = torch.tensor([[0.0, 0.0, 1.0]])
    mask = torch.tensor([[[1.0], [1.0], [1.0], [0.0]]])
    c = CTRLCCriterion()
    target, weight = line_class_targets(lines, zvp.unsqueeze(1), mask, c.pos_thresh, c.neg_thresh)
    assert target.flatten().tolist() == [1, 0, 0, 1] and weight.flatten().tolist() == [1, 0, 1, 0]
    logits = torch.tensor([[[0.5], [-1.0], [2.0], [3.0]]])
    expect = ((_sp(0.5) - 0.5) + _sp(2.0)) / 2
    assert line_bce_loss(logits, target, weight).item() == pytest.approx(expect, abs=1e-6)


def test_hline_labels_use_nearest_hvp():
    # distances of the line (1,0,0) to the points below: |cos| with (s,0,c) is s
    def pt(deg):
        return [math.sin(math.radians(deg)), 0.0, math.cos(math.radians(deg))]
    lines = torch.tensor([[[1.0, 0.0, 0.0]] * 3])
    hvps = torch.tensor([[pt(30), pt(1)]])
    c = CTRLCCriterion()
    target, weight = line_class_targets(lines, hvps, None, c.pos_thresh, c.neg_thresh)
    assert target.flatten().tolist() == [1, 1, 1] and weight.flatten().tolist() == [1, 1, 1]
    hvps = torch.tensor([[pt(30), pt(4)]])  # nearest is in the ignore band
    target, weight = line_class_targets(lines, hvps, None, c.pos_thresh, c.neg_thresh)
    assert weight.flatten().tolist() == [0, 0, 0]


def test_image_without_labelled_lines_gives_zero_not_nan():
    logits = torch.tensor([[[1.0], [2.0]], [[0.3], [0.0]]], requires_grad=True)
    target = torch.tensor([[[1.0], [0.0]], [[0.0], [0.0]]])
    weight = torch.tensor([[[1.0], [1.0]], [[0.0], [0.0]]])
    loss = line_bce_loss(logits, target, weight)
    assert loss.item() == pytest.approx(((_sp(1.0) - 1.0) + _sp(2.0)) / 2 / 2, abs=1e-6)
    (g,) = torch.autograd.grad(loss, logits)
    assert torch.isfinite(g).all() and g[1].abs().max() == 0
    # gradient of BCE: (sigmoid(x) - t) * w / count / B
    assert g[0, 0, 0].item() == pytest.approx((torch.sigmoid(torch.tensor(1.0)).item() - 1) / 2 / 2, abs=1e-6)


def test_consistency_loss_zero_for_consistent_camera():
    u = F.normalize(torch.tensor([[0.1, 0.9, 0.3], [-0.2, 0.7, -0.5]], dtype=D), dim=-1)
    f = torch.tensor([[1.3], [0.8]], dtype=D)
    zvp = F.normalize(torch.cat([f * u[:, :2], u[:, 2:]], -1), dim=-1)  # K u
    hl = F.normalize(torch.cat([u[:, :2] / f, u[:, 2:]], -1), dim=-1)  # K^-T u
    assert consistency_loss(zvp, hl, f).item() == pytest.approx(0.0, abs=1e-12)
    assert consistency_loss(zvp, F.normalize(hl + 0.2, dim=-1), f).item() > 1e-3


def test_gradients_of_every_term():
    g = torch.Generator().manual_seed(0)

    def r(*shape):
        return torch.randn(*shape, generator=g, dtype=D, requires_grad=True)

    tz, tf, th = torch.randn(3, 3, generator=g, dtype=D), torch.rand(3, 1, generator=g, dtype=D), \
        torch.tensor([[0.1, 1.0, -0.3], [0.2, 0.9, 0.1], [-0.3, 1.1, 0.2]], dtype=D)
    hl_pred = torch.tensor([[0.05, 1.0, -0.1], [0.1, 0.8, 0.3], [0.0, 1.2, 0.1]], dtype=D, requires_grad=True)
    target = torch.randint(0, 2, (3, 5, 1), generator=g).to(D)
    weight = torch.randint(0, 2, (3, 5, 1), generator=g).to(D)
    checks = [
        (lambda p: zvp_loss(p, tz), r(3, 3)),
        (lambda p: fovy_loss(p, tf), r(3, 1)),
        (lambda p: hl_loss(p, th), hl_pred),
        (lambda p: line_bce_loss(p, target, weight), r(3, 5, 1)),
        (lambda p: consistency_loss(p, th, tf + 0.5), r(3, 3)),
    ]
    for fn, x in checks:
        assert torch.autograd.gradcheck(fn, (x,), eps=1e-6, atol=1e-5)
        (grad,) = torch.autograd.grad(fn(x), x)
        assert grad.abs().sum() > 0


# ------------------------------------------------------------------ criterion over layers

def _targets(b=2, n=40, seed=0):
    g = torch.Generator().manual_seed(seed)
    lines = F.normalize(torch.randn(b, n, 3, generator=g), dim=-1)
    mask = torch.ones(b, n, 1)
    mask[1, 30:] = 0
    return {"zvp": F.normalize(torch.randn(b, 3, generator=g), dim=-1), "fovy": torch.rand(b, 1, generator=g) + 0.5,
            "hl": torch.randn(b, 3, generator=g), "lines": lines, "line_mask": mask,
            "hvps": F.normalize(torch.randn(b, 2, 3, generator=g), dim=-1),
            "focal": torch.rand(b, 1, generator=g) + 1.0}


def _official_dict(L=3, b=2, n=40, seed=1):
    g = torch.Generator().manual_seed(seed)
    layers = [{"pred_zvp": F.normalize(torch.randn(b, 3, generator=g), dim=-1),
               "pred_fovy": torch.rand(b, 1, generator=g) * math.pi,
               "pred_hl": F.normalize(torch.randn(b, 3, generator=g), dim=-1),
               "pred_vline_logits": torch.randn(b, n, 1, generator=g),
               "pred_hline_logits": torch.randn(b, n, 1, generator=g)} for _ in range(L)]
    return dict(layers[-1], aux_outputs=layers[:-1])


def _reference_terms(out, t, pos=np.cos(np.radians(88.0), dtype=np.float32), neg=np.cos(np.radians(85.0), dtype=np.float32)):
    """Independent re-derivation of the official SetCriterion terms for one layer."""
    def borders(h):
        a, b, c = h.split(1, -1)
        h = torch.where(b < 0.0, -h, h)
        a, b, c = h.split(1, -1)
        b = torch.max(b, torch.tensor(1e-6))
        return (a - c) / b, (-a - c) / b

    def ce(logits, cos):
        tc = torch.where(cos < pos, torch.ones_like(logits), torch.zeros_like(logits))
        m = torch.where((cos > pos) & (cos < neg), torch.zeros_like(logits), torch.ones_like(logits)) * t["line_mask"]
        loss = F.binary_cross_entropy_with_logits(logits, tc, reduction="none") * m
        return (loss.sum(1) / m.sum(1)).mean()

    sl, sr = borders(out["pred_hl"])
    tl, tr = borders(F.normalize(t["hl"], dim=-1))
    cos_v = F.cosine_similarity(t["lines"], t["zvp"].unsqueeze(1), dim=-1).abs().unsqueeze(-1)
    cos_h = F.cosine_similarity(t["lines"].unsqueeze(2), t["hvps"].unsqueeze(1), dim=-1).abs().min(-1, keepdim=True)[0]
    return {
        "loss_zvp": (1 - F.cosine_similarity(out["pred_zvp"], t["zvp"], dim=-1).abs()).mean(),
        "loss_fovy": F.l1_loss(out["pred_fovy"], t["fovy"]),
        "loss_hl": torch.max((sl - tl).abs(), (sr - tr).abs()).mean(),
        "loss_vline_ce": ce(out["pred_vline_logits"], cos_v),
        "loss_hline_ce": ce(out["pred_hline_logits"], cos_h),
    }


def test_criterion_matches_official_terms_on_every_layer():
    out, t = _official_dict(), _targets()
    total, terms = CTRLCCriterion()(out, t)
    layers = out["aux_outputs"] + [out]
    expect = {}
    for i, layer in enumerate(layers):
        suffix = "" if i == len(layers) - 1 else f"_{i}"
        expect.update({k + suffix: v for k, v in _reference_terms(layer, t).items()})
    assert set(terms) == set(expect) and len(terms) == 15  # 5 terms x 3 layers, no consistency
    for k in expect:
        assert terms[k].item() == pytest.approx(expect[k].item(), rel=1e-6, abs=1e-7), k
    assert total.item() == pytest.approx(sum(v.item() for v in expect.values()), rel=1e-6)


def test_criterion_weights_and_consistency_switch():
    out, t = _official_dict(L=2), _targets()
    total, terms = CTRLCCriterion(LossWeights(zvp=2.0, fovy=0.0, consistency=0.5), aux_loss=False)(out, t)
    assert "loss_fovy" not in terms and "loss_consistency" in terms and "loss_zvp_0" not in terms
    expect = 2 * terms["loss_zvp"] + terms["loss_hl"] + terms["loss_vline_ce"] + terms["loss_hline_ce"] \
        + 0.5 * terms["loss_consistency"]
    assert total.item() == pytest.approx(expect.item(), rel=1e-6)


def test_criterion_backward_through_model():
    from ctrlc_core.model import CTRLC, get_config

    torch.manual_seed(0)
    model = CTRLC(get_config("official-tiny")).train()
    t = _targets(n=12)
    t["line_mask"][1, 8:] = 0
    out = model(torch.randn(2, 3, 64, 64), t["lines"], t["line_mask"])
    total, terms = CTRLCCriterion(LossWeights(consistency=1.0))(out, t)
    assert len(terms) == 12 and all(torch.isfinite(v) for v in terms.values())
    total.backward()
    for name in ("zvp_embed.weight", "fovy_embed.weight", "hl_embed.weight", "vline_class_embed.weight",
                 "hline_class_embed.weight", "input_line_proj.weight", "query_embed.weight"):
        grad = model.get_parameter(name).grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name


def test_criterion_with_zero_lines_and_half_outputs():
    out = {k: (v.half() if torch.is_tensor(v) else v) for k, v in _official_dict(L=1, n=0).items()}
    t = _targets(n=0)
    total, terms = CTRLCCriterion()(out, t)
    assert torch.isfinite(total) and terms["loss_vline_ce"].item() == 0.0 and total.dtype == torch.float32
