"""The velocity network: a DiT over latent tokens with adaLN modulation (paper §3.2, supplement).

Read top to bottom:

1. **Time.** t ∈ [0, 1] → ``time_dim`` sinusoidal features of T·t (T = the noise schedule's
   ``n_levels``, 1000, so t = k / T gives DDPM level k's features) → MLP → a width-W vector c.
2. **Tokens.** z_t (B, M, C) → Linear → (B, M, W), C the state's channels
   (:attr:`DiTConfig.state_channels`). No positional embedding by default (as the release):
   token i's identity is its index, which is what token matching makes meaningful.
3. **Blocks.** Each block modulates three sub-layers with (shift, scale, gate) from an MLP of c
   (adaLN, DiT): self-attention over tokens, cross-attention to the condition tokens, GELU FFN.
   All gates and the final layer start at zero, so an untrained model predicts v = 0 and the
   sampler returns its starting point — the coarse latent for the data-dependent path.
4. **Out.** adaLN (shift, scale) → Linear → v (B, M, C).

Per-token condition (optional, ``token_features``): the image features where token i's anchor
point projects into the prompt image (pixel-aligned, our addition for small data) and/or a Fourier
embedding of that anchor (anchor features, for the noise-start rows) — see
:mod:`dg3dlab.refiner.model` — projected by one linear layer and added to the token input.

The ``diffusion`` objective (:mod:`dg3dlab.refiner.objectives`) uses the same network unchanged and
reads its output as the predicted noise ε̂ instead of a velocity (time input k / T for DDPM level k).

Conditions (``context``): image-prompt tokens (B, P, D_img) and/or the coarse latent tokens
(B, M, C) for the noise → fine ablation; each has its own projection to W, then they are
concatenated along the token axis. A missing or dropped condition is a zero tensor (the release's
unconditional input for classifier-free guidance).
"""

from __future__ import annotations

import math
from dataclasses import replace

import torch
import torch.nn.functional as F
from torch import nn

from dg3dlab.nn.attention import MLP, Attention
from dg3dlab.refiner.config import DIT_PRESETS, DiTConfig
from dg3dlab.refiner.diffusion import SCHEDULE


