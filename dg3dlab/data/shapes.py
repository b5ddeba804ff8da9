"""Procedural shape families with analytic signed distance functions.

Every family is a recognisable object made of a smooth/simple *base body* plus *fine
detail* (grooves, studs, threads, teeth, dimples, fins ...) whose size is 2-5 % of the
unit box by default, i.e. roughly 0.02-0.05 scene units: larger than one voxel of a 64^3
grid (so it is visible at the resolutions DetailGen3D works at) but exactly the kind of
thing a blurry low-resolution reconstruction erases. ``detail_scale`` multiplies those
detail sizes (depths, widths, pitches).

Families (default detail sizes)
-------------------------------
=============  ==========================================================================
vase           fluted belly (round flutes ~0.035 deep), ring grooves, lip bead
bolt           hex head + helical V-thread (pitch ~0.048, depth ~0.035)
gear           spur teeth (~0.045), raised hub ring, recessed web, keyway (axis z)
mug            raised vertical ribs (~0.038), rim/base grooves; torus handle on +x
studded_brick  toy brick: studs (~0.047 tall, optionally hollow), recessed underside
golf_ball      ~300 spherical dimples (~0.08 wide, ~0.03 deep)
heat_sink      parallel fins or square pins (~0.055 tall, ~0.035 thick, ~0.04 gaps)
barrel         raised hoops (~0.026), stave grooves (~0.02), recessed head, bung
crate          plank grooves (~0.026), raised edge battens (~0.026), hand holes
wheel          chevron tread + centre groove (~0.029), sidewall ribs, rim dish, lug holes
=============  ==========================================================================

Counts (teeth, flutes, ribs, dimples, fins) follow from the drawn sizes and spacings, so
they grow when ``detail_scale`` shrinks the detail.

Frame and size
--------------
* ``+y`` is up: objects stand on their base along y. The front faces ``+z`` (the prompt
  camera sits on +z looking at the origin).
* Every shape lies inside ``[-0.45, 0.45]^3`` (for ``detail_scale <= 2``) and its longest
  bounding-box side is at least 0.6.
* No structural part is thinner than ~0.04 (only the detail itself is).

SDF quality
-----------
Negative inside. Built from exact primitive SDFs (see :mod:`dg3dlab.data.sdf_ops`)
combined with min/max CSG, so the sign is exact and ``|grad sdf| = 1`` almost everywhere;
the value is the true Euclidean distance or a conservative bound near the surface.
Everything is vectorised float32 numpy, evaluated in cache-sized chunks.

Randomness
----------
``make_shape(family, seed)`` draws every continuous parameter (and integer counts) from
``np.random.default_rng(seed)`` -- never the global RNG -- and records them in
``Shape.params`` (JSON-serialisable), together with ``detail_scale``. The random draws do
not depend on ``detail_scale``, so the same seed with another ``detail_scale`` gives the
same object with finer/coarser detail.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from . import sdf_ops as ops

__all__ = ["FAMILIES", "Shape", "make_shape", "random_shape"]

FAMILIES: tuple[str, ...] = (
    "vase",
    "bolt",
    "gear",
    "mug",
    "studded_brick",
    "golf_ball",
    "heat_sink",
    "barrel",
    "crate",
    "wheel",
)

_CHUNK = 1 << 16  # points per evaluation chunk (keeps temporaries in cache)
_MAX_DETAIL_SCALE = 2.0
_SQRT_HALF = 0.7071067811865476


# ======================================================================================
# public API
# ======================================================================================
@dataclass(frozen=True)
class Shape:
    """One procedural object: a family name plus the parameters drawn for it.

    ``sdf`` / ``coarse_sdf`` take points of shape ``(N, 3)`` (any ``(..., 3)`` works) in
    scene units and return float32 signed distances of shape ``(N,)`` (negative inside).
    ``coarse_sdf`` is the same object with *all* fine detail removed (the base body); it
    is meant for teaching and plots.
    """

    family: str
    params: dict = field(default_factory=dict)

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of the detailed object at ``points`` ``(N, 3)`` -> ``(N,)`` float32."""
        return self._evaluate(points, fine=True)

    def coarse_sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of the base body (no fine detail) -> ``(N,)`` float32."""
        return self._evaluate(points, fine=False)

    def _evaluate(self, points: np.ndarray, fine: bool) -> np.ndarray:
        if self.family not in _FAMILY_TABLE:
            raise ValueError(_unknown_family_message(self.family, FAMILIES))
        pts = np.asarray(points, dtype=np.float32)
        if pts.shape[-1] != 3:
            raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
        lead = pts.shape[:-1]
        flat = pts.reshape(-1, 3)
        model = _FAMILY_TABLE[self.family][1](self.params)
        out = np.empty(flat.shape[0], dtype=np.float32)
        for start in range(0, flat.shape[0], _CHUNK):
            stop = min(start + _CHUNK, flat.shape[0])
            p = ops.split_points(flat[start:stop])
            out[start:stop] = model(p, fine)
        return out.reshape(lead)


def make_shape(family: str, seed: int | np.random.Generator, detail_scale: float = 1.0) -> Shape:
    """Draw one ``family`` object from ``seed`` (an int or a ``np.random.Generator``, which
    is advanced). ``detail_scale`` (0 < s <= 2) multiplies the fine-detail sizes."""
    if family not in _FAMILY_TABLE:
        raise ValueError(_unknown_family_message(family, FAMILIES))
    s = float(detail_scale)
    if not (math.isfinite(s) and 0.0 < s <= _MAX_DETAIL_SCALE):
        raise ValueError(f"detail_scale must be in (0, {_MAX_DETAIL_SCALE}], got {detail_scale!r}")
    rng = np.random.default_rng(seed)
    draw = _Draw(rng)
    _FAMILY_TABLE[family][0](draw)
    params = dict(draw.params)
    params["detail_scale"] = s
    return Shape(family=family, params=params)


def random_shape(
    seed: int | np.random.Generator, detail_scale: float = 1.0, families: Sequence[str] = FAMILIES
) -> Shape:
    """Pick a family uniformly from ``families`` with ``seed`` and draw an object of it."""
    fams = tuple(families)
    if not fams:
        raise ValueError("families must not be empty")
    for f in fams:
        if f not in _FAMILY_TABLE:
            raise ValueError(_unknown_family_message(f, FAMILIES))
    rng = np.random.default_rng(seed)
    family = fams[int(rng.integers(len(fams)))]
    return make_shape(family, rng, detail_scale)


def _unknown_family_message(name: str, valid: Sequence[str]) -> str:
    return f"unknown shape family {name!r}; valid families: {', '.join(valid)}"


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


# ======================================================================================
# vase
# ======================================================================================
def _draw_vase(d: _Draw) -> None:
    d.uniform("half_height", 0.36, 0.42)
    d.uniform("base_radius", 0.12, 0.17)
    d.uniform("belly_radius", 0.23, 0.30)
    d.uniform("belly_height", -0.35, 0.05)  # fraction of half_height
    d.uniform("neck_radius", 0.10, 0.13)
    d.uniform("neck_height", 0.55, 0.72)  # fraction of half_height
    d.uniform("lip_flare", 0.015, 0.05)
    d.uniform("flute_land", 0.016, 0.026)  # x detail_scale (gap between flutes)
    d.uniform("flute_depth", 0.032, 0.04)  # x detail_scale
    d.uniform("flute_half_width", 0.017, 0.022)  # x detail_scale
    d.integer("ring_count", 3, 4)
    d.uniform("opening_depth", 0.10, 0.18)


class _Vase:
    """Vase: smooth PCHIP profile of revolution (foot, belly, neck, flared lip) with an
    opening at the top. **Detail**: vertical round-bottomed flutes around the belly
    (depth ~0.035, width ~0.04, flat ends; as many as fit with a ~0.02 land between
    them), 3-4 ring grooves at the foot/shoulder and a raised bead
    under the lip. Coarse = the smooth body with its opening."""

    def __init__(self, P: dict):
        s = _f(P["detail_scale"])
        H = _f(P["half_height"])
        yb = _f(P["belly_height"]) * H
        yn = _f(P["neck_height"]) * H
        rb, rm, rn = _f(P["base_radius"]), _f(P["belly_radius"]), _f(P["neck_radius"])
        rl = rn + _f(P["lip_flare"])
        ys, rs = _smooth_profile([-H, yb, yn, H], [rb, rm, rn, rl], 22)
        self.body = _Profile(ys, rs)
        self.H = H
        # opening (keeps a >= 0.05 wall)
        od = _f(P["opening_depth"])
        yy = np.linspace(H - od - 0.01, H, 50)
        self.r_open = float(self.body.radius(yy).min()) - 0.05
        self.y_open = H - od
        # flutes: band where the body is fat enough
        dd = _f(P["flute_depth"]) * s
        w = _f(P["flute_half_width"]) * s
        self.fl_rad, self.fl_c = _u_groove(dd, w)
        yfine = np.linspace(-H, H, 400)
        rfine = self.body.radius(yfine)
        fat = yfine[rfine >= 0.72 * rfine.max()]
        y0, y1 = float(fat.min()), float(fat.max())
        y0 = max(y0, -H + 0.05 + w)
        y1 = min(y1, self.y_open - 0.03)
        self.fl_yc, self.fl_hy = 0.5 * (y0 + y1), 0.5 * (y1 - y0)
        r_min = float(self.body.radius(np.linspace(y0, y1, 50)).min())
        land = _f(P["flute_land"]) * s
        self.n_flutes = max(6, int(2 * math.pi * r_min / (2 * w + land)))
        # ring grooves just outside the flute band
        rdd, rw = 0.8 * dd, 0.8 * w
        self.ring_rad, self.ring_c = _u_groove(rdd, rw)
        gap = 2 * rw + 0.012
        step = 2 * rw + 0.016
        n_rings = int(P["ring_count"])
        n_below = (n_rings + 1) // 2
        rings = [y0 - gap - k * step for k in range(n_below)]
        rings += [y1 + gap + k * step for k in range(n_rings - n_below)]
        keep = []
        for yk in rings:
            if yk < -H + 0.04 + rw or yk > H - 0.04 - rw:
                continue
            if yk > self.y_open - rw - 0.01 and float(self.body.radius(yk)) - rdd - self.r_open < 0.04:
                continue
            rk = float(self.body.radius(yk))
            slope = float(self.body.radius(yk + 1e-3) - self.body.radius(yk - 1e-3)) / 2e-3
            nr, ny = 1.0 / math.hypot(1.0, slope), -slope / math.hypot(1.0, slope)
            keep.append((rk + self.ring_c * nr, float(yk) + self.ring_c * ny))
        self.rings = keep  # centres (r, y) of the ring-groove discs in the meridian plane
        # raised bead just under the lip (a disc centred slightly inside the profile)
        self.bead_rad = min(0.014 * s, 0.028)
        yk = H - 0.03 - self.bead_rad
        rk = float(self.body.radius(yk))
        slope = float(self.body.radius(yk + 1e-3) - self.body.radius(yk - 1e-3)) / 2e-3
        nr, ny = 1.0 / math.hypot(1.0, slope), -slope / math.hypot(1.0, slope)
        c = -0.35 * self.bead_rad
        self.bead = (rk + c * nr, yk + c * ny)

    def __call__(self, p: ops.Vec3, fine: bool) -> np.ndarray:
        x, y, z = p
        r = ops.length2(x, z)
        d = self.body(r, y)
        hole = ops.capped_cylinder(p, self.r_open, self.H - self.y_open + 0.1, center=(0.0, self.H + 0.1, 0.0))
        if not fine:
            return np.maximum(d, -hole)
        sr, t = ops.polar_repeat(x, z, self.n_flutes, phase=math.pi / 2)
        # profile distance inside the sector's meridian plane: orthogonal to t, so the
        # tube is an exact distance to a curve lying in that plane; flat ends (a y slab)
        dc = self.body(sr, y) - self.fl_c
        groove = np.maximum(ops.length2(t, dc) - self.fl_rad, np.abs(y - self.fl_yc) - self.fl_hy)
        for rc, yc in self.rings:
            groove = np.minimum(groove, ops.circle2(r, y, self.ring_rad, center=(rc, yc)))
        out = np.minimum(np.maximum(d, -groove), ops.circle2(r, y, self.bead_rad, center=self.bead))
        return np.maximum(out, -hole)


# ======================================================================================
# bolt
# ======================================================================================
def _draw_bolt(d: _Draw) -> None:
    d.uniform("head_apothem", 0.14, 0.18)
    d.uniform("head_height", 0.09, 0.12)
    d.uniform("head_rotation", 0.0, math.pi / 3)
    d.uniform("shank_radius", 0.085, 0.115)
    d.uniform("top", 0.36, 0.42)
    d.uniform("plain_length", 0.02, 0.08)
    d.uniform("thread_pitch", 0.045, 0.052)  # x detail_scale
    d.uniform("thread_depth_ratio", 0.68, 0.76)
    d.uniform("thread_phase", 0.0, 2 * math.pi)


class _Bolt:
    """Hex bolt standing on its head: chamfered hexagonal head (bottom) and a round shank
    (up). **Detail**: a true helical V-thread (pitch ~0.045, depth ~0.03, small crest/root
    flats) on the upper shank, plus the chamfered tip. Coarse = head + plain cylinder at
    the thread's major radius."""

    def __init__(self, P: dict):
        s = _f(P["detail_scale"])
        self.y_bot = -0.42
        self.a = _f(P["head_apothem"])
        self.hh = _f(P["head_height"])
        self.rot = _f(P["head_rotation"])
        self.y_ht = self.y_bot + self.hh
        self.R = _f(P["shank_radius"])
        self.top = _f(P["top"])
        self.y_thr = self.y_ht + _f(P["plain_length"])
        pitch = _f(P["thread_pitch"]) * s
        pitch = min(pitch, 0.1)
        depth = min(_f(P["thread_depth_ratio"]) * pitch, self.R - 0.045)
        self.pitch, self.depth = pitch, depth
        self.r_min = self.R - depth
        fc, fr = pitch / 14.0, pitch / 10.0
        half = 0.5 * pitch
        self.tk = np.asarray([0.0, fc, half - fr, half], np.float32)
        self.rk = np.asarray([self.R, self.R, self.r_min, self.r_min], np.float32)
        self.segs = []
        for (ar, at), (br, bt) in zip(zip(self.rk[:-1], self.tk[:-1]), zip(self.rk[1:], self.tk[1:])):
            ar, at, br, bt = float(ar), float(at), float(br), float(bt)
            er, et = br - ar, bt - at
            inv = 1.0 / (er * er + et * et)
            self.segs.append((ar, at, er, et, er * inv, et * inv))
        self.phase = _f(P["thread_phase"])
        # tip chamfer from the unscaled thread so the coarse body ignores detail_scale
        self.chamfer = min(0.6 * _f(P["thread_depth_ratio"]) * _f(P["thread_pitch"]) + 0.01, 0.04)

    def __call__(self, p: ops.Vec3, fine: bool) -> np.ndarray:
        x, y, z = p
        r = ops.length2(x, z)
        # head: hex prism with 45-degree chamfer on the top edge
        ph = ops.rotate_y(p, self.rot)
        yc = self.y_bot + 0.5 * self.hh
        head = ops.hex_prism(ph, self.a, 0.5 * self.hh, center=(0.0, yc, 0.0))
        cone = (r + (y - self.y_ht) - 1.03 * self.a) * _SQRT_HALF
        head = np.maximum(head, cone)
        # shank envelope: cylinder up to the chamfered tip, starting inside the head
        y0 = self.y_ht - 0.02
        tip = (r + (y - self.top) - (self.R - self.chamfer)) * _SQRT_HALF
        caps = np.maximum(y0 - y, y - self.top)
        if not fine:
            shank = np.maximum(np.maximum(r - self.R, caps), tip)
            return np.minimum(head, shank)
        # helical thread in meridian coordinates (r, t)
        theta = np.arctan2(z, x)
        yh = y - (self.pitch / (2 * math.pi)) * (theta + self.phase)
        t = np.abs(yh - self.pitch * np.round(yh * (1.0 / self.pitch)))
        d2 = None
        for ar, at, er, et, eri, eti in self.segs:
            wr = r - ar
            wt = t - at
            u = np.clip(wr * eri + wt * eti, 0.0, 1.0)
            dr = wr - er * u
            dt = wt - et * u
            dd = dr * dr + dt * dt
            d2 = dd if d2 is None else np.minimum(d2, dd)
        dist = np.sqrt(d2)
        r_surf = np.interp(t, self.tk, self.rk).astype(np.float32)
        thread = np.where(r < r_surf, -dist, dist)
        thread = np.minimum(thread, r - self.r_min)  # solid core (keeps |grad| sane on the axis)
        # plain (unthreaded) part below y_thr
        plain = np.maximum(r - self.R, y - self.y_thr)
        shank = np.minimum(thread, plain)
        shank = np.maximum(np.maximum(shank, caps), tip)
        return np.minimum(head, shank)


