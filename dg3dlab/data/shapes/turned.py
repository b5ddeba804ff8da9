"""Shape families that are bodies of revolution about y: vase, bolt, mug, barrel, golf_ball.

Each family is a ``_draw_<family>(d)`` function (records its random draws) plus a model
class built from ``Shape.params`` whose call returns the SDF; see :mod:`dg3dlab.data.shapes`."""

from __future__ import annotations

import math

import numpy as np

from dg3dlab.data import sdf_ops as ops
from dg3dlab.data.shapes._common import _SQRT_HALF, _Draw, _f, _Profile, _smooth_profile, _u_groove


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
