"""3-D views of trimesh meshes in notebooks that work offline, plus self-contained HTML scenes.

Backends
--------
``static``
    pyvista's own ``pyvista.jupyter.notebook.show_static_image``: an off-screen render (EGL via
    :func:`dg3dlab.viz.headless.configure_headless`) shown as a PNG. Needs nothing else, works
    headless, survives nbconvert/nbmake.
``k3d``
    What a live notebook gets: a k3d plot widget (:mod:`dg3dlab.viz.k3dscene`), an anywidget whose
    JavaScript travels in the wheel, so nothing is fetched. Drag to rotate (orbit about +y),
    right-drag to pan, wheel to zoom. ``layout="row"`` sets the meshes side by side in one plot,
    so one camera turns them all (k3d has no linked panels; see
    :func:`dg3dlab.viz.k3dscene.scene_plot`).
``html``
    pyvista's trame ``html`` backend, only when asked for (``DG3DLAB_VIEWER=html``) and only where
    trame-pyvista registered it (:func:`pyvista_html_available`); trame's other backends fetch
    VTK wasm at run time (docs/design.md §6) and are not offered.

:func:`pick_backend` returns ``static`` when ``DG3DLAB_STATIC=1``, under pytest/nbmake or outside
an IPython kernel; otherwise ``DG3DLAB_VIEWER`` (``static``/``k3d``/``html``) when set — e.g. where
another frontend (VS Code) starts the kernel, or for a live lab in smoke mode; otherwise
``static`` in smoke mode (``DG3DLAB_SMOKE=1``) or in a kernel that no Jupyter server started
(nbclient, nbconvert ``--execute``, papermill: no ``JPY_SESSION_NAME``), and ``k3d`` in a kernel a
Jupyter server started.

Colours are made readable on white (:mod:`dg3dlab.viz.palette`); glyph meshes of
:mod:`dg3dlab.viz.glyphs` are drawn as real points and lines a few pixels across. What the views
fetch (nothing) and how that was measured: docs/notebooks.md. pyvista / VTK / k3d are imported
lazily (inside the functions), never at module import.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

import numpy as np

from dg3dlab.core.atomic import atomic_path
from dg3dlab.viz.palette import PALETTE, appearance, readable, text_rgb, to_rgb

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

__all__ = ["BACKENDS", "LAYOUTS", "K3DView", "pick_backend", "pyvista_html_available", "show",
           "scene_html", "export_html", "widget_output"]

BACKENDS = ("static", "k3d", "html")
LAYOUTS = ("row", "overlay")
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


def _backend_name(name: str, what: str) -> str:
    name = name.strip().lower()
    if name not in BACKENDS:
        raise ValueError(f"{what}={name!r}: choose one of {', '.join(BACKENDS)}")
    return name


def pick_backend() -> str:
    """``"static"`` when headless, else ``"k3d"``, the interactive view that works offline
    (``DG3DLAB_VIEWER`` may choose; see the module doc)."""
    if _flag("DG3DLAB_STATIC"):
        return "static"
    if os.environ.get("PYTEST_CURRENT_TEST") or not _in_ipykernel():
        return "static"      # pytest / nbmake, a script, a plain IPython terminal
    forced = os.environ.get("DG3DLAB_VIEWER", "").strip()
    if forced:
        return _backend_name(forced, "DG3DLAB_VIEWER")
    if _flag("DG3DLAB_SMOKE") or not os.environ.get("JPY_SESSION_NAME"):
        return "static"      # smoke runs; a kernel no server started: nbclient / nbconvert / papermill
    return "k3d"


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
    opacity = _per_mesh(opacity, n, default_opacity, "opacities")
    shown = [readable(to_rgb(c), a) for c, a in zip(colors, opacity)]
    return meshes, [c for c, _ in shown], labels, [a for _, a in shown]


# ------------------------------------------------------------------------------ pyvista

def _add_to_plotter(plotter, mesh, color, label, alpha, show_edges, point_px, line_px):
    import pyvista

    from dg3dlab.viz.glyphs import glyph_kind, glyph_points, glyph_segments
    from dg3dlab.viz.headless import to_pyvista

    kind = glyph_kind(mesh)
    if kind == "points":
        centres, _ = glyph_points(mesh)
        plotter.add_points(centres, color=color, opacity=alpha, point_size=point_px,
                           render_points_as_spheres=True, label=label)
    elif kind == "links":
        a, b, _ = glyph_segments(mesh)
        segments = pyvista.line_segments_from_points(np.stack([a, b], 1).reshape(-1, 3))
        plotter.add_mesh(segments, color=color, opacity=alpha, line_width=line_px, label=label)
    else:
        plotter.add_mesh(to_pyvista(mesh), color=color, opacity=alpha, smooth_shading=False,
                         show_edges=show_edges, label=label)


def _build_plotter(meshes, colors, labels, opacity, layout, window_size, show_edges):
    import pyvista

    n = len(meshes)
    shape = (1, n) if layout == "row" else (1, 1)
    w, h = (int(s) for s in window_size)
    point_px, line_px = max(5.0, h / 60), max(1.5, h / 250)
    plotter = pyvista.Plotter(shape=shape, window_size=(w, h), border=False)
    for i, (mesh, color, label, alpha) in enumerate(zip(meshes, colors, labels, opacity)):
        if layout == "row":
            plotter.subplot(0, i)
            plotter.add_text(label, position="upper_edge", font_size=9, color="black")
        plotter.set_background("white")
        _add_to_plotter(plotter, mesh, color, label, alpha, show_edges, point_px, line_px)
    if layout == "row":
        plotter.subplot(0, 0)
        plotter.camera_position = THREE_QUARTER
        plotter.link_views()
    else:
        plotter.camera_position = THREE_QUARTER
        # each entry in the shade the surface shows on white: a grey veil is no black link
        entries = [[lab, text_rgb(appearance(c, a))] for lab, c, a in zip(labels, colors, opacity)]
        plotter.add_legend(entries, bcolor="white", border=True, face="rectangle", size=(0.3, 0.1 * n),
                           loc="upper left")
    plotter.reset_camera()
    return plotter


# ------------------------------------------------------------------------------ show

class K3DView:
    """What :func:`show` returns for the ``k3d`` backend: ``plot``, the displayed k3d plot."""

    last_image = None     # no server-side picture (the pyvista Plotter's attribute, for callers)

    def __init__(self, plot):
        self.plot = plot

    def close(self) -> None:
        """Does nothing: the view stays live in its output (as pyvista's widget backends do
        after ``Plotter.close()``). :meth:`dispose` removes it and frees its kernel memory."""

    def dispose(self) -> None:
        """Close the widgets (the displayed view goes blank; their mesh data leaves the kernel)."""
        if self.plot is not None:
            for obj in list(self.plot.objects):
                obj.close()
            self.plot.close()
            self.plot = None

    def __repr__(self) -> str:
        return f"K3DView({len(self.plot.objects) if self.plot is not None else 'disposed'} objects)"


def show(meshes: "Sequence[trimesh.Trimesh] | trimesh.Trimesh", colors=None, labels=None,
         backend: str | None = None, window_size: tuple[int, int] = (600, 400),
         layout: str = "row", opacity=None, show_edges: bool = False):
    """Display one or several meshes; returns the pyvista ``Plotter`` (``static``, ``html``) or a
    :class:`K3DView` (``k3d``). Both have ``.close()``.

    layout:  ``"row"`` — side by side: one panel per mesh with linked cameras (static), in one
             plot under one camera (k3d); ``"overlay"`` — all in one panel (later meshes half
             transparent by default). A legend names the meshes (row panels: a title each).
    colors, labels, opacity: None, one value for all, or one per mesh (any matplotlib colour name,
             hex, or RGB in 0–1 or 0–255), made readable on white (module doc).
    backend: ``"static"`` (a PNG), ``"k3d"`` (interactive, offline) or ``"html"`` (pyvista's,
             needs trame-pyvista); None → :func:`pick_backend`.
    window_size: the whole picture (width, height) in pixels; a k3d view is narrower where its
             output is (keep the width ≤ 800 to fit a notebook on a laptop screen).
    Meshes made by :mod:`dg3dlab.viz.glyphs` are drawn as points and lines.

    ``static``/``html``: :func:`dg3dlab.viz.headless.configure_headless` runs first and, as with
    pyvista in Jupyter, the plotter is left open: its ``last_image`` is the picture; call
    ``.close()`` when done. Outside a notebook nothing is displayed; the image is still rendered.
    """
    meshes, colors, labels, opacity = _arguments(meshes, colors, labels, layout, opacity)
    backend = _backend_name(backend or pick_backend(), "backend")
    if backend == "html" and not pyvista_html_available():
        raise ImportError("pyvista's 'html' backend needs trame-pyvista (pip install 'pyvista[jupyter]'); "
                          "use backend='k3d' for the offline viewer")
    if backend == "k3d":
        from dg3dlab.viz.k3dscene import scene_plot

        view = K3DView(scene_plot(meshes, colors, labels, opacity, layout, window_size))
        if _in_ipykernel():
            from IPython.display import display

            display(view.plot)
        return view
    from dg3dlab.viz.headless import configure_headless

    configure_headless()
    plotter = _build_plotter(meshes, colors, labels, opacity, layout, window_size, show_edges)
    if plotter.notebook:
        plotter.show(jupyter_backend=backend, auto_close=False)
    else:
        plotter.show(auto_close=False)
    if plotter.last_image is None:
        plotter.last_image = plotter.screenshot(None, return_img=True)
    return plotter


# ------------------------------------------------------------------------------ HTML scene

def scene_html(meshes, colors=None, labels=None, layout: str = "row", opacity=None,
               title: str = "dg3dlab viewer", decimals: int = 5,
               window_size: tuple[int, int] = (800, 500)) -> str:
    """A complete, self-contained HTML document (a k3d snapshot) showing ``meshes``.

    ``layout="row"`` sets the meshes side by side along x in one scene, each labelled above;
    ``"overlay"`` keeps them in place with a colour legend. Vertex coordinates are rounded to
    ``decimals``; ``window_size`` is the aspect the camera is fitted to (the page fills the
    window). Nothing is fetched when the page is opened (module doc).
    """
    import trimesh

    from dg3dlab.viz.k3dscene import scene_plot, snapshot_html

    meshes, colors, labels, opacity = _arguments(meshes, colors, labels, layout, opacity)
    meshes = [trimesh.Trimesh(np.round(np.asarray(m.vertices, np.float64), decimals), m.faces,
                              process=False, metadata=dict(m.metadata)) for m in meshes]
    plot = scene_plot(meshes, colors, labels, opacity, layout, window_size)
    try:
        return snapshot_html(plot, title)
    finally:
        for obj in list(plot.objects):
            obj.close()
        plot.close()


def export_html(meshes, path, colors=None, labels=None, layout: str = "row", opacity=None,
                title: str = "dg3dlab viewer", decimals: int = 5) -> Path:
    """Write :func:`scene_html` to ``path`` atomically; returns the path.

    A k3d snapshot (k3d's JavaScript and the scene inlined): open it in any browser with WebGL,
    offline. Not ``Plotter.export_html``: that one needs trame-pyvista in pyvista 0.49.
    """
    doc = scene_html(meshes, colors, labels, layout=layout, opacity=opacity, title=title,
                     decimals=decimals)
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(doc, encoding="utf-8")
    return path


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
