"""The refiner's objectives: one object per path (``FlowTrainConfig.path``), each with where
sampling starts (:meth:`Objective.source`), its training loss (:meth:`Objective.loss`), its
sampler (:meth:`Objective.sample`) and the meaning of the network's output (:attr:`Objective.output`).

What the DiT sees, per token i, besides the time input:

* ``"data"`` — **data-dependent flow** (:class:`DataFlow`, DetailGen3D §3.2): the state z_t
  between the coarse latent z0 (optionally noise-augmented) and the fine latent z1,
  z_t = (1 − t)·z0 + t·z1, target velocity z1 − z0; no coarse cross-attention (the state *is* the
  coarse latent at t = 0). Sampled with Euler or Heun from z0.
* ``"noise"`` — **noise-start flow** (:class:`NoiseFlow`, the ``cross-attn`` row of Table 2): the
  same straight path and loss from pure noise N(0, I) to the fine latent, and the coarse states
  (B, M, C[+3], anchor offsets 0) as M extra cross-attention tokens.
* ``"diffusion"`` — **noise-conditioned diffusion** (:class:`NoiseDiffusion`, the ``diffusion``
  row, :mod:`dg3dlab.refiner.diffusion`): x_k, the fine latent noised to DDPM level k, with time
  input k / n_levels, and the coarse states by cross-attention as ``"noise"``; the network
  predicts ε (``output`` "noise") on the linear schedule and is sampled with DDIM from pure noise.
* ``"diffusion-v"`` — the same, with v-prediction (``output`` "v") on the cosine schedule with
  zero terminal SNR and trailing DDIM levels (the ``diffusion-v`` row); ``"diffusion-v-linear"``
  keeps the linear schedule.

With anchor transport the three offset channels of the state follow the same path as the token
channels (noised and denoised like them on the noise-start objectives). Every objective also
cross-attends to the prompt's patch tokens and, pixel-aligned, adds the image features at each
token's anchor (:mod:`dg3dlab.refiner.model`).

:data:`OBJECTIVES` is the registry; adding an objective means one class here and one entry there.
Shapes: B batch, M tokens, C state channels (anchor offsets included).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from dg3dlab.core.distributed import global_size, keep_local, randn_local
from dg3dlab.refiner.config import FlowTrainConfig
from dg3dlab.refiner.diffusion import (COSINE_SCHEDULE, PREDICTIONS, SCHEDULE, SPACINGS, ddim,
                                       diffusion_time, noise_prediction_loss, v_target)
from dg3dlab.refiner.flow import (SAMPLERS, NoiseSchedule, Trajectory, Velocity,
                                  flow_matching_loss, interpolate)

RefinerLike = nn.Module
"""What an objective is given as ``model``: a :class:`dg3dlab.refiner.model.Refiner` (which holds
its objective, so this module cannot import it); the objectives call its ``encode_images`` and
``predict``."""


class Objective:
    """What a path means: ``name`` (its key in :data:`OBJECTIVES`), ``starts_from_noise`` (sampling
    starts from N(0, I) and the network reads the coarse tokens by cross-attention), ``output``
    ("velocity", "noise" or "v": what the network's output is), ``samplers`` (the sampler names
    :meth:`sample` accepts; ``sampler_note`` says what they run) and the DDPM ``schedule`` of its
    noise (augmentation or diffusion)."""

    name: str = ""
    starts_from_noise: bool = False
    output: str = "velocity"
    samplers: tuple[str, ...] = ()
    sampler_note: str = ""
    schedule: NoiseSchedule = SCHEDULE

    def source(self, model: RefinerLike, z0: torch.Tensor, noise_level: int | torch.Tensor = 0,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """Where sampling starts, (B, M, C), from the coarse flow states z0 (B, M, C)."""
        raise NotImplementedError

    def loss(self, model: RefinerLike, batch: dict[str, torch.Tensor], cfg: FlowTrainConfig,
             rng: np.random.Generator, gen: torch.Generator) -> torch.Tensor:
        """One training loss (scalar) on a batch of flow states {z0, z1, images, anchors}, every
        random choice from ``rng`` (numpy) and ``gen`` (torch)."""
        raise NotImplementedError

    def sample(self, network: Velocity, start: torch.Tensor, steps: int, sampler: str = "euler",
               progress: bool = False) -> Trajectory:
        """Integrate ``network(state (B, M, C), t (B,))`` → its output (B, M, C) from ``start``
        (B, M, C) with ``steps`` steps of ``sampler`` → the trajectory of states."""
        raise NotImplementedError

    def check_sampler(self, sampler: str) -> None:
        """ValueError naming :attr:`samplers` unless ``sampler`` is one of them."""
        if sampler not in self.samplers:
            raise ValueError(f"a {self.name!r} refiner samples with {self.sampler_note}; sampler "
                             f"must be {' or '.join(map(repr, self.samplers))}, got {sampler!r}")

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def training_prompt(model: RefinerLike, batch: dict[str, torch.Tensor], cfg: FlowTrainConfig,
                    rng: np.random.Generator, b: int):
    """The batch's prompt (:class:`~dg3dlab.refiner.model.ImagePrompt`, None without an image
    encoder) with condition dropout: each of the global batch's ``b`` rows is kept with
    probability 1 − ``cfg.cond_dropout`` (draws from ``rng``)."""
    prompt = model.encode_images(batch["images"], batch.get("anchors"))         # or None
    if prompt is not None and cfg.cond_dropout:
        keep = torch.from_numpy(keep_local(rng.random(b)) >= cfg.cond_dropout).to(batch["z0"].device)
        prompt = prompt.masked(keep)                                             # zeros = unconditional
    return prompt


def pure_noise(z0: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """N(0, I) of z0's shape (B, M, C), dtype and device, drawn from ``generator``."""
    return randn_local(z0.shape, generator=generator, device=z0.device, dtype=z0.dtype)


