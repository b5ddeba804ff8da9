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

from dg3dlab.models.embedding import FourierEmbedding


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

    def forward(self, x: torch.Tensor, context: torch.Tensor,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        """``mask`` (B, 1, Nq, Nk) bool, True where a query may attend (None: everywhere)."""
        q = self._split(self.q_proj(x))                            # (B, H, Nq, c)
        k = self._split(self.k_proj(context))                      # (B, H, Nk, c)
        v = self._split(self.v_proj(context))                      # (B, H, Nk, c)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)  # (B, H, Nq, c)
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

    def forward(self, x: torch.Tensor, context: torch.Tensor,
                mask: torch.Tensor | None = None) -> torch.Tensor:
        ctx = self.norm_context(context)                           # (B, Nk, Ck)
        x = x + self.attn(self.norm_q(x), ctx, mask)               # (B, Nq, C)
        x = x + self.mlp(self.norm_mlp(x))                         # (B, Nq, C)
        return x                                                   # (B, Nq, C)


@torch.no_grad()
def knn_mask(queries: torch.Tensor, points: torch.Tensor, k: int) -> torch.Tensor:
    """(B, Q, 3), (B, N, 3) → (B, 1, Q, N) bool: True at each query's k nearest points."""
    d = torch.cdist(queries.float(), points.float())                            # (B, Q, N)
    idx = d.topk(min(k, points.shape[1]), dim=-1, largest=False).indices        # (B, Q, k)
    mask = torch.zeros(d.shape, dtype=torch.bool, device=d.device)              # (B, Q, N)
    return mask.scatter_(-1, idx, True)[:, None]                                # (B, 1, Q, N)


class LocalCrossAttentionBlock(nn.Module):
    """Each query attends only to its k nearest tokens (by the tokens' anchor positions).

    x + LocalAttn(LN(x), LN(tokens)), then x + MLP(LN(x)). LocalAttn is ordinary multi-head
    attention masked to the k nearest anchors of each query. Each head also reports where its
    attention sits: the offset q − Σ_k w_k·a_k (anchors ride along as 3 extra value channels),
    Fourier-encoded and projected, is added to the output — so the SDF head knows the query's
    position relative to the tokens it reads. Computed densely over (Q, M) with a boolean mask
    through ``scaled_dot_product_attention``: at M ≤ 512 that is faster on a CPU than gathering
    (Q, k, C) neighbour tensors.
    """

    def __init__(self, width: int, heads: int, neighbours: int = 16, offset_frequencies: int = 6,
                 offset_scale: float = 10.0, mlp_ratio: int = 4):
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by heads {heads}")
        self.heads, self.neighbours, self.offset_scale = heads, neighbours, offset_scale
        self.norm_q = nn.LayerNorm(width)
        self.norm_context = nn.LayerNorm(width)
        self.q_proj = nn.Linear(width, width)
        self.k_proj = nn.Linear(width, width)
        self.v_proj = nn.Linear(width, width)
        self.offset_embed = FourierEmbedding(offset_frequencies)
        self.offset_proj = nn.Linear(heads * self.offset_embed.out_dim, width)
        self.out_proj = nn.Linear(width, width)
        self.norm_mlp = nn.LayerNorm(width)
        self.mlp = MLP(width, mlp_ratio)

    def neighbour_mask(self, query_xyz: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
        """(B, Q, 3), (B, M, 3) → (B, 1, Q, M) bool: True at each query's k nearest anchors."""
        return knn_mask(query_xyz, anchors, self.neighbours)

    def forward(self, x: torch.Tensor, query_xyz: torch.Tensor, tokens: torch.Tensor,
                anchors: torch.Tensor) -> torch.Tensor:
        b, q_count, width = x.shape                                             # (B, Q, C)
        h, m = self.heads, tokens.shape[1]
        ctx = self.norm_context(tokens)                                         # (B, M, C)
        query = self.q_proj(self.norm_q(x)).view(b, q_count, h, -1).transpose(1, 2)  # (B, H, Q, c)
        keys = self.k_proj(ctx).view(b, m, h, -1).transpose(1, 2)               # (B, H, M, c)
        values = self.v_proj(ctx).view(b, m, h, -1)                             # (B, M, H, c)
        mask = self.neighbour_mask(query_xyz, anchors)                          # (B, 1, Q, M)
        if values.dtype == torch.float32:
            carried = anchors[:, :, None].expand(-1, -1, h, -1)                 # (B, M, H, 3)
            values = torch.cat([values, carried], dim=-1).transpose(1, 2)       # (B, H, M, c+3)
            out = F.scaled_dot_product_attention(query, keys, values, attn_mask=mask)  # (B, H, Q, c+3)
            read, centre = out[..., :-3], out[..., -3:]                         # (B, H, Q, c), (B, H, Q, 3)
        else:
            # Under bf16 autocast an anchor carried as a value would lose ~2e-3 of position
            # (8-bit mantissa); the centre is computed again in fp32 instead.
            read = F.scaled_dot_product_attention(query, keys, values.transpose(1, 2),
                                                  attn_mask=mask)               # (B, H, Q, c)
            with torch.autocast(query.device.type, enabled=False):
                carried = anchors.float()[:, None].expand(-1, h, -1, -1)        # (B, H, M, 3)
                centre = F.scaled_dot_product_attention(query.float(), keys.float(), carried,
                                                        attn_mask=mask)         # (B, H, Q, 3)
        read = read.transpose(1, 2).reshape(b, q_count, width)                  # (B, Q, C)
        offset = (query_xyz[:, None].float() - centre.float()) * self.offset_scale  # (B, H, Q, 3)
        offset = self.offset_embed(offset).transpose(1, 2).flatten(2)           # (B, Q, H·E)
        x = x + self.out_proj(read) + self.offset_proj(offset)                  # (B, Q, C)
        x = x + self.mlp(self.norm_mlp(x))                                      # (B, Q, C)
        return x                                                                # (B, Q, C)
