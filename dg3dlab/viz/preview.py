"""Pictures of results: a refinement (prompt | input | refined), a VAE evaluation
(fine / VAE(fine) / coarse / VAE(coarse) of a few held-out shapes) and the sheets of
``dg3dlab eval-shapes`` (coarse / refined / VAE(clean) / clean of every shape), rendered the same way."""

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


SHEET_ROWS = (("coarse", "coarse input"), ("refined", "refined"), ("vae_clean", "VAE(clean)"),
              ("clean", "clean shape"))


def render_shape_panels(meshes: dict, folder: str | Path) -> None:
    """Render each of an ``eval-shapes`` case's meshes (:data:`SHEET_ROWS`) to
    ``folder/<measure>.png`` (a blank panel for an empty decode), atomically."""
    import numpy as np
    from PIL import Image

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for key, _ in SHEET_ROWS:
        mesh = meshes[key]
        rgb = (np.full((THREE_QUARTER.resolution,) * 2 + (3,), 255, np.uint8) if mesh is None
               else render_mesh(mesh, THREE_QUARTER).rgb())
        with atomic_path(folder / f"{key}.png") as tmp:
            Image.fromarray(rgb).save(tmp, format="PNG")


def save_shape_sheet(rows: list[dict], folder: str | Path, path: str | Path, title: str,
                     columns: int = 10) -> list[Path]:
    """Picture sheets of ``eval-shapes`` rows (:mod:`dg3dlab.experiments.generalisation`), their
    panels rendered by :func:`render_shape_panels` into ``folder/panels/<shape>``:
    one column per shape, coarse / refined / VAE(clean) / clean as rows, each captioned with its
    CD-L1 to the clean shape; ``columns`` shapes a sheet (``path``, then ``<stem>-2<suffix>``…), as
    PNG or, for a ``.jpg`` path, JPEG (quality 85: a quarter of the PNG's size)."""
    import numpy as np
    from matplotlib.figure import Figure
    from PIL import Image

    from dg3dlab.experiments.generalisation import HURT_RATIO

    drawn = [r for r in rows if "error" not in r and (Path(folder) / "panels" / r["name"]).is_dir()]
    written = []
    for page, start in enumerate(range(0, len(drawn), columns)):
        chunk = drawn[start:start + columns]
        fig = Figure(figsize=(1.75 * max(len(chunk), 2), 7.6))
        axes = fig.subplots(len(SHEET_ROWS), len(chunk), squeeze=False)
        for j, r in enumerate(chunk):
            for i, (key, label) in enumerate(SHEET_ROWS):
                ax = axes[i, j]
                ax.imshow(np.asarray(Image.open(Path(folder) / "panels" / r["name"] / f"{key}.png")))
                ax.set_xticks([])
                ax.set_yticks([])
                if i == 0:
                    ax.set_title(r["name"].replace("_", " "), fontsize=7)
                if key != "clean":
                    note = f"{r[key]['chamfer_l1']:.4f}"
                    if key == "refined":
                        note += f" ({r['ratio']:.2f}×)"
                    ax.set_xlabel(note, fontsize=7, labelpad=2,
                                  color="#b00020" if key == "refined" and r["hurt"] else "black")
                if j == 0:
                    ax.set_ylabel(label, fontsize=8)
        fig.suptitle(f"{title}: CD-L1 to the clean shape (refined: × the coarse input's; red: "
                     f"> {HURT_RATIO}×)", fontsize=8)
        fig.tight_layout(rect=(0, 0, 1, 0.96))
        path = Path(path)
        out = path if page == 0 else path.with_name(f"{path.stem}-{page + 1}{path.suffix}")
        jpeg = path.suffix.lower() in (".jpg", ".jpeg")
        with atomic_path(out) as tmp:
            fig.savefig(tmp, dpi=90, format="jpeg" if jpeg else "png",
                        **({"pil_kwargs": {"quality": 85}} if jpeg else {}))
        written.append(out)
    return written