class _RectifiedFlow(Objective):
    """The straight path and its loss (:mod:`dg3dlab.refiner.flow`), from :meth:`source`."""

    output = "velocity"
    samplers = tuple(SAMPLERS)
    sampler_note = "an ODE solver from t = 0 to 1"

    def loss(self, model: RefinerLike, batch: dict[str, torch.Tensor], cfg: FlowTrainConfig,
             rng: np.random.Generator, gen: torch.Generator) -> torch.Tensor:
        """‖v_θ(z_t, t) − (z1 − src)‖² with src = :meth:`source` at a noise level
        k ~ U{0..noise_aug_max}, t ~ U[0, 1) and condition dropout, drawn in that order from
        ``rng`` (the level is drawn, and unused, on a noise start too)."""
        z0, z1 = batch["z0"], batch["z1"]                                         # (B, M, C)
        b = global_size(z0.shape[0])   # draws are made for the global batch (dg3dlab.core.distributed)
        level = (torch.from_numpy(keep_local(rng.integers(0, cfg.noise_aug_max + 1, b)))
                 if cfg.noise_aug_max else 0)                                    # (B,)
        src = self.source(model, z0, level, gen)                                 # (B, M, C)
        t = torch.from_numpy(keep_local(rng.random(b))).to(z0.device, z0.dtype)  # (B,)
        z_t, target = interpolate(src, z1, t)                                    # (B, M, C) × 2
        prompt = training_prompt(model, batch, cfg, rng, b)
        v = model.predict(z_t, t, prompt, z0, anchors=batch.get("anchors"))      # (B, M, C)
        return flow_matching_loss(v, target)

    def sample(self, network: Velocity, start: torch.Tensor, steps: int, sampler: str = "euler",
               progress: bool = False) -> Trajectory:
        """dz/dt = v(z, t) from t = 0 at ``start`` to t = 1 with ``steps`` steps of ``sampler``
        ("euler" or "heun", :data:`dg3dlab.refiner.flow.SAMPLERS`)."""
        self.check_sampler(sampler)
        return SAMPLERS[sampler](network, start, steps, progress=progress)


