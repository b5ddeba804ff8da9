"""Solutions for instructors, kept apart from the notebooks: 07 · Refine your own mesh, "Try it" 3.

``setup()`` writes a broken mesh file (an OBJ with a NaN vertex); each ``solve_*`` computes the answer
its check in :mod:`dg3dlab.course` expects — here by running the ``dg3dlab`` command itself. ``CHECKS``
maps every check to its solution and the inputs it is checked against.
``python notebooks/solutions/07_solutions.py`` prints every check's result.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
from pathlib import Path

from dg3dlab import course


def setup(folder: str | Path | None = None) -> dict:
    """A mesh file with NaN coordinates in ``folder`` (default: a new temporary one) → {"path"}."""
    folder = Path(folder or tempfile.mkdtemp(prefix="dg3dlab-broken-"))
    path = folder / "broken.obj"
    path.write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    return {"path": path}


def solve_broken_file(inp: dict) -> dict:
    """3 · Run ``dg3dlab refine`` on the broken file (as ``python -m dg3dlab.cli``, the same entry
    point) → its exit code and stderr."""
    path = Path(inp["path"])
    out = subprocess.run([sys.executable, "-m", "dg3dlab.cli", "refine", str(path), "-o",
                          str(path.with_name("refined.ply"))], capture_output=True, text=True, timeout=120)
    return {"exit_code": out.returncode, "message": out.stderr}


CHECKS = {   # check in dg3dlab.course → (solution, the inputs it is checked against)
    "check_07_broken_file": (solve_broken_file, ("path",)),
}

if __name__ == "__main__":
    course.print_checks(CHECKS, setup())
