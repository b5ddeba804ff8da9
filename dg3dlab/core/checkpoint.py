"""Checkpoints: written atomically, checked on load.

A checkpoint is one ``torch.save`` dict with a ``kind`` ("vae", …), a ``format`` number, the
model config (as a dict), weights and — for resumable training checkpoints — the optimiser,
scheduler, step, history and elapsed seconds. A payload checksum (sha256 of the weights) is
stored beside the weights and verified on load, so a damaged file is never used silently.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
from typing import Any

import torch

from dg3dlab.core.atomic import atomic_path
from dg3dlab.core.errors import CheckpointError

CHECKPOINT_FORMAT = 1


def _digest(state_dict: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for name in sorted(state_dict):
        t = state_dict[name].detach().cpu().contiguous().reshape(-1)   # 0-d tensors too
        h.update(name.encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (must hold 'kind' and 'model') atomically, with a weights checksum."""
    payload = dict(payload, format=CHECKPOINT_FORMAT, model_sha256=_digest(payload["model"]))
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(buffer.getvalue())
            f.flush()
            os.fsync(f.fileno())
    return path


def load_checkpoint(path: str | os.PathLike, kind: str, map_location: str | torch.device = "cpu",
                    required: tuple[str, ...] = ()) -> dict[str, Any]:
    """Read and verify a checkpoint of ``kind`` holding the ``required`` entries; raise
    CheckpointError with one line if unusable (UsageError for a device torch cannot use)."""
    from dg3dlab.core.hardware import check_device

    check_device(str(map_location))
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: checkpoint not found")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged zip/pickle
        raise CheckpointError(f"{path}: corrupt or unreadable checkpoint ({type(exc).__name__})") from None
    if not isinstance(payload, dict) or "model" not in payload:
        raise CheckpointError(f"{path}: not a dg3dlab checkpoint")
    if payload.get("kind") != kind:
        raise CheckpointError(f"{path}: a {payload.get('kind')!r} checkpoint, expected {kind!r}")
    if payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {payload.get('format')}, expected {CHECKPOINT_FORMAT}")
    if _digest(payload["model"]) != payload.get("model_sha256"):
        raise CheckpointError(f"{path}: weights do not match their checksum (damaged file)")
    missing = [key for key in required if key not in payload]
    if missing:
        raise CheckpointError(f"{path}: this {kind} checkpoint lacks {', '.join(missing)} "
                              f"(made by another version of dg3dlab?)")
    return payload


def load_state_strict(model: torch.nn.Module, state: dict[str, torch.Tensor], path: str | os.PathLike) -> None:
    """``model.load_state_dict`` with a one-line error when shapes or names differ."""
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise CheckpointError(f"{path}: weights do not fit this model configuration ({first})") from None


def weights_digest(model: torch.nn.Module) -> str:
    """sha256 of a model's weights (the checksum stored in its checkpoints): identifies a model."""
    return _digest(model.state_dict())
