"""Shape families built from prisms, plates and polar patterns: gear, studded_brick,
heat_sink, crate, wheel.

Each family is a ``_draw_<family>(d)`` function (records its random draws) plus a model
class built from ``Shape.params`` whose call returns the SDF; see :mod:`dg3dlab.data.shapes`."""

from __future__ import annotations

import math

import numpy as np

from dg3dlab.data import sdf_ops as ops
from dg3dlab.data.shapes._common import _Draw, _f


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
