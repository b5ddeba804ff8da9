"""Headless VTK / pyvista: pick an off-screen OpenGL window that really exists, then screenshot.

On a machine without a display, VTK (>= 9.4 wheels) can render through EGL (Mesa llvmpipe on a
CPU-only box, or a GPU driver). Forcing ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow`` when
libEGL is absent makes Python segfault, so :func:`configure_headless` only does it after
:func:`egl_available` has actually loaded the library.

pyvista/VTK are imported lazily (inside the functions), so importing this module is cheap and
the core library never pulls VTK in.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
from pathlib import Path
from typing import TYPE_CHECKING, Sequence

if TYPE_CHECKING:  # pragma: no cover
    import trimesh

__all__ = ["egl_available", "configure_headless", "screenshot", "to_pyvista"]

_WINDOW_ENV = "VTK_DEFAULT_OPENGL_WINDOW"
_EGL_WINDOW = "vtkEGLRenderWindow"
_MODE: str | None = None

# Default colours for successive meshes (light grey first, then distinguishable tints).
_PALETTE = ["lightgrey", "tomato", "steelblue", "goldenrod", "seagreen", "orchid"]


@functools.lru_cache(maxsize=1)
def egl_available() -> bool:
    """True if a libEGL can really be loaded with ``ctypes`` (never assumed from the OS)."""
    names = ["libEGL.so.1"]
    found = ctypes.util.find_library("EGL")
    if found and found not in names:
        names.append(found)
    for name in names:
        try:
            ctypes.CDLL(name)
        except OSError:
            continue
        return True
    return False


def _has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def configure_headless() -> str:
    """Configure VTK/pyvista for off-screen rendering; idempotent. Returns the mode:

    * ``"display"`` — a DISPLAY / WAYLAND_DISPLAY exists; nothing is forced (pyvista still
      renders off-screen where asked);
    * ``"egl"`` — no display, libEGL loads: ``VTK_DEFAULT_OPENGL_WINDOW=vtkEGLRenderWindow``
      (unless the user already set that variable) and ``pyvista.OFF_SCREEN = True``;
    * ``"user:<window class>"`` — no display and the user set ``VTK_DEFAULT_OPENGL_WINDOW``
      themselves; it is respected and ``pyvista.OFF_SCREEN = True``;
    * ``"osmesa-or-none"`` — no display and no EGL: VTK is left to find OSMesa if its build has
      it, else rendering will fail (``pyvista.OFF_SCREEN = True`` anyway).

    Call it before the first pyvista render window is created (it imports pyvista itself).
    """
    global _MODE
    if _has_display():
        mode = "display"
    else:
        user = os.environ.get(_WINDOW_ENV)
        if user and user != _EGL_WINDOW:
            mode = f"user:{user}"
        elif egl_available():
            os.environ.setdefault(_WINDOW_ENV, _EGL_WINDOW)
            mode = "egl"
        else:
            mode = "osmesa-or-none"
        import pyvista

        pyvista.OFF_SCREEN = True
    _MODE = mode
    return mode


def to_pyvista(mesh: "trimesh.Trimesh"):
    """trimesh.Trimesh → pyvista.PolyData (triangles; vertices copied as float64)."""
    import numpy as np
    import pyvista

    verts = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    if len(faces) == 0:
        return pyvista.PolyData(verts)
    return pyvista.PolyData.from_regular_faces(verts, faces)


def _as_render_camera(camera_position):
    """The dg3dlab ``Camera`` if ``camera_position`` is one, else None (a pyvista form)."""
    from dg3dlab.geometry.render import Camera

    return camera_position if isinstance(camera_position, Camera) else None


def screenshot(
    meshes: "Sequence[trimesh.Trimesh] | trimesh.Trimesh",
    path,
    colors=None,
    window_size: tuple[int, int] = (512, 512),
    camera_position=None,
) -> Path:
    """Render ``meshes`` off-screen with pyvista and write the image to ``path`` atomically.

    ``colors``: None (palette), one colour for all meshes, or one per mesh (any pyvista colour:
    name, hex, RGB tuple). ``camera_position``: None (pyvista's default iso view), any pyvista
    camera position ('xy', 'iso', ``[position, focal_point, view_up]``), or a
    :class:`dg3dlab.geometry.render.Camera` (its position/target/up, field of view or
    orthographic extent are applied). The image format follows the suffix (PNG by default).
    """
    import numpy as np
    import trimesh as _trimesh

    configure_headless()
    import pyvista

    from dg3dlab.core.atomic import atomic_path

    if isinstance(meshes, _trimesh.Trimesh):
        meshes = [meshes]
    meshes = list(meshes)
    if colors is None:
        colors = [_PALETTE[i % len(_PALETTE)] for i in range(len(meshes))]
    elif isinstance(colors, str) or (
        isinstance(colors, (tuple, list)) and len(colors) in (3, 4) and all(np.isscalar(c) for c in colors)
        and not all(isinstance(c, str) for c in colors)
    ):
        colors = [colors] * len(meshes)
    else:
        colors = list(colors)
        if len(colors) != len(meshes):
            raise ValueError(f"{len(colors)} colours for {len(meshes)} meshes")

    path = Path(path)
    plotter = pyvista.Plotter(off_screen=True, window_size=tuple(int(s) for s in window_size))
    try:
        plotter.set_background("white")
        for mesh, color in zip(meshes, colors):
            plotter.add_mesh(to_pyvista(mesh), color=color, smooth_shading=False)
        cam = _as_render_camera(camera_position)
        if cam is not None:
            plotter.camera_position = [tuple(map(float, cam.position)), tuple(map(float, cam.target)),
                                       tuple(map(float, cam.up))]
            if cam.projection == "orthographic":
                plotter.enable_parallel_projection()
                plotter.camera.parallel_scale = cam.ortho_extent / 2.0
            else:
                plotter.camera.view_angle = float(cam.fov_deg)
            plotter.reset_camera_clipping_range()
        elif camera_position is not None:
            plotter.camera_position = camera_position
        img = plotter.screenshot(None, return_img=True)
    finally:
        plotter.close()

    from PIL import Image

    fmt = Image.registered_extensions().get(path.suffix.lower(), "PNG")
    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(img)).save(tmp, format=fmt)
    return path
