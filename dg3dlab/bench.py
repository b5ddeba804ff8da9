"""Benchmarks: each hot path against a baseline measured in the same run, reported as ratios.

``dg3dlab bench [--quick] [--json]``. Numbers depend on the machine; the ratios are the point.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np
import torch
import trimesh


@dataclass
class BenchRow:
    name: str
    seconds: float
    baseline: str
    baseline_seconds: float
    unit_count: int            # work items (queries, points…) per run, for throughput

    @property
    def speedup(self) -> float:
        return self.baseline_seconds / self.seconds if self.seconds > 0 else float("nan")

    def as_dict(self) -> dict:
        return {**asdict(self), "speedup": self.speedup,
                "per_second": self.unit_count / self.seconds if self.seconds else None}


def best_of(fn: Callable[[], object], repeat: int = 3) -> float:
    """Minimum wall time of ``repeat`` calls (the least disturbed one)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_fps(quick: bool) -> BenchRow:
    from .geometry.sampling import farthest_point_sampling, farthest_point_sampling_torch

    n, m = (4096, 1024) if quick else (8192, 2048)
    pts = np.random.default_rng(0).random((n, 3)).astype(np.float32)
    fast = best_of(lambda: farthest_point_sampling(pts, m))
    ref = best_of(lambda: farthest_point_sampling_torch(torch.from_numpy(pts), m), repeat=1)
    return BenchRow(f"fps {n}->{m} (fpsample)", fast, "torch loop", ref, m)


def bench_nn(quick: bool) -> BenchRow:
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    queries, cloud = rng.random((2048, 3)), rng.random((20480, 3))
    fast = best_of(lambda: cKDTree(cloud).query(queries, workers=-1))
    ref = best_of(lambda: torch.cdist(torch.from_numpy(queries), torch.from_numpy(cloud)).argmin(1))
    return BenchRow("nn 2048 into 20480 (cKDTree)", fast, "torch.cdist", ref, 2048)


def bench_mesh_sdf(quick: bool) -> list[BenchRow]:
    from .geometry.sdf import MeshSDF

    mesh = trimesh.creation.torus(0.3, 0.1, major_sections=400, minor_sections=130)  # 104 k faces
    rng = np.random.default_rng(0)
    n = 20_000 if quick else 100_000
    uniform = rng.uniform(-0.5, 0.5, (n, 3))
    near = mesh.sample(n, seed=0) + rng.normal(0, 0.01, (n, 3))
    sdf = MeshSDF(mesh)
    sub = uniform[:1000]
    t_trimesh = best_of(lambda: trimesh.proximity.signed_distance(mesh, sub), repeat=1) * (n / len(sub))
    rows = [BenchRow(f"mesh sdf, {n // 1000}k uniform queries, 104k faces", best_of(lambda: sdf(uniform)),
                     "trimesh.proximity (extrapolated from 1k)", t_trimesh, n),
            BenchRow(f"mesh sdf, {n // 1000}k near-surface queries", best_of(lambda: sdf(near)),
                     "trimesh.proximity (extrapolated from 1k)", t_trimesh, n)]
    unsorted = _unsorted_distance(sdf, uniform)
    rows.append(BenchRow("mesh distance, Morton-sorted queries", best_of(lambda: sdf.unsigned(uniform)),
                         "same, unsorted", unsorted, n))
    return rows


def _unsorted_distance(sdf, points) -> float:
    def run():
        sdf._tree.squared_distance(sdf.vertices, sdf.faces, np.ascontiguousarray(points))
    return best_of(run)


def bench_marching_cubes(quick: bool) -> BenchRow:
    from .geometry.grid import evaluate_grid, marching_cubes

    r = 64 if quick else 128
    values = evaluate_grid(lambda p: np.linalg.norm(p, axis=1) - 0.3, r)
    t = best_of(lambda: marching_cubes(values))
    t_eval = best_of(lambda: evaluate_grid(lambda p: np.linalg.norm(p, axis=1) - 0.3, r))
    return BenchRow(f"marching cubes {r}^3 (skimage)", t, f"grid evaluation {r}^3 (numpy)", t_eval, r ** 3)


def run_bench(quick: bool = False) -> list[BenchRow]:
    rows = [bench_fps(quick), bench_nn(quick), *bench_mesh_sdf(quick), bench_marching_cubes(quick)]
    return rows


def format_rows(rows: list[BenchRow]) -> str:
    lines = [f"{'benchmark':<48s} {'time':>9s} {'baseline':<42s} {'time':>9s} {'ratio':>7s}"]
    for r in rows:
        lines.append(f"{r.name:<48s} {r.seconds * 1e3:7.1f}ms {r.baseline:<42s} "
                     f"{r.baseline_seconds * 1e3:7.1f}ms {r.speedup:6.1f}x")
    return "\n".join(lines)
