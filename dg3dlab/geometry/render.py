"""Headless ray-cast rendering of triangle meshes (trimesh + Embree), no OpenGL needed.

One ray per pixel centre is cast with Embree (``trimesh.ray.ray_pyembree.RayMeshIntersector``,
through the ``embreex`` package); the hit point is then recomputed in float64 against the hit
triangle's plane, so depths are exact to the triangle, not to Embree's float32.

Camera convention (the OpenCV / kornia one): camera axes *right*, *down*, *forward*; pixel
``(u, v)`` = (column, row) with integer pixel centres, principal point at the image centre
``((W - 1) / 2, (H - 1) / 2)``. For a perspective camera a camera-frame point ``(x, y, z)`` lands on
pixel ``(fx x / z + cx, fy y / z + cy)`` with ``K = Camera.intrinsics()``; ``depth`` is that ``z``
(distance along the viewing axis, not the ray length), which is what
``kornia.geometry.depth.depth_to_normals`` expects. For an orthographic camera ``depth`` is the
distance from the camera plane and one pixel is ``ortho_extent / resolution`` world units wide.

Views used in the paper's protocol:

* ``front_camera`` — the prompt image (the coarse shape seen from the front, +z);
* ``side_cameras`` — 5 orthographic views for sparse-view reconstruction;
* ``dodecahedron_cameras`` — the 20 dodecahedron-vertex views of the SDF-StyleGAN image metrics
  (FID/KID on shading images), also used by DetailGen3D.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from dg3dlab.core.atomic import atomic_path

try:  # Embree (via embreex) is required: trimesh's pure-numpy ray tracer is ~100x slower.
    from trimesh.ray.ray_pyembree import RayMeshIntersector as EmbreeIntersector

    EMBREE_AVAILABLE = True
except ImportError:  # pragma: no cover - environment without embreex
    EmbreeIntersector = None  # type: ignore[assignment,misc]
    EMBREE_AVAILABLE = False

__all__ = ["Camera", "RenderResult", "render_mesh", "front_camera", "side_cameras",
           "dodecahedron_cameras", "dodecahedron_vertices", "normals_from_depth", "save_png",
           "image_grid", "resize_image", "to_uint8", "EMBREE_AVAILABLE"]

# Lambertian shading constants: grey albedo, ambient fraction; headlight along the view axis.
ALBEDO = 0.85
AMBIENT = 0.2


# --------------------------------------------------------------------------------------------
# cameras
# --------------------------------------------------------------------------------------------


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n == 0.0:
        raise ValueError("zero-length vector")
    return v / n


@dataclass(frozen=True)
class Camera:
    """A perspective or orthographic camera at ``position`` (world units) looking at ``target``,
    rendering square images of ``resolution``² pixels (conventions in the module docstring)."""

    position: tuple[float, float, float]
    target: tuple[float, float, float] = (0, 0, 0)
    up: tuple[float, float, float] = (0, 1, 0)
    projection: str = "perspective"  # or "orthographic"
    fov_deg: float = 40.0  # perspective: vertical field of view
    ortho_extent: float = 1.2  # orthographic: side of the square view window, world units
    resolution: int = 256  # square images (H = W = resolution)

    def __post_init__(self) -> None:
        if self.projection not in ("perspective", "orthographic"):
            raise ValueError(f"projection must be 'perspective' or 'orthographic', got {self.projection!r}")
        if int(self.resolution) < 1:
            raise ValueError("resolution must be >= 1")
        if np.allclose(np.asarray(self.position, float), np.asarray(self.target, float)):
            raise ValueError("camera position equals target")

    # ---- frame -------------------------------------------------------------------------------
    def frame(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World-space unit axes ``(right, down, forward)`` of the camera (a right-handed frame).

        If ``up`` is (nearly) parallel to the viewing direction, another up is picked
        (world +z, or +x if that is parallel too) so every view is well defined.
        """
        pos = np.asarray(self.position, dtype=np.float64)
        forward = _unit(np.asarray(self.target, dtype=np.float64) - pos)
        up = np.asarray(self.up, dtype=np.float64)
        candidates = [up, np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])]
        for cand in candidates:
            n = np.linalg.norm(cand)
            if n > 0 and np.linalg.norm(np.cross(forward, cand / n)) > 1e-6:
                up = cand / n
                break
        right = _unit(np.cross(forward, up))
        down = np.cross(forward, right)
        return right, down, forward

    def rotation(self) -> np.ndarray:
        """(3, 3) world→camera rotation: rows are right, down, forward (``x_cam = R (x - position)``)."""
        return np.stack(self.frame(), axis=0)

    def focal_px(self) -> float:
        """Perspective focal length in pixels (square pixels, vertical fov)."""
        return 0.5 * self.resolution / math.tan(math.radians(self.fov_deg) / 2.0)

    def pixel_size(self) -> float:
        """Orthographic: world units per pixel."""
        return self.ortho_extent / self.resolution

    def intrinsics(self) -> np.ndarray:
        """(3, 3) pinhole intrinsics K (perspective only): ``[[f, 0, c], [0, f, c], [0, 0, 1]]``."""
        if self.projection != "perspective":
            raise ValueError("intrinsics() is defined for perspective cameras only")
        f = self.focal_px()
        c = (self.resolution - 1) / 2.0
        return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel rays, row-major over (v, u): origins (H*W, 3) and directions (H*W, 3).

        Directions are scaled so their component along ``forward`` is exactly 1; hence the
        ray parameter of a hit *is* its depth (for both projections). Computed once per camera
        (a camera is immutable) and returned read-only: the 20 views of the image metric are
        the same for every shape.
        """
        try:
            return _camera_rays(self)
        except TypeError:   # a field given as a list or array: not hashable, so not cached
            return _camera_rays.__wrapped__(self)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) → pixel coordinates (N, 2) as (u, v) and depth (N,)."""
        p = (np.asarray(points, dtype=np.float64) - np.asarray(self.position, float)) @ self.rotation().T
        z = p[:, 2]
        c = (self.resolution - 1) / 2.0
        if self.projection == "perspective":
            f = self.focal_px()
            with np.errstate(divide="ignore", invalid="ignore"):
                uv = np.stack([f * p[:, 0] / z + c, f * p[:, 1] / z + c], axis=1)
        else:
            s = self.pixel_size()
            uv = np.stack([p[:, 0] / s + c, p[:, 1] / s + c], axis=1)
        return uv, z


