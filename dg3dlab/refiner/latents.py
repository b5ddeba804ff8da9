"""Latent pairs: every coarse/fine pair encoded once by a VAE with a token-matching strategy.

The flow trains on (z0, z1) = (coarse latent, fine latent) with token i of both anchored at
matched query points (:mod:`dg3dlab.refiner.matching`). Encoding is the expensive part and the
same for every flow run, so the result is cached on disk, one ``.npz`` per (VAE weights, strategy,
matching seed, number of pairs, split), written atomically and reused:
``<pairs>/latents/<vae sha256[:12]>-<strategy>-s<seed>-n<pairs>-<split>.npz``.
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dg3dlab.core.atomic import atomic_write_bytes
from dg3dlab.core.checkpoint import weights_digest
from dg3dlab.core.errors import DataError
from dg3dlab.data.pairs import PairDataset
from dg3dlab.refiner.matching import match_tokens
from dg3dlab.vae.autoencoding import encode_surface
from dg3dlab.vae.model import VecSetVAE

CACHE_FORMAT = 1


@dataclass
class LatentPairs:
    """P encoded pairs. z0/z1 (P, M, C) float32; coarse_queries/fine_queries (P, M, 3);
    images (P, H, W, 3) uint8; indices (P,) pair numbers; families (P,) str;
    match_distance / unique_fraction (P,) the matching statistics of each pair."""

    strategy: str
    split: str
    vae_id: str
    z0: np.ndarray
    z1: np.ndarray
    coarse_queries: np.ndarray
    fine_queries: np.ndarray
    images: np.ndarray
    indices: np.ndarray
    families: np.ndarray
    match_distance: np.ndarray
    unique_fraction: np.ndarray

    def __len__(self) -> int:
        return len(self.z0)

    def token_distance(self) -> np.ndarray:
        """(P, M) ‖z1[i] − z0[i]‖: how far the flow must carry each token."""
        return np.linalg.norm(self.z1 - self.z0, axis=-1)

    def summary(self) -> dict:
        """Size, strategy, split and the mean matching statistics (match distance, unique fraction,
        token distance) with the std of z1, as a JSON-ready dict."""
        return {"n": len(self), "strategy": self.strategy, "split": self.split,
                "mean_match_distance": float(self.match_distance.mean()),
                "mean_unique_fraction": float(self.unique_fraction.mean()),
                "mean_token_distance": float(self.token_distance().mean()),
                "latent_std": float(self.z1.std())}


def cache_path(data_root: str | Path, vae_id: str, strategy: str, split: str) -> Path:
    """The cache file of (VAE ``vae_id``, ``strategy`` key, ``split``):
    ``<data_root>/latents/<vae_id[:12]>-<strategy>-<split>.npz``."""
    return Path(data_root) / "latents" / f"{vae_id[:12]}-{strategy}-{split}.npz"


def _save(path: Path, lp: LatentPairs) -> None:
    header = {"format": CACHE_FORMAT, "strategy": lp.strategy, "split": lp.split, "vae_id": lp.vae_id}
    buffer = io.BytesIO()
    np.savez(buffer, header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
             z0=lp.z0, z1=lp.z1, coarse_queries=lp.coarse_queries, fine_queries=lp.fine_queries,
             images=lp.images, indices=lp.indices, families=lp.families.astype("U32"),
             match_distance=lp.match_distance, unique_fraction=lp.unique_fraction)
    atomic_write_bytes(path, buffer.getvalue())


def _load(path: Path, vae_id: str, strategy: str, split: str) -> LatentPairs | None:
    """The cached latents, or None when absent, unreadable or made by another VAE/strategy."""
    try:
        with np.load(path, allow_pickle=False) as f:
            header = json.loads(f["header"].tobytes().decode())
            if header != {"format": CACHE_FORMAT, "strategy": strategy, "split": split,
                          "vae_id": vae_id}:
                return None
            arrays = {k: f[k] for k in f.files if k != "header"}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):   # damaged: rebuild it
        return None
    return LatentPairs(strategy=strategy, split=split, vae_id=vae_id, **arrays)


@torch.no_grad()
def encode_pairs(vae: VecSetVAE, data_root: str | Path, split: str, strategy: str = "nn",
                 seed: int = 0, max_pairs: int | None = None, progress: bool = True,
                 use_cache: bool = True) -> LatentPairs:
    """Encode the pairs of ``split`` with ``strategy`` (cached on disk unless ``use_cache=False``).

    Token matching uses the pair's index mixed with ``seed`` for the random + FPS stage, so each
    pair's query points are reproducible. Latents are the posterior means.
    """
    vae_id = weights_digest(vae)
    dataset = PairDataset(data_root, split)
    n = len(dataset) if max_pairs is None else min(max_pairs, len(dataset))
    if n == 0:
        raise DataError(f"{data_root}: no pairs in the {split!r} split")
    path = cache_path(data_root, vae_id, f"{strategy}-s{seed}-n{n}", split)
    if use_cache:
        cached = _load(path, vae_id, strategy, split)
        if cached is not None:
            return cached
    items = range(n)
    if progress:
        from tqdm.auto import tqdm
        items = tqdm(items, desc=f"encode pairs ({strategy})", unit="pair", leave=False)
    cols: dict[str, list] = {k: [] for k in ("z0", "z1", "coarse_queries", "fine_queries", "images",
                                             "indices", "families", "match_distance",
                                             "unique_fraction")}
    m = vae.config.n_tokens
    for i in items:
        pair = dataset[i]
        match = match_tokens(pair.fine_points, pair.coarse_points, m, strategy,
                             vae.config.oversample, seed=[seed, pair.index])
        fine = encode_surface(vae, pair.fine_points, pair.fine_normals, match.fine_queries,
                              seed=pair.index)
        coarse = encode_surface(vae, pair.coarse_points, pair.coarse_normals, match.coarse_queries,
                                seed=pair.index)
        cols["z1"].append(fine.z[0].float().cpu().numpy())
        cols["z0"].append(coarse.z[0].float().cpu().numpy())
        cols["fine_queries"].append(match.fine_queries)
        cols["coarse_queries"].append(match.coarse_queries)
        cols["images"].append(pair.image)
        cols["indices"].append(pair.index)
        cols["families"].append(pair.family)
        cols["match_distance"].append(match.mean_distance)
        cols["unique_fraction"].append(match.unique_fraction)
    arrays = {k: np.asarray(v) for k, v in cols.items()}
    arrays["z0"], arrays["z1"] = arrays["z0"].astype(np.float32), arrays["z1"].astype(np.float32)
    lp = LatentPairs(strategy=strategy, split=split, vae_id=vae_id, **arrays)
    if use_cache:
        _save(path, lp)
    return lp
