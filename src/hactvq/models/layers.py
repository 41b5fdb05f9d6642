"""Transformer building blocks shared by every model.

Design (DETR/ACT style, pre-norm):

* Positions are passed *separately* from the content and added to the queries and keys of every
  attention layer, never to the values. The authors' HACT code added a per-*batch-index* table
  to the content (``pe[:x.size(0)]`` on batch-first input), so no token had a position at all
  (https://github.com/SamsungLabs/hierarchical-act, position_encoding_v2.py); the tests check
  that our encoders are order-sensitive.
* Masks are boolean: ``key_padding_mask`` is ``(B, L)`` with True = ignore that key, and
  ``attn_mask`` is ``(L, L)`` with True = may not attend. PyTorch *adds* float masks, which is
  how the authors' ``np.tril`` "causal" mask turned into a +1 logit bias (§9.2).
* Pre-norm residual blocks with a final LayerNorm: stable at small batch sizes and learning
  rates without warm-up, which matters for the CPU profile.

Every block is built from its config (nanoGPT's ``Block(config)``): ``TransformerDims``, which
the ``policy`` and ``high`` params sections both are, plus the one count that differs per use.
"""

import math
from typing import Protocol

import torch
from torch import Tensor, nn

from hactvq.config import PolicyConfig


class TransformerDims(Protocol):
    """The widths every transformer block reads (``PolicyConfig``, ``HighConfig``)."""

    @property
    def d_model(self) -> int: ...
    @property
    def n_heads(self) -> int: ...
    @property
    def dim_feedforward(self) -> int: ...
    @property
    def dropout(self) -> float: ...


def sinusoidal_table(length: int, dim: int) -> Tensor:
    """The 1-D sine/cosine table of "Attention is all you need": ``(length, dim)``."""
    if dim % 2 != 0:
        raise ValueError(f"sinusoidal positions need an even dim, got {dim}")
    position = torch.arange(length, dtype=torch.float32).unsqueeze(1)  # (L, 1)
    div = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    table = torch.zeros(length, dim)  # (L, D)
    table[:, 0::2] = torch.sin(position * div)
    table[:, 1::2] = torch.cos(position * div)
    return table


def sine_position_2d(height: int, width: int, dim: int, temperature: float = 10000.0) -> Tensor:
    """DETR's 2-D sine embedding for a ``height x width`` feature map: ``(height*width, dim)``.

    The first half of the channels encodes the row, the second half the column, each with
    interleaved sin/cos over normalized coordinates in (0, 2*pi], row-major token order (the
    order of ``feature_map.flatten(2)``).
    """
    if dim % 4 != 0:
        raise ValueError(f"2-D sine positions need dim divisible by 4, got {dim}")
    n_feats = dim // 2
    eps, scale = 1e-6, 2 * math.pi
    y = torch.arange(1, height + 1, dtype=torch.float32) / (height + eps) * scale  # (H,)
    x = torch.arange(1, width + 1, dtype=torch.float32) / (width + eps) * scale  # (W,)
    i = torch.arange(n_feats, dtype=torch.float32)
    dim_t = temperature ** (2 * torch.div(i, 2, rounding_mode="floor") / n_feats)  # (F,)
    pos_y = y[:, None] / dim_t  # (H, F)
    pos_x = x[:, None] / dim_t  # (W, F)
    pos_y = torch.stack((pos_y[:, 0::2].sin(), pos_y[:, 1::2].cos()), dim=2).flatten(1)  # (H, F)
    pos_x = torch.stack((pos_x[:, 0::2].sin(), pos_x[:, 1::2].cos()), dim=2).flatten(1)  # (W, F)
    grid_y = pos_y[:, None, :].expand(height, width, n_feats)  # (H, W, F)
    grid_x = pos_x[None, :, :].expand(height, width, n_feats)  # (H, W, F)
    return torch.cat((grid_y, grid_x), dim=2).reshape(height * width, dim)  # (H*W, D)


