"""Using a trained VAE on shapes: encode a surface, decode a latent to a mesh, token locality.

Each function takes numpy arrays from the geometry floor and returns trimesh meshes, so
notebooks and the CLI never touch tensors.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import trimesh

from dg3dlab.geometry.grid import sdf_to_mesh
from dg3dlab.vae.model import Encoded, VecSetVAE


def _device(model: VecSetVAE) -> torch.device:
    return next(model.parameters()).device


@torch.no_grad()
def encode_surface(model: VecSetVAE, points: np.ndarray, normals: np.ndarray,
                   query_points: np.ndarray | None = None, seed: int = 0) -> Encoded:
    """Encode one surface (N, 3) + normals (N, 3) → Encoded with z = mean (1, M, C).

    Uses ``model.config.n_points`` points chosen with ``seed`` (all of them if fewer).
    ``query_points`` (M', 3) overrides the FPS choice (token matching, locality).
    """
    dev = _device(model)
    n = model.config.n_points
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(points), n, replace=len(points) < n)
    p = torch.as_tensor(points[idx], dtype=torch.float32, device=dev)[None]       # (1, N, 3)
    nrm = torch.as_tensor(normals[idx], dtype=torch.float32, device=dev)[None]    # (1, N, 3)
    qp = None
    if query_points is not None:
        qp = torch.as_tensor(query_points, dtype=torch.float32, device=dev)[None]  # (1, M', 3)
    return model.encode(p, nrm, query_points=qp, sample=False, query_seed=seed)


def decode_mesh(model: VecSetVAE, z: torch.Tensor, resolution: int = 64,
                anchors: torch.Tensor | None = None, narrow_band: float | None = None
                ) -> trimesh.Trimesh:
    """Latent (1, M, C) → marching-cubes mesh of its SDF on a ``resolution``³ grid.

    ``anchors`` (1, M, 3), the tokens' query points, are required by a local decoder.
    ``narrow_band`` (e.g. ``DEFAULT_NARROW_BAND`` = 0.03) queries the decoder exactly only near
    the surface (:func:`dg3dlab.geometry.grid.evaluate_grid_narrow_band`).
    """
    return sdf_to_mesh(model.sdf_function(z, anchors), resolution, narrow_band=narrow_band)


def ensemble_sdf(model: VecSetVAE, points: np.ndarray, normals: np.ndarray, encodings: int = 1,
                 seed: int = 0) -> Callable[[np.ndarray], np.ndarray]:
    """A numpy SDF (P, 3) → (P,): the mean field of ``encodings`` encodings of one surface.

    Encoding k reads another random point subset and other FPS anchors (seed ``seed + k``), so
    the mean averages out where the tokens happen to sit: a test-time ensemble, at ``encodings``
    times the decoder's cost. ``encodings=1`` is the plain field of :func:`encode_surface`.
    """
    if encodings < 1:
        raise ValueError(f"encodings must be ≥ 1, got {encodings}")
    fields = []
    for k in range(encodings):
        enc = encode_surface(model, points, normals, seed=seed + k)
        fields.append(model.sdf_function(enc.z, enc.query_points))
    if encodings == 1:
        return fields[0]
    return lambda x: np.mean([field(x) for field in fields], axis=0)


def reconstruct(model: VecSetVAE, points: np.ndarray, normals: np.ndarray,
                resolution: int = 64, seed: int = 0, narrow_band: float | None = None,
                encodings: int = 1, level: float = 0.0) -> trimesh.Trimesh:
    """Encode then decode one surface: the VAE's reconstruction as a mesh (``encodings`` > 1:
    of the mean field of that many encodings, :func:`ensemble_sdf`). ``level`` (world units):
    mesh the set SDF = level instead of the surface (> 0 thickens, < 0 thins)."""
    return sdf_to_mesh(ensemble_sdf(model, points, normals, encodings, seed), resolution,
                       narrow_band=narrow_band, level=level)


def decode_token_subset(model: VecSetVAE, points: np.ndarray, normals: np.ndarray,
                        keep: np.ndarray, resolution: int = 64, seed: int = 0
                        ) -> tuple[trimesh.Trimesh | None, np.ndarray]:
    """Token locality (paper Fig. 2(3)): keep only the tokens whose query point satisfies ``keep``.

    ``keep`` is a function (M, 3) → (M,) bool of the query points (e.g. one octant). The shape
    is encoded with only those query points and decoded; tokens describe the space around
    their anchor, so the decoded surface is (mostly) the kept region. Returns the mesh (None
    if nothing is left) and the kept query points.
    """
    full = encode_surface(model, points, normals, seed=seed)
    qp = full.query_points[0].cpu().numpy()
    kept = qp[np.asarray(keep(qp), bool)]
    if len(kept) == 0:
        return None, kept
    enc = encode_surface(model, points, normals, query_points=kept, seed=seed)
    try:
        return decode_mesh(model, enc.z, resolution, enc.query_points), kept
    except ValueError:  # EmptySurfaceError: the field never crosses zero
        return None, kept
