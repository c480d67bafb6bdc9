"""ResNet backbone with frozen batch norm, and its join with the position embedding.

Reference: ``models/backbone.py`` of jwlee-vcl/CTRL-C (Apache-2.0, itself DETR's). Module
names reproduce the official state-dict keys: ``backbone.0.body.<torchvision resnet name>``;
``backbone.1`` is the (parameter-free) position embedding.

The ResNet is ``resnet.ResNetBody`` (torchvision's network and names, without importing
torchvision, whose import costs over a second). Nothing is ever downloaded; ImageNet weights can
be given as a local torchvision state-dict file (``pretrained_path``).
"""

from __future__ import annotations

from collections import OrderedDict
from os import PathLike

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .position import PositionEmbeddingSine
from .resnet import ResNetBody

_CHANNELS = {"resnet18": 512, "resnet34": 512, "resnet50": 2048}
# torchvision ResNet children kept by the official IntermediateLayerGetter(return_layers={"layer4"}).
_BODY_NAMES = ("conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4")


class FrozenBatchNorm2d(nn.Module):
    """BatchNorm2d with fixed statistics and affine parameters (all buffers, never trained).

    ``y = (x - running_mean) / sqrt(running_var + eps) * weight + bias`` computed as one
    scale and shift, exactly as the official/DETR version (eps = 1e-5 inside the rsqrt).
    """

    def __init__(self, n: int, eps: float = 1e-5):
        super().__init__()
        self.eps = eps
        self.register_buffer("weight", torch.ones(n))
        self.register_buffer("bias", torch.zeros(n))
        self.register_buffer("running_mean", torch.zeros(n))
        self.register_buffer("running_var", torch.ones(n))

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict,
                              missing_keys, unexpected_keys, error_msgs):
        # torchvision BatchNorm2d checkpoints carry a counter that has no meaning here.
        state_dict.pop(prefix + "num_batches_tracked", None)
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict,
                                      missing_keys, unexpected_keys, error_msgs)

    def forward(self, x: Tensor) -> Tensor:
        """x (B,C,H,W) -> (B,C,H,W); works in any memory format."""
        scale = self.weight.reshape(1, -1, 1, 1) * (self.running_var.reshape(1, -1, 1, 1) + self.eps).rsqrt()
        bias = self.bias.reshape(1, -1, 1, 1) - self.running_mean.reshape(1, -1, 1, 1) * scale
        return x * scale + bias

    def extra_repr(self) -> str:
        return f"{self.weight.shape[0]}, eps={self.eps}"


def frozen_norms(module: nn.Module) -> list[FrozenBatchNorm2d]:
    """The ``FrozenBatchNorm2d`` layers of ``module``, in network order."""
    return [m for m in module.modules() if isinstance(m, FrozenBatchNorm2d)]


def norms_are_identity(module: nn.Module) -> bool:
    """True when every frozen norm of ``module`` is the identity (mean 0, var 1, weight 1, bias 0):
    a random init, or a network trained from one. Such a ResNet has no normalization at all: the
    scale of its features compounds the scale of its weights (the demo network trained this way
    reached ~1e5 at layer4, where the gradient through them is not finite)."""
    norms = frozen_norms(module)
    return bool(norms) and all(bool((m.running_mean == 0).all() and (m.running_var == 1).all() and (m.weight == 1).all()
                                    and (m.bias == 0).all()) for m in norms)


@torch.no_grad()
def estimate_norm_statistics(module: nn.Module, images: Tensor) -> int:
    """Set each frozen norm's ``running_mean`` / ``running_var`` to the per-channel mean and
    (biased) variance of its input over ``images`` (B,3,H,W), in network order: one forward pass,
    each layer set just before it runs, so it sees the normalized output of the layers before it
    (the statistics BatchNorm would have collected, without training). Weight and bias stay.
    Returns the number of layers set."""
    def set_statistics(norm, args):
        x = args[0].double()  # float64: the same statistics whatever the summation order (threads)
        norm.running_mean.copy_(x.mean(dim=(0, 2, 3)))
        norm.running_var.copy_(x.var(dim=(0, 2, 3), unbiased=False))

    norms = frozen_norms(module)
    hooks = [m.register_forward_pre_hook(set_statistics) for m in norms]
    try:
        module(images)
    finally:
        for h in hooks:
            h.remove()
    return len(norms)


STEM = ("conv1", "bn1", "layer1")  # the stages the official code never trains


def _parent(module: nn.Module, name: str) -> tuple[nn.Module, str]:
    parent, _, child = name.rpartition(".")
    return (module.get_submodule(parent) if parent else module), child


