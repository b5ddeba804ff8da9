"""Models for notebooks and demos: the shipped checkpoints, or tiny ones trained on the spot.

``DG3DLAB_SMOKE=1`` (set by the tests) or a missing checkpoint gives the *smoke* models: 6 smoke
pairs, a VAE trained for seconds and (if asked) a flow trained for seconds — every cell runs, the
shapes are blobs. Otherwise the classroom checkpoints under ``data_samples/checkpoints/``.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

from .data.samples import default_refiner_checkpoint, default_vae_checkpoint


def smoke_mode() -> bool:
    return os.environ.get("DG3DLAB_SMOKE") == "1"


@dataclass
class Models:
    vae: object
    vae_payload: dict
    vae_path: Path
    refiner: object | None
    refiner_payload: dict | None
    refiner_path: Path | None
    name: str              # what a notebook prints: which models these are
    pairs: Path | None     # the smoke pairs, when trained on the spot


def _smoke_pairs(work: Path) -> Path:
    from .config import pair_preset
    from .data.pairs import generate_pairs

    generate_pairs(work / "pairs", 6, seed=0, config=pair_preset("smoke"), progress=False)
    return work / "pairs"


def load_models(with_refiner: bool = True, smoke: bool | None = None) -> Models:
    """The classroom VAE (+ refiner), or smoke ones trained now when ``smoke`` (default:
    :func:`smoke_mode`) or when a shipped checkpoint is missing (with a printed note)."""
    from .refiner import FLOW_TRAIN_PRESETS, build_refiner_from_checkpoint, train_flow
    from .train import build_vae_from_checkpoint, train_vae, vae_presets

    smoke = smoke_mode() if smoke is None else smoke
    vae_path, ref_path = default_vae_checkpoint(), default_refiner_checkpoint()
    missing = [p for p in (vae_path, ref_path if with_refiner else None) if p is not None and not p.exists()]
    if not smoke and not missing:
        vae, vae_payload = build_vae_from_checkpoint(vae_path)
        refiner = ref_payload = None
        if with_refiner:
            refiner, ref_payload = build_refiner_from_checkpoint(ref_path, vae)
        return Models(vae, vae_payload, vae_path, refiner, ref_payload,
                      ref_path if with_refiner else None, "the shipped classroom checkpoints", None)
    if missing and not smoke:
        print(f"note: {', '.join(map(str, missing))} missing — training tiny smoke models instead")
    work = Path(tempfile.mkdtemp(prefix="dg3dlab-smoke-"))
    pairs = _smoke_pairs(work)
    model_cfg, train_cfg = vae_presets("smoke")
    vae_path = train_vae(work / "vae.pt", model_cfg, train_cfg, pairs, progress=False,
                         preset="smoke").checkpoint
    vae, vae_payload = build_vae_from_checkpoint(vae_path)
    refiner = ref_payload = ref_path = None
    if with_refiner:
        ref_path = train_flow(work / "refiner.pt", vae, pairs, FLOW_TRAIN_PRESETS["smoke"],
                              dit_preset="smoke", progress=False).checkpoint
        refiner, ref_payload = build_refiner_from_checkpoint(ref_path, vae)
    return Models(vae, vae_payload, vae_path, refiner, ref_payload, ref_path,
                  "tiny smoke models trained just now (blobby shapes; a check that every cell runs)",
                  pairs)
