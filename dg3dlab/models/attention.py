"""Pre-norm transformer blocks built on one small multi-head :class:`Attention` module.

``Attention`` holds only the attention math (separate q, k, v and output projections, then
``scaled_dot_product_attention``), so other models (the DiT, with its own adaLN blocks) can reuse
it. Nothing here knows a token's index: no positional embedding, so every block is
permutation-equivariant in its queries.

Shapes: B batch, Nq query tokens, Nk context tokens, C width, H heads, c = C/H per head.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class Attention(nn.Module):
    """Multi-head attention of queries (q_dim) onto keys/values (kv_dim); output has q_dim."""

    def __init__(self, q_dim: int, kv_dim: int, width: int, heads: int):
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by heads {heads}")
        self.heads = heads
        self.q_proj = nn.Linear(q_dim, width)
        self.k_proj = nn.Linear(kv_dim, width)
        self.v_proj = nn.Linear(kv_dim, width)
        self.out_proj = nn.Linear(width, q_dim)

    def _split(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape                                          # (B, N, C)
        return x.view(b, n, self.heads, -1).transpose(1, 2)        # (B, H, N, c)

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        q = self._split(self.q_proj(x))                            # (B, H, Nq, c)
        k = self._split(self.k_proj(context))                      # (B, H, Nk, c)
        v = self._split(self.v_proj(context))                      # (B, H, Nk, c)
        out = F.scaled_dot_product_attention(q, k, v)              # (B, H, Nq, c)
        out = out.transpose(1, 2).flatten(2)                       # (B, Nq, C)
        return self.out_proj(out)                                  # (B, Nq, q_dim)


class MLP(nn.Module):
    """Linear → GELU → Linear, hidden width mlp_ratio·width."""

    def __init__(self, width: int, mlp_ratio: int = 4):
        super().__init__()
        self.fc1 = nn.Linear(width, mlp_ratio * width)
        self.fc2 = nn.Linear(mlp_ratio * width, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = F.gelu(self.fc1(x))                                    # (B, N, 4C)
        return self.fc2(h)                                         # (B, N, C)


class SelfAttentionBlock(nn.Module):
    """x + Attn(LN(x)), then x + MLP(LN(x))."""

    def __init__(self, width: int, heads: int, mlp_ratio: int = 4):
        super().__init__()
        self.norm_attn = nn.LayerNorm(width)
        self.attn = Attention(width, width, width, heads)
        self.norm_mlp = nn.LayerNorm(width)
        self.mlp = MLP(width, mlp_ratio)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.norm_attn(x)                                      # (B, M, C)
        x = x + self.attn(h, h)                                    # (B, M, C)
        x = x + self.mlp(self.norm_mlp(x))                         # (B, M, C)
        return x                                                   # (B, M, C)


class CrossAttentionBlock(nn.Module):
    """Queries attend to a context: x + Attn(LN(x), LN(ctx)), then x + MLP(LN(x)).

    The residual runs on the queries only; the output has one row per query, in query order.
    """

    def __init__(self, width: int, heads: int, context_width: int | None = None,
                 mlp_ratio: int = 4):
        super().__init__()
        context_width = width if context_width is None else context_width
        self.norm_q = nn.LayerNorm(width)
        self.norm_context = nn.LayerNorm(context_width)
        self.attn = Attention(width, context_width, width, heads)
        self.norm_mlp = nn.LayerNorm(width)
        self.mlp = MLP(width, mlp_ratio)

    def forward(self, x: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        ctx = self.norm_context(context)                           # (B, Nk, Ck)
        x = x + self.attn(self.norm_q(x), ctx)                     # (B, Nq, C)
        x = x + self.mlp(self.norm_mlp(x))                         # (B, Nq, C)
        return x                                                   # (B, Nq, C)
