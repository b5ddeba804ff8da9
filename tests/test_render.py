"""Tests for dg3dlab.geometry.render (Embree ray casting), dg3dlab.viz.headless (pyvista/EGL) and
dg3dlab.viz.viewer (static pictures, the k3d scene and its HTML export)."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import trimesh

from dg3dlab.geometry import render as R
from dg3dlab.viz.headless import egl_available

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sphere():
    # 20480 faces: faceting sagitta ~1e-4 r, so analytic sphere values hold to ~1e-3.
    return trimesh.creation.icosphere(subdivisions=5, radius=0.5)


def test_embree_is_the_intersector(sphere):
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    assert R.EMBREE_AVAILABLE
    assert isinstance(R._intersector(sphere), RayMeshIntersector)


@pytest.mark.parametrize("radius,distance", [(0.5, 2.0), (1.0, 4.0)])
def test_sphere_front_view(radius, distance):
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=radius)
    # Odd resolution: the centre pixel lies on the optical axis. front_camera frames the unit box,
    # so the radius-1 sphere gets a plain 40-degree camera further away instead.
    if radius == 0.5:
        cam = R.front_camera(resolution=255, distance=distance)
    else:
        cam = R.Camera(position=(0.0, 0.0, distance), fov_deg=40.0, resolution=255)
    res = R.render_mesh(mesh, cam)
    H = cam.resolution
    assert res.depth.shape == (H, H) and res.depth.dtype == np.float32
    assert res.normals.shape == (H, H, 3) and res.normals.dtype == np.float32
    assert res.mask.shape == (H, H) and res.mask.dtype == bool
    assert res.shaded.shape == (H, H) and res.shaded.dtype == np.float32

    c = H // 2
    assert res.depth[c, c] == pytest.approx(distance - radius, abs=1e-3)

    # Silhouette of a sphere on the optical axis: a disc of radius f tan(asin(r/d)).
    alpha = math.asin(radius / distance)
    disc = math.pi * (cam.focal_px() * math.tan(alpha)) ** 2
    assert abs(res.mask.sum() - disc) / disc < 0.03
    assert not res.mask[0].any() and not res.mask[-1].any()  # no clipping
    assert not res.mask[:, 0].any() and not res.mask[:, -1].any()

    # Background conventions.
    assert np.isinf(res.depth[~res.mask]).all() and np.isfinite(res.depth[res.mask]).all()
    assert (res.normals[~res.mask] == 0).all()
    assert (res.shaded[~res.mask] == 1.0).all()
    assert res.shaded.min() >= 0.0 and res.shaded.max() <= 1.0

    # Normals: unit length, facing the camera, and close to the analytic sphere normal.
    n = res.normals[res.mask]
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    origins, dirs = cam.rays()
    d = dirs.reshape(H, H, 3)[res.mask]
    assert (np.einsum("ij,ij->i", n, d) < 0).all()
    pts = origins.reshape(H, H, 3)[res.mask] + res.depth[res.mask][:, None] * d
    assert np.allclose(np.linalg.norm(pts, axis=1), radius, atol=2e-3 * radius)
    analytic = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    assert np.median(np.einsum("ij,ij->i", n, analytic)) > math.cos(math.radians(2))

    rgb = res.rgb()
    assert rgb.shape == (H, H, 3) and rgb.dtype == np.uint8
    assert (rgb[~res.mask] == 255).all()


def test_front_camera_frames_unit_box():
    cam = R.front_camera(resolution=128)
    assert cam.projection == "perspective"
    assert cam.position == (0.0, 0.0, 2.0) and tuple(cam.up) == (0, 1, 0)
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    res = R.render_mesh(box, cam)
    rows = np.flatnonzero(res.mask.any(axis=1))
    cols = np.flatnonzero(res.mask.any(axis=0))
    # Fills most of the frame (> 80 % of the width) without touching the border.
    assert rows[0] > 0 and rows[-1] < 127 and cols[0] > 0 and cols[-1] < 127
    assert (cols[-1] - cols[0] + 1) / 128 > 0.8
    # Orientation: a small marker at +y appears in the top half of the image, one at +x right.
    marker = trimesh.creation.box((0.1, 0.1, 0.1))
    marker.apply_translation((0.0, 0.35, 0.0))
    m = R.render_mesh(marker, cam).mask
    assert np.flatnonzero(m.any(axis=1)).mean() < 64
    marker.apply_translation((0.35, -0.35, 0.0))  # now at +x: right half of the image
    m = R.render_mesh(marker, cam).mask
    assert np.flatnonzero(m.any(axis=0)).mean() > 64


def test_orthographic_box_constant_depth():
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    cam = R.Camera(position=(0.0, 0.0, 2.0), projection="orthographic", ortho_extent=1.6, resolution=64)
    res = R.render_mesh(box, cam)
    assert res.mask.any()
    assert np.all(res.depth[res.mask] == np.float32(1.5))
    assert np.allclose(res.normals[res.mask], [0.0, 0.0, 1.0])
    # Orthographic: the face projects to exactly 1.0 / (1.6 / 64) = 40 pixels.
    assert res.mask.sum() == 40 * 40
    assert np.allclose(res.shaded[res.mask], res.shaded[res.mask][0])


def test_side_cameras():
    cams = R.side_cameras()
    assert len(cams) == 5
    assert all(c.projection == "orthographic" and c.resolution == 80 and c.ortho_extent == 1.1 for c in cams)
    dirs = [np.asarray(c.position, float) / np.linalg.norm(c.position) for c in cams]
    expected = [(1, 0, 0), (-1, 0, 0), (0, 0, 1), (0, 0, -1), (0, 1, 0)]
    for d, e in zip(dirs, expected):
        assert np.allclose(d, e)
    for c in cams:  # every frame is well defined and orthonormal (incl. the top view)
        Rm = c.rotation()
        assert np.allclose(Rm @ Rm.T, np.eye(3))
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    for c in cams:
        res = R.render_mesh(box, c)
        assert res.mask.shape == (80, 80) and res.mask.any()
        assert np.allclose(res.depth[res.mask], 1.5, atol=1e-6)


def test_dodecahedron_cameras():
    dist = 2.14
    cams = R.dodecahedron_cameras(resolution=32, distance=dist)
    assert len(cams) == 20
    P = np.array([c.position for c in cams], dtype=float)
    assert np.allclose(np.linalg.norm(P, axis=1), dist)
    D = np.linalg.norm(P[:, None] - P[None], axis=-1)
    off = D[~np.eye(20, dtype=bool)]
    assert off.min() > 0.1  # 20 distinct positions
    # Regular dodecahedron: every vertex has exactly 3 nearest neighbours, all at the edge length.
    edge = off.min()
    assert edge == pytest.approx(dist * 2 / (math.sqrt(3) * (1 + math.sqrt(5)) / 2), rel=1e-9)
    for i in range(20):
        d = np.sort(D[i][np.arange(20) != i])
        assert np.allclose(d[:3], edge, rtol=1e-9)
        assert d[3] > edge * 1.2
    for c in cams:
        Rm = c.rotation()
        assert np.allclose(Rm @ Rm.T, np.eye(3))
        assert np.allclose(Rm[2], -np.asarray(c.position) / dist)
        assert c.resolution == 32 and c.projection == "perspective"


def test_up_parallel_to_view_is_handled():
    cam = R.Camera(position=(0.0, 3.0, 0.0), up=(0.0, 1.0, 0.0), resolution=16)
    Rm = cam.rotation()
    assert np.all(np.isfinite(Rm)) and np.allclose(Rm @ Rm.T, np.eye(3))
    res = R.render_mesh(trimesh.creation.icosphere(3, radius=0.5), cam)
    assert res.mask.any()


@pytest.mark.parametrize("projection", ["perspective", "orthographic"])
def test_normals_from_depth_matches_ray_normals(sphere, projection):
    if projection == "perspective":
        cam = R.front_camera(resolution=128)
    else:
        cam = R.Camera(position=(0.0, 0.0, 2.0), projection="orthographic", ortho_extent=1.2, resolution=128)
    res = R.render_mesh(sphere, cam)
    nd = R.normals_from_depth(res.depth, cam)
    assert nd.shape == res.normals.shape and nd.dtype == np.float32
    # Away from silhouettes: the inner 80 % of the disc radius.
    c = (cam.resolution - 1) / 2
    vv, uu = np.mgrid[: cam.resolution, : cam.resolution]
    rr = np.hypot(uu - c, vv - c)
    inner = res.mask & (rr < 0.8 * np.sqrt(res.mask.sum() / np.pi))
    assert (np.linalg.norm(nd[inner], axis=1) > 0.99).all()
    cosang = np.clip(np.einsum("ij,ij->i", nd[inner], res.normals[inner]), -1, 1)
    assert np.median(np.degrees(np.arccos(cosang))) < 5.0
    assert (nd[~res.mask] == 0).all()


def test_save_png_roundtrip(tmp_path):
    from PIL import Image

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (12, 17, 3), dtype=np.uint8)
    grey_f = rng.random((9, 7)).astype(np.float32)
    R.save_png(rgb, tmp_path / "rgb.png")
    R.save_png(grey_f, tmp_path / "grey.png")
    back = np.asarray(Image.open(tmp_path / "rgb.png"))
    assert back.dtype == np.uint8 and np.array_equal(back, rgb)
    g = np.asarray(Image.open(tmp_path / "grey.png"))
    assert g.shape == (9, 7) and np.array_equal(g, np.round(grey_f * 255).astype(np.uint8))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["grey.png", "rgb.png"]  # no temp files left


def test_image_grid_and_resize():
    a = np.zeros((4, 5, 3), np.uint8)
    b = np.full((4, 5), 100, np.uint8)
    g = R.image_grid([a, b, a], cols=2)
    assert g.shape == (8, 10, 3) and g.dtype == np.uint8
    assert (g[:4, 5:] == 100).all() and (g[4:, 5:] == 255).all()  # grey promoted; empty cell white
    g = R.image_grid([a.astype(np.float32), b], cols=3, pad=1)
    assert g.shape == (4, 11, 3) and g.dtype == np.float32
    with pytest.raises(ValueError):
        R.image_grid([a, np.zeros((3, 5, 3), np.uint8)], cols=2)
    img = np.full((64, 64, 3), 200, np.uint8)
    small = R.resize_image(img, 16)
    assert small.shape == (16, 16, 3) and small.dtype == np.uint8 and (np.abs(small.astype(int) - 200) <= 1).all()


def test_egl_is_found_where_it_is_required():
    """``DG3DLAB_REQUIRE_EGL=1`` (set by .ci/run): headless OpenGL must load, so no 3D test or
    notebook skips there. Elsewhere the answer must agree with a direct load of libEGL."""
    import ctypes

    if os.environ.get("DG3DLAB_REQUIRE_EGL") == "1":
        assert egl_available(), "libEGL cannot be loaded, and DG3DLAB_REQUIRE_EGL=1"
    try:
        ctypes.CDLL("libEGL.so.1")
        loads = True
    except OSError:
        loads = False
    assert egl_available() is True if loads else isinstance(egl_available(), bool)


def test_headless_import_is_lazy():
    code = "import sys, dg3dlab.viz.headless; print(any(m.split('.')[0] in ('pyvista', 'vtk', 'vtkmodules') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


@pytest.mark.skipif(not egl_available() and os.environ.get("DG3DLAB_REQUIRE_EGL") != "1", reason="libEGL cannot be loaded: no headless OpenGL for VTK here")
def test_pyvista_screenshot_subprocess(tmp_path):
    out_png = tmp_path / "sphere.png"
    code = textwrap.dedent(
        f"""
        import sys, trimesh
        from dg3dlab.viz.headless import configure_headless, screenshot
        mode = configure_headless()
        print("mode", mode)
        p = screenshot(trimesh.creation.icosphere(3, radius=0.5), {str(out_png)!r}, window_size=(96, 96))
        print("wrote", p)
        """
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, f"rc={out.returncode}\nstdout:{out.stdout}\nstderr:{out.stderr[-2000:]}"
    assert "mode egl" in out.stdout or "mode user:" in out.stdout
    from PIL import Image

    img = np.asarray(Image.open(out_png))
    assert img.shape[:2] == (96, 96)
    assert img.std() > 0
    assert [p.name for p in tmp_path.iterdir()] == ["sphere.png"]


def test_vae_preview_captions_each_panel_with_its_own_distance(tmp_path, monkeypatch):
    """eval-vae --preview: a shape per column, its family above; below each reconstruction its
    own Chamfer-L1 (the caption sits under the panel it describes, not above the next row)."""
    from types import SimpleNamespace

    from dg3dlab.viz import demo, preview

    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.4)
    cds = {"vae_fine": 0.0071, "coarse": 0.0123, "vae_coarse": 0.0135}
    examples = [{"family": "golf_ball", "index": 3, "chamfer_l1": cds,
                 "meshes": {"fine": ball, "vae_fine": ball, "coarse": ball, "vae_coarse": None}}]
    report = SimpleNamespace(examples=examples, vae_fine={"chamfer_l1": 0.008, "iou": 0.9})
    seen = {}
    real_save_grid = demo._save_grid

    def keep_axes(fig, axes, row_labels, title, picture):
        seen["axes"], seen["rows"] = axes, row_labels
        return real_save_grid(fig, axes, row_labels, title, picture)

    monkeypatch.setattr(preview, "_save_grid", keep_axes)
    out = preview.save_vae_preview(report, tmp_path / "look.png")
    assert out.stat().st_size > 0
    column = seen["axes"][:, 0]
    assert column[0].get_title() == "golf ball" and column[0].get_xlabel() == ""
    assert [ax.get_title() for ax in column[1:]] == ["", "", ""]
    assert [ax.get_xlabel() for ax in column[1:]] == ["CD-L1 0.0071", "CD-L1 0.0123", "empty decode"]
    assert seen["rows"] == ["fine (target)", "VAE(fine)", "coarse input", "VAE(coarse)"]


@pytest.mark.skipif(not egl_available() and os.environ.get("DG3DLAB_REQUIRE_EGL") != "1", reason="libEGL cannot be loaded: no headless OpenGL for VTK here")
def test_static_views_are_readable_on_white():
    """viewer.show's static picture of a typical scene (a unit-box sphere, 500 query points as
    notebook 03 makes them) is mostly ink, not white: points drawn a few pixels wide, a
    light-grey ghost at opacity 0.35 darkened. Ink: a pixel 40 levels off white; the overlay's
    legend box is left out. (The hand-written viewer's octahedra covered 0.8 % alone.)"""
    code = textwrap.dedent(
        """
        import numpy as np, trimesh
        from dg3dlab.viz.glyphs import links_mesh, points_mesh
        from dg3dlab.viz.viewer import show
        rng = np.random.default_rng(0)
        sphere = trimesh.creation.icosphere(3, radius=0.5)
        pts = rng.uniform(-0.6, 0.6, (500, 3))
        near = pts + rng.normal(scale=0.02, size=pts.shape)

        def ink(meshes, legend_rows=0, **kw):
            pl = show(meshes, backend="static", window_size=(400, 300), **kw)
            img = np.asarray(pl.last_image).astype(int)
            pl.close()
            assert img.shape == (300, 400, 3), img.shape
            dark = np.abs(img - 255).max(axis=2) > 40
            if legend_rows:
                dark[: int(0.1 * legend_rows * 300) + 2, : int(0.3 * 400) + 2] = False
            return float(dark.mean())

        print("mesh+points", ink([sphere, points_mesh(pts, 0.006)], layout="row"))
        print("points", ink([points_mesh(pts, 0.006)], layout="row"))
        print("overlay", ink([sphere, points_mesh(pts, 0.006), points_mesh(near, 0.006),
                              links_mesh(pts, near, 0.0025)], layout="overlay", legend_rows=4,
                             colors=["lightgrey", "royalblue", "darkorange", "black"],
                             opacity=[0.35, 1.0, 1.0, 1.0]))
        """
    )
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, f"rc={out.returncode}\nstdout:{out.stdout}\nstderr:{out.stderr[-3000:]}"
    share = {line.split()[0]: float(line.split()[1]) for line in out.stdout.splitlines() if line.strip()}
    assert share["mesh+points"] >= 0.12, share     # measured 0.155 (hand-written viewer 0.094)
    assert share["points"] >= 0.03, share          # 0.071 (0.008)
    assert share["overlay"] >= 0.10, share         # 0.168


def test_viewer_imports_without_pyvista_or_k3d():
    code = ("import sys, dg3dlab.viz.viewer as v; v.pick_backend(); "
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'pyvista', 'vtk', 'vtkmodules', 'k3d'}))")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_k3d_view_draws_glyphs_as_points_and_lines(monkeypatch):
    """The live backend: one k3d plot; glyph meshes become k3d points / lines big enough to see;
    a pale ghost is darkened, and its legend swatch is the light grey it shows on white, not the
    black of the links."""
    from dg3dlab.viz import viewer
    from dg3dlab.viz.glyphs import links_mesh, points_mesh

    monkeypatch.setattr(viewer, "_in_ipykernel", lambda: True)
    monkeypatch.delenv("PYTEST_CURRENT_TEST", raising=False)
    for flag in ("DG3DLAB_SMOKE", "DG3DLAB_STATIC", "DG3DLAB_VIEWER"):
        monkeypatch.delenv(flag, raising=False)
    monkeypatch.setenv("JPY_SESSION_NAME", "/lab/notebook.ipynb")
    assert viewer.pick_backend() == "k3d"
    monkeypatch.setenv("DG3DLAB_VIEWER", "webgl")                   # the retired viewer's name
    with pytest.raises(ValueError, match="DG3DLAB_VIEWER='webgl'"):
        viewer.pick_backend()
    monkeypatch.setattr(viewer, "_in_ipykernel", lambda: False)      # build, display nothing

    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.5, 0.5, (50, 3))
    view = viewer.show([trimesh.creation.icosphere(2, radius=0.5), points_mesh(pts, 0.006),
                        links_mesh(pts, pts + 0.05, 0.002)], backend="k3d", layout="overlay",
                       colors=["lightgrey", "royalblue", "black"], opacity=[0.35, 1.0, 1.0],
                       labels=["surface", "points", "links"])
    assert isinstance(view, viewer.K3DView)
    kinds = [type(o).__name__ for o in view.plot.objects]
    assert sorted(kinds) == ["Lines", "Mesh", "Points", "Text2d", "Text2d", "Text2d"], kinds
    mesh, points, lines = (next(o for o in view.plot.objects if type(o).__name__ == k)
                           for k in ("Mesh", "Points", "Lines"))
    assert np.allclose(points.positions, pts, atol=1e-6) and points.point_size >= 0.012
    assert lines.indices_type == "segment" and lines.indices.shape == (50, 2)
    grey = [(mesh.color >> s) & 255 for s in (16, 8, 0)]
    assert max(grey) < 0.5 * 211 and mesh.opacity == pytest.approx(0.35)   # lightgrey is 211

    def swatch(label):   # the legend square's colour, as 0–255 RGB
        text = next(o.text for o in view.plot.objects if type(o).__name__ == "Text2d" and label in o.text)
        hexa = re.match(r"<span style='color:#([0-9a-f]{6})'>\u25a0</span>", text).group(1)
        return np.array([int(hexa[i:i + 2], 16) for i in (0, 2, 4)])

    veil = np.array(grey) * 0.35 + 255 * 0.65                        # the ghost composited on white
    assert np.abs(swatch("surface") - veil).max() <= 1 and swatch("surface").min() > 150
    assert swatch("links").max() == 0
    assert len(view.plot.camera) == 9 and view.plot.camera_auto_fit is False
    view.close()
    assert view.plot is not None                      # close() keeps a live view alive
    view.dispose()
    assert view.plot is None


