"""The options several ``dg3dlab`` commands share, each spelled once: one name per knob across
every ``dg3dlab COMMAND --help``.

=================  ==========================================================================
``--vae``          a VAE checkpoint (eval-vae's ``--ckpt`` before)
``--refiner``      a refiner checkpoint (eval-flow's and refine's ``--ckpt`` before)
``--guidance``     the classifier-free guidance scale at sampling (refine's ``--cfg`` before)
``--noise-level``  the integer DDPM noise level added to z0 at sampling (``--noise-aug`` before)
``-o, --out``      where a command writes (degrade's and refine's ``--output`` before)
=================  ==========================================================================

An old spelling stays accepted for one more release as a hidden alias (:func:`add_option`): the
same destination, type and choices, no line in ``--help``.
"""

from __future__ import annotations

import argparse

from dg3dlab.cli import argtypes as arg
from dg3dlab.refiner.config import RefineSettings
from dg3dlab.refiner.flow import SAMPLERS

# The --split choices of eval-vae and eval-flow.
SPLITS = ("train", "heldout", "all")
MESH_FORMATS = "OBJ/PLY/STL/OFF/GLB"


def add_option(parser: argparse.ArgumentParser, *flags: str, aliases: tuple[str, ...] = (),
               **kwargs) -> argparse.Action:
    """``parser.add_argument(*flags, **kwargs)``, plus each old spelling in ``aliases`` as a hidden
    alias: the same destination, type and choices, no help line, no default of its own. A required
    option with aliases is required as a group: one spelling or the other, not both."""
    target = parser
    if aliases and kwargs.get("required"):
        target = parser.add_mutually_exclusive_group(required=True)
        kwargs = {k: v for k, v in kwargs.items() if k != "required"}
    action = target.add_argument(*flags, **kwargs)
    shared = {k: v for k, v in kwargs.items() if k in ("type", "choices", "metavar", "action", "nargs")}
    for old in aliases:
        target.add_argument(old, dest=action.dest, help=argparse.SUPPRESS,
                            default=argparse.SUPPRESS, **shared)
    return action


def add_vae(parser: argparse.ArgumentParser, help: str = "VAE checkpoint (default: the shipped "
            "classroom one)", aliases: tuple[str, ...] = ()) -> None:
    """``--vae PATH``: the VAE checkpoint a command reads (default None: the shipped one)."""
    add_option(parser, "--vae", default=None, metavar="CKPT", help=help, aliases=aliases)


def add_refiner(parser: argparse.ArgumentParser) -> None:
    """``--refiner PATH``: the refiner checkpoint (default None: the shipped one; ``--ckpt`` before)."""
    add_option(parser, "--refiner", default=None, metavar="CKPT", aliases=("--ckpt",),
               help="refiner checkpoint (default: the shipped classroom one)")


def add_mesh_input(parser: argparse.ArgumentParser, name: str = "input",
                   help: str = f"mesh file ({MESH_FORMATS})") -> None:
    """A positional mesh file to read."""
    parser.add_argument(name, help=help)


def add_mesh_output(parser: argparse.ArgumentParser, help: str) -> None:
    """``-o, --out FILE``: the mesh a command writes (required; ``--output`` before)."""
    add_option(parser, "-o", "--out", required=True, type=arg.output_file, aliases=("--output",),
               metavar="MESH", help=help)


def add_max_faces(parser: argparse.ArgumentParser) -> None:
    """``--max-faces N``: the largest input a command accepts."""
    parser.add_argument("--max-faces", type=arg.positive_int, default=2_000_000,
                        help="refuse an input with more faces than this (default: 2000000)")


def add_preset(parser: argparse.ArgumentParser, names: tuple[str, ...], what: str) -> None:
    """``--preset NAME`` among ``names`` (default: classroom); ``what`` says what it fixes."""
    parser.add_argument("--preset", choices=names, default="classroom",
                        help=f"{what} (default: classroom)")


def add_data(parser: argparse.ArgumentParser, default_is: str) -> None:
    """``--data DIR``: a pair folder made by ``dg3dlab pairs`` (``default_is``: what None means)."""
    parser.add_argument("--data", default=None, metavar="DIR",
                        help=f"a pair folder made by `dg3dlab pairs` (default: {default_is})")


