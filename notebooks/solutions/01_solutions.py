"""Solutions for instructors, kept apart from the notebooks: 01 · Data curation, "Try it" 2 and 3.

``setup()`` rebuilds the notebook's walk-through shape (the fine mesh of the toy brick and its exact
SDF); each ``solve_*`` computes with the library the answer its check in :mod:`dg3dlab.course`
expects. ``CHECKS`` maps every check to its solution and the inputs it is checked against.
``python notebooks/solutions/01_solutions.py`` prints every check's result at the smoke sizes (64³,
20 k metric points; seconds); ``setup(smoke=False)`` gives the classroom ones (128³, 100 k).
"""

from __future__ import annotations

from dataclasses import replace

from dg3dlab import course
from dg3dlab.data.config import pair_preset
from dg3dlab.data.degrade import SPARSE_VIEWS, degrade
from dg3dlab.data.pairs import make_fine, pair_seed
from dg3dlab.data.shapes import FAMILIES
from dg3dlab.metrics import compare_meshes


def setup(smoke: bool = True, family: str = "studded_brick", seed: int = 0, n_points: int | None = None) -> dict:
    """Notebook 01's inputs: the fine mesh and SDF of ``family``'s first pair of dataset ``seed``
    (64³ when ``smoke``, else 128³), that pair's index as the seed, the metric sample count."""
    index = FAMILIES.index(family)
    config = replace(pair_preset("smoke" if smoke else "classroom"), fine_resolution=64 if smoke else 128)
    _shape, fine, _norm, fine_sdf = make_fine(family, pair_seed(seed, index), config)
    return {"fine": fine, "fine_sdf": fine_sdf, "seed": index,
            "n_points": n_points or (20_000 if smoke else 100_000)}


def _metrics(inp: dict, name: str, **params):
    coarse = degrade(name, inp["fine"], inp["fine_sdf"], seed=inp["seed"], **params)
    return compare_meshes(coarse, inp["fine"], n_points=inp["n_points"], seed=inp["seed"],
                          gt_inside=lambda q: inp["fine_sdf"](q) < 0)


def solve_bottom_view(inp: dict) -> dict:
    """2 · IoU of the sparse-view coarse shape with the five views and with a sixth from below."""
    return {"without": _metrics(inp, "sparse_view").iou,
            "with": _metrics(inp, "sparse_view", views=SPARSE_VIEWS + ((1, False),)).iou}


def solve_taubin_iterations(inp: dict, start: int = 25, limit: int = 10_000) -> int:
    """3 · The fewest Taubin iterations whose F@0.01 reaches the sparse view's: double the count
    until it does, then bisect to about 3 %."""
    target = _metrics(inp, "sparse_view").fscore

    def reaches(n: int) -> bool:
        return _metrics(inp, "taubin", iterations=n).fscore <= target

    lo, hi = 0, start
    while not reaches(hi):
        lo, hi = hi, 2 * hi
        if hi > limit:
            return limit
    while hi - lo > max(1, hi // 32):
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if reaches(mid) else (mid, hi)
    return hi


CHECKS = {   # check in dg3dlab.course → (solution, the inputs it is checked against)
    "check_01_bottom_view": (solve_bottom_view, ("fine", "fine_sdf", "seed", "n_points")),
    "check_01_taubin_iterations": (solve_taubin_iterations, ("fine", "fine_sdf", "seed", "n_points")),
}

if __name__ == "__main__":
    course.print_checks(CHECKS, setup())
