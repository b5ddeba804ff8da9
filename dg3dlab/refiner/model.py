"""The refiner model: :class:`Refiner` (the network, DiT + image encoder, its objective and the flow
states it moves), the :class:`ImagePrompt` it is conditioned on, and its one builder from configs
(:func:`build_refiner`), which also serves checkpoints (:func:`build_refiner_from_checkpoint`).

Variants are the paper's ablations (Table 2), each a flag of
:class:`~dg3dlab.refiner.config.FlowTrainConfig` (the table of variants is in
:mod:`dg3dlab.refiner.config`).

**Pixel-aligned image features** (``pixel_aligned``, our addition, on in the classroom and smoke
presets; the paper has none): besides cross-attention to the prompt's patch tokens, each token gets
the image features sampled where its anchor point (the coarse query point it was encoded at)
projects into the front view, plus a Fourier embedding of that point, added to its input. A
from-scratch image encoder trained on a few hundred shapes through cross-attention alone learns to
ignore the image (measured: ``research/image_prompt_use.py``); telling each token where it sits in
the picture removes the need to learn that correspondence.

**Anchor transport** (``transport_anchors``, our addition, on in the classroom and smoke presets):
the local VAE decoder reads each token at its anchor, and z1 was encoded at the *fine* query point
while a refined latent is decoded at the *coarse* one (matched ``nn``: the nearest coarse point,
~0.017 away). Decoding the true z1 at the coarse anchors already costs a quarter of the gain
(``research/anchor_ceiling.py``). With this switch the flow's state carries, per token, three more
channels: the anchor's offset from its coarse query point (0 at t = 0, fine − coarse at t = 1), and
the refined latent is decoded at the moved anchors (:meth:`Refiner.from_state`).

**Objectives** (``path``): which path the state follows, what the network's output means and
how it is sampled are the objective's (:mod:`dg3dlab.refiner.objectives`: the data-dependent
flow of DetailGen3D, the noise-start flow, noise-conditioned diffusion); :attr:`Refiner.objective`
holds it. An objective that starts from noise also reads the coarse states (B, M, C[+3], anchor
offsets 0) as M extra cross-attention tokens.

Every objective also cross-attends to the prompt's patch tokens (``image``) and, pixel-aligned,
adds the image features at token i's anchor and a Fourier embedding of that anchor to token i's
input; both are zeros when the prompt is dropped (condition dropout, the unconditional half of
guidance).

**Anchor features** (``anchor_features``, our addition, meant for the noise-start paths): a pure
noise token carries no hint of which anchor it will be decoded at, while the VAE decoder is local
(each query reads the tokens whose anchors are nearest). With this switch a Fourier embedding
(``anchor_frequencies`` frequencies, the pixel-aligned one's) of token i's coarse
anchor is concatenated to the per-token features, so it reaches token i's input through the same
linear layer as the pixel-aligned features; unlike those it belongs to no prompt and is never
dropped. With anchor transport it is the *coarse* anchor (fixed over the path; the moving offset is
in the state).

Latents are scaled by one number (1 / std of the training z1) so the flow sees unit-scale tokens;
the scale is stored in the checkpoint. The VAE is not stored: the checkpoint records its weights'
sha256 and refuses a different VAE. The stored :class:`DiTConfig` has the VAE's C as
``latent_channels`` and the anchor offsets as ``extra_state_channels``; checkpoints written before
that field existed stored C + 3 as ``latent_channels`` and are converted on loading.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

import torch
from torch import nn

from dg3dlab.core.checkpoint import load_checkpoint, load_state_strict, weights_digest
from dg3dlab.core.errors import CheckpointError
from dg3dlab.geometry.render import front_camera
from dg3dlab.nn.embedding import FourierEmbedding
from dg3dlab.refiner.config import DIT_PRESETS, DiTConfig, FlowTrainConfig
from dg3dlab.refiner.dit import DiT
from dg3dlab.refiner.flow import guided
from dg3dlab.refiner.image_encoder import PatchImageEncoder, project_to_image
from dg3dlab.refiner.objectives import get_objective
from dg3dlab.vae.model import VecSetVAE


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
        """The same prompt with every tensor zeroed: the unconditional input of guidance."""
        return ImagePrompt(torch.zeros_like(self.tokens),
                           None if self.pixel is None else torch.zeros_like(self.pixel))


class Refiner(nn.Module):
    """DiT network + (optional) image encoder + its objective + the latent (and anchor-offset) scale.

    The flow's *state* is the scaled latent (B, M, C), or with ``transport_anchors`` the scaled
    latent and the scaled anchor offsets (B, M, C + 3) (:attr:`state_channels`); :meth:`to_state`
    / :meth:`from_state` convert. ``dit_config.latent_channels`` is the VAE's C. ``path`` is a key
    of :data:`~dg3dlab.refiner.objectives.OBJECTIVES` (kept as ``path``; its objective is
    ``objective``); ``anchor_features`` adds a Fourier embedding (``anchor_frequencies``
    frequencies) of the anchor to every token's input (module docstring)."""

    def __init__(self, dit_config: DiTConfig, image: bool = True, image_size: int = 64,
                 path: str = "data", pixel_aligned: bool = False, transport_anchors: bool = False,
                 anchor_features: bool = False, anchor_frequencies: int = 4):
        super().__init__()
        self.latent_channels = dit_config.latent_channels
        self.transport_anchors = bool(transport_anchors)
        self.objective = get_objective(path)
        self.path = self.objective.name
        self.pixel_aligned = bool(pixel_aligned and image)
        self.anchor_features = bool(anchor_features)
        self.anchor_frequencies = int(anchor_frequencies)
        self.anchor_embedding = FourierEmbedding(self.anchor_frequencies)
        image_encoder = PatchImageEncoder(dit_config.image_dim, image_size) if image else None
        self.prompt_feature_dim = (image_encoder.pixel_dim + self.anchor_embedding.out_dim
                                   if self.pixel_aligned else 0)   # per-token prompt features
        token_dim = self.prompt_feature_dim + self.anchor_embedding.out_dim * self.anchor_features
        dit_config = replace(dit_config, image_dim=dit_config.image_dim if image else 0,
                             coarse_condition=self.objective.starts_from_noise,
                             token_feature_dim=token_dim,
                             extra_state_channels=3 * self.transport_anchors)
        self.dit = DiT(dit_config, time_scale=self.objective.schedule.n_levels)
        self.image_encoder = image_encoder
        self.camera = front_camera()   # the prompt's camera (dg3dlab.data.pairs.front_image)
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
    def state_channels(self) -> int:
        """Channels of the flow state: C, + 3 anchor-offset channels with ``transport_anchors``."""
        return self.dit.config.state_channels

    @property
    def uses_image(self) -> bool:
        """True if the refiner has an image encoder, i.e. is conditioned on a prompt image."""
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

    def predict(self, z: torch.Tensor, t: torch.Tensor, prompt: ImagePrompt | torch.Tensor | None,
                coarse: torch.Tensor | None, guidance: float = 1.0,
                anchors: torch.Tensor | None = None) -> torch.Tensor:
        """The network's output on flow states (B, M, C[+3]) (:meth:`to_state`), t (B,) →
        (B, M, C[+3]), meaning what ``objective.output`` says: the velocity v(z, t) ("velocity"),
        the noise ε̂(x_k, k) ("noise", t = k / n_levels) or the diffusion v̂ ("v"). ``guidance`` ≠ 1
        applies classifier-free guidance (to that output). ``prompt``: from :meth:`encode_images` (a bare
        (B, P, D) tensor is read as patch tokens); ``coarse``: the coarse states (B, M, C[+3]),
        read by the objectives that start from noise only; ``anchors``: the tokens' coarse anchor
        points (B, M, 3), read with ``anchor_features`` only."""
        if isinstance(prompt, torch.Tensor):
            prompt = ImagePrompt(prompt)
        coarse_tokens = coarse if self.objective.starts_from_noise else None
        anchor = self._anchor_features(anchors, z)                                # (B, M, A) or None

        def dit(p: ImagePrompt | None) -> torch.Tensor:
            if p is None:
                return self.dit(z, t, None, coarse_tokens,
                                self._token_features(None, anchor, z))            # (B, M, C)
            return self.dit(z, t, p.tokens, coarse_tokens,
                            self._token_features(p.pixel, anchor, z))             # (B, M, C)

        v = dit(prompt)                                                            # (B, M, C)
        if guidance != 1.0 and prompt is not None:
            v = guided(v, dit(prompt.unconditional()), guidance)                   # (B, M, C)
        return v

    def velocity(self, z: torch.Tensor, t: torch.Tensor, prompt: ImagePrompt | torch.Tensor | None,
                 coarse: torch.Tensor | None, guidance: float = 1.0,
                 anchors: torch.Tensor | None = None) -> torch.Tensor:
        """:meth:`predict` under the flows' name for it (B, M, C[+3]); on an objective whose
        ``output`` is "noise" or "v" (the diffusion paths) it is ε̂ or v̂, not a flow velocity."""
        return self.predict(z, t, prompt, coarse, guidance, anchors)

    def _anchor_features(self, anchors: torch.Tensor | None, z: torch.Tensor
                         ) -> torch.Tensor | None:
        """The anchor embedding (B, M, A) of the coarse anchors (B or 1, M, 3), or None without
        ``anchor_features``."""
        if not self.anchor_features:
            return None
        if anchors is None:
            raise ValueError("a refiner with anchor features needs the tokens' anchor points")
        anchors = anchors.to(z.dtype).expand(z.shape[0], -1, -1)                    # (B, M, 3)
        return self.anchor_embedding(anchors)                                      # (B, M, A)

    def _token_features(self, pixel: torch.Tensor | None, anchor: torch.Tensor | None,
                        z: torch.Tensor) -> torch.Tensor | None:
        """The DiT's per-token features: the pixel-aligned ones (zeros when absent) followed by the
        anchor embedding; the pixel-aligned ones alone (or None) without anchor features."""
        if anchor is None:
            return pixel
        if not self.pixel_aligned:
            return anchor                                                          # (B, M, A)
        if pixel is None:
            pixel = torch.zeros(*z.shape[:-1], self.prompt_feature_dim, dtype=anchor.dtype,
                                device=anchor.device)                              # (B, M, F)
        return torch.cat([pixel.to(anchor.dtype), anchor], dim=-1)                 # (B, M, F + A)

    def source(self, z0: torch.Tensor, noise_level: int | torch.Tensor = 0,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """Where sampling starts, on flow states (B, M, C[+3]) (:meth:`Objective.source`): the
        coarse states z0 noise-augmented to ``noise_level`` (0: as they are), or pure noise
        N(0, I) on every state channel for an objective that starts from noise (which ignores
        ``noise_level``)."""
        return self.objective.source(self, z0, noise_level, generator)             # (B, M, C)


def build_refiner(dit_preset: str | DiTConfig, cfg: FlowTrainConfig,
                  latent_channels: int | None = None, n_tokens: int | None = None) -> Refiner:
    """An untrained :class:`Refiner` with ``cfg``'s switches (the one place they reach the model,
    for training and for loading); its DiT from a preset name or a :class:`DiTConfig`, sized to
    the VAE's ``latent_channels`` (C) and ``n_tokens`` (M) (None: the config's own)."""
    dit_config = DIT_PRESETS[dit_preset] if isinstance(dit_preset, str) else dit_preset
    sizes = {"latent_channels": latent_channels, "n_tokens": n_tokens}
    dit_config = replace(dit_config, **{k: v for k, v in sizes.items() if v is not None})
    return Refiner(dit_config, image=cfg.image, image_size=cfg.image_size, path=cfg.path,
                   pixel_aligned=cfg.pixel_aligned, transport_anchors=cfg.transport_anchors,
                   anchor_features=cfg.anchor_features, anchor_frequencies=cfg.anchor_frequencies)


def stored_dit_config(stored: dict, cfg: FlowTrainConfig) -> DiTConfig:
    """A checkpoint's ``dit_config`` dict → :class:`DiTConfig` with the VAE's C as
    ``latent_channels``. Checkpoints written before ``extra_state_channels`` existed stored the
    state width there (C + 3 with ``cfg.transport_anchors``): the anchor channels are taken off."""
    if "extra_state_channels" not in stored:
        stored = {**stored, "latent_channels": stored["latent_channels"]
                  - 3 * cfg.transport_anchors}
    return DiTConfig(**stored)


def build_refiner_from_checkpoint(path: str | Path, vae: VecSetVAE | None = None,
                                  device: str = "cpu") -> tuple[Refiner, dict]:
    """A trained :class:`Refiner` (eval mode) and its payload; checks it was made for ``vae``."""
    payload = load_checkpoint(path, "flow", map_location=device,
                              required=("train_config", "dit_config", "vae_sha256"))
    try:
        cfg = FlowTrainConfig(**payload["train_config"])
        dit_config = stored_dit_config(payload["dit_config"], cfg)
    except TypeError as exc:
        raise CheckpointError(f"{path}: config does not fit this version ({exc})") from None
    if vae is not None and weights_digest(vae) != payload["vae_sha256"]:
        raise CheckpointError(f"{path}: this refiner was trained on another VAE "
                              f"(sha256 {payload['vae_sha256'][:12]}…, given {weights_digest(vae)[:12]}…)")
    model = build_refiner(dit_config, cfg).to(device)
    load_state_strict(model, payload["model"], path)
    return model.eval(), payload
