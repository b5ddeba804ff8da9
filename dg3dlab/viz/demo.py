"""`make demo`: run the data pipeline on the shipped samples and draw one picture.

For every sample family: load and validate the fine mesh file, normalise it, make its coarse
partner with the default sparse-view degradation (through the mesh's own SDF, as for any user
mesh), measure coarse vs fine, and render prompt | fine | coarse side by side.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dg3dlab.core.atomic import atomic_path, atomic_write_text
from dg3dlab.data.degrade import DEFAULT_DEGRADATION, degrade
from dg3dlab.data.samples import list_samples
from dg3dlab.geometry.io import load_mesh, normalize_mesh
from dg3dlab.geometry.render import Camera, render_mesh
from dg3dlab.metrics import compare_meshes

THREE_QUARTER = Camera(position=(1.25, 0.95, 1.65), fov_deg=36.0, resolution=256)


def _save_grid(fig, axes, row_labels, title: str, picture: Path) -> Path:
    """Label the rows of a (rows × samples) figure, title it and write it atomically."""
    for ax, label in zip(axes[:, 0], row_labels):
        ax.set_ylabel(label, fontsize=9)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0, 1, 0.96))
    with atomic_path(picture) as tmp:
        fig.savefig(tmp, dpi=90)
    return picture


@dataclass
class DemoResult:
    """What :func:`run_demo` wrote (the picture, the metrics JSON), its per-family rows (coarse vs
    fine metrics) and its wall time in seconds."""

    picture: Path
    metrics_path: Path
    rows: list[dict] = field(default_factory=list)
    seconds: float = 0.0

    def summary(self) -> str:
        """A text table of coarse vs fine per family (CD-L1, F-score at 0.01, IoU) and the picture."""
        lines = [f"{'family':>14s}  CD-L1   F@0.01  IoU"]
        for r in self.rows:
            lines.append(f"{r['family']:>14s}  {r['chamfer_l1']:.4f}  {r['fscore']:.3f}  {r['iou']:.3f}")
        lines.append(f"picture: {self.picture}  ({self.seconds:.1f} s)")
        return "\n".join(lines)


def run_demo(samples: str | Path | None, out_dir: str | Path, n_points: int = 50_000) -> DemoResult:
    """The module docstring's run on every family of ``samples`` (None: the shipped samples): writes
    ``demo.png`` (prompt | fine | coarse, one column per family) and ``demo.json`` into ``out_dir``."""
    from matplotlib.figure import Figure
    from PIL import Image

    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    items = list_samples(samples)
    # Families as columns, stages as rows: a wide picture that reads left to right.
    fig = Figure(figsize=(1.9 * len(items), 6.4))
    axes = fig.subplots(3, len(items), squeeze=False)
    rows = []
    for i, s in enumerate(items):
        fine, _ = normalize_mesh(load_mesh(s.fine))
        coarse = degrade(DEFAULT_DEGRADATION, fine, seed=i)
        m = compare_meshes(coarse, fine, n_points=n_points, seed=i)
        rows.append({"family": s.family, "chamfer_l1": m.chamfer_l1, "fscore": m.fscore,
                     "iou": m.iou, "normal_consistency": m.normal_consistency})
        panels = [np.asarray(Image.open(s.prompt).convert("RGB")),
                  render_mesh(fine, THREE_QUARTER).rgb(), render_mesh(coarse, THREE_QUARTER).rgb()]
        titles = [s.family.replace("_", " "), f"{len(fine.faces) / 1000:.0f}k faces",
                  f"F@1% {m.fscore:.2f} · IoU {m.iou:.2f}"]
        for ax, img, title in zip(axes[:, i], panels, titles):
            ax.imshow(img)
            ax.set_title(title, fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    picture = _save_grid(fig, axes, ("prompt image", "fine", f"coarse ({DEFAULT_DEGRADATION})"),
                         "dg3dlab demo: the shipped fine samples and their sparse-view-style coarse "
                         "partners (coarse vs fine: F-score at 1 % of the box, volumetric IoU)",
                         out / "demo.png")
    seconds = time.perf_counter() - t0
    metrics_path = out / "demo.json"
    atomic_write_text(metrics_path, json.dumps({"rows": rows, "seconds": seconds}, indent=1))
    return DemoResult(picture, metrics_path, rows, seconds)


class RefineDemoResult(DemoResult):
    """Rows: family, coarse / refined metrics against fine, seconds per shape."""

    def summary(self) -> str:
        """A text table of coarse → refined CD-L1 and F-score per family, with seconds per shape."""
        lines = [f"{'family':>14s}  CD-L1 coarse → refined   F@0.01 coarse → refined   seconds"]
        for r in self.rows:
            c, f = r["coarse"], r["refined"]
            lines.append(f"{r['family']:>14s}  {c['chamfer_l1']:.4f} → {f['chamfer_l1']:.4f}"
                         f"          {c['fscore']:.3f} → {f['fscore']:.3f}           {r['seconds']:.1f}")
        lines.append(f"meshes and picture in {self.picture.parent} ({self.seconds:.1f} s)")
        return "\n".join(lines)


def run_refine_demo(samples: str | Path | None, out_dir: str | Path, refiner_ckpt: str | Path,
                    vae_ckpt: str | Path, n_points: int = 50_000) -> RefineDemoResult:
    """Refine every shipped coarse sample with the shipped refiner (its own prompt image), write
    ``refined_<family>.ply``, a coarse | refined | fine picture and the metrics against fine."""
    from matplotlib.figure import Figure
    from PIL import Image

    from dg3dlab.geometry.io import save_mesh
    from dg3dlab.pipeline import refine_mesh
    from dg3dlab.refiner.config import RefineSettings
    from dg3dlab.refiner.model import build_refiner_from_checkpoint
    from dg3dlab.vae.train import build_vae_from_checkpoint

    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    vae, _ = build_vae_from_checkpoint(vae_ckpt)
    refiner, _ = build_refiner_from_checkpoint(refiner_ckpt, vae)
    items = list_samples(samples)
    fig = Figure(figsize=(1.9 * len(items), 6.4))
    axes = fig.subplots(3, len(items), squeeze=False)
    rows = []
    for i, s in enumerate(items):
        t_shape = time.perf_counter()
        coarse, fine = load_mesh(s.coarse), load_mesh(s.fine)
        image = np.asarray(Image.open(s.prompt).convert("RGB"))
        result = refine_mesh(refiner, vae, coarse, image, RefineSettings(seed=i))
        save_mesh(result.refined, out / f"refined_{s.family}.ply")
        seconds = time.perf_counter() - t_shape
        metrics = {}
        for name, mesh in (("coarse", coarse), ("refined", result.refined)):
            m = compare_meshes(mesh, fine, n_points=n_points, seed=i)
            metrics[name] = {"chamfer_l1": m.chamfer_l1, "fscore": m.fscore, "iou": m.iou,
                             "normal_consistency": m.normal_consistency}
        rows.append({"family": s.family, **metrics, "seconds": seconds})
        fine_unit, _ = normalize_mesh(fine)
        panels = [(render_mesh(result.input_unit, THREE_QUARTER).rgb(),
                   f"F@1% {metrics['coarse']['fscore']:.2f}"),
                  (render_mesh(result.refined_unit, THREE_QUARTER).rgb(),
                   f"F@1% {metrics['refined']['fscore']:.2f}"),
                  (render_mesh(fine_unit, THREE_QUARTER).rgb(), s.family.replace("_", " "))]
        for ax, (img, title) in zip(axes[:, i], panels):
            ax.imshow(img)
            ax.set_title(title, fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
    picture = _save_grid(fig, axes, ("coarse input", "refined", "fine (target)"),
                         "dg3dlab refine: each shipped coarse sample refined by the shipped classroom "
                         "refiner (F-score at 1 % of the box against the fine shape)",
                         out / "refine.png")
    seconds = time.perf_counter() - t0
    metrics_path = out / "refine.json"
    atomic_write_text(metrics_path, json.dumps({"rows": rows, "seconds": seconds,
                                                "refiner": str(refiner_ckpt)}, indent=1))
    return RefineDemoResult(picture, metrics_path, rows, seconds)
