"""CTRL-C transformer: DETR encoder-decoder with attention capture.

Reference: ``models/transformer.py`` and ``models/multi_head_attention.py`` of
jwlee-vcl/CTRL-C (Apache-2.0, itself DETR's). Differences from DETR that the official code has
and that are reproduced here:

* the decoder input is the 3 learned queries (positional part, zero content) followed by the
  projected line tokens (content part, zero positional embedding); padded lines are
  key-padding-masked in decoder self-attention;
* every decoder layer output goes through the final decoder LayerNorm (``return_intermediate``).

Internally tensors are batch-first ``(B, L, E)``; the math equals the official sequence-first code.
Attention capture is opt-in: with ``need_weights=False`` the attention runs through
``F.scaled_dot_product_attention`` (fused kernels); with ``need_weights=True`` the weights are
computed explicitly (as the official code: ``q`` scaled by ``head_dim**-0.5`` before ``q k^T``)
and returned PER HEAD.
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class MultiheadAttention(nn.Module):
    """Multi-head attention with the parameter names of ``torch.nn.MultiheadAttention``.

    Parameters: ``in_proj_weight`` (3E,E) stacking W_q, W_k, W_v; ``in_proj_bias`` (3E,);
    ``out_proj`` Linear(E,E).
    """

    def __init__(self, embed_dim: int, num_heads: int, dropout: float = 0.0):
        super().__init__()
        if embed_dim % num_heads:
            raise ValueError("embed_dim must be divisible by num_heads")
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.head_dim = embed_dim // num_heads
        self.dropout = dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * embed_dim, embed_dim))
        self.in_proj_bias = nn.Parameter(torch.empty(3 * embed_dim))
        self.out_proj = nn.Linear(embed_dim, embed_dim)
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.in_proj_bias)
        nn.init.zeros_(self.out_proj.bias)

    def _heads(self, x: Tensor) -> Tensor:
        """(B,L,E) -> (B,heads,L,head_dim)."""
        b, n, _ = x.shape
        return x.view(b, n, self.num_heads, self.head_dim).transpose(1, 2)

    def _attend(self, q: Tensor, k: Tensor, v: Tensor, mask: Tensor | None, dropout_p: float) -> Tensor:
        """softmax(q k^T / sqrt(d)) v without the weights: q (B,h,Lq,d), k and v (B,h,Lk,d),
        mask (B,1,1,Lk) True = attend, or None -> (B,h,Lq,d)."""
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=dropout_p)

    def forward(self, query: Tensor, key: Tensor, value: Tensor,
                key_padding_mask: Tensor | None = None,
                need_weights: bool = False) -> tuple[Tensor, Tensor | None]:
        """query (B,Lq,E), key and value (B,Lk,E), key_padding_mask (B,Lk) bool True = ignore.

        Returns the output (B,Lq,E) and, with ``need_weights``, the per-head attention
        probabilities (B,heads,Lq,Lk), else None. A query row whose keys are all masked gives
        NaN (as in the official code); CTRL-C never builds such a row (see ``Transformer``).
        """
        e = self.embed_dim
        w, bias = self.in_proj_weight, self.in_proj_bias
        if query is key:  # self-attention with shared q/k input: one fused projection
            q, k = F.linear(query, w[: 2 * e], bias[: 2 * e]).chunk(2, dim=-1)
        else:
            q = F.linear(query, w[:e], bias[:e])
            k = F.linear(key, w[e: 2 * e], bias[e: 2 * e])
        v = F.linear(value, w[2 * e:], bias[2 * e:])
        q, k, v = self._heads(q), self._heads(k), self._heads(v)
        p = self.dropout if self.training else 0.0

        if need_weights:
            attn = torch.matmul(q * self.head_dim ** -0.5, k.transpose(-2, -1))  # (B,h,Lq,Lk)
            if key_padding_mask is not None:
                attn = attn.masked_fill(key_padding_mask[:, None, None, :], float("-inf"))
            attn = attn.softmax(dim=-1)
            out = torch.matmul(F.dropout(attn, p=p, training=self.training), v)
        else:
            attn = None
            mask = None if key_padding_mask is None else ~key_padding_mask[:, None, None, :]
            out = self._attend(q, k, v, mask, p)
        b, _, lq, _ = out.shape
        out = out.transpose(1, 2).reshape(b, lq, e)
        return self.out_proj(out), attn


def _activation(name: str):
    return {"relu": F.relu, "gelu": F.gelu}[name]


def _with_pos(x: Tensor, pos: Tensor | None) -> Tensor:
    return x if pos is None else x + pos


class TransformerEncoderLayer(nn.Module):
    """Self-attention + feed-forward, post-norm (official default) or pre-norm."""

    def __init__(self, d_model: int, nhead: int, dim_feedforward: int = 2048, dropout: float = 0.1,
                 activation: str = "relu", normalize_before: bool = False):
        super().__init__()
        self.self_attn = MultiheadAttention(d_model, nhead, dropout=dropout)
        self.linear1 = nn.Linear(d_model, dim_feedforward)
        self.dropout = nn.Dropout(dropout)
        self.linear2 = nn.Linear(dim_feedforward, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)
        self.activation = _activation(activation)
        self.normalize_before = normalize_before

    def _ffn(self, x: Tensor) -> Tensor:
        return self.linear2(self.dropout(self.activation(self.linear1(x))))

    def forward(self, src: Tensor, pos: Tensor | None = None, key_padding_mask: Tensor | None = None,
                need_weights: bool = False) -> tuple[Tensor, Tensor | None]:
        """src, pos (B,S,E), key_padding_mask (B,S) -> (B,S,E), attention (B,heads,S,S) or None."""
        if self.normalize_before:
            x = self.norm1(src)
            qk = _with_pos(x, pos)
            x, attn = self.self_attn(qk, qk, x, key_padding_mask, need_weights)
            src = src + self.dropout1(x)
            src = src + self.dropout2(self._ffn(self.norm2(src)))
            return src, attn
        qk = _with_pos(src, pos)
        x, attn = self.self_attn(qk, qk, src, key_padding_mask, need_weights)
        src = self.norm1(src + self.dropout1(x))
        src = self.norm2(src + self.dropout2(self._ffn(src)))
        return src, attn


class TransformerDecoderLayer(nn.Module):
    """Self-attention over queries+lines, cross-attention to the image memory, feed-forward."""

    def __init__(self, d_model: int, nhead: int, dim_feedforward: int = 2048, dropout: float = 0.1,
                 activation: str = "relu", normalize_before: bool = False):
        super().__init__()
        self.self_attn = MultiheadAttention(d_model, nhead, dropout=dropout)
        self.multihead_attn = MultiheadAttention(d_model, nhead, dropout=dropout)
        self.linear1 = nn.Linear(d_model, dim_feedforward)
        self.dropout = nn.Dropout(dropout)
        self.linear2 = nn.Linear(dim_feedforward, d_model)
        self.norm1 = nn.LayerNorm(d_model)
        self.norm2 = nn.LayerNorm(d_model)
        self.norm3 = nn.LayerNorm(d_model)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)
        self.dropout3 = nn.Dropout(dropout)
        self.activation = _activation(activation)
        self.normalize_before = normalize_before

    def _ffn(self, x: Tensor) -> Tensor:
        return self.linear2(self.dropout(self.activation(self.linear1(x))))

    def forward(self, tgt: Tensor, memory: Tensor, pos: Tensor | None = None,
                query_pos: Tensor | None = None, tgt_key_padding_mask: Tensor | None = None,
                memory_key_padding_mask: Tensor | None = None, need_weights: bool = False,
                ) -> tuple[Tensor, Tensor | None, Tensor | None]:
        """tgt, query_pos (B,T,E); memory, pos (B,S,E); masks (B,T) / (B,S) True = ignore.

        Returns tgt (B,T,E), self-attention (B,heads,T,T) and cross-attention (B,heads,T,S)
        (None unless ``need_weights``)."""
        key = _with_pos(memory, pos)
        if self.normalize_before:
            x = self.norm1(tgt)
            qk = _with_pos(x, query_pos)
            x, sa = self.self_attn(qk, qk, x, tgt_key_padding_mask, need_weights)
            tgt = tgt + self.dropout1(x)
            x = self.norm2(tgt)
            x, ca = self.multihead_attn(_with_pos(x, query_pos), key, memory,
                                        memory_key_padding_mask, need_weights)
            tgt = tgt + self.dropout2(x)
            tgt = tgt + self.dropout3(self._ffn(self.norm3(tgt)))
            return tgt, sa, ca
        qk = _with_pos(tgt, query_pos)
        x, sa = self.self_attn(qk, qk, tgt, tgt_key_padding_mask, need_weights)
        tgt = self.norm1(tgt + self.dropout1(x))
        x, ca = self.multihead_attn(_with_pos(tgt, query_pos), key, memory,
                                    memory_key_padding_mask, need_weights)
        tgt = self.norm2(tgt + self.dropout2(x))
        tgt = self.norm3(tgt + self.dropout3(self._ffn(tgt)))
        return tgt, sa, ca


class TransformerEncoder(nn.Module):
    """A stack of encoder layers (+ a final LayerNorm only for pre-norm, as official)."""

    def __init__(self, layer: TransformerEncoderLayer, num_layers: int, norm: nn.Module | None = None):
        super().__init__()
        self.layers = nn.ModuleList(copy.deepcopy(layer) for _ in range(num_layers))
        self.num_layers = num_layers
        self.norm = norm

    def forward(self, src: Tensor, pos: Tensor | None = None, key_padding_mask: Tensor | None = None,
                need_weights: bool = False) -> tuple[Tensor, list[Tensor]]:
        """src, pos (B,S,E) -> memory (B,S,E), per-layer attention list of (B,heads,S,S) (empty
        unless ``need_weights``)."""
        attns = []
        for layer in self.layers:
            src, a = layer(src, pos, key_padding_mask, need_weights)
            if need_weights:
                attns.append(a)
        if self.norm is not None:
            src = self.norm(src)
        return src, attns


class TransformerDecoder(nn.Module):
    """A stack of decoder layers whose outputs all pass through the final LayerNorm ``norm``."""

    def __init__(self, layer: TransformerDecoderLayer, num_layers: int, norm: nn.Module):
        super().__init__()
        self.layers = nn.ModuleList(copy.deepcopy(layer) for _ in range(num_layers))
        self.num_layers = num_layers
        self.norm = norm

    def forward(self, tgt: Tensor, memory: Tensor, pos: Tensor | None = None,
                query_pos: Tensor | None = None, tgt_key_padding_mask: Tensor | None = None,
                memory_key_padding_mask: Tensor | None = None, need_weights: bool = False,
                return_intermediate: bool = True) -> tuple[Tensor, list[Tensor], list[Tensor]]:
        """Returns hs (L,B,T,E) with L = num_layers if ``return_intermediate`` else 1 (last
        layer only), and per-layer self / cross attention lists (empty unless ``need_weights``)."""
        hs, self_attns, cross_attns = [], [], []
        for i, layer in enumerate(self.layers):
            tgt, sa, ca = layer(tgt, memory, pos, query_pos, tgt_key_padding_mask,
                                memory_key_padding_mask, need_weights)
            if return_intermediate or i == self.num_layers - 1:
                hs.append(self.norm(tgt))
            if need_weights:
                self_attns.append(sa)
                cross_attns.append(ca)
        return torch.stack(hs), self_attns, cross_attns


class Transformer(nn.Module):
    """Encoder over image tokens, decoder over [3 queries ; line tokens].

    Args mirror the official ``Transformer`` (``return_intermediate_dec`` is always True there
    and is chosen per call here).
    """

    def __init__(self, d_model: int = 256, nhead: int = 8, num_encoder_layers: int = 6,
                 num_decoder_layers: int = 6, dim_feedforward: int = 2048, dropout: float = 0.1,
                 activation: str = "relu", normalize_before: bool = False):
        super().__init__()
        enc = TransformerEncoderLayer(d_model, nhead, dim_feedforward, dropout, activation, normalize_before)
        self.encoder = TransformerEncoder(enc, num_encoder_layers,
                                          nn.LayerNorm(d_model) if normalize_before else None)
        dec = TransformerDecoderLayer(d_model, nhead, dim_feedforward, dropout, activation, normalize_before)
        self.decoder = TransformerDecoder(dec, num_decoder_layers, nn.LayerNorm(d_model))
        self.d_model = d_model
        self.nhead = nhead
        for p in self.parameters():  # official init: xavier on every matrix
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)

    def forward(self, src: Tensor, mask: Tensor | None, query_embed: Tensor, tgt: Tensor,
                tgt_key_padding_mask: Tensor, pos_embed: Tensor, need_weights: bool = False,
                return_intermediate: bool = True) -> tuple[Tensor, Tensor, dict[str, Tensor] | None]:
        """
        Args:
            src: projected image features (B,E,h,w).
            mask: image padding mask (B,h,w) bool True = padded, or None (no padding).
            query_embed: learned queries (Q,E), used as positional part of the first Q tokens.
            tgt: projected line tokens (B,N,E) (N may be 0), used as content, no positional part.
            tgt_key_padding_mask: (B,N) bool True = padded line.
            pos_embed: image position embedding (B,E,h,w).

        Returns:
            hs (L,B,Q+N,E) normalised decoder outputs (L = decoder layers, or 1 if not
            ``return_intermediate``), memory (B,E,h,w), and with ``need_weights`` a dict of
            per-head attention, layer first like ``hs``: ``enc_self`` (L_enc,B,heads,h,w,h,w),
            ``dec_self`` (L_dec,B,heads,Q+N,Q+N), ``dec_cross`` (L_dec,B,heads,Q+N,h,w); else None.
        """
        b, c, h, w = src.shape
        nq = query_embed.shape[0]
        src = src.flatten(2).transpose(1, 2)  # (B,hw,E)
        pos = pos_embed.flatten(2).transpose(1, 2)
        mem_mask = None if mask is None else mask.flatten(1)

        query = query_embed.unsqueeze(0).expand(b, -1, -1)
        query_pos = torch.cat([query, torch.zeros_like(tgt)], dim=1)  # (B,Q+N,E)
        tgt = torch.cat([torch.zeros_like(query), tgt], dim=1)
        # Queries are never masked, so no self-attention row is fully masked (no NaN even with
        # zero valid lines).
        tgt_mask = torch.cat([torch.zeros(b, nq, dtype=torch.bool, device=tgt.device),
                              tgt_key_padding_mask.to(torch.bool)], dim=1)

        memory, enc_attns = self.encoder(src, pos, mem_mask, need_weights)
        hs, self_attns, cross_attns = self.decoder(tgt, memory, pos, query_pos, tgt_mask, mem_mask,
                                                   need_weights, return_intermediate)
        memory = memory.transpose(1, 2).reshape(b, c, h, w)
        if not need_weights:
            return hs, memory, None
        t = tgt.shape[1]
        nh = self.nhead
        if enc_attns:
            enc = torch.stack(enc_attns).reshape(len(enc_attns), b, nh, h, w, h, w)
        else:
            enc = src.new_zeros(0, b, nh, h, w, h, w)
        attention = {  # layer first, as hs and the per-layer outputs
            "enc_self": enc,
            "dec_self": torch.stack(self_attns),  # (L,B,heads,T,T)
            "dec_cross": torch.stack(cross_attns).reshape(len(cross_attns), b, nh, t, h, w),
        }
        return hs, memory, attention
