"""``dg3dlab train-flow``: train the flow refiner of one ablation variant."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.loading import load_vae
from dg3dlab.cli.options import add_data, add_device, add_preset, add_quiet, add_vae, add_workers
from dg3dlab.cli.records import init_record, recorded_command, update_manifest
from dg3dlab.core import distributed
from dg3dlab.core.checkpoint import load_checkpoint
from dg3dlab.core.provenance import git_commit, machine
from dg3dlab.data.resolve import training_pairs
from dg3dlab.refiner.config import DIT_PRESETS, FLOW_TRAIN_PRESETS, VARIANTS, variant_config
from dg3dlab.refiner.train import train_flow

NAME = "train-flow"
HELP = "train the flow refiner of one ablation variant"
COMMIT_AT_START = True   # the manifest records the commit the run started from
# A preset names both the training schedule and the DiT size.
PRESET_NAMES = tuple(n for n in FLOW_TRAIN_PRESETS if n in DIT_PRESETS)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab train-flow``."""
    add_preset(parser, PRESET_NAMES, "flow preset: DiT size and training schedule")
    parser.add_argument("--variant", choices=tuple(VARIANTS), default="full",
                        help="ablation variant of the method (default: full, the paper's)")
    parser.add_argument("--out", required=True, type=arg.output_file, metavar="CKPT",
                        help="weights checkpoint to write (state saved beside it)")
    parser.add_argument("--steps", type=arg.nonnegative_int, default=None,
                        help="override the preset's steps (0: untrained)")
    parser.add_argument("--resume", action="store_true", help="continue from the saved state")
    parser.add_argument("--init", default=None, metavar="CKPT",
                        help="warm-start from this refiner checkpoint's weights (fine-tuning on another "
                             "VAE's latents; same preset and variant)")
    parser.add_argument("--lr", type=arg.positive_float, default=None,
                        help="override the preset's peak learning rate")
    add_vae(parser)
    add_data(parser, "the VAE's, made if missing")
    add_device(parser)
    add_workers(parser)
    add_quiet(parser)


def run(args: argparse.Namespace) -> int:
    """Train (or resume) the flow refiner of one ablation variant and record the run."""
    vae, vae_payload, vae_ckpt = load_vae(args.vae, args.device)
    cfg = variant_config(FLOW_TRAIN_PRESETS[args.preset], args.variant)
    if args.steps is not None:
        cfg = replace(cfg, steps=args.steps)
    if args.lr is not None:
        cfg = replace(cfg, lr=args.lr)
    if args.init is not None:   # an unusable start checkpoint fails before any latent is encoded
        load_checkpoint(args.init, "flow")
    rank, world = distributed.setup(args.device)   # (0, 1) unless launched by torchrun
    with distributed.main_process_first():
        root = training_pairs(vae_payload["train_config"], args.data, args.workers,
                              quiet=args.quiet or rank > 0)
    result = train_flow(args.out, vae, root, cfg, dit_preset=args.preset, variant=args.variant,
                        resume=args.resume, device=args.device, progress=not args.quiet,
                        init=args.init)
    if rank > 0:
        return 0
    update_manifest(Path(args.out), {
        "command": recorded_command(args),
        "commit": git_commit(), "preset": args.preset, "variant": args.variant,
        "device": args.device, "processes": world, "vae": str(vae_ckpt), "seed": cfg.seed,
        "steps": result.steps, "train_seconds": round(result.seconds, 1), "precision": result.precision,
        "lr": cfg.lr, "init": init_record(args.init), "final_heldout_latents": result.final, "machine": machine()})
    print(f"{result.checkpoint}: {result.steps} steps in {result.seconds / 60:.1f} min; "
          f"last held-out: {json.dumps(result.final)}")
    return 0