@pytest.mark.parametrize("window_size", [(780, 300), (700, 450), (500, 400)])
def test_k3d_view_fits_its_output_and_turns_at_a_readable_rate(window_size):
    """At most ``window_size`` wide and no wider than its output, clipped to its height (no scroll
    bar from the canvas's line box), and a 160-px drag turns it by 75°: k3d's orbit controls turn
    by 2π · camera_rotate_speed · Δx / height."""
    from dg3dlab.viz.viewer import show

    w, h = window_size
    view = show([trimesh.creation.box((0.5, 0.4, 0.3)), trimesh.creation.icosphere(2, radius=0.25)],
                backend="k3d", layout="row", window_size=window_size)
    plot = view.plot
    assert (plot.layout.width, plot.layout.max_width, plot.layout.overflow) == ("100%", f"{w}px", "hidden")
    assert plot.height == h and plot.camera_mode == "orbit"
    degrees_per_160_px = np.degrees(2 * np.pi * plot.camera_rotate_speed * 160 / h)
    assert degrees_per_160_px == pytest.approx(75.0)
    view.dispose()


@pytest.mark.parametrize("layout", ["row", "overlay"])
def test_export_html_is_a_self_contained_k3d_snapshot(tmp_path, layout):
    from dg3dlab.viz.viewer import export_html

    box, ball = trimesh.creation.box((0.5, 0.4, 0.3)), trimesh.creation.icosphere(2, radius=0.25)
    path = export_html([box, ball], tmp_path / "scene.html", labels=["box", "ball"],
                       layout=layout, title="fine & coarse")
    assert [p.name for p in tmp_path.iterdir()] == ["scene.html"]    # atomic: no temp file left
    text = path.read_text(encoding="utf-8")
    assert "<title>fine &amp; coarse</title>" in text
    assert "http://" not in text and "https://" not in text          # notebook 01 asserts this
    assert "unpkg" not in text and "cdnjs" not in text
    assert not re.search(r"<script[^>]*\bsrc\s*=", text, re.I) and not re.search(r"<link\b", text, re.I)
    assert "CreateK3DAndLoadBinarySnapshot" in text and "window.k3dCompressed" in text
