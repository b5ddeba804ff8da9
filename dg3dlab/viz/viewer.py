"""3-D views of trimesh meshes in notebooks that work offline, plus self-contained HTML scenes.

Backend decision (pyvista 0.49.3 / VTK 9.7.2, read from the installed source)
------------------------------------------------------------------------------
``static``
    pyvista's own ``pyvista.jupyter.notebook.show_static_image``: an off-screen render (EGL via
    :func:`dg3dlab.viz.headless.configure_headless`) shown as a PNG. Needs nothing else, works
    headless, survives nbconvert/nbmake. Chosen whenever there is no live frontend.
``html``, ``trame``, ``client``, ``server``
    Since pyvista 0.49 these are **not part of pyvista**: ``pyvista/jupyter/notebook.py`` says they
    "are provided by the optional ``trame_pyvista`` package, which registers them via the
    ``pyvista.jupyter_backends`` entry-point group"; without it ``handle_plotter`` warns and falls
    back to ``static``. ``Plotter.export_html`` is deprecated and proxies to
    ``plotter.trame.export_html`` (ImportError without trame-pyvista). In this project's venv the
    entry-point group is empty and ``trame``, ``trame_pyvista``, ``trame_vtk`` are not importable
    (``pyvista[jupyter]`` is not installed). ``trame``/``client`` also fetch VTK wasm at run time
    (docs/design.md §6), so they are never picked. ``html`` (scene kept in widget state) is picked only
    when trame-pyvista has registered it (:func:`pyvista_html_available`).
``webgl``
    Ours, and what a live notebook gets here: the scene of :func:`scene_html` — mesh data inlined
    as JSON and a small vanilla WebGL 1 viewer (drag to rotate, shift/right-drag to pan, wheel to
    zoom, double-click to reset) — shown in an ``<iframe srcdoc=...>``. No CDN, no network, no
    Jupyter extension, no kernel round-trip; the scene lives in the output itself.

:func:`pick_backend` returns ``static`` when ``DG3DLAB_SMOKE=1`` or ``DG3DLAB_STATIC=1``, under
pytest/nbmake, outside an IPython kernel, or in a kernel that no Jupyter server started (nbclient,
nbconvert ``--execute``, papermill: no ``JPY_SESSION_NAME``) unless ``DG3DLAB_VIEWER``
(``static``/``webgl``/``html``) says otherwise — set ``DG3DLAB_VIEWER=webgl`` where another frontend
(e.g. VS Code) starts the kernel. In a kernel a Jupyter server started: ``html`` when available,
else ``webgl``. The iframe needs trusted output (true for cells run since the notebook was
opened); a reopened, untrusted notebook shows nothing there until re-run.

pyvista / VTK are imported lazily (inside :func:`show`), never at module import.
"""

from __future__ import annotations

import html as _html
import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from dg3dlab.core.atomic import atomic_path

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

__all__ = ["BACKENDS", "LAYOUTS", "pick_backend", "pyvista_html_available", "show", "scene_html",
           "export_html"]

BACKENDS = ("static", "webgl", "html")
LAYOUTS = ("row", "overlay")
PALETTE = ("lightgrey", "tomato", "steelblue", "goldenrod", "seagreen", "orchid")
# The three-quarter view of dg3dlab.viz.demo (front +z, up +y), as a pyvista camera position.
THREE_QUARTER = [(1.25, 0.95, 1.65), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0)]


# ------------------------------------------------------------------------------ backend

def _flag(name: str) -> bool:
    return os.environ.get(name, "").strip() == "1"


def _in_ipykernel() -> bool:
    try:
        from IPython import get_ipython
    except ImportError:  # pragma: no cover
        return False
    shell = get_ipython()
    return shell is not None and getattr(shell, "kernel", None) is not None


def pyvista_html_available() -> bool:
    """True if some package registered pyvista's ``html`` Jupyter backend (trame-pyvista does).

    Reads the ``pyvista.jupyter_backends`` entry points without importing pyvista.
    """
    from importlib.metadata import entry_points

    try:
        eps = entry_points(group="pyvista.jupyter_backends")
    except Exception:  # pragma: no cover - broken metadata
        return False
    return any(ep.name.lower() == "html" for ep in eps)


