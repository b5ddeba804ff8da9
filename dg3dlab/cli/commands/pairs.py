"""``dg3dlab pairs``: make coarse–fine training pairs (cached, resumable)."""

from __future__ import annotations

import argparse
from dataclasses import replace

from dg3dlab.cli import argtypes as arg
from dg3dlab.core.errors import DataError
from dg3dlab.cli.options import add_preset, add_quiet, add_workers
from dg3dlab.data.config import PAIR_PRESETS, pair_preset
from dg3dlab.data.degrade import DEFAULT_DEGRADATION, DEGRADATIONS
from dg3dlab.data.pairs import generate_pairs

NAME = "pairs"
HELP = "make coarse–fine training pairs (cached, resumable)"
COMMIT_AT_START = True   # the manifest records the commit the run started from


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab pairs``."""
    parser.add_argument("--n", type=arg.positive_int, required=True, help="number of pairs")
    parser.add_argument("--seed", type=arg.seed, default=0, help="dataset seed (fixes shapes and split)")
    parser.add_argument("--out", required=True, type=arg.output_dir, help="output folder")
    parser.add_argument("--degrade", choices=sorted(DEGRADATIONS), default=None,
                        help=f"degradation (default: {DEFAULT_DEGRADATION})")
    parser.add_argument("--composed-share", type=arg.unit_float, default=0.0, metavar="P",
                        help="share of pairs whose fine shape is a composed CSG program instead of "
                             "one of the ten families (default 0: families only)")
    parser.add_argument("--plain-share", type=arg.unit_float, default=0.0, metavar="P",
                        help="share of pairs whose fine shape is a plain one: a detail-free solid or "
                             "composed body (default 0)")
    add_workers(parser, "processes", default=1)
    add_preset(parser, tuple(PAIR_PRESETS), "pair preset: sample counts and mesh resolutions")
    add_quiet(parser, "no progress bar")


def run(args: argparse.Namespace) -> int:
    """Make (or reuse) ``--n`` coarse–fine pairs in ``--out`` and print what was made."""
    config = pair_preset(args.preset)
    if args.degrade:
        config = replace(config, degradation=args.degrade)
    if args.composed_share or args.plain_share:
        if args.composed_share + args.plain_share > 1.0:
            raise DataError(f"--composed-share + --plain-share must be at most 1, got "
                            f"{args.composed_share} + {args.plain_share}")
        config = replace(config, composed_share=args.composed_share, plain_share=args.plain_share)
    report = generate_pairs(args.out, args.n, seed=args.seed, config=config, workers=args.workers,
                            progress=not args.quiet)
    print(f"{report.n} pairs in {args.out}: {report.generated} made, {report.reused} reused, "
          f"{report.seconds:.1f} s ({report.pairs_per_second:.2f} pairs/s); "
          f"train {len(report.train)}, held-out {len(report.heldout)}")
    return 0
