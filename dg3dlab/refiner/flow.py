"""Rectified flow in the VAE's token space (paper §3.2): paths, noise augmentation, guidance, samplers.

Two paths share one velocity network v_θ(t, z_t, condition):

* **data-dependent** (DetailGen3D): z_t = (1 − t)·z0 + t·z1 with z0 the coarse latent and z1
  the fine one; target velocity u = z1 − z0. Sampling starts *at the coarse latent*.
* **noise → fine** (the "cross attention" ablation): the same formulas with z0 ~ N(0, I); the
  coarse tokens reach the network only through cross-attention.

A third row, noise-conditioned diffusion (ε-prediction DDPM sampled with DDIM, on the same schedule
as the noise augmentation below), lives in :mod:`dg3dlab.refiner.diffusion`. The refiner uses all
three through its objectives (:mod:`dg3dlab.refiner.objectives`), one per path.

Noise augmentation (our reading of the paper, docs/design.md §2): noise is added to z0 *before*
interpolation, as a DDPM forward step of integer level k,
    z0' = sqrt(ᾱ_k)·z0 + sqrt(1 − ᾱ_k)·ε,   ᾱ_k = Π_{i=1..k} (1 − β_i),  ᾱ_0 = 1,
with a 1000-step linear β schedule (1e-4 → 0.02); k ~ U{0..400} in training and k = 100 (optional)
at inference. Adding it to z_t instead would bend the straight paths.

Shapes: B batch, M tokens, C channels. t is a (B,) tensor in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from dg3dlab.core.distributed import randn_local

Velocity = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""v(z (B, M, C), t (B,)) → (B, M, C)."""


# ------------------------------------------------------------------ noise augmentation

@dataclass(frozen=True)
class NoiseSchedule:
    """A DDPM noise schedule; ``alpha_bar[k]`` for integer levels k = 0 … n_levels (ᾱ_0 = 1).

    ``kind`` "linear": β_k evenly spaced from ``beta_start`` to ``beta_end`` (DDPM's; the noise
    augmentation's and the ``diffusion`` row's), ᾱ_T ≈ 4·10⁻⁵ for the defaults. ``kind`` "cosine":
    ᾱ_k = f(k / T) / f(0), f(u) = cos²((u + s) / (1 + s) · π/2), s = ``cosine_offset`` (Nichol &
    Dhariwal 2021), with ᾱ_T = 0 exactly — zero terminal SNR (Lin et al. 2024), so the highest
    level is pure noise, as sampling starts; the β fields are unused."""

    n_levels: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02
    kind: str = "linear"
    cosine_offset: float = 0.008

    def __post_init__(self):
        if self.kind not in ("linear", "cosine"):
            raise ValueError(f"schedule kind must be 'linear' or 'cosine', got {self.kind!r}")

    @property
    def alpha_bar(self) -> np.ndarray:
        """(n_levels + 1,) float64: ᾱ_0 = 1, ᾱ_k = Π_{i ≤ k} (1 − β_i)."""
        if self.kind == "cosine":
            u = np.arange(self.n_levels + 1, dtype=np.float64) / self.n_levels
            f = np.cos((u + self.cosine_offset) / (1 + self.cosine_offset) * np.pi / 2) ** 2
            ab = f / f[0]
            ab[-1] = 0.0                     # cos(π/2) is 6e-17 in floating point: make it exact
            return ab
        betas = np.linspace(self.beta_start, self.beta_end, self.n_levels, dtype=np.float64)
        return np.concatenate([[1.0], np.cumprod(1.0 - betas)])

    @property
    def betas(self) -> np.ndarray:
        """(n_levels,) float64: β_1 … β_T = 1 − ᾱ_k / ᾱ_{k−1} (β_T = 1 at zero terminal SNR)."""
        ab = self.alpha_bar
        return 1.0 - ab[1:] / ab[:-1]

    def signal_to_noise(self, level) -> np.ndarray:
        """SNR ᾱ_k / (1 − ᾱ_k) at integer level(s) k (inf at k = 0, 0 at zero terminal SNR)."""
        ab = self.alpha_bar[np.asarray(level)]
        with np.errstate(divide="ignore"):
            return ab / (1.0 - ab)

    def augment(self, z0: torch.Tensor, level: torch.Tensor | int,
                generator: torch.Generator | None = None) -> torch.Tensor:
        """z0 (B, M, C) → sqrt(ᾱ_k)·z0 + sqrt(1 − ᾱ_k)·ε at integer level(s) k (scalar or (B,))."""
        eps = randn_local(z0.shape, generator=generator, device=z0.device, dtype=z0.dtype)
        return self.noised(z0, level, eps)                                    # (B, M, C)

    def noised(self, x0: torch.Tensor, level: torch.Tensor | int, eps: torch.Tensor) -> torch.Tensor:
        """The DDPM forward step with a given noise: x0 (B, M, C), integer level(s) k (scalar or
        (B,)), ε (B, M, C) → x_k = sqrt(ᾱ_k)·x0 + sqrt(1 − ᾱ_k)·ε (the noise augmentation's formula
        and the ``diffusion`` objective's input)."""
        ab = self._alpha_bar_at(level, x0)                                    # (B or 1, 1, 1)
        return ab.sqrt() * x0 + (1 - ab).sqrt() * eps                         # (B, M, C)

    def _alpha_bar_at(self, level: torch.Tensor | int, like: torch.Tensor) -> torch.Tensor:
        """ᾱ_k at integer level(s) k, shaped to broadcast over ``like`` (B, M, C); errors for a
        float or out-of-range level."""
        level = torch.as_tensor(level, device=like.device)
        if level.is_floating_point():
            # The official release breaks on a float here; say so instead of guessing.
            raise TypeError("noise-augmentation level must be an integer DDPM step, got a float")
        if int(level.min()) < 0 or int(level.max()) > self.n_levels:
            raise ValueError(f"noise-augmentation level must be in 0..{self.n_levels}")
        ab = torch.as_tensor(self.alpha_bar, dtype=like.dtype, device=like.device)[level]
        return ab.reshape(-1, *([1] * (like.ndim - 1)))                      # (B or 1, 1, 1)


