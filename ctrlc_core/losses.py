"""CTRL-C training losses, as the official ``SetCriterion`` (jwlee-vcl/CTRL-C, Apache-2.0).

Terms (official names), each computed on every decoder layer:

* ``loss_zvp``: 1 - |cos(zvp_pred, zvp_gt)|, batch mean.
* ``loss_fovy``: L1 on the vertical FoV in radians, batch mean.
* ``loss_hl``: the horizon evaluated at the image borders x = -1 and x = +1 of normalised
  coordinates (official ``compute_hl``: sign flipped so b >= 0, b clamped to >= 1e-6),
  max of the two absolute errors, batch mean.
* ``loss_vline_ce`` / ``loss_hline_ce``: BCE-with-logits of the line classes against labels
  derived from the ground truth: d = |cos(line, point)| (the point-line distance); positive if
  d < sin 2 deg (``cos 88 deg``), ignored if sin 2 deg < d < sin 5 deg, negative otherwise; for
  horizontal lines d is the minimum over the two horizontal VPs. Per image: the sum over
  labelled valid lines divided by their number; then the batch mean.
* ``loss_consistency`` (weight 0 by default, as the published ``ctrl-c.yaml`` does not use it):
  1 - |cos| between the up vector from the zenith VP and the one from the horizon, with the
  ground-truth focal length.

Only deviation: an image without any labelled line gives a line loss of 0 (the official code
divides 0 by 0 and returns NaN); otherwise the values equal the official ones. All arithmetic
is in float32 or higher, whatever the network's dtype.

Targets are a mapping with ``zvp`` (B,3), ``fovy`` (B,1) radians, ``hl`` (B,3), ``lines``
(B,N,3), ``line_mask`` (B,N,1) or (B,N) (nonzero = valid), ``hvps`` (B,2,3) and, only for the
consistency term, ``focal`` (B,1) in normalised units. When ``vline_labels`` / ``hline_labels``
(B,N) in {1, 0, -1} are present (``CalibrationDataset`` computes them with ``ctrlc_core.labels``)
they are used instead of recomputing labels from ``zvp`` / ``hvps``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from . import camera

HEADS = ("zvp", "fovy", "hl", "vline_logits", "hline_logits")


@dataclass(frozen=True)
class LossWeights:
    """Weights of the loss terms (official ``ctrl-c.yaml``: 1 for all five, no consistency)."""

    zvp: float = 1.0
    fovy: float = 1.0
    hl: float = 1.0
    vline: float = 1.0
    hline: float = 1.0
    consistency: float = 0.0

    def by_name(self) -> dict[str, float]:
        """Weights keyed by official loss name."""
        return {"loss_zvp": self.zvp, "loss_fovy": self.fovy, "loss_hl": self.hl,
                "loss_vline_ce": self.vline, "loss_hline_ce": self.hline,
                "loss_consistency": self.consistency}


def _f(x: Tensor) -> Tensor:
    return x.float() if x.dtype in (torch.float16, torch.bfloat16) else x


def batch_mean(per_sample: Tensor, mask: Tensor | None = None) -> Tensor:
    """(B,) per-sample losses -> their mean; with ``mask`` (B,) bool, the mean over the samples
    that have the target (0 when none has it)."""
    if mask is None:
        return per_sample.mean()
    m = mask.to(per_sample.device, per_sample.dtype)
    return (per_sample * m).sum() / m.sum().clamp(min=1.0)


def zvp_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """pred, target (B,3) -> mean of 1 - |cos| (sign-invariant, homogeneous points) over the
    samples in ``mask`` (B,) (all when None)."""
    return batch_mean(1.0 - F.cosine_similarity(_f(pred), _f(target), dim=-1).abs(), mask)


def fovy_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """pred, target (B,1) radians -> mean absolute error over the samples in ``mask``."""
    if mask is None:
        return F.l1_loss(_f(pred), _f(target).reshape(pred.shape))
    return batch_mean((_f(pred) - _f(target).reshape(pred.shape)).abs().reshape(len(pred), -1).mean(-1), mask)


def horizon_borders(hl: Tensor, eps: float = 1e-6) -> tuple[Tensor, Tensor]:
    """Horizon ``ax + by + c = 0`` (...,3) -> its y at x = -1 and at x = +1, each (...,1).

    As the official ``compute_hl``: the line is negated when b < 0 and b is clamped to >= eps, so
    a near-vertical horizon gives large but finite values.
    """
    left, right = camera.horizon_border_y(hl, x_border=1.0, eps=eps)
    return left.unsqueeze(-1), right.unsqueeze(-1)


def hl_loss(pred: Tensor, target: Tensor, mask: Tensor | None = None) -> Tensor:
    """pred, target (B,3) -> mean over the batch (the samples in ``mask``) of max(|d left|,
    |d right|) border errors. The target is normalised first (as official); the prediction is
    used as given."""
    pl, pr = horizon_borders(_f(pred))
    tl, tr = horizon_borders(F.normalize(_f(target), p=2, dim=-1))
    return batch_mean(torch.maximum((pl - tl).abs(), (pr - tr).abs())[:, 0], mask)


def project_to_image(points: Tensor, eps: float = 1e-7) -> Tensor:
    """Homogeneous points (...,3) -> points / z with |z| clamped to >= eps (sign kept)."""
    z = points[..., 2:3]
    de = torch.clamp(z.abs(), min=eps)
    de = torch.where(z < 0, -de, de)
    return points / de


def consistency_loss(zvp: Tensor, hl: Tensor, focal: Tensor, mask: Tensor | None = None) -> Tensor:
    """Official ``loss_consistency``: zvp, hl (B,3), focal (B,1) normalised -> mean 1 - |cos|
    between (x/z, y/z, f) from the zenith VP and (f a, f b, c) from the horizon (over ``mask``)."""
    zvp, hl, focal = _f(zvp), _f(hl), _f(focal).reshape(-1, 1)
    up_zvp = torch.cat([project_to_image(zvp)[:, :2], focal], dim=-1)
    up_hl = torch.cat([hl[:, :2] * focal, hl[:, 2:3]], dim=-1)
    return batch_mean(1.0 - F.cosine_similarity(up_zvp, up_hl, dim=-1).abs(), mask)


def line_class_targets(lines: Tensor, points: Tensor, line_mask: Tensor | None,
                       pos_thresh: float, neg_thresh: float) -> tuple[Tensor, Tensor]:
    """Labels of lines (B,N,3) against points (B,M,3) (min distance over M).

    Returns target (B,N,1) in {0,1} and weight (B,N,1) in {0,1}: weight 0 for invalid lines
    and for distances strictly between the thresholds (official comparisons: positive iff
    d < pos_thresh; ignored iff pos_thresh < d < neg_thresh).
    """
    with torch.no_grad():
        d = F.cosine_similarity(lines.unsqueeze(2), points.unsqueeze(1), dim=-1).abs()  # (B,N,M)
        d = d.min(dim=-1, keepdim=True).values  # (B,N,1)
        target = (d < pos_thresh).to(d.dtype)
        weight = (~((d > pos_thresh) & (d < neg_thresh))).to(d.dtype)
        if line_mask is not None:
            lm = line_mask if line_mask.dim() == 3 else line_mask.unsqueeze(-1)
            weight = weight * (lm != 0).to(d.dtype)
    return target, weight


def labels_from_classes(classes: Tensor, line_mask: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Precomputed labels (B,N) in {1, 0, -1} (``ctrlc_core.labels``, as the dataset gives them)
    -> target and weight (B,N,1) for ``line_bce_loss``; -1 and invalid lines get weight 0. This
    is how an image with fewer than two pseudo VPs, or none, is handled without guessing."""
    classes = classes.reshape(classes.shape[0], -1, 1)
    target = (classes == 1).float()
    weight = (classes >= 0).float()
    if line_mask is not None:
        lm = line_mask if line_mask.dim() == 3 else line_mask.unsqueeze(-1)
        weight = weight * (lm != 0).float()
    return target, weight


