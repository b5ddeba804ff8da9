"""The shipped sample pairs in ``data_samples/``: one coarse–fine pair per shape family.

Regenerate with ``dg3dlab samples --out data_samples`` (or ``make samples``). Override the
folder the library reads with the environment variable ``DG3DLAB_SAMPLES``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.core.provenance import git_commit
from dg3dlab.data.config import pair_preset
from dg3dlab.core.errors import DataError
from dg3dlab.geometry.io import save_mesh
from dg3dlab.geometry.render import save_png
from dg3dlab.metrics import compare_meshes
from dg3dlab.data.pairs import make_pair
from dg3dlab.data.shapes import FAMILIES

SAMPLES_ENV = "DG3DLAB_SAMPLES"


def samples_dir() -> Path:
    """The sample folder: $DG3DLAB_SAMPLES, else the repository's ``data_samples/``."""
    env = os.environ.get(SAMPLES_ENV)
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "data_samples"


def default_vae_checkpoint() -> Path:
    """The default classroom VAE, trained on the ten families and composed shapes:
    ``<samples>/checkpoints/vae_classroom_mix.pt``."""
    return samples_dir() / "checkpoints" / "vae_classroom_mix.pt"


def families_vae_checkpoint() -> Path:
    """The classroom VAE trained on the ten families only (the ``local`` ablation protocol's and
    the start of the default one): ``<samples>/checkpoints/vae_classroom.pt``."""
    return samples_dir() / "checkpoints" / "vae_classroom.pt"


def default_paper_vae_checkpoint() -> Path:
    """The shipped classroom VAE with the paper's global decoder (the ``paper`` ablation
    protocol's): ``<samples>/checkpoints/vae_paper_decoder.pt``."""
    return samples_dir() / "checkpoints" / "vae_paper_decoder.pt"


def default_refiner_checkpoint() -> Path:
    """The default classroom refiner (variant ``full``, on the default VAE's latents of families and
    composed shapes): ``<samples>/checkpoints/refiner_classroom_mix.pt``."""
    return samples_dir() / "checkpoints" / "refiner_classroom_mix.pt"


def families_refiner_checkpoint() -> Path:
    """The classroom refiner trained on the ten families only (on :func:`families_vae_checkpoint`'s
    latents): ``<samples>/checkpoints/refiner_classroom.pt``."""
    return samples_dir() / "checkpoints" / "refiner_classroom.pt"


def unseen_meshes() -> dict[str, Path]:
    """Real meshes from *outside* our shape families that need no download: the few that ship
    inside the pyvista wheel (``nut``, ``ant``, ``airplane``; ≤ 2.5 k faces each)."""
    import pyvista.examples as ex

    found = {"nut": ex.nutfile, "ant": ex.antfile, "airplane": ex.planefile}
    return {name: Path(p) for name, p in found.items() if Path(p).is_file()}


@dataclass
class SampleFiles:
    """The files of one sample family: fine and coarse meshes (PLY) and the prompt image (PNG)."""

    family: str
    fine: Path
    coarse: Path
    prompt: Path


def list_samples(root: str | os.PathLike | None = None) -> list[SampleFiles]:
    """The (fine, coarse, prompt) files of every family found in ``root``."""
    root = Path(root) if root else samples_dir()
    if not root.is_dir():
        raise DataError(f"{root}: sample folder not found (set {SAMPLES_ENV} or run `dg3dlab samples`)")
    out = []
    for fine in sorted(root.glob("*_fine.ply")):
        family = fine.name[: -len("_fine.ply")]
        coarse, prompt = root / f"{family}_coarse.ply", root / f"{family}_prompt.png"
        if coarse.exists() and prompt.exists():
            out.append(SampleFiles(family, fine, coarse, prompt))
    if not out:
        raise DataError(f"{root}: no *_fine.ply / *_coarse.ply / *_prompt.png sample triples")
    return out


def export_samples(out_dir: str | os.PathLike, seed: int = 2025, preset: str = "classroom",
                   families: tuple[str, ...] = FAMILIES) -> Path:
    """Make one pair per family with ``seed`` and write its meshes, prompt and a README table."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    config = pair_preset(preset)
    rows = []
    t0 = time.perf_counter()
    for i, family in enumerate(families):
        pair = make_pair(i, seed, config, family=family)
        save_mesh(pair.fine_mesh, out / f"{family}_fine.ply")
        save_mesh(pair.coarse_mesh, out / f"{family}_coarse.ply")
        save_png(pair.image, out / f"{family}_prompt.png")
        m = compare_meshes(pair.coarse_mesh, pair.fine_mesh, seed=i)
        rows.append({"family": family, "fine_faces": len(pair.fine_mesh.faces),
                     "coarse_faces": len(pair.coarse_mesh.faces), "chamfer_l1": m.chamfer_l1,
                     "fscore": m.fscore, "iou": m.iou, "params": pair.params})
    seconds = time.perf_counter() - t0
    manifest = {"command": f"dg3dlab samples --out {out_dir} --seed {seed}", "commit": git_commit(),
                "families": list(families),
                "seed": seed, "preset": preset, "degradation": config.degradation,
                "seconds": round(seconds, 1), "samples": rows}
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=1))
    lines = [
        "# Sample coarse–fine pairs",
        "",
        "One pair per procedural shape family, in the unit box (+y up, front facing +z):",
        "`<family>_fine.ply` (marching cubes of the analytic SDF), `<family>_coarse.ply` (the default",
        f"`{config.degradation}` degradation, an imitation of a sparse-view reconstruction) and",
        "`<family>_prompt.png` (front view of the fine shape, the image prompt).",
        "",
        f"Made by `{manifest['command']}` at commit `{manifest['commit']}` in {seconds:.0f} s.",
        "Metrics: coarse vs fine, 100 k surface points, F-score at τ = 0.01, IoU from winding numbers.",
        "",
        "| family | fine faces | coarse faces | CD-L1 | F@0.01 | IoU |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['family']} | {r['fine_faces']:,} | {r['coarse_faces']:,} | "
                     f"{r['chamfer_l1']:.4f} | {r['fscore']:.3f} | {r['iou']:.3f} |")
    readme = out / "README.md"
    atomic_write_text(readme, "\n".join(lines) + "\n")
    return readme