# ======================================================================================
# gear
# ======================================================================================
def _draw_gear(d: _Draw) -> None:
    d.uniform("pitch_radius", 0.33, 0.37)
    d.uniform("tooth_height", 0.042, 0.05)  # x detail_scale
    d.uniform("tooth_spacing", 1.45, 1.8)  # arc pitch / tooth height
    d.uniform("half_thickness", 0.07, 0.095)
    d.uniform("hub_radius", 0.10, 0.13)
    d.uniform("hub_height", 0.025, 0.035)  # x detail_scale
    d.uniform("bore_radius", 0.04, 0.06)
    d.uniform("web_recess", 0.02, 0.028)  # x detail_scale
    d.integer("lightening_holes", 0, 6)
    d.uniform("rotation", 0.0, 2 * math.pi)


class _Gear:
    """Spur gear standing on its teeth, axis along z (its face looks at the camera).
    **Detail**: trapezoidal teeth (height ~0.045, count from the tooth spacing), a raised
    hub ring (~0.03), recessed web faces (~0.025) and a keyway notch in the bore. Coarse =
    a plain disc at the pitch radius with the bore and lightening holes."""

    def __init__(self, P: dict):
        s = _f(P["detail_scale"])
        self.Rp = _f(P["pitch_radius"])
        h = _f(P["tooth_height"]) * s
        self.R_root, self.R_tip = self.Rp - 0.5 * h, self.Rp + 0.5 * h
        arc = _f(P["tooth_spacing"]) * h
        self.n = max(8, int(round(2 * math.pi * self.Rp / arc)))
        arc = 2 * math.pi * self.Rp / self.n
        self.wb, self.wt = 0.30 * arc, 0.17 * arc
        ov = 0.01
        self.t_c = 0.5 * (self.R_root - ov + self.R_tip)
        self.t_h = 0.5 * (self.R_tip - self.R_root + ov)
        self.T = _f(P["half_thickness"])
        self.r_hub = _f(P["hub_radius"])
        self.hub_h = min(_f(P["hub_height"]) * s, 0.43 - self.T)
        self.r_bore = _f(P["bore_radius"])
        self.rec = min(_f(P["web_recess"]) * s, self.T - 0.035)
        self.r_in, self.r_out = self.r_hub + 0.025, self.R_root - 0.035
        self.kw, self.kd = 0.014 * s, 0.018 * s
        nl = int(P["lightening_holes"])
        # lightening holes (part of the coarse body) laid out with the unscaled tooth height
        r_out1 = self.Rp - 0.5 * _f(P["tooth_height"]) - 0.035
        ring_w = r_out1 - self.r_in
        self.r_l = 0.5 * (self.r_in + r_out1)
        self.rad_l = 0.5 * ring_w - 0.03
        if nl >= 3 and self.rad_l > 0.035:
            # keep the spokes between holes at least 0.05 wide
            max_n = int(math.pi / math.asin(min(1.0, (self.rad_l + 0.025) / self.r_l)))
            self.nl = min(nl, max_n)
        else:
            self.nl = 0
        self.rot = _f(P["rotation"])

    def __call__(self, p: ops.Vec3, fine: bool) -> np.ndarray:
        x, y, z = ops.rotate_z(p, self.rot)
        r = ops.length2(x, y)
        holes = r - self.r_bore
        if self.nl:
            su, tv = ops.polar_repeat(x, y, self.nl, phase=math.pi / self.nl)
            holes = np.minimum(holes, ops.circle2(su, tv, self.rad_l, center=(self.r_l, 0.0)))
        if not fine:
            disc = ops.extrude(r - self.Rp, z, self.T)
            return np.maximum(disc, -holes)
        su, tv = ops.polar_repeat(x, y, self.n)
        tooth = ops.trapezoid2(tv, su - self.t_c, self.wb, self.wt, self.t_h)
        body = ops.extrude(np.minimum(r - self.R_root, tooth), z, self.T)
        # recessed web (annulus, both faces)
        ann = np.abs(r - 0.5 * (self.r_in + self.r_out)) - 0.5 * (self.r_out - self.r_in)
        recess = np.maximum(ann, (self.T - self.rec) - np.abs(z))
        body = np.maximum(body, -recess)
        hub = ops.capped_cylinder((x, y, z), self.r_hub, self.T + self.hub_h, axis="z")
        body = np.minimum(body, hub)
        key = ops.box2(x, y, (self.kw, 0.5 * self.kd + 0.01), center=(0.0, self.r_bore + 0.5 * self.kd - 0.01))
        holes = np.minimum(holes, key)
        return np.maximum(body, -holes)


