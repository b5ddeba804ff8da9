"""Detail operators of composed programs, at the families' 2-5 % scale of the unit box:
grooves, ribs, flutes, studs, holes, engraving, bumps and dimples
(:mod:`dg3dlab.data.shapes.composed`).

Each ``_<detail>(g, body)`` draws its sizes from ``g`` and returns the body wrapped in one
detail node. Sizes are scene units; recess depths stay under a fifth of the body's thinnest
part, so no cut goes through a wall."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from dg3dlab.data.shapes._csg import compile_tree
from dg3dlab.data.shapes._nodes import FRAME_FRONT, _Body, _Gen, detail

_BIG = 2.0   # half-size of a limit box side that does not limit


def _depth(g: _Gen, body: _Body, lo: float = 0.015, hi: float = 0.032) -> float:
    return min(g.uniform(lo, hi), 0.2 * body.thin)


def _wrap(body: _Body, tree: dict, tag: str) -> _Body:
    return replace(body, tree=tree, tags=body.tags + [tag])


def _raise_ok(g: _Gen, body: _Body, p: float) -> bool:
    """Draw a raised relief (rather than a cut) with probability ``p`` where one is safe: on
    sides free of handles and knobs, a relief cannot end in a sliver floating beside them."""
    return "extras" not in body.tags and g.chance(p)


def _ring_grooves(g: _Gen, body: _Body) -> _Body:
    """Grooves (or raised bands) around the body, perpendicular to y, over its vertical sides."""
    y0, y1 = body.band
    spacing = g.uniform(0.045, 0.1)
    count = max(1, min(g.integer(2, 6), int((y1 - y0 - 0.04) / spacing) + 1))
    room = max(0.0, 0.5 * (y1 - y0) - 0.5 * (count - 1) * spacing - 0.03)
    raised = _raise_ok(g, body, 0.35)
    pat = {"kind": "slabs", "axis": "y", "count": count, "spacing": spacing, "width": g.uniform(0.018, 0.032)}
    size = g.uniform(0.015, 0.03) if raised else _depth(g, body)
    yc = 0.5 * (y0 + y1) + g.uniform(-room, room)
    tree = detail("ribs" if raised else "grooves", "raise" if raised else "cut", body.tree, pat, size,
                  frame={"at": [0.0, yc, 0.0]})
    return _wrap(body, tree, "ring_grooves")


def _line_grooves(g: _Gen, body: _Body) -> _Body:
    """Parallel grooves or ribs across a block (planks, slats), perpendicular to x or z, kept
    clear of the faces parallel to them (a groove grazing a face would slice it off)."""
    axis = g.choice(("x", "z"))
    k = "xyz".index(axis)
    spacing = g.uniform(0.05, 0.12)
    width = g.uniform(0.018, 0.032)
    reach = 0.7 * body.half[k] - width
    count = max(1, min(g.integer(3, 9), int(2 * reach / spacing) + 1))
    raised = _raise_ok(g, body, 0.3)
    pat = {"kind": "slabs", "axis": axis, "count": count, "spacing": spacing, "width": width}
    size = g.uniform(0.015, 0.03) if raised else _depth(g, body)
    top_only = g.chance(0.4) and not raised    # (a raised relief cut off by a plane could float)
    limit = {"half": (_BIG, _BIG, _BIG), "at": (0.0, _BIG + 0.6 * body.half[1], 0.0)} if top_only else None
    tree = detail("ribs" if raised else "grooves", "raise" if raised else "cut", body.tree, pat, size, limit=limit)
    return _wrap(body, tree, "line_grooves")


def _flutes(g: _Gen, body: _Body) -> _Body:
    """Vertical flutes (or ribs) around y over the part of a round body whose sides are about
    vertical (elsewhere a relief cut off by a plane could float free)."""
    y0, y1 = body.band
    r = max(body.radius, 0.1)
    spacing = g.uniform(0.055, 0.11)
    count = max(6, int(2 * math.pi * r / spacing))
    width = min(g.uniform(0.02, 0.035), 0.4 * 2 * math.pi * r / count)
    raised = _raise_ok(g, body, 0.35)
    half_band = 0.5 * (y1 - y0) * g.uniform(0.6, 1.0)
    yc = 0.5 * (y0 + y1) + g.uniform(-1, 1) * (0.5 * (y1 - y0) - half_band)
    pat = {"kind": "radial", "count": count, "width": width, "phase": g.angle()}
    size = g.uniform(0.015, 0.03) if raised else _depth(g, body)
    tree = detail("ribs" if raised else "grooves", "raise" if raised else "cut", body.tree, pat, size,
                  limit={"half": (_BIG, half_band, _BIG), "at": (0.0, yc, 0.0)})
    return _wrap(body, tree, "flutes")


def _grid_counts(extent: float, pitch: float) -> int:
    return max(1, int((2 * extent - 0.06) / pitch) + 1)


def _studs(g: _Gen, body: _Body) -> _Body:
    """A grid of round-topped studs standing on the flat top face (sunk 0.01 into it)."""
    y_top, ex, ez = body.top
    r = g.uniform(0.02, 0.042)
    pitch = r * g.uniform(2.6, 4.0)
    nx, nz = min(_grid_counts(ex - r, pitch), 8), min(_grid_counts(ez - r, pitch), 8)
    if body.round:
        nz = nx = min(nx, nz)
    height = g.uniform(0.022, 0.045)
    pat = {"kind": "pins", "nx": nx, "nz": nz, "pitch": pitch, "r": r, "h": height + 0.01,
           "round": g.uniform(0.2, 0.5) * min(r, height)}
    tree = detail("studs", "add", body.tree, pat, frame={"at": [0.0, y_top - 0.01, 0.0]})
    return _wrap(body, tree, "studs")


def _holes(g: _Gen, body: _Body) -> _Body:
    """Blind holes on the top or the front: a grid or, on round bodies, a ring."""
    front = g.chance(0.4) and not body.round
    r = g.uniform(0.016, 0.035)
    pitch = r * g.uniform(2.6, 4.5)
    frame = FRAME_FRONT if front else {}
    if body.round and g.chance(0.7):
        ring_r = g.uniform(0.4, 0.7) * (body.top[1] if body.top else min(body.half[0], body.half[2]))
        count = max(3, min(16, int(2 * math.pi * ring_r / pitch)))
        pat = {"kind": "ring_dots", "count": count, "R": ring_r, "r": r, "phase": g.angle()}
    else:
        ex, ez = (body.half[0], body.half[1]) if front else (body.half[0], body.half[2])
        pat = {"kind": "grid", "nx": min(_grid_counts(ex - r, pitch), 7), "nz": min(_grid_counts(ez - r, pitch), 5),
               "pitch": pitch, "r": r}
    limit = {"half": (_BIG, _BIG, _BIG), "at": (0.0, _BIG + 0.3 * (body.half[2] if front else body.half[1]), 0.0)}
    tree = detail("holes", "cut", body.tree, pat, _depth(g, body, 0.02, 0.045), frame=frame, limit=limit)
    return _wrap(body, tree, "holes")


def _glyphs(g: _Gen, letters: int, cell: float) -> list[list[float]]:
    """Stroke segments of ``letters`` made-up characters in a row centred at the origin: each
    a few strokes between the points of a 3 x 3 lattice of a ``cell`` x 1.4 ``cell`` box."""
    segs = []
    for i in range(letters):
        u0 = (i - 0.5 * (letters - 1)) * 1.35 * cell
        lattice = [(u0 + (a - 1) * 0.5 * cell, (b - 1) * 0.7 * cell) for a in range(3) for b in range(3)]
        for _ in range(g.integer(2, 4)):
            a, b = (lattice[j] for j in g.rng.choice(9, 2, replace=False))
            segs.append([a[0], a[1], b[0], b[1]])
    return segs


def _engraving(g: _Gen, body: _Body) -> _Body:
    """An engraved (or embossed) inscription of made-up characters on the front."""
    width = g.uniform(0.018, 0.026)
    cell = g.uniform(2.8, 4.0) * width
    letters = max(1, min(g.integer(2, 6), int(body.half[0] / (1.35 * cell))))
    segs = _glyphs(g, letters, cell)
    v0 = g.uniform(-0.4, 0.4) * body.half[1]
    segs = [[a, b - v0, c, d - v0] for a, b, c, d in segs]   # frame z is world -y
    raised = not body.round and _raise_ok(g, body, 0.25)
    size = g.uniform(0.012, 0.022) if raised else _depth(g, body, 0.012, 0.022)
    limit = {"half": (_BIG, _BIG, _BIG), "at": (0.0, _BIG, 0.0)}  # the front half only
    tree = detail("engraving", "raise" if raised else "cut", body.tree,
                  {"kind": "strokes", "segments": segs, "width": width}, size, frame=FRAME_FRONT, limit=limit)
    return _wrap(body, tree, "engraving")


def surface_points(tree: dict, n: int, g: _Gen, min_gap: float, upper: float | None = None) -> tuple:
    """Up to ``n`` points on the surface of ``tree`` at least ``min_gap`` apart, with outward
    normals: sphere tracing from a sphere of radius 0.8 towards the origin along random
    directions. ``upper``: keep only points with y above it."""
    f = compile_tree(tree)
    sdf = lambda q: f(tuple(np.ascontiguousarray(q[:, k], dtype=np.float32) for k in range(3)), True)  # noqa: E731
    dirs = g.rng.normal(size=(12 * n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t = np.zeros(len(dirs))
    for _ in range(80):
        d = sdf(0.8 * dirs - t[:, None] * dirs).astype(np.float64)
        t = np.minimum(t + np.maximum(d, 0.0), 0.8)
        if np.all((d < 1e-4) | (t >= 0.8)):
            break
    pts = 0.8 * dirs - t[:, None] * dirs
    keep = np.abs(sdf(pts)) < 2e-3
    if upper is not None:
        keep &= pts[:, 1] > upper
    pts = pts[keep]
    chosen: list[np.ndarray] = []
    for p in pts:
        if len(chosen) < n and all(np.linalg.norm(p - c) >= min_gap for c in chosen):
            chosen.append(p)
    if not chosen:
        return np.zeros((0, 3)), np.zeros((0, 3))
    pts = np.asarray(chosen)
    h = 1e-3
    grad = np.stack([sdf(pts + h * e) - sdf(pts - h * e) for e in np.eye(3)], 1)
    return pts, grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-9)


def _bumps(g: _Gen, body: _Body) -> _Body:
    """Bumps (spheres half sunk into the surface) or dimples (spheres cut out of it)."""
    dimples = g.chance(0.45)
    r = g.uniform(0.025, 0.05)
    gap = r * g.uniform(2.3, 3.5)
    upper = -0.2 * body.half[1] if g.chance(0.4) else None
    pts, normals = surface_points(body.tree, g.integer(8, 40), g, gap, upper)
    if len(pts) < 3:
        return body
    sink = r * g.uniform(0.35, 0.65)
    centres = pts + (sink if dimples else -sink) * normals
    pat = {"kind": "spheres", "centers": [[float(c) for c in p] for p in centres], "r": r}
    if dimples:
        tree = detail("dimples", "dent", body.tree, pat)
    else:
        smooth = g.chance(0.5)
        tree = detail("bumps", "blend" if smooth else "add", body.tree, pat, k=0.012 if smooth else 0.0)
    return _wrap(body, tree, "dimples" if dimples else "bumps")


DETAILS = {"ring_grooves": _ring_grooves, "line_grooves": _line_grooves, "flutes": _flutes, "studs": _studs,
           "holes": _holes, "engraving": _engraving, "bumps": _bumps}

# relative weights by body style
WEIGHTS = {
    "block": {"ring_grooves": 1.0, "line_grooves": 1.5, "flutes": 0.0, "studs": 1.3, "holes": 1.3,
              "engraving": 1.0, "bumps": 0.8},
    "round": {"ring_grooves": 1.6, "line_grooves": 0.2, "flutes": 1.4, "studs": 0.4, "holes": 0.9,
              "engraving": 0.8, "bumps": 1.0},
    "frame": {"ring_grooves": 0.0, "line_grooves": 0.8, "flutes": 0.0, "studs": 1.0, "holes": 0.8,
              "engraving": 0.4, "bumps": 0.8},
    "blob": {"ring_grooves": 1.0, "line_grooves": 0.2, "flutes": 0.0, "studs": 0.0, "holes": 0.3,
             "engraving": 0.7, "bumps": 2.5},
}


def add_details(g: _Gen, body: _Body, style: str, count: int) -> _Body:
    """Wrap ``body`` in ``count`` different detail operators drawn with the ``style`` weights."""
    usable = {"studs": body.top is not None, "flutes": body.band is not None and body.round,
              "ring_grooves": body.band is not None, "line_grooves": style in ("block", "frame")}
    names = [k for k, w in WEIGHTS[style].items() if w > 0 and usable.get(k, True)]
    weights = np.asarray([WEIGHTS[style][k] for k in names])
    picks = g.rng.choice(len(names), size=min(count, len(names)), replace=False, p=weights / weights.sum())
    for i in picks:
        body = DETAILS[names[int(i)]](g, body)
    return body
