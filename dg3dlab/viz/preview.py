"""Pictures of results: a refinement (prompt | input | refined) and a VAE evaluation
(fine / VAE(fine) / coarse / VAE(coarse) of a few held-out shapes), rendered the same way."""

from __future__ import annotations

from pathlib import Path

from dg3dlab.core.atomic import atomic_path
from dg3dlab.geometry.render import render_mesh
from dg3dlab.viz.demo import THREE_QUARTER, _save_grid


def save_refine_preview(result, path: str | Path, title: str | None = None) -> Path:
    """Write a PNG of ``result`` (a :class:`dg3dlab.pipeline.RefineResult`) atomically."""
    from matplotlib.figure import Figure

    panels = []
    if result.image is not None:
        panels.append((result.image, f"prompt ({result.image_source})"))
    panels.append((render_mesh(result.input_unit, THREE_QUARTER).rgb(),
                   f"input · {len(result.input_unit.faces) / 1000:.0f}k faces"))
    panels.append((render_mesh(result.refined_unit, THREE_QUARTER).rgb(),
                   f"refined · {len(result.refined_unit.faces) / 1000:.0f}k faces"))
    fig = Figure(figsize=(3.0 * len(panels), 3.3))
    axes = fig.subplots(1, len(panels), squeeze=False)
    for ax, (img, label) in zip(axes[0], panels):
        ax.imshow(img)
        ax.set_title(label, fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    steps = len(result.trajectory.times) - 1
    fig.suptitle(title or f"dg3dlab refine: {steps} flow steps from the input's latent", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    return path


VAE_PREVIEW_ROWS = (("fine", "fine (target)"), ("vae_fine", "VAE(fine)"), ("coarse", "coarse input"),
                    ("vae_coarse", "VAE(coarse)"))


def save_vae_preview(report, path: str | Path, title: str | None = None) -> Path:
    """Write a PNG of the kept examples of ``report`` (a :class:`dg3dlab.vae.evaluate.VAEEvalReport`
    made with ``keep_examples``): shapes as columns, fine / VAE(fine) / coarse / VAE(coarse) as
    rows, each captioned below with its Chamfer-L1 to the fine shape. Written atomically."""
    import numpy as np
    from matplotlib.figure import Figure

    if not report.examples:
        raise ValueError("the report kept no examples (evaluate_vae(..., keep_examples=K))")
    cols = len(report.examples)
    fig = Figure(figsize=(1.9 * cols, 8.2))
    axes = fig.subplots(len(VAE_PREVIEW_ROWS), cols, squeeze=False)
    for j, ex in enumerate(report.examples):
        for i, (key, _) in enumerate(VAE_PREVIEW_ROWS):
            ax, mesh = axes[i, j], ex["meshes"][key]
            if key == "fine":   # the column's name above it; each panel's distance right below it
                ax.set_title(ex["family"].replace("_", " "), fontsize=8)
            if mesh is None:   # an empty decode
                ax.imshow(np.ones((8, 8, 3)))
                ax.set_xlabel("empty decode", fontsize=8)
            else:
                ax.imshow(render_mesh(mesh, THREE_QUARTER).rgb())
                if key != "fine":
                    ax.set_xlabel(f"CD-L1 {ex['chamfer_l1'][key]:.4f}", fontsize=8, labelpad=2)
            ax.set_xticks([])
            ax.set_yticks([])
    return _save_grid(fig, axes, [label for _, label in VAE_PREVIEW_ROWS],
                      title or f"dg3dlab eval-vae: {cols} held-out shapes (Chamfer-L1 to the fine "
                               f"shape; held-out mean VAE(fine) {report.vae_fine['chamfer_l1']:.4f}, "
                               f"IoU {report.vae_fine['iou']:.3f})", Path(path))