def line_bce_loss(logits: Tensor, target: Tensor, weight: Tensor, mask: Tensor | None = None) -> Tensor:
    """logits, target, weight (B,N,1) -> batch mean of per-image weighted mean BCE.
    An image with no weighted line contributes 0 (official: NaN); with ``mask`` (B,) bool the
    mean runs over the images that have the ground truth the labels come from (a mixed batch)
    and, through :func:`with_lines`, at least one line token."""
    ce = F.binary_cross_entropy_with_logits(_f(logits), target, reduction="none") * weight
    return batch_mean((ce.sum(dim=1) / weight.sum(dim=1).clamp(min=1.0))[:, 0], mask)


def with_lines(mask: Tensor | None, line_mask: Tensor | None) -> Tensor | None:
    """``mask`` (B,) or None, narrowed to the images with at least one valid line slot in
    ``line_mask`` (B,N[,1]): an image shown no line token (``line_dropout``) is left out of the
    line losses' mean instead of diluting it. Unchanged when every image has a slot (official)."""
    if line_mask is None:
        return mask
    shown = (line_mask.reshape(len(line_mask), -1) != 0).any(dim=1)
    if bool(shown.all()):
        return mask
    return shown if mask is None else mask.bool() & shown


def _layer_outputs(outputs) -> list[dict[str, Tensor]]:
    """CTRLCOutput or official dict -> list over decoder layers (last = final) of head dicts."""
    if isinstance(outputs, Mapping):
        final = {k: outputs[f"pred_{k}"] for k in HEADS}
        aux = [{k: a[f"pred_{k}"] for k in HEADS} for a in outputs.get("aux_outputs", [])]
        return aux + [final]
    if outputs.layers is not None:
        n = outputs.layers["zvp"].shape[0]
        return [{k: outputs.layers[k][i] for k in HEADS} for i in range(n)]
    return [{k: getattr(outputs, k) for k in HEADS}]


