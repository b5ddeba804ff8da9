"""``dg3dlab refine``: refine any coarse mesh (+ an optional prompt image), in its own frame."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.loading import load_refiner
from dg3dlab.cli.options import (add_json, add_max_faces, add_mesh_input, add_mesh_output, add_quiet,
                                 add_refiner, add_sampler_options, refine_settings)
from dg3dlab.core.errors import UnsupportedFormatError
from dg3dlab.geometry.io import load_mesh, save_mesh
from dg3dlab.pipeline import load_image, refine_mesh
from dg3dlab.viz.preview import save_refine_preview

NAME = "refine"
HELP = "refine any coarse mesh (+ optional prompt image)"
MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb")   # the formats save_mesh writes


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab refine``."""
    add_mesh_input(parser)
    add_mesh_output(parser, "refined mesh (format from the extension)")
    parser.add_argument("--image", default=None,
                        help="prompt image: the object's front view, as the training prompts (pixel-"
                             "aligned features read it by projecting each token with that camera); "
                             "default: a front view rendered from the input")
    add_refiner(parser)
    parser.add_argument("--preview", default=None, metavar="PNG", type=arg.png_path,
                        help="write an input-vs-refined PNG here")
    add_max_faces(parser)
    add_quiet(parser, "no progress bar")
    add_json(parser, "print one JSON object: the output, its faces, the prompt, the seconds per "
                     "stage and the input's out-of-distribution score and threshold")
    add_sampler_options(parser)


def run(args: argparse.Namespace) -> int:
    """Refine a mesh file (with an optional prompt image) and write the result, in the input's
    frame; optionally a before/after picture."""
    out = Path(args.out)
    if out.suffix.lower() not in MESH_SUFFIXES:
        raise UnsupportedFormatError(f"{out}: output format must be .obj, .ply, .stl, .off or .glb")
    mesh = load_mesh(args.input, max_faces=args.max_faces)
    image = load_image(args.image) if args.image else None
    refiner, _, vae, _, ckpt = load_refiner(args.refiner, args.vae, args.device)
    result = refine_mesh(refiner, vae, mesh, image, refine_settings(args),
                         progress=not (args.quiet or args.json), calibration=ckpt)
    save_mesh(result.refined, out)
    if args.preview:
        save_refine_preview(result, args.preview)
    if result.ood.out_of_distribution:   # one line; the refinement is written all the same
        print(f"dg3dlab: {result.ood.warning()}", file=sys.stderr)
    if args.json:
        print(json.dumps({"output": str(out), "faces": len(result.refined.faces),
                          "prompt": result.image_source,
                          "seconds": {k: round(v, 3) for k, v in result.seconds.items()},
                          "ood": result.ood.as_json()}))
        return 0
    times = ", ".join(f"{k} {v:.2f} s" for k, v in result.seconds.items())
    print(f"{out}: {len(result.refined.faces)} faces (prompt: {result.image_source}; {times}); "
          f"{result.ood.describe()}")
    return 0
