"""Property-based checks (hypothesis) of the geometry and matching invariants."""

import numpy as np
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from dg3dlab.geometry.io import normalize_mesh, orient_outward, signed_volume
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.refiner.matching import match_tokens, nearest_neighbour_queries, optimal_assignment

coords = st.floats(-1e3, 1e3, allow_nan=False, allow_subnormal=False, width=32)


def _cloud(seed, n, scale=1.0, shift=0.0):
    return (np.random.default_rng(seed).normal(size=(n, 3)) * scale + shift).astype(np.float32)


@settings(max_examples=30, deadline=None)
@given(scale=st.floats(1e-6, 1e6), shift=st.tuples(coords, coords, coords),
       seed=st.integers(0, 10_000))
def test_normalisation_round_trip(scale, shift, seed):
    mesh = trimesh.creation.icosphere(1)
    rng = np.random.default_rng(seed)
    mesh = trimesh.Trimesh(mesh.vertices * scale * rng.uniform(0.2, 1.0, 3) + np.array(shift),
                           mesh.faces, process=False)
    unit, norm = normalize_mesh(mesh)
    assert abs(np.ptp(unit.vertices, axis=0).max() - 1.0) < 1e-9           # longest side 1
    np.testing.assert_allclose(unit.bounds.mean(0), 0.0, atol=1e-9)          # centred
    back = norm.inverse_mesh(unit)
    np.testing.assert_allclose(back.vertices, mesh.vertices, rtol=1e-9, atol=1e-9 * max(scale, 1))


@settings(max_examples=15, deadline=None)
@given(radius=st.floats(0.05, 0.5), seed=st.integers(0, 10_000), n=st.integers(50, 3000))
def test_surface_samples_stay_on_the_surface(radius, seed, n):
    sphere = trimesh.creation.icosphere(4, radius=radius)
    s = sample_surface(sphere, n, seed=seed)
    assert s.points.shape == (n, 3) and s.normals.shape == (n, 3)
    _, dist, _ = trimesh.proximity.closest_point(sphere, s.points)
    assert dist.max() < 1e-6 * max(1.0, radius)
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-5)
    assert (np.einsum("ij,ij->i", s.normals, s.points) > 0).all()             # outward on a sphere


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.integers(1, 60), n=st.integers(1, 400),
       scale=st.floats(1e-3, 1e3))
def test_nn_matching_returns_valid_nearest_points(seed, m, n, scale):
    fine = _cloud(seed, m, scale)
    coarse = _cloud(seed + 1, n, scale, shift=0.1 * scale)
    got = nearest_neighbour_queries(fine, coarse)
    assert got.shape == fine.shape
    # every answer is a point of the coarse cloud …
    index = np.abs(got[:, None, :] - coarse[None]).max(-1).argmin(1)
    np.testing.assert_array_equal(got, coarse[index])
    # … and none is farther than the brute-force nearest one
    brute = np.sqrt(((fine[:, None, :].astype(np.float64) - coarse[None]) ** 2).sum(-1)).min(1)
    dist = np.linalg.norm(fine.astype(np.float64) - got, axis=1)
    assert (dist <= brute * (1 + 1e-5) + 1e-6 * scale).all()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.integers(2, 40))
def test_ot_is_a_permutation_no_worse_than_identity(seed, m):
    a, b = _cloud(seed, m), _cloud(seed + 7, m)
    got = optimal_assignment(a, b)
    assert sorted(map(tuple, got.tolist())) == sorted(map(tuple, b.tolist()))   # a permutation
    assert ((a - got) ** 2).sum() <= ((a - b) ** 2).sum() + 1e-4


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 1000), m=st.integers(4, 64))
def test_every_strategy_gives_m_pairs_of_cloud_points(seed, m):
    fine, coarse = _cloud(seed, 600), _cloud(seed + 1, 500)
    for strategy in ("nn", "fps", "sort", "ot"):
        match = match_tokens(fine, coarse, m, strategy, seed=seed)
        assert match.fine_queries.shape == match.coarse_queries.shape == (m, 3)
        assert 0 < match.unique_fraction <= 1 and match.mean_distance <= match.max_distance


@settings(max_examples=20, deadline=None)
@given(scale=st.floats(1e-3, 1e3), flip=st.booleans())
def test_orientation_is_outward_whatever_the_file_said(scale, flip):
    box = trimesh.creation.box(extents=(scale, 2 * scale, 0.5 * scale))
    faces = box.faces[:, ::-1] if flip else box.faces
    fixed = orient_outward(trimesh.Trimesh(box.vertices, faces, process=False))
    assert signed_volume(fixed) > 0
