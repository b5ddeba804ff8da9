"""Sampling the refiner: integrate its objective from a coarse latent to a refined one.

:func:`sample_latents` runs the sampler of the refiner's objective
(:meth:`dg3dlab.refiner.objectives.Objective.sample`: Euler or Heun for the flows, DDIM for
``diffusion``) on flow states; :func:`refine_latent` is the whole path from unit-box surface
samples of a coarse shape (FPS query points, encoding, prompt) to the trajectory;
:func:`prompt_image` picks the prompt (a given image, one rendered from the input itself, or none).
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from dg3dlab.data.pairs import front_image
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.flow import Trajectory
from dg3dlab.refiner.model import Refiner
from dg3dlab.vae.autoencoding import encode_surface
from dg3dlab.vae.model import Encoded, VecSetVAE


@torch.no_grad()
def sample_latents(model: Refiner, z0: torch.Tensor, images: torch.Tensor | None, steps: int,
                   guidance: float = 1.0, noise_level: int = 0, sampler: str = "euler",
                   seed: int = 0, progress: bool = False, anchors: torch.Tensor | None = None):
    """Coarse flow states (B, M, C[+3]) (:meth:`Refiner.to_state`; + their anchor points
    (B, M, 3), needed by a pixel-aligned refiner or one with anchor features) → the trajectory of
    states of ``model.objective``'s sampler (:class:`dg3dlab.refiner.flow.Trajectory`) from its
    source (:meth:`Refiner.source`, drawn from ``seed``); :meth:`Refiner.from_state` gives what to
    decode. ``sampler`` must be one of ``model.objective.samplers`` (ValueError otherwise): "euler"
    or "heun" for a flow; for a diffusion path "euler" (the default) or "ddim", both DDIM over
    ``steps`` levels from pure noise (as many network calls as Euler's), whose trajectory is a
    :class:`~dg3dlab.refiner.diffusion.DDIMTrajectory`."""
    gen = torch.Generator(device=z0.device).manual_seed(seed)
    prompt = model.encode_images(images, anchors)
    start = model.source(z0, noise_level, gen)

    def network(z: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return model.predict(z, t, prompt, z0, guidance, anchors)                 # (B, M, C)

    return model.objective.sample(network, start, steps, sampler, progress)


def prompt_image(refiner: Refiner, mesh_unit: trimesh.Trimesh, image: np.ndarray | None,
                 size: int = RefineSettings().prompt_size) -> tuple[np.ndarray | None, str]:
    """The prompt for ``refiner`` and where it came from: (None, "none") if it takes no image;
    ``image`` as (H, W, 3) uint8 (grey → RGB, alpha dropped), "given"; else a ``size``² front view
    of the unit-box ``mesh_unit`` itself (``RefineSettings.prompt_size``), "rendered from the input"."""
    if not refiner.uses_image:
        return None, "none"
    if image is not None:
        img = np.asarray(image)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=-1)
        return img[..., :3].astype(np.uint8), "given"
    return front_image(mesh_unit, size), "rendered from the input"


@torch.no_grad()
def refine_latent(refiner: Refiner, vae: VecSetVAE, points: np.ndarray, normals: np.ndarray,
                  image: np.ndarray | None, settings: RefineSettings = RefineSettings(),
                  progress: bool = False, encoded: Encoded | None = None
                  ) -> tuple[Trajectory, torch.Tensor]:
    """Unit-box surface samples (N, 3) + normals → (trajectory of flow states, coarse anchors
    (1, M, 3)); ``refiner.from_state(state, anchors)`` gives a state's latent and its anchors.
    ``encoded``: the samples' encoding, if already made (:func:`encode_samples`)."""
    dev = next(vae.parameters()).device
    enc = encode_samples(vae, points, normals, settings) if encoded is None else encoded
    images = None if image is None else torch.from_numpy(np.ascontiguousarray(image))[None].to(dev)
    traj = sample_latents(refiner, refiner.to_state(enc.z), images, settings.steps, settings.guidance,
                          settings.noise_level, settings.sampler, seed=settings.seed,
                          progress=progress, anchors=enc.query_points)
    return traj, enc.query_points


@torch.no_grad()
def encode_samples(vae: VecSetVAE, points: np.ndarray, normals: np.ndarray,
                   settings: RefineSettings = RefineSettings()) -> Encoded:
    """The coarse encoding refinement starts from: unit-box surface samples (N, 3) + normals →
    :class:`~dg3dlab.vae.autoencoding.Encoded` (z (1, M, C), FPS query points (1, M, 3)), seeded
    by ``settings.seed``."""
    return encode_surface(vae, points, normals, seed=settings.seed)
