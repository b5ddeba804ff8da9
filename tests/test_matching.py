"""Token matching strategies against brute-force references."""

import itertools

import numpy as np
import pytest

from dg3dlab.geometry.sampling import morton_order
from dg3dlab.refiner.matching import (STRATEGIES, match_tokens, nearest_neighbour_queries,
                                      optimal_assignment, sorted_pairing, token_distance)


def _clouds(seed=0, n=3000):
    rng = np.random.default_rng(seed)
    fine = rng.normal(size=(n, 3)).astype(np.float32)
    fine /= np.linalg.norm(fine, axis=1, keepdims=True) * 2.5
    coarse = (fine * 0.97 + rng.normal(scale=0.01, size=fine.shape)).astype(np.float32)
    return fine, coarse[rng.permutation(n)]


def test_nearest_neighbour_equals_brute_force():
    fine, coarse = _clouds()
    queries = fine[:200]
    got = nearest_neighbour_queries(queries, coarse)
    d = ((queries[:, None] - coarse[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(got, coarse[d.argmin(1)])


def test_nearest_index_is_exact_at_paper_scale_for_any_layout():
    """pykdtree (matching's engine) against brute force on 2048 queries into 20 480 points, for
    float32 input and a non-contiguous (strided) view."""
    from dg3dlab.geometry.neighbours import nearest_index

    rng = np.random.default_rng(1)
    cloud = rng.random((20480, 6))[:, ::2]                        # a strided (N, 3) view
    queries = rng.random((2048, 3)).astype(np.float32)
    got = nearest_index(cloud, queries)
    d = ((queries[:, None].astype(np.float64) - cloud[None]) ** 2).sum(-1)
    assert got.dtype == np.int64 and got.shape == (2048,)
    np.testing.assert_array_equal(got, d.argmin(1))


@pytest.mark.parametrize("seed", range(5))
def test_optimal_assignment_is_optimal_on_small_sets(seed):
    rng = np.random.default_rng(seed)
    a, b = rng.random((6, 3)), rng.random((6, 3))
    best = min(((a - b[list(p)]) ** 2).sum() for p in itertools.permutations(range(6)))
    got = optimal_assignment(a, b)
    assert ((a - got) ** 2).sum() == pytest.approx(best, rel=1e-12)
    # A permutation of b, nothing duplicated or lost.
    assert sorted(map(tuple, got)) == sorted(map(tuple, b))


def test_sorted_pairing_uses_one_curve_for_both_sets():
    rng = np.random.default_rng(1)
    a = rng.random((50, 3))
    fa, fb = sorted_pairing(a, a[rng.permutation(50)])
    np.testing.assert_array_equal(fa, fb)   # the same set sorted twice pairs every point with itself
    bounds = (np.concatenate([a, a]).min(0), np.concatenate([a, a]).max(0))
    np.testing.assert_array_equal(fa, a[morton_order(a, bounds=bounds)])


@pytest.mark.parametrize("strategy", STRATEGIES)
def test_every_strategy_returns_m_points_of_each_cloud(strategy):
    fine, coarse = _clouds()
    m = match_tokens(fine, coarse, 64, strategy, seed=3)
    assert m.fine_queries.shape == m.coarse_queries.shape == (64, 3)
    fine_rows, coarse_rows = set(map(tuple, fine)), set(map(tuple, coarse))
    assert all(tuple(p) in fine_rows for p in m.fine_queries)
    assert all(tuple(p) in coarse_rows for p in m.coarse_queries)
    gap = np.linalg.norm(m.fine_queries - m.coarse_queries, axis=1)
    assert m.mean_distance == pytest.approx(gap.mean(), rel=1e-6)
    assert m.max_distance == pytest.approx(gap.max(), rel=1e-6)
    assert 0 < m.unique_fraction <= 1 and m.seconds >= 0


def test_fine_side_is_the_same_for_every_strategy_but_sort():
    fine, coarse = _clouds()
    ref = match_tokens(fine, coarse, 64, "nn", seed=3).fine_queries
    for strategy in ("fps", "ot"):
        np.testing.assert_array_equal(match_tokens(fine, coarse, 64, strategy, seed=3).fine_queries, ref)
    # sort reorders the fine set too, but keeps the same points.
    s = match_tokens(fine, coarse, 64, "sort", seed=3).fine_queries
    assert sorted(map(tuple, s)) == sorted(map(tuple, ref))


def test_matching_quality_orders_as_expected():
    """nn and ot pair nearby points; independent FPS pairs arbitrary ones; sort lies between."""
    fine, coarse = _clouds()
    d = {s: match_tokens(fine, coarse, 128, s, seed=0).mean_distance for s in STRATEGIES}
    assert d["nn"] < 0.05 and d["ot"] < 0.1
    assert d["fps"] > 5 * d["nn"] and d["fps"] > 2 * d["ot"]
    assert d["nn"] <= d["ot"] < d["sort"] < d["fps"]


def test_deterministic_and_unknown_strategy():
    fine, coarse = _clouds()
    a, b = match_tokens(fine, coarse, 32, "ot", seed=5), match_tokens(fine, coarse, 32, "ot", seed=5)
    np.testing.assert_array_equal(a.coarse_queries, b.coarse_queries)
    with pytest.raises(ValueError, match="unknown matching strategy"):
        match_tokens(fine, coarse, 32, "hungarian")


def test_token_distance():
    z0 = np.zeros((4, 2)); z1 = np.array([[3, 4], [0, 0], [1, 0], [0, 2]])
    np.testing.assert_allclose(token_distance(z0, z1), [5, 0, 1, 2])
