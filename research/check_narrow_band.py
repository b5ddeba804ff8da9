"""Does the narrow-band decode give the dense decode's mesh? Measured on held-out pairs.

    .venv/bin/python research/check_narrow_band.py --data runs/pairs-classroom-s0 [--every 3] [--band 0.02]
        [--resolution 128] [--fine-band-cells 1.0] [--hierarchy-from 64] [--vae VAE]

For each chosen held-out pair, the VAE (default: the shipped one) encodes the fine and the coarse surface; each latent
is decoded on the dense grid (64³ by default) and with ``evaluate_grid_narrow_band`` (from 96³ on
seeded by its own half-resolution grid, with a band of ``--fine-band-cells`` fine spacings). Prints the signs that
differ, the largest difference at the corners of crossing cells (what marching cubes reads), the
fraction of grid points queried and the two timings. ``--hierarchy-from R`` moves the resolution
from which a grid is seeded by its half-resolution narrow band (``evaluate_grid_narrow_band``'s ``hierarchy_from``, default ``HIERARCHY_FROM``).
"""

import argparse
import time

import numpy as np

from dg3dlab.data.pairs import PairDataset
from dg3dlab.data.samples import default_vae_checkpoint
from dg3dlab.geometry.grid import (DEFAULT_FINE_BAND_CELLS, DEFAULT_NARROW_BAND, HIERARCHY_FROM,
                                   evaluate_grid, evaluate_grid_narrow_band)
from dg3dlab.vae.autoencoding import encode_surface
from dg3dlab.vae.train import build_vae_from_checkpoint


def crossing_corners(values: np.ndarray, level: float = 0.0) -> np.ndarray:
    """(R, R, R) bool: the corners of every grid cell whose 8 corner values straddle ``level`` —
    the only values marching cubes reads."""
    inside = values < level
    r0, r1, r2 = (n - 1 for n in values.shape)
    shifts = [(a, b, c) for a in (0, 1) for b in (0, 1) for c in (0, 1)]
    first = inside[:r0, :r1, :r2]
    crossing = np.zeros((r0, r1, r2), bool)
    for a, b, c in shifts:
        crossing |= inside[a:r0 + a, b:r1 + b, c:r2 + c] != first
    corners = np.zeros(values.shape, bool)
    for a, b, c in shifts:
        corners[a:r0 + a, b:r1 + b, c:r2 + c] |= crossing
    return corners


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="pair folder")
    ap.add_argument("--vae", default=str(default_vae_checkpoint()), help="VAE checkpoint")
    ap.add_argument("--every", type=int, default=3, help="every N-th held-out pair")
    ap.add_argument("--band", type=float, default=DEFAULT_NARROW_BAND, help="seed band (unit-box units)")
    ap.add_argument("--resolution", type=int, default=64, help="grid points a side")
    ap.add_argument("--fine-band-cells", type=float, default=DEFAULT_FINE_BAND_CELLS,
                    help="seed band over a narrow-band seed grid, in fine spacings")
    ap.add_argument("--hierarchy-from", type=int, default=HIERARCHY_FROM,
                    help="from this resolution on, seed with the half-resolution narrow band")
    args = ap.parse_args()
    vae, _ = build_vae_from_checkpoint(args.vae)
    dataset = PairDataset(args.data, "heldout")
    signs, worst, fractions, t_dense, t_band = 0, 0.0, [], 0.0, 0.0
    for n in range(0, len(dataset), args.every):
        pair = dataset[n]
        for pts, nrm in ((pair.fine_points, pair.fine_normals), (pair.coarse_points, pair.coarse_normals)):
            enc = encode_surface(vae, pts, nrm, seed=pair.index)
            fn = vae.sdf_function(enc.z, enc.query_points)
            t0 = time.perf_counter()
            dense = evaluate_grid(fn, args.resolution)
            t1 = time.perf_counter()
            sparse, fraction = evaluate_grid_narrow_band(fn, args.resolution, band=args.band,
                                                         fine_band_cells=args.fine_band_cells,
                                                         hierarchy_from=args.hierarchy_from)
            t2 = time.perf_counter()
            t_dense, t_band = t_dense + t1 - t0, t_band + t2 - t1
            signs += int(((dense < 0) != (sparse < 0)).sum())
            corners = crossing_corners(dense, 0.0)
            worst = max(worst, float(np.abs(dense - sparse)[corners].max(initial=0.0)))
            fractions.append(fraction)
        print(f"pair {pair.index:4d} {pair.family:14s} queried {fractions[-2]:.3f} / {fractions[-1]:.3f}"
              f"  signs differing so far {signs}", flush=True)
    f = np.array(fractions)
    print(f"{len(f)} latents ({len(f) // 2} held-out pairs, fine + coarse), {args.resolution}^3, band {args.band}"
          f" (fine band {args.fine_band_cells} cells from {args.hierarchy_from}^3 on):"
          f" {signs} signs differ from the dense grid; largest difference at crossing corners {worst:.2g};"
          f" queried {f.mean():.3f} of the grid (min {f.min():.3f}, max {f.max():.3f});"
          f" dense {t_dense:.1f} s, narrow band {t_band:.1f} s ({t_dense / t_band:.2f}x)")


if __name__ == "__main__":
    main()