def causal_mask(length: int, device: torch.device | None = None) -> Tensor:
    """Boolean ``(length, length)`` mask, True above the diagonal (= may not attend)."""
    return torch.triu(torch.ones(length, length, dtype=torch.bool, device=device), diagonal=1)


def _attention(cfg: TransformerDims) -> nn.MultiheadAttention:
    return nn.MultiheadAttention(cfg.d_model, cfg.n_heads, dropout=cfg.dropout, batch_first=True)


def _with_pos(x: Tensor, pos: Tensor | None) -> Tensor:
    return x if pos is None else x + pos


class FeedForward(nn.Module):
    def __init__(self, cfg: TransformerDims) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(cfg.d_model, cfg.dim_feedforward),
            nn.ReLU(),
            nn.Dropout(cfg.dropout),
            nn.Linear(cfg.dim_feedforward, cfg.d_model),
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x)


class EncoderLayer(nn.Module):
    """Pre-norm self-attention block; ``pos`` is added to queries and keys only."""

    def __init__(self, cfg: TransformerDims) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(cfg.d_model)
        self.self_attn = _attention(cfg)
        self.norm2 = nn.LayerNorm(cfg.d_model)
        self.ff = FeedForward(cfg)
        self.dropout = nn.Dropout(cfg.dropout)

    def forward(
        self,
        x: Tensor,
        pos: Tensor | None = None,
        key_padding_mask: Tensor | None = None,
        attn_mask: Tensor | None = None,
    ) -> Tensor:
        h = self.norm1(x)  # (B, L, D)
        qk = _with_pos(h, pos)  # (B, L, D)
        attn = self.self_attn(
            qk, qk, h, key_padding_mask=key_padding_mask, attn_mask=attn_mask, need_weights=False
        )[0]  # (B, L, D)
        x = x + self.dropout(attn)
        return x + self.dropout(self.ff(self.norm2(x)))  # (B, L, D)


class DecoderLayer(nn.Module):
    """Pre-norm self-attention, cross-attention to the memory, feed-forward."""

    def __init__(self, cfg: TransformerDims) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(cfg.d_model)
        self.self_attn = _attention(cfg)
        self.norm2 = nn.LayerNorm(cfg.d_model)
        self.cross_attn = _attention(cfg)
        self.norm3 = nn.LayerNorm(cfg.d_model)
        self.ff = FeedForward(cfg)
        self.dropout = nn.Dropout(cfg.dropout)

    def forward(
        self,
        x: Tensor,
        memory: Tensor,
        query_pos: Tensor | None = None,
        memory_pos: Tensor | None = None,
        self_attn_mask: Tensor | None = None,
        memory_key_padding_mask: Tensor | None = None,
    ) -> Tensor:
        h = self.norm1(x)  # (B, T, D)
        qk = _with_pos(h, query_pos)  # (B, T, D)
        x = x + self.dropout(
            self.self_attn(qk, qk, h, attn_mask=self_attn_mask, need_weights=False)[0]
        )
        h = self.norm2(x)  # (B, T, D)
        x = x + self.dropout(
            self.cross_attn(
                _with_pos(h, query_pos),
                _with_pos(memory, memory_pos),
                memory,
                key_padding_mask=memory_key_padding_mask,
                need_weights=False,
            )[0]
        )  # (B, T, D)
        return x + self.dropout(self.ff(self.norm3(x)))  # (B, T, D)