# ======================================================================================
# mug
# ======================================================================================
def _draw_mug(d: _Draw) -> None:
    d.uniform("radius", 0.2, 0.235)
    d.uniform("half_height", 0.22, 0.28)
    d.uniform("wall", 0.048, 0.06)
    d.uniform("cavity_depth", 0.5, 0.7)  # fraction of height
    d.uniform("rib_spacing", 1.7, 2.0)  # rib pitch / rib width
    d.uniform("rib_height", 0.034, 0.042)  # x detail_scale
    d.uniform("rib_half_width", 0.013, 0.017)  # x detail_scale
    d.uniform("handle_radius", 0.11, 0.135)
    d.uniform("handle_thickness", 0.032, 0.042)
    d.uniform("handle_height", -0.04, 0.02)


class _Mug:
    """Mug: rounded cylinder with a cavity, a torus handle on the +x side. **Detail**:
    vertical raised ribs (height ~0.038, width ~0.03, ~half the circumference) around the
    outside, and two round grooves (depth ~0.02) below the rim and above the base. Coarse =
    the plain mug with its cavity and handle."""

    def __init__(self, P: dict):
        s = _f(P["detail_scale"])
        self.R = _f(P["radius"])
        self.Hb = _f(P["half_height"])
        self.wall = _f(P["wall"])
        self.hr = min(_f(P["rib_height"]) * s, 0.07)
        self.wr = min(_f(P["rib_half_width"]) * s, 0.03)
        self.Rh = _f(P["handle_radius"])
        self.rh = _f(P["handle_thickness"])
        depth = _f(P["cavity_depth"]) * 2 * self.Hb
        self.cav_y0 = self.Hb - depth
        self.yh = _f(P["handle_height"])
        self.e = 0.55 * self.Rh
        max_n = int(2 * math.pi * self.R / (2 * self.wr + 0.018))
        n = int(round(2 * math.pi * self.R / (2 * self.wr * _f(P["rib_spacing"]))))
        self.n = max(8, min(n, max_n))
        self.rib_y0, self.rib_y1 = -self.Hb + 0.07, self.Hb - 0.06
        gdep = min(0.02 * s, self.wall - 0.03)
        self.g_rad, self.g_c = _u_groove(gdep, min(0.013 * s, 0.02))
        self.g_ys = (self.Hb - 0.035, -self.Hb + 0.045)
        # centre with the unscaled rib height so the coarse body does not move with detail_scale
        xmin = -(self.R + _f(P["rib_height"]))
        xmax = self.R + self.e + self.Rh + self.rh
        self.xo = -0.5 * (xmin + xmax)
        self.rr = 0.02

    def __call__(self, p: ops.Vec3, fine: bool) -> np.ndarray:
        x, y, z = p
        x = x - self.xo
        q = (x, y, z)
        body = ops.capped_cylinder(q, self.R - self.rr, self.Hb - self.rr) - self.rr
        if fine:
            su, tv = ops.polar_repeat(x, z, self.n, phase=math.pi / 2)
            yc = 0.5 * (self.rib_y0 + self.rib_y1)
            hy = 0.5 * (self.rib_y1 - self.rib_y0)
            rib = ops.round_box((su - self.R, y - yc, tv), (self.hr, hy, self.wr), 0.6 * self.wr)
            body = np.minimum(body, rib)
            dr = ops.length2(x, z) - (self.R + self.g_c)
            for yk in self.g_ys:
                body = np.maximum(body, -(ops.length2(y - yk, dr) - self.g_rad))
        handle = ops.torus(q, self.Rh, self.rh, center=(self.R + self.e, self.yh, 0.0), axis="z")
        body = np.minimum(body, handle)
        cav = ops.capped_cylinder(
            q, self.R - self.wall - 0.02, 0.5 * (self.Hb + 0.2 - self.cav_y0) - 0.02,
            center=(0.0, 0.5 * (self.Hb + 0.2 + self.cav_y0), 0.0),
        ) - 0.02
        return np.maximum(body, -cav)


