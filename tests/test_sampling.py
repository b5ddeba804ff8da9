import numpy as np
import pytest
import torch
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from dg3dlab.geometry.sampling import (farthest_point_sampling, farthest_point_sampling_torch,
                                       sample_surface, two_stage_downsample)


def brute_force_fps(points: np.ndarray, m: int, start: int) -> list[int]:
    """FPS by definition: each step takes the point maximising min distance to the chosen set."""
    chosen = [start]
    for _ in range(m - 1):
        d = np.min(np.linalg.norm(points[:, None] - points[chosen][None], axis=2), axis=1)
        chosen.append(int(np.argmax(d)))
    return chosen


@pytest.mark.parametrize("start", [0, 17])
def test_fps_implementations_agree_with_brute_force(start):
    pts = np.random.default_rng(start).random((400, 3)).astype(np.float32)
    ref = brute_force_fps(pts.astype(np.float64), 64, start)
    assert farthest_point_sampling_torch(torch.from_numpy(pts), 64, start).tolist() == ref
    assert farthest_point_sampling(pts, 64, start).tolist() == ref


def test_fast_and_torch_fps_agree_at_classroom_scale():
    pts = np.random.default_rng(3).random((4096, 3)).astype(np.float32)
    fast = farthest_point_sampling(pts, 1024)
    ref = farthest_point_sampling_torch(torch.from_numpy(pts), 1024)
    assert np.array_equal(fast, ref.numpy())


def test_fps_selecting_everything_is_a_permutation():
    pts = np.random.default_rng(0).random((50, 3)).astype(np.float32)
    assert sorted(farthest_point_sampling(pts, 50).tolist()) == list(range(50))
    with pytest.raises(ValueError):
        farthest_point_sampling(pts, 51)


def test_fps_spreads_points_better_than_random():
    pts = np.random.default_rng(0).random((4000, 3)).astype(np.float32)

    def covering_radius(idx):
        return np.min(np.linalg.norm(pts[:, None] - pts[idx][None], axis=2), axis=1).max()

    random_idx = np.random.default_rng(1).choice(4000, 64, replace=False)
    assert covering_radius(farthest_point_sampling(pts, 64)) < 0.7 * covering_radius(random_idx)


def test_surface_samples_lie_on_the_surface_with_unit_normals():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    s = sample_surface(sphere, 5000, seed=0)
    r = np.linalg.norm(s.points, axis=1)
    assert s.points.shape == (5000, 3) and s.normals.dtype == np.float32
    assert np.abs(r - 0.4).max() < 0.002  # flat facets are slightly inside the sphere
    assert np.allclose(np.linalg.norm(s.normals, axis=1), 1, atol=1e-5)
    assert (np.sum(s.normals * s.points, axis=1) > 0).all()  # outward


def test_surface_sampling_is_area_weighted():
    # Two unit-separated squares, one 9× the area of the other: ~90 % of samples on the big one.
    big = trimesh.creation.box(extents=(3, 3, 0.0)).subdivide()
    small = trimesh.creation.box(extents=(1, 1, 0.0)).apply_translation([10, 0, 0])
    mesh = trimesh.util.concatenate([big, small])
    s = sample_surface(mesh, 20000, seed=1)
    share_big = (s.points[:, 0] < 5).mean()
    assert abs(share_big - 0.9) < 0.01


def test_surface_sampling_is_deterministic_by_seed():
    mesh = trimesh.creation.torus(0.3, 0.1)
    a, b, c = (sample_surface(mesh, 100, seed=s).points for s in (5, 5, 6))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@settings(max_examples=25, deadline=None)
@given(n=st.integers(60, 500), m=st.integers(1, 15), seed=st.integers(0, 10_000))
def test_two_stage_downsample_returns_m_distinct_valid_indices(n, m, seed):
    pts = np.random.default_rng(seed).random((n, 3)).astype(np.float32)
    idx = two_stage_downsample(pts, m, seed=seed)
    assert idx.shape == (m,) and len(set(idx.tolist())) == m
    assert idx.min() >= 0 and idx.max() < n
    assert np.array_equal(idx, two_stage_downsample(pts, m, seed=seed))


def test_two_stage_downsample_is_fps_of_a_random_4m_subset():
    pts = np.random.default_rng(0).random((5000, 3)).astype(np.float32)
    idx = two_stage_downsample(pts, 100, oversample=4, seed=7)
    subset = np.random.default_rng(7).choice(5000, size=400, replace=False)
    assert set(idx.tolist()) <= set(subset.tolist())
    assert np.array_equal(idx, subset[farthest_point_sampling(pts[subset], 100)])
