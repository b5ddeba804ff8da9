"""Point clouds and links as small triangle meshes, so every 3-D view (static render, k3d scene,
pyvista) can show query points and their matches with the same ``show`` call.

Each glyph mesh carries its kind in ``mesh.metadata["dg3dlab_glyph"]`` (``"points"`` or
``"links"``). :func:`glyph_points` and :func:`glyph_segments` read the points / segment ends back
from the *vertices* (the centre of each octahedron, the centres of each prism's two end
triangles), so a glyph that was moved, rotated or scaled since is still read correctly; the
viewer then draws real points and lines (k3d ``points`` / ``lines``, pyvista point sprites and
line segments) of a size that can be seen, instead of specks of a few pixels.
"""

from __future__ import annotations

import numpy as np
import trimesh

__all__ = ["GLYPH_KEY", "points_mesh", "links_mesh", "glyph_kind", "glyph_points", "glyph_segments"]

GLYPH_KEY = "dg3dlab_glyph"
_PER_GLYPH = {"points": (6, 8), "links": (6, 6)}       # vertices, faces per point / per link


def points_mesh(points: np.ndarray, radius: float = 0.006) -> trimesh.Trimesh:
    """(P, 3) points → one mesh of P small octahedra (8 faces each), tagged as a points glyph."""
    unit = trimesh.Trimesh(*_octahedron(), process=False)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    verts = points[:, None, :] + radius * unit.vertices[None]                # (P, 6, 3)
    faces = unit.faces[None] + 6 * np.arange(len(points))[:, None, None]     # (P, 8, 3)
    return trimesh.Trimesh(verts.reshape(-1, 3), faces.reshape(-1, 3), process=False,
                           metadata={GLYPH_KEY: "points"})


def _octahedron() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                  [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return v, f


def links_mesh(a: np.ndarray, b: np.ndarray, radius: float = 0.002) -> trimesh.Trimesh:
    """Segments a[i]–b[i] (P, 3) as thin triangular prisms (one mesh, 6 faces per link), tagged
    as a links glyph."""
    a, b = np.asarray(a, np.float64).reshape(-1, 3), np.asarray(b, np.float64).reshape(-1, 3)
    d = b - a
    length = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / np.maximum(length, 1e-12)
    helper = np.where(np.abs(d[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    u = np.cross(d, helper)
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-12)
    w = np.cross(d, u)
    angles = np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])
    ring = radius * (np.cos(angles)[None, :, None] * u[:, None] + np.sin(angles)[None, :, None] * w[:, None])
    verts = np.concatenate([a[:, None] + ring, b[:, None] + ring], axis=1)   # (P, 6, 3)
    side = np.array([[0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [2, 0, 3], [2, 3, 5]])
    faces = side[None] + 6 * np.arange(len(a))[:, None, None]
    return trimesh.Trimesh(verts.reshape(-1, 3), faces.reshape(-1, 3), process=False,
                           metadata={GLYPH_KEY: "links"})


def glyph_kind(mesh: trimesh.Trimesh) -> str | None:
    """``"points"`` / ``"links"`` for a mesh made by :func:`points_mesh` / :func:`links_mesh`
    whose vertex and face counts still fit that glyph, else None (draw it as a plain mesh)."""
    kind = (getattr(mesh, "metadata", None) or {}).get(GLYPH_KEY)
    if kind not in _PER_GLYPH:
        return None
    nv, nf = _PER_GLYPH[kind]
    n = len(mesh.vertices) // nv
    return kind if n and len(mesh.vertices) == n * nv and len(mesh.faces) == n * nf else None


def _blocks(mesh: trimesh.Trimesh) -> np.ndarray:
    return np.asarray(mesh.vertices, np.float64).reshape(-1, 6, 3)


def glyph_points(mesh: trimesh.Trimesh) -> tuple[np.ndarray, float]:
    """The (P, 3) centres of a points glyph and its octahedron radius (mean over the glyphs)."""
    v = _blocks(mesh)
    centres = v.mean(axis=1)
    return centres, float(np.linalg.norm(v - centres[:, None], axis=2).mean())


def glyph_segments(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray, float]:
    """The segment ends ``a``, ``b`` (P, 3 each) of a links glyph and its prism radius."""
    v = _blocks(mesh)
    a, b = v[:, :3].mean(axis=1), v[:, 3:].mean(axis=1)
    return a, b, float(np.linalg.norm(v[:, :3] - a[:, None], axis=2).mean())