# ======================================================================================
# studded brick
# ======================================================================================
def _draw_studded_brick(d: _Draw) -> None:
    d.integer("studs_x", 3, 5)
    d.integer("studs_z", 2, 3)
    d.uniform("pitch", 0.15, 0.2)
    d.uniform("body_height", 0.1, 0.17)
    d.uniform("stud_height", 0.045, 0.05)  # x detail_scale
    d.uniform("stud_radius_ratio", 0.3, 0.34)  # stud radius / pitch
    d.integer("hollow_studs", 0, 1)
    d.uniform("underside_depth", 0.03, 0.038)  # x detail_scale


class _StuddedBrick:
    """Toy construction brick: rounded box with a grid of cylindrical studs on top
    (optionally hollow) and a shallow recessed underside with hollow anti-stud tubes.
    **Detail**: the studs (height ~0.047, radius ~0.05, rounded top edge; hollow ones have
    a 0.03-deep socket) and the 0.035-deep underside recess. Coarse = the plain box."""

    def __init__(self, P: dict):
        s = _f(P["detail_scale"])
        nx, nz = int(P["studs_x"]), int(P["studs_z"])
        nz = min(nz, nx)
        pitch = _f(P["pitch"])
        pitch = min(max(pitch, 0.62 / nx), 0.84 / nx)
        self.nx, self.nz, self.P = nx, nz, pitch
        self.h = min(_f(P["stud_height"]) * s, 0.1)
        self.rs = min(max(_f(P["stud_radius_ratio"]) * pitch * min(1.0, s ** 0.5), 0.02), 0.4 * pitch)
        hb = _f(P["body_height"])
        total = hb + _f(P["stud_height"])  # unscaled: the coarse body ignores detail_scale
        self.y0 = -0.5 * total
        self.y_top = self.y0 + hb
        self.half = (0.5 * nx * pitch, 0.5 * hb, 0.5 * nz * pitch)
        self.hollow = bool(int(P["hollow_studs"]))
        self.r_in = 0.5 * self.rs
        self.sock = 0.65 * self.h
        # underside: shallow recess inside a 0.04 rim, with anti-stud tubes between studs
        self.u_depth = min(_f(P["underside_depth"]) * s, hb - 0.06)
        self.u_half = (self.half[0] - 0.04, self.half[2] - 0.04)
        self.tube_out, self.tube_in = 0.4 * pitch, 0.3 * pitch

    def __call__(self, p: ops.Vec3, fine: bool) -> np.ndarray:
        x, y, z = p
        body = ops.round_box(p, self.half, 0.012, center=(0.0, self.y0 + self.half[1], 0.0))
        if not fine:
            return body
        P = self.P
        lx = ops.repeat_limited(x + 0.5 * (self.nx - 1) * P, P, 0, self.nx - 1)
        lz = ops.repeat_limited(z + 0.5 * (self.nz - 1) * P, P, 0, self.nz - 1)
        rr = min(0.25 * self.h, 0.3 * self.rs)
        half_h = 0.5 * (self.h + 0.02)
        yc = self.y_top + 0.5 * self.h - 0.01
        stud = ops.capped_cylinder((lx, y - yc, lz), self.rs - rr, half_h - rr) - rr
        if self.hollow:
            sock = ops.capped_cylinder((lx, y - (self.y_top + self.h), lz), self.r_in, self.sock)
            stud = np.maximum(stud, -sock)
        # underside recess minus hollow tubes at the interstitial grid points
        ux = ops.repeat_limited(x + 0.5 * (self.nx - 2) * P, P, 0, self.nx - 2)
        uz = ops.repeat_limited(z + 0.5 * (self.nz - 2) * P, P, 0, self.nz - 2)
        ru = ops.length2(ux, uz)
        tube = np.abs(ru - 0.5 * (self.tube_out + self.tube_in)) - 0.5 * (self.tube_out - self.tube_in)
        rec2 = np.maximum(ops.box2(x, z, self.u_half), -tube)
        recess = np.maximum(rec2, np.abs(y - self.y0) - self.u_depth)
        body = np.maximum(body, -recess)
        return np.minimum(body, stud)


