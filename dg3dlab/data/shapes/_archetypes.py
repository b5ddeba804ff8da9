"""Bodies of composed programs, one builder per archetype (:mod:`dg3dlab.data.shapes.composed`).

Each ``build_<archetype>(g)`` draws a body in scene units, about centred and about 0.6-0.85
long, and returns it as a :class:`_Body` together with its detail style. Structural parts
are at least ``MIN_PART`` thick."""

from __future__ import annotations

import math

import numpy as np

from dg3dlab.data.shapes._common import _smooth_profile
from dg3dlab.data.shapes._nodes import _Body, _Gen, difference, move, node, smooth_union, union, vertical_band

MIN_PART = 0.045      # thinnest structural part (scene units)
HALF_PI = 0.5 * math.pi


# ---------------------------------------------------------------------------- primitives
def star_polygon(g: _Gen, radius: float, squash: float) -> list[list[float]]:
    """A simple polygon of 3-9 vertices around the origin (sorted angles, so never
    self-intersecting): a regular-ish polygon, a star or an irregular blob, within ``radius``."""
    n = g.integer(3, 9)
    style = g.choice(("regular", "star", "irregular"), (0.35, 0.25, 0.4))
    if style == "star":
        n = max(n, 5)
        angles = np.arange(2 * n) * math.pi / n
        radii = np.where(np.arange(2 * n) % 2 == 0, radius, radius * g.uniform(0.5, 0.75))
    else:
        jitter = 0.0 if style == "regular" else 0.6
        angles = (np.arange(n) + jitter * g.rng.uniform(-0.4, 0.4, n)) * 2 * math.pi / n
        radii = radius * (np.ones(n) if style == "regular" else g.rng.uniform(0.65, 1.0, n))
    phase = g.angle()
    return [[float(r * math.cos(a + phase)), float(squash * r * math.sin(a + phase))] for a, r in zip(angles, radii)]


def primitive(g: _Gen, kind: str, w: float, h: float, d: float) -> dict:
    """Primitive ``kind`` filling about the box ``w x h x d`` (axis y), parts >= ``MIN_PART``."""
    w, h, d = (max(v, MIN_PART) for v in (w, h, d))
    r = 0.5 * min(w, d)
    if kind == "sphere":
        return node("sphere", r=0.5 * max(min(w, h, d), 2 * MIN_PART))
    if kind == "ellipsoid":
        return node("ellipsoid", radii=(0.5 * w, 0.5 * h, 0.5 * d))
    if kind == "box":
        return node("box", half=(0.5 * w, 0.5 * h, 0.5 * d))
    if kind == "round_box":
        rr = g.uniform(0.15, 0.45) * 0.5 * min(w, h, d)
        return node("round_box", half=(0.5 * w, 0.5 * h, 0.5 * d), radius=rr)
    if kind == "cylinder":
        return node("cylinder", r=r, h=0.5 * h)
    if kind == "cone":
        return node("cone", r0=r, r1=r * g.uniform(0.0, 0.7), h=0.5 * h)
    if kind == "capsule":
        cr = min(r, 0.5 * h)
        return node("capsule", r=cr, h=max(0.5 * h - cr, 0.001))
    if kind == "torus":
        minor = max(MIN_PART * 0.6, g.uniform(0.12, 0.3) * r)
        return node("torus", R=max(r - minor, minor * 1.3), r=minor)
    if kind == "hex_prism":
        return node("hex_prism", apothem=r, h=0.5 * h)
    if kind == "extrusion":
        return node("extrusion", polygon=star_polygon(g, 0.5 * w, d / w), h=0.5 * h)
    return revolution_node(g, 0.5 * h, r)[0]