# ------------------------------------------------------------------ paths

def interpolate(z0: torch.Tensor, z1: torch.Tensor, t: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """Straight path: (z_t, u) with z_t = (1 − t)·z0 + t·z1 and target velocity u = z1 − z0."""
    t = t.reshape(-1, *([1] * (z0.ndim - 1))).to(z0.dtype)                   # (B, 1, 1)
    return (1 - t) * z0 + t * z1, z1 - z0                                     # 2 × (B, M, C)


def flow_matching_loss(velocity: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """‖v_θ − u‖² averaged over batch, tokens and channels."""
    return (velocity.float() - target.float()).pow(2).mean()


def guided(v_cond: torch.Tensor, v_uncond: torch.Tensor, scale: float) -> torch.Tensor:
    """Classifier-free guidance: v_uncond + s·(v_cond − v_uncond) (s = 1: conditional only)."""
    return v_uncond + scale * (v_cond - v_uncond)


# ------------------------------------------------------------------ samplers

@dataclass
class Trajectory:
    """states (K+1, B, M, C) at times (K+1,); ``final`` is the last state."""

    states: torch.Tensor
    times: torch.Tensor

    @property
    def final(self) -> torch.Tensor:
        """The last state (B, M, C): where the sampler ended."""
        return self.states[-1]

    def straightness(self) -> float:
        """Chord / path length, averaged over the batch: 1 for a straight path, < 1 if it bends."""
        steps = (self.states[1:] - self.states[:-1]).flatten(2).norm(dim=-1).sum(0)   # (B,)
        chord = (self.states[-1] - self.states[0]).flatten(1).norm(dim=-1)           # (B,)
        return float((chord / steps.clamp_min(1e-12)).mean())


def _integrate(step, velocity: Velocity, z0: torch.Tensor, steps: int, t0: float, t1: float,
               progress: bool) -> Trajectory:
    """Run ``step(velocity, z, t, dt)`` over ``steps`` equal intervals from t0 to t1."""
    if steps < 1:
        raise ValueError("a sampler needs at least one step")
    times = torch.linspace(t0, t1, steps + 1, dtype=torch.float64)
    states, z = [z0], z0
    for i in step_range(steps, progress):
        z = step(velocity, z, float(times[i]), float(times[i + 1] - times[i]))
        states.append(z)
    return Trajectory(torch.stack(states), times.to(z0.dtype))


def _at(z: torch.Tensor, t: float) -> torch.Tensor:
    return torch.full((z.shape[0],), t, dtype=z.dtype, device=z.device)          # (B,)


def _euler_step(velocity: Velocity, z: torch.Tensor, t: float, dt: float) -> torch.Tensor:
    return z + dt * velocity(z, _at(z, t))


def _heun_step(velocity: Velocity, z: torch.Tensor, t: float, dt: float) -> torch.Tensor:
    v0 = velocity(z, _at(z, t))
    guess = z + dt * v0
    return z + 0.5 * dt * (v0 + velocity(guess, _at(z, t + dt)))


@torch.no_grad()
def euler(velocity: Velocity, z0: torch.Tensor, steps: int, t0: float = 0.0, t1: float = 1.0,
          progress: bool = False) -> Trajectory:
    """Integrate dz/dt = v(z, t) from t0 to t1 with ``steps`` Euler steps (the paper's sampler):
    z ← z + Δt·v(z, t)."""
    return _integrate(_euler_step, velocity, z0, steps, t0, t1, progress)


@torch.no_grad()
def heun(velocity: Velocity, z0: torch.Tensor, steps: int, t0: float = 0.0, t1: float = 1.0,
         progress: bool = False) -> Trajectory:
    """Heun's method (second order, two velocity calls per step):
    z ← z + Δt/2·(v(z, t) + v(z + Δt·v(z, t), t + Δt))."""
    return _integrate(_heun_step, velocity, z0, steps, t0, t1, progress)


SAMPLERS = {"euler": euler, "heun": heun}


def step_range(steps: int, progress: bool, desc: str = "flow"):
    """``range(steps)``, shown as a progress bar named ``desc`` when ``progress`` (every sampler's loop)."""
    if not progress:
        return range(steps)
    from tqdm.auto import tqdm
    return tqdm(range(steps), desc=desc, unit="step", leave=False)