# ======================================================================================
# golf ball
# ======================================================================================
def _draw_golf_ball(d: _Draw) -> None:
    d.uniform("radius", 0.39, 0.43)
    d.uniform("dimple_diameter", 0.075, 0.09)  # x detail_scale
    d.uniform("dimple_depth", 0.028, 0.034)  # x detail_scale
    d.uniform("fill", 0.94, 0.98)
    d.uniform("azimuth", 0.0, 2 * math.pi)


class _GolfBall:
    """Golf ball. **Detail**: ~250-350 spherical-cap dimples (diameter ~0.08, depth ~0.03)
    on latitude rings, looked up in O(1) per point (two nearest rings, nearest dimple in
    each). Coarse = the plain sphere."""

    def __init__(self, P: dict):
        s = _f(P["detail_scale"])
        self.R = _f(P["radius"])
        fill = _f(P["fill"])
        dia = _f(P["dimple_diameter"]) * s
        dd = min(_f(P["dimple_depth"]) * s, 0.3 * self.R)
        delta = dia / (self.R * fill)
        K = max(4, int(round(math.pi / delta)))
        self.K, self.delta = K, math.pi / K
        th = np.arange(K + 1) * self.delta
        n = np.maximum(1, np.round(2 * math.pi * np.sin(th) / self.delta)).astype(np.int64)
        n[0] = n[-1] = 1
        az = _f(P["azimuth"])
        self.ring_th = th.astype(np.float32)
        self.ring_n = n.astype(np.float32)
        self.ring_step = (2 * math.pi / n).astype(np.float32)
        self.ring_off = (az + 0.5 * (np.arange(K + 1) % 2) * 2 * math.pi / n).astype(np.float32)
        self.ring_sin = np.sin(th).astype(np.float32)
        self.ring_cos = np.cos(th).astype(np.float32)
        # footprint radius ~ half the ring spacing * fill
        foot = 0.5 * fill * self.delta * self.R
        self.rd = (foot * foot + dd * dd) / (2 * dd)
        self.dist_c = self.R + self.rd - dd  # dimple-sphere centre distance from origin

    def __call__(self, p: ops.Vec3, fine: bool) -> np.ndarray:
        x, y, z = p
        rho = ops.length3(x, y, z)
        ball = rho - self.R
        if not fine:
            return ball
        th = np.arccos(np.clip(y / np.maximum(rho, 1e-9), -1.0, 1.0))
        ph = np.arctan2(z, x)
        k0 = np.clip(np.floor(th * (1.0 / self.delta)), 0, self.K - 1).astype(np.intp)
        dmin = None
        for k in (k0, k0 + 1):
            step = self.ring_step[k]
            off = self.ring_off[k]
            j = np.round((ph - off) / step)
            phj = off + j * step
            sj = self.ring_sin[k] * self.dist_c
            cx = sj * np.cos(phj)
            cz = sj * np.sin(phj)
            cy = self.ring_cos[k] * self.dist_c
            dk = ops.length3(x - cx, y - cy, z - cz) - self.rd
            dmin = dk if dmin is None else np.minimum(dmin, dk)
        return np.maximum(ball, -dmin)


