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
    pass


class IsADirectoryMeshError(MeshError):
    pass


class EmptyFileError(MeshError):
    pass


class UnsupportedFormatError(MeshError):
    pass


class NotAMeshError(MeshError):
    """The file's content is not a mesh (an image, text, random bytes renamed)."""


class TruncatedFileError(MeshError):
    pass


class NoFacesError(MeshError):
    """A point cloud (vertices but no faces)."""


class NonFiniteVerticesError(MeshError):
    pass


class DegenerateMeshError(MeshError):
    """Every face has zero area."""


class FaceIndexError(MeshError):
    """A face refers to a vertex that does not exist."""


class TooLargeMeshError(MeshError):
    pass


class ImageError(Dg3dError):
    """A prompt image cannot be read."""


class CheckpointError(Dg3dError):
    """A checkpoint is corrupt, missing, or made for another configuration."""


class DataError(Dg3dError):
    """A dataset / cache entry is missing or corrupt."""


class UsageError(Dg3dError):
    """A command-line request that cannot be met as given (e.g. an unknown row name)."""
