"""``dg3dlab eval-flow``: the metrics and out-of-distribution scores of a refiner checkpoint on a
pair folder (default: its VAE's held-out pairs), optionally a record in its manifest."""

from __future__ import annotations

import argparse
import json

from dg3dlab.cli.loading import load_refiner, only_split
from dg3dlab.cli.options import (add_json, add_max_shapes, add_points, add_quiet, add_record,
                                 add_refiner, add_sampler_options, add_split, add_workers,
                                 refine_settings)
from dg3dlab.cli.records import recorded_command, update_manifest
from dg3dlab.core.provenance import git_commit
from dg3dlab.data.resolve import training_pairs
from dg3dlab.refiner.evaluate import evaluate_flow

NAME = "eval-flow"
HELP = "metrics of a refiner checkpoint on a pair folder (default: held-out pairs)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab eval-flow``."""
    add_refiner(parser)
    parser.add_argument("--data", default=None, metavar="DIR",
                        help="any pair folder made by `dg3dlab pairs` (default: the VAE's, made if missing)")
    add_split(parser)
    add_points(parser)
    add_max_shapes(parser)
    add_workers(parser, "processes for pair generation (when the pairs are made)")
    add_json(parser)
    add_record(parser)
    add_quiet(parser)
    add_sampler_options(parser)


def run(args: argparse.Namespace) -> int:
    """Print a refiner checkpoint's metrics and out-of-distribution scores on the pairs of
    ``--split`` of ``--data`` (default: the held-out pairs of its VAE's folder); optionally a
    record in its manifest."""
    refiner, _, vae, vae_payload, ckpt = load_refiner(args.refiner, args.vae, args.device)
    root = training_pairs(vae_payload["train_config"], args.data, args.workers,
                          quiet=args.quiet or args.json, only_split=only_split(args.split))
    report = evaluate_flow(refiner, vae, root, split=args.split, settings=refine_settings(args),
                           max_shapes=args.max_shapes, n_points=args.points,
                           progress=not (args.quiet or args.json), refiner_checkpoint=ckpt)
    print(json.dumps(report.as_json()) if args.json else report.table())
    if args.record:
        record = report.as_json()   # the manifest keeps the OOD summary, not every shape's score
        record["ood"] = {k: v for k, v in record["ood"].items() if k != "per_shape"}
        update_manifest(ckpt, {"eval": {"command": recorded_command(args), "commit": git_commit(),
                                        **record}})
    return 0