# ======================================================================================
# heat sink
# ======================================================================================
def _draw_heat_sink(d: _Draw) -> None:
    d.uniform("width", 0.62, 0.8)
    d.uniform("depth", 0.4, 0.6)
    d.uniform("base_height", 0.12, 0.24)
    d.uniform("fin_height", 0.05, 0.065)  # x detail_scale
    d.uniform("fin_thickness", 0.032, 0.04)  # x detail_scale
    d.uniform("fin_gap", 0.036, 0.046)  # x detail_scale
    d.integer("pin_fins", 0, 1)


class _HeatSink:
    """Heat sink: a rectangular base block carrying parallel fins along z (the front, +z,
    shows the comb profile), or a grid of square pins. **Detail**: fins/pins (height ~0.055,
    thickness ~0.035, gaps ~0.04). Coarse = the solid envelope block (fins filled in)."""

    def __init__(self, P: dict):
        s = _f(P["detail_scale"])
        self.W, self.D = _f(P["width"]), _f(P["depth"])
        self.fh = min(_f(P["fin_height"]) * s, 0.12)
        self.ft = _f(P["fin_thickness"]) * s
        self.gap = _f(P["fin_gap"]) * s
        self.bh = _f(P["base_height"])
        pitch = self.ft + self.gap
        self.n = max(2, int(round((self.W - self.ft) / pitch)) + 1)
        if (self.n - 1) * pitch + self.ft < 0.62:
            self.n += 1
        while (self.n - 1) * pitch + self.ft > 0.84 and self.n > 2:
            self.n -= 1
        self.pitch = pitch
        self.x0 = -0.5 * (self.n - 1) * pitch
        self.W = (self.n - 1) * pitch + self.ft  # fins flush with the sides
        total = self.bh + self.fh
        self.y0 = -0.5 * total
        self.pins = bool(int(P["pin_fins"]))
        self.nz = max(2, int(round((self.D - self.ft) / pitch)) + 1)
        while (self.nz - 1) * pitch + self.ft > 0.84 and self.nz > 2:
            self.nz -= 1
        self.D = (self.nz - 1) * pitch + self.ft if self.pins else self.D
        self.z0 = -0.5 * (self.nz - 1) * pitch

    def __call__(self, p: ops.Vec3, fine: bool) -> np.ndarray:
        x, y, z = p
        if not fine:
            return ops.box(p, (0.5 * self.W, 0.5 * (self.bh + self.fh), 0.5 * self.D))
        base = ops.box(p, (0.5 * self.W, 0.5 * self.bh, 0.5 * self.D), center=(0.0, self.y0 + 0.5 * self.bh, 0.0))
        lx = ops.repeat_limited(x - self.x0, self.pitch, 0, self.n - 1)
        yc = self.y0 + self.bh + 0.5 * self.fh - 0.005
        if self.pins:
            lz = ops.repeat_limited(z - self.z0, self.pitch, 0, self.nz - 1)
            fin = ops.box((lx, y - yc, lz), (0.5 * self.ft, 0.5 * self.fh + 0.005, 0.5 * self.ft))
        else:
            fin = ops.box((lx, y - yc, z), (0.5 * self.ft, 0.5 * self.fh + 0.005, 0.5 * self.D))
        return np.minimum(base, fin)


# ======================================================================================
# barrel
# ======================================================================================
def _draw_barrel(d: _Draw) -> None:
    d.uniform("half_height", 0.36, 0.42)
    d.uniform("mid_radius", 0.27, 0.32)
    d.uniform("end_ratio", 0.78, 0.88)
    d.integer("stave_count", 14, 22)
    d.uniform("stave_groove_depth", 0.018, 0.024)  # x detail_scale
    d.uniform("stave_groove_half_width", 0.012, 0.015)  # x detail_scale
    d.uniform("hoop_height", 0.022, 0.03)  # x detail_scale
    d.uniform("hoop_half_width", 0.022, 0.03)  # x detail_scale
    d.uniform("hoop_position", 0.4, 0.55)  # fraction of half_height (inner hoops)
    d.uniform("head_recess", 0.028, 0.036)  # x detail_scale
    d.uniform("stave_phase", 0.0, 2 * math.pi)


