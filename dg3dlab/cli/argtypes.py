"""Argument types of the ``dg3dlab`` command: each refuses a bad value with one line, before
any work starts (argparse prints it as ``dg3dlab COMMAND: error: …`` and exits 2)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from dg3dlab.core.errors import UsageError
from dg3dlab.core.hardware import check_device
from dg3dlab.refiner.flow import NoiseSchedule


def positive_int(text: str) -> int:
    """An integer ≥ 1 (a count of pairs, steps, points, processes …)."""
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, not {text}")
    return value


def nonnegative_int(text: str) -> int:
    """An integer ≥ 0 (e.g. training steps, where 0 keeps the untrained model)."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or a positive integer, not {text}")
    return value


def seed(text: str) -> int:
    """A random seed both numpy and torch accept: an integer in 0 .. 2**32 - 1."""
    value = int(text)
    if not 0 <= value < 2**32:   # numpy's and torch's common range
        raise argparse.ArgumentTypeError(f"a seed must be in 0 .. 2**32 - 1, not {text}")
    return value


def positive_float(text: str) -> float:
    """A number > 0 (nan refused): a learning rate, a distance, a band width."""
    value = float(text)
    if not value > 0:   # also refuses nan
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text}")
    return value


def finite_float(text: str) -> float:
    """Any finite number, negative or zero included (nan and ±inf refused)."""
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, not {text}")
    return value


def unit_float(text: str) -> float:
    """A share in [0, 1] (nan refused)."""
    value = float(text)
    if not 0.0 <= value <= 1.0:   # also refuses nan
        raise argparse.ArgumentTypeError(f"must be a share between 0 and 1, not {text}")
    return value


def png_path(text: str) -> str:
    """A picture to write at the end of a long command: refused up front, not after the work."""
    path = Path(text)
    if path.suffix.lower() != ".png":
        raise argparse.ArgumentTypeError(f"a picture is written as PNG: {text} does not end in .png")
    return output_file(text)


def device(text: str) -> str:
    """cpu, cuda or cuda:N — refused at once where torch cannot compute (no CUDA here, a typo)."""
    try:
        return check_device(text)
    except UsageError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def output_file(text: str) -> str:
    """A file to write at the end: refused up front when it could not be written (a folder
    already there, or a plain file where one of its folders should be)."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder; give a file name")
    _writable_parent(path, text)
    return text


def output_dir(text: str) -> str:
    """A folder to write into (made if missing): refused up front when a file is in the way."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, not a folder")
    _writable_parent(path, text)
    return text


def labelled_folder(text: str) -> tuple[str, str]:
    """``LABEL=FOLDER``, an existing folder with its column label (e.g. paper=results/ablation-paper)."""
    label, sep, folder = text.partition("=")
    if not sep or not label.strip() or not folder.strip():
        raise argparse.ArgumentTypeError(f"expected LABEL=FOLDER, not {text!r}")
    if not Path(folder).is_dir():
        raise argparse.ArgumentTypeError(f"{folder} is not a folder")
    return label.strip(), folder


def _writable_parent(path: Path, text: str) -> None:
    for parent in path.absolute().parents:   # the nearest one that exists must be a folder
        if parent.exists():
            if not parent.is_dir():
                raise argparse.ArgumentTypeError(f"cannot write {text}: {parent} is a file, not a folder")
            return


MIN_GRID_RESOLUTION = 8   # below this marching cubes cannot show a shape


def grid_resolution(text: str) -> int:
    """Points a side of a marching-cubes grid: an integer ≥ MIN_GRID_RESOLUTION."""
    value = int(text)
    if value < MIN_GRID_RESOLUTION:
        raise argparse.ArgumentTypeError(f"a grid needs at least {MIN_GRID_RESOLUTION} points a side, not {text}")
    return value


def noise_level(text: str) -> int:
    """An integer DDPM noise level added to z0 (noise augmentation): 0 (off) .. the schedule's last level."""
    value, top = int(text), NoiseSchedule().n_levels
    if not 0 <= value <= top:
        raise argparse.ArgumentTypeError(f"the noise level is an integer in 0 .. {top}, not {text}")
    return value
