"""Organic bodies and assemblies of composed programs (:mod:`dg3dlab.data.shapes.composed`):
smooth blends of ellipsoids (creatures, pebbles, stacks, mushrooms) and furniture-like
assemblies of plates, legs, bars, frames and rings with holes through them (genus > 0)."""

from __future__ import annotations

import math

from dg3dlab.data.shapes._archetypes import HALF_PI, MIN_PART, _mirror, primitive
from dg3dlab.data.shapes._nodes import _Body, _Gen, difference, move, node, smooth_union, union


# ---------------------------------------------------------------------------- organic
def _ellipsoid(g: _Gen, a: float, spread: float = 0.35) -> dict:
    radii = tuple(a * g.uniform(1.0 - spread, 1.0 + spread) for _ in range(3))
    return node("ellipsoid", radii=tuple(max(r, 0.5 * MIN_PART + 0.012) for r in radii))


def _creature(g: _Gen) -> list[dict]:
    """Torso, head, legs, ears and a tail (limbs in mirror pairs)."""
    tx, ty, tz = g.uniform(0.13, 0.22), g.uniform(0.1, 0.17), g.uniform(0.18, 0.3)
    leg_len = g.uniform(0.08, 0.2)
    y_torso = leg_len * 0.6
    parts = [move(node("ellipsoid", radii=(tx, ty, tz)), (0.0, y_torso, 0.0), rot=(g.uniform(-0.2, 0.2), 0.0, 0.0))]
    hr = g.uniform(0.08, 0.13)
    head_at = (0.0, y_torso + ty * g.uniform(0.5, 1.1), tz * g.uniform(0.8, 1.05))
    parts.append(move(_ellipsoid(g, hr, 0.2), head_at))
    lr = g.uniform(0.03, 0.055)
    leg = node("capsule", r=lr, h=0.5 * leg_len + 0.03)
    spread_x, spread_z = tx * g.uniform(0.4, 0.8), tz * g.uniform(0.45, 0.7)
    parts.append(_mirror(move(leg, (spread_x, y_torso - ty * 0.6 - 0.5 * leg_len + 0.02, spread_z)), "xz"))
    if g.chance(0.6):                       # ears
        er = g.uniform(0.03, 0.06)
        ear = move(node("ellipsoid", radii=(er * 0.6, er * 1.4, er)), (hr * 0.6, head_at[1] + hr * 0.8, head_at[2]))
        parts.append(_mirror(ear))
    if g.chance(0.6):                       # tail
        tl = g.uniform(0.08, 0.16)
        parts.append(move(node("capsule", r=g.uniform(0.025, 0.045), h=0.5 * tl),
                          (0.0, y_torso + 0.3 * ty, -tz - 0.3 * tl), rot=(g.uniform(0.6, 1.3), 0.0, 0.0)))
    return parts


def _pebble(g: _Gen, mirrored: bool) -> list[dict]:
    """3-7 overlapping ellipsoids near the origin (on x >= 0 when folded)."""
    parts = []
    for i in range(g.integer(3, 7)):
        a = g.uniform(0.15, 0.27) if i == 0 else g.uniform(0.07, 0.18)
        at = [0.0, 0.0, 0.0] if i == 0 else [g.uniform(-0.2, 0.2) for _ in range(3)]
        if mirrored and i:
            at[0] = abs(at[0]) + 0.04
        parts.append(move(_ellipsoid(g, a, 0.45), at, rot=(g.angle(), g.angle(), 0.0)))
    return parts


def _stack(g: _Gen) -> list[dict]:
    """A snowman-like stack of 2-4 shrinking blobs along y, optionally with arms."""
    n = g.integer(2, 4)
    radii = [g.uniform(0.16, 0.24) * (0.75 ** i) * g.uniform(0.9, 1.1) for i in range(n)]
    parts, y = [], -0.3
    for i, r in enumerate(radii):
        y += r if i == 0 else 0.8 * (radii[i - 1] + r) - radii[i - 1]
        parts.append(move(_ellipsoid(g, r, 0.15), (0.0, y, 0.0)))
        y += r
    if g.chance(0.5):
        arm = node("capsule", r=g.uniform(0.025, 0.04), h=g.uniform(0.06, 0.12))
        parts.append(_mirror(move(arm, (radii[1] + 0.05, parts[1]["at"][1] + 0.03, 0.0), rot=(0.0, 0.0, 1.0))))
    return parts