def revolution_node(g: _Gen, half_height: float, radius: float) -> tuple[dict, list, list]:
    """A random smooth profile of revolution about y: (node, heights, radii)."""
    n = g.integer(3, 6)
    ys = list(np.linspace(-half_height, half_height, n))
    base = g.uniform(0.4, 1.0)
    rs = [radius * max(0.28, min(1.0, base + g.uniform(-0.55, 0.45))) for _ in range(n)]
    rs[0] = max(rs[0], radius * g.uniform(0.45, 1.0))
    rs = [max(v, 0.5 * MIN_PART + 0.01) for v in rs]
    ys_s, rs_s = _smooth_profile(ys, rs, 24)
    ys_l, rs_l = [float(v) for v in ys_s], [float(v) for v in rs_s]
    return node("revolution", ys=ys_l, rs=rs_l), ys_l, rs_l


def _mirror(child: dict, axes: str = "x") -> dict:
    return {"op": "mirror", "axes": axes, "child": child}


# ---------------------------------------------------------------------------- machined part
class _Part:
    """Mutable state of a machined part while its features are added."""

    def __init__(self, tree: dict, half: list[float], round_body: bool, mirrored: bool, margin: float):
        self.tree, self.half, self.round, self.mirrored = tree, half, round_body, mirrored
        self.base = tuple(half)                  # the base body's half-extents (features sit on it)
        self.thin = 2 * min(half)
        self.top: tuple[float, float, float] | None = (half[1], half[0] - margin, half[2] - margin)
        self.band: tuple[float, float] | None = (-half[1] + margin + 0.01, half[1] - margin - 0.01)
        self.boss = False

    def cut(self, tool: dict, thin: float, top: bool = True) -> None:
        """Subtract ``tool``; ``top``: it opens the top face (no studs there any more)."""
        self.tree, self.thin = difference(self.tree, tool), min(self.thin, thin)
        self.top = None if top else self.top


def build_machined(g: _Gen) -> tuple[_Body, str]:
    """A machined part: a block, disc, prism or extrusion with bosses, bores, pockets, slots,
    steps, flanges or lugs (features in mirror pairs with probability 0.6)."""
    kind = g.choice(("box", "round_box", "cylinder", "hex_prism", "extrusion", "cone"),
                    (0.22, 0.24, 0.2, 0.1, 0.14, 0.1))
    w = g.uniform(0.6, 0.88)
    h = float(np.clip(w * g.log_uniform(0.12, 1.5), 0.09, 0.85))
    d = w if kind in ("cylinder", "hex_prism", "cone") else w * g.uniform(0.4, 1.0)
    tree = primitive(g, kind, w, h, d)
    margin = float(tree.get("radius", 0.0))
    part = _Part(tree, [0.5 * w, 0.5 * h, 0.5 * d], kind in ("cylinder", "cone"), g.chance(0.6), margin)
    if kind == "cone":
        slope = (tree["r0"] - tree["r1"]) / h
        part.top = (0.5 * h, 0.7 * tree["r1"], 0.7 * tree["r1"]) if tree["r1"] > 0.06 else None
        part.band = part.band if slope < 0.5 else None
    drawn = set(g.rng.choice(list(_FEATURES), size=g.integer(1, 3), replace=False,
                             p=_FEATURE_WEIGHTS / _FEATURE_WEIGHTS.sum()).tolist())
    for feature in _FEATURES:                # additions first, then cuts
        if feature in drawn and not (part.boss and feature in ("pocket", "slot", "step")):
            _FEATURES[feature](g, part)
    body = _Body(part.tree, tuple(part.half), part.thin, round=part.round, top=part.top, band=part.band,
                 radius=min(part.base[0], part.base[2]))
    return body, ("round" if part.round else "block")


def _boss(g: _Gen, part: _Part) -> None:
    hx, hy, hz = part.base
    kind = g.choice(("cylinder", "hex_prism", "box", "cone", "round_box"))
    fw = g.uniform(0.2, 0.55) * 2 * min(hx, hz)
    fh = min(g.uniform(0.06, 0.3), 0.85 - 2 * hy)
    if fh < MIN_PART:
        return
    boss = primitive(g, kind, fw, fh + 0.05, fw if kind != "box" else fw * g.uniform(0.5, 1.0))
    if part.mirrored and hx - 0.5 * fw > 0.5 * fw + 0.02:
        boss = _mirror(move(boss, (g.uniform(0.5 * fw + 0.01, hx - 0.5 * fw), 0.0, 0.0)))
        part.top = None
    else:
        part.top = (hy + fh, 0.35 * fw, 0.35 * fw) if kind not in ("cone", "round_box") else None
    placed = move(boss, (0.0, hy + 0.5 * fh - 0.025, 0.0))   # sunk 0.05: no seam just under the surface
    part.boss = True
    part.tree = smooth_union(g.uniform(0.012, 0.03), part.tree, placed) if g.chance(0.5) else union(part.tree, placed)
    part.half, part.thin = [part.half[0], hy + 0.5 * fh, part.half[2]], min(part.thin, fw)


