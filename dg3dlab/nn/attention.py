"""Pre-norm transformer blocks built on one small multi-head :class:`Attention` module.

``Attention`` holds only the attention math (separate q, k, v and output projections, then
``scaled_dot_product_attention``), so other models (the DiT, with its own adaLN blocks) can reuse
it. Nothing here knows a token's index: no positional embedding, so every block is
permutation-equivariant in its queries.

Shapes: B batch, Nq query tokens, Nk context tokens, C width, H heads, c = C/H per head.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from dg3dlab.nn.embedding import FourierEmbedding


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
        """(B, N, width) → (B, N, width)."""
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
        """Tokens (B, M, width) → (B, M, width), each attending to all of them."""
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
        """Queries (B, Nq, width) attend to ``context`` (B, Nk, context_width) → (B, Nq, width);
        ``mask`` (B, 1, Nq, Nk) bool, True where a query may attend (None: everywhere)."""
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


@torch.no_grad()
def knn_index(queries: torch.Tensor, points: torch.Tensor, k: int) -> torch.Tensor:
    """(B, Q, 3), (B, N, 3) → (B, Q, k) long: each query's k nearest points, in no set order.

    On a CPU a k-d tree per batch item (pykdtree: 2.8× faster than ``cdist`` + ``topk`` at
    Q = 16 384, N = 256, k = 16 on 2 cores); elsewhere the brute-force torch version, which
    stays on the device.
    """
    k = min(k, points.shape[1])
    if queries.device.type != "cpu":
        d = torch.cdist(queries.float(), points.float())                        # (B, Q, N)
        return d.topk(k, dim=-1, largest=False).indices                         # (B, Q, k)
    from dg3dlab.geometry.neighbours import nearest_index

    q = queries.detach().float().numpy()
    p = points.detach().float().numpy()
    index = np.empty(q.shape[:2] + (k,), dtype=np.int64)                        # (B, Q, k)
    for b in range(len(q)):
        index[b] = nearest_index(p[b], q[b], k).reshape(len(q[b]), k)
    return torch.from_numpy(index)                                              # (B, Q, k)


class LocalCrossAttentionBlock(nn.Module):
    """Each query attends only to its k nearest tokens (by the tokens' anchor positions).

    x + LocalAttn(LN(x), LN(tokens)), then x + MLP(LN(x)). LocalAttn is multi-head attention
    restricted to the k nearest anchors of each query. Each head also reports where its
    attention sits: the offset q − Σ_k w_k·a_k, Fourier-encoded and projected, is added to the
    output — so the SDF head knows the query's position relative to the tokens it reads.

    How it is computed (:meth:`attend`): the (Q, M) logits by one dense matmul, then only the k
    neighbours' logits are gathered and soft-maxed, and the k weights are scattered back into a
    (Q, M) matrix for a second dense matmul with the values — the anchors ride along as 3 more
    value channels, so the same matmul gives the attention centres; when decoding one shape, M
    shrinks to the tokens some query of the chunk reads. On a CPU at M ≤ 512 that beats both the
    boolean-mask ``scaled_dot_product_attention`` (:meth:`attend_masked`, the plain reading kept
    as the reference: it soft-maxes all M columns and checks the mask for empty rows; 2.2× slower
    on a 64³ grid) and gathering (Q, k, C) neighbour tensors (memory-bound). Both give the same
    numbers (tested).

    ``window=True`` also weighs neighbour i by (1 − d_i² / r²), d_i its anchor's distance and r
    the distance to the (k+1)-th nearest anchor: a token leaves a query's k nearest with weight
    0, so the decoded field is continuous. Without it the field jumps wherever that set changes
    (at the shipped classroom VAE's surfaces by 6e-4 on average, 11× what a 2e-4 step changes it
    elsewhere).
    """

    def __init__(self, width: int, heads: int, neighbours: int = 16, offset_frequencies: int = 6,
                 offset_scale: float = 10.0, mlp_ratio: int = 4, window: bool = False):
        super().__init__()
        if width % heads:
            raise ValueError(f"width {width} is not divisible by heads {heads}")
        self.heads, self.neighbours, self.offset_scale = heads, neighbours, offset_scale
        self.window = window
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
        self.masked_reference = False   # True: compute with attend_masked (teaching, tests)

    def neighbour_mask(self, query_xyz: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
        """(B, Q, 3), (B, M, 3) → (B, 1, Q, M) bool: True at each query's k nearest anchors."""
        return knn_mask(query_xyz, anchors, self.neighbours)

    @property
    def lookup(self) -> int:
        """How many nearest anchors a query needs: k, and the (k+1)-th for the window."""
        return self.neighbours + 1 if self.window else self.neighbours

    def windowed(self, near: torch.Tensor, query_xyz: torch.Tensor, anchors: torch.Tensor
                 ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``near`` (B, Q, L) of :attr:`lookup` nearest anchors → the k nearest (B, Q, k) and the
        window's log-weights log(1 − d²/r²) (B, Q, k) fp32; None: no window (or M ≤ k)."""
        k = self.neighbours
        if not self.window or near.shape[-1] <= k:
            return near, None
        items = torch.arange(near.shape[0], device=near.device)[:, None, None]
        position = anchors.float()[items, near]                                 # (B, Q, L, 3)
        d2 = (query_xyz.float()[:, :, None] - position).square().sum(-1)        # (B, Q, L)
        d2, order = d2.sort(-1)
        r2 = d2[..., k:k + 1].clamp_min(1e-12)                                  # (B, Q, 1)
        log_window = (1 - d2[..., :k] / r2).clamp_min(1e-6).log()              # (B, Q, k)
        return near.gather(-1, order[..., :k]), log_window

    def attend(self, query: torch.Tensor, keys: torch.Tensor, values: torch.Tensor,
               query_xyz: torch.Tensor, anchors: torch.Tensor,
               near: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Heads' reads (B, H, Q, c) and attention centres Σ_k w_k·a_k (B, H, Q, 3), fp32.

        query (B, H, Q, c), keys/values (B, H, M, c), query_xyz (B, Q, 3), anchors (B, M, 3);
        ``near`` (B, Q, :attr:`lookup`), each query's nearest anchors, is found here when not given.
        """
        b, h, _, c = query.shape
        if near is None:
            near = knn_index(query_xyz, anchors, self.lookup)                   # (B, Q, k or k+1)
        near, log_window = self.windowed(near.to(query.device), query_xyz, anchors)  # (B, Q, k)
        if b == 1 and not torch.is_grad_enabled():
            # Decoding a grid: a chunk of nearby queries reads only some of the M tokens
            # (~100 of 256 for a 64³ slab); the dense matmuls need only those columns.
            # (a count per token: 3× cheaper than torch.unique's sort of all Q·k indices)
            read_by = torch.bincount(near.view(-1), minlength=anchors.shape[1]) > 0  # (M,)
            used = read_by.nonzero().view(-1)                                   # (U,)
            near = (read_by.cumsum(0) - 1)[near]                                # (1, Q, k) into used
            keys, values, anchors = keys[:, :, used], values[:, :, used], anchors[:, used]
        logits = query @ (keys * c ** -0.5).transpose(-1, -2)                   # (B, H, Q, M)
        columns = near[:, None].expand(-1, h, -1, -1)                           # (B, H, Q, k)
        picked = logits.gather(-1, columns).float()                             # (B, H, Q, k)
        if log_window is not None:
            picked = picked + log_window[:, None]                               # (B, H, Q, k)
        weights = picked.softmax(-1)                                            # (B, H, Q, k)
        if torch.is_grad_enabled() or logits.dtype != torch.float32:
            sparse = logits.new_zeros(logits.shape, dtype=torch.float32)        # (B, H, Q, M)
        else:   # reuse the logits' memory: a fresh (H, Q, M) buffer costs page faults
            sparse = logits.zero_()                                             # (B, H, Q, M)
        sparse = sparse.scatter_(-1, columns, weights)                          # (B, H, Q, M)
        with torch.autocast(query.device.type, enabled=False):
            # The anchors ride along as 3 more value channels: one matmul reads both, in fp32
            # also under bf16 autocast (bf16 weights and centres, ~2e-3 off — 1 rad at the top
            # offset frequency — made a bf16 block's output error 4.4× larger: tested).
            carried = torch.cat([values.float(),
                                 anchors.float()[:, None].expand(-1, h, -1, -1)], -1)  # (B, H, M, c+3)
            read = sparse @ carried                                             # (B, H, Q, c+3)
        return read[..., :c], read[..., c:]

    def attend_masked(self, query: torch.Tensor, keys: torch.Tensor, values: torch.Tensor,
                      query_xyz: torch.Tensor, anchors: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor]:
        """The same as :meth:`attend`, read literally: SDPA over all M tokens with a k-NN mask."""
        h = query.shape[1]
        near, log_window = self.windowed(knn_index(query_xyz, anchors, self.lookup),
                                         query_xyz, anchors)
        if log_window is None:
            mask = self.neighbour_mask(query_xyz, anchors)                      # (B, 1, Q, M)
            read_mask = mask
        else:   # an additive mask: the window's log-weights at the k nearest, −inf elsewhere
            shape = (query.shape[0], 1, query.shape[2], anchors.shape[1])
            mask = torch.full(shape, float("-inf"), device=query.device)        # (B, 1, Q, M)
            mask = mask.scatter_(-1, near[:, None], log_window[:, None])        # (B, 1, Q, M)
            read_mask = mask.to(query.dtype)
        read = F.scaled_dot_product_attention(query, keys, values, attn_mask=read_mask)  # (B, H, Q, c)
        with torch.autocast(query.device.type, enabled=False):
            # anchors as 3 extra value channels, in fp32 (bf16 would lose ~2e-3 of position)
            carried = anchors.float()[:, None].expand(-1, h, -1, -1)            # (B, H, M, 3)
            centre = F.scaled_dot_product_attention(query.float(), keys.float(), carried,
                                                    attn_mask=mask)             # (B, H, Q, 3)
        return read, centre

    def forward(self, x: torch.Tensor, query_xyz: torch.Tensor, tokens: torch.Tensor,
                anchors: torch.Tensor, near: torch.Tensor | None = None) -> torch.Tensor:
        """x (B, Q, C) at positions query_xyz (B, Q, 3); tokens (B, M, C) at anchors (B, M, 3);
        optional precomputed neighbours ``near`` (B, Q, :attr:`lookup`) (see :meth:`attend`)."""
        b, q_count, width = x.shape                                             # (B, Q, C)
        h, m = self.heads, tokens.shape[1]
        ctx = self.norm_context(tokens)                                         # (B, M, C)
        query = self.q_proj(self.norm_q(x)).view(b, q_count, h, -1).transpose(1, 2)  # (B, H, Q, c)
        keys = self.k_proj(ctx).view(b, m, h, -1).transpose(1, 2)               # (B, H, M, c)
        values = self.v_proj(ctx).view(b, m, h, -1).transpose(1, 2)             # (B, H, M, c)
        if self.masked_reference:
            read, centre = self.attend_masked(query, keys, values, query_xyz, anchors)
        else:
            read, centre = self.attend(query, keys, values, query_xyz, anchors, near)  # (B, H, Q, c), (B, H, Q, 3)
        read = read.transpose(1, 2).reshape(b, q_count, width)                  # (B, Q, C)
        centre = centre.transpose(1, 2)                                         # (B, Q, H, 3)
        # embedded in (Q, H) order: the (Q, H·E) features need no transposed copy (2× faster)
        offset = (query_xyz[:, :, None].float() - centre) * self.offset_scale   # (B, Q, H, 3)
        offset = self.offset_embed(offset).flatten(2)                           # (B, Q, H·E)
        x = x + self.out_proj(read) + self.offset_proj(offset)                  # (B, Q, C)
        x = x + self.mlp(self.norm_mlp(x))                                      # (B, Q, C)
        return x                                                                # (B, Q, C)
