"""Where a result came from: the git commit and the machine, for manifests."""

from __future__ import annotations

import functools
import os
import platform
import subprocess
from pathlib import Path


@functools.lru_cache(maxsize=None)
def git_commit() -> str:
    """Short hash of the checkout this package runs from, or 'unknown' outside git.

    Read once per process (the CLI reads it when a command starts): a training run that lasts an
    hour records the code it started with, not whatever HEAD points to when it ends."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, check=True, cwd=Path(__file__).parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine() -> str:
    """E.g. 'x86_64 2 cores, Linux, Intel(R) Xeon(R) Processor @ 2.00GHz, no native bf16': timings
    from machines with and without native bf16 differ by ~2× (see :mod:`dg3dlab.core.hardware`)."""
    from dg3dlab.core.hardware import cpu_model, native_bf16

    bf16 = "native bf16" if native_bf16("cpu") else "no native bf16"
    return f"{platform.machine()} {os.cpu_count()} cores, {platform.system()}, {cpu_model()}, {bf16}"
