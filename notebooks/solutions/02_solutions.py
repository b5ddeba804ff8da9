"""Solutions for instructors, kept apart from the notebooks: 02 · The 3D VAE, "Try it" 5.

``setup()`` encodes the notebook's walk-through shape (the gear's fine sample mesh, 20 480 surface
samples, seed 0) with the VAE in use; each ``solve_*`` computes with the library the answer its
check in :mod:`dg3dlab.course` expects. ``CHECKS`` maps every check to its solution and the inputs
it is checked against. ``DG3DLAB_SMOKE=1 python notebooks/solutions/02_solutions.py`` prints every
check's result with the smoke VAE (without it: the shipped classroom VAE).
"""

from __future__ import annotations

from dg3dlab import course
from dg3dlab.data.samples import list_samples
from dg3dlab.geometry.grid import DEFAULT_NARROW_BAND
from dg3dlab.geometry.io import load_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.metrics import compare_meshes
from dg3dlab.vae.autoencoding import decode_mesh, encode_surface
from dg3dlab.workbench import load_models, smoke_mode


def setup(models=None, family: str = "gear", n_points: int | None = None, resolutions=None) -> dict:
    """Notebook 02's inputs: the VAE, the latent z and anchors of ``family``'s fine mesh, that mesh,
    the metric sample count (smoke: 2 000, else 20 000) and the resolutions to decode at."""
    smoke = smoke_mode()
    models = models or load_models(with_refiner=False)
    fine = load_mesh({s.family: s for s in list_samples()}[family].fine)
    surf = sample_surface(fine, 20480, seed=0)
    enc = encode_surface(models.vae, surf.points, surf.normals, seed=0)
    return {"model": models.vae, "latent": enc.z, "anchors": enc.query_points, "reference": fine,
            "n_points": n_points or (2_000 if smoke else 20_000), "seed": 0,
            "resolutions": resolutions or ((16, 24, 32) if smoke else (32, 64, 96))}


def solve_resolution_curve(inp: dict) -> dict:
    """5 · CD-L1 to the fine mesh of the latent decoded at each resolution (narrow band, §5a)."""
    return {r: compare_meshes(decode_mesh(inp["model"], inp["latent"], r, inp["anchors"], DEFAULT_NARROW_BAND),
                              inp["reference"], n_points=inp["n_points"], seed=inp["seed"]).chamfer_l1
            for r in inp["resolutions"]}


CHECKS = {   # check in dg3dlab.course → (solution, the inputs it is checked against)
    "check_02_resolution_curve": (solve_resolution_curve, ("model", "latent", "anchors", "reference",
                                                           "n_points", "seed")),
}

if __name__ == "__main__":
    course.print_checks(CHECKS, setup())
