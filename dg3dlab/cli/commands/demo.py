"""``dg3dlab demo``: the pipeline on the shipped samples, and its picture."""

from __future__ import annotations

import argparse

from dg3dlab.cli import argtypes as arg
from dg3dlab.data.samples import default_refiner_checkpoint, default_vae_checkpoint
from dg3dlab.viz.demo import run_demo, run_refine_demo

NAME = "demo"
HELP = "run the pipeline on the shipped samples and write a picture"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab demo``."""
    parser.add_argument("--samples", default=None, metavar="DIR",
                        help="samples folder (default: the shipped one)")
    parser.add_argument("--out", default="out/demo", type=arg.output_dir,
                        help="output folder for the pictures (default: out/demo)")


def run(args: argparse.Namespace) -> int:
    """Run the pipeline on the samples and write its picture; refine them too when the refiner
    checkpoint is there."""
    result = run_demo(args.samples, args.out)
    print(result.summary())
    refiner = default_refiner_checkpoint()
    if not refiner.exists():
        print(f"(no refiner checkpoint at {refiner}: skipping the refinement part of the demo)")
        return 0
    print(run_refine_demo(args.samples, args.out, refiner, default_vae_checkpoint()).summary())
    return 0
