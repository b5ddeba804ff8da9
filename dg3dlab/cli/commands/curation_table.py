"""``dg3dlab curation-table``: coarse-vs-fine metrics per degradation × family."""

from __future__ import annotations

import argparse
from pathlib import Path

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.options import add_points, add_preset, add_quiet
from dg3dlab.data.config import PAIR_PRESETS
from dg3dlab.data.report import degradation_table, write_table

NAME = "curation-table"
HELP = "coarse-vs-fine metrics per degradation × family (markdown + JSON)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab curation-table``."""
    parser.add_argument("--per-family", type=arg.positive_int, default=3,
                        help="shapes averaged per family (default: 3)")
    parser.add_argument("--seed", type=arg.seed, default=0, help="dataset seed (fixes the shapes)")
    add_preset(parser, tuple(PAIR_PRESETS), "pair preset the shapes are made with")
    add_points(parser)
    parser.add_argument("--out", required=True, type=arg.output_dir,
                        help="output folder for the table (markdown + JSON)")
    add_quiet(parser, "no progress bar")


def run(args: argparse.Namespace) -> int:
    """Write and print the coarse-vs-fine table per degradation × family."""
    rows = degradation_table(per_family=args.per_family, seed=args.seed, preset=args.preset,
                             n_points=args.points, progress=not args.quiet)
    paths = write_table(rows, args.out)
    print(Path(paths["md"]).read_text())
    return 0
