"""Tests for the composed-shape generator (dg3dlab.data.shapes.composed): determinism, rebuilding
from the record, a valid distance bound, clean meshes in the unit box, and variety."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest
import trimesh

from dg3dlab.data.shapes import (COMPOSED, FAMILIES, GENERATORS, PLAIN, Shape, composed_program, composed_shape,
                                 make_shape, plain_program, shape_from_program)
from dg3dlab.data.shapes._csg import compile_tree
from dg3dlab.data.shapes.composed import ARCHETYPES, PLAIN_ARCHETYPES, program_ops
from dg3dlab.geometry.grid import sdf_to_mesh
from dg3dlab.geometry.sdf import MeshSDF

SEEDS = tuple(range(20))
RES = 56                     # marching-cubes grid over [-0.55, 0.55]^3 (cells of 0.02)
PRIMITIVES = {"sphere", "ellipsoid", "box", "round_box", "cylinder", "cone", "capsule", "torus", "hex_prism",
              "extrusion", "revolution"}


@functools.lru_cache(maxsize=None)
def _shape(seed: int) -> Shape:
    return composed_shape(seed)


@functools.lru_cache(maxsize=None)
def _mesh(seed: int) -> trimesh.Trimesh:
    return sdf_to_mesh(_shape(seed).sdf, RES)


def _points(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-0.5, 0.5, (n, 3)).astype(np.float32)


# ---------------------------------------------------------------------------- API and records
def test_composed_is_a_generator_beside_the_ten_families():
    assert COMPOSED not in FAMILIES and len(FAMILIES) == 10
    assert GENERATORS == FAMILIES + (COMPOSED, PLAIN)
    with pytest.raises(ValueError, match="composed"):
        make_shape("teapot", 0)


def test_same_seed_same_program_and_values_other_seed_other_shape():
    a, b = composed_program(3), composed_program(3)
    assert a == b
    assert json.loads(json.dumps(a)) == a                       # plain JSON
    pts = _points(3000)
    np.testing.assert_array_equal(_shape(3).sdf(pts), composed_shape(3).sdf(pts))
    # an int seed and a Generator seeded with it draw the same shape, through make_shape too
    assert composed_shape(np.random.default_rng(3)).params == _shape(3).params
    assert make_shape("composed", 3).params == _shape(3).params
    other = _shape(4)
    assert other.params != _shape(3).params
    assert np.abs(other.sdf(pts) - _shape(3).sdf(pts)).max() > 0.01


def test_rebuilt_from_the_record_alone():
    for seed in SEEDS[:6]:
        record = json.loads(json.dumps(_shape(seed).params["program"]))
        rebuilt = shape_from_program(record)
        pts = _points(4000, seed)
        np.testing.assert_array_equal(rebuilt.sdf(pts), _shape(seed).sdf(pts))
        np.testing.assert_array_equal(rebuilt.coarse_sdf(pts), _shape(seed).coarse_sdf(pts))


def test_attempts_are_recorded():
    programs = [_shape(s).params["program"] for s in SEEDS]
    for p in programs:
        assert p["generator"] == "composed" and p["archetype"] in ARCHETYPES
        assert p["attempt"] == len(p["rejected"])
        assert all(isinstance(r, str) and ": " in r for r in p["rejected"])
    assert any(p["rejected"] for p in programs)                 # the checks do reject some


def test_detail_scale_keeps_the_program_and_scales_the_detail():
    a, b = _shape(5), composed_shape(5, detail_scale=0.5)
    assert a.params["program"] == b.params["program"] and b.params["detail_scale"] == 0.5
    verts = np.asarray(_mesh(5).vertices, np.float32)
    full = np.abs(a.sdf(verts) - a.coarse_sdf(verts))
    half = np.abs(b.sdf(verts) - b.coarse_sdf(verts))
    assert full.max() > 0.01 and half.mean() < 0.8 * full.mean()
    with pytest.raises(ValueError):
        shape_from_program(a.params["program"], detail_scale=3.0)


# ---------------------------------------------------------------------------- distance bound
@pytest.mark.parametrize("seed", SEEDS[:8])
def test_the_field_is_1_lipschitz(seed):
    f = _shape(seed).sdf
    rng = np.random.default_rng(seed)
    a = _points(20000, seed)
    step = rng.normal(size=a.shape).astype(np.float32)
    step *= (rng.uniform(0.002, 0.05, (len(a), 1)) / np.linalg.norm(step, axis=1, keepdims=True)).astype(np.float32)
    b = a + step
    ratio = np.abs(f(a) - f(b)) / np.linalg.norm(b - a, axis=1)
    assert ratio.max() <= 1.0 + 2e-3, ratio.max()
    # and a distance, not a loose bound: |grad f| is about 1 at most points near the surface
    # (finite differences across a min/max kink can read above 1: the pairs above are the bound;
    # smooth blends of organic bodies dip to ~0.6)
    near = a[np.abs(f(a)) < 0.03][:3000]
    h = 2e-4
    grad = np.stack([(f(near + h * e) - f(near - h * e)) / (2 * h) for e in np.eye(3, dtype=np.float32)], 1)
    norm = np.linalg.norm(grad, axis=1)
    assert np.median(norm) > 0.9 and np.mean(norm > 0.6) > 0.93, np.percentile(norm, [5, 50, 95])


@pytest.mark.parametrize("seed", SEEDS[:8])
def test_sign_agrees_with_the_marched_mesh(seed):
    f = _shape(seed).sdf
    pts = _points(6000, seed + 100)
    d = f(pts)
    far = np.abs(d) > 0.03                                     # a cell and a half from the surface
    inside = MeshSDF(_mesh(seed)).inside(pts[far])
    assert np.mean(inside == (d[far] < 0)) > 0.999


# ---------------------------------------------------------------------------- meshes
@pytest.mark.parametrize("seed", SEEDS)
def test_every_seed_meshes_cleanly_inside_the_unit_box(seed):
    mesh = _mesh(seed)
    assert 2000 < len(mesh.faces) < 200_000
    lo, hi = mesh.bounds
    assert lo.min() >= -0.45 and hi.max() <= 0.45, (lo, hi)
    assert float(np.max(hi - lo)) >= 0.6
    assert mesh.volume > 0.004
    _, counts = np.unique(np.sort(mesh.edges, axis=1), axis=0, return_counts=True)
    assert np.mean(counts != 2) < 1e-3                          # closed up to an ambiguous cell


def test_detail_scale_2_still_fits_the_box():
    lin = np.linspace(-0.55, 0.55, 40, dtype=np.float32)
    grid = np.stack(np.meshgrid(lin, lin, lin, indexing="ij"), -1).reshape(-1, 3)
    shell = grid[np.abs(grid).max(1) > 0.45]
    for seed in SEEDS[:6]:
        assert (shape_from_program(_shape(seed).params["program"], detail_scale=2.0).sdf(shell) > 0).all()


def test_variety_of_primitives_operators_details_and_genus():
    ops, genus = set(), []
    for seed in SEEDS:
        ops |= program_ops(_shape(seed).params["program"])
        mesh = _mesh(seed)
        if len(mesh.split(only_watertight=False)) == 1:
            genus.append((2 - mesh.euler_number) // 2)
    assert {f"archetype:{a}" for a in ARCHETYPES} <= ops
    assert len(PRIMITIVES & ops) >= 9, PRIMITIVES - ops
    assert {"union", "difference", "smooth_union", "mirror", "polar", "move"} <= ops
    details = {o for o in ops if o.startswith("detail:")}
    assert len(details) >= 6, details
    assert max(genus) >= 1 and min(genus) == 0


def test_a_composed_pair_is_made_and_degraded():
    from dg3dlab.data.config import pair_preset
    from dg3dlab.data.pairs import make_pair

    pair = make_pair(0, 0, pair_preset("smoke"), family="composed")
    assert pair.family == "composed" and pair.params["program"]["tree"]
    assert len(pair.coarse_mesh.faces) > 100 and np.isfinite(pair.fine_sdf).all()


# ---------------------------------------------------------------------------- plain programs
@functools.lru_cache(maxsize=None)
def _plain(seed: int) -> Shape:
    return make_shape(PLAIN, seed)


def test_plain_programs_carry_no_detail_and_rebuild_from_the_record():
    pts = _points(3000)
    ops = set()
    for seed in SEEDS:
        program = _plain(seed).params["program"]
        assert program["generator"] == "plain" and program == plain_program(seed)
        found = program_ops(program)
        assert not any(o.startswith("detail:") for o in found), found
        ops |= found
        # no detail: the fine field is the base body's
        np.testing.assert_array_equal(_plain(seed).sdf(pts), _plain(seed).coarse_sdf(pts))
    rebuilt = shape_from_program(_plain(2).params["program"])
    assert rebuilt.family == PLAIN
    np.testing.assert_array_equal(rebuilt.sdf(pts), _plain(2).sdf(pts))
    assert {f"archetype:{a}" for a in PLAIN_ARCHETYPES} <= ops
    assert len((PRIMITIVES | {"polyhedron"}) & ops) >= 9


@pytest.mark.parametrize("seed", SEEDS[:6])
def test_plain_shapes_mesh_cleanly_inside_the_unit_box(seed):
    mesh = sdf_to_mesh(_plain(seed).sdf, RES)
    lo, hi = mesh.bounds
    assert lo.min() >= -0.45 and hi.max() <= 0.45 and float(np.max(hi - lo)) >= 0.6
    assert mesh.volume > 0.004


def test_a_polyhedron_of_the_cube_faces_is_the_box_inside_and_a_bound_outside():
    # unit normals ±x, ±y, ±z with offsets (a, b, c): inside, the max of the plane distances is the
    # exact box SDF (minus the distance to the nearest face); outside it is a lower bound that is
    # exact off the edges
    half = (0.3, 0.2, 0.1)
    normals = [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]]
    offsets = [half[0], half[0], half[1], half[1], half[2], half[2]]
    poly = compile_tree({"op": "polyhedron", "normals": normals, "offsets": offsets})
    box = compile_tree({"op": "box", "half": list(half)})
    p = _points(5000, 7)
    split = tuple(p.T.copy())
    fp, fb = poly(split, True), box(split, True)
    inside = fb < 0
    np.testing.assert_allclose(fp[inside], fb[inside], atol=1e-6)
    assert (fp <= fb + 1e-6).all()
    face = (np.abs(p[:, 1]) < half[1]) & (np.abs(p[:, 2]) < half[2]) & (p[:, 0] > half[0])
    np.testing.assert_allclose(fp[face], p[face, 0] - half[0], atol=1e-6)
