"""Inference-only rewrites of a :class:`~ctrlc_core.model.CTRLC` network that keep its math.

``prepare_for_inference(model, precision, channels_last)`` returns a NEW module (the input is
not modified, unless ``copy=False``) in eval mode where

* every ``FrozenBatchNorm2d`` of the backbone is folded into the convolution before it
  (``w' = w * s``, ``b' = beta - mean * s`` with ``s = gamma / sqrt(var + eps)``, computed in
  float64), so the backbone runs one convolution with bias instead of convolution, multiply and
  add; in bfloat16 this also removes the float32 round trip that the float32 BN buffers force
  on every layer;
* with ``precision="bf16"`` or ``"mixed"`` the weights of the backbone convolutions and of
  ``input_proj`` are cast to bfloat16 ONCE, so ``torch.autocast`` has nothing to cast at each
  call (it re-casts float32 weights on every forward otherwise);
* the transformer then computes in float32 (:class:`Float32Transformer`: residual stream, layer
  norms, attention projections), and with ``precision="bf16"`` only its two bulk products run in
  bfloat16: the feed-forward blocks (:class:`Bf16FFNEncoderLayer` / :class:`Bf16FFNDecoderLayer`,
  ~60% of the transformer's FLOPs) and the attention products ``softmax(q k^T) v``
  (:class:`Bf16ProductAttention`). Measured on trained weights, rounding the decoder's attention
  projection weights or the line embedding to bfloat16 moves the horizon by ~0.05% of the image
  height each, while the feed-forward weights and the encoder hardly matter; an all-bfloat16
  transformer reached 0.13% of H against fp32, this split 0.08% (docs/BENCHMARKS.md).
  ``precision="mixed"`` keeps the whole transformer in float32;
* the line embedding ``input_line_proj`` and, with ``fp32_heads`` (default), the final decoder
  LayerNorm and the five output heads run in float32 even under autocast, so the outputs are not
  rounded to bfloat16 (a bfloat16 unit vector is only good to about 0.2-1 degree);
* with ``channels_last`` the backbone and ``input_proj`` use ``torch.channels_last``
  (oneDNN's preferred layout; the input is converted by ``CTRLC.forward``);
* with ``fuse`` (and folded batch norms, channels-last, CPU) the ResNet body runs each
  convolution with its bias, ReLU and residual add fused by oneDNN (``FusedResNetBody``);
* with ``fuse_ffn`` the feed-forward blocks run oneDNN's fused linear + ReLU (CPU);
* with ``skip_empty_masks`` an attention call whose key-padding mask pads nothing runs
  ``scaled_dot_product_attention`` without a mask (same result, faster kernel). The attention
  always goes through ``scaled_dot_product_attention`` because no attention maps are requested.

The rewritten network computes the same function: float32 outputs agree with the original to
float32 rounding (about 1e-6, tested in ``tests/test_calibrate.py``). Training must use the
original module (the folded convolutions carry no batch-norm buffers and the state dict keys
differ), which is why a copy is returned.
"""

from __future__ import annotations

import copy as _copy

import torch
import torch.nn.functional as F
from torch import nn

from .model.backbone import FrozenBatchNorm2d
from .model.ctrlc import CTRLC
from .model.transformer import MultiheadAttention, Transformer, TransformerDecoderLayer, TransformerEncoderLayer

PRECISIONS = ("fp32", "bf16", "mixed")  # bf16: bf16 backbone, FFN and attention products; mixed: fp32 transformer
HEAD_NAMES = ("zvp_embed", "fovy_embed", "hl_embed", "vline_class_embed", "hline_class_embed")


class Float32Linear(nn.Linear):
    """A Linear layer that always computes in float32, also inside ``torch.autocast`` (the
    output heads: a bfloat16 unit vector has only ~3 significant digits, 0.2-1 degree)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            return F.linear(x.float(), self.weight.float(), None if self.bias is None else self.bias.float())


class Float32LayerNorm(nn.LayerNorm):
    """A LayerNorm that computes and returns float32, also inside ``torch.autocast``."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        with torch.autocast(x.device.type, enabled=False):
            return F.layer_norm(x.float(), self.normalized_shape, self.weight.float(), self.bias.float(), self.eps)


