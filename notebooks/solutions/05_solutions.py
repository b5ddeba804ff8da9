"""Solutions for instructors, kept apart from the notebooks: 05 · Noise, guidance and steps, "Try it" 3 and 4.

``setup()`` builds the notebook's flow inputs (the refiner's start state on the toy brick's coarse
sample, its prompt and anchors, as ``refine_mesh`` makes them); each ``solve_*`` computes with the
library the answer its check in :mod:`dg3dlab.course` expects. ``CHECKS`` maps every check to its
solution and the inputs it is checked against. ``DG3DLAB_SMOKE=1 python
notebooks/solutions/05_solutions.py`` prints every check's result with the smoke models (without
it: the shipped classroom models).
"""

from __future__ import annotations

import numpy as np
import torch
from PIL import Image

from dg3dlab import course
from dg3dlab.data.samples import list_samples
from dg3dlab.geometry.io import load_mesh, normalize_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.refiner.sampling import sample_latents
from dg3dlab.vae.autoencoding import encode_surface
from dg3dlab.workbench import load_models


def setup(models=None, family: str = "studded_brick", n_points: int = 20_000) -> dict:
    """The flow inputs of notebook 05 for ``family``: refiner, start state z (1, M, C[+3]) of the
    coarse mesh (normalised, sampled and encoded with seed 0), prompt image, anchors, and the step
    counts of the Euler sweep below 25."""
    models = models or load_models()
    sample = {s.family: s for s in list_samples()}[family]
    unit, _ = normalize_mesh(load_mesh(sample.coarse))
    surface = sample_surface(unit, n_points, seed=0)
    enc = encode_surface(models.vae, surface.points, surface.normals, seed=0)
    return {"refiner": models.refiner, "state": models.refiner.to_state(enc.z), "anchors": enc.query_points,
            "prompt": np.asarray(Image.open(sample.prompt).convert("RGB")), "step_counts": (1, 2, 5, 10)}


def _images(prompt) -> torch.Tensor:
    return torch.from_numpy(np.array(prompt, dtype=np.uint8))[None]


def solve_step_convergence(inp: dict, reference_steps: int = 25) -> dict:
    """3 · For each K, ‖z_K − z_25‖ / ‖z_25 − z_0‖: how far K Euler steps land from 25, relative to
    how far the flow moves."""
    refiner, z0, anchors = inp["refiner"], inp["state"], inp["anchors"]
    images = _images(inp["prompt"]) if refiner.uses_image else None
    final = {k: sample_latents(refiner, z0, images, k, anchors=anchors).final
             for k in (*inp["step_counts"], reference_steps)}
    reference = final.pop(reference_steps)
    scale = float((reference - z0).norm())
    return {k: float((z - reference).norm()) / scale for k, z in final.items()}


def solve_flipped_prompt(inp: dict) -> float:
    """4 · ‖v(prompt[::-1]) − v(prompt)‖ / ‖v(prompt)‖ at t = 0, as §2 evaluates the velocity."""
    refiner, z, anchors = inp["refiner"], inp["state"], inp["anchors"]
    t = torch.zeros(1)
    with torch.no_grad():
        v = refiner.velocity(z, t, refiner.encode_images(_images(inp["prompt"]), anchors), z)
        v_flip = refiner.velocity(z, t, refiner.encode_images(_images(inp["prompt"][::-1]), anchors), z)
    return float((v_flip - v).norm() / v.norm())


CHECKS = {   # check in dg3dlab.course → (solution, the inputs it is checked against)
    "check_05_step_convergence": (solve_step_convergence, ("refiner", "state", "prompt", "anchors")),
    "check_05_flipped_prompt": (solve_flipped_prompt, ("refiner", "state", "prompt", "anchors")),
}

if __name__ == "__main__":
    course.print_checks(CHECKS, setup())
