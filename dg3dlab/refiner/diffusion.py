"""Noise-conditioned diffusion in the VAE's token space: the ``diffusion`` rows of the ablation
("flow vs diffusion"), DDPMs sampled with DDIM.

The same DiT as the flow rows, with the coarse tokens given by cross-attention exactly as the
``cross-attn`` row (path "noise") gives them; only the objective and the sampler differ. Two
parameterisations, each an objective of :mod:`dg3dlab.refiner.objectives`:

* **ε-prediction on the linear schedule** (path ``"diffusion"``, DDPM's recipe). The 1000-level
  linear β schedule (1e-4 → 0.02) of :class:`~dg3dlab.refiner.flow.NoiseSchedule` (the one the
  noise augmentation uses), ᾱ_0 = 1 (clean) … ᾱ_1000 ≈ 4·10⁻⁵. Training: integer
  k ~ U{0 … 999}, ε ~ N(0, I), x_k = sqrt(ᾱ_k)·z1 + sqrt(1 − ᾱ_k)·ε
  (:meth:`NoiseSchedule.noised`), loss ‖ε_θ(x_k, k, coarse, image) − ε‖²
  (:func:`noise_prediction_loss`). Sampled at the "offset" levels 999, 899, …, 99 for 10 steps:
  its last evaluated level has σ/α = 0.34, where the flows' last Euler point (t = 0.9) has
  0.11 — the same network error lands three times larger — and an untrained (zero-output)
  ε-network returns the start divided by sqrt(ᾱ_999) (×156).
* **v-prediction on the cosine schedule** (path ``"diffusion-v"``, Salimans & Ho 2022 with
  Lin et al. 2024's fixes). The cosine ᾱ with zero terminal SNR (ᾱ_1000 = 0: the start is pure
  noise, as in sampling), target v = sqrt(ᾱ_k)·ε − sqrt(1 − ᾱ_k)·z1 (:func:`v_target`; at k = T it
  is −z1, a well-posed prediction where ε's is not), k ~ U{1 … 1000}, and "trailing" levels
  1000, 900, …, 100 (last σ/α = 0.17). An untrained network returns about 0, the latents' mean.
  ``"diffusion-v-linear"`` is the same on the linear schedule: it separates the two changes.

The DiT's time input is k / 1000 (:func:`diffusion_time`), so its sinusoidal features are those
of the integer level k, as DDPM.

**Sampling.** DDIM with η = 0 (deterministic) from x ~ N(0, I) over ``steps`` evenly spaced levels
(:func:`ddim_levels`), one network call per step, so at ``steps`` = the flow rows' Euler steps
the number of network evaluations is the same. A step from level a to the next level b
(ᾱ_b = 1 after the last evaluated level) first reads (x̂0, ε̂) from the network's output,
    ε-prediction:  x̂0 = (x − sqrt(1 − ᾱ_a)·ε̂) / sqrt(ᾱ_a)
    v-prediction:  x̂0 = sqrt(ᾱ_a)·x − sqrt(1 − ᾱ_a)·v̂,   ε̂ = sqrt(1 − ᾱ_a)·x + sqrt(ᾱ_a)·v̂,
then moves to x ← sqrt(ᾱ_b)·x̂0 + sqrt(1 − ᾱ_b)·ε̂. Classifier-free guidance applies to the
network's output (:meth:`dg3dlab.refiner.model.Refiner.predict`), ε̂ or v̂.

Shapes: B batch, M tokens, C channels (the flow state's, anchor-offset channels included).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dg3dlab.refiner.flow import (NoiseSchedule, Trajectory, Velocity, flow_matching_loss,
                                  step_range)

SCHEDULE = NoiseSchedule()
"""The linear schedule (1000 levels, β 1e-4 → 0.02): the flows' noise augmentation and the
``diffusion`` path use it, and the DiT's time features are those of ``n_levels``·t
(:mod:`dg3dlab.refiner.dit`)."""

COSINE_SCHEDULE = NoiseSchedule(kind="cosine")
"""The cosine schedule with zero terminal SNR (1000 levels) of the ``diffusion-v`` path."""

PREDICTIONS = ("noise", "v")   # what a diffusion network's output is: ε̂ or v̂
SPACINGS = ("offset", "trailing")


def diffusion_time(level: torch.Tensor, schedule: NoiseSchedule = SCHEDULE,
                   dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Integer levels k (B,) → the DiT's time input k / n_levels (B,) (1000·t = k in its features)."""
    return level.to(dtype) / schedule.n_levels                                # (B,)


