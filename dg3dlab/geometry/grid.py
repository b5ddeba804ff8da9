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


DEFAULT_NARROW_BAND = 0.03   # the seed band of evaluate_grid_narrow_band (unit-box units)
DEFAULT_FINE_BAND_CELLS = 1.0  # the seed band over a half-resolution narrow-band grid (fine spacings)
HIERARCHY_FROM = 96          # resolutions from here on are seeded by the narrow band at half resolution


def _crossing_corners(values: np.ndarray, level: float) -> np.ndarray:
    """(R, R, R) bool: the corners of every grid cell whose 8 corner values straddle ``level``
    — exactly the values marching cubes reads."""
    inside = values < level
    r0, r1, r2 = (n - 1 for n in values.shape)
    first = inside[:r0, :r1, :r2]
    crossing = np.zeros((r0, r1, r2), bool)
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                crossing |= inside[a:r0 + a, b:r1 + b, c:r2 + c] != first
    corners = np.zeros(values.shape, bool)
    for a in (0, 1):
        for b in (0, 1):
            for c in (0, 1):
                corners[a:r0 + a, b:r1 + b, c:r2 + c] |= crossing
    return corners


def upsample_trilinear(coarse: np.ndarray, resolution: int) -> np.ndarray:
    """(Rc, Rc, Rc) grid values → (R, R, R) float32: the trilinear interpolation at the points
    of an R-grid spanning the same box. Separable — one linear pass per axis — which is ~8×
    faster than ``scipy.ndimage.map_coordinates(order=1)`` at 64³ → 128³ (tested equal)."""
    rc = coarse.shape[0]
    pos = np.linspace(0.0, rc - 1, resolution)                            # fine axis in coarse units
    below = np.clip(np.floor(pos).astype(np.int64), 0, rc - 2)
    weight = (pos - below).astype(np.float32)
    out = np.asarray(coarse, dtype=np.float32)
    for ax in range(3):
        shape = [1, 1, 1]
        shape[ax] = resolution
        lo, hi = np.take(out, below, axis=ax), np.take(out, below + 1, axis=ax)
        out = lo + weight.reshape(shape) * (hi - lo)
    return out


def evaluate_grid_narrow_band(fn: Callable[[np.ndarray], np.ndarray], resolution: int,
                              bound: float = DEFAULT_BOUND, band: float = DEFAULT_NARROW_BAND,
                              stride: int = 3, level: float = 0.0,
                              fine_band_cells: float = DEFAULT_FINE_BAND_CELLS,
                              hierarchy_from: int = HIERARCHY_FROM) -> tuple[np.ndarray, float]:
    """Like :func:`evaluate_grid`, but exact only near the surface; returns (values, fraction
    of the grid's size evaluated exactly, every coarser pass included).

    1. A coarse grid seeds the fine one: the other fine points take its trilinear
       interpolation — far from the surface only the sign matters to marching cubes. Up to
       ``hierarchy_from - 1`` the coarse grid has one point every ``stride`` fine spacings and
       is evaluated densely (its points *are* fine grid points when ``stride`` divides R − 1,
       e.g. R = 64, stride 3). From ``hierarchy_from`` on it is this same narrow-band grid at
       half the resolution (128³ ← 64³ ← 22³ dense), so its values near the surface are
       already exact and the interpolation there is close.
    2. Exact wherever the interpolation is within a seed band of ``level``: ``band`` (unit-box
       units) over a dense coarse grid, ``fine_band_cells`` fine spacings over a narrow-band one.
    3. Surface tracking: every cell whose corner values straddle ``level`` gets all 8 corners
       evaluated exactly; new values can move the crossing, so this repeats until no crossing
       cell has an inexact corner (each round only adds points: it stops).

    Marching cubes reads values only at corners of crossing cells, so the mesh is the dense
    grid's mesh unless the interpolated sign is wrong somewhere the tracking never reaches: a
    surface component thinner than the coarse spacing whose interpolation stays farther than
    the seed band from ``level`` (tests: a 0.016-thick plate is found at 64³ with band 0.02, at
    48³ only with 0.03). ``python research/check_narrow_band.py --data PAIRS --every 6`` on 30
    learned classroom SDFs (15 held-out pairs, fine + coarse, 64³): band 0.03, no sign differs
    from the dense grid and the crossing values are equal, with 18 % of the grid queried
    (8–30 %), 4.8× faster than dense; band 0.02: one grid point's sign differs (a one-voxel
    speck), 15 % queried, 5.9×. (The dilated-band method before it queried ~45 %.) At 128³
    (``--resolution 128``), the same 30: no sign differs, 8.3 % queried (2.6–15 %), 10.9× faster
    than dense; a seed band of 0.5 cells let one grid point differ on a studded brick.
    """
    r = resolution
    axis = np.linspace(-bound, bound, r, dtype=np.float32)
    hierarchical = r >= hierarchy_from
    if hierarchical:
        rc = (r + 1) // 2
        coarse_values, coarse_fraction = evaluate_grid_narrow_band(
            fn, rc, bound, band, stride, level, fine_band_cells, hierarchy_from)
        n_exact = coarse_fraction * rc ** 3
        nested = False
        seed_band = fine_band_cells * 2 * bound / (r - 1)
    else:
        nested = stride > 1 and (r - 1) % stride == 0
        rc = (r - 1) // stride + 1 if nested else max(2, -(-(r - 1) // stride) + 1)
        coarse_values = evaluate_grid(fn, rc, bound)
        n_exact = rc ** 3                   # the coarse pass, nested in the fine grid or not
        seed_band = band
    values = upsample_trilinear(coarse_values, r)
    exact = np.zeros((r, r, r), bool)
    if nested:
        values[::stride, ::stride, ::stride] = coarse_values
        exact[::stride, ::stride, ::stride] = True
    wanted = np.abs(values - level) < seed_band
    while True:
        wanted |= _crossing_corners(values, level)
        wanted &= ~exact
        idx = np.nonzero(wanted)
        if not len(idx[0]):
            break
        pts = np.stack([axis[idx[0]], axis[idx[1]], axis[idx[2]]], axis=1)
        values[idx] = np.asarray(fn(pts), dtype=np.float32).reshape(-1)
        exact[idx] = True
        n_exact += len(idx[0])
        wanted = np.zeros_like(exact)
    return values, n_exact / r ** 3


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

    ``narrow_band`` (e.g. ``DEFAULT_NARROW_BAND``): evaluate exactly only near the surface
    (:func:`evaluate_grid_narrow_band`) — ~5× fewer queries for a learned decoder at 64³,
    ~12× at 128³.
    """
    if narrow_band:
        values, _ = evaluate_grid_narrow_band(sdf, resolution, bound, band=narrow_band,
                                              level=level)
    else:
        values = evaluate_grid(sdf, resolution, bound, progress=progress)
    return marching_cubes(values, level, bound)
