"""Small vectorised analytic signed-distance primitives and operators (numpy, float32).

Conventions
-----------
* Units are the scene units of :mod:`dg3dlab.data.shapes` (objects live in about
  ``[-0.45, 0.45]^3``); every distance returned is in the same units.
* Signed distances are **negative inside**, positive outside, zero on the surface.
* Points are passed **component-major** as a 3-tuple ``p = (x, y, z)`` of equally shaped
  float32 arrays (shape ``(N,)`` typically). This avoids strided ``points[:, k]`` views
  and keeps every operation a contiguous element-wise numpy call. Use
  :func:`split_points` to turn an ``(N, 3)`` array into such a tuple.
* 2-D primitives take two coordinate arrays ``(u, v)`` and are combined with
  :func:`extrude` or :func:`revolve` to make 3-D solids.
* Axis-aligned solids of revolution use **y** as their axis unless an ``axis`` argument
  says otherwise (``+y`` is "up" in dg3dlab).

Exactness
---------
All primitives below return the exact Euclidean distance (formulas after Inigo Quilez,
"distance functions"), except where a docstring says "bound". ``min``/``max`` CSG keeps
``|grad| = 1`` almost everywhere and gives a distance that is exact or a conservative
(too small) bound outside; :func:`smooth_union` is only a bound and should be used with
small blending radii.

Pass plain Python ``float`` parameters (not ``np.float64``): under NumPy 2 promotion rules
a float64 *array* scalar would silently promote the float32 arrays to float64.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

Vec3 = tuple[np.ndarray, np.ndarray, np.ndarray]

__all__ = [
    "Vec3",
    "split_points",
    "length2",
    "length3",
    # 3-D primitives
    "sphere",
    "ellipsoid",
    "box",
    "round_box",
    "capped_cylinder",
    "capped_cone",
    "torus",
    "capsule",
    "hex_prism",
    "plane",
    # 2-D primitives
    "circle2",
    "box2",
    "round_box2",
    "trapezoid2",
    "segment2",
    "polygon2",
    # 2-D -> 3-D
    "extrude",
    "revolve",
    # CSG
    "union",
    "intersection",
    "subtraction",
    "smooth_union",
    "smooth_subtraction",
    "smooth_intersection",
    "rounded",
    "onion",
    # transforms / domain helpers
    "translate",
    "rotate_x",
    "rotate_y",
    "rotate_z",
    "rotate",
    "rotation_matrix",
    "mirror",
    "swap_to_axis",
    "polar_repeat",
    "repeat_limited",
]


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------
def split_points(points: np.ndarray) -> Vec3:
    """``(..., 3)`` array -> contiguous float32 ``(x, y, z)`` tuple, each of shape ``(...)``."""
    pts = np.asarray(points)
    if pts.shape[-1] != 3:
        raise ValueError(f"points must have a trailing dimension of 3, got shape {pts.shape}")
    return tuple(np.ascontiguousarray(pts[..., k], dtype=np.float32) for k in range(3))  # type: ignore[return-value]


def length2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean norm of the 2-vector ``(a, b)`` element-wise."""
    return np.sqrt(a * a + b * b)