def noise_prediction_loss(eps_pred: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
    """‖ε_θ − ε‖² averaged over batch, tokens and channels (the DDPM "simple" loss)."""
    return flow_matching_loss(eps_pred, eps)


def ddim_levels(steps: int, schedule: NoiseSchedule = SCHEDULE, spacing: str = "offset") -> np.ndarray:
    """(steps + 1,) int64: the ``steps`` evenly spaced levels DDIM evaluates the network at,
    highest first, then 0 (ᾱ_0 = 1, the clean latent). ``spacing`` "offset":
    level_i = ⌊(steps − i)·T/steps⌋ − 1 (T = n_levels: 999, 899, …, 99 for 10 steps; the
    ``diffusion`` row's); "trailing": ⌊(steps − i)·T/steps⌋ (1000, 900, …, 100: from the pure-noise
    level at zero terminal SNR). ValueError unless 1 ≤ steps ≤ T and the spacing is known."""
    n = schedule.n_levels
    if not 1 <= steps <= n:
        raise ValueError(f"DDIM needs 1..{n} steps, got {steps}")
    if spacing not in SPACINGS:
        raise ValueError(f"DDIM spacing must be one of {', '.join(map(repr, SPACINGS))}, got {spacing!r}")
    evaluated = (np.arange(steps, 0, -1, dtype=np.int64) * n) // steps - (spacing == "offset")
    return np.append(evaluated, 0).astype(np.int64)


def v_target(x0: torch.Tensor, level: torch.Tensor | int, eps: torch.Tensor,
             schedule: NoiseSchedule = COSINE_SCHEDULE) -> torch.Tensor:
    """The v-prediction target of x_k = sqrt(ᾱ_k)·x0 + sqrt(1 − ᾱ_k)·ε: v = sqrt(ᾱ_k)·ε −
    sqrt(1 − ᾱ_k)·x0 (B, M, C), at integer level(s) k (scalar or (B,))."""
    ab = schedule._alpha_bar_at(level, x0)                                   # (B or 1, 1, 1)
    return ab.sqrt() * eps - (1 - ab).sqrt() * x0                           # (B, M, C)


def clean_and_noise(x: torch.Tensor, output: torch.Tensor, alpha_bar: float,
                    prediction: str = "noise") -> tuple[torch.Tensor, torch.Tensor]:
    """(x̂0, ε̂), each (B, M, C), read from a network's ``output`` (ε̂ or v̂, ``prediction``) at a
    state x (B, M, C) of level ᾱ = ``alpha_bar`` (formulas in the module docstring)."""
    a, s = alpha_bar ** 0.5, (1.0 - alpha_bar) ** 0.5
    if prediction == "v":
        return a * x - s * output, s * x + a * output                       # (B, M, C) × 2
    if prediction == "noise":
        return (x - s * output) / a, output                                  # (B, M, C) × 2
    raise ValueError(f"prediction must be one of {', '.join(map(repr, PREDICTIONS))}, got {prediction!r}")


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
def ddim(network: Velocity, x: torch.Tensor, steps: int, schedule: NoiseSchedule = SCHEDULE,
         progress: bool = False, prediction: str = "noise", spacing: str = "offset") -> DDIMTrajectory:
    """Deterministic DDIM (η = 0) from noise x (B, M, C) with ``steps`` calls of
    ``network(x (B, M, C), t (B,))`` → its output (B, M, C), ε̂ or v̂ (``prediction``), at
    t = level / n_levels over :func:`ddim_levels` (``spacing``); the update is in the module
    docstring. A network exact for some x0 returns x0 in any number of steps."""
    levels = ddim_levels(steps, schedule, spacing)
    alpha_bar = schedule.alpha_bar
    states = [x]
    for i in step_range(steps, progress, "ddim"):
        a, b = float(alpha_bar[levels[i]]), float(alpha_bar[levels[i + 1]])
        t = torch.full((x.shape[0],), float(levels[i]) / schedule.n_levels,
                       dtype=x.dtype, device=x.device)                                # (B,)
        x0, e = clean_and_noise(x, network(x, t), a, prediction)                     # (B, M, C) × 2
        x = b ** 0.5 * x0 + (1.0 - b) ** 0.5 * e                                      # (B, M, C)
        states.append(x)
    level_t = torch.from_numpy(levels)
    return DDIMTrajectory(torch.stack(states), (level_t.double() / schedule.n_levels).to(x.dtype),
                          level_t)
