"""Every setting of the VAE stage in one place: the architecture (:class:`VAEConfig`), its
optimisation (:class:`VAETrainConfig`) and their named presets (``smoke``, ``classroom``,
``paper``; :func:`vae_presets` returns a matched pair).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from dg3dlab.core.errors import UsageError


@dataclass(frozen=True)
class VAETrainConfig:
    """Optimisation settings of the VAE.

    fine_fraction: share of fine shapes in a batch (coarse ones are smooth: the easy half)
    near_fraction: share of SDF queries drawn from the near-surface samples
    sharp_share:   share of those drawn from the tightest σ of the pairs' ``near_sigmas``
                   (None: uniformly from all near-surface samples, i.e. in proportion)
    truncation:    SDF targets are clamped to ±truncation (a truncated-SDF regression)
    anchor_jitter: σ (world units) of Gaussian noise on the anchors a *local* decoder reads,
                   so it still decodes well from matched coarse query points (≈ 0.01 away)
    ema_decay:     None: the checkpoint holds the last weights. A decay d: it holds their
                   exponential moving average over the last ~1/(1 − d) steps (:class:`WeightEMA`),
                   which is also what the periodic held-out evaluation measures
    """

    steps: int = 12000
    batch_size: int = 8
    lr: float = 1e-3
    warmup: int = 200
    min_lr_ratio: float = 0.05
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    bf16: bool = True
    n_sdf_queries: int = 2048
    near_fraction: float = 0.75
    sharp_share: float | None = None
    truncation: float = 0.05
    kl_weight: float = 1e-4
    fine_fraction: float = 0.75
    anchor_jitter: float = 0.0
    ema_decay: float | None = None
    eval_every: int = 250
    checkpoint_every: int = 250
    eval_shapes: int = 16
    seed: int = 0
    n_pairs: int = 800
    data_seed: int = 0
    data_preset: str = "classroom"



VAE_TRAIN_PRESETS: dict[str, VAETrainConfig] = {
    "smoke": VAETrainConfig(steps=40, batch_size=4, warmup=5, n_sdf_queries=512, eval_every=20,
                            checkpoint_every=20, eval_shapes=2, n_pairs=8, data_preset="smoke",
                            bf16=False),
    "lecture": VAETrainConfig(steps=1450, n_pairs=400, anchor_jitter=0.01),
    "classroom": VAETrainConfig(steps=10000, anchor_jitter=0.01),
    "paper": VAETrainConfig(steps=200_000, batch_size=64, n_sdf_queries=16384, n_pairs=100_000,
                            data_preset="paper", eval_every=2000, checkpoint_every=2000),
}



def vae_presets(name: str, steps: int | None = None, lr: float | None = None,
                batch_size: int | None = None, decoder_window: bool | None = None
                ) -> tuple[VAEConfig, VAETrainConfig]:
    """The (model, training) configs of a preset, optionally with another step count / peak lr /
    batch size (shapes a step, over all processes) / local decoder window
    (``VAEConfig.decoder_window``; a :class:`UsageError` for a preset that decodes globally)."""
    if name not in VAE_PRESETS or name not in VAE_TRAIN_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(VAE_TRAIN_PRESETS)}")
    model = VAE_PRESETS[name]
    if decoder_window is not None:
        if decoder_window and model.decoder_attention != "local":
            raise UsageError(f"the decoder window needs a local decoder; preset {name!r} decodes "
                             f"globally (every query reads all tokens: nothing to window)")
        model = replace(model, decoder_window=decoder_window)
    tc = VAE_TRAIN_PRESETS[name]
    if steps is not None:
        tc = replace(tc, steps=steps)
    if lr is not None:
        tc = replace(tc, lr=lr)
    if batch_size is not None:
        tc = replace(tc, batch_size=batch_size)
    return model, tc



@dataclass(frozen=True)
class VAEConfig:
    """Architecture of the :class:`~dg3dlab.vae.model.VecSetVAE` (presets in :data:`VAE_PRESETS`).

    width: model width W of every attention block; heads: attention heads (W divisible by them)
    decoder_self_layers: self-attention blocks mixing the tokens after the latent is lifted to W
    n_frequencies: Fourier frequencies F of the point / query embedding
    decoder_neighbours: k, the tokens each SDF query reads with the local decoder
    """

    n_points: int = 4096        # surface points given to the encoder (N)
    n_tokens: int = 256         # latent tokens M
    latent_channels: int = 16   # C
    width: int = 128
    heads: int = 4
    encoder_self_layers: int = 0  # self-attention blocks after the encoder's cross-attention
    decoder_self_layers: int = 4
    n_frequencies: int = 8
    use_normals: bool = True    # xyz + normals as input features (as TripoSG)
    oversample: int = 4         # random subset of oversample·M before FPS picks the query points
    decoder_mlp: bool = True    # an extra MLP head after the final cross-attention (helped in measurements)
    # "global": every SDF query attends to all M tokens (paper / TripoSG). "local": only to the
    # k nearest tokens by anchor X0, with the offset encoded (a classroom-scale choice: see
    # VecSetVAE's docstring for the measurements).
    decoder_attention: str = "global"
    decoder_neighbours: int = 16
    # local only: weigh each token by (1 − d²/r²), r the distance to the (k+1)-th nearest anchor,
    # so a token leaves the k nearest with weight 0 and the field is continuous (see
    # LocalCrossAttentionBlock). False: plain k-nearest (the shipped classroom checkpoint).
    decoder_window: bool = False
    # 0: every query point X0[i] attends to all N surface points (paper). k > 0: only to its k
    # nearest surface points, so token i can only describe the surface around X0[i].
    encoder_neighbours: int = 0



VAE_PRESETS: dict[str, VAEConfig] = {
    # A few seconds of training; for tests.
    "smoke": VAEConfig(n_points=512, n_tokens=32, latent_channels=8, width=32, heads=2,
                       decoder_self_layers=1),
    # Trains in ≤ 15 min on 2 CPU cores without bf16 (dg3dlab.vae.train's "lecture" preset).
    "lecture": VAEConfig(n_tokens=128, width=96, decoder_self_layers=2),
    # The defaults, with the local decoder (measured: reaches the global decoder's held-out
    # SDF error in ~40 % of the steps; see the VAE checkpoint README).
    "classroom": VAEConfig(decoder_attention="local", decoder_neighbours=16),
    # Paper / TripoSG scale (not trainable on a CPU; for reading parameter counts).
    "paper": VAEConfig(n_points=20480, n_tokens=2048, latent_channels=64, width=768, heads=12,
                       encoder_self_layers=8, decoder_self_layers=16),
}
