import numpy as np
import pytest

from dg3dlab.geometry.grid import (EmptySurfaceError, evaluate_grid, grid_points, marching_cubes,
                                   sdf_to_mesh)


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


def _sphere_and_plate(calls):
    def sdf(p):
        calls.append(len(p))
        sphere = np.linalg.norm(p - [0.15, 0, 0], axis=1) - 0.25
        plate = np.maximum(np.abs(p[:, 1] + 0.3) - 0.008, np.abs(p[:, [0, 2]]).max(1) - 0.3)
        return np.clip(np.minimum(sphere, plate), -0.05, 0.05)
    return sdf


@pytest.mark.parametrize("resolution, band", [(64, None), (64, 0.02), (128, None), (48, None)])
def test_narrow_band_grid_is_exact_near_the_surface_and_keeps_every_sign(resolution, band):
    """A truncated SDF (as the VAE learns) of a sphere plus a thin plate (1 fine cell thick at
    64³): the narrow-band grid equals the dense one at every corner of every cell marching
    cubes meshes, has the same sign everywhere, so the same mesh — for a
    fraction of the queries. 64³: the coarse grid is nested (stride 3 divides 63); 48³ and 128³:
    it is not. A narrower band is cheaper but finds less: at 64³ 0.02 still finds the plate; at
    48³ the coarse spacing (0.069) is so wide that 0.02 misses it entirely (676 signs differ)."""
    from dg3dlab.geometry.grid import _crossing_corners, evaluate_grid, evaluate_grid_narrow_band

    calls = []
    sdf = _sphere_and_plate(calls)
    dense = evaluate_grid(sdf, resolution)
    calls.clear()
    sparse, fraction = evaluate_grid_narrow_band(
        sdf, resolution, **({} if band is None else {"band": band}))
    assert sum(calls) == pytest.approx(fraction * resolution ** 3)
    assert fraction < 0.3
    near = _crossing_corners(dense, 0.0)
    assert near.sum() > 1000
    np.testing.assert_allclose(sparse[near], dense[near], atol=1e-6)
    assert np.array_equal(sparse > 0, dense > 0)
    a, b = marching_cubes(dense), marching_cubes(sparse)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_allclose(a.vertices, b.vertices, atol=1e-6)


def test_narrow_band_misses_a_plate_thinner_than_a_too_coarse_grid():
    """The documented limit: at 48³ (coarse spacing 0.069) a 0.016-thick plate whose
    interpolated field never comes within band 0.02 of zero is not found."""
    from dg3dlab.geometry.grid import evaluate_grid, evaluate_grid_narrow_band

    sdf = _sphere_and_plate([])
    dense = evaluate_grid(sdf, 48)
    sparse, _ = evaluate_grid_narrow_band(sdf, 48, band=0.02)
    assert ((sparse > 0) != (dense > 0)).sum() > 500


def test_crossing_corners_are_the_cells_marching_cubes_reads():
    """Against a brute-force loop over the cells of a small random field."""
    from dg3dlab.geometry.grid import _crossing_corners

    v = np.random.default_rng(0).normal(size=(5, 6, 7))
    want = np.zeros(v.shape, bool)
    for i in range(4):
        for j in range(5):
            for k in range(6):
                cube = v[i:i + 2, j:j + 2, k:k + 2]
                if (cube < 0.1).any() and (cube >= 0.1).any():
                    want[i:i + 2, j:j + 2, k:k + 2] = True
    assert np.array_equal(_crossing_corners(v, 0.1), want)


@pytest.mark.parametrize("coarse, fine", [(22, 64), (64, 128), (5, 9)])
def test_upsample_trilinear_is_exact_on_affine_fields_and_equals_scipy(coarse, fine):
    """Trilinear interpolation reproduces an affine field exactly (a closed form) and equals
    ``scipy.ndimage.map_coordinates(order=1)`` on a random one."""
    from scipy.ndimage import map_coordinates

    from dg3dlab.geometry.grid import grid_points, upsample_trilinear

    field = lambda r: (grid_points(r) @ np.array([0.3, -1.2, 0.7]) + 0.1).reshape(r, r, r)
    np.testing.assert_allclose(upsample_trilinear(field(coarse), fine), field(fine), atol=1e-5)
    noise = np.random.default_rng(0).normal(size=(coarse,) * 3).astype(np.float32)
    pos = np.linspace(0.0, coarse - 1, fine)
    i, j, k = np.meshgrid(pos, pos, pos, indexing="ij")
    want = map_coordinates(noise, [i.ravel(), j.ravel(), k.ravel()], order=1, mode="nearest")
    got = upsample_trilinear(noise, fine)
    assert got.dtype == np.float32 and got.shape == (fine,) * 3
    np.testing.assert_allclose(got.ravel(), want, atol=1e-5)


def test_high_resolutions_are_seeded_by_the_half_resolution_narrow_band():
    """At 128³ the grid is seeded by the 64³ narrow band (values exact near the surface), so a
    band of one fine spacing suffices: the same signs as the one-level method (dense 43³ coarse
    grid, band 0.03) for far fewer queries."""
    import dg3dlab.geometry.grid as grid

    sdf = _sphere_and_plate([])
    dense = grid.evaluate_grid(sdf, 128)
    two_level, f_two = grid.evaluate_grid_narrow_band(sdf, 128)
    one_level, f_one = grid.evaluate_grid_narrow_band(sdf, 128, hierarchy_from=10 ** 6)
    assert np.array_equal(two_level > 0, dense > 0) and np.array_equal(one_level > 0, dense > 0)
    assert f_two < 0.5 * f_one