def _mushroom(g: _Gen) -> list[dict]:
    """A stem (capsule or cone) under a flattened cap or a round canopy."""
    sh = g.uniform(0.15, 0.3)
    stem = node("capsule", r=g.uniform(0.05, 0.1), h=sh) if g.chance(0.6) else \
        node("cone", r0=g.uniform(0.08, 0.13), r1=g.uniform(0.04, 0.07), h=sh)
    cap_r = g.uniform(0.22, 0.38)
    cap = node("ellipsoid", radii=(cap_r, cap_r * g.uniform(0.35, 0.7), cap_r))
    return [move(stem, (0.0, -0.1, 0.0)), move(cap, (0.0, -0.1 + sh, 0.0))]


def build_organic(g: _Gen) -> tuple[_Body, str]:
    """A smooth organic body: ellipsoids and capsules blended by a smooth union."""
    style = g.choice(("creature", "pebble", "stack", "mushroom"), (0.3, 0.35, 0.15, 0.2))
    mirrored = style != "pebble" or g.chance(0.6)
    parts = {"creature": _creature, "stack": _stack, "mushroom": _mushroom}[style](g) if style != "pebble" \
        else _pebble(g, mirrored)
    k = g.uniform(0.03, 0.09)
    tree = smooth_union(k, *parts)
    if style == "pebble" and mirrored:
        tree = _mirror(tree)
    return _Body(tree, (0.35, 0.35, 0.35), MIN_PART, tags=[style]), "blob"


# ---------------------------------------------------------------------------- assemblies
def _leg(g: _Gen, length: float, kind: str) -> dict:
    t = g.uniform(MIN_PART + 0.005, 0.08)
    return primitive(g, kind, t, length, t * (1.0 if kind != "box" else g.uniform(1.0, 1.6)))


def _table(g: _Gen, round_top: bool | None = None) -> tuple[dict, float, tuple]:
    """Top plate on 3-4 legs (reaching into the plate's middle), with stretchers or a lower
    shelf. Returns the tree, the plate thickness and ``(y_top, half_x, half_z)`` of the plate."""
    round_top = g.chance(0.35) if round_top is None else round_top
    w, d = g.uniform(0.55, 0.85), g.uniform(0.4, 0.85)
    t = g.uniform(0.06, 0.1)
    height = g.uniform(0.3, 0.75)
    top = node("cylinder", r=0.5 * w, h=0.5 * t) if round_top else \
        node("round_box", half=(0.5 * w, 0.5 * t, 0.5 * d), radius=g.uniform(0.01, 0.03))
    y_top = 0.5 * height - 0.5 * t
    kind = g.choice(("cylinder", "box", "capsule", "cone"))
    leg_len = height - 0.5 * t
    leg = _leg(g, leg_len, kind)
    inset = g.uniform(0.06, 0.14)
    y_leg = y_top - 0.5 * leg_len
    if round_top:
        legs = {"op": "polar", "axis": "y", "count": g.integer(3, 4), "phase": g.angle(),
                "child": move(leg, (0.5 * w - inset, y_leg, 0.0))}
    else:
        legs = _mirror(move(leg, (0.5 * w - inset, y_leg, 0.5 * d - inset)), "xz")
    parts = [move(top, (0.0, y_top, 0.0)), legs]
    if not round_top and g.chance(0.5):
        yb = y_leg - g.uniform(0.0, 0.3) * leg_len
        bt = g.uniform(MIN_PART, 0.06)
        if g.chance(0.5):
            parts.append(move(node("box", half=(0.5 * w - inset, 0.5 * bt, 0.5 * d - inset)), (0.0, yb, 0.0)))
        else:
            bar = node("box", half=(0.5 * w - inset, 0.5 * bt, 0.5 * bt))
            parts.append(_mirror(move(bar, (0.0, yb, 0.5 * d - inset)), "z"))
    top = (0.5 * height, 0.35 * w, 0.35 * w) if round_top else (0.5 * height, 0.5 * w - 0.04, 0.5 * d - 0.04)
    return union(*parts), t, top


def _chair(g: _Gen) -> tuple[dict, float, None]:
    """A rectangular seat on legs with a back rest (a plate, or slats under a rail) standing
    on the seat's back edge."""
    seat, t, (y_seat, ex, ez) = _table(g, round_top=False)
    w = min(g.uniform(0.7, 1.0) * 2 * ex, 2 * ex)
    back_h = g.uniform(0.25, 0.4)
    bt = g.uniform(MIN_PART + 0.005, 0.07)
    if g.chance(0.5):
        back = node("round_box", half=(0.5 * w, 0.5 * back_h, 0.5 * bt), radius=0.5 * bt - 0.005)
    else:
        n = g.integer(2, 5)
        slat = node("box", half=(0.5 * bt, 0.5 * back_h, 0.5 * bt))
        back = union({"op": "repeat", "axis": "x", "count": n, "spacing": (w - bt) / max(n - 1, 1), "child": slat},
                     move(node("box", half=(0.5 * w, 0.5 * bt + 0.005, 0.5 * bt)), (0.0, 0.5 * back_h, 0.0)))
    at = (0.0, y_seat - 0.5 * t + 0.5 * back_h, -(ez + 0.04) + 0.5 * bt + 0.01)
    return move(union(seat, move(back, at)), (0.0, -0.5 * back_h, 0.0)), t, None


