"""Held-out evaluation of a refiner: refined vs fine, coarse vs fine and VAE(coarse) vs fine, with
the metric conventions of :mod:`dg3dlab.metrics`. Each coarse shape takes exactly the user's path
(:func:`~dg3dlab.refiner.sampling.refine_latent`), with no knowledge of the fine shape, and gets the
out-of-distribution score ``dg3dlab refine`` would give it (:mod:`dg3dlab.refiner.ood`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

from dg3dlab.data.pairs import PairDataset
from dg3dlab.geometry.grid import EmptySurfaceError
from dg3dlab.metrics import DEFAULT_METRIC_POINTS, Reference, metric_row, metrics_table, summarise
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.model import Refiner
from dg3dlab.refiner.ood import (SCORE_NAME, OODCalibration, check_score, resolve_calibration,
                                 score_mesh)
from dg3dlab.refiner.sampling import refine_latent
from dg3dlab.vae.autoencoding import decode_mesh
from dg3dlab.vae.model import VecSetVAE


@dataclass
class FlowEvalReport:
    """What :func:`evaluate_flow` measured on the ``n_shapes`` pairs of ``split`` in ``data``: the
    mean metrics ({key: mean}) of the refined, coarse and VAE(coarse) meshes against fine, the
    same per family, the count of empty decodes, the :class:`RefineSettings` used (as a dict) and
    the out-of-distribution scores (``ood``: name, mean, threshold, how many shapes beyond it, and
    per shape {index, family, score, out_of_distribution, chamfer_l1 of coarse and refined})."""

    n_shapes: int
    refined: dict
    coarse: dict
    vae_coarse: dict
    per_family: dict = field(default_factory=dict)
    failures: int = 0
    settings: dict = field(default_factory=dict)
    split: str = "heldout"
    data: str = ""
    ood: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        """The report as a JSON-ready dict."""
        return {"n_shapes": self.n_shapes, "split": self.split, "data": self.data,
                "refined": self.refined, "coarse": self.coarse,
                "vae_coarse": self.vae_coarse, "per_family": self.per_family,
                "failures": self.failures, "settings": self.settings, "ood": self.ood}

    def table(self) -> str:
        """A fixed-width text table of the three rows, with the CD(refined) / CD(coarse) ratio,
        the shapes and split used and the out-of-distribution scores."""
        ratio = self.refined["chamfer_l1"] / max(self.coarse["chamfer_l1"], 1e-12)
        text = metrics_table(self.n_shapes, self.failures,
                             {n: getattr(self, n) for n in ("refined", "coarse", "vae_coarse")},
                             f"CD(refined) / CD(coarse) = {ratio:.3f}")
        lines = text.splitlines()
        lines[0] = shapes_line(self.n_shapes, self.split, self.data, self.failures)
        if self.ood:
            lines.append(ood_line(self.ood))
        return "\n".join(lines)


def shapes_line(n: int, split: str, data, failures: int = 0) -> str:
    """"86 shapes, split heldout, of runs/pairs-…" (+ the empty decodes): a table's first line."""
    return (f"{n} shapes, split {split}, of {data}"
            + (f" ({failures} empty decodes)" if failures else ""))


def ood_line(ood: dict) -> str:
    """One line on the out-of-distribution scores of an evaluation."""
    if ood.get("threshold") is None:
        return (f"out-of-distribution score ({ood['name']}): mean {ood['mean']:.4f}; no threshold "
                f"({ood.get('calibration', '')})")
    return (f"out-of-distribution score ({ood['name']}): mean {ood['mean']:.4f}; "
            f"{ood['beyond_threshold']} of {len(ood['per_shape'])} shapes beyond the threshold "
            f"{ood['threshold']:.4f}")


def evaluate_flow(refiner: Refiner, vae: VecSetVAE, data_root, split: str | None = "heldout",
                  settings: RefineSettings = RefineSettings(), max_shapes: int | None = None,
                  n_points: int = DEFAULT_METRIC_POINTS, progress: bool = True,
                  calibration: OODCalibration | None | str = "auto",
                  refiner_checkpoint=None) -> FlowEvalReport:
    """Refined vs fine, coarse vs fine and VAE(coarse) vs fine on the pairs of ``split``
    ("train", "heldout", or None / "all": every pair of the folder).

    Each coarse shape goes through exactly the user's path (:func:`refine_latent` on its stored
    surface samples, with the pair's prompt image): FPS query points on the coarse cloud, no
    knowledge of the fine shape. Decoding uses ``settings.narrow_band`` (exact queries near the
    surface only: ~5× faster than dense, and the dense grid's mesh on the measured shapes); the
    ``vae_coarse`` row is thus a cross-check against ``evaluate_vae``'s dense VAE(coarse).
    Each coarse mesh also gets the out-of-distribution score ``dg3dlab refine`` would give it
    (:func:`~dg3dlab.refiner.ood.score_mesh` with ``settings``), checked against ``calibration``
    (:func:`~dg3dlab.refiner.ood.resolve_calibration`; "auto": beside ``refiner_checkpoint``, else
    the shipped one, if made for ``vae``; None: none).
    """
    split = None if split == "all" else split
    dataset = PairDataset(data_root, split)
    n = len(dataset) if max_shapes is None else min(max_shapes, len(dataset))
    cal, note = resolve_calibration(vae, calibration, refiner_checkpoint)
    score_name = cal.score if cal is not None else SCORE_NAME
    items = range(n)
    if progress:
        from tqdm.auto import tqdm
        items = tqdm(items, desc="eval-flow", unit="shape")
    rows: dict[str, list] = {"refined": [], "coarse": [], "vae_coarse": []}
    families, failures, per_shape = [], 0, []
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
        check = check_score(score_mesh(vae, pair.coarse_mesh, settings, score_name), cal, note)
        per_shape.append({"index": pair.index, "family": pair.family, "score": check.score,
                          "out_of_distribution": check.out_of_distribution,
                          "chamfer_l1_coarse": rows["coarse"][-1]["chamfer_l1"],
                          "chamfer_l1_refined": rows["refined"][-1]["chamfer_l1"]})

    summary, per_family = summarise(rows, families)
    scores = [r["score"] for r in per_shape]
    ood = {"name": score_name, "mean": float(sum(scores) / max(len(scores), 1)),
           "threshold": None if cal is None else cal.threshold, "calibration": note,
           "beyond_threshold": sum(r["out_of_distribution"] for r in per_shape),
           "per_shape": per_shape}
    return FlowEvalReport(n, summary["refined"], summary["coarse"], summary["vae_coarse"],
                          per_family, failures, asdict(settings), split or "all", str(data_root), ood)
