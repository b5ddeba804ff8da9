"""Mesh loading, validation, normalisation to the unit box, and atomic saving.

The paper normalises every shape to a bounding box of side 1 centred at the origin; we do the
same and return the transform so a result can be put back in the input's frame:

    x_unit = (x_input - center) * scale          (scale = 1 / longest bounding-box side)
    x_input = x_unit / scale + center
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from dg3dlab.core.atomic import atomic_path
from dg3dlab.core.errors import (DegenerateMeshError, EmptyFileError, FaceIndexError,
                                 IsADirectoryMeshError, MeshError, MissingPathError, NoFacesError,
                                 NonFiniteVerticesError, NotAMeshError, TooLargeMeshError,
                                 TruncatedFileError, UnsupportedFormatError)

SUPPORTED_EXTENSIONS = (".obj", ".ply", ".stl", ".off", ".glb")
DEFAULT_MAX_FACES = 2_000_000


@dataclass(frozen=True)
class Normalization:
    """x_unit = (x - center) * scale; invert with :meth:`inverse`."""

    center: tuple[float, float, float]
    scale: float

    def apply(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) input-frame points → (N, 3) unit-box points."""
        return (np.asarray(points, dtype=np.float64) - np.asarray(self.center)) * self.scale

    def inverse(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) unit-box points → (N, 3) input-frame points."""
        return np.asarray(points, dtype=np.float64) / self.scale + np.asarray(self.center)

    def apply_mesh(self, mesh: trimesh.Trimesh) -> trimesh.Trimesh:
        """A copy of an input-frame mesh moved into the unit box (same faces)."""
        return trimesh.Trimesh(self.apply(mesh.vertices), mesh.faces.copy(), process=False)

    def inverse_mesh(self, mesh: trimesh.Trimesh) -> trimesh.Trimesh:
        """A copy of a unit-box mesh moved back into the input frame (same faces)."""
        return trimesh.Trimesh(self.inverse(mesh.vertices), mesh.faces.copy(), process=False)


def _check_path(path: Path) -> str:
    if not path.exists():
        raise MissingPathError(f"{path}: no such file")
    if path.is_dir():
        raise IsADirectoryMeshError(f"{path}: is a directory, expected a mesh file")
    ext = path.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        shown = ext or "(none)"
        raise UnsupportedFormatError(
            f"{path}: unsupported extension {shown}; use one of {', '.join(SUPPORTED_EXTENSIONS)}"
        )
    if path.stat().st_size == 0:
        raise EmptyFileError(f"{path}: file is empty (0 bytes)")
    return ext


_BINARY_MAGIC = {
    b"\x89PNG": "a PNG image",
    b"\xff\xd8\xff": "a JPEG image",
    b"GIF8": "a GIF image",
    b"%PDF": "a PDF document",
    b"PK\x03\x04": "a zip archive",
}


def _a_format(ext: str) -> str:
    """"an OBJ", "a PLY": the format of extension ``ext`` (".obj") with its spoken article."""
    name = ext.lstrip(".").upper()
    return f"{'an' if name[:1] in 'AEFHILMNORSX' else 'a'} {name}"


def _sniff(path: Path, ext: str) -> None:
    """Reject content that clearly is not a mesh of the claimed format, before trimesh sees it."""
    with open(path, "rb") as f:
        head = f.read(4096)
        if ext == ".ply" and b"end_header" not in head:   # a long header (many comments)
            head += f.read(MAX_PLY_HEADER_BYTES - len(head))
    for magic, what in _BINARY_MAGIC.items():
        if head.startswith(magic):
            raise NotAMeshError(f"{path}: content is {what}, not {_a_format(ext)} mesh")
    if ext == ".ply" and not head.lstrip().startswith(b"ply"):
        raise NotAMeshError(f"{path}: not a PLY file (missing 'ply' header)")
    if ext == ".glb" and not head.startswith(b"glTF"):
        raise NotAMeshError(f"{path}: not a GLB file (missing 'glTF' magic)")
    if ext == ".off" and not head.lstrip().upper().startswith((b"OFF", b"COFF", b"NOFF")):
        raise NotAMeshError(f"{path}: not an OFF file (missing 'OFF' header)")
    if ext == ".ply":
        _check_ply_length(path, head)
    if ext == ".stl" and not head.lstrip().lower().startswith(b"solid"):
        if _looks_like_text(head):
            raise NotAMeshError(f"{path}: text that is not an ASCII STL (no 'solid' header)")
        size = path.stat().st_size
        if size < 84:
            raise TruncatedFileError(f"{path}: binary STL shorter than its 84-byte header")
        (n_tri,) = struct.unpack("<I", head[80:84])
        if size < 84 + 50 * n_tri:
            raise TruncatedFileError(
                f"{path}: truncated binary STL ({size} bytes, header promises {n_tri} triangles)"
            )
    if ext == ".obj":
        text = head.decode("utf-8", errors="replace")
        if "\ufffd" in text and not any(tok in text for tok in ("\nv ", "\nf ")) and not text.startswith("v "):
            raise NotAMeshError(f"{path}: binary content, not a text OBJ mesh")


def _looks_like_text(head: bytes) -> bool:
    """Printable ASCII/UTF-8 text (binary STL headers + float data are not)."""
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return all(ch.isprintable() or ch in "\r\n\t" for ch in text)


MAX_PLY_HEADER_BYTES = 1 << 20   # a PLY header longer than this is not a mesh's


def _ply_header_line_ok(parts: list[str]) -> bool:
    """A 'format', 'element' or 'property' line has the fields the length check reads."""
    if parts[:1] == ["format"]:
        return len(parts) >= 2
    if parts[:1] == ["element"]:
        return len(parts) >= 3 and parts[2].isdigit()
    if parts[:1] == ["property"]:   # property TYPE NAME, or property list COUNT_TYPE TYPE NAME
        return len(parts) >= (5 if parts[1:2] == ["list"] else 3)
    return True


def _check_ply_length(path: Path, head: bytes) -> None:
    """For binary PLY files with only float/int vertex + list faces, check the byte count."""
    end = head.find(b"end_header")
    if end < 0:
        raise TruncatedFileError(f"{path}: PLY header has no end_header")
    header = head[:end].decode("ascii", errors="replace").splitlines()
    for ln in header:   # the lines read below, checked for their fields first
        if not _ply_header_line_ok(ln.split()):
            raise NotAMeshError(f"{path}: malformed PLY header line {ln.strip()[:60]!r}")
    fmt = next((ln.split()[1] for ln in header if ln.startswith("format")), "ascii")
    if fmt == "ascii":
        return
    sizes = {"char": 1, "uchar": 1, "int8": 1, "uint8": 1, "short": 2, "ushort": 2, "int16": 2,
             "uint16": 2, "int": 4, "uint": 4, "int32": 4, "uint32": 4, "float": 4, "float32": 4,
             "double": 8, "float64": 8}
    elements: list[tuple[str, int, list[list[str]]]] = []
    for ln in header:
        parts = ln.split()
        if parts[:1] == ["element"]:
            elements.append((parts[1], int(parts[2]), []))
        elif parts[:1] == ["property"] and elements:
            elements[-1][2].append(parts[1:])
    body_start = end + len(b"end_header")
    body_start += 2 if head[body_start:body_start + 2] == b"\r\n" else 1
    minimum = 0
    for _name, count, props in elements:
        row = 0
        for p in props:
            if p[0] == "list":  # at least the count byte(s); faces: count + 3 indices
                row += sizes.get(p[1], 1) + 3 * sizes.get(p[2], 4)
            else:
                row += sizes.get(p[0], 4)
        minimum += row * count
    size = path.stat().st_size
    if size - body_start < minimum:
        raise TruncatedFileError(
            f"{path}: truncated binary PLY ({size - body_start} body bytes, header needs ≥ {minimum})"
        )


def load_mesh(path: str | os.PathLike, max_faces: int = DEFAULT_MAX_FACES) -> trimesh.Trimesh:
    """Load a mesh file (OBJ/PLY/STL/OFF/GLB) as one validated triangle mesh.

    A multi-body scene is merged into one mesh (its node transforms applied). Quads and polygons
    are triangulated by trimesh. Raises a :class:`~dg3dlab.core.errors.MeshError` subclass with a
    one-line message for every kind of bad input.
    """
    path = Path(path)
    ext = _check_path(path)
    _sniff(path, ext)
    try:
        loaded = trimesh.load(path, force=None, process=False)
    except MeshError:
        raise
    except (UnicodeDecodeError, ValueError, KeyError, IndexError, struct.error, TypeError,
            AttributeError, EOFError, OSError, NotImplementedError) as exc:
        msg = str(exc).splitlines()[0][:160] if str(exc) else type(exc).__name__
        if isinstance(exc, (EOFError, struct.error)) or "buffer" in msg.lower():
            raise TruncatedFileError(f"{path}: file ends early or is corrupt ({msg})") from None
        if isinstance(exc, IndexError) or "index" in msg.lower():
            raise FaceIndexError(f"{path}: a face refers to a vertex that does not exist") from None
        raise NotAMeshError(f"{path}: could not be read as {ext[1:].upper()} ({msg})") from None
    mesh = _as_single_mesh(loaded, path)
    return validate_mesh(mesh, name=str(path), max_faces=max_faces)


def _as_single_mesh(loaded, path: Path) -> trimesh.Trimesh:
    if isinstance(loaded, trimesh.Scene):
        geoms = [g for g in loaded.dump(concatenate=False) if isinstance(g, trimesh.Trimesh)]
        if not geoms:
            if any(isinstance(g, trimesh.PointCloud) for g in loaded.geometry.values()):
                raise NoFacesError(f"{path}: a point cloud without faces, not a surface mesh")
            raise NotAMeshError(f"{path}: contains no vertices or faces — not {_a_format(path.suffix)} mesh")
        return trimesh.util.concatenate(geoms) if len(geoms) > 1 else geoms[0]
    if isinstance(loaded, trimesh.PointCloud):
        raise NoFacesError(f"{path}: a point cloud without faces, not a surface mesh")
    if isinstance(loaded, trimesh.Trimesh):
        return loaded
    raise NotAMeshError(f"{path}: content is {type(loaded).__name__}, not a triangle mesh")


MAX_COORDINATE = 1e12   # any unit from nanometres to kilometres fits


def validate_mesh(mesh: trimesh.Trimesh, name: str = "mesh",
                  max_faces: int = DEFAULT_MAX_FACES) -> trimesh.Trimesh:
    """Check a mesh is usable; return a cleaned copy (unreferenced/degenerate faces dropped).

    Raises NoFacesError, FaceIndexError, NonFiniteVerticesError, DegenerateMeshError,
    TooLargeMeshError — each with a one-line message.
    """
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    if len(vertices) == 0:
        raise NotAMeshError(f"{name}: contains no vertices")
    if faces.size == 0:
        raise NoFacesError(f"{name}: a point cloud without faces, not a surface mesh")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise NotAMeshError(f"{name}: faces are not triangles (shape {faces.shape})")
    if len(faces) > max_faces:
        raise TooLargeMeshError(
            f"{name}: {len(faces):,} faces exceeds the limit of {max_faces:,} (raise max_faces)"
        )
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise FaceIndexError(
            f"{name}: face index {int(faces.max() if faces.max() >= len(vertices) else faces.min())} "
            f"out of range for {len(vertices)} vertices"
        )
    if not np.isfinite(vertices).all():
        bad = int((~np.isfinite(vertices)).any(axis=1).sum())
        raise NonFiniteVerticesError(f"{name}: {bad} vertices have NaN or infinite coordinates")
    largest = float(np.abs(vertices).max())
    if largest > MAX_COORDINATE:   # volumes (x³) and float32 distances (x²) would overflow
        raise NonFiniteVerticesError(f"{name}: coordinates up to {largest:.3g}, beyond "
                                     f"{MAX_COORDINATE:.0e}: rescale the mesh")
    low = vertices.min(axis=0)
    extent = float((vertices.max(axis=0) - low).max())
    # areas in units of the bounding box (scale-free: a 1e-9-sized mesh keeps its faces)
    tri = (vertices[faces] - low) / (extent if extent > 0 else 1.0)
    doubled_area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    keep = doubled_area > 1e-12
    if not keep.any():
        raise DegenerateMeshError(f"{name}: all {len(faces)} faces are degenerate (zero area)")
    out = trimesh.Trimesh(vertices, faces[keep], process=False)
    out.remove_unreferenced_vertices()
    return orient_outward(out)


def signed_volume(mesh: trimesh.Trimesh) -> float:
    """Σ det(v0, v1, v2) / 6 over the faces, about the bounding-box centre: the enclosed volume
    of a closed surface, positive when its faces wind counter-clockwise seen from outside."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    v = v - (v.min(0) + v.max(0)) / 2
    tri = v[np.asarray(mesh.faces)]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def orient_outward(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Flip every face of a mesh wound inside-out (negative signed volume), so normals point out.

    Surface normals feed the VAE's encoder: an inside-out file would otherwise read as a
    different shape. Open sheets (no enclosed volume to speak of) are left as they are.
    """
    extent = float(np.ptp(mesh.vertices, axis=0).max())
    if signed_volume(mesh) < -1e-6 * extent ** 3:
        return trimesh.Trimesh(mesh.vertices, np.asarray(mesh.faces)[:, ::-1].copy(), process=False)
    return mesh


def normalize_mesh(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, Normalization]:
    """Centre the bounding box at the origin and scale its longest side to 1 (paper supplement, Data Curation).

    Returns the normalised mesh and the :class:`Normalization` to undo it.
    """
    lo, hi = mesh.bounds
    extent = float((hi - lo).max())
    if not np.isfinite(extent) or extent <= 0:
        raise DegenerateMeshError("mesh has zero extent")
    norm = Normalization(center=tuple(float(c) for c in (lo + hi) / 2), scale=1.0 / extent)
    return norm.apply_mesh(mesh), norm


def save_mesh(mesh: trimesh.Trimesh, path: str | os.PathLike) -> Path:
    """Write a mesh atomically; format from the extension (OBJ/PLY/STL/OFF/GLB)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise UnsupportedFormatError(
            f"{path}: unsupported output extension {ext or '(none)'}; use one of "
            f"{', '.join(SUPPORTED_EXTENSIONS)}"
        )
    with atomic_path(path) as tmp:
        mesh.export(tmp, file_type=ext[1:])
    return path
