"""Shared private helpers of the procedural shape families (:mod:`dg3dlab.data.shapes`):
the recording random-draw wrapper, float coercion, round-groove geometry and the exact
solid-of-revolution profile SDF."""

from __future__ import annotations

from typing import Sequence

import numpy as np

_SQRT_HALF = 0.7071067811865476


# ======================================================================================
# private helpers
# ======================================================================================
class _Draw:
    """Records every random draw under a name (so ``Shape.params`` is complete)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.params: dict[str, float | int] = {}

    def uniform(self, name: str, lo: float, hi: float) -> float:
        v = float(self.rng.uniform(lo, hi))
        self.params[name] = v
        return v

    def integer(self, name: str, lo: int, hi: int) -> int:
        """Integer in ``[lo, hi]`` (inclusive)."""
        v = int(self.rng.integers(lo, hi + 1))
        self.params[name] = v
        return v


def _f(x) -> float:
    return float(x)


def _u_groove(depth: float, half_width: float) -> tuple[float, float]:
    """Tube radius ``rad`` and offset ``c`` of a round-bottomed groove cut by a tube whose
    axis runs parallel to a surface at signed distance ``c``: depth ``rad - c`` and width
    ``2 * sqrt(rad^2 - c^2)`` at the surface."""
    k = half_width * half_width / depth
    return 0.5 * (depth + k), 0.5 * (k - depth)


class _Profile:
    """Solid of revolution about y bounded by ``r <= R(y)`` (piecewise linear through
    ``(ys, rs)``) and the caps ``y = ys[0]``, ``y = ys[-1]``. Exact SDF: distance to the
    polyline (caps + profile; the axis is not part of the surface) with the sign from a
    direct inside test."""

    def __init__(self, ys: Sequence[float], rs: Sequence[float]):
        ys = [float(v) for v in ys]
        rs = [float(v) for v in rs]
        self.ys, self.rs = np.asarray(ys, np.float32), np.asarray(rs, np.float32)
        pts = [(0.0, ys[0])] + list(zip(rs, ys)) + [(0.0, ys[-1])]
        self.segs = []
        for (ax, ay), (bx, by) in zip(pts[:-1], pts[1:]):
            ex, ey = bx - ax, by - ay
            inv = 1.0 / (ex * ex + ey * ey)
            self.segs.append((ax, ay, ex, ey, ex * inv, ey * inv))
        self.y0, self.y1 = ys[0], ys[-1]

    def radius(self, y: np.ndarray | float) -> np.ndarray:
        return np.interp(y, self.ys, self.rs)

    def __call__(self, r: np.ndarray, y: np.ndarray) -> np.ndarray:
        d2 = None
        for ax, ay, ex, ey, exi, eyi in self.segs:
            wx = r - ax
            wy = y - ay
            t = np.clip(wx * exi + wy * eyi, 0.0, 1.0)
            dx = wx - ex * t
            dy = wy - ey * t
            dd = dx * dx + dy * dy
            d2 = dd if d2 is None else np.minimum(d2, dd)
        inside = (r < np.interp(y, self.ys, self.rs).astype(np.float32)) & (y > self.y0) & (y < self.y1)
        d = np.sqrt(d2)
        return np.where(inside, -d, d)


def _smooth_profile(ctrl_y: Sequence[float], ctrl_r: Sequence[float], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Monotone cubic (PCHIP) interpolation through control points, sampled at ``n`` heights."""
    from scipy.interpolate import PchipInterpolator

    f = PchipInterpolator(np.asarray(ctrl_y, float), np.asarray(ctrl_r, float))
    ys = np.linspace(ctrl_y[0], ctrl_y[-1], n)
    return ys, f(ys)
