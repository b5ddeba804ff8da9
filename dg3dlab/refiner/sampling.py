"""Sampling the refiner: integrate the flow from a coarse latent to a refined one.

:func:`sample_latents` runs a sampler of :mod:`dg3dlab.refiner.flow` on flow states (DDIM of
:mod:`dg3dlab.refiner.diffusion` for a ``diffusion`` refiner);
:func:`refine_latent` is the whole path from unit-box surface samples of a coarse shape (FPS query
points, encoding, prompt) to the flow's trajectory; :func:`prompt_image` picks the prompt (a given
image, one rendered from the input itself, or none).
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from dg3dlab.data.pairs import front_image
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.diffusion import ddim
from dg3dlab.refiner.flow import SAMPLERS, Trajectory
from dg3dlab.refiner.model import Refiner
from dg3dlab.vae.autoencoding import encode_surface
from dg3dlab.vae.model import VecSetVAE

DIFFUSION_SAMPLERS = ("euler", "ddim")
"""Sampler names a ``diffusion`` refiner accepts; both mean DDIM, one network call per step."""


@torch.no_grad()
def sample_latents(model: Refiner, z0: torch.Tensor, images: torch.Tensor | None, steps: int,
                   guidance: float = 1.0, noise_level: int = 0, sampler: str = "euler",
                   seed: int = 0, progress: bool = False, anchors: torch.Tensor | None = None):
    """Coarse flow states (B, M, C[+3]) (:meth:`Refiner.to_state`; + their anchor points
    (B, M, 3), needed by a pixel-aligned refiner or one with anchor features) → the flow's
    trajectory of states (:class:`dg3dlab.refiner.flow.Trajectory`); :meth:`Refiner.from_state`
    gives what to decode. A ``diffusion`` refiner is sampled with DDIM from pure noise over
    ``steps`` levels (:func:`dg3dlab.refiner.diffusion.ddim`: as many network calls as Euler's),
    ``sampler`` "euler" (the default) or "ddim"; its trajectory is a
    :class:`~dg3dlab.refiner.diffusion.DDIMTrajectory`."""
    gen = torch.Generator(device=z0.device).manual_seed(seed)
    prompt = model.encode_images(images, anchors)
    start = model.source(z0, noise_level, gen)

    def network(z: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return model.velocity(z, t, prompt, z0, guidance, anchors)                # (B, M, C)

    if model.path == "diffusion":
        if sampler not in DIFFUSION_SAMPLERS:
            raise ValueError(f"a diffusion refiner samples with DDIM (one network call per step); "
                             f"sampler must be 'euler' or 'ddim', got {sampler!r}")
        return ddim(network, start, steps, progress=progress)
    return SAMPLERS[sampler](network, start, steps, progress=progress)


def prompt_image(refiner: Refiner, mesh_unit: trimesh.Trimesh, image: np.ndarray | None
                 ) -> tuple[np.ndarray | None, str]:
    """The prompt for ``refiner`` and where it came from: (None, "none") if it takes no image;
    ``image`` as (H, W, 3) uint8 (grey → RGB, alpha dropped), "given"; else a 128² front view of
    the unit-box ``mesh_unit`` itself, "rendered from the input"."""
    if not refiner.uses_image:
        return None, "none"
    if image is not None:
        img = np.asarray(image)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=-1)
        return img[..., :3].astype(np.uint8), "given"
    return front_image(mesh_unit, 128), "rendered from the input"


@torch.no_grad()
def refine_latent(refiner: Refiner, vae: VecSetVAE, points: np.ndarray, normals: np.ndarray,
                  image: np.ndarray | None, settings: RefineSettings = RefineSettings(),
                  progress: bool = False) -> tuple[Trajectory, torch.Tensor]:
    """Unit-box surface samples (N, 3) + normals → (trajectory of flow states, coarse anchors
    (1, M, 3)); ``refiner.from_state(state, anchors)`` gives a state's latent and its anchors."""
    dev = next(vae.parameters()).device
    enc = encode_surface(vae, points, normals, seed=settings.seed)
    images = None if image is None else torch.from_numpy(np.ascontiguousarray(image))[None].to(dev)
    traj = sample_latents(refiner, refiner.to_state(enc.z), images, settings.steps, settings.guidance,
                          settings.noise_level, settings.sampler, seed=settings.seed,
                          progress=progress, anchors=enc.query_points)
    return traj, enc.query_points
