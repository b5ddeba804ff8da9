"""Dense grids of query points, chunked evaluation, and marching cubes → mesh.

A grid of resolution R spans [-bound, bound]³ with R points per axis (spacing 2·bound/(R-1)),
indexed [i, j, k] ↔ (x, y, z).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import trimesh

DEFAULT_BOUND = 0.55  # the unit box [-0.5, 0.5]³ plus a margin so surfaces touching it close


def grid_points(resolution: int, bound: float = DEFAULT_BOUND) -> np.ndarray:
    """(R³, 3) float32 grid points in x-major order (reshape to (R, R, R) after evaluation)."""
    axis = np.linspace(-bound, bound, resolution, dtype=np.float32)
    x, y, z = np.meshgrid(axis, axis, axis, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)


def evaluate_grid(fn: Callable[[np.ndarray], np.ndarray], resolution: int,
                  bound: float = DEFAULT_BOUND, chunk: int = 262_144,
                  progress: bool = False) -> np.ndarray:
    """Evaluate ``fn`` ((n, 3) → (n,)) on the grid in chunks; returns (R, R, R) float32.

    Chunking bounds memory: a 256³ grid is 16.8 M points but only ``chunk`` are alive at once
    (the coordinates of each chunk are generated on the fly, never the whole grid).
    """
    axis = np.linspace(-bound, bound, resolution, dtype=np.float32)
    total = resolution ** 3
    out = np.empty(total, dtype=np.float32)
    starts = range(0, total, chunk)
    if progress:
        from tqdm.auto import tqdm
        starts = tqdm(starts, desc=f"grid {resolution}³", unit="chunk")
    for s in starts:
        flat = np.arange(s, min(s + chunk, total))
        i, rem = np.divmod(flat, resolution * resolution)
        j, k = np.divmod(rem, resolution)
        pts = np.stack([axis[i], axis[j], axis[k]], axis=1)
        out[s:s + len(flat)] = np.asarray(fn(pts), dtype=np.float32).reshape(-1)
    return out.reshape(resolution, resolution, resolution)


def evaluate_grid_narrow_band(fn: Callable[[np.ndarray], np.ndarray], resolution: int,
                              bound: float = DEFAULT_BOUND, band: float = 0.04,
                              coarse: int | None = None) -> tuple[np.ndarray, float]:
    """Like :func:`evaluate_grid`, but exact only near the surface; returns (values, fraction
    of the grid evaluated exactly).

    A coarse grid (``coarse`` points per axis, default R/2) is evaluated first; the fine points in
    coarse cells with some |value| < ``band`` (dilated by one cell) are evaluated exactly, the rest
    take the trilinear interpolation of the coarse grid — far from the surface only the sign matters
    to marching cubes. Safe when every surface point has a coarse sample within ``band``: i.e.
    band ≥ √3/2 · the coarse spacing (0.031 for 32 points over 1.1) and the field is a (truncated)
    distance no flatter than that. A learned SDF truncated at 0.05 qualifies with band 0.04.
    """
    from scipy.ndimage import binary_dilation, map_coordinates

    rc = coarse or max(8, resolution // 2)
    coarse_values = evaluate_grid(fn, rc, bound)
    near = binary_dilation(np.abs(coarse_values) < band, iterations=1)
    axis = np.linspace(-bound, bound, resolution, dtype=np.float32)
    pos = (axis + bound) / (2 * bound) * (rc - 1)                         # fine axis in coarse units
    cell = np.clip(np.rint(pos).astype(int), 0, rc - 1)
    mask = near[np.ix_(cell, cell, cell)]                                 # (R, R, R)
    i, j, k = np.meshgrid(pos, pos, pos, indexing="ij")
    values = map_coordinates(coarse_values, [i.ravel(), j.ravel(), k.ravel()], order=1,
                             mode="nearest").astype(np.float32).reshape(mask.shape)
    idx = np.nonzero(mask)
    if len(idx[0]):
        pts = np.stack([axis[idx[0]], axis[idx[1]], axis[idx[2]]], axis=1)
        values[idx] = np.asarray(fn(pts), dtype=np.float32).reshape(-1)
    return values, float(mask.mean()) + (rc / resolution) ** 3


class EmptySurfaceError(ValueError):
    """The field has no zero crossing inside the grid (nothing to mesh)."""


def marching_cubes(values: np.ndarray, level: float = 0.0, bound: float = DEFAULT_BOUND,
                   ) -> trimesh.Trimesh:
    """Mesh the ``level`` set of a (R, R, R) grid of values spanning [-bound, bound]³.

    Uses scikit-image's Lewiner marching cubes. Values are SDF-like (negative inside), so the
    triangles are oriented with outward normals.
    """
    from skimage import measure

    values = np.asarray(values, dtype=np.float32)
    if not (values.min() < level < values.max()):
        raise EmptySurfaceError(
            f"no surface at level {level}: field spans [{values.min():.4g}, {values.max():.4g}]"
        )
    r = values.shape[0]
    spacing = 2 * bound / (r - 1)
    verts, faces, _normals, _ = measure.marching_cubes(values, level=level,
                                                       spacing=(spacing,) * 3)
    verts = verts - bound
    # With values increasing outward (SDF convention) skimage's winding is counter-clockwise
    # seen from outside, i.e. outward normals and positive volume; tests check this.
    return trimesh.Trimesh(verts, faces, process=False)


def sdf_to_mesh(sdf: Callable[[np.ndarray], np.ndarray], resolution: int = 64,
                bound: float = DEFAULT_BOUND, level: float = 0.0, progress: bool = False,
                narrow_band: float | None = None) -> trimesh.Trimesh:
    """Evaluate an SDF on a grid and mesh its zero level set.

    ``narrow_band`` (e.g. 0.04): evaluate exactly only near the surface
    (:func:`evaluate_grid_narrow_band`) — 3–5× fewer queries for a learned decoder.
    """
    if narrow_band:
        values, _ = evaluate_grid_narrow_band(sdf, resolution, bound, band=narrow_band)
    else:
        values = evaluate_grid(sdf, resolution, bound, progress=progress)
    return marching_cubes(values, level, bound)
