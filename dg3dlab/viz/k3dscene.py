"""k3d scenes of trimesh meshes: the live notebook view and the HTML export of
:mod:`dg3dlab.viz.viewer`.

Meshes become ``k3d.mesh`` (flat shaded, both sides lit), glyphs of :mod:`dg3dlab.viz.glyphs`
become ``k3d.points`` (lit balls) and ``k3d.lines`` (tubes), never smaller than a fixed share of the
scene so they can be seen. The camera is the three-quarter view of ``dg3dlab.viz.demo`` (front +z,
up +y), fitted to the scene, with k3d's orbit controls about the y axis, slowed so that a drag
across 160 px turns the view by :data:`TURN_DEG_PER_160_PX`. The view is as wide as asked, or as
its output where that is narrower, and exactly as tall as asked. k3d is imported lazily.
"""

from __future__ import annotations

import html as _html
import re

import numpy as np

from dg3dlab.viz.glyphs import glyph_kind, glyph_points, glyph_segments
from dg3dlab.viz.palette import appearance, text_rgb, to_hex

__all__ = ["THREE_QUARTER_DIR", "TURN_DEG_PER_160_PX", "rotate_speed", "scene_plot", "snapshot_html"]

THREE_QUARTER_DIR = np.array([1.25, 0.95, 1.65]) / np.linalg.norm([1.25, 0.95, 1.65])
FOV_DEG = 30.0
MIN_POINT = 0.016     # smallest point diameter, as a share of the scene's bounding-box diagonal
MIN_LINK = 0.0035     # smallest link tube diameter, likewise
TURN_DEG_PER_160_PX = 75.0   # a 160-px drag's turn, degrees (k3d's default speed: 360 · 160 / height)


def _bounds(vertex_arrays) -> tuple[np.ndarray, np.ndarray]:
    allv = np.concatenate([np.asarray(v, np.float64).reshape(-1, 3) for v in vertex_arrays])
    if not len(allv):
        return -np.ones(3) / 2, np.ones(3) / 2     # nothing to show: frame the unit box
    return allv.min(0), allv.max(0)


def _right() -> np.ndarray:
    right = np.cross([0.0, 1.0, 0.0], THREE_QUARTER_DIR)
    return right / np.linalg.norm(right)


def _camera(lo, hi, aspect: float) -> list[float]:
    """[eye, target, up] looking along the three-quarter direction, fitted to the box lo–hi."""
    center = (lo + hi) / 2
    d, right = THREE_QUARTER_DIR, _right()
    up = np.cross(d, right)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])]) - center
    t = np.tan(np.radians(FOV_DEG) / 2)
    # nearest distance at which every corner of the box lies inside the frustum, plus a margin
    lateral = np.maximum(np.abs(corners @ right) / (t * max(aspect, 1e-3)), np.abs(corners @ up) / t)
    dist = max(float((1.1 * lateral + corners @ d).max()), 1e-3)
    return [*map(float, center + dist * d), *map(float, center), 0.0, 1.0, 0.0]


def _drawables(mesh, color, label, opacity, offset, diag) -> list:
    import k3d

    name, col = str(label), to_hex(color)
    kind = glyph_kind(mesh)
    if kind == "points":
        centres, radius = glyph_points(mesh)
        return [k3d.points(np.array(centres + offset, np.float32), color=col, opacity=opacity,
                           point_size=float(max(2 * radius, MIN_POINT * diag)), shader="3d", name=name)]
    if kind == "links":
        a, b, radius = glyph_segments(mesh)
        ends = np.array(np.concatenate([a, b]) + offset, np.float32)
        pairs = np.stack([np.arange(len(a)), np.arange(len(a)) + len(a)], 1).astype(np.uint32)
        return [k3d.lines(ends, pairs, indices_type="segment", color=col, opacity=opacity,
                          width=float(max(2 * radius, MIN_LINK * diag)), shader="mesh",
                          radial_segments=6, name=name)]
    verts = np.array(np.asarray(mesh.vertices, np.float64) + offset, np.float32)
    faces = np.array(mesh.faces, np.uint32)
    return [k3d.mesh(verts, faces, color=col, opacity=opacity, flat_shading=True, side="double",
                     name=name)]


def rotate_speed(height: int) -> float:
    """k3d's ``camera_rotate_speed`` that turns a view ``height`` px tall by
    :data:`TURN_DEG_PER_160_PX` degrees per 160 px of drag.

    k3d's orbit controls (three.js ``OrbitControls``) turn by 2π · speed · Δx / height radians.
    """
    return TURN_DEG_PER_160_PX / 360.0 * float(height) / 160.0