# --------------------------------------------------------------------------------------------
# rendering
# --------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=64)
def _camera_rays(camera: Camera) -> tuple[np.ndarray, np.ndarray]:
    res = int(camera.resolution)
    right, down, forward = camera.frame()
    c = (res - 1) / 2.0
    grid = np.arange(res, dtype=np.float64) - c
    vv, uu = np.meshgrid(grid, grid, indexing="ij")  # rows, cols
    pos = np.asarray(camera.position, dtype=np.float64)
    if camera.projection == "perspective":
        f = camera.focal_px()
        d = (uu / f)[..., None] * right + (vv / f)[..., None] * down + forward
        origins = np.broadcast_to(pos, d.shape)
    else:
        s = camera.pixel_size()
        origins = pos + (uu * s)[..., None] * right + (vv * s)[..., None] * down
        d = np.broadcast_to(forward, origins.shape)
    origins, d = np.ascontiguousarray(origins.reshape(-1, 3)), np.ascontiguousarray(d.reshape(-1, 3))
    origins.flags.writeable = d.flags.writeable = False
    return origins, d


def to_uint8(image: np.ndarray) -> np.ndarray:
    """uint8 passthrough; float/bool in [0, 1] → uint8 (clipped, rounded)."""
    image = np.asarray(image)
    if image.dtype == np.uint8:
        return image
    if image.dtype == bool:
        return image.astype(np.uint8) * 255
    if not np.issubdtype(image.dtype, np.number):
        raise TypeError(f"cannot convert {image.dtype} image to uint8")
    f = np.nan_to_num(image.astype(np.float64), nan=0.0, posinf=1.0, neginf=0.0)
    return np.round(np.clip(f, 0.0, 1.0) * 255.0).astype(np.uint8)


@dataclass
class RenderResult:
    """The per-pixel buffers :func:`render_mesh` returns for one camera (H = W = ``camera.resolution``)."""

    depth: np.ndarray  # (H, W) float32, distance along the view axis; np.inf where no hit
    normals: np.ndarray  # (H, W, 3) float32 world-space unit normals facing the camera; 0 where no hit
    mask: np.ndarray  # (H, W) bool hit mask
    shaded: np.ndarray  # (H, W) float32 in [0, 1], flat grey Lambertian (headlight + ambient), background 1
    face_index: np.ndarray | None = field(default=None, repr=False)  # (H, W) int64, -1 where no hit
    camera: Camera | None = None

    def rgb(self) -> np.ndarray:
        """(H, W, 3) uint8 grey image of ``shaded``."""
        g = to_uint8(self.shaded)
        return np.repeat(g[..., None], 3, axis=2)


