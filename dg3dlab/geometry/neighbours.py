"""Nearest-neighbour search: one k-d tree recipe for the whole library.

scipy's cKDTree, built with the sliding-midpoint rule (``balanced_tree=False``), uncompacted
nodes and 64 points per leaf: on 2 cores this builds a 20 480-point tree in ~4 ms instead of
~9 ms with the defaults, and queries as fast — the build is most of the cost of one
paper-scale token matching (2048 queries into 20 480 points: ~7 ms vs ~12 ms, ``dg3dlab bench``).
Results are exact either way; only the tree's shape changes.

One query of one point set — token matching, the local decoder's nearest tokens,
:func:`nearest_index` — uses pykdtree instead: its build is several times cheaper than even that
cKDTree's, so a paper-scale match costs about half (``dg3dlab bench`` times both). cKDTree stays
for everything that reuses a tree.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def kdtree(points: np.ndarray) -> cKDTree:
    """A cKDTree over (N, 3) points, built for speed (see the module docstring). A small set
    (≤ 4096 points, e.g. a shape's 256 token anchors) keeps scipy's balanced build: there the
    many queries, not the build, are the cost, and the balanced tree answers them ~10 % faster."""
    if len(points) <= 4096:
        return cKDTree(points)
    return cKDTree(points, leafsize=64, balanced_tree=False, compact_nodes=False)


def nearest(points: np.ndarray, queries: np.ndarray, k: int = 1,
            tree: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distances and indices of the k nearest ``points`` to each query: (Q,) each for k = 1,
    else (Q, k). All cores (``workers=-1``). ``tree``: one already built on ``points``."""
    return (kdtree(points) if tree is None else tree).query(queries, k=k, workers=-1)


def nearest_index(points: np.ndarray, queries: np.ndarray, k: int = 1) -> np.ndarray:
    """Indices int64 of the ``k`` nearest of ``points`` (N, 3) to each of ``queries`` (Q, 3):
    (Q,) for k = 1, else (Q, k) in no set order. Exact (float64), one tree built and queried
    once (pykdtree, 32 points per leaf, all cores): also for the local decoder's 16 nearest
    tokens, where it answers 216 k grid queries into 256 anchors in 0.16 s vs cKDTree's 0.23 s."""
    from pykdtree.kdtree import KDTree

    points = np.ascontiguousarray(points, dtype=np.float64)
    queries = np.ascontiguousarray(queries, dtype=np.float64)
    _, index = KDTree(points, leafsize=32).query(queries, k=min(k, len(points)))
    return index.astype(np.int64)
