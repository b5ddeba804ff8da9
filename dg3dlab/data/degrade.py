"""Degradations: make the coarse partner of a fine shape (paper §3.3 and supplement).

The paper reconstructs every fine object with an LRM (Instant3D) from four orthographic views,
which blurs detail by an amount that adapts to the object. We imitate that with
:func:`sparse_view_reconstruction` (the default) and also provide the classic alternatives the
paper argues against: Taubin smoothing, quadric decimation and low-resolution re-meshing.

Every degradation maps a fine mesh in the unit box to a coarse mesh *in the same frame*, is a
named, parametrised function, and draws its randomness only from ``seed``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np
import trimesh
from scipy import ndimage

from dg3dlab.core.errors import MeshError
from dg3dlab.geometry.grid import EmptySurfaceError, marching_cubes
from dg3dlab.geometry.sdf import MeshSDF, SDFFunction

# (axis, camera on the + side?) for the views used by the sparse-view reconstruction: the four
# side views (+x, −x, +z, −z) and the top (+y), as an LRM's orthographic ring plus one above.
SPARSE_VIEWS: tuple[tuple[int, bool], ...] = ((0, True), (0, False), (2, True), (2, False), (1, True))


@dataclass(frozen=True)
class SparseViewParams:
    """Parameters of the sparse-view reconstruction imitation (defaults: measured recipe).

    view_resolution: depth-map / carving resolution (voxels per side of the view window)
    extent:          side of the square orthographic view window (world units, box is 1)
    depth_noise:     std of the depth error after smoothing (world units)
    noise_smooth_px: Gaussian σ (pixels) of the depth noise — LRM errors are low-frequency
    output_resolution: resolution the carved volume is averaged down to (the "LRM's" grid)
    blur_sigma:      Gaussian σ in output voxels applied to the soft occupancy
    """

    view_resolution: int = 80
    extent: float = 1.1
    depth_noise: float = 0.01
    noise_smooth_px: float = 2.0
    output_resolution: int = 40
    blur_sigma: float = 1.25
    views: tuple[tuple[int, bool], ...] = field(default=SPARSE_VIEWS)


class NothingLeftError(EmptySurfaceError, MeshError):
    """A degradation left no surface to mesh: every part of the input is thinner than the
    degradation's grid, or the mesh is open and encloses no volume. (An
    :class:`EmptySurfaceError`, so callers that skip empty surfaces skip it too.)"""


def nothing_left(method: str, fine: trimesh.Trimesh, cell: float, where: str) -> NothingLeftError:
    """The one-line error for a ``method`` whose grid (cells of ``cell`` unit-box units) kept
    nothing of ``fine``: says why and what to try, without quoting field values."""
    merged = fine.copy()
    merged.merge_vertices()                # files such as STL repeat every vertex per face
    _, uses = np.unique(merged.edges_sorted, axis=0, return_counts=True)
    if (uses == 1).any():                  # a boundary edge: the surface has a hole
        why = (f"the mesh is open (not watertight) and what it encloses is thinner than the {where} "
               f"(cells of {cell:.3g} of the unit box), so there is no inside to rebuild")
    else:
        why = (f"every part of the mesh is thinner than the {where} (cells of {cell:.3g} of the unit box; "
               f"parts thinner than about {2 * cell:.2g} vanish)")
    return NothingLeftError(f"{method} left nothing to mesh: {why}; --method taubin or --method decimate "
                            f"keep thin parts")


def _cell_centres(resolution: int, extent: float) -> np.ndarray:
    h = extent / resolution
    return (-extent / 2 + (np.arange(resolution) + 0.5) * h).astype(np.float32)


def sdf_on_cells(sdf: SDFFunction, resolution: int, extent: float) -> np.ndarray:
    """(R, R, R) signed distances at the cell centres of a grid over [-extent/2, extent/2]³."""
    c = _cell_centres(resolution, extent)
    x, y, z = np.meshgrid(c, c, c, indexing="ij")
    pts = np.stack([x.ravel(), y.ravel(), z.ravel()], 1)
    return np.asarray(sdf(pts), dtype=np.float32).reshape(resolution, resolution, resolution)


def depth_map(sdf_grid: np.ndarray, axis: int, positive_side: bool) -> np.ndarray:
    """Orthographic depth (in cells) of the first surface crossing along ``axis``.

    The camera sits on the + side of ``axis`` when ``positive_side`` (rays walk toward −axis).
    Returns (R, R) float32 with np.inf where the ray misses; the remaining two axes keep their
    order. Sub-cell accuracy by linear interpolation of the SDF between the last outside and
    first inside sample — the depth a ray caster would report, up to that interpolation.
    """
    g = np.moveaxis(sdf_grid, axis, 0)
    if positive_side:
        g = g[::-1]
    inside = g < 0
    hit = inside.any(axis=0)
    first = np.argmax(inside, axis=0)                                     # (R, R)
    s_in = np.take_along_axis(g, first[None], 0)[0]
    s_out = np.take_along_axis(g, np.maximum(first - 1, 0)[None], 0)[0]
    frac = np.where(first > 0, s_out / np.maximum(s_out - s_in, 1e-12), 1.0)
    depth = first - 1 + frac                                              # index along the ray
    return np.where(hit, depth, np.inf).astype(np.float32)


def carve(depths: list[np.ndarray], views, resolution: int) -> np.ndarray:
    """Space carving: a cell is occupied iff every view sees it at or behind its depth map."""
    occupied = np.ones((resolution,) * 3, dtype=bool)
    t = np.arange(resolution, dtype=np.float32)[:, None, None]            # index along the ray
    for depth, (axis, positive_side) in zip(depths, views):
        behind = t >= depth[None] - 0.5                                   # (R, R, R) in ray order
        if positive_side:
            behind = behind[::-1]
        occupied &= np.moveaxis(behind, 0, axis)
    return occupied


def sparse_view_reconstruction(fine: trimesh.Trimesh, sdf: SDFFunction | None = None,
                               seed: int = 0, params: SparseViewParams = SparseViewParams(),
                               ) -> trimesh.Trimesh:
    """Coarse shape as a sparse-view reconstructor would give it.

    1. depth maps of the fine shape from 5 orthographic views (4 sides + top);
    2. a smooth depth error (white noise, Gaussian-blurred, rescaled to ``depth_noise``);
    3. space carving from the noisy depth maps;
    4. averaging down to ``output_resolution`` and a Gaussian blur: the limited resolution and
       smoothness of a feed-forward reconstruction;
    5. marching cubes of the soft occupancy at 0.5.

    ``sdf`` (optional) is the fine shape's exact SDF (procedural shapes); otherwise the mesh's
    own signed distance is used.
    """
    p = params
    if p.view_resolution % p.output_resolution:
        raise ValueError("view_resolution must be a multiple of output_resolution")
    rng = np.random.default_rng(seed)
    sdf = sdf or MeshSDF(fine)
    grid = sdf_on_cells(sdf, p.view_resolution, p.extent)
    cell = p.extent / p.view_resolution
    if not (grid < 0).any():
        raise nothing_left("sparse_view", fine, cell, "carving grid")
    depths = []
    for axis, positive_side in p.views:
        d = depth_map(grid, axis, positive_side)
        noise = ndimage.gaussian_filter(rng.standard_normal(d.shape), p.noise_smooth_px)
        noise *= (p.depth_noise / cell) / max(noise.std(), 1e-12)
        depths.append(d + noise.astype(np.float32))
    occupied = carve(depths, p.views, p.view_resolution).astype(np.float32)
    f = p.view_resolution // p.output_resolution
    r = p.output_resolution
    soft = occupied.reshape(r, f, r, f, r, f).mean(axis=(1, 3, 5))
    soft = ndimage.gaussian_filter(soft, p.blur_sigma, mode="constant")
    if not soft.max() > 0.5:
        raise nothing_left("sparse_view", fine, p.extent / p.output_resolution, "reconstruction grid")
    pad = 2
    soft = np.pad(soft, pad)
    h = p.extent / r
    bound = p.extent / 2 - h / 2 + pad * h                                # outermost padded centre
    return _largest_volume_parts(marching_cubes(0.5 - soft, 0.0, bound))


def _largest_volume_parts(mesh: trimesh.Trimesh, min_fraction: float = 0.01) -> trimesh.Trimesh:
    """Drop tiny floating fragments (< min_fraction of the largest part's faces)."""
    parts = mesh.split(only_watertight=False)
    if len(parts) <= 1:
        return mesh
    biggest = max(len(part.faces) for part in parts)
    keep = [part for part in parts if len(part.faces) >= min_fraction * biggest]
    return trimesh.util.concatenate(keep)


def taubin_smoothing(fine: trimesh.Trimesh, sdf: SDFFunction | None = None, seed: int = 0,
                     iterations: int = 30, lamb: float = 0.5, nu: float = 0.53) -> trimesh.Trimesh:
    """Taubin λ|μ smoothing (shrink-free low-pass): removes high frequencies uniformly."""
    mesh = fine.copy()
    trimesh.smoothing.filter_taubin(mesh, lamb=lamb, nu=nu, iterations=iterations)
    return mesh


def quadric_decimation(fine: trimesh.Trimesh, sdf: SDFFunction | None = None, seed: int = 0,
                       target_faces: int = 1500) -> trimesh.Trimesh:
    """Quadric-error decimation (fast-simplification) to ``target_faces`` triangles."""
    target = min(target_faces, len(fine.faces))
    return fine.simplify_quadric_decimation(face_count=target)


def lowres_remesh(fine: trimesh.Trimesh, sdf: SDFFunction | None = None, seed: int = 0,
                  resolution: int = 32, extent: float = 1.1) -> trimesh.Trimesh:
    """Resample the SDF on a coarse grid and re-mesh: detail below the voxel size is lost."""
    sdf = sdf or MeshSDF(fine)
    grid = np.pad(sdf_on_cells(sdf, resolution, extent), 1, constant_values=1.0)
    h = extent / resolution
    if not (grid < 0).any():
        raise nothing_left("lowres", fine, h, "re-meshing grid")
    return marching_cubes(grid, 0.0, extent / 2 - h / 2 + h)


Degradation = Callable[..., trimesh.Trimesh]
DEGRADATIONS: dict[str, Degradation] = {
    "sparse_view": sparse_view_reconstruction,
    "taubin": taubin_smoothing,
    "decimate": quadric_decimation,
    "lowres": lowres_remesh,
}
DEFAULT_DEGRADATION = "sparse_view"


def degrade(name: str, fine: trimesh.Trimesh, sdf: SDFFunction | None = None, seed: int = 0,
            **params) -> trimesh.Trimesh:
    """Apply the named degradation; ``params`` override its defaults."""
    if name not in DEGRADATIONS:
        raise ValueError(f"unknown degradation {name!r}; choose one of {', '.join(DEGRADATIONS)}")
    fn = DEGRADATIONS[name]
    if name == "sparse_view" and params:
        return fn(fine, sdf, seed, SparseViewParams(**params))
    return fn(fine, sdf, seed, **params)


def degradation_params(name: str) -> dict:
    """The default parameters of a degradation (for manifests)."""
    import inspect

    if name == "sparse_view":
        return asdict(SparseViewParams())
    sig = inspect.signature(DEGRADATIONS[name])
    return {k: p.default for k, p in sig.parameters.items() if k not in ("fine", "sdf", "seed")}