class _Barrel:
    """Wooden barrel: bulging profile of revolution. **Detail**: four raised hoops (height
    ~0.025, width ~0.05), vertical grooves between staves (depth ~0.02), a recessed top
    head inside the chime (~0.03) and a bung hole on the front. Coarse = the smooth bulging
    body."""

    def __init__(self, P: dict):
        s = _f(P["detail_scale"])
        H = _f(P["half_height"])
        Rm = _f(P["mid_radius"])
        self.hh = min(_f(P["hoop_height"]) * s, 0.43 - Rm)
        Re = Rm * _f(P["end_ratio"])
        ys = np.linspace(-H, H, 17)
        rs = Re + (Rm - Re) * (1 - (ys / H) ** 2)
        self.body = _Profile(ys, rs)
        self.H = H
        self.hw = _f(P["hoop_half_width"]) * s
        fpos = _f(P["hoop_position"])
        pos = [H - 0.045 - self.hw, fpos * H]
        self.hoops = [(float(yk), float(self.body.radius(yk))) for yk in (pos + [-v for v in pos])]
        self.n = int(P["stave_count"])
        dd = _f(P["stave_groove_depth"]) * s
        w = _f(P["stave_groove_half_width"]) * s
        self.g_rad, self.g_c = _u_groove(dd, w)
        self.phase = _f(P["stave_phase"])
        self.rec = min(_f(P["head_recess"]) * s, 0.1)
        self.r_rec = Re - 0.045
        self.bung_r = 0.028 * min(s, 1.5) + 0.005
        self.bung_d = 0.02 * s

    def __call__(self, p: ops.Vec3, fine: bool) -> np.ndarray:
        x, y, z = p
        r = ops.length2(x, z)
        d = self.body(r, y)
        if not fine:
            return d
        sr, t = ops.polar_repeat(x, z, self.n, phase=self.phase)
        groove = ops.length2(t, self.body(sr, y) - self.g_c) - self.g_rad
        groove = np.maximum(groove, np.abs(y) - (self.H - 0.03))
        out = np.maximum(d, -groove)
        for yk, rk in self.hoops:
            hoop = ops.round_box2(r, y, (0.5 * (self.hh + 0.05), self.hw), 0.006, center=(rk + 0.5 * (self.hh - 0.05), yk))
            out = np.minimum(out, hoop)
        recess = ops.capped_cylinder(p, self.r_rec, self.rec, center=(0.0, self.H, 0.0))
        zb = float(self.body.radius(0.0))
        bung = ops.capped_cylinder(p, self.bung_r, self.bung_d, center=(0.0, 0.0, zb), axis="z")
        return np.maximum(out, -np.minimum(recess, bung))


# ======================================================================================
# crate
# ======================================================================================
def _draw_crate(d: _Draw) -> None:
    d.uniform("width", 0.6, 0.78)
    d.uniform("height", 0.42, 0.6)
    d.uniform("depth", 0.42, 0.6)
    d.uniform("plank_width", 0.09, 0.13)
    d.uniform("groove_depth", 0.022, 0.03)  # x detail_scale
    d.uniform("groove_width", 0.026, 0.034)  # x detail_scale
    d.uniform("batten_height", 0.022, 0.03)  # x detail_scale
    d.uniform("batten_width", 0.055, 0.07)
    d.integer("hand_holes", 0, 1)


class _Crate:
    """Wooden crate: a box whose sides are made of horizontal planks and whose lid planks
    run along x, framed by square battens along all 12 edges. **Detail**: plank grooves
    (depth ~0.025, width ~0.03), raised edge battens (~0.025) and optional hand-hole
    recesses on the x sides. Coarse = the plain box."""

    def __init__(self, P: dict):
        s = _f(P["detail_scale"])
        self.bt_h = min(_f(P["batten_height"]) * s, 0.06)
        self.bt_w = max(_f(P["batten_width"]), 2 * self.bt_h + 0.02)
        m = 0.43 - min(2.0 * _f(P["batten_height"]), 0.06)  # fits the battens up to detail_scale 2
        self.half = (min(0.5 * _f(P["width"]), m), min(0.5 * _f(P["height"]), m), min(0.5 * _f(P["depth"]), m))
        self.gd = min(_f(P["groove_depth"]) * s, 0.06)
        self.gw = _f(P["groove_width"]) * s
        pw = _f(P["plank_width"])
        hy = self.half[1]
        n = max(2, int(round(2 * hy / pw)))
        self.ys = [float(-hy + 2 * hy * k / n) for k in range(1, n)]
        hz = self.half[2]
        nz = max(2, int(round(2 * hz / pw)))
        self.zs = [float(-hz + 2 * hz * k / nz) for k in range(1, nz)]
        self.holes = bool(int(P["hand_holes"]))

    def __call__(self, p: ops.Vec3, fine: bool) -> np.ndarray:
        x, y, z = p
        hx, hy, hz = self.half
        d = ops.box(p, self.half)
        if not fine:
            return d
        shell = -(d + self.gd)  # >0 deeper than the groove depth: outside the groove region
        hw = 0.5 * self.gw
        gy = None
        for yk in self.ys:
            g = np.abs(y - yk) - hw
            gy = g if gy is None else np.minimum(gy, g)
        gz = None
        for zk in self.zs:
            g = np.abs(z - zk) - hw
            gz = g if gz is None else np.minimum(gz, g)
        gz = np.maximum(gz, (hy - self.gd - 0.002) - y)  # lid planks only on top
        groove = np.maximum(np.minimum(gy, gz), shell)
        if self.holes:
            # stadium-shaped hand-hole recess on both x sides, on the upper plank
            yh = 0.5 * (self.ys[-1] + hy) - 0.01 if self.ys else 0.5 * hy
            seg = ops.length2(np.maximum(np.abs(z) - 0.07, 0.0), y - yh) - 0.025
            hole = np.maximum(seg, (hx - 0.035) - np.abs(x))
            groove = np.minimum(groove, hole)
        out = np.maximum(d, -groove)
        # edge battens: box frame (exact IQ sdBoxFrame) around the outside
        e = 0.5 * self.bt_w
        b = (hx + self.bt_h, hy + self.bt_h, hz + self.bt_h)
        px, py, pz = np.abs(x) - b[0], np.abs(y) - b[1], np.abs(z) - b[2]
        qx, qy, qz = np.abs(px + e) - e, np.abs(py + e) - e, np.abs(pz + e) - e

        def _bar(a, b_, c):
            return ops.length3(np.maximum(a, 0.0), np.maximum(b_, 0.0), np.maximum(c, 0.0)) + np.minimum(
                np.maximum(a, np.maximum(b_, c)), 0.0
            )

        frame = np.minimum(np.minimum(_bar(px, qy, qz), _bar(qx, py, qz)), _bar(qx, qy, pz))
        return np.minimum(out, frame)


