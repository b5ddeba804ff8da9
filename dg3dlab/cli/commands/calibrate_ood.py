"""``dg3dlab calibrate-ood``: calibrate the out-of-distribution score of ``dg3dlab refine`` and
measure which candidate score predicts a refinement that makes the shape worse
(:mod:`dg3dlab.experiments.ood_calibration`): ``calibration.json`` and ``README.md`` in ``--out``,
and with ``--install`` the calibration a refiner ships (``<refiner>.ood.json``). About 3 min on
2 EPYC cores for the default models with ``--n-train 400 --n-heldout 60`` (54 min for all 714
training pairs of the families on a Xeon); a rerun reuses its cache."""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import torch

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.loading import load_refiner
from dg3dlab.cli.options import add_data, add_quiet, add_refiner, add_vae, add_workers
from dg3dlab.cli.records import recorded_command
from dg3dlab.core.errors import UsageError
from dg3dlab.core.provenance import git_commit
from dg3dlab.data.resolve import training_pairs
from dg3dlab.experiments.ood_calibration import FULL, QUICK, calibration_from_result, run_calibration
from dg3dlab.experiments.ood_report import write_report
from dg3dlab.pipeline import refine_mesh
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.ood import CALIBRATION_SUFFIX, save_calibration

NAME = "calibrate-ood"
HELP = "calibrate refine's out-of-distribution score on training, held-out and out-of-family shapes"
COMMIT_AT_START = True   # calibration.json records the commit the run started from
SETTINGS = RefineSettings()   # refine's defaults: the path a user's input takes


def calibration_file(text: str) -> str:
    """A calibration file to write: ``*.ood.json`` (where a refiner's calibration is looked for)."""
    if not text.endswith(CALIBRATION_SUFFIX):
        raise argparse.ArgumentTypeError(f"a calibration is a *{CALIBRATION_SUFFIX} file beside its "
                                          f"refiner, not {text}")
    return arg.output_file(text)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab calibrate-ood``."""
    parser.add_argument("--out", required=True, type=arg.output_dir,
                        help="output folder for calibration.json and README.md (e.g. results/ood)")
    add_data(parser, "the VAE's, made if missing")
    parser.add_argument("--cache", default="runs/ood-calibration", type=arg.output_dir, metavar="DIR",
                        help="cache of every stage's rows: a rerun skips what it holds "
                             "(default: runs/ood-calibration)")
    parser.add_argument("--quick", action="store_true",
                        help="20 training and 6 held-out shapes: a check that it runs")
    parser.add_argument("--n-train", type=arg.positive_int, default=None, metavar="N",
                        help="score only the first N training pairs (default: all; a large mixed "
                             "folder's first 800 hold both families and composed shapes)")
    parser.add_argument("--n-heldout", type=arg.positive_int, default=None, metavar="N",
                        help="evaluate only the first N held-out pairs (default: all)")
    parser.add_argument("--report-only", action="store_true",
                        help="only rewrite README.md from the calibration.json in --out")
    parser.add_argument("--install", default=None, type=calibration_file, metavar="FILE",
                        help="also write the chosen score's calibration here, e.g. "
                             "data_samples/checkpoints/refiner_classroom_mix.ood.json (default: not written)")
    add_refiner(parser)
    add_vae(parser)
    add_workers(parser, "processes for pair generation (when the pairs are made)")
    add_quiet(parser, "no progress lines")


def report_only(out: Path) -> int:
    """Rewrite ``out/README.md`` from ``out/calibration.json`` and print it."""
    stored = out / "calibration.json"
    if not stored.is_file():
        raise UsageError(f"{out}: no calibration.json here to report on")
    print(write_report(out / "README.md", json.loads(stored.read_text())).read_text())
    return 0


def run(args: argparse.Namespace) -> int:
    """Run (or resume) the calibration, write its results, install the calibration if asked."""
    out = Path(args.out)
    if args.report_only:
        return report_only(out)
    torch.manual_seed(0)   # the measured run's global seed (every draw below is seeded anyway)
    refiner, _, vae, vae_payload, _ = load_refiner(args.refiner, args.vae)
    root = training_pairs(vae_payload["train_config"], args.data, args.workers, quiet=args.quiet)

    def refine(coarse):   # exactly `dg3dlab refine IN -o OUT`'s path, without its OOD check
        return refine_mesh(refiner, vae, coarse, None, SETTINGS, calibration=None).refined

    plan = QUICK if args.quick else FULL
    if args.n_train is not None or args.n_heldout is not None:
        plan = replace(plan, name=f"{plan.name}-train{args.n_train}-heldout{args.n_heldout}",
                       n_train=args.n_train or plan.n_train, n_heldout=args.n_heldout or plan.n_heldout)
    result = run_calibration(vae, refiner, refine, root, out, args.cache, plan,
                             SETTINGS, command=recorded_command(args), commit=git_commit(),
                             progress=not args.quiet)
    if args.install:
        cal, note = calibration_from_result(result, vae, str(root))
        if note:
            print(f"dg3dlab: note: {note}", file=sys.stderr)
        save_calibration(cal, args.install)
        print(f"wrote {args.install}")
    print((out / "README.md").read_text())
    return 0
