"""Tests for dg3dlab.data.shapes (procedural families) and dg3dlab.data.sdf_ops (primitives)."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from dg3dlab.data import sdf_ops as ops
from dg3dlab.data.shapes import FAMILIES, Shape, make_shape, random_shape

SEEDS = (0, 1, 2)
RES = 96  # marching-cubes grid over [-0.5, 0.5]^3


# --------------------------------------------------------------------------------------
# cached helpers (each family/seed/scale surface is extracted once per session)
# --------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=None)
def _grid(res: int) -> np.ndarray:
    lin = np.linspace(-0.5, 0.5, res, dtype=np.float32)
    return np.stack(np.meshgrid(lin, lin, lin, indexing="ij"), -1).reshape(-1, 3)


@functools.lru_cache(maxsize=None)
def _surface(family: str, seed: int, scale: float = 1.0):
    shape = make_shape(family, seed, scale)
    vol = shape.sdf(_grid(RES)).reshape(RES, RES, RES)
    verts, faces, _, _ = marching_cubes(vol, 0.0, spacing=(1.0 / (RES - 1),) * 3)
    return shape, (verts - 0.5).astype(np.float32), faces


def _near_surface_points(sdf, band: float, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.5, 0.5, (250_000, 3)).astype(np.float32)
    d = sdf(pts)
    return pts[np.abs(d) < band][:n]


def _grad_norm(sdf, pts: np.ndarray, h: float = 2e-4) -> np.ndarray:
    """Central finite-difference |grad sdf| (h small so few stencils straddle a CSG kink)."""
    g = [(sdf(pts + h * e) - sdf(pts - h * e)) / (2 * h) for e in np.eye(3, dtype=np.float32)]
    return np.linalg.norm(np.stack(g, 1), axis=1)


def _detail_amount(family: str, seed: int, scale: float) -> float:
    shape, verts, _ = _surface(family, seed, scale)
    return float(np.abs(shape.sdf(verts) - shape.coarse_sdf(verts)).mean())


# --------------------------------------------------------------------------------------
# API
# --------------------------------------------------------------------------------------
def test_family_list():
    assert len(FAMILIES) >= 8
    assert len(set(FAMILIES)) == len(FAMILIES)
    assert all(isinstance(f, str) and f for f in FAMILIES)


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("seed", SEEDS)
def test_builds_and_evaluates(family, seed):
    shape = make_shape(family, seed)
    assert isinstance(shape, Shape) and shape.family == family
    # params: complete, JSON-serialisable plain numbers
    assert shape.params["detail_scale"] == 1.0
    assert len(shape.params) >= 4
    for k, v in shape.params.items():
        assert isinstance(k, str) and type(v) in (int, float), (k, type(v))
    assert json.loads(json.dumps(shape.params)) == shape.params
    pts = np.random.default_rng(seed).uniform(-0.5, 0.5, (1000, 3))
    for f in (shape.sdf, shape.coarse_sdf):
        d = f(pts)
        assert d.shape == (1000,) and d.dtype == np.float32 and np.isfinite(d).all()
    # the corner of the unit box is outside everything
    assert (shape.sdf(np.full((1, 3), 0.5)) > 0).all()


@pytest.mark.parametrize("family", FAMILIES)
def test_deterministic_by_seed(family):
    a, b = make_shape(family, 7), make_shape(family, 7)
    assert a.params == b.params
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, (2000, 3))
    np.testing.assert_array_equal(a.sdf(pts), b.sdf(pts))
    # a Generator seeded the same way gives the same shape
    assert make_shape(family, np.random.default_rng(7)).params == a.params
    # another seed gives another object
    c = make_shape(family, 8)
    assert c.params != a.params
    assert np.abs(c.sdf(pts) - a.sdf(pts)).max() > 1e-3


@pytest.mark.parametrize("family", FAMILIES)
def test_detail_scale_keeps_the_random_draws(family):
    a, b = make_shape(family, 3, 1.0), make_shape(family, 3, 0.5)
    assert b.params["detail_scale"] == 0.5
    strip = lambda p: {k: v for k, v in p.items() if k != "detail_scale"}  # noqa: E731
    assert strip(a.params) == strip(b.params)


def test_global_rng_untouched():
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    make_shape("golf_ball", 1)
    random_shape(2)
    np.testing.assert_array_equal(np.random.get_state()[1], before)


def test_random_shape():
    s1, s2 = random_shape(11), random_shape(11)
    assert s1.family == s2.family and s1.params == s2.params
    seen = {random_shape(s).family for s in range(60)}
    assert len(seen) >= 6 and seen <= set(FAMILIES)
    assert {random_shape(s, families=("gear", "mug")).family for s in range(20)} == {"gear", "mug"}
    assert random_shape(5, detail_scale=0.5).params["detail_scale"] == 0.5
    with pytest.raises(ValueError):
        random_shape(0, families=("teapot",))


def test_unknown_family_raises_with_valid_names():
    with pytest.raises(ValueError) as err:
        make_shape("teapot", 0)
    msg = str(err.value)
    assert "teapot" in msg
    assert all(f in msg for f in FAMILIES)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), 5.0])
def test_bad_detail_scale_raises(bad):
    with pytest.raises(ValueError):
        make_shape("vase", 0, bad)


def test_batched_shapes_and_chunking():
    shape = make_shape("bolt", 0)
    pts = np.random.default_rng(1).uniform(-0.5, 0.5, (70_001, 3)).astype(np.float32)
    whole = shape.sdf(pts)
    parts = np.concatenate([shape.sdf(pts[:123]), shape.sdf(pts[123:])])
    np.testing.assert_array_equal(whole, parts)
    assert shape.sdf(pts[:60].reshape(3, 20, 3)).shape == (3, 20)
    with pytest.raises(ValueError):
        shape.sdf(np.zeros((4, 2)))


# --------------------------------------------------------------------------------------
# geometry
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("seed", SEEDS)
def test_surface_bounds_and_closure(family, seed):
    _, verts, faces = _surface(family, seed)
    assert len(verts) > 1000 and len(faces) > 1000
    lo, hi = verts.min(0), verts.max(0)
    assert lo.min() >= -0.46 and hi.max() <= 0.46, (lo, hi)
    assert float(np.max(hi - lo)) >= 0.6, hi - lo
    mesh = trimesh.Trimesh(verts, faces, process=False)
    assert mesh.volume > 0.01
    if not mesh.is_watertight:
        # marching cubes may leave an ambiguous cell or two on a thin detail; no real holes
        edges = np.sort(mesh.edges, axis=1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        assert np.mean(counts != 2) < 1e-3


@pytest.mark.parametrize("family", FAMILIES)
def test_bounds_hold_for_coarse_and_fine_detail_scales(family):
    grid = _grid(48)
    inside_band = np.abs(grid).max(1) > 0.45
    for scale in (0.5, 2.0):
        shape = make_shape(family, 4, scale)
        assert (shape.sdf(grid[inside_band]) > 0).all()
        assert (shape.coarse_sdf(grid[inside_band]) > 0).all()


@pytest.mark.parametrize("family", FAMILIES)
@pytest.mark.parametrize("seed", SEEDS[:2])
def test_eikonal_near_surface(family, seed):
    shape = make_shape(family, seed)
    pts = _near_surface_points(shape.sdf, 0.03, 3000, seed)
    assert len(pts) > 1000
    gn = _grad_norm(shape.sdf, pts)
    # the brief's bar, and a tighter one the shapes also meet (kinks of min/max CSG and
    # medial surfaces are the only places where finite differences leave [0.9, 1.1])
    assert np.mean((gn > 0.8) & (gn < 1.2)) >= 0.97
    assert np.mean((gn > 0.9) & (gn < 1.1)) >= 0.95
    gc = _grad_norm(shape.coarse_sdf, _near_surface_points(shape.coarse_sdf, 0.03, 2000, seed + 10))
    assert np.mean((gc > 0.9) & (gc < 1.1)) >= 0.97


@pytest.mark.parametrize("family", FAMILIES)
def test_distance_is_euclidean_or_lower_bound(family):
    """|sdf| never exceeds the distance to the extracted surface (it is a bound) and is
    close to it for most near-surface points."""
    shape, verts, _ = _surface(family, 0)
    tree = cKDTree(verts)
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.5, 0.5, (200_000, 3)).astype(np.float32)
    d = shape.sdf(pts)
    keep = (np.abs(d) > 0.01) & (np.abs(d) < 0.06)
    pts, d = pts[keep][:4000], np.abs(d[keep][:4000])
    dist, _ = tree.query(pts)
    assert np.mean(d > dist + 0.005) < 0.005
    ratio = d / dist
    assert np.median(ratio) > 0.93
    assert np.percentile(ratio, 10) > 0.6


@pytest.mark.parametrize("family", FAMILIES)
def test_detail_is_there_and_follows_detail_scale(family):
    for seed in (0, 1):
        full = _detail_amount(family, seed, 1.0)
        half = _detail_amount(family, seed, 0.5)
        assert full >= 0.008, (seed, full)
        assert half < 0.75 * full, (seed, full, half)


@pytest.mark.parametrize("family", FAMILIES)
def test_coarse_is_a_smoothed_version_of_the_same_object(family):
    shape, verts, _ = _surface(family, 0)
    c = shape.coarse_sdf(verts)
    # the coarse body hugs the fine surface: no part is far from it
    assert np.percentile(np.abs(c), 99) < 0.1
    assert np.abs(c).max() > 0.015  # and it really differs


@pytest.mark.parametrize("family", [f for f in FAMILIES if f != "heat_sink"])
def test_coarse_body_ignores_detail_scale(family):
    # (heat_sink is the exception: its width snaps to a whole number of fin pitches)
    pts = np.random.default_rng(5).uniform(-0.5, 0.5, (5000, 3))
    ref = make_shape(family, 2, 1.0).coarse_sdf(pts)
    for scale in (0.5, 2.0):
        np.testing.assert_allclose(make_shape(family, 2, scale).coarse_sdf(pts), ref, atol=1e-6)


# --------------------------------------------------------------------------------------
# sdf_ops primitives
# --------------------------------------------------------------------------------------
def _pts(n=20_000, seed=0):
    return ops.split_points(np.random.default_rng(seed).uniform(-0.6, 0.6, (n, 3)))


def test_split_points_contiguous_float32():
    x, y, z = ops.split_points(np.arange(12, dtype=np.float64).reshape(4, 3))
    assert x.dtype == np.float32 and x.flags.c_contiguous
    np.testing.assert_array_equal(y, [1, 4, 7, 10])


def test_primitives_match_brute_force_distance():
    """Exact primitives against dense surface samples."""
    p = _pts(3000)
    P = np.stack(p, 1)
    rng = np.random.default_rng(1)
    # sphere
    d = ops.sphere(p, 0.3, center=(0.1, 0.0, -0.05))
    np.testing.assert_allclose(d, np.linalg.norm(P - [0.1, 0.0, -0.05], axis=1) - 0.3, atol=1e-6)
    # box: compare to samples on its surface
    half = np.array([0.3, 0.2, 0.1])
    s = rng.uniform(-1, 1, (200_000, 3)) * half
    k = rng.integers(0, 3, len(s))
    s[np.arange(len(s)), k] = np.sign(rng.uniform(-1, 1, len(s))) * half[k]
    dist, _ = cKDTree(s).query(P)
    d = ops.box(p, half)
    inside = np.all(np.abs(P) < half, axis=1)
    assert np.all((d < 0) == inside)
    np.testing.assert_allclose(np.abs(d), dist, atol=6e-3)


def test_polygon_and_trapezoid_and_hexagon_agree():
    u, v = _pts()[:2]
    sq = [(-0.3, -0.2), (0.3, -0.2), (0.3, 0.2), (-0.3, 0.2)]
    np.testing.assert_allclose(ops.polygon2(u, v, sq), ops.box2(u, v, (0.3, 0.2)), atol=1e-6)
    np.testing.assert_allclose(ops.polygon2(u, v, sq[::-1]), ops.box2(u, v, (0.3, 0.2)), atol=1e-6)
    tr = [(-0.3, -0.2), (0.3, -0.2), (0.1, 0.2), (-0.1, 0.2)]
    np.testing.assert_allclose(ops.polygon2(u, v, tr), ops.trapezoid2(u, v, 0.3, 0.1, 0.2), atol=1e-6)
    ang = np.arange(6) * np.pi / 3 + np.pi / 6
    circ = 0.2 / np.cos(np.pi / 6)
    hexv = np.stack([circ * np.cos(ang), circ * np.sin(ang)], 1)
    p = _pts(seed=2)
    np.testing.assert_allclose(
        ops.hex_prism(p, 0.2, 0.1), ops.extrude(ops.polygon2(p[0], p[2], hexv), p[1], 0.1), atol=1e-6
    )


def test_revolve_cylinder_torus_consistency():
    p = _pts(seed=3)
    r, h = ops.revolve(p, "y")
    np.testing.assert_allclose(ops.capped_cylinder(p, 0.2, 0.3), ops.extrude(r - 0.2, h, 0.3), atol=1e-6)
    np.testing.assert_allclose(ops.torus(p, 0.3, 0.05), ops.circle2(r, h, 0.05, center=(0.3, 0.0)), atol=1e-6)
    pz = ops.rotate_x(p, -np.pi / 2)  # an axis-"z" cylinder is an axis-"y" one rotated about x
    np.testing.assert_allclose(
        ops.capped_cylinder(p, 0.2, 0.3, axis="z"), ops.capped_cylinder(pz, 0.2, 0.3), atol=1e-6
    )


def test_polar_repeat_and_repeat_limited():
    u, v = _pts()[:2]
    s, t = ops.polar_repeat(u, v, 8)
    np.testing.assert_allclose(np.hypot(s, t), np.hypot(u, v), atol=1e-6)
    assert np.all(np.abs(np.arctan2(t, s)) <= np.pi / 8 + 1e-5)
    w = np.linspace(-1, 1, 101, dtype=np.float32)
    lw = ops.repeat_limited(w, 0.2, -2, 2)
    assert np.all(np.abs(lw[np.abs(w) <= 0.5]) <= 0.1 + 1e-6)


def test_csg_operators():
    a = np.array([-0.1, 0.2, 0.05], np.float32)
    b = np.array([0.3, -0.2, 0.05], np.float32)
    np.testing.assert_array_equal(ops.union(a, b), np.minimum(a, b))
    np.testing.assert_array_equal(ops.intersection(a, b), np.maximum(a, b))
    np.testing.assert_array_equal(ops.subtraction(a, b), np.maximum(a, -b))
    su = ops.smooth_union(a, b, 0.1)
    assert np.all(su <= np.minimum(a, b) + 1e-7)
    np.testing.assert_array_equal(ops.smooth_union(a, b, 0.0), np.minimum(a, b))


def _surface_samples_of_revolution(r_of_t, h_of_t, n: int, seed: int) -> np.ndarray:
    """Dense points on a surface of revolution about y traced by the meridian (r(t), h(t))."""
    rng = np.random.default_rng(seed)
    t, phi = rng.uniform(0, 1, n), rng.uniform(0, 2 * np.pi, n)
    r = r_of_t(t)
    return np.stack([r * np.cos(phi), h_of_t(t), r * np.sin(phi)], 1)


def test_ellipsoid_is_exact_near_the_surface_and_a_bound_beyond():
    radii = np.array([0.3, 0.12, 0.2])
    p = _pts(1500, seed=4)
    P = np.stack(p, 1)
    d = ops.ellipsoid(p, radii, band=10.0)            # exact everywhere
    u = np.random.default_rng(5).normal(size=(500_000, 3))
    surface = radii * u / np.linalg.norm(u, axis=1, keepdims=True)
    dist, _ = cKDTree(surface).query(P)
    inside = np.sum((P / radii) ** 2, axis=1) < 1
    assert np.all((d < 0) == inside)
    np.testing.assert_allclose(np.abs(d), dist, atol=4e-3)   # the samples' own spacing
    # a sphere is an ellipsoid with equal axes: closed form
    np.testing.assert_allclose(ops.ellipsoid(p, (0.2, 0.2, 0.2)), np.linalg.norm(P, axis=1) - 0.2, atol=2e-6)
    # with the default band: the same inside and near, a 1-Lipschitz lower bound farther out
    near = ops.ellipsoid(p, radii)
    far = d >= 0.1
    np.testing.assert_allclose(near[~far], d[~far], atol=1e-6)
    assert np.all(near[far] <= d[far] + 1e-6) and np.all(near[far] >= 0.1 - 1e-6)
    q = tuple(c + 0.01 for c in p)
    assert np.max(np.abs(ops.ellipsoid(q, radii) - near) / np.sqrt(3 * 0.01 ** 2)) <= 1 + 1e-4


def test_capped_cone_matches_brute_force_distance():
    r0, r1, hh = 0.3, 0.1, 0.25
    p = _pts(1500, seed=6)
    P = np.stack(p, 1)
    side = _surface_samples_of_revolution(lambda t: r0 + (r1 - r0) * t, lambda t: -hh + 2 * hh * t, 300_000, 7)
    caps = [_surface_samples_of_revolution(lambda t, r=r: r * np.sqrt(t), lambda t, y=y: np.full_like(t, y), 120_000, 8)
            for r, y in ((r0, -hh), (r1, hh))]
    dist, _ = cKDTree(np.concatenate([side, *caps])).query(P)
    d = ops.capped_cone(p, r0, r1, hh)
    rad = np.hypot(P[:, 0], P[:, 2])
    inside = (np.abs(P[:, 1]) < hh) & (rad < r0 + (r1 - r0) * (P[:, 1] + hh) / (2 * hh))
    assert np.all((d < 0) == inside)
    np.testing.assert_allclose(np.abs(d), dist, atol=3e-3)
    # r1 == r0 is the capped cylinder
    np.testing.assert_allclose(ops.capped_cone(p, 0.2, 0.2, hh), ops.capped_cylinder(p, 0.2, hh), atol=1e-6)


def test_rotation_matrix_rotate_and_mirror():
    p = _pts(seed=9)
    m = ops.rotation_matrix((0.3, -1.1, 2.0))
    np.testing.assert_allclose(m @ m.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(m), 1.0)
    # rotating the object by m: the query frame is m.T @ p
    np.testing.assert_allclose(np.stack(ops.rotate(p, m), 1), np.stack(p, 1) @ m, atol=1e-6)
    np.testing.assert_allclose(np.stack(ops.rotate(p, ops.rotation_matrix((0.7, 0, 0))), 1),
                               np.stack(ops.rotate_x(p, 0.7), 1), atol=1e-6)
    # a fold makes an off-centre sphere and its mirror image
    d = ops.sphere(ops.mirror(p, "x"), 0.1, center=(0.25, 0.0, 0.0))
    P = np.stack(p, 1)
    both = np.minimum(np.linalg.norm(P - [0.25, 0, 0], axis=1), np.linalg.norm(P + [0.25, 0, 0], axis=1)) - 0.1
    np.testing.assert_allclose(d, both, atol=1e-6)


def test_smooth_intersection_is_a_rounded_intersection():
    a = np.linspace(-0.3, 0.3, 61, dtype=np.float32)
    b = a[::-1].copy()
    si = ops.smooth_intersection(a, b, 0.1)
    assert np.all(si >= np.maximum(a, b) - 1e-7)
    np.testing.assert_array_equal(ops.smooth_intersection(a, b, 0.0), np.maximum(a, b))
    far = np.abs(a - b) > 0.1
    np.testing.assert_allclose(si[far], np.maximum(a, b)[far], atol=1e-7)
