"""Surface sampling and the paper's two-stage downsampling (random 4·M subset, then FPS to M).

Two FPS implementations: :func:`farthest_point_sampling` (fast, ``fpsample``'s C++ kd-tree
bucket version) and :func:`farthest_point_sampling_torch` (a short readable loop, the teaching
and test reference). From the same start index both select the same points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import trimesh

DEFAULT_NUM_POINTS = 20480  # the paper's N


@dataclass
class SurfaceSamples:
    """Points on a surface with their unit normals.

    points:  (N, 3) float32, same units as the mesh
    normals: (N, 3) float32 unit outward normals (of the face each point lies on)
    face_index: (N,) int64 face each point was drawn from
    """

    points: np.ndarray
    normals: np.ndarray
    face_index: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def sample_surface(mesh: trimesh.Trimesh, n: int = DEFAULT_NUM_POINTS,
                   seed: int | np.random.Generator | None = 0) -> SurfaceSamples:
    """Area-weighted uniform samples on the surface, with face normals.

    Each point picks a face with probability ∝ area, then uniform barycentric coordinates
    (the square-root trick), so the density is uniform per unit area.
    """
    rng = _rng(seed)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    tri = vertices[faces]                                          # (F, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # (F, 3), |cross| = 2·area
    doubled_area = np.linalg.norm(cross, axis=1)
    cdf = np.cumsum(doubled_area)
    face_index = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    face_index = np.minimum(face_index, len(faces) - 1)
    r1 = np.sqrt(rng.random(n))[:, None]
    r2 = rng.random(n)[:, None]
    t = tri[face_index]
    points = (1 - r1) * t[:, 0] + r1 * (1 - r2) * t[:, 1] + r1 * r2 * t[:, 2]
    normals = cross[face_index] / np.maximum(doubled_area[face_index, None], 1e-30)
    return SurfaceSamples(points.astype(np.float32), normals.astype(np.float32), face_index)


def farthest_point_sampling(points: np.ndarray, m: int, start_index: int = 0) -> np.ndarray:
    """Indices (m,) of an FPS subset of ``points`` (N, 3), starting at ``start_index``.

    Uses ``fpsample``'s C++ vanilla FPS: exact, and 4–40× faster than the torch loop. (Its
    "bucket" variants are faster still but ignore ``start_idx`` and choose other points, so the
    result would no longer be reproducible against the reference.)
    """
    import fpsample

    points = np.ascontiguousarray(points, dtype=np.float32)
    n = len(points)
    if not 0 < m <= n:
        raise ValueError(f"cannot select {m} points out of {n}")
    if m == n:
        return _fps_order_all(points, start_index)
    idx = fpsample.fps_sampling(points, m, start_idx=start_index)
    return np.asarray(idx, dtype=np.int64)


def _fps_order_all(points: np.ndarray, start_index: int) -> np.ndarray:
    # fpsample refuses n_samples == n; the FPS order of all points is still well defined.
    return farthest_point_sampling_torch(torch.from_numpy(points), len(points), start_index).numpy()


def farthest_point_sampling_torch(points: torch.Tensor, m: int, start_index: int = 0) -> torch.Tensor:
    """Readable reference FPS (the teaching version; same indices as the fast one): (N, 3) → (m,) int64 indices.

    Keep, for every point, its distance to the chosen set; repeatedly take the farthest.
    """
    # Deliberately simple: O(N·m) work in m Python steps.

    n = points.shape[0]
    chosen = torch.empty(m, dtype=torch.long)
    nearest_sq = torch.full((n,), float("inf"), dtype=points.dtype)   # (N,) distance² to the set
    current = start_index
    for i in range(m):
        chosen[i] = current
        d_sq = ((points - points[current]) ** 2).sum(dim=1)            # (N,)
        nearest_sq = torch.minimum(nearest_sq, d_sq)
        current = int(torch.argmax(nearest_sq))
    return chosen


def two_stage_downsample(points: np.ndarray, m: int, oversample: int = 4,
                         seed: int | np.random.Generator | None = 0) -> np.ndarray:
    """Indices (m,) into ``points`` (N, 3): a random subset of oversample·M, then FPS to M.

    This is how the VecSet VAE chooses its query points X0 (paper §3.1, release: 8192 random
    points then FPS to 2048). The random stage makes FPS cheap; FPS spreads the queries evenly.
    """
    rng = _rng(seed)
    n = len(points)
    k = min(n, oversample * m)
    subset = rng.choice(n, size=k, replace=False) if k < n else rng.permutation(n)
    fps = farthest_point_sampling(points[subset], m, start_index=0)
    return subset[fps]


def morton_order(points: np.ndarray, bits: int = 10,
                 bounds: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Permutation (N,) sorting points along a Z-order (Morton) curve of 2^bits cells per axis.

    The cells span ``bounds`` = (lo, hi) (default: the points' own bounding box); give two
    clouds the same bounds to sort them on the same curve.
    """
    lo, hi = (points.min(0), points.max(0)) if bounds is None else map(np.asarray, bounds)
    unit = np.clip((points - lo) / np.maximum(hi - lo, 1e-12), 0.0, 1.0)
    cells = (unit * (2 ** bits - 1)).astype(np.uint64)
    code = np.zeros(len(points), dtype=np.uint64)
    for b in range(bits):
        for axis in range(3):
            code |= ((cells[:, axis] >> np.uint64(b)) & np.uint64(1)) << np.uint64(3 * b + axis)
    return np.argsort(code, kind="stable")
