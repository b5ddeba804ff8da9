"""Does the local decoder's SDF jump where a query's k nearest tokens change?

    .venv/bin/python research/field_jumps.py [--vae data_samples/checkpoints/vae_classroom.pt] [--shapes 6]

For each of the first ``--shapes`` held-out pairs: ``--points`` (20 000) points near the fine surface (surface
samples + N(0, 0.005) noise), each moved 2e-4 in a random direction. The field's change over that
step is compared where the step changes the query's k nearest anchors and where it does not: a
continuous field changes by about the same there; a jump shows as a much larger change. Prints a
line per shape and adds it to ``results/vae-levers/field_jumps.json`` (``--results``; keyed by
checkpoint).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.core.provenance import git_commit, machine
from dg3dlab.data.pairs import PairDataset
from dg3dlab.nn.attention import knn_index
from dg3dlab.vae.autoencoding import encode_surface
from dg3dlab.vae.train import build_vae_from_checkpoint

STEP = 2e-4


def field_jumps(vae: str, data: str, shapes: int, points: int = 20_000, seed: int = 0) -> dict:
    """The field's change over a step of STEP where it changes a query's k nearest anchors and
    where it does not, per shape and over all of them."""
    model, _ = build_vae_from_checkpoint(vae)
    if not model.local:
        raise SystemExit(f"{vae}: a global decoder reads every token; nothing can switch")
    k = model.config.decoder_neighbours
    dataset = PairDataset(data, "heldout")
    rng = np.random.default_rng(seed)
    rows, switch_all, same_all = [], [], []
    for i in range(min(shapes, len(dataset))):
        pair = dataset[i]
        enc = encode_surface(model, pair.fine_points, pair.fine_normals, seed=pair.index)
        field = model.sdf_function(enc.z, enc.query_points)
        x = pair.fine_points[rng.choice(len(pair.fine_points), points)]
        x = (x + rng.normal(0, 0.005, x.shape)).astype(np.float32)               # (P, 3)
        u = rng.normal(size=x.shape)
        y = (x + STEP * u / np.linalg.norm(u, axis=1, keepdims=True)).astype(np.float32)
        change = np.abs(field(x) - field(y))                                      # (P,)
        nearest = [np.sort(knn_index(torch.from_numpy(p)[None], enc.query_points, k)[0].numpy(), 1)
                   for p in (x, y)]
        switched = (nearest[0] != nearest[1]).any(1)                              # (P,)
        switch_all.append(change[switched]); same_all.append(change[~switched])
        rows.append({"family": pair.family, "switched_share": float(switched.mean()),
                     "mean_change_switched": float(change[switched].mean()),
                     "mean_change_same": float(change[~switched].mean())})
        print(f"{pair.family}: {switched.mean():.1%} of steps change the {k} nearest; mean |Δsdf| "
              f"{change[switched].mean():.2e} there, {change[~switched].mean():.2e} elsewhere", flush=True)
    switch, same = np.concatenate(switch_all), np.concatenate(same_all)
    summary = {"mean_change_switched": float(switch.mean()), "mean_change_same": float(same.mean()),
               "ratio": float(switch.mean() / same.mean()), "n_switched": int(len(switch)),
               "n_same": int(len(same))}
    print(f"all: {summary['mean_change_switched']:.2e} vs {summary['mean_change_same']:.2e} "
          f"({summary['ratio']:.1f}×)")
    return {"vae": vae, "step": STEP, "shapes": rows, **summary}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--vae", default="data_samples/checkpoints/vae_classroom.pt", help="VAE checkpoint")
    parser.add_argument("--data", default="runs/pairs-classroom-s0", help="pair folder")
    parser.add_argument("--shapes", type=int, default=6, help="first N held-out pairs")
    parser.add_argument("--points", type=int, default=20_000, help="points near each surface")
    parser.add_argument("--results", default="results/vae-levers/field_jumps.json", help="JSON to add to")
    args = parser.parse_args()
    result = field_jumps(args.vae, args.data, args.shapes, args.points)
    path = Path(args.results)
    stored = json.loads(path.read_text()) if path.exists() else {}
    stored[args.vae] = {**result, "command": f"python research/field_jumps.py --vae {args.vae} "
                        f"--shapes {args.shapes} --points {args.points}", "commit": git_commit(),
                        "machine": machine()}
    atomic_write_text(path, json.dumps(stored, indent=1))


if __name__ == "__main__":
    main()