def thaw_norms(module: nn.Module) -> int:
    """Replace every ``FrozenBatchNorm2d`` of ``module`` (a ``Backbone``) with a trained
    ``nn.BatchNorm2d`` holding the same statistics and affine parameters: in training mode it
    normalizes each batch and updates its running statistics (momentum 0.1), in eval mode it is
    exactly the frozen norm it replaced. Its state dict has the frozen norm's keys plus a
    ``num_batches_tracked`` counter, which ``FrozenBatchNorm2d`` drops on load, so a checkpoint
    trained this way loads into the inference (frozen, foldable) network as it is. Not in the
    paper: its ImageNet backbone keeps frozen statistics; from a random init, a network without
    trained norms can grow its features without bound. The affine parameters train where the
    convolution before it does (layer2-4; the stem too after ``train_stem_convolutions``).
    -> the number replaced."""
    frozen = [(name, m) for name, m in module.named_modules() if isinstance(m, FrozenBatchNorm2d)]
    for name, old in frozen:
        norm = nn.BatchNorm2d(old.weight.numel(), eps=old.eps).to(old.weight.device).train(old.training)
        with torch.no_grad():
            norm.weight.copy_(old.weight)
            norm.bias.copy_(old.bias)
            norm.running_mean.copy_(old.running_mean)
            norm.running_var.copy_(old.running_var)
        norm.requires_grad_(any(p.requires_grad for p in _conv_before(module, name)))
        parent, child = _parent(module, name)
        setattr(parent, child, norm)
    return len(frozen)


def _conv_before(module: nn.Module, norm_name: str) -> list[nn.Parameter]:
    """The parameters of the convolution a norm follows (``bn2`` -> ``conv2``, ``downsample.1`` ->
    ``downsample.0``): a norm trains where its convolution does."""
    parent, child = _parent(module, norm_name)
    conv = parent.get_submodule("0" if child == "1" else child.replace("bn", "conv"))
    return list(conv.parameters())


def train_stem_convolutions(module: nn.Module) -> int:
    """Let conv1 and layer1 of a ``Backbone`` train (the official code freezes them: right after
    ImageNet, not after a random init, where they would stay random filters). -> parameters thawed."""
    params = [p for s in STEM for p in getattr(module.body, s).parameters()]
    for p in params:
        p.requires_grad_(True)
    return len(params)


class Backbone(nn.Module):
    """torchvision ResNet without avgpool/fc, returning the stride-32 feature map.

    Args:
        name: ``resnet18``, ``resnet34`` or ``resnet50``.
        train_backbone: False freezes everything; True trains ``layer2``-``layer4`` only
            (conv1, bn1 and layer1 are frozen, as in the official code).
        dilation: dilate ``layer4`` instead of striding (stride-16 features).
        layers: ResNet stages kept, 4 or 3 (stop after ``layer3``: stride 16, half the channels).
        pretrained_path: optional local file with a torchvision ResNet state dict (fc.* ignored).
    """

    def __init__(self, name: str = "resnet50", train_backbone: bool = True, dilation: bool = False,
                 pretrained_path: str | PathLike | None = None, layers: int = 4):
        super().__init__()
        if name not in _CHANNELS:
            raise ValueError(f"unsupported backbone {name!r}")
        if layers not in (3, 4):
            raise ValueError(f"layers must be 3 or 4, got {layers}")
        resnet = ResNetBody(name, FrozenBatchNorm2d, dilate_layer4=dilation)
        self.body = nn.Sequential(OrderedDict((n, getattr(resnet, n)) for n in _BODY_NAMES[:len(_BODY_NAMES) - 4 + layers]))
        self.num_channels = _CHANNELS[name] // (2 if layers == 3 else 1)
        if pretrained_path is not None:
            self.load_torchvision_weights(pretrained_path)
        for pname, p in self.body.named_parameters():
            if not train_backbone or not any(k in pname for k in ("layer2", "layer3", "layer4")):
                p.requires_grad_(False)

    def load_torchvision_weights(self, path: str | PathLike) -> None:
        """Load a local torchvision ResNet state dict (strict, except the classifier ``fc.*`` and,
        without layer4, ``layer4.*``)."""
        state = torch.load(path, map_location="cpu", weights_only=True)
        state = {k: v for k, v in state.items() if not k.startswith("fc.") and (k.split(".")[0] in self.body._modules)}
        self.body.load_state_dict(state, strict=True)

    def forward(self, images: Tensor, mask: Tensor | None = None) -> tuple[Tensor, Tensor | None]:
        """images (B,3,H,W), mask (B,H,W) bool True on padding or None ->
        features (B,C,ceil(H/32),ceil(W/32)) (H/16, W/16 with ``dilation`` or 3 layers), mask resized by
        nearest interpolation or None."""
        x = self.body(images)
        if mask is not None:
            mask = F.interpolate(mask[None].float(), size=x.shape[-2:]).to(torch.bool)[0]
        return x, mask


class Joiner(nn.Sequential):
    """``[0]`` the backbone, ``[1]`` the position embedding (official ``Joiner``)."""

    def __init__(self, backbone: Backbone, position_embedding: PositionEmbeddingSine):
        super().__init__(backbone, position_embedding)
        self.num_channels = backbone.num_channels

    def forward(self, images: Tensor, mask: Tensor | None = None) -> tuple[Tensor, Tensor | None, Tensor]:
        """images (B,3,H,W), mask (B,H,W) or None -> features (B,C,h,w), mask (B,h,w) or None,
        pos (B,hidden,h,w) in the features' dtype."""
        feats, fmask = self[0](images, mask)
        b, _, h, w = feats.shape
        pmask = fmask if fmask is not None else torch.zeros(b, h, w, dtype=torch.bool, device=feats.device)
        pos = self[1](pmask).to(feats.dtype)
        return feats, fmask, pos
