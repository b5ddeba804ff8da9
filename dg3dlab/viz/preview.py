"""Pictures of a refinement: prompt | input | refined, rendered the same way side by side."""

from __future__ import annotations

from pathlib import Path

from .._atomic import atomic_path
from ..geometry.render import render_mesh
from .demo import THREE_QUARTER


def save_refine_preview(result, path: str | Path, title: str | None = None) -> Path:
    """Write a PNG of ``result`` (a :class:`dg3dlab.refine.RefineResult`) atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = []
    if result.image is not None:
        panels.append((result.image, f"prompt ({result.image_source})"))
    panels.append((render_mesh(result.input_unit, THREE_QUARTER).rgb(),
                   f"input · {len(result.input_unit.faces) / 1000:.0f}k faces"))
    panels.append((render_mesh(result.refined_unit, THREE_QUARTER).rgb(),
                   f"refined · {len(result.refined_unit.faces) / 1000:.0f}k faces"))
    fig, axes = plt.subplots(1, len(panels), figsize=(3.0 * len(panels), 3.3), squeeze=False)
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
    plt.close(fig)
    return path