def timestep_features(t: torch.Tensor, dim: int, max_period: float = 10_000.0,
                      scale: float = SCHEDULE.n_levels) -> torch.Tensor:
    """(B,) times in [0, 1] → (B, dim) sinusoidal features of scale·t (as DiT / DDPM; ``scale``
    the noise schedule's n_levels, so t = k / n_levels gives the features of integer level k)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32,
                                                           device=t.device) / half)  # (dim/2,)
    angles = float(scale) * t.float()[:, None] * freqs[None]              # (B, dim/2)
    return torch.cat([torch.cos(angles), torch.sin(angles)], dim=-1)      # (B, dim)


def _modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale[:, None]) + shift[:, None]                      # (B, M, W)


class DiTBlock(nn.Module):
    """adaLN-modulated self-attention, cross-attention to the condition, and FFN."""

    def __init__(self, width: int, heads: int, mlp_ratio: int, cross: bool):
        super().__init__()
        self.norm_self = nn.LayerNorm(width, elementwise_affine=False)
        self.self_attn = Attention(width, width, width, heads)
        self.cross = cross
        if cross:
            self.norm_cross = nn.LayerNorm(width, elementwise_affine=False)
            self.norm_context = nn.LayerNorm(width)
            self.cross_attn = Attention(width, width, width, heads)
        self.norm_mlp = nn.LayerNorm(width, elementwise_affine=False)
        self.mlp = MLP(width, mlp_ratio)
        self.modulation = nn.Linear(width, 9 * width)     # (shift, scale, gate) × 3 sub-layers
        nn.init.zeros_(self.modulation.weight)
        nn.init.zeros_(self.modulation.bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor, context: torch.Tensor | None) -> torch.Tensor:
        """Tokens x (B, M, W), time vector c (B, W), condition tokens (B, P', W) or None → (B, M, W).
        Without a condition (or a block built without ``cross``) the cross-attention is skipped."""
        mod = self.modulation(F.silu(c)).chunk(9, dim=-1)                  # 9 × (B, W)
        s_sa, sc_sa, g_sa, s_ca, sc_ca, g_ca, s_ff, sc_ff, g_ff = mod
        h = _modulate(self.norm_self(x), s_sa, sc_sa)                     # (B, M, W)
        x = x + g_sa[:, None] * self.self_attn(h, h)                      # (B, M, W)
        if self.cross and context is not None:
            h = _modulate(self.norm_cross(x), s_ca, sc_ca)                # (B, M, W)
            x = x + g_ca[:, None] * self.cross_attn(h, self.norm_context(context))  # (B, M, W)
        h = _modulate(self.norm_mlp(x), s_ff, sc_ff)                      # (B, M, W)
        x = x + g_ff[:, None] * self.mlp(h)                               # (B, M, W)
        return x                                                          # (B, M, W)


class DiT(nn.Module):
    """The velocity network v(z_t, t, conditions) of the module docstring. Holds its
    :class:`DiTConfig` (``config``), the time MLP, the input projections of the tokens and of each
    condition, ``depth`` blocks (:class:`DiTBlock`) and the zero-initialised adaLN output layer.
    ``time_scale``: the T of the time features (T·t), the noise schedule's ``n_levels``."""

    def __init__(self, config: DiTConfig, time_scale: float = SCHEDULE.n_levels):
        super().__init__()
        self.config = config
        w, c = config.width, config.state_channels
        self.time_dim, self.time_scale = config.time_dim, float(time_scale)
        self.time_mlp = nn.Sequential(nn.Linear(self.time_dim, w), nn.SiLU(), nn.Linear(w, w))
        self.token_in = nn.Linear(c, w)
        self.positions = (nn.Parameter(torch.zeros(1, config.n_tokens, w))
                          if config.token_positions else None)
        self.image_in = nn.Linear(config.image_dim, w) if config.image_dim else None
        self.token_feature_in = (nn.Linear(config.token_feature_dim, w)
                                 if config.token_feature_dim else None)
        self.coarse_in = nn.Linear(c, w) if config.coarse_condition else None
        cross = self.image_in is not None or self.coarse_in is not None
        self.blocks = nn.ModuleList(DiTBlock(w, config.heads, config.mlp_ratio, cross)
                                    for _ in range(config.depth))
        self.norm_out = nn.LayerNorm(w, elementwise_affine=False)
        self.out_modulation = nn.Linear(w, 2 * w)
        self.out = nn.Linear(w, c)
        for layer in (self.out_modulation, self.out):
            nn.init.zeros_(layer.weight)
            nn.init.zeros_(layer.bias)

    def condition_tokens(self, image_tokens: torch.Tensor | None,
                         coarse_tokens: torch.Tensor | None) -> torch.Tensor | None:
        """Project and concatenate the conditions → (B, P (+ M), W), or None if there are none."""
        parts = []
        if self.image_in is not None and image_tokens is not None:
            parts.append(self.image_in(image_tokens))                     # (B, P, W)
        if self.coarse_in is not None:
            if coarse_tokens is None:
                raise ValueError("this DiT is conditioned on the coarse tokens; pass coarse_tokens")
            parts.append(self.coarse_in(coarse_tokens))                   # (B, M, W)
        return torch.cat(parts, dim=1) if parts else None

    def forward(self, z_t: torch.Tensor, t: torch.Tensor, image_tokens: torch.Tensor | None = None,
                coarse_tokens: torch.Tensor | None = None,
                token_features: torch.Tensor | None = None) -> torch.Tensor:
        """z_t (B, M, C), t (B,), image tokens (B, P, D), coarse tokens (B, M, C), per-token
        features (B, M, F) → v (B, M, C)."""
        c = self.time_mlp(timestep_features(t, self.time_dim, scale=self.time_scale
                                            ).to(z_t.dtype))                  # (B, W)
        x = self.token_in(z_t)                                            # (B, M, W)
        if self.token_feature_in is not None and token_features is not None:
            x = x + self.token_feature_in(token_features)                 # (B, M, W)
        if self.positions is not None:
            x = x + self.positions[:, : x.shape[1]]                       # (B, M, W)
        context = self.condition_tokens(image_tokens, coarse_tokens)      # (B, P', W) or None
        for block in self.blocks:
            x = block(x, c, context)                                      # (B, M, W)
        shift, scale = self.out_modulation(F.silu(c)).chunk(2, dim=-1)    # 2 × (B, W)
        x = _modulate(self.norm_out(x), shift, scale)                     # (B, M, W)
        return self.out(x)                                                # (B, M, C)


def build_dit(preset: str | DiTConfig = "classroom", **overrides) -> DiT:
    """A :class:`DiT` from a :data:`~dg3dlab.refiner.config.DIT_PRESETS` name or a
    :class:`DiTConfig`, with the :class:`DiTConfig` fields in ``overrides`` replaced."""
    config = DIT_PRESETS[preset] if isinstance(preset, str) else preset
    return DiT(replace(config, **overrides) if overrides else config)
