import numpy as np
import pytest

from dg3dlab.geometry.grid import EmptySurfaceError, evaluate_grid, grid_points, marching_cubes, sdf_to_mesh


def sphere(p):
    return np.linalg.norm(p, axis=1) - 0.3


def test_grid_points_order_matches_evaluate_grid():
    pts = grid_points(5, bound=1.0)
    vals = evaluate_grid(lambda p: p[:, 0] + 10 * p[:, 1] + 100 * p[:, 2], 5, bound=1.0, chunk=7)
    assert np.allclose(vals.ravel(), pts[:, 0] + 10 * pts[:, 1] + 100 * pts[:, 2])
    assert vals[4, 0, 0] == pytest.approx(1 - 10 - 100)  # [i, j, k] ↔ (x, y, z)


@pytest.mark.parametrize("resolution", [32, 64, 97])
def test_marching_cubes_sphere_volume_and_orientation(resolution):
    mesh = sdf_to_mesh(sphere, resolution)
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * 0.3 ** 3, rel=0.02)  # positive: outward
    r = np.linalg.norm(mesh.vertices, axis=1)
    assert np.abs(r - 0.3).max() < 1.1 / (resolution - 1)


def test_empty_field_raises():
    with pytest.raises(EmptySurfaceError):
        marching_cubes(np.ones((8, 8, 8)))