def pick_backend() -> str:
    """``"static"`` when headless, else an interactive backend that works offline (module doc)."""
    if _flag("DG3DLAB_SMOKE") or _flag("DG3DLAB_STATIC"):
        return "static"
    if os.environ.get("PYTEST_CURRENT_TEST") or not _in_ipykernel():
        return "static"      # pytest / nbmake, a script, a plain IPython terminal
    forced = os.environ.get("DG3DLAB_VIEWER", "").strip().lower()
    if forced:
        if forced not in BACKENDS:
            raise ValueError(f"DG3DLAB_VIEWER={forced!r}: choose one of {', '.join(BACKENDS)}")
        return forced
    if not os.environ.get("JPY_SESSION_NAME"):
        return "static"      # a kernel no Jupyter server started: nbclient / nbconvert / papermill
    return "html" if pyvista_html_available() else "webgl"


# ------------------------------------------------------------------------------ arguments

def _as_list(meshes) -> list:
    import trimesh

    if isinstance(meshes, trimesh.Trimesh):
        return [meshes]
    meshes = list(meshes)
    if not meshes:
        raise ValueError("no meshes to show")
    for m in meshes:
        if not isinstance(m, trimesh.Trimesh):
            raise TypeError(f"expected trimesh.Trimesh, got {type(m).__name__}")
    return meshes


def _per_mesh(value, n: int, default, what: str) -> list:
    if value is None:
        return [default(i) for i in range(n)]
    if isinstance(value, str) or np.isscalar(value) or (
            isinstance(value, (tuple, list)) and len(value) in (3, 4)
            and all(np.isscalar(v) and not isinstance(v, str) for v in value) and what == "colours"):
        return [value] * n
    value = list(value)
    if len(value) != n:
        raise ValueError(f"{len(value)} {what} for {n} meshes")
    return value


def _arguments(meshes, colors, labels, layout, opacity):
    meshes = _as_list(meshes)
    n = len(meshes)
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, not {layout!r}")
    colors = _per_mesh(colors, n, lambda i: PALETTE[i % len(PALETTE)], "colours")
    labels = [str(s) for s in _per_mesh(labels, n, lambda i: f"mesh {i}", "labels")]
    default_opacity = (lambda i: 1.0) if layout == "row" else (lambda i: 1.0 if i == 0 else 0.5)
    opacity = [float(o) for o in _per_mesh(opacity, n, default_opacity, "opacities")]
    return meshes, colors, labels, opacity


# ------------------------------------------------------------------------------ pyvista

def _build_plotter(meshes, colors, labels, opacity, layout, window_size, show_edges):
    import pyvista

    from dg3dlab.viz.headless import to_pyvista

    n = len(meshes)
    shape = (1, n) if layout == "row" else (1, 1)
    plotter = pyvista.Plotter(shape=shape, window_size=tuple(int(s) for s in window_size),
                              border=False)
    for i, (mesh, color, label, alpha) in enumerate(zip(meshes, colors, labels, opacity)):
        if layout == "row":
            plotter.subplot(0, i)
            plotter.add_text(label, position="upper_edge", font_size=9, color="black")
        plotter.set_background("white")
        plotter.add_mesh(to_pyvista(mesh), color=color, opacity=alpha, smooth_shading=False,
                         show_edges=show_edges, label=label)
    if layout == "row":
        plotter.subplot(0, 0)
        plotter.camera_position = THREE_QUARTER
        plotter.link_views()
    else:
        plotter.camera_position = THREE_QUARTER
        plotter.add_legend(bcolor=(0.3, 0.3, 0.3), face="rectangle", size=(0.3, 0.1 * n), loc="upper left")
    plotter.reset_camera()
    return plotter


