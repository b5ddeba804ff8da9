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


def test_narrow_band_grid_is_exact_near_the_surface_and_keeps_every_sign():
    """A truncated SDF (as the VAE learns) of a sphere plus a thin plate: the narrow-band grid
    equals the dense one wherever |sdf| < 0.02 and has the same sign everywhere."""
    from dg3dlab.geometry.grid import evaluate_grid, evaluate_grid_narrow_band

    calls = []

    def sdf(p):
        calls.append(len(p))
        sphere = np.linalg.norm(p - [0.15, 0, 0], axis=1) - 0.25
        plate = np.maximum(np.abs(p[:, 1] + 0.3) - 0.008, np.abs(p[:, [0, 2]]).max(1) - 0.3)
        return np.clip(np.minimum(sphere, plate), -0.05, 0.05)

    dense = evaluate_grid(sdf, 64)
    calls.clear()
    band, fraction = evaluate_grid_narrow_band(sdf, 64, band=0.04)
    assert sum(calls) < 0.6 * 64 ** 3 and fraction < 0.6
    near = np.abs(dense) < 0.02
    np.testing.assert_allclose(band[near], dense[near], atol=1e-6)
    assert np.array_equal(band > 0, dense > 0)