class Float32Transformer(Transformer):
    """The encoder and decoder computing in float32 inside ``torch.autocast``: with a bfloat16
    backbone this keeps the transformer's ~3 significant digits from compounding over 12 layers."""

    def forward(self, src, mask, query_embed, tgt, tgt_key_padding_mask, pos_embed, **kwargs):
        f = lambda t: t.float() if t is not None and t.is_floating_point() else t
        with torch.autocast(src.device.type, enabled=False):
            return super().forward(f(src), mask, f(query_embed), f(tgt), tgt_key_padding_mask, f(pos_embed), **kwargs)


class FusedResNetBody(nn.Module):
    """The ResNet body (stem + layer1-4 or 1-3, batch norms already folded) with oneDNN post-op fusion:
    each convolution computes ``relu(conv(x) + bias)`` or, for the last convolution of a block,
    ``relu(conv(x) + bias + identity)`` in one ``torch.ops.mkldnn._convolution_pointwise`` call,
    instead of separate convolution, ReLU and residual-add passes over memory.

    With ``prepack`` the weights are reordered once into oneDNN's blocked layout for each input
    shape seen (at most ``max_shapes`` kept), instead of at every call; this keeps a second copy
    of the backbone weights in memory (about 94 MB in float32, 47 MB in bfloat16 for ResNet-50).

    Only on CPU with float32 or bfloat16 weights and autograd off; anything else runs the plain
    modules. Inputs are cast to the weights' dtype (what autocast does for a convolution).
    """

    def __init__(self, body: nn.Sequential, prepack: bool = True, max_shapes: int = 4):
        super().__init__()
        self.body = body
        self.prepack = prepack
        self.max_shapes = max_shapes
        self._packed: dict = {}
        self._fused_ok = torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_convolution_pointwise")

    def _weight(self, c: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
        if not self.prepack:
            return c.weight
        packed = self._packed[self._body_shape]
        w = packed.get(id(c))
        if w is None:
            w = torch.ops.mkldnn._reorder_convolution_weight(c.weight, list(c.padding), list(c.stride),
                                                             list(c.dilation), c.groups, list(x.shape))
            packed[id(c)] = w
        return w

    def _select_shape(self, x: torch.Tensor) -> None:
        """Key the packed weights by the BODY's input shape and dtype (each convolution sees its
        own input shape, which follows from it); keep at most ``max_shapes`` of them."""
        key = (tuple(x.shape), x.dtype)
        if key not in self._packed and len(self._packed) >= self.max_shapes:
            self._packed.clear()
        self._packed.setdefault(key, {})
        self._body_shape = key

    def _conv(self, c: nn.Conv2d, x: torch.Tensor, relu: bool = True) -> torch.Tensor:
        return torch.ops.mkldnn._convolution_pointwise(x, self._weight(c, x), c.bias, list(c.padding), list(c.stride),
                                                       list(c.dilation), c.groups, "relu" if relu else "none", [], "")

    def _conv_add_relu(self, c: nn.Conv2d, x: torch.Tensor, other: torch.Tensor) -> torch.Tensor:
        return torch.ops.mkldnn._convolution_pointwise.binary(x, other, self._weight(c, x), c.bias, list(c.padding),
                                                              list(c.stride), list(c.dilation), c.groups, "add", None,
                                                              "relu", [], "")

    def _block(self, b: nn.Module, x: torch.Tensor) -> torch.Tensor:
        identity = x if b.downsample is None else self._conv(b.downsample[0], x, relu=False)
        out = self._conv(b.conv1, x)
        if hasattr(b, "conv3"):  # Bottleneck
            out = self._conv(b.conv2, out)
            return self._conv_add_relu(b.conv3, out, identity)
        return self._conv_add_relu(b.conv2, out, identity)  # BasicBlock

    def _apply(self, fn, recurse=True):  # .to() / .cuda() etc.: drop the packed weights
        self._packed = {}
        return super()._apply(fn, recurse)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (B,3,H,W) -> (B,C,H/32,W/32) features (the weights' dtype, channels-last)."""
        w = self.body.conv1.weight
        if not (self._fused_ok and x.device.type == "cpu" and w.device.type == "cpu"
                and w.dtype in (torch.float32, torch.bfloat16) and not torch.is_grad_enabled()):
            return self.body(x)
        x = x.to(w.dtype).contiguous(memory_format=torch.channels_last)
        self._select_shape(x)
        out = self.body.maxpool(self._conv(self.body.conv1, x))
        for layer in _stages(self.body):
            for b in layer:
                out = self._block(b, out)
        return out


def _stages(body: nn.Module) -> list:
    """The body's ResNet stages: layer1-layer4, or layer1-layer3 (``backbone_layers=3``)."""
    return [getattr(body, n) for n in ("layer1", "layer2", "layer3", "layer4") if hasattr(body, n)]


def _fusable_body(body: nn.Module) -> bool:
    """A folded torchvision ResNet body: no batch norm left, the expected children."""
    if not all(hasattr(body, n) for n in ("conv1", "maxpool", "layer1", "layer2", "layer3")):
        return False
    if any(isinstance(m, FrozenBatchNorm2d) for m in body.modules()):
        return False
    for layer in _stages(body):
        for b in layer:
            if b.downsample is not None and not (len(b.downsample) == 2 and isinstance(b.downsample[1], nn.Identity)):
                return False
    return all(c.bias is not None for c in body.modules() if isinstance(c, nn.Conv2d))


class MaskSkippingAttention(MultiheadAttention):
    """Multi-head attention that drops a key-padding mask with no True entry (nothing padded):
    ``scaled_dot_product_attention`` without a mask is the same function and skips the masked
    kernel. Batches of images with 512 valid lines each (the usual case) hit this."""

    def forward(self, query, key, value, key_padding_mask=None, need_weights=False):
        if key_padding_mask is not None and not need_weights and not bool(key_padding_mask.any()):
            key_padding_mask = None
        return super().forward(query, key, value, key_padding_mask, need_weights)


class Bf16ProductAttention(MaskSkippingAttention):
    """Attention of the bf16 fast path: float32 projections (it runs with autocast off, inside
    :class:`Float32Transformer`) and ``scaled_dot_product_attention`` on bfloat16 q, k, v, whose
    result returns to float32 for the output projection. Attention maps, when requested, come
    from the float32 explicit path."""

    def _attend(self, q, k, v, mask, dropout_p):
        bf16 = torch.bfloat16
        return super()._attend(q.to(bf16), k.to(bf16), v.to(bf16), mask, dropout_p).to(q.dtype)


def _ffn_fused(layer, x: torch.Tensor) -> torch.Tensor:
    """``linear2(relu(linear1(x)))`` with oneDNN's fused linear + ReLU (CPU, eval, ReLU only)."""
    w1 = layer.linear1.weight
    if not (x.device.type == "cpu" and w1.dtype in (torch.float32, torch.bfloat16) and not layer.training
            and layer.activation is F.relu and not torch.is_grad_enabled()):
        return layer.linear2(layer.dropout(layer.activation(layer.linear1(x))))
    h = torch.ops.mkldnn._linear_pointwise(x.to(w1.dtype), w1, layer.linear1.bias, "relu", [], "")
    return torch.ops.mkldnn._linear_pointwise(h, layer.linear2.weight, layer.linear2.bias, "none", [], "")


class FusedFFNEncoderLayer(TransformerEncoderLayer):
    """Encoder layer whose feed-forward block uses :func:`_ffn_fused`."""

    def _ffn(self, x: torch.Tensor) -> torch.Tensor:
        return _ffn_fused(self, x)


class FusedFFNDecoderLayer(TransformerDecoderLayer):
    """Decoder layer whose feed-forward block uses :func:`_ffn_fused`."""

    def _ffn(self, x: torch.Tensor) -> torch.Tensor:
        return _ffn_fused(self, x)


def _ffn_bf16(layer, x: torch.Tensor) -> torch.Tensor:
    """The feed-forward block with bfloat16 weights on a bfloat16 copy of ``x``; returns ``x``'s
    dtype (float32 inside :class:`Float32Transformer`)."""
    return _ffn_fused(layer, x.to(layer.linear1.weight.dtype)).to(x.dtype)


class Bf16FFNEncoderLayer(TransformerEncoderLayer):
    """Encoder layer whose feed-forward block computes in bfloat16 (:func:`_ffn_bf16`)."""

    def _ffn(self, x: torch.Tensor) -> torch.Tensor:
        return _ffn_bf16(self, x)


class Bf16FFNDecoderLayer(TransformerDecoderLayer):
    """Decoder layer whose feed-forward block computes in bfloat16 (:func:`_ffn_bf16`)."""

    def _ffn(self, x: torch.Tensor) -> torch.Tensor:
        return _ffn_bf16(self, x)


def _retype(module: nn.Module, cls: type) -> nn.Module:
    """The same module (same parameters) with its class changed to the float32 subclass ``cls``."""
    module.__class__ = cls
    return module


def fold_frozen_bn(conv: nn.Conv2d, bn: FrozenBatchNorm2d) -> nn.Conv2d:
    """A new Conv2d (with bias) equal to ``bn(conv(x))``; float64 arithmetic, float32 result."""
    w = conv.weight.detach().double()
    scale = bn.weight.detach().double() * (bn.running_var.detach().double() + bn.eps).rsqrt()
    bias = bn.bias.detach().double() - bn.running_mean.detach().double() * scale
    if conv.bias is not None:
        bias = bias + conv.bias.detach().double() * scale
    fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride,
                      conv.padding, conv.dilation, conv.groups, bias=True, padding_mode=conv.padding_mode,
                      device=conv.weight.device, dtype=conv.weight.dtype)
    with torch.no_grad():
        fused.weight.copy_((w * scale.reshape(-1, 1, 1, 1)).to(conv.weight.dtype))
        fused.bias.copy_(bias.to(conv.weight.dtype))
    fused.requires_grad_(False)
    return fused


def fold_backbone_bn(module: nn.Module) -> int:
    """Fold every (Conv2d, FrozenBatchNorm2d) pair in place; returns the number of folds.

    Handles the two patterns of torchvision ResNets: attribute pairs ``convK``/``bnK`` of one
    module (stem, BasicBlock, Bottleneck) and consecutive children of an ``nn.Sequential``
    (``downsample``). The batch norms become ``nn.Identity``.
    """
    count = 0
    for sub in list(module.modules()):
        children = dict(sub.named_children())
        for name, child in children.items():
            if isinstance(child, FrozenBatchNorm2d) and name.startswith("bn"):
                conv = children.get("conv" + name[2:])
                if isinstance(conv, nn.Conv2d):
                    setattr(sub, "conv" + name[2:], fold_frozen_bn(conv, child))
                    setattr(sub, name, nn.Identity())
                    count += 1
        if isinstance(sub, nn.Sequential):
            items = list(sub.named_children())
            for (n0, a), (n1, b) in zip(items, items[1:]):
                if isinstance(a, nn.Conv2d) and isinstance(b, FrozenBatchNorm2d):
                    sub._modules[n0] = fold_frozen_bn(a, b)
                    sub._modules[n1] = nn.Identity()
                    count += 1
    return count


def cast_matmul_weights(model: nn.Module, dtype: torch.dtype = torch.bfloat16) -> None:
    """Cast in place the weights and biases of Conv2d / Linear layers and attention in-proj
    matrices to ``dtype`` (what autocast would compute with); norms and embeddings keep float32.

    ``input_line_proj`` of a CTRLC stays float32: ``CTRLC.forward`` casts the lines to that
    layer's dtype BEFORE the structure tensor, which must stay float32 (under autocast the
    layer itself still runs in bfloat16, as it would without this cast).
    """
    keep = set()
    if isinstance(model, CTRLC):
        keep = {id(model.input_line_proj)} | {id(getattr(model, n)) for n in HEAD_NAMES}
    for m in model.modules():
        if id(m) in keep:
            continue
        if isinstance(m, (nn.Conv2d, nn.Linear)):
            m.to(dtype)
        elif isinstance(m, MultiheadAttention):
            m.in_proj_weight.data = m.in_proj_weight.data.to(dtype)
            m.in_proj_bias.data = m.in_proj_bias.data.to(dtype)


def prepare_for_inference(model: CTRLC, precision: str = "fp32", channels_last: bool | None = None,
                          fold_bn: bool = True, fp32_heads: bool = True, fuse: bool = True,
                          copy: bool = True, skip_empty_masks: bool = True, fuse_ffn: bool = True,
                          prepack: bool = True) -> CTRLC:
    """A rewritten copy of ``model`` for inference (see the module docstring).

    Args:
        model: a CTRLC network (not modified unless ``copy=False``).
        precision: ``"fp32"``, ``"bf16"`` or ``"mixed"`` (the caller runs the bf16 and mixed
            copies under ``torch.autocast("cpu", dtype=torch.bfloat16)``). Both compute the
            backbone and ``input_proj`` in bfloat16 and the line embedding and heads in float32;
            ``"bf16"`` runs the transformer's feed-forward blocks and attention products in
            bfloat16 and the rest of it in float32, ``"mixed"`` the whole transformer in float32
            (~40 ms slower on the paper model on 2 cores, ~20x closer to fp32; docs/BENCHMARKS.md).
        channels_last: channels-last backbone (default True: oneDNN's preferred layout, faster in
            both precisions, and needed by the fused ResNet body).
        fold_bn: fold the frozen batch norms into the convolutions.
        fuse: with ``fold_bn`` and ``channels_last``, run the ResNet body with oneDNN
            convolution + bias + ReLU (+ residual add) fusion (:class:`FusedResNetBody`; CPU only,
            other devices use the plain modules).
        fp32_heads: bf16 / mixed: the final decoder LayerNorm and the five output heads compute
            in float32 (negligible cost; without it the outputs are rounded to bfloat16).
        prepack: with ``fuse``, reorder the convolution weights once per input shape
            (:class:`FusedResNetBody`).
        skip_empty_masks: drop key-padding masks that pad nothing (:class:`MaskSkippingAttention`).
        fuse_ffn: fp32 / mixed: oneDNN linear + ReLU in the feed-forward blocks (CPU only; the
            bf16 feed-forward blocks always use it on CPU).
        copy: work on a deep copy (default). ``copy=False`` rewrites ``model`` itself and saves
            one copy of the weights in memory (for callers that own the model, e.g. the CLI).
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if not isinstance(model, CTRLC):
        raise TypeError(f"expected a CTRLC network, got {type(model).__name__}")
    if channels_last is None:
        channels_last = True
    fast = (_copy.deepcopy(model) if copy else model).eval()
    fast.requires_grad_(False)
    if fold_bn:
        fold_backbone_bn(fast.backbone)
    if precision in ("bf16", "mixed"):
        cast_matmul_weights(fast.backbone, torch.bfloat16)
        cast_matmul_weights(fast.input_proj, torch.bfloat16)
        _retype(fast.transformer, Float32Transformer)
        _retype(fast.input_line_proj, Float32Linear)
        if precision == "bf16":
            for m in fast.transformer.modules():
                if type(m) in (TransformerEncoderLayer, TransformerDecoderLayer):
                    m.linear1.to(torch.bfloat16)
                    m.linear2.to(torch.bfloat16)
                    _retype(m, Bf16FFNEncoderLayer if type(m) is TransformerEncoderLayer else Bf16FFNDecoderLayer)
                elif type(m) is MultiheadAttention:
                    _retype(m, Bf16ProductAttention)
        if fp32_heads:
            for name in HEAD_NAMES:
                _retype(getattr(fast, name), Float32Linear)
            _retype(fast.transformer.decoder.norm, Float32LayerNorm)
    if channels_last != fast.config.channels_last:
        fast.config = fast.config.replace(channels_last=channels_last)
    fmt = torch.channels_last if channels_last else torch.contiguous_format
    fast.backbone.to(memory_format=fmt)
    fast.input_proj.to(memory_format=fmt)
    if fuse and channels_last and _fusable_body(fast.backbone[0].body):
        fast.backbone[0].body = FusedResNetBody(fast.backbone[0].body, prepack=prepack)
    if skip_empty_masks:
        for m in fast.modules():
            if type(m) is MultiheadAttention:
                _retype(m, MaskSkippingAttention)
    if fuse_ffn and hasattr(torch.ops.mkldnn, "_linear_pointwise"):
        for m in fast.modules():
            if type(m) is TransformerEncoderLayer:
                _retype(m, FusedFFNEncoderLayer)
            elif type(m) is TransformerDecoderLayer:
                _retype(m, FusedFFNDecoderLayer)
    return fast