def _intersector(mesh: trimesh.Trimesh):
    """The Embree intersector for ``mesh`` (trimesh's cached ``mesh.ray`` when it is Embree's)."""
    if not EMBREE_AVAILABLE:
        raise RuntimeError(
            "render_mesh needs Embree ray casting (pip install embreex); trimesh's pure-numpy "
            "ray tracer is far too slow for images"
        )
    ray = mesh.ray  # cached on the mesh, invalidated when the mesh changes
    if not isinstance(ray, EmbreeIntersector):  # pragma: no cover - trimesh picked another backend
        ray = EmbreeIntersector(mesh)
    return ray


def render_mesh(mesh: trimesh.Trimesh, camera: Camera) -> RenderResult:
    """Ray-cast ``mesh`` from ``camera``: depth, camera-facing flat normals, mask, grey shading."""
    return render_mesh_views(mesh, [camera])[0]


def render_mesh_views(mesh: trimesh.Trimesh, cameras: list[Camera]) -> list[RenderResult]:
    """:func:`render_mesh` from several cameras; the mesh's arrays are read once for all of
    them (each read of a cached trimesh property re-hashes the mesh)."""
    faces = np.asarray(mesh.faces)
    if len(faces) == 0:
        return [_render(None, camera) for camera in cameras]
    arrays = (_intersector(mesh), np.asarray(mesh.vertices), faces, np.asarray(mesh.face_normals),
              mesh)
    return [_render(arrays, camera) for camera in cameras]


def _render(arrays, camera: Camera) -> RenderResult:
    res = int(camera.resolution)
    shape = (res, res)
    origins, dirs = camera.rays()
    n_pix = origins.shape[0]

    if arrays is None:
        tri = np.full(n_pix, -1, dtype=np.int64)
    else:
        intersector, vertices, faces, face_normals, mesh = arrays
        tri = np.asarray(intersector.intersects_first(origins, dirs), dtype=np.int64)

    hit = np.flatnonzero(tri >= 0)
    depth = np.full(n_pix, np.inf, dtype=np.float64)
    normals = np.zeros((n_pix, 3), dtype=np.float64)
    mask = np.zeros(n_pix, dtype=bool)

    if hit.size:
        ti = tri[hit]
        o = origins[hit]
        d = dirs[hit]
        v0 = vertices[faces[ti, 0]]
        fn = face_normals[ti]
        denom = np.einsum("ij,ij->i", d, fn)
        ok = np.abs(denom) > 1e-12
        # Exact float64 ray/plane hit; d·forward == 1 so t is the depth directly.
        t = np.where(ok, np.einsum("ij,ij->i", v0 - o, fn) / np.where(ok, denom, 1.0), np.nan)
        # Zero-area faces (zero normal) or exactly grazing rays have no usable plane: use the
        # projection of the triangle centroid onto the ray instead.
        if not ok.all():
            cen = mesh.triangles_center[ti[~ok]]
            t[~ok] = np.einsum("ij,ij->i", cen - o[~ok], d[~ok]) / np.einsum("ij,ij->i", d[~ok], d[~ok])
        t = np.maximum(t, 0.0)
        # Normals facing the camera (towards -ray direction); zero-area faces get the view normal.
        flip = denom > 0
        fn = np.where(flip[:, None], -fn, fn)
        bad = np.linalg.norm(fn, axis=1) < 0.5
        if bad.any():
            fn[bad] = -d[bad] / np.linalg.norm(d[bad], axis=1, keepdims=True)
        depth[hit] = t
        normals[hit] = fn
        mask[hit] = True

    # Headlight: a directional light shining along the view axis (from the camera).
    forward = camera.frame()[2]
    ndotl = np.clip(normals @ (-forward), 0.0, 1.0)
    shaded = np.where(mask, ALBEDO * (AMBIENT + (1.0 - AMBIENT) * ndotl), 1.0)

    return RenderResult(
        depth=depth.reshape(shape).astype(np.float32),
        normals=normals.reshape(shape + (3,)).astype(np.float32),
        mask=mask.reshape(shape),
        shaded=np.clip(shaded, 0.0, 1.0).reshape(shape).astype(np.float32),
        face_index=tri.reshape(shape),
        camera=camera,
    )