def _bore(g: _Gen, part: _Part) -> None:
    hx, hy, hz = part.base
    axis = g.choice(("y", "z", "x"), (0.6, 0.25, 0.15))
    extent = {"y": min(hx, hz), "z": min(hx, hy), "x": min(hy, hz)}[axis]
    r = g.uniform(0.2, 0.45) * extent
    if extent - r < MIN_PART or r < 0.03:
        return
    rot = {"y": (0.0, 0.0, 0.0), "z": (HALF_PI, 0.0, 0.0), "x": (0.0, 0.0, HALF_PI)}[axis]
    if axis == "y" and part.round and g.chance(0.5):
        count = g.integer(3, 8)
        rr = min(r, 0.45 * extent * math.sin(math.pi / count))
        ring = g.uniform(0.5, 0.62) * extent
        part.cut({"op": "polar", "axis": "y", "count": count, "phase": g.angle(),
                  "child": move(node("cylinder", r=rr, h=1.0), (ring, 0.0, 0.0))}, extent - ring - rr)
    elif part.mirrored and axis == "y" and not part.round and hx > 3 * r + MIN_PART:
        x = g.uniform(r + MIN_PART, hx - r - MIN_PART)
        part.cut(_mirror(move(node("cylinder", r=r, h=1.0), (x, 0.0, 0.0))), hx - x - r)
    else:
        part.cut(move(node("cylinder", r=r, h=1.0), rot=rot), extent - r, top=axis == "y")
    if axis != "y":
        part.band = None


def _pocket(g: _Gen, part: _Part) -> None:
    hx, hy, hz = part.base
    depth = g.uniform(0.25, 0.6) * 2 * hy
    wall = g.uniform(MIN_PART, 0.12)
    pw, pd = hx - wall, hz - wall
    if pw < 0.05 or pd < 0.05 or 2 * hy - depth < MIN_PART:
        return
    tool = (node("cylinder", r=min(pw, pd), h=depth) if part.round or g.chance(0.3)
            else node("round_box", half=(pw, depth, pd), radius=min(0.03, 0.5 * min(pw, pd))))
    part.cut(move(tool, (0.0, hy, 0.0)), min(wall, 2 * hy - depth))


def _slot(g: _Gen, part: _Part) -> None:
    hx, hy, hz = part.base
    sw = g.uniform(0.15, 0.45) * hx
    depth = g.uniform(0.3, 0.65) * 2 * hy
    if hx - sw < MIN_PART or 2 * hy - depth < MIN_PART:
        return
    along = g.choice(("z", "x")) if abs(hx - hz) < 0.05 else "z"
    tool = node("box", half=(sw, depth, 1.0) if along == "z" else (1.0, depth, sw))
    part.cut(move(tool, (0.0, hy, 0.0)), min(hx - sw, 2 * hy - depth))
    part.band = None


def _step(g: _Gen, part: _Part) -> None:
    hx, hy, hz = part.base
    sx, sy = g.uniform(0.15, 0.4) * 2 * hx, g.uniform(0.25, 0.55) * 2 * hy
    if 2 * hy - sy < MIN_PART:
        return
    tool = move(node("box", half=(0.5 * sx + 0.5, 0.5 * sy + 0.5, 1.0)), (hx - 0.5 * sx + 0.5, hy - 0.5 * sy + 0.5, 0.0))
    part.cut(_mirror(tool) if part.mirrored else tool, 2 * hy - sy)
    part.band = (part.band[0], hy - sy - 0.01) if part.band and hy - sy - part.band[0] > 0.1 else None


