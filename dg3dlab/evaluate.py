"""Held-out evaluation of the VAE: how much of the fine detail survives encode → decode?

For each held-out pair: VAE(fine) vs fine, coarse vs fine, VAE(coarse) vs fine — IoU,
Chamfer-L1, F-score@0.01 and normal consistency (conventions of :mod:`dg3dlab.metrics`).
``headroom`` = CD-L1(VAE(fine), fine) / CD-L1(coarse, fine): below 1 the VAE keeps detail the
coarse shape lacks, i.e. a refiner working in its latent space has something to gain.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .autoencoding import reconstruct
from .data.pairs import PairDataset
from .geometry.grid import EmptySurfaceError
from .geometry.sdf import MeshSDF
from .metrics import DEFAULT_METRIC_POINTS, compare_meshes
from .models.vae import VecSetVAE

KEYS = ("iou", "chamfer_l1", "fscore", "normal_consistency")


@dataclass
class VAEEvalReport:
    n_shapes: int
    vae_fine: dict
    coarse: dict
    vae_coarse: dict
    headroom: float
    per_family: dict = field(default_factory=dict)
    failures: int = 0

    def as_json(self) -> dict:
        return {"n_shapes": self.n_shapes, "vae_fine": self.vae_fine, "coarse": self.coarse,
                "vae_coarse": self.vae_coarse, "headroom": self.headroom,
                "per_family": self.per_family, "failures": self.failures}

    def table(self) -> str:
        lines = [f"{self.n_shapes} held-out shapes" + (f" ({self.failures} empty decodes)" if self.failures else ""),
                 f"{'':>12s} " + " ".join(f"{k:>18s}" for k in KEYS)]
        for name in ("vae_fine", "coarse", "vae_coarse"):
            row = getattr(self, name)
            lines.append(f"{name:>12s} " + " ".join(f"{row[k]:18.4f}" for k in KEYS))
        lines.append(f"headroom = CD(VAE(fine)) / CD(coarse) = {self.headroom:.3f}")
        return "\n".join(lines)


_WORST = {"iou": 0.0, "chamfer_l1": 0.5, "fscore": 0.0, "normal_consistency": 0.0}


def _metrics(pred, fine, fine_inside, n_points, seed):
    if pred is None:
        return dict(_WORST)
    m = compare_meshes(pred, fine, n_points=n_points, seed=seed, gt_inside=fine_inside)
    return {k: getattr(m, k) for k in KEYS}


def evaluate_vae(model: VecSetVAE, data_root, split: str = "heldout", resolution: int = 64,
                 n_points: int = DEFAULT_METRIC_POINTS, max_shapes: int | None = None,
                 progress: bool = True, narrow_band: float | None = None) -> VAEEvalReport:
    """Metrics of the VAE on the pairs of ``split`` (all of them unless ``max_shapes``).

    ``narrow_band`` (e.g. 0.04) decodes with exact queries near the surface only (several times
    faster; the same metrics to 4 digits on the 86 classroom held-out shapes); None: dense.
    """
    dataset = PairDataset(data_root, split)
    n = len(dataset) if max_shapes is None else min(max_shapes, len(dataset))
    items = range(n)
    if progress:
        from tqdm.auto import tqdm
        items = tqdm(items, desc="eval-vae", unit="shape")
    rows = {"vae_fine": [], "coarse": [], "vae_coarse": []}
    families: list[str] = []
    failures = 0
    for i in items:
        pair = dataset[i]
        fine_inside = MeshSDF(pair.fine_mesh).inside
        recon = {}
        for name, pts, nrm in (("vae_fine", pair.fine_points, pair.fine_normals),
                               ("vae_coarse", pair.coarse_points, pair.coarse_normals)):
            try:
                recon[name] = reconstruct(model, pts, nrm, resolution, seed=pair.index,
                                          narrow_band=narrow_band)
            except EmptySurfaceError:
                recon[name] = None
                failures += 1
        rows["vae_fine"].append(_metrics(recon["vae_fine"], pair.fine_mesh, fine_inside, n_points, i))
        rows["coarse"].append(_metrics(pair.coarse_mesh, pair.fine_mesh, fine_inside, n_points, i))
        rows["vae_coarse"].append(_metrics(recon["vae_coarse"], pair.fine_mesh, fine_inside, n_points, i))
        families.append(pair.family)

    def mean(rs, mask=None):
        sel = [r for r, keep in zip(rs, mask if mask is not None else [True] * len(rs)) if keep]
        return {k: float(np.mean([r[k] for r in sel])) for k in KEYS}

    summary = {name: mean(rs) for name, rs in rows.items()}
    per_family = {}
    for fam in sorted(set(families)):
        mask = [f == fam for f in families]
        per_family[fam] = {name: mean(rs, mask) for name, rs in rows.items()}
    headroom = summary["vae_fine"]["chamfer_l1"] / max(summary["coarse"]["chamfer_l1"], 1e-12)
    return VAEEvalReport(n, summary["vae_fine"], summary["coarse"], summary["vae_coarse"],
                         float(headroom), per_family, failures)
