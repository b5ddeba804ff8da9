"""Kernel benchmarks: each hot path (FPS, nearest neighbours, exact mesh SDF, marching cubes)
against a baseline measured in the same run, reported as ratios (``dg3dlab bench [--quick]``).
Numbers depend on the machine; the ratios are the point.
"""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from dg3dlab.bench.common import BenchRow, best_of


def bench_fps(quick: bool) -> BenchRow:
    """FPS of 1024 of 4096 (``quick``) or 2048 of 8192 random points: fpsample vs a torch loop."""
    from dg3dlab.geometry.sampling import farthest_point_sampling, farthest_point_sampling_torch

    n, m = (4096, 1024) if quick else (8192, 2048)
    pts = np.random.default_rng(0).random((n, 3)).astype(np.float32)
    fast = best_of(lambda: farthest_point_sampling(pts, m))
    ref = best_of(lambda: farthest_point_sampling_torch(torch.from_numpy(pts), m), repeat=1)
    return BenchRow(f"fps {n}->{m} (fpsample)", fast, "torch loop", ref, m)


def bench_nn(quick: bool) -> list[BenchRow]:
    """Paper-scale token matching (2048 fine queries into 20 480 coarse points) as the library
    does it (pykdtree), against brute force, a cKDTree with scipy's default build and the
    library's tuned cKDTree (what matching used before)."""
    from scipy.spatial import cKDTree

    from dg3dlab.geometry.neighbours import kdtree
    from dg3dlab.refiner.matching import nearest_neighbour_queries

    rng = np.random.default_rng(0)
    queries, cloud = rng.random((2048, 3)), rng.random((20480, 3))
    repeat = 5 if quick else 15
    fast = best_of(lambda: nearest_neighbour_queries(queries, cloud), repeat)
    tuned = best_of(lambda: kdtree(cloud).query(queries, workers=-1), repeat)
    default = best_of(lambda: cKDTree(cloud).query(queries, workers=-1), repeat)
    ref = best_of(lambda: torch.cdist(torch.from_numpy(queries), torch.from_numpy(cloud)).argmin(1))
    name = "nn 2048 into 20480 (matching, pykdtree)"
    return [BenchRow(name, fast, "torch.cdist", ref, 2048),
            BenchRow(name, fast, "cKDTree, default build", default, 2048),
            BenchRow(name, fast, "cKDTree, tuned build", tuned, 2048)]


def bench_mesh_sdf(quick: bool) -> list[BenchRow]:
    """Exact SDF of a 104 k-face torus at 20 k (``quick``) or 100 k uniform and near-surface
    queries vs ``trimesh.proximity`` (timed on a subset, extrapolated), and Morton-sorted vs
    unsorted distance queries."""
    from dg3dlab.geometry.sdf import MeshSDF

    mesh = trimesh.creation.torus(0.3, 0.1, major_sections=400, minor_sections=130)  # 104 k faces
    rng = np.random.default_rng(0)
    n = 20_000 if quick else 100_000
    uniform = rng.uniform(-0.5, 0.5, (n, 3))
    near = mesh.sample(n, seed=0) + rng.normal(0, 0.01, (n, 3))
    sdf = MeshSDF(mesh)
    sub = uniform[:200 if quick else 1000]
    # trimesh's one-time set-up for a mesh (~1 s: its caches) is left out, as MeshSDF's build is
    trimesh.proximity.signed_distance(mesh, sub[:1])
    t_trimesh = best_of(lambda: trimesh.proximity.signed_distance(mesh, sub), repeat=1) * (n / len(sub))
    rows = [BenchRow(f"mesh sdf, {n // 1000}k uniform queries, 104k faces", best_of(lambda: sdf(uniform)),
                     f"trimesh.proximity (extrapolated from {len(sub)})", t_trimesh, n),
            BenchRow(f"mesh sdf, {n // 1000}k near-surface queries", best_of(lambda: sdf(near)),
                     f"trimesh.proximity (extrapolated from {len(sub)})", t_trimesh, n)]
    unsorted = _unsorted_distance(sdf, uniform)
    rows.append(BenchRow("mesh distance, Morton-sorted queries", best_of(lambda: sdf.unsigned(uniform)),
                         "same, unsorted", unsorted, n))
    return rows


def _unsorted_distance(sdf, points) -> float:
    def run():
        sdf._tree.squared_distance(sdf.vertices, sdf.faces, np.ascontiguousarray(points))
    return best_of(run)


def bench_marching_cubes(quick: bool) -> BenchRow:
    """Marching cubes of a sphere's 64³ (``quick``) or 128³ grid vs evaluating that grid (numpy)."""
    from dg3dlab.geometry.grid import evaluate_grid, marching_cubes

    r = 64 if quick else 128
    values = evaluate_grid(lambda p: np.linalg.norm(p, axis=1) - 0.3, r)
    t = best_of(lambda: marching_cubes(values))
    t_eval = best_of(lambda: evaluate_grid(lambda p: np.linalg.norm(p, axis=1) - 0.3, r))
    return BenchRow(f"marching cubes {r}^3 (skimage)", t, f"grid evaluation {r}^3 (numpy)", t_eval, r ** 3)


def run_bench(quick: bool = False) -> list[BenchRow]:
    """Every kernel row: FPS, nearest neighbours, mesh SDF and marching cubes (smaller if ``quick``)."""
    rows = [bench_fps(quick), *bench_nn(quick), *bench_mesh_sdf(quick), bench_marching_cubes(quick)]
    return rows
