import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from dg3dlab.geometry.sdf import (MeshSDF, mesh_sdf, occupancy, point_triangle_distance_bruteforce,
                                  winding_number_bruteforce)


def test_bruteforce_distance_closed_form_single_triangle():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    f = np.array([[0, 1, 2]])
    q = np.array([[0.2, 0.2, 0.5],    # above the face: distance 0.5
                  [-1.0, -1.0, 0.0],  # nearest to vertex 0: √2
                  [0.5, -2.0, 0.0],   # nearest to edge 0–1: 2
                  [1.0, 1.0, 0.0]])   # nearest to edge 1–2: √2/2
    expected = [0.5, np.sqrt(2), 2.0, np.sqrt(0.5)]
    assert np.allclose(point_triangle_distance_bruteforce(q, v, f), expected)


def test_bruteforce_winding_number_of_closed_mesh():
    box = trimesh.creation.box()
    w = winding_number_bruteforce(np.array([[0, 0, 0.1], [2.0, 0, 0]]), box.vertices, box.faces)
    assert np.allclose(w, [1.0, 0.0], atol=1e-9)


@pytest.mark.parametrize("mesh", [trimesh.creation.icosphere(2, radius=0.3),
                                  trimesh.creation.torus(0.25, 0.08, 24, 12),
                                  trimesh.creation.box((0.5, 0.2, 0.7))])
def test_mesh_sdf_matches_bruteforce_to_1e4(mesh):
    rng = np.random.default_rng(0)
    q = np.concatenate([rng.uniform(-0.5, 0.5, (600, 3)),
                        mesh.sample(400) + rng.normal(0, 0.01, (400, 3))])
    d = MeshSDF(mesh)(q)
    ref = point_triangle_distance_bruteforce(q, mesh.vertices, mesh.faces)
    inside = winding_number_bruteforce(q, mesh.vertices, mesh.faces) > 0.5
    assert np.abs(np.abs(d) - ref).max() < 1e-4
    assert np.array_equal(d < 0, inside)


def test_sign_is_robust_on_an_open_mesh():
    # A sphere with a few faces removed: ray parity fails there, the winding number does not.
    sphere = trimesh.creation.icosphere(3, radius=0.3)
    holed = trimesh.Trimesh(sphere.vertices, sphere.faces[10:], process=False)
    assert not holed.is_watertight
    rng = np.random.default_rng(1)
    q = rng.uniform(-0.45, 0.45, (3000, 3))
    r = np.linalg.norm(q, axis=1)
    clear = np.abs(r - 0.3) > 0.03
    d = mesh_sdf(holed, q)
    assert np.mean((d < 0)[clear] == (r < 0.3)[clear]) > 0.995


def test_morton_order_is_a_permutation_and_keeps_results():
    from dg3dlab.geometry.sdf import morton_order

    q = np.random.default_rng(2).uniform(-0.5, 0.5, (5000, 3))
    order = morton_order(q)
    assert sorted(order.tolist()) == list(range(5000))
    # consecutive points along the curve are close: mean step far below a random pair's distance
    assert np.linalg.norm(np.diff(q[order], axis=0), axis=1).mean() < 0.1


def test_chunking_does_not_change_results():
    mesh = trimesh.creation.icosphere(2, radius=0.3)
    q = np.random.default_rng(3).uniform(-0.5, 0.5, (1000, 3))
    assert np.array_equal(MeshSDF(mesh, chunk=97)(q), MeshSDF(mesh)(q))


@settings(max_examples=20, deadline=None)
@given(radius=st.floats(0.1, 0.4), seed=st.integers(0, 1000))
def test_sphere_sdf_close_to_analytic(radius, seed):
    sphere = trimesh.creation.icosphere(4, radius=radius)
    q = np.random.default_rng(seed).uniform(-0.5, 0.5, (200, 3))
    analytic = np.linalg.norm(q, axis=1) - radius
    # a subdivision-4 icosphere deviates from the sphere by < 0.2 % of its radius
    assert np.abs(mesh_sdf(sphere, q) - analytic).max() < 2.5e-3 * radius + 1e-6
    assert np.array_equal(occupancy(lambda p: mesh_sdf(sphere, p), q)[np.abs(analytic) > 0.01],
                          (analytic < 0)[np.abs(analytic) > 0.01])
