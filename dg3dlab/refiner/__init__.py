"""Stage 2 of DetailGen3D (paper §3.2): the data-dependent flow that refines coarse tokens.

- :mod:`~dg3dlab.refiner.matching`      — token matching: which coarse query point each fine one pairs with
- :mod:`~dg3dlab.refiner.latents`       — (z0, z1) latent pairs of a pair folder, cached
- :mod:`~dg3dlab.refiner.flow`          — paths, the flow-matching loss, noise augmentation, guidance, samplers
- :mod:`~dg3dlab.refiner.diffusion`     — ε-prediction DDPM and its DDIM sampler (the ``diffusion`` row)
- :mod:`~dg3dlab.refiner.objectives`    — one objective per path: its source, loss, sampler and output
- :mod:`~dg3dlab.refiner.dit`           — the DiT velocity network
- :mod:`~dg3dlab.refiner.image_encoder` — the image prompt's encoder (patch tokens; DINOv2 from a file)
- :mod:`~dg3dlab.refiner.config`        — :class:`DiTConfig`, :class:`FlowTrainConfig`, :class:`RefineSettings`, presets, the ablation variants
- :mod:`~dg3dlab.refiner.model`         — :class:`Refiner`: DiT + image encoder + objective + flow states
- :mod:`~dg3dlab.refiner.train`         — :func:`train_flow` on latent pairs
- :mod:`~dg3dlab.refiner.sampling`      — integrate the flow from a coarse latent
- :mod:`~dg3dlab.refiner.ood`           — the out-of-distribution score of an input and its calibration
- :mod:`~dg3dlab.refiner.evaluate`      — held-out refined / coarse / VAE(coarse) vs fine
- :mod:`~dg3dlab.refiner.toy`           — the same flow on a 2-D toy, for teaching
"""

from dg3dlab.refiner.config import (DIT_PRESETS, FLOW_TRAIN_PRESETS, VARIANTS, DiTConfig, FlowTrainConfig,
                                    RefineSettings, variant_config)
from dg3dlab.refiner.evaluate import FlowEvalReport, evaluate_flow
from dg3dlab.refiner.model import ImagePrompt, Refiner, build_refiner, build_refiner_from_checkpoint
from dg3dlab.refiner.objectives import OBJECTIVES, Objective, get_objective
from dg3dlab.refiner.sampling import prompt_image, refine_latent, sample_latents
from dg3dlab.refiner.train import flow_loss, latent_eval, set_scales, train_flow

__all__ = ["DiTConfig", "DIT_PRESETS", "FlowTrainConfig", "FLOW_TRAIN_PRESETS", "VARIANTS",
           "variant_config", "RefineSettings", "ImagePrompt", "Refiner", "build_refiner",
           "build_refiner_from_checkpoint", "flow_loss", "latent_eval", "set_scales", "train_flow",
           "sample_latents", "prompt_image", "refine_latent", "FlowEvalReport", "evaluate_flow",
           "Objective", "OBJECTIVES", "get_objective"]