def show(meshes: "Sequence[trimesh.Trimesh] | trimesh.Trimesh", colors=None, labels=None,
         backend: str | None = None, window_size: tuple[int, int] = (600, 400),
         layout: str = "row", opacity=None, show_edges: bool = False):
    """Display one or several meshes and return the pyvista ``Plotter`` holding the scene.

    layout:  ``"row"`` — one panel per mesh, cameras linked; ``"overlay"`` — all in one panel
             (later meshes half transparent by default) with a legend.
    colors, labels, opacity: None, one value for all, or one per mesh (any pyvista / CSS colour).
    backend: ``"static"`` (a PNG), ``"webgl"`` (our offline viewer) or ``"html"`` (pyvista's, needs
             trame-pyvista); None → :func:`pick_backend`.
    window_size: the whole picture (width, height) in pixels.

    :func:`dg3dlab.viz.headless.configure_headless` runs first. As with pyvista in Jupyter, the
    plotter is left open: its ``last_image`` is the static picture; call ``.close()`` when done.
    Outside a notebook nothing is displayed; the static image is still rendered.
    """
    meshes, colors, labels, opacity = _arguments(meshes, colors, labels, layout, opacity)
    backend = (backend or pick_backend()).lower()
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, not {backend!r}")
    if backend == "html" and not pyvista_html_available():
        raise ImportError("pyvista's 'html' backend needs trame-pyvista (pip install 'pyvista[jupyter]'); "
                          "use backend='webgl' for the offline viewer")
    from dg3dlab.viz.headless import configure_headless

    configure_headless()
    plotter = _build_plotter(meshes, colors, labels, opacity, layout, window_size, show_edges)
    if backend == "webgl":
        if _in_ipykernel():
            from IPython.display import HTML, display

            doc = scene_html(meshes, colors, labels, layout=layout, opacity=opacity)
            w, h = (int(s) for s in window_size)
            # Inside a <div>: IPython warns ("Consider using IPython.display.IFrame") on HTML that
            # starts with <iframe>, and IFrame takes a URL, not an inline document.
            display(HTML(f'<div><iframe srcdoc="{_html.escape(doc, quote=True)}" width="{w}" '
                         f'height="{h}" style="border:1px solid #ddd"></iframe></div>'))
        return plotter
    if plotter.notebook:
        plotter.show(jupyter_backend=backend, auto_close=False)
    else:
        plotter.show(auto_close=False)
    if plotter.last_image is None:
        plotter.last_image = plotter.screenshot(None, return_img=True)
    return plotter


# ------------------------------------------------------------------------------ HTML scene

def _rgb(color) -> list[float]:
    from matplotlib.colors import to_rgb

    if isinstance(color, (tuple, list, np.ndarray)) and max(color[:3]) > 1:
        color = [c / 255.0 for c in color[:3]]
    return [round(float(c), 4) for c in to_rgb(color if isinstance(color, str) else tuple(color[:3]))]


def _scene(meshes, colors, labels, opacity, layout, decimals) -> dict:
    allv = np.concatenate([np.asarray(m.vertices, np.float64) for m in meshes])
    lo, hi = allv.min(0), allv.max(0)
    items = []
    for m, c, lab, a in zip(meshes, colors, labels, opacity):
        v = np.round(np.asarray(m.vertices, np.float64), decimals)
        items.append({"label": lab, "color": _rgb(c), "opacity": a,
                      "vertices": [float(x) for x in v.ravel()],
                      "faces": [int(i) for i in np.asarray(m.faces, np.int64).ravel()]})
    return {"layout": layout, "center": [float(x) for x in (lo + hi) / 2],
            "radius": float(np.linalg.norm(hi - lo) / 2) or 1.0, "meshes": items}


def scene_html(meshes, colors=None, labels=None, layout: str = "row", opacity=None,
               title: str = "dg3dlab viewer", decimals: int = 5) -> str:
    """A complete, self-contained HTML document showing ``meshes`` with a vanilla WebGL viewer.

    The mesh data sits in a ``<script type="application/json" id="dg3d-scene">`` block (vertex
    coordinates rounded to ``decimals``); nothing is fetched when the page is opened.
    """
    meshes, colors, labels, opacity = _arguments(meshes, colors, labels, layout, opacity)
    scene = _scene(meshes, colors, labels, opacity, layout, decimals)
    data = json.dumps(scene, separators=(",", ":")).replace("</", "<\\/")
    return (_TEMPLATE.replace("%%TITLE%%", _html.escape(title))
            .replace("%%DATA%%", data).replace("%%SCRIPT%%", _VIEWER_JS))


