"""What decoding at the coarse anchors costs: the refiner's ceiling, on the held-out pairs.

    .venv/bin/python research/anchor_ceiling.py [--vae VAE] [--data PAIRS] [--shapes N]   # ~13 min for all 86

The classroom VAE decodes locally: each SDF query reads its nearest tokens *by anchor* (the query
point a token was encoded at). Token matching pairs token i of the fine latent z1 (anchored at a
fine FPS point) with token i of the coarse latent z0 (anchored at that point's nearest coarse-cloud
point), and a refined latent is decoded at the coarse anchors — the fine ones are unknown at
inference. This probe decodes the *true* fine latent z1 at its own anchors and at the coarse ones
(and z0 at the coarse ones), 64³ narrow band, and prints Chamfer-L1 / F@0.01 against the fine mesh
(100 k points) next to the coarse input's: even a perfect flow cannot beat "z1 at coarse anchors".
"""

import argparse

import numpy as np
import torch

from dg3dlab.data.pairs import PairDataset
from dg3dlab.data.samples import default_vae_checkpoint
from dg3dlab.geometry.grid import EmptySurfaceError
from dg3dlab.metrics import DEFAULT_METRIC_POINTS, Reference, metric_row
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.latents import encode_pairs
from dg3dlab.vae.autoencoding import decode_mesh
from dg3dlab.vae.train import build_vae_from_checkpoint

ROWS = ("z1 at the fine anchors (= VAE(fine))", "z1 at the coarse anchors (perfect flow)",
        "z0 at the coarse anchors (= VAE(coarse))")


def decoded(vae, z, anchors, settings):
    """The marched mesh of latent z (1, M, C) at ``anchors`` (1, M, 3), or None when empty."""
    try:
        return decode_mesh(vae, z, settings.resolution, anchors, settings.narrow_band)
    except EmptySurfaceError:
        return None


def measure(vae, data: str, shapes: int | None, settings: RefineSettings, points: int):
    """row name → the metric rows of the first ``shapes`` held-out pairs; and the mean distance
    between each fine anchor and its matched coarse one."""
    lp = encode_pairs(vae, data, "heldout", "nn", seed=0, progress=False)
    pairs = PairDataset(data, "heldout")
    n = len(lp) if shapes is None else min(shapes, len(lp))
    rows: dict[str, list] = {name: [] for name in ROWS + ("coarse input",)}
    shift = []
    for i in range(n):
        pair = pairs[i]
        assert pair.index == lp.indices[i]
        fine = Reference.of(pair.fine_mesh, points, seed=i)
        z0, z1 = torch.from_numpy(lp.z0[i])[None], torch.from_numpy(lp.z1[i])[None]    # (1, M, C)
        fine_q = torch.from_numpy(lp.fine_queries[i])[None]                          # (1, M, 3)
        coarse_q = torch.from_numpy(lp.coarse_queries[i])[None]                      # (1, M, 3)
        shift.append(float((fine_q - coarse_q).norm(dim=-1).mean()))
        for name, z, anchors in zip(ROWS, (z1, z1, z0), (fine_q, coarse_q, coarse_q)):
            rows[name].append(metric_row(decoded(vae, z, anchors, settings), fine))
        rows["coarse input"].append(metric_row(pair.coarse_mesh, fine))
    return rows, float(np.mean(shift))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--vae", default=str(default_vae_checkpoint()), help="VAE checkpoint")
    parser.add_argument("--data", default="runs/pairs-classroom-s0", help="pair folder")
    parser.add_argument("--shapes", type=int, default=None, help="first N held-out pairs (default: all)")
    parser.add_argument("--resolution", type=int, default=64, help="marching-cubes grid (default: 64)")
    parser.add_argument("--points", type=int, default=DEFAULT_METRIC_POINTS, help="metric samples")
    args = parser.parse_args()

    vae, _ = build_vae_from_checkpoint(args.vae)
    rows, shift = measure(vae, args.data, args.shapes, RefineSettings(resolution=args.resolution),
                          args.points)
    print(f"{len(rows['coarse input'])} held-out pairs; mean distance fine anchor ↔ matched coarse "
          f"anchor {shift:.4f}")
    coarse_cd = np.mean([r["chamfer_l1"] for r in rows["coarse input"]])
    for name, r in rows.items():
        cd = np.mean([x["chamfer_l1"] for x in r])
        print(f"   {name:<42} CD-L1 {cd:.5f} ({cd / coarse_cd:.3f} × coarse)  "
              f"F@0.01 {np.mean([x['fscore'] for x in r]):.3f}")


if __name__ == "__main__":
    main()
