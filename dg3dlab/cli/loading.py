"""The checkpoints and pair folders the ``dg3dlab`` commands work with: a checkpoint named on
the command line, else the shipped one."""

from __future__ import annotations

from pathlib import Path

from dg3dlab.data.samples import default_refiner_checkpoint, default_vae_checkpoint
from dg3dlab.refiner.model import build_refiner_from_checkpoint
from dg3dlab.vae.train import build_vae_from_checkpoint


def load_vae(path: str | None, device: str = "cpu"):
    """The VAE of checkpoint ``path`` (default: the shipped one) → (model, payload, path)."""
    ckpt = Path(path) if path else default_vae_checkpoint()
    model, payload = build_vae_from_checkpoint(ckpt, device=device)
    return model, payload, ckpt


def load_refiner(path: str | None, vae_path: str | None, device: str = "cpu"):
    """A refiner checkpoint and the VAE it works in (defaults: the shipped ones) → (refiner,
    payload, vae, vae payload, refiner path)."""
    vae, vae_payload, _ = load_vae(vae_path, device)
    ckpt = Path(path) if path else default_refiner_checkpoint()
    refiner, payload = build_refiner_from_checkpoint(ckpt, vae, device=device)
    return refiner, payload, vae, vae_payload, ckpt


def only_split(split: str) -> str | None:
    """The split a pair folder made on the spot needs: only the held-out pairs for ``heldout``."""
    return "heldout" if split == "heldout" else None
