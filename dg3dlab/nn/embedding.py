"""Fourier (positional) embedding of 3D coordinates, as in NeRF / 3DShape2VecSet.

A coordinate x becomes [x, sin(π·2^0·x) … sin(π·2^(F-1)·x), cos(π·2^0·x) … cos(π·2^(F-1)·x)],
so a network can represent detail down to about half the finest period 2/2^(F-1) = 2^(2-F)
(0.0156 of the unit box at F = 8). Coordinates live in
roughly [-0.55, 0.55]; the lowest frequency π keeps sin(π·x) one-to-one there.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class FourierEmbedding(nn.Module):
    """(B, N, in_dim) → (B, N, out_dim) with out_dim = in_dim·(2F + include_input).

    Layout of the last axis: [raw input (in_dim)] + [sin (in_dim·F)] + [cos (in_dim·F)], where
    the sin/cos blocks are coordinate-major: index d·F + k holds frequency π·2^k of coordinate d.
    """

    def __init__(self, n_frequencies: int = 8, include_input: bool = True, in_dim: int = 3):
        super().__init__()
        self.n_frequencies = n_frequencies
        self.include_input = include_input
        self.in_dim = in_dim
        self.out_dim = in_dim * (2 * n_frequencies + int(include_input))
        frequencies = math.pi * 2.0 ** torch.arange(n_frequencies, dtype=torch.float32)  # (F,)
        self.register_buffer("frequencies", frequencies, persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(..., in_dim) coordinates → (..., out_dim) embedding (layout in the class docstring)."""
        angles = x[..., None] * self.frequencies.to(x.dtype)       # (B, N, D, F)
        angles = angles.flatten(-2)                                # (B, N, D·F)
        parts = [x] if self.include_input else []                  # (B, N, D)
        parts += [torch.sin(angles), torch.cos(angles)]            # 2 × (B, N, D·F)
        return torch.cat(parts, dim=-1)                            # (B, N, out_dim)
