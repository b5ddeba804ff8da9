"""``dg3dlab eval-vae``: the metrics of a VAE checkpoint on a pair folder (default: its held-out
pairs), optionally a picture and a record in its manifest."""

from __future__ import annotations

import argparse
import json

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.loading import load_vae, only_split
from dg3dlab.cli.options import (add_device, add_json, add_max_shapes, add_points, add_quiet,
                                 add_record, add_split, add_vae, add_workers)
from dg3dlab.cli.records import recorded_command, update_manifest
from dg3dlab.core.provenance import git_commit
from dg3dlab.data.resolve import training_pairs
from dg3dlab.vae.evaluate import evaluate_vae
from dg3dlab.viz.preview import save_vae_preview

NAME = "eval-vae"
HELP = "metrics of a VAE checkpoint on a pair folder (default: held-out pairs)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab eval-vae``."""
    add_vae(parser, "VAE checkpoint to evaluate (default: the shipped classroom one)", aliases=("--ckpt",))
    parser.add_argument("--data", default=None, metavar="DIR",
                        help="any pair folder made by `dg3dlab pairs` (default: the checkpoint's, "
                             "made if missing)")
    add_split(parser)
    parser.add_argument("--resolution", type=arg.grid_resolution, default=64,
                        help="marching-cubes grid of the decoded meshes (default: 64)")
    add_points(parser)
    add_max_shapes(parser)
    add_device(parser)
    add_workers(parser, "processes for pair generation (when the pairs are made)")
    add_json(parser)
    add_record(parser)
    parser.add_argument("--narrow-band", type=arg.positive_float, default=None,
                        help="decode exactly only near the surface: within this band and along every "
                             "crossing (e.g. 0.03; several times faster, the same mesh on measured shapes)")
    parser.add_argument("--encodings", type=arg.positive_int, default=1,
                        help="mesh the mean field of this many encodings of each shape (other random "
                             "points and FPS anchors each; a test-time ensemble at this many times the "
                             "decoding cost)")
    parser.add_argument("--level", type=arg.finite_float, default=0.0,
                        help="mesh the decoded SDF's level set at this value instead of 0 (world units; "
                             "> 0 thickens every part, < 0 thins it)")
    parser.add_argument("--preview", default=None, metavar="PNG", type=arg.png_path,
                        help="also write a picture of a few held-out shapes: fine / VAE(fine) / "
                             "coarse / VAE(coarse)")
    parser.add_argument("--preview-shapes", type=arg.positive_int, default=6,
                        help="shapes in --preview (one per family)")
    add_quiet(parser)


def run(args: argparse.Namespace) -> int:
    """Print a VAE checkpoint's metrics on the pairs of ``--split`` of ``--data`` (default: the
    held-out pairs of its own folder); optionally a picture, and a record in its manifest."""
    model, payload, ckpt = load_vae(args.vae, args.device)
    root = training_pairs(payload["train_config"], args.data, args.workers,
                          quiet=args.quiet or args.json, only_split=only_split(args.split))
    report = evaluate_vae(model, root, split=args.split, resolution=args.resolution, n_points=args.points,
                          max_shapes=args.max_shapes, progress=not (args.quiet or args.json),
                          narrow_band=args.narrow_band,
                          keep_examples=args.preview_shapes if args.preview else 0,
                          encodings=args.encodings, level=args.level)
    print(json.dumps(report.as_json()) if args.json else report.table())
    if args.preview:
        picture = save_vae_preview(report, args.preview)
        if not args.json:
            print(f"picture: {picture}")
    if args.record:
        # The canonical form: the checkpoint and the grid always named, the options that change
        # the numbers when they differ from the defaults.
        command = recorded_command(args, {
            "--vae": ckpt, "--resolution": args.resolution, "--points": args.points,
            "--split": args.split if args.split != "heldout" else None, "--max-shapes": args.max_shapes,
            "--narrow-band": args.narrow_band,
            "--encodings": args.encodings if args.encodings > 1 else None, "--level": args.level})
        update_manifest(ckpt, {"eval": {"command": command, "commit": git_commit(),
                                        **report.as_json()}})
    return 0
