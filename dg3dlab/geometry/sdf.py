"""Signed distance and occupancy of arbitrary triangle meshes.

Convention: negative inside, positive outside, units of the mesh.

Choice (measured on 2 cores, 100 k uniform queries in the unit box, 104 k-face torus):

==========================================  ========  ==========================================
method                                      time      notes
==========================================  ========  ==========================================
libigl AABB tree, queries in Morton order   0.65 s    exact (tests: ≤ 1e-4 vs brute force)
libigl AABB tree, queries in random order   1.12 s    same result; sorting helps the cache
pysdf                                       0.21 s    **not exact**: up to 2.6e-3 off on meshes
                                                      with large triangles (nearest-vertex search)
trimesh.proximity                           ~68 s     pure Python
libigl fast winding number (the sign)       0.13 s    robust on open / non-watertight input
==========================================  ========  ==========================================

So: magnitude from libigl's AABB tree (it already runs on both cores) with queries sorted along
a Morton curve, sign from the generalised winding number (inside where w > 0.5), which stays
meaningful for meshes with holes where ray-parity signs flip whole regions. Near-surface
queries are 5× cheaper than uniform ones (the tree search ends early).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import trimesh

from dg3dlab.geometry.sampling import morton_order

SDFFunction = Callable[[np.ndarray], np.ndarray]
"""Anything mapping (N, 3) points to (N,) signed distances."""


class MeshSDF:
    """Exact signed distance to a fixed mesh; build once, query many times.

    >>> sdf = MeshSDF(mesh); d = sdf(points)   # (N, 3) -> (N,) float32
    """

    def __init__(self, mesh: trimesh.Trimesh, chunk: int = 262_144):
        import igl

        self.vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
        self.faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
        self.chunk = chunk
        self._igl = igl
        self._tree = igl.AABB()
        self._tree.init(self.vertices, self.faces)

    def unsigned(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) → (N,) float32 exact distance to the surface."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.empty(len(points), dtype=np.float32)
        for s in range(0, len(points), self.chunk):
            q = points[s:s + self.chunk]
            order = morton_order(q)
            d2, _, _ = self._tree.squared_distance(self.vertices, self.faces,
                                                   np.ascontiguousarray(q[order]))
            chunk_out = np.empty(len(q), dtype=np.float32)
            chunk_out[order] = np.sqrt(np.maximum(d2, 0))
            out[s:s + len(q)] = chunk_out
        return out

    def winding_number(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) → (N,) generalised winding number (≈ 1 inside, ≈ 0 outside)."""
        points = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        return np.asarray(self._igl.fast_winding_number(self.vertices, self.faces, points))

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) → (N,) bool occupancy."""
        return self.winding_number(points) > 0.5

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) → (N,) float32 signed distance (negative inside)."""
        d = self.unsigned(points)
        return np.where(self.inside(points), -d, d).astype(np.float32)


def mesh_sdf(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """One-shot signed distance of ``points`` (N, 3) to ``mesh``: (N,) float32."""
    return MeshSDF(mesh)(points)


def occupancy(sdf: SDFFunction, points: np.ndarray) -> np.ndarray:
    """(N, 3) → (N,) bool: inside where the signed distance is negative."""
    return np.asarray(sdf(points)) < 0


# ---------------------------------------------------------------- brute-force reference

def point_triangle_distance_bruteforce(points: np.ndarray, vertices: np.ndarray,
                                       faces: np.ndarray) -> np.ndarray:
    """Exact distance from each point to the nearest triangle, by checking every triangle.

    O(N·F) memory and time: for tests on small meshes only. Closest point on a triangle by
    Voronoi regions (Ericson, *Real-Time Collision Detection*, §5.1.5).
    """
    p = np.asarray(points, dtype=np.float64)[:, None, :]              # (N, 1, 3)
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]   # (F, 3, 3)
    a, b, c = tri[None, :, 0], tri[None, :, 1], tri[None, :, 2]       # (1, F, 3)
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    denom = np.where(va + vb + vc == 0, 1e-30, va + vb + vc)
    v, w = vb / denom, vc / denom
    closest = a + v[..., None] * ab + w[..., None] * ac                # interior of the face

    def safe(num, den):
        return num / np.where(den == 0, 1e-30, den)

    # Edge regions, then vertex regions (later assignments win: vertex regions are exclusive).
    m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    closest = np.where(m[..., None], a + safe(d1, d1 - d3)[..., None] * ab, closest)
    m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    closest = np.where(m[..., None], a + safe(d2, d2 - d6)[..., None] * ac, closest)
    m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    t = safe(d4 - d3, (d4 - d3) + (d5 - d6))
    closest = np.where(m[..., None], b + t[..., None] * (c - b), closest)
    closest = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, closest)
    closest = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, closest)
    closest = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, closest)
    dist = np.linalg.norm(p - closest, axis=-1)                        # (N, F)
    return dist.min(axis=1)


def winding_number_bruteforce(points: np.ndarray, vertices: np.ndarray,
                              faces: np.ndarray) -> np.ndarray:
    """Exact generalised winding number: Σ solid angles / 4π (Van Oosterom–Strackee). O(N·F)."""
    p = np.asarray(points, dtype=np.float64)[:, None, :]
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)][None]
    a, b, c = tri[..., 0, :] - p, tri[..., 1, :] - p, tri[..., 2, :] - p
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    numerator = (a * np.cross(b, c)).sum(-1)
    denominator = la * lb * lc + (a * b).sum(-1) * lc + (b * c).sum(-1) * la + (c * a).sum(-1) * lb
    return (2 * np.arctan2(numerator, denominator)).sum(axis=1) / (4 * np.pi)
