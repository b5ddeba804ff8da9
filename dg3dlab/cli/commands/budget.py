"""``dg3dlab budget``: ablation folders of one protocol at several training budgets, side by side —
each row's quality against the budget and the steps it needs to reach the coarse input's."""

from __future__ import annotations

import argparse
from pathlib import Path

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.records import recorded_command
from dg3dlab.core.errors import UsageError
from dg3dlab.core.provenance import git_commit
from dg3dlab.experiments.budget import QUALITY
from dg3dlab.experiments.budget_report import markdown, write_budget

NAME = "budget"
HELP = "ablation folders at several training budgets: quality against steps, steps to reach the coarse input"


def budget_folder(text: str) -> tuple[int, str]:
    """``STEPS=FOLDER``: an existing folder and its training budget, a positive integer."""
    label, folder = arg.labelled_folder(text)
    try:
        steps = int(label)
    except ValueError:
        raise argparse.ArgumentTypeError(f"the label of {text!r} must be its training steps, "
                                         f"a positive integer (e.g. 1000={folder})") from None
    if steps <= 0:
        raise argparse.ArgumentTypeError(f"the steps of {text!r} must be a positive integer")
    return steps, folder


def row_list(text: str) -> list[str]:
    """A comma-separated list of ablation rows (e.g. coarse,full,cross-attn)."""
    rows = [r.strip() for r in text.split(",") if r.strip()]
    if not rows:
        raise argparse.ArgumentTypeError(f"expected row names separated by commas, not {text!r}")
    return rows


def quality_list(text: str) -> list[float]:
    """A comma-separated list of quality levels, each a positive fraction of the coarse CD-L1."""
    try:
        values = [arg.positive_float(v) for v in text.split(",") if v.strip()]
    except (ValueError, argparse.ArgumentTypeError):
        values = []
    if not values:
        raise argparse.ArgumentTypeError(f"expected positive numbers separated by commas (e.g. 1.0,0.8), "
                                         f"not {text!r}")
    return values


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab budget``."""
    parser.add_argument("--from", dest="sources", action="append", required=True, type=budget_folder,
                        metavar="STEPS=FOLDER",
                        help="an ablation folder and the training steps its runs had, e.g. "
                             "1000=results/ablation-paper-1000 (repeat for each budget)")
    parser.add_argument("--rows", type=row_list, default=None, metavar="ROW,ROW",
                        help="the rows to report, comma-separated (default: every row of any folder; "
                             "the coarse input is the reference line whenever a folder has it)")
    parser.add_argument("--quality", type=quality_list, default=list(QUALITY), metavar="Q,Q",
                        help="quality levels as fractions of the coarse input's CD-L1, comma-separated "
                             "(default 1.0,0.8: match it, and 20 %% better)")
    parser.add_argument("--out", required=True, type=arg.output_dir,
                        help="output folder for budget.json, budget.md, budget.png and budget-curves.png")


def run(args: argparse.Namespace) -> int:
    """Write and print the budget sweep's report."""
    folders = dict(args.sources)
    if len(folders) != len(args.sources):
        raise UsageError("budget: each --from needs its own number of steps")
    provenance = f"Made by `{recorded_command(args)}` at commit {git_commit()}."
    summary = write_budget(folders, Path(args.out), rows=args.rows, fractions=args.quality,
                           provenance=provenance)
    print(markdown(summary, provenance), end="")
    print(f"{args.out}: budget.json, budget.md, budget.png, budget-curves.png")
    return 0