def _frame(g: _Gen) -> tuple[dict, float, None]:
    """A window or picture frame (genus 1-4) on an optional stand."""
    w, h = g.uniform(0.45, 0.8), g.uniform(0.45, 0.8)
    t = g.uniform(0.06, 0.12)
    border = g.uniform(0.065, 0.12)
    outer = node("round_box", half=(0.5 * w, 0.5 * h, 0.5 * t), radius=g.uniform(0.01, 0.025))
    tree = difference(outer, node("box", half=(0.5 * w - border, 0.5 * h - border, 1.0)))
    bars = []
    if g.chance(0.5):
        bars.append(node("box", half=(0.5 * w - 0.01, 0.5 * border * 0.7, 0.5 * t * 0.8)))
    if g.chance(0.5):
        bars.append(node("box", half=(0.5 * border * 0.7, 0.5 * h - 0.01, 0.5 * t * 0.8)))
    if bars:
        tree = union(tree, *bars)
    if g.chance(0.4):
        foot = node("round_box", half=(g.uniform(0.15, 0.3), 0.03, g.uniform(0.1, 0.18)), radius=0.015)
        tree = union(tree, move(foot, (0.0, -0.5 * h - 0.02, 0.0)))
    return tree, min(t, border), None


def _wheel(g: _Gen) -> tuple[dict, float, None]:
    """A rim (torus or tube) with spokes around a hub, facing +z (genus = spokes)."""
    big = g.uniform(0.28, 0.4)
    rim_r = g.uniform(MIN_PART * 0.6, 0.07)
    rim = node("torus", R=big, r=rim_r) if g.chance(0.5) else \
        difference(node("cylinder", r=big + rim_r, h=g.uniform(0.04, 0.09)), node("cylinder", r=big - rim_r, h=1.0))
    hub = node("cylinder", r=g.uniform(0.06, 0.1), h=g.uniform(0.04, 0.1))
    st = g.uniform(0.025, 0.04)
    spoke = move(node("capsule", r=st, h=0.5 * big), (0.5 * big, 0.0, 0.0), rot=(0.0, 0.0, HALF_PI))
    spokes = {"op": "polar", "axis": "y", "count": g.integer(3, 8), "phase": g.angle(), "child": spoke}
    tree = union(rim, hub, spokes)
    if g.chance(0.4):
        tree = difference(tree, node("cylinder", r=g.uniform(0.02, 0.04), h=1.0))
    return move(tree, rot=(HALF_PI, 0.0, 0.0)), 2 * min(rim_r, st), None


def _arch(g: _Gen) -> tuple[dict, float, tuple]:
    """A gate or bridge: a block with an arched opening through it."""
    w, h, d = g.uniform(0.55, 0.85), g.uniform(0.4, 0.75), g.uniform(0.12, 0.35)
    r = min(g.uniform(0.22, 0.36) * w, 0.5 * w - 0.07)
    yc = min(-0.5 * h + g.uniform(0.2, 0.5) * h, 0.5 * h - r - 0.08)
    low = -0.5 * h - 0.1
    opening = union(move(node("cylinder", r=r, h=1.0), (0.0, yc, 0.0), rot=(HALF_PI, 0.0, 0.0)),
                    move(node("box", half=(r, 0.5 * (yc - low), 1.0)), (0.0, 0.5 * (yc + low), 0.0)))
    block = node("round_box", half=(0.5 * w, 0.5 * h, 0.5 * d), radius=g.uniform(0.005, 0.03))
    top = (0.5 * h, 0.5 * w - 0.04, 0.5 * d - 0.04)
    return difference(block, opening), min(0.5 * w - r, d, 0.5 * h - yc - r), top


def build_assembly(g: _Gen) -> tuple[_Body, str]:
    """Furniture-like assemblies and open structures: tables, stools, chairs, frames,
    wheels and arches (thin parts, holes through, genus > 0)."""
    style = g.choice(("table", "chair", "frame", "wheel", "arch"), (0.3, 0.2, 0.2, 0.18, 0.12))
    tree, thin, top = {"table": _table, "chair": _chair, "frame": _frame, "wheel": _wheel, "arch": _arch}[style](g)
    return _Body(tree, (0.4, 0.35, 0.35), max(thin, MIN_PART), top=top, tags=[style]), "frame"