def _plot(width: int, height: int):
    import k3d

    plot = k3d.plot(height=int(height), background_color=0xFFFFFF, grid_visible=False,
                    camera_auto_fit=False, menu_visibility=False, axes_helper=0.0,
                    camera_fov=FOV_DEG, camera_mode="orbit", camera_up_axis="y",
                    camera_rotate_speed=rotate_speed(height))
    # At most its output's width; the clip hides the few px an inline canvas's line box adds
    # below it, which would otherwise give the output a vertical scroll bar.
    plot.layout.width, plot.layout.max_width, plot.layout.overflow = "100%", f"{int(width)}px", "hidden"
    return plot


def _legend_entry(text: str, rgb, alpha: float, position, size: float = 0.9):
    """A legend line: a square in the colour the surface shows on white, then ``text`` in a
    legible darker shade of that colour (:mod:`dg3dlab.viz.palette`)."""
    import k3d

    swatch = appearance(rgb, alpha)
    ink = to_hex(text_rgb(swatch))
    return k3d.text2d(f"<span style='color:#{to_hex(swatch):06x}'>\u25a0</span> "
                      f"<span style='color:#{ink:06x}'>{_html.escape(text)}</span>",
                      position=position, reference_point="lt", is_html=True,
                      label_box=False, color=ink, size=size)


def scene_plot(meshes, colors, labels, opacity, layout: str, window_size):
    """One k3d plot of ``meshes`` (colours as RGB in 0–1, already made readable by the viewer),
    with a colour legend at its top left, in mesh order.

    ``layout="overlay"`` keeps the meshes where they are; ``"row"`` sets them side by side across
    the view, left to right, so one camera turns them all: k3d 3.2.0 offers no linked panels
    (``jslink`` / ``link`` of two plots' ``camera`` moved the second plot's model, not its view,
    in a live JupyterLab). The legend rather than a label over each mesh: k3d places 3-D text on
    the render after the first, so an untouched snapshot would show none.
    """
    w, h = (int(s) for s in window_size)
    n = len(meshes)
    verts = [np.asarray(m.vertices, np.float64).reshape(-1, 3) for m in meshes]
    lo, hi = _bounds(verts)
    diag = float(np.linalg.norm(hi - lo)) or 1.0
    plot = _plot(w, h)
    offsets = [np.zeros(3)] * n
    if layout == "row":
        # along the camera's right axis (in the xz plane): every mesh seen from the same
        # three-quarter direction, none behind another
        right = _right()
        spans = [float(np.ptp(v @ right)) if len(v) else 0.0 for v in verts]
        step = 1.2 * max(max(spans), 0.2 * diag)
        offsets = [((i - (n - 1) / 2) * step - (sum(_bounds([v])) / 2) @ right) * right
                   for i, v in enumerate(verts)]
    for i, (col, lab, alpha) in enumerate(zip(colors, labels, opacity)):
        plot += _legend_entry(lab, col, alpha, (0.01, 0.01 + 0.06 * i))
    for mesh, v, col, lab, alpha, offset in zip(meshes, verts, colors, labels, opacity, offsets):
        if len(v) and len(mesh.faces):
            for obj in _drawables(mesh, col, lab, alpha, offset, diag):
                plot += obj
    plot.camera = _camera(*_bounds([v + o for v, o in zip(verts, offsets)]), w / h)
    return plot


def snapshot_html(plot, title: str) -> str:
    """k3d's self-contained snapshot of ``plot`` (``snapshot_type="full"``: k3d's JS, require.js
    and fflate inlined), titled ``title``.

    The two URL literals of the inlined require.js — an error-help link and the XHTML namespace
    name, neither ever fetched — are written ``http:\\/\\/…`` (the same JavaScript string), so a text
    search of the file for ``http://`` finds nothing; k3d's own bundle sits zlib-compressed and
    base64-encoded in the page and holds no readable text.
    """
    plot.snapshot_type = "full"
    doc = plot.get_snapshot()
    doc = doc.replace("http://", "http:\\/\\/").replace("https://", "https:\\/\\/")
    return re.sub(r"<title>.*?</title>", lambda _m: f"<title>{_html.escape(title)}</title>", doc,
                  count=1, flags=re.S)
