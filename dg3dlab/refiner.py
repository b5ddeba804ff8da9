"""The refiner: the velocity network (DiT + image encoder) and its training on latent pairs.

Variants are the paper's ablations (Table 2), each a flag of :class:`FlowTrainConfig`:

==============  ===================================================================================
``full``        token matching ``nn``, image prompt, noise augmentation, data-dependent path
``no-tm``       independent FPS on each cloud (strategy ``fps``)
``no-image``    no image condition
``no-noise-aug``  z0 used as is
``cross-attn``  noise → fine path; the coarse tokens are given through cross-attention
``sort``        Morton-sorted query sets matched by index
``ot``          optimal-assignment matching (Hungarian)
``no-pixel``    the paper's image pathway alone: cross-attention to the patch tokens, no
                pixel-aligned features (what the classroom ``full`` was until it was measured)
``fixed-anchors``  the paper's state: tokens only, decoded at the coarse query points
``anchor-transport``  the reverse, for a base without it (the ablation's): the anchors move too
==============  ===================================================================================

**Pixel-aligned image features** (``pixel_aligned``, our addition, on in the classroom and smoke
presets; the paper has none): besides
cross-attention to the prompt's patch tokens, each token gets the image features sampled where its
anchor point (the coarse query point it was encoded at) projects into the front view, plus a
Fourier embedding of that point, added to its input. A from-scratch image encoder trained on a few
hundred shapes through cross-attention alone learns to ignore the image (measured:
``scripts/image_prompt_use.py``); telling each token where it sits in the picture removes the
need to learn that correspondence.

**Anchor transport** (``transport_anchors``, our addition, on in the classroom and smoke presets):
the local VAE decoder reads each token at its anchor, and z1 was encoded at the *fine* query
point while a refined latent is decoded at the *coarse* one (matched ``nn``: the nearest coarse
point, ~0.017 away). Decoding the true z1 at the coarse anchors already costs a quarter of the
gain (``scripts/anchor_ceiling.py``). With this switch the flow's state carries, per token, three
more channels: the anchor's offset from its coarse query point (0 at t = 0, fine − coarse at
t = 1), and the refined latent is decoded at the moved anchors (:meth:`Refiner.from_state`).

Latents are scaled by one number (1 / std of the training z1) so the flow sees unit-scale
tokens; the scale is stored in the checkpoint. The VAE is not stored: the checkpoint records
its weights' sha256 and refuses a different VAE.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .checkpoint import load_checkpoint, load_state_strict, weights_digest
from .distributed import global_size, is_main_process, keep_local, main_process_first, randn_local
from .errors import CheckpointError
from .flow import SAMPLERS, NoiseSchedule, flow_matching_loss, guided, interpolate
from .geometry.render import front_camera
from .latents import LatentPairs, encode_pairs
from .models.dit import DIT_PRESETS, DiT, DiTConfig
from .models.embedding import FourierEmbedding
from .models.image_encoder import PatchImageEncoder, project_to_image
from .models.vae import VecSetVAE
from .train import TrainingRun, TrainResult


@dataclass(frozen=True)
class FlowTrainConfig:
    """Optimisation and method switches of the flow.

    strategy:      token matching used to build (z0, z1) (see :mod:`dg3dlab.matching`)
    path:          "data" (coarse → fine, DetailGen3D) or "noise" (noise → fine, coarse by cross-attention)
    image:         condition on the front-view prompt image
    noise_aug_max: training noise-augmentation levels k ~ U{0..noise_aug_max} (0 disables it)
    cond_dropout:  probability of replacing the image tokens by zeros (for guidance)
    pixel_aligned: also give each token the image features where its anchor projects (see above)
    transport_anchors: the flow also moves each token's anchor, coarse → fine query point (see above)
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
}


def variant_config(base: FlowTrainConfig, variant: str) -> FlowTrainConfig:
    if variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; choose from {', '.join(VARIANTS)}")
    return replace(base, **VARIANTS[variant])


# ------------------------------------------------------------------ the model