# ======================================================================================
# wheel
# ======================================================================================
def _draw_wheel(d: _Draw) -> None:
    d.uniform("outer_radius", 0.37, 0.41)
    d.uniform("inner_radius", 0.22, 0.26)
    d.uniform("half_width", 0.11, 0.15)
    d.uniform("corner", 0.04, 0.06)
    d.integer("tread_count", 28, 40)
    d.uniform("tread_depth", 0.026, 0.032)  # x detail_scale
    d.uniform("tread_width", 0.024, 0.03)  # x detail_scale
    d.uniform("chevron", 0.0, 0.8)
    d.uniform("rim_half_width", 0.075, 0.095)
    d.uniform("hub_radius", 0.095, 0.115)
    d.uniform("dish_depth", 0.025, 0.032)  # x detail_scale
    d.integer("lug_count", 4, 6)
    d.integer("rim_windows", 0, 8)
    d.uniform("rotation", 0.0, 2 * math.pi)


class _Wheel:
    """Wheel standing on its tyre, axis along z (the hub faces the camera): a revolved
    rounded-rectangle tyre on a disc rim. **Detail**: tread (chevron lateral grooves and a
    circumferential groove, depth ~0.025), two raised sidewall ribs, the recessed rim dish
    and lug-nut holes. Coarse = the smooth tyre and a flat rim (with any rim windows)."""

    def __init__(self, P: dict):
        s = _f(P["detail_scale"])
        self.Ro = _f(P["outer_radius"])
        self.Ri = _f(P["inner_radius"])
        self.Wt = _f(P["half_width"])
        self.cr = _f(P["corner"])
        self.n = int(P["tread_count"])
        self.td = min(_f(P["tread_depth"]) * s, 0.06)
        self.tw = _f(P["tread_width"]) * s
        k = _f(P["chevron"])
        self.k = k
        self.kn = 1.0 / math.sqrt(1 + k * k)
        self.Wr = _f(P["rim_half_width"])
        self.r_hub = _f(P["hub_radius"])
        self.dish = min(_f(P["dish_depth"]) * s, self.Wr - 0.035)
        self.nlug = int(P["lug_count"])
        self.r_lug = 0.5 * (0.03 + self.r_hub) + 0.006
        self.lug_rad = min(0.016 * s, 0.018)
        self.nwin = int(P["rim_windows"]) if int(P["rim_windows"]) >= 4 else 0
        self.r_win = 0.5 * (self.r_hub + self.Ri)
        self.win_rad = 0.5 * (self.Ri - self.r_hub) - 0.035
        if self.nwin:
            max_n = int(math.pi / math.asin(min(1.0, (self.win_rad + 0.025) / self.r_win)))
            self.nwin = min(self.nwin, max_n) if self.win_rad > 0.02 else 0
        self.rib_h = min(0.026 * s, 0.05)
        self.rib_w = 0.012 * s + 0.004
        self.rib_r = [self.Ri + 0.42 * (self.Ro - self.Ri), self.Ri + 0.62 * (self.Ro - self.Ri)]
        self.rot = _f(P["rotation"])

    def __call__(self, p: ops.Vec3, fine: bool) -> np.ndarray:
        x, y, z = ops.rotate_z(p, self.rot)
        rho = ops.length2(x, y)
        az = np.abs(z)
        hr = 0.5 * (self.Ro - self.Ri)
        tyre = ops.round_box2(rho, z, (hr, self.Wt), self.cr, center=(self.Ri + hr, 0.0))
        rim = ops.extrude(rho - (self.Ri + 0.02), z, self.Wr)
        holes = rho - 0.03
        if self.nwin:
            su, tv = ops.polar_repeat(x, y, self.nwin, phase=math.pi / self.nwin)
            holes = np.minimum(holes, ops.circle2(su, tv, self.win_rad, center=(self.r_win, 0.0)))
        if not fine:
            return np.maximum(np.minimum(tyre, rim), -holes)
        # tread: chevron lateral grooves + centre circumferential groove, only near the crown
        # chevron: twist the angular domain by k*|z|/R_out before folding into sectors, so
        # every groove stays whole; near the crown |grad t| ~ sqrt(1+k^2), hence the kn factor
        su, tv = ops.polar_repeat(x, y, self.n, phase=(-self.k / self.Ro) * az)
        lat = self.kn * np.abs(tv) - 0.5 * self.tw
        lat = np.maximum(lat, az - (self.Wt - 0.6 * self.cr))
        circ = az - 0.5 * self.tw
        crown = (self.Ro - self.td) - rho
        groove = np.maximum(np.minimum(lat, circ), crown)
        tyre = np.maximum(tyre, -groove)
        # sidewall ribs
        for rk in self.rib_r:
            rib = ops.round_box2(rho, az, (self.rib_w, 0.5 * self.rib_h + 0.01), 0.4 * self.rib_w,
                                 center=(rk, self.Wt + 0.5 * self.rib_h - 0.01))
            tyre = np.minimum(tyre, rib)
        # rim dish (both faces) and hub
        dish = np.maximum(rho - (self.Ri - 0.03), (self.Wr - self.dish) - az)
        rim = np.maximum(rim, -dish)
        hub = ops.extrude(rho - self.r_hub, z, self.Wr)
        rim = np.minimum(rim, hub)
        su, tv = ops.polar_repeat(x, y, self.nlug)
        lugs = ops.circle2(su, tv, self.lug_rad, center=(self.r_lug, 0.0))
        lugs = np.maximum(lugs, (self.Wr - 0.03) - az)
        holes = np.minimum(holes, lugs)
        return np.maximum(np.minimum(tyre, rim), -holes)


# ======================================================================================
# registry
# ======================================================================================
_FAMILY_TABLE: dict[str, tuple[Callable[[_Draw], None], Callable[[dict], Callable]]] = {
    "vase": (_draw_vase, _Vase),
    "bolt": (_draw_bolt, _Bolt),
    "gear": (_draw_gear, _Gear),
    "mug": (_draw_mug, _Mug),
    "studded_brick": (_draw_studded_brick, _StuddedBrick),
    "golf_ball": (_draw_golf_ball, _GolfBall),
    "heat_sink": (_draw_heat_sink, _HeatSink),
    "barrel": (_draw_barrel, _Barrel),
    "crate": (_draw_crate, _Crate),
    "wheel": (_draw_wheel, _Wheel),
}
assert tuple(_FAMILY_TABLE) == FAMILIES
