"""Meshes from outside the ten shape families, to test how a model trained on the families
behaves off them: 14 built here (a torus, two torus knots, a spring, chain links, a capsule, a box
with holes, a snowman, merged solids, a jack, a spiky sphere, a gyroid ball, an icosahedron, a
cone) and the 4 meshes inside the pyvista wheel (nut, ant, airplane, sphere), with no download.

:func:`out_of_family_builders` gives each one's builder (name → a function making the mesh, so a
caller builds only what it needs); :func:`out_of_family_meshes` builds them. The meshes come in
their own frames and scales: normalise them (``geometry.io.normalize_mesh``) as any input.
Implicit shapes are signed-distance functions meshed by marching cubes at
:data:`OUT_OF_FAMILY_RESOLUTION`³ over the unit box; all is deterministic.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from dg3dlab.data.samples import unseen_meshes
from dg3dlab.geometry.grid import sdf_to_mesh
from dg3dlab.geometry.io import load_mesh

OUT_OF_FAMILY_RESOLUTION = 128   # marching-cubes grid of the implicit shapes


def _tube(curve: np.ndarray, radius: float) -> Callable:
    """SDF of a tube of ``radius`` around a densely sampled closed or open curve (K, 3)."""
    tree = cKDTree(curve)
    return lambda p: (tree.query(np.asarray(p, np.float64))[0] - radius).astype(np.float32)


def _knot(p: int, q: int, n: int = 4000) -> np.ndarray:
    """(n, 3) points along a (p, q) torus knot."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    r = 0.25 + 0.1 * np.cos(q * t)
    return np.stack([r * np.cos(p * t), 0.1 * np.sin(q * t), r * np.sin(p * t)], 1)


def _helix() -> np.ndarray:
    """(5000, 3) points along a five-turn helix of radius 0.25 and height 0.8."""
    t = np.linspace(0, 10 * np.pi, 5000)
    return np.stack([0.25 * np.cos(t), t / (10 * np.pi) * 0.8 - 0.4, 0.25 * np.sin(t)], 1)


def _box(p, half):
    q = np.abs(p) - np.asarray(half)
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)


def _sphere(p, c, r):
    return np.linalg.norm(p - np.asarray(c), axis=1) - r


def _cyl(p, axis, r, half):
    """A capped cylinder along coordinate ``axis``."""
    other = [i for i in range(3) if i != axis]
    d = np.stack([np.linalg.norm(p[:, other], axis=1) - r, np.abs(p[:, axis]) - half], 1)
    return np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(1), 0)


def _spiky(p):
    dirs = trimesh.creation.icosphere(1).vertices                          # 42 directions
    d = _sphere(p, (0, 0, 0), 0.22)
    for u in dirs:
        s = np.clip(p @ u, 0, 0.45)                                         # along the spike
        radial = np.linalg.norm(p - s[:, None] * u, axis=1)
        d = np.minimum(d, radial - 0.05 * (1 - s / 0.45))
    return d


def _gyroid_ball(p):
    k = 2 * np.pi / 0.3
    x, y, z = (p * k).T
    g = np.abs(np.sin(x) * np.cos(y) + np.sin(y) * np.cos(z) + np.sin(z) * np.cos(x)) / k - 0.025
    return np.maximum(g, _sphere(p, (0, 0, 0), 0.45))


def _chain(p):
    def torus(q, R=0.2, r=0.05):
        return np.hypot(np.hypot(q[:, 0], q[:, 2]) - R, q[:, 1]) - r
    a = torus(p - [0.13, 0, 0])
    b = torus((p + [0.13, 0, 0])[:, [0, 2, 1]])
    return np.minimum(a, b)


def _box_with_holes(p):
    holes = np.minimum.reduce([_cyl(p, 0, 0.12, 1), _cyl(p, 1, 0.12, 1), _cyl(p, 2, 0.12, 1)])
    return np.maximum(_box(p, (0.35, 0.3, 0.35)), -holes)


def _snowman(p):
    return np.minimum.reduce([_sphere(p, (0, -0.25, 0), 0.2), _sphere(p, (0, 0.03, 0), 0.15),
                              _sphere(p, (0, 0.25, 0), 0.1)])


def _merged_solids(p):
    return np.minimum.reduce([_box(p - [0, -0.3, 0], (0.35, 0.08, 0.25)), _cyl(p - [0.1, 0, 0], 1, 0.1, 0.3),
                              _sphere(p, (-0.2, 0.05, 0.05), 0.17)])


def _jack(p):
    bars = [_box(p, (0.4, 0.05, 0.05)), _box(p, (0.05, 0.4, 0.05)), _box(p, (0.05, 0.05, 0.4))]
    balls = [_sphere(p, c, 0.08) for c in np.vstack([np.eye(3), -np.eye(3)]) * 0.4]
    return np.minimum.reduce(bars + balls)


def _sdf_mesh(fn, resolution: int = OUT_OF_FAMILY_RESOLUTION) -> trimesh.Trimesh:
    return sdf_to_mesh(lambda x: np.asarray(fn(np.asarray(x, np.float64)), np.float32), resolution)


def out_of_family_builders() -> dict[str, Callable[[], trimesh.Trimesh]]:
    """name → a function that builds that out-of-family mesh (in its own frame): the 14 made here,
    then those of the pyvista wheel found installed (``pyvista_nut``, ``pyvista_ant``,
    ``pyvista_airplane``, ``pyvista_sphere``), in a fixed order."""
    import pyvista.examples as ex

    builders = {
        "torus": lambda: trimesh.creation.torus(0.35, 0.1),
        "torus_knot_2_3": lambda: _sdf_mesh(_tube(_knot(2, 3), 0.05)),
        "torus_knot_3_5": lambda: _sdf_mesh(_tube(_knot(3, 5), 0.035)),
        "helix_spring": lambda: _sdf_mesh(_tube(_helix(), 0.04)),
        "chain_links": lambda: _sdf_mesh(_chain),
        "capsule": lambda: trimesh.creation.capsule(height=0.6, radius=0.18),
        "box_with_holes": lambda: _sdf_mesh(_box_with_holes),
        "snowman": lambda: _sdf_mesh(_snowman),
        "merged_solids": lambda: _sdf_mesh(_merged_solids),
        "jack": lambda: _sdf_mesh(_jack),
        "spiky_sphere": lambda: _sdf_mesh(_spiky),
        "gyroid_ball": lambda: _sdf_mesh(_gyroid_ball),
        "icosahedron": lambda: trimesh.creation.icosahedron(),
        "cone": lambda: trimesh.creation.cone(0.3, 0.8, sections=64),
    }
    for name, path in {**unseen_meshes(), "pyvista_sphere": Path(ex.spherefile)}.items():
        if Path(path).is_file():
            key = name if name.startswith("pyvista") else f"pyvista_{name}"
            builders[key] = lambda path=path: load_mesh(path)
    return builders


def out_of_family_meshes(names: Iterable[str] | None = None) -> dict[str, trimesh.Trimesh]:
    """The out-of-family meshes ``names`` (default: all of :func:`out_of_family_builders`, in its
    order), built → name → mesh; an unknown name is a KeyError that lists the known ones."""
    builders = out_of_family_builders()
    names = list(builders) if names is None else list(names)
    unknown = [n for n in names if n not in builders]
    if unknown:
        raise KeyError(f"unknown out-of-family meshes {', '.join(unknown)}; known: {', '.join(builders)}")
    return {n: builders[n]() for n in names}
