"""Which pair folder a run reads: a folder the user named, or the one its training config names,
made (or reused) under ``runs/``."""

from __future__ import annotations

from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any, Mapping

from dg3dlab.data.config import pair_preset
from dg3dlab.data.pairs import generate_pairs, read_pair_manifest

RUNS = Path("runs")   # where pair folders are made when none is named (relative to the working directory)


def pair_folder(preset_name: str, n: int, seed: int, data: str | Path | None = None, workers: int = 1,
                quiet: bool = False, only_split: str | None = None) -> Path:
    """The pair folder to use: ``data`` if given (it must hold pairs: a typo must not start making
    them), else ``runs/pairs-<preset>-s<seed>``, made or grown to ``n`` pairs when it has fewer.

    One folder per (preset, seed): pair i depends only on (seed, i), so a smaller or larger request
    reuses every pair already made. A folder's manifest never shrinks: a smaller request (the
    lecture preset's 400 pairs in the classroom preset's 800-pair folder) reuses it and reads only
    its first ``n`` pairs. ``only_split="heldout"`` makes only the held-out pairs of a new folder.
    """
    if data:
        read_pair_manifest(data)
        return Path(data)
    root = RUNS / f"pairs-{preset_name}-s{seed}"
    if (root / "manifest.json").exists():
        held = read_pair_manifest(root)
        if held["n"] >= n and held.get("only_split") in (None, only_split):
            return root
    generate_pairs(root, n, seed=seed, config=pair_preset(preset_name), workers=workers,
                   progress=not quiet, only_split=only_split)
    return root


def training_pairs(train_config: Mapping[str, Any] | Any, data: str | Path | None = None,
                   workers: int = 1, quiet: bool = False, only_split: str | None = None) -> Path:
    """The pair folder of a training config — a ``VAETrainConfig`` or the ``train_config`` dict
    stored in a checkpoint — through :func:`pair_folder` (its ``data_preset``, ``n_pairs`` and
    ``data_seed``); ``data`` given: that folder instead."""
    tc = asdict(train_config) if is_dataclass(train_config) else train_config
    return pair_folder(tc["data_preset"], tc["n_pairs"], tc["data_seed"], data, workers, quiet,
                       only_split)
