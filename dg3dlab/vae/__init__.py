"""Stage 1 of DetailGen3D (paper §3.1): the VecSet VAE — surface points → M latent tokens → SDF.

- :mod:`~dg3dlab.vae.config`       — :class:`VAEConfig`, :class:`VAETrainConfig` and their presets
- :mod:`~dg3dlab.vae.model`        — :class:`VecSetVAE` (encoder, KL bottleneck, decoder)
- :mod:`~dg3dlab.vae.train`        — the truncated-SDF training of the VAE (:func:`train_vae`)
- :mod:`~dg3dlab.vae.autoencoding` — encode a surface, decode a mesh, ensembles of encodings
- :mod:`~dg3dlab.vae.evaluate`     — held-out VAE(fine) / coarse / VAE(coarse) vs fine
"""

from dg3dlab.vae.autoencoding import decode_mesh, encode_surface, ensemble_sdf, reconstruct
from dg3dlab.vae.config import VAE_PRESETS, VAE_TRAIN_PRESETS, VAEConfig, VAETrainConfig, vae_presets
from dg3dlab.vae.evaluate import VAEEvalReport, evaluate_vae
from dg3dlab.vae.model import VecSetVAE, build_vae, count_parameters
from dg3dlab.vae.train import build_vae_from_checkpoint, train_vae

__all__ = ["VAEConfig", "VAETrainConfig", "VAE_PRESETS", "VAE_TRAIN_PRESETS", "vae_presets",
           "VecSetVAE", "build_vae", "count_parameters", "train_vae", "build_vae_from_checkpoint",
           "encode_surface", "decode_mesh", "ensemble_sdf", "reconstruct",
           "VAEEvalReport", "evaluate_vae"]
