"""Sine position embedding of the image feature map (as DETR / official CTRL-C).

Reference: ``models/position_encoding.py`` of jwlee-vcl/CTRL-C (Apache-2.0, itself DETR's).
The arithmetic is reproduced operation for operation so that float32 results are identical.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn


class PositionEmbeddingSine(nn.Module):
    """2-D sine/cosine embedding; the first half of the channels encode y, the second half x.

    Args:
        num_pos_feats: channels per axis (``hidden_dim // 2``).
        temperature: frequency base.
        normalize: divide the cumulative coordinates by their last value and multiply by
            ``scale`` (official CTRL-C builds it with ``normalize=True``).
        scale: range of normalised coordinates (default 2*pi); only valid with ``normalize``.
    """

    def __init__(self, num_pos_feats: int = 64, temperature: float = 10000.0,
                 normalize: bool = False, scale: float | None = None):
        super().__init__()
        if scale is not None and not normalize:
            raise ValueError("normalize should be True if scale is passed")
        self.num_pos_feats = num_pos_feats
        self.temperature = temperature
        self.normalize = normalize
        self.scale = 2 * math.pi if scale is None else scale

    def forward(self, mask: Tensor) -> Tensor:
        """mask (B,h,w) bool, True on padded cells -> embedding (B, 2*num_pos_feats, h, w) float32."""
        not_mask = ~mask
        # 1-based cumulative coordinates over valid cells.
        y_embed = not_mask.cumsum(1, dtype=torch.float32)
        x_embed = not_mask.cumsum(2, dtype=torch.float32)
        if self.normalize:
            eps = 1e-6
            y_embed = y_embed / (y_embed[:, -1:, :] + eps) * self.scale
            x_embed = x_embed / (x_embed[:, :, -1:] + eps) * self.scale

        dim_t = torch.arange(self.num_pos_feats, dtype=torch.float32, device=mask.device)
        dim_t = self.temperature ** (2 * (dim_t // 2) / self.num_pos_feats)

        pos_x = x_embed[:, :, :, None] / dim_t  # (B,h,w,F)
        pos_y = y_embed[:, :, :, None] / dim_t
        # Interleave sin on even and cos on odd frequencies.
        pos_x = torch.stack((pos_x[:, :, :, 0::2].sin(), pos_x[:, :, :, 1::2].cos()), dim=4).flatten(3)
        pos_y = torch.stack((pos_y[:, :, :, 0::2].sin(), pos_y[:, :, :, 1::2].cos()), dim=4).flatten(3)
        return torch.cat((pos_y, pos_x), dim=3).permute(0, 3, 1, 2)
