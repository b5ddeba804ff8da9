"""Building blocks of composed programs: JSON node constructors, the recording random source
and the description of a drawn body (:mod:`dg3dlab.data.shapes.composed`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np


class _Gen:
    """Random draws of one composed program: plain Python numbers, from one Generator."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng

    def uniform(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def log_uniform(self, lo: float, hi: float) -> float:
        return float(math.exp(self.rng.uniform(math.log(lo), math.log(hi))))

    def integer(self, lo: int, hi: int) -> int:
        """Integer in ``[lo, hi]`` (inclusive)."""
        return int(self.rng.integers(lo, hi + 1))

    def chance(self, p: float) -> bool:
        return bool(self.rng.random() < p)

    def choice(self, options: Sequence, weights: Sequence[float] | None = None):
        w = None if weights is None else np.asarray(weights, float) / float(np.sum(weights))
        return options[int(self.rng.choice(len(options), p=w))]

    def angle(self) -> float:
        return float(self.rng.uniform(0.0, 2.0 * math.pi))


@dataclass
class _Body:
    """A drawn body and what the detail operators need to know about it.

    half: half-extents of its bounding box (about the origin of its frame); thin: its thinnest
    structural part; round: a solid of revolution about y; top: ``(y, half_x, half_z)`` of a
    flat horizontal top face, or None; band: ``(y0, y1)`` over which the sides are about
    vertical, or None; radius: the radius of a round body over that band."""

    tree: dict
    half: tuple[float, float, float]
    thin: float
    round: bool = False
    top: tuple[float, float, float] | None = None
    band: tuple[float, float] | None = None
    radius: float = 0.0
    tags: list[str] = field(default_factory=list)


def vertical_band(ys: Sequence[float], rs: Sequence[float], max_slope: float = 0.3) -> tuple[float, float] | None:
    """The longest height range over which the profile ``r(y)`` is steeper than ``1 / max_slope``
    (its sides about vertical), or None when it is shorter than 0.1."""
    ys, rs = np.asarray(ys, float), np.asarray(rs, float)
    ok = np.abs(np.diff(rs) / np.diff(ys)) < max_slope
    best, start = (0, 0), None
    for i, flag in enumerate(list(ok) + [False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            best = max(best, (i - start, start))
            start = None
    n, i0 = best
    if n == 0 or ys[i0 + n] - ys[i0] < 0.1:
        return None
    return float(ys[i0]), float(ys[i0 + n])


def _f3(v: Sequence[float]) -> list[float]:
    return [float(c) for c in v]


def node(op: str, **params) -> dict:
    """A tree node: ``{"op": op, **params}`` with tuples turned into lists (JSON)."""
    out = {"op": op}
    for k, v in params.items():
        out[k] = [float(c) for c in v] if isinstance(v, tuple) else v
    return out


def move(child: dict, at: Sequence[float] = (0.0, 0.0, 0.0), rot: Sequence[float] = (0.0, 0.0, 0.0)) -> dict:
    """Place ``child``: rotate by the x-y-z angles ``rot``, then translate by ``at``."""
    n = {"op": "move", "at": _f3(at), "child": child}
    if any(rot):
        n["rot"] = _f3(rot)
    return n


def union(*children: dict) -> dict:
    """Union of the children (a single child is returned as it is)."""
    return children[0] if len(children) == 1 else {"op": "union", "children": list(children)}


def smooth_union(k: float, *children: dict) -> dict:
    """Smooth union with blend radius ``k``."""
    return {"op": "smooth_union", "k": float(k), "children": list(children)}


def difference(body: dict, *tools: dict) -> dict:
    """``body`` minus every tool."""
    return {"op": "difference", "children": [body, *tools]}


def detail(kind: str, mode: str, body: dict, pattern: dict, size: float = 0.0,
           frame: dict | None = None, limit: dict | None = None, k: float = 0.0) -> dict:
    """A detail node on ``body`` (see :mod:`dg3dlab.data.shapes._csg`)."""
    n = {"op": "detail", "kind": kind, "mode": mode, "size": float(size), "pattern": pattern, "child": body}
    if frame:
        n["frame"] = frame
    if limit:
        n["limit"] = {"half": _f3(limit["half"]), "at": _f3(limit.get("at", (0.0, 0.0, 0.0)))}
    if k:
        n["k"] = float(k)
    return n


# a detail frame whose local y (a pattern's extrusion axis) points along world +z (the front)
FRAME_FRONT = {"rot": [math.pi / 2, 0.0, 0.0]}
