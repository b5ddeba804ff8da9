"""Solutions for instructors, kept apart from the notebooks: 00 · Quickstart, "Try it" 2.

``setup()`` builds the notebook's flow inputs (the refiner's start state on a shipped sample, its
prompt and anchors, as ``refine_mesh`` makes them); each ``solve_*`` computes with the library the
answer its check in :mod:`dg3dlab.course` expects. ``CHECKS`` maps every check to its solution and
the inputs it is checked against. ``DG3DLAB_SMOKE=1 python notebooks/solutions/00_solutions.py``
prints every check's result with the smoke models (without it: the shipped classroom models).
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
    """The flow inputs of notebook 00 for ``family``: refiner, start state (1, M, C[+3]) of the
    coarse mesh (normalised, sampled and encoded with seed 0), prompt image, anchors, guidance 1."""
    models = models or load_models()
    sample = {s.family: s for s in list_samples()}[family]
    unit, _ = normalize_mesh(load_mesh(sample.coarse))
    surface = sample_surface(unit, n_points, seed=0)
    enc = encode_surface(models.vae, surface.points, surface.normals, seed=0)
    prompt = np.asarray(Image.open(sample.prompt).convert("RGB")) if models.refiner.uses_image else None
    return {"refiner": models.refiner, "state": models.refiner.to_state(enc.z), "prompt": prompt,
            "anchors": enc.query_points, "guidance": 1.0}


def solve_euler_steps(inp: dict, tolerance: float = 0.05, reference_steps: int = 50) -> int:
    """2 · The fewest Euler steps whose final state is within 5 % (of the flow's move) of the
    50-step one: integrate with K = 1, 2, … steps until one lands that close."""
    refiner, z0, anchors = inp["refiner"], inp["state"], inp["anchors"]
    images = None if inp["prompt"] is None else torch.from_numpy(np.array(inp["prompt"]))[None]

    def final(steps: int) -> torch.Tensor:
        return sample_latents(refiner, z0, images, steps, inp["guidance"], anchors=anchors).final

    reference = final(reference_steps)
    scale = float((reference - z0).norm())
    for k in range(1, reference_steps + 1):
        if float((final(k) - reference).norm()) <= tolerance * scale:
            return k
    return reference_steps


CHECKS = {   # check in dg3dlab.course → (solution, the inputs it is checked against)
    "check_00_euler_steps": (solve_euler_steps, ("refiner", "state", "prompt", "anchors", "guidance")),
}

if __name__ == "__main__":
    course.print_checks(CHECKS, setup())
