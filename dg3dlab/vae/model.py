"""The VecSet VAE: the state space DetailGen3D's flow lives in (3DShape2VecSet / TripoSG style).

Read top to bottom:

1. **Query points.** M points X0 are picked from the N input surface points X: a random subset
   of oversample·M, then farthest point sampling (:func:`two_stage_downsample`). Token i is
   *anchored* to X0[i]: it is what the encoder learned about the surface around that point.
2. **Encode.** Each X0[i] (Fourier-embedded) is a query that cross-attends to all of X
   (embedded xyz, plus normals as TripoSG). Optional self-attention, then a linear map gives a
   Gaussian (mean, logvar) of C channels per token; z = mean + σ·ε.
3. **Decode.** z is lifted back to the model width and mixed by self-attention blocks.
4. **Query.** Any 3D point (Fourier-embedded) cross-attends to the decoded tokens and a small
   head returns its signed distance (negative inside).

There is no positional embedding of the token *index* anywhere: the token axis is a set, and
with explicit X0 permuting the query points permutes the tokens identically. This is the
correspondence DetailGen3D relies on (coarse and fine latents encoded with the same X0).

Shapes: B batch, N surface points, M tokens, C latent channels, W width, Q SDF queries.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np
import torch
from torch import nn

from dg3dlab.core.distributed import randn_local, spawn_local
from dg3dlab.geometry.sampling import morton_order, two_stage_downsample
from dg3dlab.nn.attention import (CrossAttentionBlock, LocalCrossAttentionBlock, SelfAttentionBlock,
                                  knn_index, knn_mask)
from dg3dlab.nn.embedding import FourierEmbedding
from dg3dlab.vae.config import VAE_PRESETS, VAEConfig



LOGVAR_RANGE = (-30.0, 20.0)
DEFAULT_QUERY_CHUNK = 4096   # measured fastest on 2 CPU cores (8192: ~1.3× slower, 65,536: cache misses)



def _gaussian_kl(mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """Per-element KL(N(mean, e^logvar) || N(0, 1)) = ½(mean² + e^logvar − 1 − logvar)."""
    return 0.5 * (mean.pow(2) + logvar.exp() - 1.0 - logvar)



@dataclass
class Encoded:
    """What :meth:`VecSetVAE.encode` returns: the latent, its Gaussian and the tokens' anchors."""

    z: torch.Tensor             # (B, M, C) sampled (or mean) latent
    mean: torch.Tensor          # (B, M, C)
    logvar: torch.Tensor        # (B, M, C)
    query_points: torch.Tensor  # (B, M, 3) the X0 each token is anchored to

    def kl(self) -> torch.Tensor:
        """Scalar: KL to N(0, 1), averaged over batch, tokens and channels (per element)."""
        return _gaussian_kl(self.mean, self.logvar).mean()



@dataclass
class VAEOutput:
    """What :meth:`VecSetVAE.forward` returns: predicted SDF values and the encoding behind them."""

    sdf: torch.Tensor           # (B, Q) predicted signed distance at the SDF queries
    encoded: Encoded



