"""CTRL-C network: image + line segments -> zenith VP, vertical FoV, horizon, line classes.

Reference: ``models/ctrlc.py`` of jwlee-vcl/CTRL-C (Apache-2.0). Parameter names equal the
official state-dict keys, so official checkpoints load directly (see ``official.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .backbone import Backbone, Joiner
from .configs import ModelConfig, get_config
from .position import PositionEmbeddingSine
from .transformer import Transformer
from ..lines import structure_tensor  # (..., 3) -> (..., 6), official or paper order

HEAD_KEYS = ("zvp", "fovy", "hl", "vline_logits", "hline_logits")
# The decoder's tokens, in order: the three learned queries, then one token per line slot.
QUERY_NAMES = ("zenith", "fov", "horizon")
TOKEN_ORDER = QUERY_NAMES + ("lines...",)
NUM_QUERY_TOKENS = len(QUERY_NAMES)


@dataclass
class CTRLCOutput:
    """Network outputs (B = batch, N = line slots, L = decoder layers).

    Final (last decoder layer):
        zvp (B,3) unit zenith vanishing point; fovy (B,1) vertical FoV in radians (0, pi);
        hl (B,3) unit horizon line; vline_logits, hline_logits (B,N,1) line-class logits.
    layers: dict with the same keys stacked over EVERY decoder layer (zvp (L,B,3), fovy (L,B,1),
        hl (L,B,3), vline_logits / hline_logits (L,B,N,1)); ``layers[k][-1]`` is the final
        output. None when called with ``return_layers=False``.
    attention: None unless ``return_attention=True``; then per-head probabilities, layer first
        like ``layers``, with T = 3 + N decoder tokens in ``TOKEN_ORDER`` (the zenith, FoV and
        horizon queries, then the lines), h x w the feature-map size:
        ``enc_self`` (L_enc,B,heads,h,w,h,w) target (h,w) by source (h,w);
        ``dec_self`` (L_dec,B,heads,T,T) target by source; ``dec_cross`` (L_dec,B,heads,T,h,w).
        :meth:`official_attention` gives the official head-averaged, batch-first maps.
    """

    zvp: Tensor
    fovy: Tensor
    hl: Tensor
    vline_logits: Tensor
    hline_logits: Tensor
    layers: dict[str, Tensor] | None = None
    attention: dict[str, Tensor] | None = None

    def official_outputs(self, aux: bool = True) -> dict:
        """The official output dict: ``pred_zvp``, ``pred_fovy``, ``pred_hl``,
        ``pred_vline_logits``, ``pred_hline_logits`` and, if ``aux`` and layers are present,
        ``aux_outputs`` (a list over all but the last decoder layer)."""
        out = {f"pred_{k}": getattr(self, k) for k in HEAD_KEYS}
        if aux and self.layers is not None:
            n = self.layers["zvp"].shape[0]
            out["aux_outputs"] = [{f"pred_{k}": self.layers[k][i] for k in HEAD_KEYS} for i in range(n - 1)]
        return out

    def official_attention(self) -> dict[str, Tensor]:
        """Head-averaged attention with the official names and shapes: ``enc_attns``
        (B,L_enc,h,w,h,w), ``dec_self_attns`` (B,L_dec,T,T), ``dec_cross_attns`` (B,L_dec,T,h,w)."""
        if self.attention is None:
            raise ValueError("run the model with return_attention=True")
        return {name: self.attention[key].mean(2).transpose(0, 1)
                for name, key in (("enc_attns", "enc_self"), ("dec_self_attns", "dec_self"), ("dec_cross_attns", "dec_cross"))}


class CTRLC(nn.Module):
    """CTRL-C: ResNet + DETR transformer with 3 queries and line tokens.

    Args:
        config: a :class:`ModelConfig` or the name of one (``paper``, ``cpu-small``,
            ``official-tiny``).
        pretrained_backbone: optional local torchvision ResNet state-dict file.
    """

    def __init__(self, config: ModelConfig | str = "paper", pretrained_backbone: str | None = None):
        super().__init__()
        cfg = get_config(config) if isinstance(config, str) else config
        self.config = cfg
        self.num_queries = cfg.num_queries
        d = cfg.hidden_dim
        # Registration order follows the official module, so state_dict() keys come out in the
        # official order.
        self.transformer = Transformer(d, cfg.nheads, cfg.enc_layers, cfg.dec_layers,
                                       cfg.dim_feedforward, cfg.dropout, cfg.activation, cfg.pre_norm)
        self.zvp_embed = nn.Linear(d, 3)
        self.fovy_embed = nn.Linear(d, 1)
        self.hl_embed = nn.Linear(d, 3)
        self.vline_class_embed = nn.Linear(d, 1)
        self.hline_class_embed = nn.Linear(d, 1)
        self.input_proj = nn.Conv2d(cfg.num_channels, d, kernel_size=1)
        self.query_embed = nn.Embedding(cfg.num_queries, d)
        self.input_line_proj = nn.Linear(cfg.line_dim, d)
        position = PositionEmbeddingSine(d // 2, cfg.pos_temperature, cfg.pos_normalize,
                                         cfg.pos_scale if cfg.pos_normalize else None)
        backbone = Backbone(cfg.backbone, cfg.train_backbone, cfg.dilation, pretrained_backbone, cfg.backbone_layers)
        self.backbone = Joiner(backbone, position)
        if cfg.channels_last:
            self.backbone.to(memory_format=torch.channels_last)
            self.input_proj.to(memory_format=torch.channels_last)

    def line_tokens(self, lines: Tensor) -> Tensor:
        """lines (B,N,3) -> input of ``input_line_proj`` (B,N,6) or (B,N,3)."""
        if self.config.use_structure_tensor:
            return structure_tensor(lines, self.config.structure_tensor_order)
        return lines

    def forward(self, images: Tensor, lines: Tensor | None = None, line_mask: Tensor | None = None,
                image_mask: Tensor | None = None, return_attention: bool = False,
                return_layers: bool = True) -> CTRLCOutput:
        """
        Args:
            images: (B,3,H,W) ImageNet-normalised images.
            lines: (B,N,3) line equations in normalised image coordinates (N may be 0);
                None means no lines.
            line_mask: (B,N) bool or (B,N,1) float, nonzero = valid line; None = all valid.
                Padded entries must be finite (they are masked out as keys but, as in the
                official code, still produce logits that the loss ignores).
            image_mask: (B,H,W) bool, True on padded pixels; None = no padding.
            return_attention: also return per-head attention (explicit attention path; the
                default path uses ``scaled_dot_product_attention`` and computes no weights).
            return_layers: also return the outputs of every decoder layer.

        Returns:
            :class:`CTRLCOutput`.
        """
        b = images.shape[0]
        if lines is None:
            lines = images.new_zeros(b, 0, 3)
        n = lines.shape[1]
        if line_mask is None:
            pad = torch.zeros(b, n, dtype=torch.bool, device=images.device)
        else:
            if line_mask.dim() == 3:
                line_mask = line_mask.squeeze(-1)
            pad = ~line_mask.bool()

        if self.config.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        feats, fmask, pos = self.backbone(images, image_mask)
        tokens = self.input_line_proj(self.line_tokens(lines.to(self.input_line_proj.weight.dtype)))
        hs, _, attention = self.transformer(
            self.input_proj(feats), fmask, self.query_embed.weight, tokens, pad, pos,
            need_weights=return_attention, return_intermediate=return_layers)

        q = self.num_queries
        layers = {
            "zvp": F.normalize(self.zvp_embed(hs[:, :, 0]), p=2, dim=-1),  # (L,B,3)
            "fovy": self.fovy_embed(hs[:, :, 1]).sigmoid() * math.pi,  # (L,B,1) radians
            "hl": F.normalize(self.hl_embed(hs[:, :, 2]), p=2, dim=-1),  # (L,B,3)
            "vline_logits": self.vline_class_embed(hs[:, :, q:]),  # (L,B,N,1)
            "hline_logits": self.hline_class_embed(hs[:, :, q:]),
        }
        return CTRLCOutput(**{k: v[-1] for k, v in layers.items()},
                           layers=layers if return_layers else None, attention=attention)


def build_model(config: ModelConfig | str = "paper", pretrained_backbone: str | None = None) -> CTRLC:
    """Build a randomly initialised :class:`CTRLC` (no download ever happens)."""
    return CTRLC(config, pretrained_backbone)