class TransformerEncoder(nn.Module):
    def __init__(self, cfg: TransformerDims, n_layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(EncoderLayer(cfg) for _ in range(n_layers))
        self.norm = nn.LayerNorm(cfg.d_model)  # pre-norm stacks need a final norm

    def forward(
        self,
        x: Tensor,
        pos: Tensor | None = None,
        key_padding_mask: Tensor | None = None,
        attn_mask: Tensor | None = None,
    ) -> Tensor:
        for layer in self.layers:
            x = layer(x, pos, key_padding_mask, attn_mask)  # (B, L, D)
        return self.norm(x)


class TransformerDecoder(nn.Module):
    def __init__(self, cfg: TransformerDims, n_layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(cfg) for _ in range(n_layers))
        self.norm = nn.LayerNorm(cfg.d_model)

    def forward(
        self,
        x: Tensor,
        memory: Tensor,
        query_pos: Tensor | None = None,
        memory_pos: Tensor | None = None,
        self_attn_mask: Tensor | None = None,
        memory_key_padding_mask: Tensor | None = None,
    ) -> Tensor:
        # Unlike ACT's `[0]` quirk (https://github.com/tonyzhaozh/act/issues/25), the head reads
        # the *last* layer.
        for layer in self.layers:
            x = layer(x, memory, query_pos, memory_pos, self_attn_mask, memory_key_padding_mask)
        return self.norm(x)  # (B, T, D)


class CLSEncoder(nn.Module):
    """A transformer over ``[CLS, tokens...]`` whose CLS output is projected to ``out_dim``.

    Used for the style encoder phi_z, the subgoal encoder phi_h and ACT's CVAE encoder. The
    CLS token has its own learned position; the caller gives the positions of the other tokens.
    """

    def __init__(self, cfg: TransformerDims, n_layers: int, out_dim: int) -> None:
        super().__init__()
        self.cls = nn.Parameter(torch.zeros(1, 1, cfg.d_model))
        self.cls_pos = nn.Parameter(torch.randn(1, 1, cfg.d_model) * 0.02)
        self.encoder = TransformerEncoder(cfg, n_layers)
        self.out = nn.Linear(cfg.d_model, out_dim)

    def forward(
        self, tokens: Tensor, pos: Tensor, key_padding_mask: Tensor | None = None
    ) -> Tensor:
        b = tokens.shape[0]
        x = torch.cat((self.cls.expand(b, -1, -1), tokens), dim=1)  # (B, 1+L, D)
        p = torch.cat((self.cls_pos.expand(b, -1, -1), pos.expand(b, -1, -1)), dim=1)  # (B,1+L,D)
        if key_padding_mask is not None:
            keep_cls = torch.zeros(b, 1, dtype=torch.bool, device=tokens.device)
            key_padding_mask = torch.cat((keep_cls, key_padding_mask), dim=1)  # (B, 1+L)
        x = self.encoder(x, p, key_padding_mask=key_padding_mask)  # (B, 1+L, D)
        return self.out(x[:, 0])  # (B, out_dim)


class ActionChunkTransformer(nn.Module):
    """ACT's encoder-decoder: encode the conditioning tokens, decode k learned action queries.

    The decoder input is zeros and the k learned query embeddings act as positions (DETR), so
    each query slot owns one step of the chunk.
    """

    def __init__(self, cfg: PolicyConfig, action_dim: int) -> None:
        super().__init__()
        self.encoder = TransformerEncoder(cfg, cfg.n_encoder_layers)
        self.decoder = TransformerDecoder(cfg, cfg.n_decoder_layers)
        self.query_pos = nn.Parameter(torch.randn(1, cfg.chunk_size, cfg.d_model) * 0.02)
        self.head = nn.Linear(cfg.d_model, action_dim)

    def forward(self, tokens: Tensor, pos: Tensor) -> Tensor:
        """``tokens``/``pos``: ``(B, L, D)`` conditioning; returns ``(B, k, action_dim)``."""
        b = tokens.shape[0]
        memory = self.encoder(tokens, pos)  # (B, L, D)
        query_pos = self.query_pos.expand(b, -1, -1)  # (B, k, D)
        x = torch.zeros_like(query_pos)  # (B, k, D)
        x = self.decoder(x, memory, query_pos=query_pos, memory_pos=pos)  # (B, k, D)
        return self.head(x)  # (B, k, A)
