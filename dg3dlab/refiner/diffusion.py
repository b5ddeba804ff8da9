"""Noise-conditioned diffusion in the VAE's token space: the ``diffusion`` row of the ablation
("flow vs diffusion"), an ε-prediction DDPM sampled with DDIM.

The same DiT as the flow rows, with the coarse tokens given by cross-attention exactly as the
``cross-attn`` row (path "noise") gives them; only the objective and the sampler differ.

* **Schedule.** The 1000-level linear β schedule (1e-4 → 0.02) of
  :class:`~dg3dlab.refiner.flow.NoiseSchedule` (the one the noise augmentation uses), with
  ᾱ_0 = 1 (clean) … ᾱ_1000 ≈ 4·10⁻⁵.
* **Training.** Integer k ~ U{0 … 999}, ε ~ N(0, I),
  x_k = sqrt(ᾱ_k)·z1 + sqrt(1 − ᾱ_k)·ε (:meth:`NoiseSchedule.noised`), loss ‖ε_θ(x_k, k, coarse,
  image) − ε‖² (:func:`noise_prediction_loss`). The DiT's time input is k / 1000
  (:func:`diffusion_time`), so its sinusoidal features are those of the integer level k, as DDPM.
* **Sampling.** DDIM with η = 0 (deterministic) from x ~ N(0, I) over ``steps`` evenly spaced
  levels (:func:`ddim_levels`, "trailing" spacing: 999, 999 − 1000/steps, …), one network call
  per step, so at ``steps`` = the flow rows' Euler steps the number of network evaluations is the
  same. A step from level a to the next level b (ᾱ_b = 1 after the last evaluated level) is
      x̂0 = (x − sqrt(1 − ᾱ_a)·ε̂) / sqrt(ᾱ_a),   x ← sqrt(ᾱ_b)·x̂0 + sqrt(1 − ᾱ_b)·ε̂.
  Classifier-free guidance applies to ε̂ (:meth:`dg3dlab.refiner.model.Refiner.predict`).

The objective object that trains and samples with these is
:class:`dg3dlab.refiner.objectives.NoiseDiffusion`.

Shapes: B batch, M tokens, C channels (the flow state's, anchor-offset channels included).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dg3dlab.refiner.flow import (NoiseSchedule, Trajectory, Velocity, flow_matching_loss,
                                  step_range)

SCHEDULE = NoiseSchedule()
"""The schedule every objective draws its noise from (1000 levels, β 1e-4 → 0.02): the ``diffusion``
path trains and samples with it, the flows' noise augmentation uses it, and the DiT's time features
are those of ``n_levels``·t (:mod:`dg3dlab.refiner.dit`)."""


def diffusion_time(level: torch.Tensor, schedule: NoiseSchedule = SCHEDULE,
                   dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Integer levels k (B,) → the DiT's time input k / n_levels (B,) (1000·t = k in its features)."""
    return level.to(dtype) / schedule.n_levels                                # (B,)


def noise_prediction_loss(eps_pred: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    """‖ε_θ − ε‖² averaged over batch, tokens and channels (the DDPM "simple" loss)."""
    return flow_matching_loss(eps_pred, eps)


def ddim_levels(steps: int, schedule: NoiseSchedule = SCHEDULE) -> np.ndarray:
    """(steps + 1,) int64: the ``steps`` evenly spaced levels DDIM evaluates the network at,
    highest first (level_i = ⌊(steps − i)·T/steps⌋ − 1, T = n_levels: 999, 899, …, 99 for 10
    steps), then 0 (ᾱ_0 = 1, the clean latent). ValueError unless 1 ≤ steps ≤ T."""
    n = schedule.n_levels
    if not 1 <= steps <= n:
        raise ValueError(f"DDIM needs 1..{n} steps, got {steps}")
    evaluated = (np.arange(steps, 0, -1, dtype=np.int64) * n) // steps - 1
    return np.append(evaluated, 0).astype(np.int64)


@dataclass
class DDIMTrajectory(Trajectory):
    """A DDIM run: states (K+1, B, M, C), the first the starting noise, the last (``final``) the
    sampled latent; ``levels`` (K+1,) the DDPM level of each state (:func:`ddim_levels`) and
    ``times`` (K+1,) the DiT time input there, level / n_levels (decreasing: 0.999 → 0)."""

    levels: torch.Tensor | None = None

    def straightness(self) -> float:
        """Chord / path length of the state sequence, as for a flow (1 for a straight path).
        Read it with care: even an exact ε-network moves DDIM along
        x(ᾱ) = sqrt(ᾱ)·x0 + sqrt(1 − ᾱ)·ε, a quarter ellipse from ε to x0, not a line (about
        2√2/π ≈ 0.90 for ‖x0‖ = ‖ε‖, x0 ⊥ ε, at many steps), so it is not a measure of how far
        the sampler is from an ideal one, only a description of the path it took."""
        return super().straightness()


@torch.no_grad()
def ddim(eps: Velocity, x: torch.Tensor, steps: int, schedule: NoiseSchedule = SCHEDULE,
         progress: bool = False) -> DDIMTrajectory:
    """Deterministic DDIM (η = 0) from noise x (B, M, C) with ``steps`` calls of
    ``eps(x (B, M, C), t (B,))`` → ε̂ (B, M, C), t = level / n_levels; the update is in the module
    docstring. An ε-network exact for some x0 returns x0 in any number of steps."""
    levels = ddim_levels(steps, schedule)
    alpha_bar = schedule.alpha_bar
    states = [x]
    for i in step_range(steps, progress, "ddim"):
        a, b = float(alpha_bar[levels[i]]), float(alpha_bar[levels[i + 1]])
        t = torch.full((x.shape[0],), float(levels[i]) / schedule.n_levels,
                       dtype=x.dtype, device=x.device)                                # (B,)
        e = eps(x, t)                                                                 # (B, M, C)
        x0 = (x - (1.0 - a) ** 0.5 * e) / a ** 0.5                                    # (B, M, C)
        x = b ** 0.5 * x0 + (1.0 - b) ** 0.5 * e                                      # (B, M, C)
        states.append(x)
    level_t = torch.from_numpy(levels)
    return DDIMTrajectory(torch.stack(states), (level_t.double() / schedule.n_levels).to(x.dtype),
                          level_t)

