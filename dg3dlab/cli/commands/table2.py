"""``dg3dlab table2``: the paper's Table 2 beside ablation folders of each protocol."""

from __future__ import annotations

import argparse
from pathlib import Path

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.records import recorded_command
from dg3dlab.core.errors import UsageError
from dg3dlab.core.provenance import git_commit
from dg3dlab.experiments.table2 import write_table2

NAME = "table2"
HELP = "the paper's Table 2 beside ablation folders of each protocol"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab table2``."""
    parser.add_argument("--from", dest="sources", action="append", required=True, type=arg.labelled_folder,
                        metavar="LABEL=FOLDER",
                        help="an ablation folder and its column label, e.g. paper=results/ablation-paper "
                             "(repeat for each protocol)")
    parser.add_argument("--out", required=True, type=arg.output_dir,
                        help="output folder for table2.md, table2.json and table2.png")


def run(args: argparse.Namespace) -> int:
    """Write and print the paper's Table 2 beside the given ablation folders."""
    folders = dict(args.sources)
    if len(folders) != len(args.sources):
        raise UsageError("table2: each --from needs its own label")
    print(write_table2(folders, Path(args.out),
                       provenance=f"Made by `{recorded_command(args)}` at commit {git_commit()}."))
    print(f"{args.out}: table2.md, table2.json, table2.png")
    return 0
