"""Held-out evaluation of the VAE: how much of the fine detail survives encode → decode?

For each held-out pair: VAE(fine) vs fine, coarse vs fine, VAE(coarse) vs fine — IoU,
Chamfer-L1, F-score@0.01 and normal consistency (conventions of :mod:`dg3dlab.metrics`).
``headroom`` = CD-L1(VAE(fine), fine) / CD-L1(coarse, fine): below 1 the VAE keeps detail the
coarse shape lacks, i.e. a refiner working in its latent space has something to gain.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dg3dlab.data.pairs import PairDataset
from dg3dlab.geometry.grid import EmptySurfaceError
from dg3dlab.metrics import (
    DEFAULT_METRIC_POINTS,
    Reference,
    metric_row,
    metrics_table,
    summarise,
)
from dg3dlab.vae.autoencoding import reconstruct
from dg3dlab.vae.model import VecSetVAE


@dataclass
class VAEEvalReport:
    """What :func:`evaluate_vae` measured, each row against the fine mesh.

    n_shapes:   pairs evaluated
    vae_fine, coarse, vae_coarse: mean metrics of VAE(fine), the coarse mesh and VAE(coarse)
                ({metric: mean}, keys of :data:`dg3dlab.metrics.KEYS`)
    headroom:   CD-L1(VAE(fine)) / CD-L1(coarse) (below 1: the VAE keeps detail the coarse lacks)
    per_family: the same means per shape family ({family: {row: {metric: mean}}})
    failures:   reconstructions that decoded to no surface
    split, data: which pairs: "train", "heldout" or "all", of the pair folder ``data``
    """

    n_shapes: int
    vae_fine: dict
    coarse: dict
    vae_coarse: dict
    headroom: float
    per_family: dict = field(default_factory=dict)
    failures: int = 0
    split: str = "heldout"
    data: str = ""
    # kept meshes of a few shapes (one per family, first met) for a picture; not in as_json:
    # [{"family", "index", "meshes": {"fine", "vae_fine", "coarse", "vae_coarse"}, "chamfer_l1": {…}}]
    examples: list = field(default_factory=list, repr=False)

    def as_json(self) -> dict:
        """The report as a JSON-ready dict (without ``examples``)."""
        return {"n_shapes": self.n_shapes, "split": self.split, "data": self.data,
                "vae_fine": self.vae_fine, "coarse": self.coarse,
                "vae_coarse": self.vae_coarse, "headroom": self.headroom,
                "per_family": self.per_family, "failures": self.failures}

    def table(self) -> str:
        """A fixed-width text table of the three rows, with the shapes and split used first and
        the headroom as footer."""
        text = metrics_table(self.n_shapes, self.failures,
                             {n: getattr(self, n) for n in ("vae_fine", "coarse", "vae_coarse")},
                             f"headroom = CD(VAE(fine)) / CD(coarse) = {self.headroom:.3f}")
        lines = text.splitlines()
        lines[0] = (f"{self.n_shapes} shapes, split {self.split}, of {self.data}"
                    + (f" ({self.failures} empty decodes)" if self.failures else ""))
        return "\n".join(lines)



def evaluate_vae(model: VecSetVAE, data_root, split: str | None = "heldout", resolution: int = 64,
                 n_points: int = DEFAULT_METRIC_POINTS, max_shapes: int | None = None,
                 progress: bool = True, narrow_band: float | None = None,
                 keep_examples: int = 0, encodings: int = 1, level: float = 0.0) -> VAEEvalReport:
    """Metrics of the VAE on the pairs of ``split`` ("train", "heldout", or None / "all": every
    pair of the folder; all of them unless ``max_shapes``).

    ``narrow_band`` (e.g. 0.03) decodes with exact queries near the surface only (several times
    faster; :func:`dg3dlab.geometry.grid.evaluate_grid_narrow_band`); None: dense.
    ``keep_examples``: keep the meshes of up to this many shapes, one per family (for
    :func:`dg3dlab.viz.preview.save_vae_preview`).
    ``encodings`` > 1: each reconstruction meshes the mean field of that many encodings
    (:func:`dg3dlab.vae.autoencoding.ensemble_sdf`), at that many times the decoding cost.
    ``level`` (world units): mesh each decoded field's level set SDF = level, not its zero set
    (a test of whether the decoder's surfaces sit off zero, e.g. thin walls decoded too thin).
    """
    split = None if split == "all" else split
    dataset = PairDataset(data_root, split)
    n = len(dataset) if max_shapes is None else min(max_shapes, len(dataset))
    items = range(n)
    if progress:
        from tqdm.auto import tqdm
        items = tqdm(items, desc="eval-vae", unit="shape")
    rows = {"vae_fine": [], "coarse": [], "vae_coarse": []}
    families: list[str] = []
    failures = 0
    examples: list[dict] = []
    for i in items:
        pair = dataset[i]
        fine = Reference.of(pair.fine_mesh, n_points, seed=i)   # shared by the three rows
        recon = {}
        for name, pts, nrm in (("vae_fine", pair.fine_points, pair.fine_normals),
                               ("vae_coarse", pair.coarse_points, pair.coarse_normals)):
            try:
                recon[name] = reconstruct(model, pts, nrm, resolution, seed=pair.index,
                                          narrow_band=narrow_band, encodings=encodings,
                                          level=level)
            except EmptySurfaceError:
                recon[name] = None
                failures += 1
        rows["vae_fine"].append(metric_row(recon["vae_fine"], fine))
        rows["coarse"].append(metric_row(pair.coarse_mesh, fine))
        rows["vae_coarse"].append(metric_row(recon["vae_coarse"], fine))
        if len(examples) < keep_examples and pair.family not in {e["family"] for e in examples}:
            examples.append({"family": pair.family, "index": pair.index,
                             "meshes": {"fine": pair.fine_mesh, "vae_fine": recon["vae_fine"],
                                        "coarse": pair.coarse_mesh, "vae_coarse": recon["vae_coarse"]},
                             "chamfer_l1": {name: rows[name][-1]["chamfer_l1"] for name in rows}})
        families.append(pair.family)

    summary, per_family = summarise(rows, families)
    headroom = summary["vae_fine"]["chamfer_l1"] / max(summary["coarse"]["chamfer_l1"], 1e-12)
    return VAEEvalReport(n, summary["vae_fine"], summary["coarse"], summary["vae_coarse"],
                         float(headroom), per_family, failures, split or "all", str(data_root),
                         examples)
