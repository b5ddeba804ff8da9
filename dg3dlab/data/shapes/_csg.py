"""Evaluator of composed CSG programs (:mod:`dg3dlab.data.shapes.composed`).

A program's ``tree`` is plain JSON: every node is a dict with an ``"op"`` and its parameters,
inner nodes hold ``"child"`` or ``"children"``. :func:`compile_tree` turns a tree into a
function ``f(p, fine) -> (N,)`` float32 of a component-major point tuple ``p`` (see
:mod:`dg3dlab.data.sdf_ops`). Every node is an exact SDF, an isometry, or a min/max/fold of
1-Lipschitz fields, so the result is a 1-Lipschitz distance bound with the exact sign.

Primitives (local frame, centred at the origin, axis y): sphere, ellipsoid, box, round_box,
cylinder, cone, capsule, torus, hex_prism, extrusion (polygon in x-z, extruded along y),
revolution (profile ``r <= R(y)``), polyhedron (the intersection of half-spaces
``n . x <= d``, unit ``n``: a convex solid, a distance bound near its edges). Structure: move (translate + rotate), scale, mirror (fold),
repeat (centred linear array), polar (array around an axis), union, intersection, difference,
smooth_union / smooth_difference / smooth_intersection (bounds, blend ``k``), round (inflate),
shell (hollow). Detail (skipped when ``fine`` is false): a ``pattern`` in the node's ``frame``,
clipped to an optional ``limit`` box, applied to the child body by a ``mode``:

* ``cut``: recess ``size`` deep, following the surface (grooves, engraving, blind holes);
* ``raise``: relief ``size`` high, following the surface (ribs, studs, bands);
* ``through``: remove the pattern's whole extent (through holes);
* ``add`` / ``blend``: union (smooth with ``k``) of the pattern solid (studs, bumps);
* ``dent``: remove the pattern solid (dimples).

``detail_scale`` multiplies every detail's ``size``, feature ``width`` and ``r`` (feature
widths stay under ~0.45 of their spacing, so repeated copies never touch).
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from dg3dlab.data import sdf_ops as ops
from dg3dlab.data.shapes._common import _Profile

Field = Callable[[ops.Vec3, bool], np.ndarray]

DETAIL_MODES = ("cut", "raise", "through", "add", "blend", "dent")


def compile_tree(node: dict, detail_scale: float = 1.0) -> Field:
    """The SDF ``f(p, fine)`` of a program tree (``fine=False`` drops every detail node)."""
    op = node["op"]
    if op in _PRIMITIVES:
        prim = _PRIMITIVES[op](node)
        return lambda p, fine: prim(p)
    if op == "detail":
        return _detail(node, detail_scale)
    return _STRUCTURE[op](node, detail_scale)


def tree_ops(node: dict) -> set[str]:
    """Every op name in a tree, detail nodes as ``detail:<kind>`` (for variety statistics)."""
    found = {node["op"] if node["op"] != "detail" else f"detail:{node['kind']}"}
    for child in _children(node):
        found |= tree_ops(child)
    return found


def _children(node: dict) -> list[dict]:
    if "child" in node:
        return [node["child"]]
    return list(node.get("children", ()))


# ---------------------------------------------------------------------------- primitives
def _extrusion(n: dict):
    poly, h = n["polygon"], float(n["h"])
    return lambda p: ops.extrude(ops.polygon2(p[0], p[2], poly), p[1], h)


def _revolution(n: dict):
    prof = _Profile(n["ys"], n["rs"])
    return lambda p: prof(ops.length2(p[0], p[2]), p[1])


def _polyhedron(n: dict):
    normals = np.asarray(n["normals"], np.float32)                   # (F, 3) unit normals
    offsets = np.asarray(n["offsets"], np.float32)                   # (F,)
    return lambda p: np.max([a * p[0] + b * p[1] + c * p[2] - d
                             for (a, b, c), d in zip(normals, offsets)], axis=0)


_PRIMITIVES: dict[str, Callable[[dict], Callable[[ops.Vec3], np.ndarray]]] = {
    "sphere": lambda n: (lambda p: ops.length3(*p) - float(n["r"])),
    "ellipsoid": lambda n: (lambda p: ops.ellipsoid(p, n["radii"])),
    "box": lambda n: (lambda p: ops.box(p, n["half"])),
    "round_box": lambda n: (lambda p: ops.round_box(p, n["half"], float(n["radius"]))),
    "cylinder": lambda n: (lambda p: ops.capped_cylinder(p, float(n["r"]), float(n["h"]))),
    "cone": lambda n: (lambda p: ops.capped_cone(p, float(n["r0"]), float(n["r1"]), float(n["h"]))),
    "capsule": lambda n: (lambda p: ops.capsule(p, (0.0, -float(n["h"]), 0.0), (0.0, float(n["h"]), 0.0),
                                                float(n["r"]))),
    "torus": lambda n: (lambda p: ops.torus(p, float(n["R"]), float(n["r"]))),
    "hex_prism": lambda n: (lambda p: ops.hex_prism(p, float(n["apothem"]), float(n["h"]))),
    "extrusion": _extrusion,
    "polyhedron": _polyhedron,
    "revolution": _revolution,
}


# ---------------------------------------------------------------------------- structure
def _unswap(a, h, b, axis: str) -> ops.Vec3:
    """Inverse of :func:`ops.swap_to_axis`."""
    return {"y": (a, h, b), "z": (a, b, h), "x": (h, a, b)}[axis]


def _repeat_coordinate(w: np.ndarray, count: int, spacing: float) -> np.ndarray:
    """Local coordinate of a centred row of ``count`` copies ``spacing`` apart."""
    return ops.repeat_limited(w + 0.5 * (count - 1) * spacing, spacing, 0, count - 1)


def _move(n: dict, s: float) -> Field:
    child, at = compile_tree(n["child"], s), [float(v) for v in n.get("at", (0.0, 0.0, 0.0))]
    rot = ops.rotation_matrix(n["rot"]) if any(n.get("rot", (0.0, 0.0, 0.0))) else None

    def f(p, fine):
        q = ops.translate(p, at)
        return child(q if rot is None else ops.rotate(q, rot), fine)
    return f


def _scale(n: dict, s: float) -> Field:
    child, k = compile_tree(n["child"], s), float(n["s"])
    return lambda p, fine: k * child(tuple(c * (1.0 / k) for c in p), fine)


def _mirror(n: dict, s: float) -> Field:
    child, axes = compile_tree(n["child"], s), n["axes"]
    return lambda p, fine: child(ops.mirror(p, axes), fine)


def _repeat(n: dict, s: float) -> Field:
    child, k, count, sp = compile_tree(n["child"], s), "xyz".index(n["axis"]), int(n["count"]), float(n["spacing"])

    def f(p, fine):
        q = list(p)
        q[k] = _repeat_coordinate(q[k], count, sp)
        return child(tuple(q), fine)
    return f


def _polar(n: dict, s: float) -> Field:
    child, axis, count, phase = compile_tree(n["child"], s), n["axis"], int(n["count"]), float(n.get("phase", 0.0))

    def f(p, fine):
        a, h, b = ops.swap_to_axis(p, axis)
        u, v = ops.polar_repeat(a, b, count, phase)
        return child(_unswap(u, h, v, axis), fine)
    return f


def _nary(n: dict, s: float) -> Field:
    kids, op, k = [compile_tree(c, s) for c in n["children"]], n["op"], float(n.get("k", 0.0))

    def f(p, fine):
        ds = [c(p, fine) for c in kids]
        if op == "union":
            return ops.union(*ds)
        if op == "intersection":
            return ops.intersection(*ds)
        if op == "difference":
            return ops.subtraction(ds[0], ops.union(*ds[1:])) if len(ds) > 1 else ds[0]
        out = ds[0]
        for d in ds[1:]:
            out = {"smooth_union": ops.smooth_union, "smooth_difference": ops.smooth_subtraction,
                   "smooth_intersection": ops.smooth_intersection}[op](out, d, k)
        return out
    return f


def _offset(n: dict, s: float) -> Field:
    child = compile_tree(n["child"], s)
    if n["op"] == "round":
        r = float(n["r"])
        return lambda p, fine: child(p, fine) - r
    t = float(n["t"])
    return lambda p, fine: np.abs(child(p, fine)) - t


_STRUCTURE: dict[str, Callable[[dict, float], Field]] = {
    "move": _move, "scale": _scale, "mirror": _mirror, "repeat": _repeat, "polar": _polar,
    "union": _nary, "intersection": _nary, "difference": _nary, "smooth_union": _nary,
    "smooth_difference": _nary, "smooth_intersection": _nary, "round": _offset, "shell": _offset,
}


# ---------------------------------------------------------------------------- detail
def _pattern(pat: dict, s: float) -> Callable[[ops.Vec3], np.ndarray]:
    """A 1-Lipschitz field, negative on the pattern, in the detail frame (2-D patterns lie in
    the x-z plane and extend along y)."""
    kind = pat["kind"]
    w = 0.5 * min(float(pat.get("width", 0.0)) * s, 0.45 * float(pat.get("spacing", pat.get("pitch", 1e9))))
    r = min(float(pat.get("r", 0.0)) * s, 0.45 * float(pat.get("pitch", 1e9)))
    if kind == "slabs":
        k, count, sp = "xyz".index(pat["axis"]), int(pat["count"]), float(pat["spacing"])
        return lambda q: np.abs(_repeat_coordinate(q[k], count, sp)) - w
    if kind == "radial":
        count, phase = int(pat["count"]), float(pat.get("phase", 0.0))

        def radial(q):
            u, v = ops.polar_repeat(q[0], q[2], count, phase)
            return np.maximum(np.abs(v) - w, -u)
        return radial
    if kind == "grid":
        nx, nz, pitch = int(pat["nx"]), int(pat["nz"]), float(pat["pitch"])
        return lambda q: ops.circle2(_repeat_coordinate(q[0], nx, pitch), _repeat_coordinate(q[2], nz, pitch), r)
    if kind == "pins":
        nx, nz, pitch, hh = int(pat["nx"]), int(pat["nz"]), float(pat["pitch"]), 0.5 * float(pat["h"]) * s
        rr = min(float(pat.get("round", 0.0)) * s, 0.9 * r, 0.9 * hh)

        def pins(q):
            disc = ops.circle2(_repeat_coordinate(q[0], nx, pitch), _repeat_coordinate(q[2], nz, pitch), r - rr)
            return ops.extrude(disc, q[1] - hh, hh - rr) - rr
        return pins
    if kind == "ring_dots":
        count, radius, phase = int(pat["count"]), float(pat["R"]), float(pat.get("phase", 0.0))
        r = min(float(pat["r"]) * s, 0.45 * 2 * np.pi * radius / count)

        def ring_dots(q):
            u, v = ops.polar_repeat(q[0], q[2], count, phase)
            return ops.circle2(u, v, r, center=(radius, 0.0))
        return ring_dots
    if kind == "rings":
        radii = [float(v) for v in pat["radii"]]
        return lambda q: ops.union(*[np.abs(ops.length2(q[0], q[2]) - rk) - w for rk in radii])
    if kind == "strokes":
        w = 0.5 * float(pat["width"]) * s
        segs = [((a, b), (c, d)) for a, b, c, d in pat["segments"]]
        return lambda q: ops.union(*[ops.segment2(q[0], q[2], a, b) for a, b in segs]) - w
    if kind == "spheres":
        tree, r = cKDTree(np.asarray(pat["centers"], np.float64)), float(pat["r"]) * s

        def spheres(q):
            dist, _ = tree.query(np.stack(q, -1).reshape(-1, 3))
            return (dist.astype(np.float32) - r).reshape(q[0].shape)
        return spheres
    raise ValueError(f"unknown detail pattern {kind!r}")


def _detail(n: dict, s: float) -> Field:
    child, mode = compile_tree(n["child"], s), n["mode"]
    pattern = _pattern(n["pattern"], s)
    frame = n.get("frame", {})
    at = [float(v) for v in frame.get("at", (0.0, 0.0, 0.0))]
    rot = ops.rotation_matrix(frame["rot"]) if any(frame.get("rot", (0.0, 0.0, 0.0))) else None
    limit = n.get("limit")
    size, k = float(n.get("size", 0.0)) * s, float(n.get("k", 0.0)) * s
    if mode not in DETAIL_MODES:
        raise ValueError(f"unknown detail mode {mode!r}")

    def f(p, fine):
        d = child(p, fine)
        if not fine:
            return d
        q = ops.translate(p, at)
        q = q if rot is None else ops.rotate(q, rot)
        pat = pattern(q)
        if limit is not None:
            pat = np.maximum(pat, ops.box(q, limit["half"], limit.get("at", (0.0, 0.0, 0.0))))
        if mode == "cut":
            return np.maximum(d, -np.maximum(pat, -(d + size)))
        if mode == "raise":
            return np.minimum(d, np.maximum(pat, d - size))
        if mode == "through" or mode == "dent":
            return np.maximum(d, -pat)
        if mode == "add":
            return np.minimum(d, pat)
        return ops.smooth_union(d, pat, k)
    return f