def length3(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Euclidean norm of the 3-vector ``(a, b, c)`` element-wise."""
    return np.sqrt(a * a + b * b + c * c)


def _pos(a: np.ndarray) -> np.ndarray:
    return np.maximum(a, 0.0)


# --------------------------------------------------------------------------------------
# 3-D primitives (exact)
# --------------------------------------------------------------------------------------
def sphere(p: Vec3, radius: float, center: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Sphere of ``radius`` around ``center``. Exact."""
    x, y, z = p
    return length3(x - center[0], y - center[1], z - center[2]) - radius


def ellipsoid(p: Vec3, radii: Sequence[float], center: Sequence[float] = (0.0, 0.0, 0.0),
              band: float = 0.1, iterations: int = 10) -> np.ndarray:
    """Axis-aligned ellipsoid with semi-axes ``radii`` around ``center``. Exact inside and up to
    ``band`` outside; farther out ``max(b, band)`` with the 1-Lipschitz lower bound
    ``b = (|p / radii| - 1) * min(radii)``, so the field stays continuous and 1-Lipschitz.

    The closest point solves ``sum_i (a_i y_i / (t + a_i^2))^2 = 1`` for ``t``; Newton's method
    starts at the lower bound ``max_i (a_i |y_i| - a_i^2)``, where the left side is convex and
    decreasing, so the iterates rise monotonically to the root (10 steps reach float32
    precision for axis ratios up to ~4)."""
    a = [float(r) for r in radii]
    q = [p[k] - center[k] for k in range(3)]
    a_min = min(a)
    k0 = length3(q[0] * (1.0 / a[0]), q[1] * (1.0 / a[1]), q[2] * (1.0 / a[2]))
    bound = ((k0 - 1.0) * a_min).astype(np.float32)
    flat = bound.reshape(-1)
    out = flat.copy()
    idx = np.nonzero(flat < band)[0]
    # |y| in the first octant, nudged off the coordinate planes so every term keeps its pole
    y = [np.maximum(np.abs(np.reshape(q[k], -1)[idx]).astype(np.float64), 1e-7 * a_min) for k in range(3)]
    a2 = [r * r for r in a]
    ay2 = [(a[k] * y[k]) ** 2 for k in range(3)]
    t = np.maximum(np.maximum(a[0] * y[0] - a2[0], a[1] * y[1] - a2[1]), a[2] * y[2] - a2[2])
    for _ in range(iterations):
        inv = [1.0 / (t + a2[k]) for k in range(3)]
        f = [ay2[k] * inv[k] * inv[k] for k in range(3)]
        slope = f[0] * inv[0] + f[1] * inv[1] + f[2] * inv[2]     # -F'(t) / 2
        t = t + (f[0] + f[1] + f[2] - 1.0) / (2.0 * slope)
    dist = np.sqrt(sum((y[k] * t / (t + a2[k])) ** 2 for k in range(3)))  # |y - closest point|
    sel = flat[idx]
    out[idx] = np.where(sel < 0.0, -dist, np.maximum(sel, np.minimum(dist, band)))
    return out.reshape(bound.shape)


def box(p: Vec3, half: Sequence[float], center: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """Axis-aligned box with half-extents ``half = (hx, hy, hz)`` around ``center``. Exact."""
    qx = np.abs(p[0] - center[0]) - half[0]
    qy = np.abs(p[1] - center[1]) - half[1]
    qz = np.abs(p[2] - center[2]) - half[2]
    outside = length3(_pos(qx), _pos(qy), _pos(qz))
    inside = np.minimum(np.maximum(qx, np.maximum(qy, qz)), 0.0)
    return outside + inside


def round_box(
    p: Vec3, half: Sequence[float], radius: float, center: Sequence[float] = (0.0, 0.0, 0.0)
) -> np.ndarray:
    """Box with half-extents ``half`` (outer size) whose edges are rounded by ``radius``. Exact."""
    inner = [h - radius for h in half]
    return box(p, inner, center) - radius


def capped_cylinder(
    p: Vec3, radius: float, half_height: float, center: Sequence[float] = (0.0, 0.0, 0.0), axis: str = "y"
) -> np.ndarray:
    """Solid cylinder of ``radius`` and length ``2*half_height`` along ``axis``. Exact."""
    x, y, z = (p[0] - center[0], p[1] - center[1], p[2] - center[2])
    a, h, b = swap_to_axis((x, y, z), axis)
    dr = length2(a, b) - radius
    dh = np.abs(h) - half_height
    return np.minimum(np.maximum(dr, dh), 0.0) + length2(_pos(dr), _pos(dh))


def capped_cone(
    p: Vec3, r_bottom: float, r_top: float, half_height: float,
    center: Sequence[float] = (0.0, 0.0, 0.0), axis: str = "y",
) -> np.ndarray:
    """Truncated cone along ``axis``: radius ``r_bottom`` at ``-half_height``, ``r_top`` at
    ``+half_height`` (either may be 0). Exact: the revolved :func:`trapezoid2`, whose mirror
    half lies farther from every ``r >= 0`` point than its own half."""
    r, h = revolve(translate(p, center), axis)
    return trapezoid2(r, h, r_bottom, r_top, half_height)


def torus(
    p: Vec3, major: float, minor: float, center: Sequence[float] = (0.0, 0.0, 0.0), axis: str = "y"
) -> np.ndarray:
    """Torus with ring radius ``major`` and tube radius ``minor``; ``axis`` is the symmetry axis. Exact."""
    x, y, z = (p[0] - center[0], p[1] - center[1], p[2] - center[2])
    a, h, b = swap_to_axis((x, y, z), axis)
    return length2(length2(a, b) - major, h) - minor


def capsule(p: Vec3, a: Sequence[float], b: Sequence[float], radius: float) -> np.ndarray:
    """Capsule (swept sphere) of ``radius`` around the segment ``a``-``b``. Exact."""
    ex, ey, ez = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
    inv = 1.0 / float(ex * ex + ey * ey + ez * ez)
    wx, wy, wz = p[0] - a[0], p[1] - a[1], p[2] - a[2]
    t = np.clip((wx * ex + wy * ey + wz * ez) * inv, 0.0, 1.0)
    return length3(wx - ex * t, wy - ey * t, wz - ez * t) - radius


def hex_prism(
    p: Vec3, apothem: float, half_height: float, center: Sequence[float] = (0.0, 0.0, 0.0), axis: str = "y"
) -> np.ndarray:
    """Regular hexagonal prism along ``axis``. ``apothem`` = centre-to-flat distance (the
    circumradius is ``apothem * 2/sqrt(3)``); two flats are perpendicular to the first
    in-plane axis (x for axis "y"). Exact."""
    x, y, z = (p[0] - center[0], p[1] - center[1], p[2] - center[2])
    a, h, b = swap_to_axis((x, y, z), axis)
    kx, ky, kz = -0.8660254037844386, 0.5, 0.5773502691896258
    # 2-D hexagon in (b, a): IQ sdHexPrism with the flat normals along +-a
    px, py = np.abs(b), np.abs(a)
    dot = np.minimum(kx * px + ky * py, 0.0)
    px = px - 2.0 * dot * kx
    py = py - 2.0 * dot * ky
    cx = np.clip(px, -kz * apothem, kz * apothem)
    d2 = length2(px - cx, py - apothem) * np.sign(py - apothem)
    dh = np.abs(h) - half_height
    return np.minimum(np.maximum(d2, dh), 0.0) + length2(_pos(d2), _pos(dh))


def plane(p: Vec3, normal: Sequence[float], offset: float = 0.0) -> np.ndarray:
    """Half-space ``dot(n, p) <= offset`` (``normal`` is normalised here). Exact."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    return p[0] * float(n[0]) + p[1] * float(n[1]) + p[2] * float(n[2]) - offset


# --------------------------------------------------------------------------------------
# 2-D primitives (exact)
# --------------------------------------------------------------------------------------
def circle2(u: np.ndarray, v: np.ndarray, radius: float, center: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    """Disc of ``radius`` around ``center``. Exact."""
    return length2(u - center[0], v - center[1]) - radius


def box2(
    u: np.ndarray, v: np.ndarray, half: Sequence[float], center: Sequence[float] = (0.0, 0.0)
) -> np.ndarray:
    """Axis-aligned rectangle with half-extents ``half`` around ``center``. Exact."""
    qu = np.abs(u - center[0]) - half[0]
    qv = np.abs(v - center[1]) - half[1]
    return length2(_pos(qu), _pos(qv)) + np.minimum(np.maximum(qu, qv), 0.0)


def round_box2(
    u: np.ndarray, v: np.ndarray, half: Sequence[float], radius: float, center: Sequence[float] = (0.0, 0.0)
) -> np.ndarray:
    """Rectangle of outer half-extents ``half`` with corners rounded by ``radius``. Exact."""
    return box2(u, v, (half[0] - radius, half[1] - radius), center) - radius


def trapezoid2(u: np.ndarray, v: np.ndarray, r_bottom: float, r_top: float, half_height: float) -> np.ndarray:
    """Isosceles trapezoid symmetric about ``u = 0``: half-width ``r_bottom`` at
    ``v = -half_height`` and ``r_top`` at ``v = +half_height``. Exact (IQ sdTrapezoid)."""
    k1x, k1y = r_top, half_height
    k2x, k2y = r_top - r_bottom, 2.0 * half_height
    k2_dot = k2x * k2x + k2y * k2y
    au = np.abs(u)
    cax = au - np.minimum(au, np.where(v < 0.0, r_bottom, r_top))
    cay = np.abs(v) - half_height
    t = np.clip(((k1x - au) * k2x + (k1y - v) * k2y) / k2_dot, 0.0, 1.0)
    cbx = au - k1x + k2x * t
    cby = v - k1y + k2y * t
    s = np.where((cbx < 0.0) & (cay < 0.0), -1.0, 1.0).astype(np.float32)
    return s * np.sqrt(np.minimum(cax * cax + cay * cay, cbx * cbx + cby * cby))


def segment2(
    u: np.ndarray, v: np.ndarray, a: Sequence[float], b: Sequence[float]
) -> np.ndarray:
    """Unsigned distance to the segment ``a``-``b``. Exact."""
    ex, ey = b[0] - a[0], b[1] - a[1]
    inv = 1.0 / float(ex * ex + ey * ey)
    wx, wy = u - a[0], v - a[1]
    t = np.clip((wx * ex + wy * ey) * inv, 0.0, 1.0)
    return length2(wx - ex * t, wy - ey * t)


def polygon2(
    u: np.ndarray,
    v: np.ndarray,
    vertices: np.ndarray | Sequence[Sequence[float]],
    distance_edges: Sequence[bool] | None = None,
) -> np.ndarray:
    """Simple closed polygon (vertices in order, either orientation). Exact (IQ sdPolygon).

    ``distance_edges[i]`` (default all True) says whether edge ``i`` (vertex ``i`` to
    ``i+1``) counts for the distance; every edge always counts for the inside/outside
    test. Revolved profiles use this to drop the edge lying on the axis of revolution,
    which is not part of the 3-D surface. Cost: ~25 element-wise operations per edge.
    """
    verts = [(float(a), float(b)) for a, b in np.asarray(vertices, dtype=np.float64)]
    m = len(verts)
    if m < 3:
        raise ValueError("polygon2 needs at least 3 vertices")
    use = [True] * m if distance_edges is None else [bool(e) for e in distance_edges]
    d2 = None
    inside = np.zeros(np.shape(u), dtype=bool)
    for i in range(m):
        ax, ay = verts[i]
        bx, by = verts[(i + 1) % m]
        ex, ey = bx - ax, by - ay
        wx = u - ax
        wy = v - ay
        if use[i]:
            inv = 1.0 / (ex * ex + ey * ey)
            t = np.clip((wx * (ex * inv) + wy * (ey * inv)), 0.0, 1.0)
            dx = wx - ex * t
            dy = wy - ey * t
            dd = dx * dx + dy * dy
            d2 = dd if d2 is None else np.minimum(d2, dd)
        # even-odd crossing test of the ray towards +u
        c1 = v >= ay
        c2 = v < by
        c3 = (wy * ex) > (wx * ey)
        inside ^= (c1 == c2) & (c2 == c3)
    if d2 is None:
        raise ValueError("at least one polygon edge must count for the distance")
    dist = np.sqrt(d2)
    return np.where(inside, -dist, dist)


# --------------------------------------------------------------------------------------
# 2-D -> 3-D
# --------------------------------------------------------------------------------------
def extrude(d2: np.ndarray, w: np.ndarray, half_length: float) -> np.ndarray:
    """Extrude a 2-D SDF ``d2`` along the coordinate ``w`` over ``|w| <= half_length``. Exact
    if ``d2`` is exact."""
    dw = np.abs(w) - half_length
    return np.minimum(np.maximum(d2, dw), 0.0) + length2(_pos(d2), _pos(dw))


def revolve(p: Vec3, axis: str = "y") -> tuple[np.ndarray, np.ndarray]:
    """Meridian coordinates ``(r, h)`` for a solid of revolution about ``axis``: ``r`` is the
    distance to the axis (>= 0), ``h`` the coordinate along it. A 2-D SDF of the profile
    in the half-plane ``r >= 0`` evaluated at ``(r, h)`` is the exact 3-D SDF (provided the
    profile's edge on ``r = 0`` is excluded from the distance, see :func:`polygon2`)."""
    a, h, b = swap_to_axis(p, axis)
    return length2(a, b), h


# --------------------------------------------------------------------------------------
# CSG operators
# --------------------------------------------------------------------------------------
def union(*ds: np.ndarray) -> np.ndarray:
    """Union = element-wise minimum (exact outside, bound inside)."""
    out = ds[0]
    for d in ds[1:]:
        out = np.minimum(out, d)
    return out


def intersection(*ds: np.ndarray) -> np.ndarray:
    """Intersection = element-wise maximum (bound outside, exact inside)."""
    out = ds[0]
    for d in ds[1:]:
        out = np.maximum(out, d)
    return out


def subtraction(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a`` minus ``b`` = ``max(a, -b)`` (bound)."""
    return np.maximum(a, -b)


def smooth_union(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Polynomial smooth minimum with blend radius ``k`` (bound; keep ``k`` small, the
    gradient norm drops to ~0.7 in the middle of the blend)."""
    if k <= 0:
        return np.minimum(a, b)
    h = np.clip(0.5 + 0.5 * (b - a) / k, 0.0, 1.0)
    return b + (a - b) * h - k * h * (1.0 - h)


def smooth_subtraction(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """``a`` minus ``b`` with a smooth concave fillet of radius ``k`` (bound)."""
    return -smooth_union(-a, b, k)


def smooth_intersection(a: np.ndarray, b: np.ndarray, k: float) -> np.ndarray:
    """Intersection of ``a`` and ``b`` with a smooth convex round of radius ``k`` (bound)."""
    return -smooth_union(-a, -b, k)


def rounded(d: np.ndarray, radius: float) -> np.ndarray:
    """Inflate a solid by ``radius`` (rounds convex edges). Exact if ``d`` is."""
    return d - radius


def onion(d: np.ndarray, thickness: float) -> np.ndarray:
    """Shell of total ``2*thickness`` around the surface of ``d``. Exact if ``d`` is."""
    return np.abs(d) - thickness


# --------------------------------------------------------------------------------------
# transforms and domain helpers
# --------------------------------------------------------------------------------------
def translate(p: Vec3, offset: Sequence[float]) -> Vec3:
    """Coordinates of ``p`` in a frame whose origin is at ``offset`` (moves the object by
    ``+offset``). Isometry: distances are unchanged."""
    return (p[0] - offset[0], p[1] - offset[1], p[2] - offset[2])


def _rot(a: np.ndarray, b: np.ndarray, angle: float) -> tuple[np.ndarray, np.ndarray]:
    c, s = float(np.cos(angle)), float(np.sin(angle))
    # inverse rotation of the point == rotating the object by +angle
    return c * a + s * b, -s * a + c * b


def rotate_x(p: Vec3, angle: float) -> Vec3:
    """Query frame that rotates the object by ``angle`` (radians, right-handed) about x."""
    y, z = _rot(p[1], p[2], angle)
    return (p[0], y, z)


def rotate_y(p: Vec3, angle: float) -> Vec3:
    """Query frame that rotates the object by ``angle`` (radians, right-handed) about y."""
    z, x = _rot(p[2], p[0], angle)
    return (x, p[1], z)


def rotate_z(p: Vec3, angle: float) -> Vec3:
    """Query frame that rotates the object by ``angle`` (radians, right-handed) about z."""
    x, y = _rot(p[0], p[1], angle)
    return (x, y, p[2])


def rotation_matrix(angles: Sequence[float]) -> np.ndarray:
    """(3, 3) float64 rotation by ``angles = (ax, ay, az)`` radians about x, then y, then z
    (right-handed, applied to the object): ``R = Rz @ Ry @ Rx``."""
    (cx, cy, cz), (sx, sy, sz) = np.cos(angles), np.sin(angles)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    return np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]) @ ry @ rx


def rotate(p: Vec3, matrix: np.ndarray) -> Vec3:
    """Query frame that rotates the object by the (3, 3) rotation ``matrix`` (object point
    ``x`` goes to ``matrix @ x``): returns ``matrix.T @ p``. Isometry."""
    m = [[float(v) for v in row] for row in np.asarray(matrix, dtype=np.float64)]
    return tuple(m[0][k] * p[0] + m[1][k] * p[1] + m[2][k] * p[2] for k in range(3))  # type: ignore[return-value]


def mirror(p: Vec3, axes: str = "x") -> Vec3:
    """Fold space at the coordinate planes of ``axes`` (e.g. ``"x"``, ``"xz"``): an object drawn
    on the positive side becomes mirror-symmetric. Exact for an object lying on that side,
    a 1-Lipschitz bound (never above the distance) for one that crosses the plane."""
    return tuple(np.abs(c) if "xyz"[k] in axes else c for k, c in enumerate(p))  # type: ignore[return-value]


def swap_to_axis(p: Vec3, axis: str) -> Vec3:
    """Reorder ``(x, y, z)`` to ``(a, h, b)`` where ``h`` is the coordinate along ``axis`` and
    ``(a, b)`` span the perpendicular plane (the order of ``a`` and ``b`` only matters for
    primitives that are not rotationally symmetric, e.g. :func:`hex_prism`)."""
    x, y, z = p
    if axis == "y":
        return (x, y, z)
    if axis == "z":
        return (x, z, y)
    if axis == "x":
        return (y, x, z)
    raise ValueError(f"axis must be 'x', 'y' or 'z', got {axis!r}")


def polar_repeat(
    u: np.ndarray, v: np.ndarray, count: int, phase: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Fold the plane into ``count`` identical angular sectors (for patterns around an axis).

    Returns sector-local coordinates ``(s, t)``: ``s`` runs outwards along the sector's
    centre ray (at angle ``phase + 2*pi*k/count`` measured from +u towards +v) and ``t`` is
    the signed distance to that ray's line (``|t|`` is the exact distance to the plane
    through the axis and the ray). A pattern drawn once around the ray ``t = 0, s > 0``
    is thereby repeated ``count`` times; distances are exact as long as the nearest copy is
    the one in the same sector (true for patterns narrower than the sector).
    """
    sector = 2.0 * np.pi / count
    ang = np.arctan2(v, u) - phase
    ang = ang - sector * np.round(ang * (1.0 / sector))
    r = length2(u, v)
    return r * np.cos(ang), r * np.sin(ang)


def repeat_limited(w: np.ndarray, spacing: float, first: int, last: int) -> np.ndarray:
    """Local coordinate for copies of a pattern at ``w = k*spacing``, ``k = first..last``:
    returns ``w - spacing*clip(round(w/spacing), first, last)``. Exact for patterns
    narrower than ``spacing/2`` on each side."""
    k = np.clip(np.round(w * (1.0 / spacing)), first, last)
    return w - spacing * k
