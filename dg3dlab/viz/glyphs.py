"""Point clouds and links as small triangle meshes, so every 3-D view (static render, WebGL
scene, pyvista) can show query points and their matches with the same ``show`` call."""

from __future__ import annotations

import numpy as np
import trimesh


def points_mesh(points: np.ndarray, radius: float = 0.006) -> trimesh.Trimesh:
    """(P, 3) points → one mesh of P small octahedra (8 faces each)."""
    unit = trimesh.Trimesh(*_octahedron(), process=False)
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    verts = points[:, None, :] + radius * unit.vertices[None]                # (P, 6, 3)
    faces = unit.faces[None] + 6 * np.arange(len(points))[:, None, None]     # (P, 8, 3)
    return trimesh.Trimesh(verts.reshape(-1, 3), faces.reshape(-1, 3), process=False)


def _octahedron() -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    f = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4],
                  [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return v, f


def links_mesh(a: np.ndarray, b: np.ndarray, radius: float = 0.002) -> trimesh.Trimesh:
    """Segments a[i]–b[i] (P, 3) as thin triangular prisms (one mesh, 6 faces per link)."""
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
    return trimesh.Trimesh(verts.reshape(-1, 3), faces.reshape(-1, 3), process=False)