def add_split(parser: argparse.ArgumentParser) -> None:
    """``--split train|heldout|all`` of an evaluation (default heldout)."""
    parser.add_argument("--split", choices=SPLITS, default="heldout",
                        help="which pairs of the folder: train, heldout (default) or all")


def add_points(parser: argparse.ArgumentParser) -> None:
    """``--points N``: the surface and volume samples of each metric."""
    parser.add_argument("--points", type=arg.positive_int, default=100_000,
                        help="surface and volume samples per metric (default: 100000)")


def add_max_shapes(parser: argparse.ArgumentParser) -> None:
    """``--max-shapes N``: evaluate the first N shapes of the split only."""
    parser.add_argument("--max-shapes", type=arg.positive_int, default=None,
                        help="evaluate only the first this many shapes of the split (default: all)")


def add_device(parser: argparse.ArgumentParser) -> None:
    """``--device cpu|cuda[:N]``, checked before any work."""
    parser.add_argument("--device", default="cpu", type=arg.device, help="cpu (default) or cuda")


def add_workers(parser: argparse.ArgumentParser, help: str = "processes for pair generation",
                default: int = 2) -> None:
    """``--workers N`` processes."""
    parser.add_argument("--workers", type=arg.positive_int, default=default, help=help)


def add_quiet(parser: argparse.ArgumentParser, help: str = "no progress bars") -> None:
    """``--quiet``: no progress output."""
    parser.add_argument("--quiet", action="store_true", help=help)


def add_json(parser: argparse.ArgumentParser, help: str = "print one JSON object") -> None:
    """``--json``: machine-readable output."""
    parser.add_argument("--json", action="store_true", help=help)


def add_record(parser: argparse.ArgumentParser) -> None:
    """``--record``: keep an evaluation's figures in the checkpoint's manifest."""
    parser.add_argument("--record", action="store_true",
                        help="store the metrics in the checkpoint's manifest")


def add_guidance(parser: argparse.ArgumentParser, type=arg.finite_float, default=1.0,
                 help: str = "classifier-free guidance scale (default: 1, off)") -> None:
    """``--guidance W``: the classifier-free guidance scale at sampling (``--cfg`` before)."""
    add_option(parser, "--guidance", type=type, default=default, metavar="W", aliases=("--cfg",),
               help=help)


def add_noise_level(parser: argparse.ArgumentParser, default=0,
                    help: str = "integer DDPM noise level added to z0 before sampling "
                                "(default: 0, off; the paper's option: 100)") -> None:
    """``--noise-level K``: the noise level added to z0 at sampling (``--noise-aug`` before)."""
    add_option(parser, "--noise-level", type=arg.noise_level, default=default, metavar="K",
               aliases=("--noise-aug",), help=help)


def add_sampler_options(parser: argparse.ArgumentParser) -> None:
    """The sampling options ``refine`` and ``eval-flow`` share (read by :func:`refine_settings`),
    with the VAE and the device they run on."""
    parser.add_argument("--steps", type=arg.positive_int, default=10, help="sampler steps (default: 10)")
    add_guidance(parser)
    add_noise_level(parser)
    parser.add_argument("--sampler", choices=tuple(SAMPLERS), default="euler",
                        help="ODE integrator of the flow (default: euler; heun: two velocity calls a step)")
    parser.add_argument("--resolution", type=arg.grid_resolution, default=64,
                        help="marching-cubes grid (default: 64)")
    parser.add_argument("--seed", type=arg.seed, default=0,
                        help="seed of the surface samples, the query points and the noise (default: 0)")
    add_vae(parser)
    add_device(parser)


def refine_settings(args: argparse.Namespace) -> RefineSettings:
    """The :class:`RefineSettings` of the options :func:`add_sampler_options` added."""
    return RefineSettings(steps=args.steps, guidance=args.guidance, noise_level=args.noise_level,
                          sampler=args.sampler, resolution=args.resolution, seed=args.seed)
