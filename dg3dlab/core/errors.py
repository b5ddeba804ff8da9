"""Typed errors with one-line messages.

Every user-facing failure in dg3dlab is a subclass of :class:`Dg3dError`; the CLI prints
``error: <message>`` on stderr and exits non-zero, without a traceback.
"""

from __future__ import annotations


class Dg3dError(Exception):
    """Base class of every error dg3dlab reports to a user."""


class MeshError(Dg3dError):
    """A mesh file or mesh object cannot be used."""


class MissingPathError(MeshError):
    """The mesh path does not exist."""


class IsADirectoryMeshError(MeshError):
    """The mesh path is a directory, not a file."""


class EmptyFileError(MeshError):
    """The mesh file is empty (0 bytes)."""


class UnsupportedFormatError(MeshError):
    """The file extension is not a supported mesh format (.obj, .ply, .stl, .off, .glb)."""


class NotAMeshError(MeshError):
    """The file's content is not a mesh (an image, text, random bytes renamed)."""


class TruncatedFileError(MeshError):
    """The mesh file ends early or is corrupt (a short STL, a PLY without ``end_header`` …)."""


class NoFacesError(MeshError):
    """A point cloud (vertices but no faces)."""


class NonFiniteVerticesError(MeshError):
    """Vertex coordinates are NaN, infinite, or too large to compute with (> ``MAX_COORDINATE``)."""


class DegenerateMeshError(MeshError):
    """Every face has zero area."""


class FaceIndexError(MeshError):
    """A face refers to a vertex that does not exist."""


class TooLargeMeshError(MeshError):
    """The mesh has more faces than the loader's ``max_faces`` limit."""


class ImageError(Dg3dError):
    """A prompt image cannot be read."""


class CheckpointError(Dg3dError):
    """A checkpoint is corrupt, missing, or made for another configuration."""


class DataError(Dg3dError):
    """A dataset / cache entry is missing or corrupt."""


class UsageError(Dg3dError):
    """A command-line request that cannot be met as given (e.g. an unknown row name)."""
