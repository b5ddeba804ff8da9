"""``dg3dlab train-vae``: train the VecSet VAE (checkpoints, ``--resume``, ``--init``)."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.options import add_data, add_device, add_preset, add_quiet, add_workers
from dg3dlab.cli.records import init_record, recorded_command, update_manifest
from dg3dlab.core import distributed
from dg3dlab.core.checkpoint import load_checkpoint
from dg3dlab.core.provenance import git_commit, machine
from dg3dlab.data.resolve import training_pairs
from dg3dlab.vae.config import VAE_PRESETS, VAE_TRAIN_PRESETS, vae_presets
from dg3dlab.vae.train import train_vae

NAME = "train-vae"
HELP = "train the VecSet VAE (checkpoints, --resume)"
COMMIT_AT_START = True   # the manifest records the commit the run started from
# A preset needs an entry in every table it reads.
PRESET_NAMES = tuple(n for n in VAE_TRAIN_PRESETS if n in VAE_PRESETS)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab train-vae``."""
    add_preset(parser, PRESET_NAMES, "VAE preset: architecture, training schedule and pairs")
    parser.add_argument("--out", required=True, type=arg.output_file, metavar="CKPT",
                        help="weights checkpoint to write (state saved beside it)")
    parser.add_argument("--steps", type=arg.positive_int, default=None, help="override the preset's steps")
    parser.add_argument("--resume", action="store_true", help="continue from the saved state")
    parser.add_argument("--init", default=None, metavar="CKPT",
                        help="warm-start from this VAE checkpoint's weights (fine-tuning; same architecture)")
    parser.add_argument("--lr", type=arg.positive_float, default=None,
                        help="override the preset's peak learning rate")
    parser.add_argument("--batch-size", type=arg.positive_int, default=None,
                        help="override the preset's shapes a step (over all processes)")
    parser.add_argument("--n-pairs", type=arg.positive_int, default=None, metavar="N",
                        help="train on the pairs with index < N of the folder (default: the preset's; "
                             "a larger --data folder is otherwise read only up to it)")
    parser.add_argument("--decoder-window", action="store_true",
                        help="local decoder: weigh each token by 1 − d²/r² (r: the (k+1)-th nearest "
                             "anchor's distance), so the decoded field is continuous")
    add_data(parser, "made under runs/")
    add_device(parser)
    add_workers(parser)
    add_quiet(parser)


def run(args: argparse.Namespace) -> int:
    """Train (or resume, or warm-start) a VAE preset and record the run in its manifest."""
    model_cfg, train_cfg = vae_presets(args.preset, args.steps, args.lr, args.batch_size,
                                       decoder_window=True if args.decoder_window else None)
    if args.n_pairs is not None:
        train_cfg = replace(train_cfg, n_pairs=args.n_pairs)
    if args.init is not None:   # an unusable start checkpoint fails before any pair is made
        load_checkpoint(args.init, "vae")
    rank, world = distributed.setup(args.device)   # (0, 1) unless launched by torchrun
    with distributed.main_process_first():
        root = training_pairs(train_cfg, args.data, args.workers, quiet=args.quiet or rank > 0)
    result = train_vae(args.out, model_cfg, train_cfg, root, resume=args.resume,
                       device=args.device, progress=not args.quiet, preset=args.preset,
                       init=args.init)
    if rank > 0:
        return 0
    update_manifest(Path(args.out), {
        "command": recorded_command(args),
        "commit": git_commit(), "preset": args.preset, "device": args.device, "processes": world,
        "seed": train_cfg.seed, "data_seed": train_cfg.data_seed, "n_pairs": train_cfg.n_pairs,
        "steps": result.steps, "train_seconds": round(result.seconds, 1), "precision": result.precision,
        "lr": train_cfg.lr, "batch_size": train_cfg.batch_size,
        "decoder_window": model_cfg.decoder_window, "init": init_record(args.init),
        "final_heldout_batch": result.final, "machine": machine()})
    print(f"{result.checkpoint}: {result.steps} steps in {result.seconds / 60:.1f} min; "
          f"last held-out: {json.dumps(result.final)}")
    return 0
