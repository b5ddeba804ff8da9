"""``dg3dlab degrade``: make a coarse version of any mesh file, in the input's own frame."""

from __future__ import annotations

import argparse

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.options import add_max_faces, add_mesh_input, add_mesh_output
from dg3dlab.data.degrade import DEFAULT_DEGRADATION, DEGRADATIONS, degrade
from dg3dlab.geometry.io import load_mesh, normalize_mesh, save_mesh

NAME = "degrade"
HELP = "make a coarse version of any mesh file"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab degrade``."""
    add_mesh_input(parser)
    add_mesh_output(parser, "output mesh (format from the extension)")
    parser.add_argument("--method", choices=sorted(DEGRADATIONS), default=DEFAULT_DEGRADATION,
                        help=f"degradation (default: {DEFAULT_DEGRADATION})")
    parser.add_argument("--seed", type=arg.seed, default=0, help="seed of the degradation's random choices")
    add_max_faces(parser)


def run(args: argparse.Namespace) -> int:
    """Write a coarse version of a mesh file, in the input's own frame."""
    mesh = load_mesh(args.input, max_faces=args.max_faces)
    unit, norm = normalize_mesh(mesh)
    coarse = degrade(args.method, unit, seed=args.seed)
    save_mesh(norm.inverse_mesh(coarse), args.out)
    print(f"{args.out}: {len(coarse.faces)} faces ({args.method} of {len(mesh.faces)} faces)")
    return 0