class VecSetVAE(nn.Module):
    """The VecSet VAE of the module docstring, built from a :class:`VAEConfig`: surface points
    (B, N, 3) → latent tokens (B, M, C) anchored at query points X0 → SDF (negative inside) at
    any (B, Q, 3) unit-box positions.

    With ``decoder_attention="local"`` each SDF query attends only to the tokens of its k nearest
    anchors, with its offset from them encoded (:class:`LocalCrossAttentionBlock`), instead of to
    all M (the paper). Measured on 2 CPU cores, the global decoder needed 12 000 steps to reach the
    held-out SDF error (0.0047) the local one reaches in 4 000: hence the classroom preset's choice.
    """

    def __init__(self, config: VAEConfig):
        super().__init__()
        self.config = config
        w, c = config.width, config.latent_channels
        self.embed = FourierEmbedding(config.n_frequencies)
        point_features = self.embed.out_dim + (3 if config.use_normals else 0)

        # Encoder: X0 queries → cross-attention to X → (self-attention) → (mean, logvar).
        self.encoder_query_proj = nn.Linear(self.embed.out_dim, w)
        self.encoder_point_proj = nn.Linear(point_features, w)
        self.encoder_cross = CrossAttentionBlock(w, config.heads)
        self.encoder_self = nn.ModuleList(
            SelfAttentionBlock(w, config.heads) for _ in range(config.encoder_self_layers))
        self.encoder_norm = nn.LayerNorm(w)
        self.to_moments = nn.Linear(w, 2 * c)

        # Decoder: z → width → self-attention blocks.
        self.decoder_in = nn.Linear(c, w)
        self.decoder_self = nn.ModuleList(
            SelfAttentionBlock(w, config.heads) for _ in range(config.decoder_self_layers))

        # Query: embedded positions → cross-attention to the tokens → head → SDF.
        self.query_proj = nn.Linear(self.embed.out_dim, w)
        if config.decoder_attention == "global":
            self.query_cross = CrossAttentionBlock(w, config.heads)
        elif config.decoder_attention == "local":
            self.query_cross = LocalCrossAttentionBlock(w, config.heads, config.decoder_neighbours,
                                                        window=config.decoder_window)
        else:
            raise ValueError(f"decoder_attention must be 'global' or 'local', "
                             f"got {config.decoder_attention!r}")
        head: list[nn.Module] = [nn.LayerNorm(w)]
        if config.decoder_mlp:
            head += [nn.Linear(w, w), nn.GELU()]
        head.append(nn.Linear(w, 1))
        self.sdf_head = nn.Sequential(*head)
        nn.init.zeros_(self.sdf_head[-1].bias)

    # --- 1. query points -------------------------------------------------------------------
    @torch.no_grad()
    def select_query_points(self, points: torch.Tensor, seed: int | None = None) -> torch.Tensor:
        """(B, N, 3) → (B, M, 3): per shape, a random oversample·M subset, then FPS to M.

        An int ``seed`` makes the choice reproducible (each batch item gets its own stream
        spawned from it); ``None`` draws fresh randomness (training-time augmentation).
        """
        m = self.config.n_tokens
        streams = spawn_local(seed, points.shape[0])   # item i of a global batch: stream i
        cloud = points.detach().to("cpu", torch.float32).numpy()                # (B, N, 3)
        index = np.stack([two_stage_downsample(cloud[b], m, self.config.oversample,
                                               seed=np.random.default_rng(streams[b]))
                          for b in range(len(cloud))])                          # (B, M)
        index = torch.from_numpy(index).to(points.device)                       # (B, M)
        return torch.gather(points, 1, index[..., None].expand(-1, -1, 3))      # (B, M, 3)

    # --- 2. encode -------------------------------------------------------------------------
    def encode(self, points: torch.Tensor, normals: torch.Tensor | None = None,
               query_points: torch.Tensor | None = None, sample: bool = True,
               generator: torch.Generator | None = None,
               query_seed: int | None = None) -> Encoded:
        """Surface points (B, N, 3) (+ normals (B, N, 3) when ``use_normals``) → :class:`Encoded`.

        ``query_points`` (B, M, 3) default to :meth:`select_query_points` with ``query_seed``.
        ``normals`` are ignored by a model built with ``use_normals=False``.
        """
        if query_points is None:
            query_points = self.select_query_points(points, seed=query_seed)    # (B, M, 3)
        features = self.embed(points)                                           # (B, N, E)
        if self.config.use_normals:
            if normals is None:
                raise ValueError("this VAE uses normals (config.use_normals); pass normals")
            features = torch.cat([features, normals], dim=-1)                   # (B, N, E+3)
        context = self.encoder_point_proj(features)                             # (B, N, W)
        x = self.encoder_query_proj(self.embed(query_points))                   # (B, M, W)
        mask = (knn_mask(query_points, points, self.config.encoder_neighbours)
                if self.config.encoder_neighbours else None)                    # (B, 1, M, N)
        x = self.encoder_cross(x, context, mask)                                # (B, M, W)
        for block in self.encoder_self:
            x = block(x)                                                        # (B, M, W)
        moments = self.to_moments(self.encoder_norm(x))                         # (B, M, 2C)
        mean, logvar = moments.chunk(2, dim=-1)                                 # 2 × (B, M, C)
        logvar = logvar.clamp(*LOGVAR_RANGE)                                    # (B, M, C)
        if sample:
            eps = randn_local(mean.shape, generator=generator, device=mean.device,
                              dtype=mean.dtype)                                 # (B, M, C)
            z = mean + torch.exp(0.5 * logvar) * eps                            # (B, M, C)
        else:
            z = mean                                                            # (B, M, C)
        return Encoded(z=z, mean=mean, logvar=logvar, query_points=query_points)

    # --- 3. decode -------------------------------------------------------------------------
    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Latent (B, M, C) → decoded tokens (B, M, W)."""
        x = self.decoder_in(z)                                                  # (B, M, W)
        for block in self.decoder_self:
            x = block(x)                                                        # (B, M, W)
        return x                                                                # (B, M, W)

    # --- 4. query --------------------------------------------------------------------------
    def query(self, tokens: torch.Tensor, query_xyz: torch.Tensor,
              anchors: torch.Tensor | None = None, near: torch.Tensor | None = None
              ) -> torch.Tensor:
        """Decoded tokens (B, M, W) and positions (B, Q, 3) → SDF (B, Q).

        ``anchors`` (B, M, 3), the tokens' query points X0, are needed by a local decoder
        (``decoder_attention="local"``) and ignored by a global one; ``near`` (B, Q, k), the
        queries' nearest anchors, may be passed when already known.
        """
        q = self.query_proj(self.embed(query_xyz))                              # (B, Q, W)
        if self.local:
            if anchors is None:
                raise ValueError("this VAE decodes locally: pass the tokens' anchors (query_points)")
            q = self.query_cross(q, query_xyz, tokens, anchors, near)           # (B, Q, W)
        else:
            q = self.query_cross(q, tokens)                                     # (B, Q, W)
        return self.sdf_head(q).squeeze(-1)                                     # (B, Q)

    @property
    def local(self) -> bool:
        """True when SDF queries read only their nearest tokens (``decoder_attention="local"``)."""
        return self.config.decoder_attention == "local"

    def forward(self, points: torch.Tensor, normals: torch.Tensor | None,
                sdf_queries: torch.Tensor, query_points: torch.Tensor | None = None,
                sample: bool = True, generator: torch.Generator | None = None,
                decode_anchors: torch.Tensor | None = None) -> VAEOutput:
        """Encode the surface, decode, and predict the SDF at ``sdf_queries`` (B, Q, 3).

        ``decode_anchors`` (B, M, 3) replace the query points as the local decoder's anchors
        (training with jittered anchors makes decoding robust to matched, not identical, ones).
        """
        encoded = self.encode(points, normals, query_points, sample, generator)
        anchors = encoded.query_points if decode_anchors is None else decode_anchors
        tokens = self.decode(encoded.z)                                         # (B, M, W)
        sdf = self.query(tokens, sdf_queries, anchors)                          # (B, Q)
        return VAEOutput(sdf=sdf, encoded=encoded)

    # --- for grids and marching cubes ------------------------------------------------------
    def sdf_function(self, z: torch.Tensor, anchors: torch.Tensor | None = None,
                     chunk: int = DEFAULT_QUERY_CHUNK, bf16: bool = False
                     ) -> Callable[[np.ndarray], np.ndarray]:
        """A numpy SDF (P, 3) → (P,) float32 for ONE latent z (1, M, C) (a local decoder
        also needs the tokens' ``anchors`` (1, M, 3)).

        Decodes once; each call queries in chunks of ``chunk`` points under ``no_grad``, on
        the model's device and dtype. Pass it to ``dg3dlab.geometry.grid.sdf_to_mesh``.

        Cost: every query point runs one cross-attention block and the head, ≈ 13·W² + 2·M·W
        multiply-adds (275 k for the classroom local decoder: 549 kFLOP, counted in
        ``tests/test_bench.py``) — compute-bound: ~100 k queries/s in fp32 on 2 cores (a 2 GHz
        AVX-512 Xeon, an AVX2 EPYC), so a dense 64³ grid (262,144 points) takes ~2.5 s and the
        narrow band (``evaluate_grid_narrow_band``) about a fifth of that, a 128³ one about a
        tenth (``dg3dlab bench``). Chunks of a few thousand points keep the (chunk, 4W) MLP
        activations in cache and are faster than large ones.
        ``bf16=True`` runs the queries under bfloat16 autocast (~2.4× faster on CPUs with
        AMX/AVX-512-BF16; SDF errors ≤ 3e-3 on a fitted sphere): fine for previews.
        """
        if z.ndim != 3 or z.shape[0] != 1:
            raise ValueError(f"sdf_function takes one latent of shape (1, M, C), got {tuple(z.shape)}")
        param = next(self.parameters())
        with torch.no_grad():
            tokens = self.decode(z.to(param.device, param.dtype))               # (1, M, W)
        if anchors is not None:
            anchors = anchors.to(param.device, param.dtype)                     # (1, M, 3)
        elif self.local:
            raise ValueError("this VAE decodes locally: pass the tokens' anchors (query_points)")

        def sdf(xyz: np.ndarray) -> np.ndarray:
            xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
            order = None
            if self.local and len(xyz) > chunk:
                # A chunk of nearby queries reads few tokens (the dense logits shrink to them):
                # in Morton order ~50 of 256 at 64³, in the grid's raster order ~145 (1.13× in fp32).
                order = morton_order(xyz, bits=6)
                xyz = xyz[order]
            pts = torch.as_tensor(xyz).to(param.device, param.dtype)             # (P, 3)
            near = None
            if self.local and len(pts):   # one k-d tree query for all points (~20 % faster)
                near = knn_index(pts[None], anchors, self.query_cross.lookup)   # (1, P, k or k+1)
            out = []
            with torch.no_grad(), torch.autocast(param.device.type, dtype=torch.bfloat16,
                                                 enabled=bf16):
                for s in range(0, len(pts), chunk):
                    part = None if near is None else near[:, s:s + chunk]
                    out.append(self.query(tokens, pts[None, s:s + chunk], anchors, part)[0])  # (chunk,)
            if not out:
                return np.zeros(0, dtype=np.float32)
            values = torch.cat(out).float().cpu().numpy()                       # (P,)
            if order is not None:
                values[order] = values.copy()
            return values

        return sdf



def build_vae(preset: str | VAEConfig = "classroom", **overrides) -> VecSetVAE:
    """A :class:`VecSetVAE` from a preset name (or config), with field overrides."""
    config = VAE_PRESETS[preset] if isinstance(preset, str) else preset
    return VecSetVAE(replace(config, **overrides) if overrides else config)



def count_parameters(model: nn.Module) -> int:
    """Number of scalar parameters of ``model`` (trainable or not)."""
    return sum(p.numel() for p in model.parameters())
