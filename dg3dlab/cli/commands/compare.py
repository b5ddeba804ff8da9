"""``dg3dlab compare``: Chamfer, F-score, normal consistency and IoU of two meshes."""

from __future__ import annotations

import argparse
import json

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.options import MESH_FORMATS, add_json, add_mesh_input, add_points
from dg3dlab.geometry.io import load_mesh
from dg3dlab.metrics import compare_meshes

NAME = "compare"
HELP = "Chamfer, F-score, normal consistency, IoU of two meshes"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab compare``."""
    add_mesh_input(parser, "pred", f"mesh to measure ({MESH_FORMATS})")
    add_mesh_input(parser, "gt", f"reference mesh ({MESH_FORMATS})")
    add_points(parser)
    parser.add_argument("--tau", type=arg.positive_float, default=0.01,
                        help="F-score distance threshold, in the meshes' units (default: 0.01)")
    add_json(parser)


def run(args: argparse.Namespace) -> int:
    """Print the metrics of one mesh against another (a table, or one JSON object)."""
    pred, gt = load_mesh(args.pred), load_mesh(args.gt)
    m = compare_meshes(pred, gt, n_points=args.points, tau=args.tau)
    if args.json:
        print(json.dumps(m.as_dict()))
    else:
        for k, v in m.as_dict().items():
            print(f"{k:>20s}  {v:.5f}")
    return 0
