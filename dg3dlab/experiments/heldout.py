"""The shapes every ablation row is measured on, and the user's path each row's refiner takes.

:class:`HeldOutSet` holds the evaluation pairs (the development held-out split, or an untouched
test folder), their fine-shape references and multi-view render features, and turns a row's
meshes into per-shape metrics, the Fréchet distance and KID over the 20-view renders.
:func:`refined_mesh` refines one pair exactly as ``dg3dlab refine`` would.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from dg3dlab.core.errors import DataError
from dg3dlab.data.pairs import PairDataset
from dg3dlab.experiments.frechet import MultiViewFeatures, multiview_fd
from dg3dlab.geometry.grid import EmptySurfaceError
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.metrics import KEYS, Reference, metric_row, point_metrics
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.model import Refiner
from dg3dlab.refiner.sampling import refine_latent
from dg3dlab.vae.autoencoding import decode_mesh
from dg3dlab.vae.model import VecSetVAE


def evaluation_pairs(root, split: str | None, limit: int) -> list:
    """The first ``limit`` pairs of ``root`` in ``split`` (None: every pair of the folder, as
    an untouched test folder is used)."""
    ds = PairDataset(root, split)
    if len(ds) == 0:
        raise DataError(f"{root}: no {split or ''} pairs to evaluate on".replace("  ", " "))
    return [ds[i] for i in range(min(limit, len(ds)))]


class HeldOutSet:
    """The evaluation pairs, with what every row is compared against.

    ``eval_root``/``eval_split``: where the shapes come from (default: the development folder's
    held-out split, the first ``cfg.eval_shapes`` of it); the training-curve shapes are always the
    first ``cfg.curve_shapes`` held-out pairs of the *development* folder, so an untouched test
    folder is read only by the final evaluation.
    """

    def __init__(self, data_root, cfg, extractor, eval_root=None, eval_split: str | None = "heldout"):
        self.cfg, self.extractor = cfg, extractor
        self.root = Path(eval_root or data_root)
        self.split = eval_split if eval_root is not None else "heldout"
        self.pairs = evaluation_pairs(self.root, self.split, cfg.eval_shapes)
        self._fine_features = None
        self._references = None
        self.curve_pairs = evaluation_pairs(data_root, "heldout", cfg.curve_shapes)
        self.curve_fine = [sample_surface(p.fine_mesh, cfg.curve_points, seed=1) for p in self.curve_pairs]
        self.curve_coarse_cd = float(np.mean([self._curve_cd(p.coarse_mesh, f)
                                              for p, f in zip(self.curve_pairs, self.curve_fine)]))

    @property
    def fine_features(self) -> MultiViewFeatures:
        """Multi-view render features of the fine shapes, computed on first use and kept."""
        if self._fine_features is None:
            self._fine_features = self._features([p.fine_mesh for p in self.pairs])
        return self._fine_features

    def _features(self, meshes) -> MultiViewFeatures:
        return MultiViewFeatures.of(meshes, self.extractor, self.cfg.fd_resolution, self.cfg.fd_views)

    def _curve_cd(self, mesh, fine) -> float:
        if mesh is None:
            return 0.5
        s = sample_surface(mesh, self.cfg.curve_points, seed=0)
        return point_metrics(s.points, s.normals, fine.points, fine.normals)["chamfer_l1"]

    def evaluate(self, meshes: list) -> tuple[dict, MultiViewFeatures]:
        """Per-shape metric rows + FD and KID of the row's meshes (None = empty decode) vs the
        fine ones; also the row's render features (for intervals over shapes)."""
        if self._references is None:   # the fine side, once for every row and seed
            self._references = [Reference.of(p.fine_mesh, self.cfg.n_points, seed=i)
                                for i, p in enumerate(self.pairs)]
        rows = [metric_row(m, ref) for m, ref in zip(meshes, self._references)]
        # An empty decode renders as background only: it must count, not vanish from the set.
        safe = [m if m is not None else trimesh.Trimesh() for m in meshes]
        features = self._features(safe)
        fd = multiview_fd(features, self.fine_features)
        means = {k: float(np.mean([r[k] for r in rows])) for k in KEYS}
        metrics = {**means, "fd": fd.mean, "failures": sum(m is None for m in meshes),
                   "per_shape": rows, "fd_per_view": fd.per_view}
        kid = getattr(fd, "kid", None)
        if kid is not None:
            metrics["kid"] = float(kid)
        return metrics, features

    def curve_point(self, refiner: Refiner, vae: VecSetVAE, steps: int) -> float:
        """Mean Chamfer-L1 of the refined curve shapes (cheap decode)."""
        was_training = refiner.training
        refiner.eval()
        cds = []
        for p, fine in zip(self.curve_pairs, self.curve_fine):
            cds.append(self._curve_cd(refined_mesh(refiner, vae, p, steps, self.cfg.curve_resolution),
                                      fine))
        refiner.train(was_training)
        return float(np.mean(cds))


def refined_mesh(refiner: Refiner, vae: VecSetVAE, pair, steps: int, resolution: int,
                 noise_level: int = 0, guidance: float = 1.0):
    """One pair through the user's path (coarse surface → flow → decode at the state's anchors),
    with the inference noise level and guidance scale given; None if the decode is empty."""
    settings = RefineSettings(steps=steps, resolution=resolution, seed=pair.index,
                              noise_level=noise_level, guidance=guidance)
    image = pair.image if refiner.uses_image else None
    traj, anchors = refine_latent(refiner, vae, pair.coarse_points, pair.coarse_normals, image, settings)
    try:
        z, at = refiner.from_state(traj.final, anchors)
        return decode_mesh(vae, z, resolution, at, settings.narrow_band)
    except EmptySurfaceError:
        return None
