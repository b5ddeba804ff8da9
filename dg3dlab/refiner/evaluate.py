"""Held-out evaluation of a refiner: refined vs fine, coarse vs fine and VAE(coarse) vs fine, with
the metric conventions of :mod:`dg3dlab.metrics`. Each coarse shape takes exactly the user's path
(:func:`~dg3dlab.refiner.sampling.refine_latent`), with no knowledge of the fine shape.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from dg3dlab.data.pairs import PairDataset
from dg3dlab.geometry.grid import EmptySurfaceError
from dg3dlab.metrics import DEFAULT_METRIC_POINTS, Reference, metric_row, metrics_table, summarise
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.model import Refiner
from dg3dlab.refiner.sampling import refine_latent
from dg3dlab.vae.autoencoding import decode_mesh
from dg3dlab.vae.model import VecSetVAE


@dataclass
class FlowEvalReport:
    """Held-out numbers of :func:`evaluate_flow`: the mean metrics ({key: mean}) of the refined,
    coarse and VAE(coarse) meshes against fine, the same per family, the count of empty decodes
    and the :class:`RefineSettings` used (as a dict)."""

    n_shapes: int
    refined: dict
    coarse: dict
    vae_coarse: dict
    per_family: dict = field(default_factory=dict)
    failures: int = 0
    settings: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        """The report as a JSON-ready dict."""
        return {"n_shapes": self.n_shapes, "refined": self.refined, "coarse": self.coarse,
                "vae_coarse": self.vae_coarse, "per_family": self.per_family,
                "failures": self.failures, "settings": self.settings}

    def table(self) -> str:
        """A fixed-width text table of the three rows, with the CD(refined) / CD(coarse) ratio."""
        ratio = self.refined["chamfer_l1"] / max(self.coarse["chamfer_l1"], 1e-12)
        return metrics_table(self.n_shapes, self.failures,
                             {n: getattr(self, n) for n in ("refined", "coarse", "vae_coarse")},
                             f"CD(refined) / CD(coarse) = {ratio:.3f}")


def evaluate_flow(refiner: Refiner, vae: VecSetVAE, data_root, split: str = "heldout",
                  settings: RefineSettings = RefineSettings(), max_shapes: int | None = None,
                  n_points: int = DEFAULT_METRIC_POINTS, progress: bool = True) -> FlowEvalReport:
    """Refined vs fine, coarse vs fine and VAE(coarse) vs fine on the pairs of ``split``.

    Each coarse shape goes through exactly the user's path (:func:`refine_latent` on its stored
    surface samples, with the pair's prompt image): FPS query points on the coarse cloud, no
    knowledge of the fine shape. Decoding uses ``settings.narrow_band`` (exact queries near the
    surface only: ~5× faster than dense, and the dense grid's mesh on the measured shapes); the
    ``vae_coarse`` row is thus a cross-check against ``evaluate_vae``'s dense VAE(coarse).
    """
    dataset = PairDataset(data_root, split)
    n = len(dataset) if max_shapes is None else min(max_shapes, len(dataset))
    items = range(n)
    if progress:
        from tqdm.auto import tqdm
        items = tqdm(items, desc="eval-flow", unit="shape")
    rows: dict[str, list] = {"refined": [], "coarse": [], "vae_coarse": []}
    families, failures = [], 0
    for i in items:
        pair = dataset[i]
        fine = Reference.of(pair.fine_mesh, n_points, seed=i)   # shared by the three rows
        image = pair.image if refiner.uses_image else None
        s = replace(settings, seed=pair.index)
        traj, anchors = refine_latent(refiner, vae, pair.coarse_points, pair.coarse_normals, image, s)
        meshes = {}
        for name, state in (("refined", traj.final), ("vae_coarse", traj.states[0])):
            try:
                z, at = refiner.from_state(state, anchors)
                meshes[name] = decode_mesh(vae, z, s.resolution, at, s.narrow_band)
            except EmptySurfaceError:
                meshes[name] = None
                failures += 1
        meshes["coarse"] = pair.coarse_mesh
        for name, m in meshes.items():
            rows[name].append(metric_row(m, fine))
        families.append(pair.family)

    summary, per_family = summarise(rows, families)
    return FlowEvalReport(n, summary["refined"], summary["coarse"], summary["vae_coarse"],
                          per_family, failures, asdict(settings))
