"""Models for notebooks and demos: the shipped checkpoints, or tiny ones trained on the spot.

``DG3DLAB_SMOKE=1`` (set by the tests) or a missing checkpoint gives the *smoke* models: 6 smoke
pairs, a VAE trained for seconds and (if asked) a flow trained for seconds — every cell runs, the
shapes are blobs. Otherwise the classroom checkpoints under ``data_samples/checkpoints/``.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

from dg3dlab.data.config import pair_preset
from dg3dlab.data.pairs import generate_pairs
from dg3dlab.data.samples import default_refiner_checkpoint, default_vae_checkpoint
from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS
from dg3dlab.refiner.model import build_refiner_from_checkpoint
from dg3dlab.refiner.train import train_flow
from dg3dlab.vae.config import vae_presets
from dg3dlab.vae.train import build_vae_from_checkpoint, train_vae


def smoke_mode() -> bool:
    """True when ``DG3DLAB_SMOKE=1``: notebooks and demos then use the tiny smoke models."""
    return os.environ.get("DG3DLAB_SMOKE") == "1"


@dataclass
class Models:
    """The models a notebook uses, their checkpoints' payloads and paths, and what they are."""

    vae: object
    vae_payload: dict
    vae_path: Path
    refiner: object | None
    refiner_payload: dict | None
    refiner_path: Path | None
    name: str              # what a notebook prints: which models these are
    pairs: Path | None     # the smoke pairs, when trained on the spot


def smoke_setup(folder: str | Path, progress: bool = False,
                decoder: str | None = None) -> tuple[Path, Path]:
    """Smoke pairs and a smoke VAE trained on them, inside ``folder`` → (pair folder, VAE
    checkpoint): 6 pairs of the ``smoke`` pair preset with data seed 0 (pairs 0–2, 4, 5 train,
    pair 3 is the held-out one) and the ``smoke`` VAE preset, seconds on a CPU. ``decoder``
    "global" (the preset's, None) or "local" (the ablation's ``local`` protocol needs it: the
    smoke VAE with the classroom decoder's attention, its own checkpoint ``vae-local.pt``).
    What is already there is reused."""
    folder = Path(folder)
    model_cfg, train_cfg = vae_presets("smoke")
    if decoder not in (None, model_cfg.decoder_attention):
        model_cfg = replace(model_cfg, decoder_attention=decoder)
    pairs = folder / "pairs"
    kind = model_cfg.decoder_attention
    vae = folder / ("vae.pt" if kind == "global" else f"vae-{kind}.pt")
    if not (pairs / "manifest.json").exists():
        generate_pairs(pairs, 6, seed=0, config=pair_preset("smoke"), progress=progress)
    if not vae.exists():
        train_vae(vae, model_cfg, train_cfg, pairs, progress=progress, preset="smoke")
    return pairs, vae


def load_models(with_refiner: bool = True, smoke: bool | None = None) -> Models:
    """The classroom VAE (+ refiner), or smoke ones trained now when ``smoke`` (default:
    :func:`smoke_mode`) or when a shipped checkpoint is missing (with a printed note)."""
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
    pairs, vae_path = smoke_setup(work)
    vae, vae_payload = build_vae_from_checkpoint(vae_path)
    refiner = ref_payload = ref_path = None
    if with_refiner:
        ref_path = train_flow(work / "refiner.pt", vae, pairs, FLOW_TRAIN_PRESETS["smoke"],
                              dit_preset="smoke", progress=False).checkpoint
        refiner, ref_payload = build_refiner_from_checkpoint(ref_path, vae)
    return Models(vae, vae_payload, vae_path, refiner, ref_payload, ref_path,
                  "tiny smoke models trained just now (blobby shapes; a check that every cell runs)",
                  pairs)