def _flange(g: _Gen, part: _Part) -> None:
    hx, hy, hz = part.half
    t = g.uniform(MIN_PART, 0.08)
    grow = g.uniform(0.04, 0.1)
    if part.round:
        fl = node("cylinder", r=hx + grow, h=0.5 * t)
    else:
        fl = node("round_box", half=(hx + grow, 0.5 * t, hz + grow), radius=g.uniform(0.01, 0.02))
    part.tree = union(part.tree, move(fl, (0.0, -hy + 0.5 * t, 0.0)))
    part.half, part.thin = [hx + grow, hy, hz + grow], min(part.thin, t)
    part.band = (part.band[0] + t, part.band[1]) if part.band and part.band[1] - part.band[0] - t > 0.1 else None


def _lugs(g: _Gen, part: _Part) -> None:
    hx, hy, hz = part.half
    t = g.uniform(MIN_PART, max(MIN_PART, min(0.08, 2 * hy)))
    reach = g.uniform(0.08, 0.14)
    lw = g.uniform(0.1, 0.2)
    hole_r = g.uniform(0.25, 0.35) * lw
    tab = node("round_box", half=(0.5 * reach + 0.05, 0.5 * t, 0.5 * lw), radius=min(0.02, 0.4 * t))
    tab = difference(tab, move(node("cylinder", r=hole_r, h=1.0), (0.5 * reach - 0.5 * lw + 0.05, 0.0, 0.0)))
    part.tree = union(part.tree, _mirror(move(tab, (hx + 0.5 * reach - 0.05, -hy + 0.5 * t, 0.0))))
    part.half, part.thin = [hx + reach, hy, hz], min(part.thin, t)
    part.band = (part.band[0] + t, part.band[1]) if part.band and part.band[1] - part.band[0] - t > 0.1 else None


_FEATURES = {"flange": _flange, "lugs": _lugs, "boss": _boss, "bore": _bore, "pocket": _pocket, "slot": _slot,
             "step": _step}
_FEATURE_WEIGHTS = np.asarray([0.7, 0.6, 1.3, 1.4, 1.0, 0.8, 0.8])


