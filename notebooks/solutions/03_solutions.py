"""Solutions for instructors, kept apart from the notebooks: 03 · Token matching, "Try it" 3 and 4.

``setup()`` samples the notebook's two surfaces (the golf ball's fine and coarse sample meshes); each
``solve_*`` computes with the library the answer its check in :mod:`dg3dlab.course` expects; no model
is needed. ``CHECKS`` maps every check to its solution and the inputs it is checked against.
``python notebooks/solutions/03_solutions.py`` prints every check's result at the smoke sizes (4 096
samples, M up to 1 024); ``setup(smoke=False)`` gives the classroom ones (20 480, M up to 2 048).
"""

from __future__ import annotations

import numpy as np

from dg3dlab import course
from dg3dlab.data.samples import list_samples
from dg3dlab.geometry.io import load_mesh
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.refiner.matching import match_tokens


def setup(smoke: bool = True, family: str = "golf_ball", n_tokens: int = 256, oversample: int = 4) -> dict:
    """Notebook 03's inputs: fine (seed 0) and coarse (seed 1) surface samples of ``family``, M and
    the VAE's oversampling (the classroom VAE's 256 and 4), and the sizes to time OT at."""
    sample = {s.family: s for s in list_samples()}[family]
    n = 4096 if smoke else 20480
    return {"fine_points": sample_surface(load_mesh(sample.fine), n, seed=0).points,
            "coarse_points": sample_surface(load_mesh(sample.coarse), n, seed=1).points,
            "n_tokens": n_tokens, "oversample": oversample, "seed": 0,
            "ot_sizes": (128, 256, 512, 1024) if smoke else (256, 512, 1024, 2048)}


def solve_ot_cost(inp: dict, repeats: int = 3) -> dict:
    """3 · Seconds of the optimal-transport matching itself (``Match.seconds``) per M, best of 3."""
    return {m: min(match_tokens(inp["fine_points"], inp["coarse_points"], m, "ot", inp["oversample"],
                                inp["seed"]).seconds for _ in range(repeats))
            for m in inp["ot_sizes"]}


def solve_sort_by_x(inp: dict) -> dict:
    """4 · Mean partner distance with both FPS sets sorted by x, and along the Morton curve."""
    sort = match_tokens(inp["fine_points"], inp["coarse_points"], inp["n_tokens"], "sort", inp["oversample"],
                        inp["seed"])
    fine = sort.fine_queries[np.argsort(sort.fine_queries[:, 0])]
    coarse = sort.coarse_queries[np.argsort(sort.coarse_queries[:, 0])]
    return {"x": float(np.linalg.norm(fine - coarse, axis=1).mean()), "morton": sort.mean_distance}


CHECKS = {   # check in dg3dlab.course → (solution, the inputs it is checked against)
    "check_03_ot_cost": (solve_ot_cost, ()),
    "check_03_sort_by_x": (solve_sort_by_x, ("fine_points", "coarse_points", "n_tokens", "oversample", "seed")),
}

if __name__ == "__main__":
    course.print_checks(CHECKS, setup())