@dataclass
class ImagePrompt:
    """What the flow sees of a prompt image: patch tokens for cross-attention (B, P, D) and, for a
    pixel-aligned refiner, per-token features (B, M, F). All zeros = the unconditional input."""

    tokens: torch.Tensor
    pixel: torch.Tensor | None = None

    def masked(self, keep: torch.Tensor) -> ImagePrompt:
        """Rows where ``keep`` (B,) is False become unconditional (condition dropout)."""
        k = keep.to(self.tokens.dtype)[:, None, None]                              # (B, 1, 1)
        return ImagePrompt(self.tokens * k, None if self.pixel is None else self.pixel * k)

    def unconditional(self) -> ImagePrompt:
        return ImagePrompt(torch.zeros_like(self.tokens),
                           None if self.pixel is None else torch.zeros_like(self.pixel))


class Refiner(nn.Module):
    """DiT velocity network + (optional) image encoder + the latent (and anchor-offset) scale.

    The flow's *state* is the scaled latent (B, M, C), or with ``transport_anchors`` the scaled
    latent and the scaled anchor offsets (B, M, C + 3); :meth:`to_state` / :meth:`from_state`
    convert. ``dit_config.latent_channels`` is the VAE's C."""

    anchor_frequencies = 4   # Fourier embedding of a token's anchor point (pixel-aligned only)

    def __init__(self, dit_config: DiTConfig, image: bool = True, image_size: int = 64,
                 path: str = "data", pixel_aligned: bool = False, transport_anchors: bool = False):
        super().__init__()
        self.latent_channels = dit_config.latent_channels
        self.transport_anchors = bool(transport_anchors)
        if path not in ("data", "noise"):
            raise ValueError(f"path must be 'data' or 'noise', got {path!r}")
        self.pixel_aligned = bool(pixel_aligned and image)
        self.anchor_embedding = FourierEmbedding(self.anchor_frequencies)
        image_encoder = PatchImageEncoder(dit_config.image_dim, image_size) if image else None
        token_dim = (image_encoder.pixel_dim + self.anchor_embedding.out_dim
                     if self.pixel_aligned else 0)
        dit_config = replace(dit_config, image_dim=dit_config.image_dim if image else 0,
                             coarse_condition=path == "noise", token_feature_dim=token_dim,
                             latent_channels=self.latent_channels + 3 * self.transport_anchors)
        self.path = path
        self.dit = DiT(dit_config)
        self.image_encoder = image_encoder
        self.camera = front_camera()   # the prompt's camera (pairs.front_image)
        self.register_buffer("latent_scale", torch.ones(()))
        if self.transport_anchors:   # 1 / std of the training offsets (fine − coarse query point)
            self.register_buffer("anchor_scale", torch.ones(()))

    def to_state(self, z: torch.Tensor, anchor_offset: torch.Tensor | None = None) -> torch.Tensor:
        """VAE latent (B, M, C) (+ anchor offsets (B, M, 3), unit box; default 0) → flow state."""
        state = z * self.latent_scale                                              # (B, M, C)
        if not self.transport_anchors:
            return state
        if anchor_offset is None:
            anchor_offset = torch.zeros(*z.shape[:-1], 3, dtype=z.dtype, device=z.device)
        return torch.cat([state, anchor_offset.to(z.dtype) * self.anchor_scale], -1)  # (B, M, C+3)

    def from_state(self, state: torch.Tensor, anchors: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """Flow state (B, M, C[+3]) + the coarse anchors (B, M, 3) → (VAE latent (B, M, C), the
        anchors to decode it at (B, M, 3): moved by the state's offsets when transported)."""
        c = self.latent_channels
        z = state[..., :c] / self.latent_scale                                     # (B, M, C)
        if not self.transport_anchors:
            return z, anchors
        return z, anchors.to(state.dtype) + state[..., c:] / self.anchor_scale     # (B, M, 3)

    @property
    def uses_image(self) -> bool:
        return self.image_encoder is not None

    def encode_images(self, images: torch.Tensor | None,
                      anchors: torch.Tensor | None = None) -> ImagePrompt | None:
        """(B, H, W, 3) uint8 prompts (+ the tokens' anchor points (B, M, 3), unit box, needed when
        pixel-aligned) → :class:`ImagePrompt` (None without an image encoder or images)."""
        if self.image_encoder is None or images is None:
            return None
        maps = self.image_encoder.feature_maps(images)
        tokens = self.image_encoder.tokens(maps)                                   # (B, P, D)
        if not self.pixel_aligned:
            return ImagePrompt(tokens)
        if anchors is None:
            raise ValueError("a pixel-aligned refiner needs the tokens' anchor points")
        anchors = anchors.to(tokens.dtype).expand(len(tokens), -1, -1)             # (B, M, 3)
        uv = project_to_image(anchors, self.camera)                                # (B, M, 2)
        pixel = torch.cat([self.image_encoder.pixel_features(maps, uv),
                           self.anchor_embedding(anchors)], dim=-1)                # (B, M, F)
        return ImagePrompt(tokens, pixel)

    def velocity(self, z: torch.Tensor, t: torch.Tensor, prompt: ImagePrompt | torch.Tensor | None,
                 coarse: torch.Tensor | None, guidance: float = 1.0) -> torch.Tensor:
        """v(z, t) on flow states (B, M, C[+3]) (:meth:`to_state`); ``guidance`` ≠ 1 applies classifier-free guidance.
        ``prompt``: from :meth:`encode_images` (a bare (B, P, D) tensor is read as patch tokens)."""
        if isinstance(prompt, torch.Tensor):
            prompt = ImagePrompt(prompt)
        coarse_tokens = coarse if self.path == "noise" else None

        def dit(p: ImagePrompt | None) -> torch.Tensor:
            if p is None:
                return self.dit(z, t, None, coarse_tokens)                        # (B, M, C)
            return self.dit(z, t, p.tokens, coarse_tokens, p.pixel)                # (B, M, C)

        v = dit(prompt)                                                            # (B, M, C)
        if guidance != 1.0 and prompt is not None:
            v = guided(v, dit(prompt.unconditional()), guidance)                   # (B, M, C)
        return v

    def source(self, z0: torch.Tensor, noise_level: int | torch.Tensor = 0,
               generator: torch.Generator | None = None,
               schedule: NoiseSchedule = NoiseSchedule()) -> torch.Tensor:
        """Where sampling starts, on flow states: the (noise-augmented) coarse latent, or pure
        noise for the noise → fine path."""
        if self.path == "noise":
            return randn_local(z0.shape, generator=generator, device=z0.device, dtype=z0.dtype)
        level = torch.as_tensor(noise_level)
        if level.numel() == 1 and int(level) == 0:
            return z0
        return schedule.augment(z0, level, generator)


def build_refiner(dit_preset: str | DiTConfig, cfg: FlowTrainConfig, latent_channels: int,
                  n_tokens: int) -> Refiner:
    dit_config = DIT_PRESETS[dit_preset] if isinstance(dit_preset, str) else dit_preset
    dit_config = replace(dit_config, latent_channels=latent_channels, n_tokens=n_tokens)
    return Refiner(dit_config, image=cfg.image, image_size=cfg.image_size, path=cfg.path,
                   pixel_aligned=cfg.pixel_aligned, transport_anchors=cfg.transport_anchors)


# ------------------------------------------------------------------ training

def _batch(lp: LatentPairs, idx: np.ndarray, model: Refiner, device) -> dict[str, torch.Tensor]:
    """Rows ``idx`` as flow states: z0 (coarse, anchor offset 0), z1 (fine, offset fine − coarse
    query point), the prompts and the coarse anchors."""
    def tensor(a):
        return torch.from_numpy(a[idx]).to(device)

    anchors = tensor(lp.coarse_queries)                                          # (B, M, 3)
    with torch.no_grad():
        return {"z0": model.to_state(tensor(lp.z0)),
                "z1": model.to_state(tensor(lp.z1), tensor(lp.fine_queries) - anchors),
                "images": tensor(lp.images), "anchors": anchors}


def flow_loss(model: Refiner, batch: dict[str, torch.Tensor], cfg: FlowTrainConfig,
              rng: np.random.Generator, gen: torch.Generator) -> torch.Tensor:
    """One rectified-flow loss: draw t, noise level and condition dropout from ``rng``/``gen``."""
    z0, z1 = batch["z0"], batch["z1"]                                             # (B, M, C)
    b = global_size(z0.shape[0])   # draws are made for the global batch (see .distributed)
    level = (torch.from_numpy(keep_local(rng.integers(0, cfg.noise_aug_max + 1, b)))
             if cfg.noise_aug_max else 0)                                        # (B,)
    src = model.source(z0, level, gen)                                           # (B, M, C)
    t = torch.from_numpy(keep_local(rng.random(b))).to(z0.device, z0.dtype)      # (B,)
    z_t, target = interpolate(src, z1, t)                                        # (B, M, C) × 2
    prompt = model.encode_images(batch["images"], batch.get("anchors"))         # or None
    if prompt is not None and cfg.cond_dropout:
        keep = torch.from_numpy(keep_local(rng.random(b)) >= cfg.cond_dropout).to(z0.device)
        prompt = prompt.masked(keep)                                             # zeros = unconditional
    v = model.velocity(z_t, t, prompt, z0)                                       # (B, M, C)
    return flow_matching_loss(v, target)


@torch.no_grad()
def sample_latents(model: Refiner, z0: torch.Tensor, images: torch.Tensor | None, steps: int,
                   guidance: float = 1.0, noise_level: int = 0, sampler: str = "euler",
                   seed: int = 0, progress: bool = False, anchors: torch.Tensor | None = None):
    """Coarse flow states (B, M, C[+3]) (:meth:`Refiner.to_state`; + their anchor points
    (B, M, 3), needed by a pixel-aligned refiner) → the flow's trajectory of states
    (:class:`dg3dlab.flow.Trajectory`); :meth:`Refiner.from_state` gives what to decode."""
    gen = torch.Generator(device=z0.device).manual_seed(seed)
    prompt = model.encode_images(images, anchors)
    start = model.source(z0, noise_level, gen)
    return SAMPLERS[sampler](lambda z, t: model.velocity(z, t, prompt, z0, guidance), start, steps,
                             progress=progress)


@torch.no_grad()
def latent_eval(model: Refiner, lp: LatentPairs, cfg: FlowTrainConfig, device) -> dict:
    """Cheap held-out numbers in latent space: mean ‖z − z1‖² of the refined vs the coarse latent
    (scaled token channels); with anchor transport also the mean anchor error (unit box)."""
    model.eval()
    n = min(cfg.eval_shapes, len(lp))
    batch = _batch(lp, np.arange(n), model, device)
    traj = sample_latents(model, batch["z0"], batch["images"], cfg.eval_sampler_steps,
                          seed=cfg.seed, anchors=batch["anchors"])
    c = model.latent_channels
    refined = float((traj.final - batch["z1"])[..., :c].pow(2).mean())
    coarse = float((batch["z0"] - batch["z1"])[..., :c].pow(2).mean())
    out = {"latent_mse_refined": refined, "latent_mse_coarse": coarse,
           "latent_mse_ratio": refined / max(coarse, 1e-12), "straightness": traj.straightness()}
    if model.transport_anchors:
        fine_anchors = model.from_state(batch["z1"], batch["anchors"])[1]
        moved = model.from_state(traj.final, batch["anchors"])[1]
        out["anchor_error"] = float((moved - fine_anchors).norm(dim=-1).mean())
        out["anchor_error_coarse"] = float((batch["anchors"] - fine_anchors).norm(dim=-1).mean())
    model.train()
    return out


def set_scales(model: Refiner, train_lp: LatentPairs) -> None:
    """Latent scale = 1 / std of the training z1; anchor scale = 1 / std of the training anchor
    offsets (fine − coarse query point), so every state channel has unit scale."""
    model.latent_scale.fill_(1.0 / max(float(train_lp.z1.std()), 1e-6))
    if model.transport_anchors:
        offsets = train_lp.fine_queries - train_lp.coarse_queries
        model.anchor_scale.fill_(1.0 / max(float(offsets.std()), 1e-6))


def train_flow(out: str | Path, vae: VecSetVAE, data_root: str | Path, cfg: FlowTrainConfig,
               dit_preset: str | DiTConfig = "classroom", variant: str = "full",
               resume: bool = False, device: str = "cpu", progress: bool = True,
               stop_after: int | None = None, extra_eval=None) -> TrainResult:
    """Train the flow of ``variant`` on latent pairs of ``data_root`` encoded by ``vae``.

    Checkpoints (weights + configs + latent scale + VAE sha256) go to ``out``; the resumable
    state (optimiser, scheduler, step, history) beside it. Every random choice of step k comes
    from generators seeded by (seed, k), so ``resume`` reproduces an uninterrupted run.
    ``extra_eval(model)`` → dict adds numbers to every periodic evaluation (the ablation's
    Chamfer curve).
    """
    vae = vae.to(device).eval()
    vae_id = weights_digest(vae)
    with main_process_first():   # under torchrun: one process fills the latent cache
        train_lp = encode_pairs(vae, data_root, "train", cfg.strategy, seed=cfg.match_seed,
                                progress=progress and is_main_process())
        held_lp = encode_pairs(vae, data_root, "heldout", cfg.strategy, seed=cfg.match_seed,
                               max_pairs=cfg.eval_shapes, progress=progress and is_main_process())
    torch.manual_seed(cfg.seed)
    model = build_refiner(dit_preset, cfg, vae.config.latent_channels, vae.config.n_tokens).to(device)
    set_scales(model, train_lp)
    run = TrainingRun(out, "flow", model, cfg,
                      identity={"train_config": asdict(cfg), "dit_config": asdict(model.dit.config),
                                "vae_sha256": vae_id},
                      info={"variant": variant, "vae_config": asdict(vae.config),
                            "data": {"root": str(data_root), "n_train": len(train_lp),
                                     "latents": train_lp.summary()}},
                      device=device)
    if resume:
        run.resume()
    def step_loss(rng, gen):
        rows = keep_local(rng.integers(0, len(train_lp), cfg.batch_size))
        batch = _batch(train_lp, rows, model, device)
        loss = flow_loss(model, batch, cfg, rng, gen)
        return loss, float(loss.detach()), {}

    def evaluate():
        return {**latent_eval(model, held_lp, cfg, device), **(extra_eval(model) if extra_eval else {})}

    return run.run(step_loss, evaluate, "train_loss", progress, stop_after,
                   desc=f"train-flow {variant}")


def build_refiner_from_checkpoint(path: str | Path, vae: VecSetVAE | None = None,
                                  device: str = "cpu") -> tuple[Refiner, dict]:
    """A trained :class:`Refiner` (eval mode) and its payload; checks it was made for ``vae``."""
    payload = load_checkpoint(path, "flow", map_location=device,
                              required=("train_config", "dit_config", "vae_sha256"))
    try:
        cfg = FlowTrainConfig(**payload["train_config"])
        dit_config = DiTConfig(**payload["dit_config"])
    except TypeError as exc:
        raise CheckpointError(f"{path}: config does not fit this version ({exc})") from None
    if vae is not None and weights_digest(vae) != payload["vae_sha256"]:
        raise CheckpointError(f"{path}: this refiner was trained on another VAE "
                              f"(sha256 {payload['vae_sha256'][:12]}…, given {weights_digest(vae)[:12]}…)")
    model = Refiner(replace(dit_config, latent_channels=dit_config.latent_channels
                            - 3 * cfg.transport_anchors),
                    image=cfg.image, image_size=cfg.image_size, path=cfg.path,
                    pixel_aligned=cfg.pixel_aligned, transport_anchors=cfg.transport_anchors
                    ).to(device)
    load_state_strict(model, payload["model"], path)
    return model.eval(), payload