# ---------------------------------------------------------------------------- turned part
def build_turned(g: _Gen) -> tuple[_Body, str]:
    """A body of revolution (vase, bottle, bowl, cup, knob, spindle): a random smooth profile,
    hollowed with probability 0.45, with a handle, a knob, a foot ring or feet."""
    hh = g.uniform(0.25, 0.43)
    radius = g.uniform(0.18, 0.42)
    if g.chance(0.25):                       # low and wide: bowls, dishes, knobs
        hh = g.uniform(0.1, 0.2)
        radius = g.uniform(0.3, 0.42)
    outer, ys, rs = revolution_node(g, hh, radius)
    tree, half = outer, [max(rs), hh, max(rs)]
    thin = 2 * min(rs)
    top_r = rs[-1]
    cavity = None
    if g.chance(0.45) and top_r > 0.09:
        wall = g.uniform(MIN_PART, 0.07)
        floor = -hh + g.uniform(wall + 0.02, 0.6 * hh + wall)
        keep = [i for i, y in enumerate(ys) if y > floor]
        cy = [floor] + [ys[i] for i in keep] + [hh + 0.1]
        cr = [max(float(np.interp(y, ys, rs)) - wall, 0.02) for y in cy[:-1]] + [max(top_r - wall, 0.02)]
        cavity = node("revolution", ys=cy, rs=cr)
        thin = min(thin, wall)
    extras = []
    if g.chance(0.35):                       # handle: a torus in the x-y plane on +x
        y0 = g.uniform(-0.3, 0.4) * hh
        rt = g.uniform(0.025, 0.045)
        big = g.uniform(0.08, 0.16)
        x0 = float(np.interp(y0, ys, rs)) + 0.35 * big
        extras.append(move(node("torus", R=big, r=rt), (x0, y0, 0.0), rot=(HALF_PI, 0.0, 0.0)))
        half[0] = max(half[0], x0 + big + rt)
        thin = min(thin, 2 * rt)
    knob = g.chance(0.3) and cavity is None
    if knob:                                 # knob on top
        kr = g.uniform(0.05, 0.1)
        extras.append(node("sphere", r=kr) if g.chance(0.6) else node("ellipsoid", radii=(kr, 0.7 * kr, kr)))
        extras[-1] = move(extras[-1], (0.0, hh + 0.6 * kr, 0.0))
        half[1] = hh + 1.6 * kr
    if g.chance(0.25):                       # foot ring or feet
        if g.chance(0.5):
            rt = g.uniform(0.025, 0.04)
            extras.append(move(node("torus", R=max(rs[0] - rt, 2 * rt), r=rt), (0.0, -hh + rt, 0.0)))
        else:
            fr = g.uniform(0.035, 0.06)
            foot = move(node("sphere", r=fr), (0.7 * rs[0], -hh, 0.0))
            extras.append({"op": "polar", "axis": "y", "count": g.integer(3, 5), "phase": g.angle(), "child": foot})
            half[1] = hh + 0.5 * fr
    if extras:
        tree = smooth_union(g.uniform(0.01, 0.025), tree, *extras) if g.chance(0.5) else union(tree, *extras)
    if cavity is not None:
        tree = difference(tree, cavity)
    band = vertical_band(ys, rs)
    top = (hh, 0.7 * rs[-1], 0.7 * rs[-1]) if cavity is None and not knob and rs[-1] > 0.06 else None
    radius = float(np.interp(np.linspace(*band, 12), ys, rs).min()) if band else 0.0
    return _Body(tree, tuple(half), thin, round=True, top=top, band=band, radius=radius,
                 tags=["extras"] if extras else []), "round"