class CTRLCCriterion(nn.Module):
    """Weighted sum of the CTRL-C losses over every decoder layer.

    Args:
        weights: :class:`LossWeights`; a term with weight 0 is not computed.
        line_pos_angle, line_neg_angle: official angles (deg) between the line's normal and the
            point; thresholds are cos(angle) = sin(90 - angle): sin 2 deg and sin 5 deg.
        aux_loss: also apply the losses to every intermediate decoder layer (official True).
    """

    def __init__(self, weights: LossWeights = LossWeights(), line_pos_angle: float = 88.0,
                 line_neg_angle: float = 85.0, aux_loss: bool = True):
        super().__init__()
        self.weights = weights
        # float32 as in the official code: np.cos(np.radians(88), dtype=np.float32)
        self.pos_thresh = float(np.cos(np.radians(line_pos_angle), dtype=np.float32))
        self.neg_thresh = float(np.cos(np.radians(line_neg_angle), dtype=np.float32))
        self.aux_loss = aux_loss

    def layer_losses(self, out: Mapping[str, Tensor], targets: Mapping[str, Tensor],
                     labels: dict[str, tuple]) -> dict[str, Tensor]:
        """Unweighted losses (official names) of one decoder layer's outputs. A geometric term
        whose target the batch lacks is left out; with a ``has_<target>`` (B,) mask (``collate``
        of a mixed batch) it averages over the samples that have the target. ``labels``: per line
        term, (target, weight, image mask or None) as :meth:`forward` computes them."""
        w, losses = self.weights, {}
        has = lambda key: targets.get(f"has_{key}")  # noqa: E731
        if w.zvp and "zvp" in targets:
            losses["loss_zvp"] = zvp_loss(out["zvp"], targets["zvp"], has("zvp"))
        if w.fovy and "fovy" in targets:
            losses["loss_fovy"] = fovy_loss(out["fovy"], targets["fovy"], has("fovy"))
        if w.hl and "hl" in targets:
            losses["loss_hl"] = hl_loss(out["hl"], targets["hl"], has("hl"))
        if "vline" in labels:
            losses["loss_vline_ce"] = line_bce_loss(out["vline_logits"], *labels["vline"])
        if "hline" in labels:
            losses["loss_hline_ce"] = line_bce_loss(out["hline_logits"], *labels["hline"])
        if w.consistency and "focal" in targets:
            losses["loss_consistency"] = consistency_loss(out["zvp"], out["hl"], targets["focal"], has("focal"))
        return losses

    def forward(self, outputs, targets: Mapping[str, Tensor]) -> tuple[Tensor, dict[str, Tensor]]:
        """outputs: a ``CTRLCOutput`` or the official dict; targets: see the module docstring.

        Returns the total weighted loss (scalar) and the unweighted terms, named as the official
        criterion: ``loss_zvp`` ... for the last layer, ``loss_zvp_{i}`` for layer i < L-1.
        """
        layers = _layer_outputs(outputs)
        if not self.aux_loss:
            layers = layers[-1:]
        labels = {}
        lmask = targets.get("line_mask")
        lines = _f(targets["lines"]) if (self.weights.vline or self.weights.hline) else None
        for name, point_key, weight in (("vline", "zvp", self.weights.vline), ("hline", "hvps", self.weights.hline)):
            if not weight:
                continue
            if f"{name}_labels" in targets:
                labels[name] = labels_from_classes(targets[f"{name}_labels"], lmask)
            elif point_key in targets:
                points = _f(targets[point_key]).reshape(len(lines), -1, 3)
                labels[name] = line_class_targets(lines, points, lmask, self.pos_thresh, self.neg_thresh)
            if name in labels:  # the images the term averages over, once for every layer
                labels[name] = (*labels[name], with_lines(targets.get(f"has_{point_key}"), lmask))
        weight = self.weights.by_name()
        terms, total = {}, None
        for i, out in enumerate(layers):
            suffix = "" if i == len(layers) - 1 else f"_{i}"
            for name, value in self.layer_losses(out, targets, labels).items():
                terms[name + suffix] = value
                total = value * weight[name] if total is None else total + value * weight[name]
        if total is None:
            total = torch.zeros((), device=targets["lines"].device)
        return total, terms


__all__ = [
    "CTRLCCriterion", "LossWeights", "consistency_loss", "fovy_loss", "hl_loss", "horizon_borders",
    "line_bce_loss", "line_class_targets", "project_to_image", "zvp_loss",
]
