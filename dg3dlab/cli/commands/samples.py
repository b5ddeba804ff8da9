"""``dg3dlab samples``: regenerate data_samples/ (one pair per family)."""

from __future__ import annotations

import argparse

from dg3dlab.cli import argtypes as arg
from dg3dlab.data.samples import export_samples

NAME = "samples"
HELP = "regenerate data_samples/ (one pair per family)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab samples``."""
    parser.add_argument("--out", default="data_samples", type=arg.output_dir,
                        help="output folder (default: data_samples)")
    parser.add_argument("--seed", type=arg.seed, default=2025, help="seed of the sample pairs (default: 2025)")


def run(args: argparse.Namespace) -> int:
    """Regenerate the sample pairs (one per family) and their README in ``--out``."""
    readme = export_samples(args.out, seed=args.seed)
    print(f"wrote {readme}")
    return 0