def export_html(meshes, path, colors=None, labels=None, layout: str = "row", opacity=None,
                title: str = "dg3dlab viewer", decimals: int = 5) -> Path:
    """Write :func:`scene_html` to ``path`` atomically; returns the path.

    Our own viewer, not ``Plotter.export_html``: that one needs trame-pyvista (not installed) in
    pyvista 0.49. The file references no remote URL; open it in any browser with WebGL.
    """
    doc = scene_html(meshes, colors, labels, layout=layout, opacity=opacity, title=title,
                     decimals=decimals)
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(doc, encoding="utf-8")
    return path


_TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>%%TITLE%%</title>
<style>
html,body{margin:0;height:100%;background:#fff;font:13px sans-serif;overflow:hidden}
canvas{display:block;width:100%;height:100%;cursor:grab;touch-action:none}
.lbl{position:absolute;top:6px;transform:translateX(-50%);color:#222;white-space:nowrap}
#help{position:absolute;bottom:4px;left:8px;color:#888;font-size:11px}
#err{position:absolute;top:40%;width:100%;text-align:center;color:#a00}
</style></head>
<body><canvas id="view"></canvas><div id="labels"></div>
<div id="help">drag: rotate &middot; shift/right-drag: pan &middot; wheel: zoom &middot; double-click: reset</div>
<noscript><div id="err">This viewer needs JavaScript and WebGL.</div></noscript>
<script type="application/json" id="dg3d-scene">%%DATA%%</script>
<script>
%%SCRIPT%%
</script></body></html>
"""

# Vanilla WebGL 1: de-indexed triangles with flat face normals (no 16-bit index limit), a
# two-sided headlight, one viewport per mesh ("row", cameras shared) or one for all ("overlay":
# opaque meshes first, then the translucent ones without depth writes).
_VIEWER_JS = r"""(function () {
  "use strict";
  var scene = JSON.parse(document.getElementById("dg3d-scene").textContent);
  var canvas = document.getElementById("view");
  function fail(msg) {
    var d = document.createElement("div"); d.id = "err"; d.textContent = msg;
    document.body.appendChild(d);
  }
  var gl = canvas.getContext("webgl", {antialias: true}) ||
           canvas.getContext("experimental-webgl");
  if (!gl) { fail("WebGL is not available in this browser."); return; }

  var VS = "attribute vec3 p; attribute vec3 n; uniform mat4 mv; uniform mat4 pr;" +
           "varying vec3 vn; void main() { vn = (mv * vec4(n, 0.0)).xyz;" +
           " gl_Position = pr * mv * vec4(p, 1.0); }";
  var FS = "precision mediump float; varying vec3 vn; uniform vec3 col; uniform float alpha;" +
           "void main() { float l = abs(normalize(vn).z);" +
           " gl_FragColor = vec4(col * (0.25 + 0.75 * l), alpha); }";
  function compile(type, src) {
    var s = gl.createShader(type); gl.shaderSource(s, src); gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
    return s;
  }
  var prog = gl.createProgram();
  gl.attachShader(prog, compile(gl.VERTEX_SHADER, VS));
  gl.attachShader(prog, compile(gl.FRAGMENT_SHADER, FS));
  gl.linkProgram(prog);
  if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) { fail(gl.getProgramInfoLog(prog)); return; }
  gl.useProgram(prog);
  var loc = {p: gl.getAttribLocation(prog, "p"), n: gl.getAttribLocation(prog, "n"),
             mv: gl.getUniformLocation(prog, "mv"), pr: gl.getUniformLocation(prog, "pr"),
             col: gl.getUniformLocation(prog, "col"), alpha: gl.getUniformLocation(prog, "alpha")};

  var c = scene.center, R = scene.radius;
  var objects = scene.meshes.map(function (m) {
    var v = m.vertices, f = m.faces, nf = f.length / 3;
    var pos = new Float32Array(nf * 9), nor = new Float32Array(nf * 9);
    for (var t = 0; t < nf; t++) {
      var a = 3 * f[3 * t], b = 3 * f[3 * t + 1], d = 3 * f[3 * t + 2];
      var ux = v[b] - v[a], uy = v[b + 1] - v[a + 1], uz = v[b + 2] - v[a + 2];
      var wx = v[d] - v[a], wy = v[d + 1] - v[a + 1], wz = v[d + 2] - v[a + 2];
      var nx = uy * wz - uz * wy, ny = uz * wx - ux * wz, nz = ux * wy - uy * wx;
      var len = Math.sqrt(nx * nx + ny * ny + nz * nz) || 1;
      var idx = [a, b, d];
      for (var k = 0; k < 3; k++) {
        var o = 9 * t + 3 * k;
        pos[o] = v[idx[k]] - c[0]; pos[o + 1] = v[idx[k] + 1] - c[1]; pos[o + 2] = v[idx[k] + 2] - c[2];
        nor[o] = nx / len; nor[o + 1] = ny / len; nor[o + 2] = nz / len;
      }
    }
    function buffer(data) {
      var b = gl.createBuffer(); gl.bindBuffer(gl.ARRAY_BUFFER, b);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW); return b;
    }
    return {pos: buffer(pos), nor: buffer(nor), count: nf * 3, color: m.color,
            alpha: m.opacity, label: m.label};
  });

  var row = scene.layout === "row", panels = row ? objects.length : 1;
  var labels = document.getElementById("labels");
  (row ? objects : []).forEach(function (o, i) {
    var d = document.createElement("div"); d.className = "lbl"; d.textContent = o.label;
    d.style.left = (100 * (i + 0.5) / panels) + "%"; labels.appendChild(d);
  });
  if (!row) {
    var legend = document.createElement("div"); legend.className = "lbl"; legend.style.left = "50%";
    objects.forEach(function (o) {
      var s = document.createElement("span"); s.textContent = "\u25A0 " + o.label + "  ";
      s.style.color = "rgb(" + o.color.map(function (x) { return Math.round(255 * x); }) + ")";
      legend.appendChild(s);
    });
    labels.appendChild(legend);
  }

  // column-major 4x4 matrices
  function mul(a, b) {
    var r = new Float32Array(16);
    for (var i = 0; i < 4; i++) for (var j = 0; j < 4; j++) {
      var s = 0; for (var k = 0; k < 4; k++) s += a[k * 4 + j] * b[i * 4 + k]; r[i * 4 + j] = s;
    }
    return r;
  }
  function rotX(t) { var C = Math.cos(t), S = Math.sin(t);
    return new Float32Array([1, 0, 0, 0, 0, C, S, 0, 0, -S, C, 0, 0, 0, 0, 1]); }
  function rotY(t) { var C = Math.cos(t), S = Math.sin(t);
    return new Float32Array([C, 0, -S, 0, 0, 1, 0, 0, S, 0, C, 0, 0, 0, 0, 1]); }
  function trans(x, y, z) { return new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, x, y, z, 1]); }
  function persp(fovy, aspect, near, far) {
    var f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
    return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1,
                             0, 0, 2 * far * near * nf, 0]);
  }

  var HOME = {yaw: -0.6, pitch: 0.45, zoom: 1, px: 0, py: 0}, FOV = 0.61;
  var cam = Object.assign({dist: 3 * R}, HOME), pending = false;
  function draw() {
    pending = false;
    var dpr = window.devicePixelRatio || 1;
    var W = Math.max(1, Math.round(canvas.clientWidth * dpr)), H = Math.max(1, Math.round(canvas.clientHeight * dpr));
    if (canvas.width !== W || canvas.height !== H) { canvas.width = W; canvas.height = H; }
    gl.enable(gl.DEPTH_TEST); gl.enable(gl.SCISSOR_TEST);
    gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
    gl.clearColor(1, 1, 1, 1);
    var pw = Math.floor(W / panels), aspect = pw / H;
    // distance at which the bounding sphere fits the narrower side of a panel, times the zoom
    var half = Math.atan(Math.tan(FOV / 2) * Math.min(1, aspect));
    cam.dist = cam.zoom * 1.05 * R / Math.sin(half);
    var mv = mul(trans(cam.px, cam.py, -cam.dist), mul(rotX(cam.pitch), rotY(cam.yaw)));
    gl.uniformMatrix4fv(loc.mv, false, mv);
    gl.uniformMatrix4fv(loc.pr, false, persp(FOV, aspect, 0.01 * R, 100 * R));
    for (var i = 0; i < panels; i++) {
      gl.viewport(i * pw, 0, pw, H); gl.scissor(i * pw, 0, pw, H);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      var list = row ? [objects[i]] : objects.filter(function (o) { return o.alpha >= 1; })
                                        .concat(objects.filter(function (o) { return o.alpha < 1; }));
      list.forEach(function (o) {
        var clear = o.alpha < 1;
        if (clear) { gl.enable(gl.BLEND); gl.depthMask(false); } else { gl.disable(gl.BLEND); gl.depthMask(true); }
        gl.uniform3fv(loc.col, o.color); gl.uniform1f(loc.alpha, o.alpha);
        gl.bindBuffer(gl.ARRAY_BUFFER, o.pos); gl.enableVertexAttribArray(loc.p);
        gl.vertexAttribPointer(loc.p, 3, gl.FLOAT, false, 0, 0);
        gl.bindBuffer(gl.ARRAY_BUFFER, o.nor); gl.enableVertexAttribArray(loc.n);
        gl.vertexAttribPointer(loc.n, 3, gl.FLOAT, false, 0, 0);
        gl.drawArrays(gl.TRIANGLES, 0, o.count);
      });
      gl.depthMask(true);
    }
  }
  function redraw() { if (!pending) { pending = true; window.requestAnimationFrame(draw); } }

  var drag = null;
  canvas.addEventListener("pointerdown", function (e) {
    drag = {x: e.clientX, y: e.clientY, pan: e.shiftKey || e.button !== 0};
    if (canvas.setPointerCapture) canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointermove", function (e) {
    if (!drag) return;
    var dx = e.clientX - drag.x, dy = e.clientY - drag.y; drag.x = e.clientX; drag.y = e.clientY;
    if (drag.pan) { var s = 2 * cam.dist * Math.tan(FOV / 2) / (canvas.clientHeight || 1); cam.px += dx * s; cam.py -= dy * s; }
    else { cam.yaw += 0.01 * dx; cam.pitch = Math.max(-1.55, Math.min(1.55, cam.pitch + 0.01 * dy)); }
    redraw();
  });
  function stop() { drag = null; }
  canvas.addEventListener("pointerup", stop);
  canvas.addEventListener("pointercancel", stop);
  canvas.addEventListener("contextmenu", function (e) { e.preventDefault(); });
  canvas.addEventListener("wheel", function (e) {
    e.preventDefault(); cam.zoom *= Math.exp(0.001 * e.deltaY); redraw();
  }, {passive: false});
  canvas.addEventListener("dblclick", function () { cam = Object.assign({dist: cam.dist}, HOME); redraw(); });
  window.addEventListener("resize", redraw);
  redraw();
})();"""


# ------------------------------------------------------------------------------ widget output

def widget_output():
    """An ``ipywidgets.Output`` for a slider's plots: captures them in a live JupyterLab, and in a
    headless run (nbclient, nbmake, ``DG3DLAB_STATIC=1``) lets them through to the cell instead.

    Why: a headless client now and then never hears a widget-capturing cell finish (kernel idle,
    client waiting until its cell timeout; measured 120 s and "forever" on notebook 03). Nobody
    moves a slider there, so capturing buys nothing.
    """
    import ipywidgets as widgets

    class _PassThroughOutput(widgets.Output):
        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

        def clear_output(self, *args, **kwargs):
            pass

    return widgets.Output() if pick_backend() != "static" else _PassThroughOutput()