# ---------------------------------------------------------------------------- plain solids
#: starting face normals of a random convex polyhedron: those of a tetrahedron, a cube, an
#: octahedron, a hexagonal prism or a hexagonal bipyramid (each set bounds a solid)
_POLY_SEEDS = {
    "tetrahedron": [[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]],
    "cube": [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
    "octahedron": [[sx, sy, sz] for sx in (1, -1) for sy in (1, -1) for sz in (1, -1)],
    "prism": [[math.cos(a), 0, math.sin(a)] for a in np.arange(6) * math.pi / 3] + [[0, 1, 0], [0, -1, 0]],
    "bipyramid": [[math.cos(a), sy, math.sin(a)] for a in np.arange(6) * math.pi / 3 for sy in (0.8, -0.8)],
}


def polyhedron(g: _Gen, w: float, h: float, d: float) -> dict:
    """A random convex polyhedron about the box ``w x h x d``: a seed solid's faces
    (:data:`_POLY_SEEDS`, randomly turned and pushed in or out), 0-6 random corner cuts, and an
    axis-aligned stretch to the box's proportions (plane ``n.x <= c`` stretched by ``s``:
    ``(n/s).x <= c``, renormalised)."""
    normals = np.asarray(_POLY_SEEDS[g.choice(tuple(_POLY_SEEDS))], float)
    normals = normals @ rotation(g).T
    extra = g.rng.normal(size=(g.integer(0, 6), 3))
    normals = np.vstack([normals, extra]) if len(extra) else normals
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    offsets = np.concatenate([g.rng.uniform(0.8, 1.0, len(normals) - len(extra)),
                              g.rng.uniform(0.75, 0.95, len(extra))])
    stretch = np.array([w, h, d]) / max(w, h, d)
    scaled = normals / stretch
    length = np.linalg.norm(scaled, axis=1)
    half = 0.5 * max(w, h, d)
    return node("polyhedron", normals=(scaled / length[:, None]).round(6).tolist(),
                offsets=(half * offsets / length).round(6).tolist())


def rotation(g: _Gen) -> np.ndarray:
    """A uniformly random 3-D rotation matrix (QR of a Gaussian matrix, signs fixed)."""
    q, r = np.linalg.qr(g.rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


#: the single solids of :func:`build_primitive` and how often each is drawn
PLAIN_KINDS = ("sphere", "ellipsoid", "box", "round_box", "cylinder", "cone", "capsule", "torus",
               "hex_prism", "extrusion", "revolution", "polyhedron")
PLAIN_KIND_WEIGHTS = (0.08, 0.09, 0.08, 0.09, 0.09, 0.08, 0.07, 0.07, 0.05, 0.07, 0.07, 0.16)


def build_primitive(g: _Gen) -> tuple[_Body, str]:
    """One solid with random proportions (sides 0.3-1 of the longest), turned at random with
    probability 0.6, its edges rounded with probability 0.25; or, with probability 0.25, two of
    them overlapping (a union or a smooth union). No detail: the plain shapes the detail-free
    programs of :func:`dg3dlab.data.shapes.composed.plain_program` start from."""
    def one(size: float) -> dict:
        dims = [size * g.log_uniform(0.3, 1.0) for _ in range(3)]
        dims[g.integer(0, 2)] = size
        kind = g.choice(PLAIN_KINDS, PLAIN_KIND_WEIGHTS)
        solid = polyhedron(g, *dims) if kind == "polyhedron" else primitive(g, kind, *dims)
        if g.chance(0.25) and kind not in ("sphere", "capsule", "torus", "polyhedron"):
            solid = {"op": "round", "r": g.uniform(0.01, 0.05), "child": solid}
        rot = (g.angle(), g.angle(), g.angle()) if g.chance(0.6) else (0.0, 0.0, 0.0)
        return move(solid, (0.0, 0.0, 0.0), rot)

    tree = one(g.uniform(0.6, 0.85))
    if g.chance(0.25):
        other = move(one(g.uniform(0.3, 0.6)), [g.uniform(-0.2, 0.2) for _ in range(3)])
        tree = union(tree, other) if g.chance(0.6) else smooth_union(g.uniform(0.03, 0.1), tree, other)
    return _Body(tree, (0.35, 0.35, 0.35), MIN_PART), "plain"


# ---------------------------------------------------------------------------- random CSG
_ANY = ("sphere", "ellipsoid", "box", "round_box", "cylinder", "cone", "capsule", "torus", "hex_prism",
        "extrusion", "revolution")


def build_zeroverse(g: _Gen) -> tuple[_Body, str]:
    """Random primitives with random proportions and rotations, combined by union, smooth
    union, difference and intersection; folded into mirror symmetry with probability 0.5."""
    n = g.integer(2, 5)
    mirrored = g.chance(0.5)
    parts = []
    for i in range(n):
        size = g.uniform(0.55, 0.85) if i == 0 else g.uniform(0.2, 0.55)
        dims = [size * g.log_uniform(0.35, 1.0) for _ in range(3)]
        dims[g.integer(0, 2)] = size             # the longest side is the drawn size
        kind = g.choice(_ANY)
        rot = (g.angle(), g.angle(), g.angle()) if g.chance(0.7) else (0.0, 0.0, 0.0)
        spread = 0.0 if i == 0 else 0.16
        at = [g.uniform(-spread, spread) for _ in range(3)]
        if mirrored and i:
            at[0] = abs(at[0]) + 0.05
        parts.append(move(primitive(g, kind, *dims), at, rot))
    tree = parts[0]
    for part in parts[1:]:
        op = g.choice(("union", "smooth_union", "difference", "intersection"), (0.5, 0.2, 0.22, 0.08))
        if op == "union":
            tree = union(tree, part)
        elif op == "smooth_union":
            tree = smooth_union(g.uniform(0.02, 0.06), tree, part)
        elif op == "difference":
            tree = difference(tree, part)
        else:
            tree = {"op": "intersection", "children": [tree, {"op": "round", "r": 0.08, "child": part}]}
    if mirrored:
        tree = _mirror(tree)
    return _Body(tree, (0.35, 0.35, 0.35), MIN_PART), g.choice(("block", "round", "blob"))