class DataFlow(_RectifiedFlow):
    """``"data"``: the data-dependent flow of DetailGen3D, from the (noise-augmented) coarse latent."""

    name = "data"
    starts_from_noise = False

    def source(self, model: RefinerLike, z0: torch.Tensor, noise_level: int | torch.Tensor = 0,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """z0 (B, M, C) itself at ``noise_level`` 0, else z0 noise-augmented to that integer DDPM
        level (scalar or (B,); :meth:`NoiseSchedule.augment`, ε from ``generator``)."""
        level = torch.as_tensor(noise_level)
        if level.numel() == 1 and int(level) == 0:
            return z0
        return self.schedule.augment(z0, level, generator)                       # (B, M, C)


class NoiseFlow(_RectifiedFlow):
    """``"noise"``: the noise-start flow (the ``cross-attn`` row), coarse tokens by cross-attention."""

    name = "noise"
    starts_from_noise = True

    def source(self, model: RefinerLike, z0: torch.Tensor, noise_level: int | torch.Tensor = 0,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """Pure noise N(0, I) of z0's shape (B, M, C) from ``generator``; ``noise_level`` unused."""
        return pure_noise(z0, generator)                                         # (B, M, C)


class NoiseDiffusion(Objective):
    """Noise-conditioned diffusion sampled with DDIM (:mod:`dg3dlab.refiner.diffusion`), coarse
    tokens by cross-attention as ``"noise"``. ``prediction`` "noise" (the network predicts ε,
    ``output`` "noise") or "v" (v = sqrt(ᾱ)·ε − sqrt(1 − ᾱ)·z1, ``output`` "v"), on ``schedule``,
    sampled at the DDIM levels of ``spacing``; training levels are those the sampler can meet:
    k ~ U{0..T−1} for "offset" spacing, U{1..T} for "trailing"."""

    starts_from_noise = True
    samplers = ("euler", "ddim")
    sampler_note = "DDIM (one network call per step; both names mean it)"

    def __init__(self, name: str = "diffusion", prediction: str = "noise",
                 schedule: NoiseSchedule = SCHEDULE, spacing: str = "offset"):
        if prediction not in PREDICTIONS or spacing not in SPACINGS:
            raise ValueError(f"prediction must be in {PREDICTIONS} and spacing in {SPACINGS}, "
                             f"got {prediction!r} and {spacing!r}")
        self.name, self.output, self.schedule, self.spacing = name, prediction, schedule, spacing

    def source(self, model: RefinerLike, z0: torch.Tensor, noise_level: int | torch.Tensor = 0,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """Pure noise N(0, I) of z0's shape (B, M, C) from ``generator``; ``noise_level`` unused."""
        return pure_noise(z0, generator)                                         # (B, M, C)

    def loss(self, model: RefinerLike, batch: dict[str, torch.Tensor], cfg: FlowTrainConfig,
             rng: np.random.Generator, gen: torch.Generator) -> torch.Tensor:
        """‖out_θ(x_k, k / T, prompt, coarse z0) − target‖², target ε or v: integer level k and
        condition dropout from ``rng``, ε from ``gen``, x_k = sqrt(ᾱ_k)·z1 + sqrt(1 − ᾱ_k)·ε
        (T = n_levels; ``noise_aug_max`` is not used)."""
        z0, z1 = batch["z0"], batch["z1"]                                         # (B, M, C)
        b = global_size(z0.shape[0])
        low = 0 if self.spacing == "offset" else 1
        level = torch.from_numpy(keep_local(rng.integers(low, self.schedule.n_levels + low, b))
                                 ).to(z0.device)                                 # (B,)
        eps = pure_noise(z1, gen)                                                # (B, M, C)
        x_k = self.schedule.noised(z1, level, eps)                               # (B, M, C)
        t = diffusion_time(level, self.schedule, z1.dtype)                       # (B,)
        prompt = training_prompt(model, batch, cfg, rng, b)
        out = model.predict(x_k, t, prompt, z0, anchors=batch.get("anchors"))    # (B, M, C)
        target = eps if self.output == "noise" else v_target(z1, level, eps, self.schedule)
        return noise_prediction_loss(out, target)

    def sample(self, network: Velocity, start: torch.Tensor, steps: int, sampler: str = "euler",
               progress: bool = False) -> Trajectory:
        """DDIM (η = 0) from the noise ``start`` over ``steps`` levels, one network call per step
        (:func:`dg3dlab.refiner.diffusion.ddim`); ``sampler`` "euler" or "ddim" (both mean DDIM)."""
        self.check_sampler(sampler)
        return ddim(network, start, steps, self.schedule, progress=progress,
                    prediction=self.output, spacing=self.spacing)

    def __repr__(self) -> str:
        return (f"NoiseDiffusion({self.name!r}, prediction={self.output!r}, "
                f"schedule={self.schedule.kind!r}, spacing={self.spacing!r})")


OBJECTIVES: dict[str, Objective] = {o.name: o for o in (
    DataFlow(), NoiseFlow(), NoiseDiffusion(),
    NoiseDiffusion("diffusion-v", "v", COSINE_SCHEDULE, "trailing"),
    NoiseDiffusion("diffusion-v-linear", "v", SCHEDULE, "trailing"))}
"""The registry: ``FlowTrainConfig.path`` → its objective."""


def get_objective(path: str) -> Objective:
    """The objective of ``path`` (a key of :data:`OBJECTIVES`); ValueError naming the choices."""
    try:
        return OBJECTIVES[path]
    except (KeyError, TypeError):
        raise ValueError(f"path must be one of {', '.join(map(repr, OBJECTIVES))}, "
                         f"got {path!r}") from None
