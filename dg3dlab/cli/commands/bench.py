"""``dg3dlab bench``: time the hot paths against baselines measured in the same run."""

from __future__ import annotations

import argparse
import json
import os

import torch

from dg3dlab.bench.suite import format_markdown, format_summary, plot_bench, run_full_bench
from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.options import add_json
from dg3dlab.cli.records import recorded_command
from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.core.provenance import git_commit, machine

NAME = "bench"
HELP = "time the hot paths against baselines measured in the same run"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab bench``."""
    parser.add_argument("--quick", action="store_true", help="smaller sizes (≤ 60 s)")
    add_json(parser)
    parser.add_argument("--out", default=None, type=arg.output_file, metavar="JSON",
                        help="also write the JSON here")
    parser.add_argument("--plot", default=None, type=arg.png_path, metavar="PNG",
                        help="write a PNG of speed-ups and scaling here")
    parser.add_argument("--markdown", default=None, type=arg.output_file, metavar="MD",
                        help="write the README's tables (Markdown) here")


def run(args: argparse.Namespace) -> int:
    """Time the hot paths; print the summary (or JSON) and write the JSON, plot and tables asked for."""
    result = run_full_bench(quick=args.quick, progress=not args.json)
    result.update({"command": recorded_command(args),
                   "commit": git_commit(), "machine": machine(),
                   "torch_threads": torch.get_num_threads(), "os_cpus": os.cpu_count()})
    if args.out:
        atomic_write_text(args.out, json.dumps(result, indent=1))
    if args.plot:
        plot_bench(result, args.plot)
    if args.markdown:
        atomic_write_text(args.markdown, format_markdown(result))
    print(json.dumps(result) if args.json else format_summary(result))
    return 0