def front_camera(resolution: int = 256, distance: float = 2.0) -> Camera:
    """Prompt-image camera: on +z at ``distance``, looking at the origin, up +y, perspective.

    The field of view is chosen so the unit box [-0.5, 0.5]^3 fills ~90 % of the frame
    without clipping: the nearest face (z = 0.5) spans ``tan(fov/2) = 0.5 / (distance - 0.5)``
    plus a 10 % margin.
    """
    if distance <= 0.5 * math.sqrt(3.0):
        raise ValueError("distance must put the camera outside the unit box's bounding sphere")
    half = math.atan(1.1 * 0.5 / (distance - 0.5))
    return Camera(
        position=(0.0, 0.0, float(distance)),
        projection="perspective",
        fov_deg=math.degrees(2.0 * half),
        resolution=int(resolution),
    )


def side_cameras(resolution: int = 80, extent: float = 1.1) -> list[Camera]:
    """5 orthographic views for sparse-view reconstruction: +x, -x, +z, -z, +y (top).

    Side views use up +y; the top view looks down -y with up = -z, so the object's front (+z)
    is at the bottom of the image (the usual plan view).
    """
    d = 2.0
    specs = [
        ((d, 0.0, 0.0), (0.0, 1.0, 0.0)),
        ((-d, 0.0, 0.0), (0.0, 1.0, 0.0)),
        ((0.0, 0.0, d), (0.0, 1.0, 0.0)),
        ((0.0, 0.0, -d), (0.0, 1.0, 0.0)),
        ((0.0, d, 0.0), (0.0, 0.0, -1.0)),
    ]
    return [
        Camera(position=p, up=u, projection="orthographic", ortho_extent=float(extent), resolution=int(resolution))
        for p, u in specs
    ]


def dodecahedron_vertices() -> np.ndarray:
    """(20, 3) unit vectors: the vertices of a regular dodecahedron centred at the origin."""
    phi = (1.0 + math.sqrt(5.0)) / 2.0
    ip = 1.0 / phi
    verts = [(x, y, z) for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]
    for a in (-1, 1):
        for b in (-1, 1):
            verts.append((0.0, a * ip, b * phi))
            verts.append((a * ip, b * phi, 0.0))
            verts.append((a * phi, 0.0, b * ip))
    v = np.asarray(verts, dtype=np.float64)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def dodecahedron_cameras(resolution: int = 299, distance: float = 2.14) -> list[Camera]:
    """20 perspective cameras on the vertices of a regular dodecahedron (radius ``distance``),
    looking at the origin, up +y (another up is picked automatically where +y is parallel to
    the view direction). SDF-StyleGAN / DetailGen3D shading-image metric protocol.
    """
    return [
        Camera(position=tuple(float(x) for x in distance * v), resolution=int(resolution))
        for v in dodecahedron_vertices()
    ]


# --------------------------------------------------------------------------------------------
# depth → normals (kornia)
# --------------------------------------------------------------------------------------------


def normals_from_depth(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """World-space unit normals (H, W, 3) float32 estimated from a depth map, facing the camera.

    Perspective: ``kornia.geometry.depth.depth_to_normals`` with ``camera.intrinsics()`` (Sobel
    tangents of the back-projected points, cross product). Orthographic: the same Sobel/cross
    construction on the orthographic back-projection. Pixels without depth, and pixels whose
    3x3 Sobel stencil touches the background, are 0 (silhouettes have no reliable normal).
    """
    import torch
    import torch.nn.functional as F
    from kornia.filters import spatial_gradient
    from kornia.geometry.depth import depth_to_normals

    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got {depth.shape}")
    valid = np.isfinite(depth)
    if not valid.any():
        return np.zeros(depth.shape + (3,), dtype=np.float32)
    filled = np.where(valid, depth, depth[valid].max())
    d = torch.from_numpy(filled)[None, None]  # (1, 1, H, W) float64

    if camera.projection == "perspective":
        K = torch.from_numpy(camera.intrinsics())[None]
        n_cam = depth_to_normals(d, K)[0].permute(1, 2, 0).numpy()  # (H, W, 3), away from camera
    else:
        h, w = depth.shape
        s = camera.pixel_size()
        cy, cx = (h - 1) / 2.0, (w - 1) / 2.0
        vv, uu = torch.meshgrid(
            torch.arange(h, dtype=d.dtype) - cy, torch.arange(w, dtype=d.dtype) - cx, indexing="ij"
        )
        xyz = torch.stack([uu * s, vv * s, d[0, 0]], dim=0)[None]  # (1, 3, H, W)
        g = spatial_gradient(xyz)  # (1, 3, 2, H, W)
        n = torch.linalg.cross(g[:, :, 0].permute(0, 2, 3, 1), g[:, :, 1].permute(0, 2, 3, 1), dim=-1)
        n_cam = F.normalize(n, dim=-1)[0].numpy()

    # kornia's normals point away from the camera; flip to face it, rotate camera → world.
    n_world = -(n_cam @ camera.rotation())
    # 3x3 erosion of the valid mask: Sobel stencils that straddle the silhouette are garbage.
    pad = np.pad(valid, 1, constant_values=False)
    inner = np.ones_like(valid)
    for dy in range(3):
        for dx in range(3):
            inner &= pad[dy : dy + valid.shape[0], dx : dx + valid.shape[1]]
    n_world[~inner] = 0.0
    return n_world.astype(np.float32)


# --------------------------------------------------------------------------------------------
# images
# --------------------------------------------------------------------------------------------


def save_png(image: np.ndarray, path) -> None:
    """Save a grey (H, W)/(H, W, 1), RGB (H, W, 3) or RGBA (H, W, 4) image as PNG, atomically.

    uint8 is written as is; float/bool images are read as [0, 1] (clipped).
    """
    from PIL import Image

    img = to_uint8(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] not in (3, 4)):
        raise ValueError(f"expected (H, W), (H, W, 1), (H, W, 3) or (H, W, 4) image, got {img.shape}")
    pil = Image.fromarray(np.ascontiguousarray(img))
    with atomic_path(Path(path)) as tmp:
        pil.save(tmp, format="PNG")


