"""Solutions for instructors, kept apart from the notebooks: 04 · Flow vs diffusion, "Try it" 2.

``setup()`` gives the notebook's toy configuration with the pairs shuffled; each ``solve_*``
computes with the library the answer its check in :mod:`dg3dlab.course` expects; no model is
needed. ``CHECKS`` maps every check to its solution and the inputs it is checked against.
``python notebooks/solutions/04_solutions.py`` prints every check's result with the smoke toy (300
training steps); ``setup(smoke=False)`` gives the classroom one (1 500).
"""

from __future__ import annotations

import numpy as np

from dg3dlab import course
from dg3dlab.refiner.toy import ToyConfig, sample_pairs, train_toy


def setup(smoke: bool = True) -> dict:
    """Notebook 04's toy (300 training steps when ``smoke``, else 1 500) with shuffled pairs."""
    return {"config": ToyConfig(steps=300 if smoke else 1500, shuffle_pairs=True)}


def solve_shuffled_pairs(inp: dict) -> float:
    """2 · Straightness of the data flow trained on shuffled pairs: 20 Euler steps from the 600
    coarse points of §2 (``np.random.default_rng(1)``)."""
    coarse, _fine = sample_pairs(600, inp["config"], np.random.default_rng(1))
    return train_toy("data", inp["config"]).sample(coarse, 20).straightness()


CHECKS = {   # check in dg3dlab.course → (solution, the inputs it is checked against)
    "check_04_shuffled_pairs": (solve_shuffled_pairs, ("config",)),
}

if __name__ == "__main__":
    course.print_checks(CHECKS, setup())
