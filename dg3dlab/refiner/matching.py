"""Token matching (paper §3.2): choose coarse query points so coarse token i and fine token i
describe the same region of space.

The VAE anchors token i to query point X0[i]. DetailGen3D encodes the fine shape with its own
query points X0_fine and the coarse shape with *matched* ones, so the flow from z0 (coarse) to
z1 (fine) only has to move each token a little instead of learning a permutation. Strategies:

==========  ==================================================================================
``nn``      paper: X0_fine by random + FPS on the fine cloud; coarse query i = the nearest
            point of the full coarse cloud to X0_fine[i] (an exact k-d tree, pykdtree).
``fps``     "w/o token matching": independent random + FPS on each cloud; token i of one has
            nothing to do with token i of the other.
``sort``    "sorting": both FPS sets ordered along one Morton (z-order) curve, matched by index.
``ot``      optimal assignment between the two FPS sets (Hungarian, squared distances; scipy
            ``linear_sum_assignment``), the paper's "better founded but expensive" option.
==========  ==================================================================================

Every strategy returns a :class:`Match`: both query sets (M, 3), in token order, plus statistics.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from dg3dlab.geometry.neighbours import nearest_index
from dg3dlab.geometry.sampling import morton_order, two_stage_downsample

STRATEGIES = ("nn", "fps", "sort", "ot")


@dataclass
class Match:
    """Matched query points and how well they correspond.

    fine_queries / coarse_queries: (M, 3) — token i is anchored at row i of each.
    mean_distance / max_distance:  ‖fine_queries[i] − coarse_queries[i]‖ over i (world units).
    unique_fraction:               distinct coarse query points / M (1 = one-to-one).
    seconds:                       wall time of the matching itself.
    """

    strategy: str
    fine_queries: np.ndarray
    coarse_queries: np.ndarray
    mean_distance: float
    max_distance: float
    unique_fraction: float
    seconds: float


def nearest_neighbour_queries(fine_queries: np.ndarray, coarse_points: np.ndarray) -> np.ndarray:
    """(M, 3), (N, 3) → (M, 3): for each fine query point the nearest point of the coarse cloud."""
    return coarse_points[nearest_index(coarse_points, fine_queries)]


def sorted_pairing(fine_queries: np.ndarray, coarse_queries: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Both sets ordered along the same Morton curve (a common bounding box), paired by index."""
    both = np.concatenate([fine_queries, coarse_queries])
    bounds = (both.min(0), both.max(0))
    return (fine_queries[morton_order(fine_queries, bounds=bounds)],
            coarse_queries[morton_order(coarse_queries, bounds=bounds)])


def optimal_assignment(fine_queries: np.ndarray, coarse_queries: np.ndarray) -> np.ndarray:
    """Coarse set reordered so Σ_i ‖fine[i] − coarse[i]‖² is minimal over all permutations."""
    cost = ((fine_queries[:, None, :] - coarse_queries[None, :, :]) ** 2).sum(-1)   # (M, M)
    rows, cols = linear_sum_assignment(cost)
    order = np.empty(len(rows), dtype=np.int64)
    order[rows] = cols
    return coarse_queries[order]


def match_tokens(fine_points: np.ndarray, coarse_points: np.ndarray, n_tokens: int,
                 strategy: str = "nn", oversample: int = 4, seed: int = 0) -> Match:
    """Query points for a fine cloud (N, 3) and a coarse cloud (N', 3) with ``strategy``.

    The fine side always uses the VAE's own choice (random oversample·M subset, then FPS,
    from ``seed``), so every strategy encodes the fine target z1 the same way.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown matching strategy {strategy!r}; choose from {', '.join(STRATEGIES)}")
    fine_points = np.asarray(fine_points, dtype=np.float32)
    coarse_points = np.asarray(coarse_points, dtype=np.float32)
    fine_q = fine_points[two_stage_downsample(fine_points, n_tokens, oversample, seed=seed)]
    start = time.perf_counter()
    if strategy == "nn":
        coarse_q = nearest_neighbour_queries(fine_q, coarse_points)
    else:
        coarse_q = coarse_points[two_stage_downsample(coarse_points, n_tokens, oversample, seed=seed)]
        if strategy == "sort":
            fine_q, coarse_q = sorted_pairing(fine_q, coarse_q)
        elif strategy == "ot":
            coarse_q = optimal_assignment(fine_q, coarse_q)
    seconds = time.perf_counter() - start
    gap = np.linalg.norm(fine_q - coarse_q, axis=1)
    unique = len(np.unique(coarse_q, axis=0)) / len(coarse_q)
    return Match(strategy, fine_q, coarse_q, float(gap.mean()), float(gap.max()), float(unique),
                 seconds)


def token_distance(z0: np.ndarray, z1: np.ndarray) -> np.ndarray:
    """Per-token latent distance ‖z1[i] − z0[i]‖ for latents (M, C): how far the flow must move each."""
    return np.linalg.norm(np.asarray(z1, np.float32) - np.asarray(z0, np.float32), axis=-1)
