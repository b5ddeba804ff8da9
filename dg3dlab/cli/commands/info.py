"""``dg3dlab info``: the versions and backends in use."""

from __future__ import annotations

import argparse
import json
import platform
from importlib.metadata import version

import numpy
import torch
import trimesh

from dg3dlab import __version__
from dg3dlab.viz.headless import egl_available

NAME = "info"
HELP = "versions and backends in use"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``dg3dlab info`` takes no options."""


def run(args: argparse.Namespace) -> int:
    """Print the versions and backends in use (one JSON object)."""
    info = {"dg3dlab": __version__, "python": platform.python_version(), "torch": torch.__version__,
            "numpy": numpy.__version__, "trimesh": trimesh.__version__,
            "libigl": version("libigl"), "fpsample": version("fpsample"),
            "mesh_distance": "libigl AABB tree + fast winding number", "egl": egl_available(),
            "threads": torch.get_num_threads()}
    print(json.dumps(info, indent=1))
    return 0
