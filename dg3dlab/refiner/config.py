"""Every setting of the refiner stage in one place: the DiT's architecture (:class:`DiTConfig`), the
flow's training and method switches (:class:`FlowTrainConfig`), the inference settings
(:class:`RefineSettings`), their presets, and the ablation variants of the paper's Table 2.

==================  ================================================================================
``full``            token matching ``nn``, image prompt, noise augmentation, data-dependent path
``no-tm``           independent FPS on each cloud (strategy ``fps``)
``no-image``        no image condition
``no-noise-aug``    z0 used as is
``cross-attn``      noise → fine path; the coarse tokens are given through cross-attention
``sort``            Morton-sorted query sets matched by index
``ot``              optimal-assignment matching (Hungarian)
``no-pixel``        the paper's image pathway alone: cross-attention to the patch tokens, no
                    pixel-aligned features
``fixed-anchors``   the paper's state: tokens only, decoded at the coarse query points
``anchor-transport``  the reverse, for a base without it (the ablation's): the anchors move too
``diffusion``       noise-conditioned diffusion: ε-prediction DDPM on the linear schedule (noise →
                    fine, the coarse tokens by cross-attention as ``cross-attn``) sampled with DDIM
                    (:mod:`dg3dlab.refiner.diffusion`)
``diffusion-v``     the same with v-prediction on the cosine schedule (zero terminal SNR) and
                    trailing DDIM levels: a parameterisation made for a 10-call sampler
``diffusion-v-linear``  v-prediction on the linear schedule (separates the two changes)
``cross-attn-anchored``  ``cross-attn`` + each token's anchor embedding in its input
``diffusion-anchored``   ``diffusion`` + each token's anchor embedding in its input
==================  ================================================================================

Each ``path`` names an objective of :mod:`dg3dlab.refiner.objectives`: its loss, its sampler and
what the network's output means.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from dg3dlab.geometry.grid import DEFAULT_NARROW_BAND


@dataclass(frozen=True)
class DiTConfig:
    """Architecture of the :class:`~dg3dlab.refiner.dit.DiT` velocity network: the VAE's token
    channels C and the state's extra channels (:attr:`state_channels` = their sum), width W, depth
    (blocks), heads, MLP ratio, the condition widths, the optional inputs and the time features."""

    latent_channels: int = 16     # C of the VAE
    width: int = 192
    depth: int = 6
    heads: int = 4
    mlp_ratio: int = 4
    image_dim: int = 128          # D of the image-prompt tokens (0: no image condition)
    coarse_condition: bool = False  # the noise → fine ablation: coarse tokens by cross-attention
    token_positions: bool = False   # add a learned embedding of the token index (off: as the release)
    n_tokens: int = 256             # only used when token_positions
    token_feature_dim: int = 0      # per-token condition added to the token input (pixel-aligned
                                    # image features; 0: none)
    extra_state_channels: int = 0   # flow-state channels beyond C (3: the anchor offsets of anchor
                                    # transport, set by the Refiner)
    time_dim: int = 256             # sinusoidal time features (DiT's frequency embedding size)

    @property
    def state_channels(self) -> int:
        """Channels of the flow state the DiT reads and returns: C + :attr:`extra_state_channels`."""
        return self.latent_channels + self.extra_state_channels


DIT_PRESETS: dict[str, DiTConfig] = {
    "smoke": DiTConfig(latent_channels=8, width=32, depth=2, heads=2, image_dim=32, n_tokens=32),
    # 4 × 128 (1.9 M parameters): ~0.2 s per batch-8 step on 2 CPU cores.
    "classroom": DiTConfig(width=128, depth=4),
    # Paper: 24 blocks, width 768, 12 heads (368 M parameters with the release's conditioning).
    "paper": DiTConfig(latent_channels=64, width=768, depth=24, heads=12, image_dim=1024,
                       n_tokens=2048),
}


@dataclass(frozen=True)
class FlowTrainConfig:
    """Optimisation and method switches of the flow.

    strategy:      token matching used to build (z0, z1) (see :mod:`dg3dlab.refiner.matching`)
    path:          the objective (a key of :data:`dg3dlab.refiner.objectives.OBJECTIVES`): "data"
                   (coarse → fine, DetailGen3D), "noise" (noise → fine, coarse by cross-attention)
                   or a diffusion path (noise → fine, coarse by cross-attention, DDIM sampling):
                   "diffusion" (ε-prediction, linear schedule), "diffusion-v" (v-prediction,
                   cosine schedule), "diffusion-v-linear"
    image:         condition on the front-view prompt image
    noise_aug_max: training noise-augmentation levels k ~ U{0..noise_aug_max} (0 disables it;
                   the noise-start paths have no z0 to augment)
    cond_dropout:  probability of replacing the image tokens by zeros (for guidance)
    pixel_aligned: also give each token the image features where its anchor projects (see
                   :mod:`dg3dlab.refiner.model`)
    transport_anchors: the flow also moves each token's anchor, coarse → fine query point (see
                   :mod:`dg3dlab.refiner.model`)
    anchor_features: add a Fourier embedding of each token's coarse anchor to its input, never
                   dropped with the prompt (meant for the noise-start paths; see
                   :mod:`dg3dlab.refiner.model`)
    anchor_frequencies: frequencies of that anchor embedding (also the pixel-aligned one's)
    adam_beta1, adam_beta2: AdamW's moment decays (:class:`dg3dlab.core.training.TrainingRun`)
    """

    steps: int = 4000
    batch_size: int = 8
    lr: float = 5e-4
    warmup: int = 200
    min_lr_ratio: float = 0.1
    weight_decay: float = 0.0
    grad_clip: float = 1.0
    bf16: bool = True
    strategy: str = "nn"
    path: str = "data"
    image: bool = True
    image_size: int = 64
    noise_aug_max: int = 400
    cond_dropout: float = 0.1
    pixel_aligned: bool = False
    transport_anchors: bool = False
    anchor_features: bool = False
    anchor_frequencies: int = 4
    adam_beta1: float = 0.9
    adam_beta2: float = 0.99
    eval_every: int = 250
    checkpoint_every: int = 250
    eval_shapes: int = 32
    eval_sampler_steps: int = 10
    seed: int = 0
    match_seed: int = 0


FLOW_TRAIN_PRESETS: dict[str, FlowTrainConfig] = {
    "smoke": FlowTrainConfig(steps=30, batch_size=4, warmup=5, eval_every=15, checkpoint_every=15,
                             eval_shapes=2, eval_sampler_steps=2, bf16=False, image_size=32,
                             pixel_aligned=True, transport_anchors=True),
    # The whole 128² prompt: the details are 1–3 pixels wide at 64².
    "classroom": FlowTrainConfig(steps=6000, image_size=128, pixel_aligned=True,
                                 transport_anchors=True),
    "paper": FlowTrainConfig(steps=200_000, batch_size=256, lr=1e-4, eval_every=5000,
                             checkpoint_every=5000),
}


VARIANTS: dict[str, dict] = {
    "full": {},
    "no-tm": {"strategy": "fps"},
    "no-image": {"image": False},
    "no-noise-aug": {"noise_aug_max": 0},
    "cross-attn": {"path": "noise"},
    "sort": {"strategy": "sort"},
    "ot": {"strategy": "ot"},
    "no-pixel": {"pixel_aligned": False},
    "fixed-anchors": {"transport_anchors": False},
    # Ours on top of a preset without it (the ablation's base is the paper's state): the flow
    # carries the anchors too. A no-op over the classroom preset, which already has it.
    "anchor-transport": {"transport_anchors": True},
    # Flow vs noise-conditioned diffusion, at the same DiT, conditioning and network evaluations.
    "diffusion": {"path": "diffusion"},
    "diffusion-v": {"path": "diffusion-v"},
    "diffusion-v-linear": {"path": "diffusion-v-linear"},
    # The noise-start rows, told which anchor each token will be decoded at.
    "cross-attn-anchored": {"path": "noise", "anchor_features": True},
    "diffusion-anchored": {"path": "diffusion", "anchor_features": True},
}


def variant_config(base: FlowTrainConfig, variant: str) -> FlowTrainConfig:
    """``base`` with the switches of the ablation variant ``variant`` (a key of :data:`VARIANTS`);
    ValueError for an unknown name."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose from {', '.join(VARIANTS)}")
    return replace(base, **VARIANTS[variant])


@dataclass(frozen=True)
class RefineSettings:
    """Inference knobs. steps: sampler steps (Euler/Heun; DDIM for a ``diffusion`` refiner, whose
    ``sampler`` must be "euler", the default, or "ddim"); guidance: CFG scale (1 = conditional only);
    noise_level: integer DDPM level added to z0 first (0 = off; the paper's option is 100);
    prompt_size: side in pixels of the prompt rendered from the input when none is given (as
    the default pair folders' front views, ``PairConfig.image_resolution``)."""

    steps: int = 10
    guidance: float = 1.0
    noise_level: int = 0
    sampler: str = "euler"
    resolution: int = 64
    n_points: int = 20_000
    seed: int = 0
    narrow_band: float | None = DEFAULT_NARROW_BAND   # exact decoder queries near the surface only (None: all)
    prompt_size: int = 128