def image_grid(images: list[np.ndarray], cols: int, pad: int = 0, fill: float | int | None = None) -> np.ndarray:
    """Tile equal-size images row-major into a ``ceil(n / cols) x cols`` grid (for figures).

    Grey images are promoted to RGB when any image is RGB; uint8 stays uint8 if all inputs are
    uint8, otherwise everything is converted to float in [0, 1]. Empty cells and ``pad`` pixels
    between tiles are ``fill`` (default white).
    """
    if not images:
        raise ValueError("image_grid needs at least one image")
    if cols < 1:
        raise ValueError("cols must be >= 1")
    arrs = [np.asarray(im) for im in images]
    all_u8 = all(a.dtype == np.uint8 for a in arrs)
    if not all_u8:
        arrs = [a.astype(np.float32) / 255.0 if a.dtype == np.uint8 else a.astype(np.float32) for a in arrs]
    arrs = [a[..., 0] if a.ndim == 3 and a.shape[2] == 1 else a for a in arrs]
    chans = {a.shape[2] if a.ndim == 3 else 1 for a in arrs}
    target_c = max(chans)
    if target_c > 1:
        arrs = [np.repeat(a[..., None], target_c, axis=2) if a.ndim == 2 else a for a in arrs]
        if len({a.shape[2] for a in arrs}) != 1:
            raise ValueError("images have incompatible channel counts")
    hw = {a.shape[:2] for a in arrs}
    if len(hw) != 1:
        raise ValueError(f"images must share one size, got {sorted(hw)}")
    h, w = arrs[0].shape[:2]
    n = len(arrs)
    cols = min(cols, n)
    rows = -(-n // cols)
    if fill is None:
        fill = 255 if all_u8 else 1.0
    out_shape = (rows * h + (rows - 1) * pad, cols * w + (cols - 1) * pad) + arrs[0].shape[2:]
    out = np.full(out_shape, fill, dtype=arrs[0].dtype)
    for i, a in enumerate(arrs):
        r, c = divmod(i, cols)
        y, x = r * (h + pad), c * (w + pad)
        out[y : y + h, x : x + w] = a
    return out


def resize_image(image: np.ndarray, size: int | tuple[int, int], antialias: bool = True) -> np.ndarray:
    """Resize an (H, W) or (H, W, C) image to ``size`` (int → square, or (H, W)) with
    ``kornia.geometry.transform.resize`` (bilinear, antialiased when shrinking).

    uint8 in → uint8 out; float in → float32 out. Not for depth/normal maps (interpolating
    across silhouettes mixes foreground with background).
    """
    import torch
    from kornia.geometry.transform import resize

    img = np.asarray(image)
    was_u8 = img.dtype == np.uint8
    x = torch.from_numpy(img.astype(np.float32) / (255.0 if was_u8 else 1.0))
    grey = x.ndim == 2
    x = x[None, None] if grey else x.permute(2, 0, 1)[None]
    if isinstance(size, int):
        size = (size, size)
    y = resize(x, tuple(int(s) for s in size), interpolation="bilinear", antialias=antialias)[0]
    y = y[0] if grey else y.permute(1, 2, 0)
    out = y.numpy()
    return to_uint8(out) if was_u8 else out.astype(np.float32)
