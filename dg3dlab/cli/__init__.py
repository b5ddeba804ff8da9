"""The ``dg3dlab`` command: one sub-command per stage, ``--help`` on each.

Errors a user can cause (bad mesh, missing data, bad option) print one line
``dg3dlab: error: …`` on stderr and exit with status 2 — never a traceback.
"""

from __future__ import annotations

import argparse
import sys

from dg3dlab.cli.commands import COMMANDS
from dg3dlab.core.distributed import teardown
from dg3dlab.core.errors import Dg3dError
from dg3dlab.core.hardware import retain_freed_memory
from dg3dlab.core.provenance import git_commit
from dg3dlab.geometry.grid import EmptySurfaceError


def build_parser() -> argparse.ArgumentParser:
    """The ``dg3dlab`` argument parser: one sub-parser per module of :data:`COMMANDS`, which adds
    its own options (each with its help and type check) and whose ``run`` becomes ``func``."""
    p = argparse.ArgumentParser(prog="dg3dlab", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in COMMANDS:
        s = sub.add_parser(command.NAME, help=command.HELP, description=command.HELP)
        command.add_arguments(s)
        s.set_defaults(func=command.run, commit_at_start=getattr(command, "COMMIT_AT_START", False))
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the ``dg3dlab`` command on ``argv`` (default: ``sys.argv[1:]``) → exit status: 0 on
    success, 2 with one ``dg3dlab: error: …`` line for a user's error, 130 when interrupted."""
    parser = build_parser()
    args = parser.parse_args(argv)
    # Process-wide, so set here at the entry point and not in the library: decoding chunks and
    # training steps reuse the pages the last one freed (DG3DLAB_MALLOC=default opts out).
    retain_freed_memory()
    args.argv = list(sys.argv[1:] if argv is None else argv)  # recorded in manifests
    if args.commit_at_start:
        git_commit()   # the commit a long run started from (cached for its manifest)
    try:
        return args.func(args)
    except (Dg3dError, EmptySurfaceError) as exc:
        print(f"dg3dlab: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:   # the disk or the file system refused (full, permissions, …)
        print(f"dg3dlab: error: {exc.strerror or exc}"
              + (f": {exc.filename}" if exc.filename else ""), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dg3dlab: interrupted", file=sys.stderr)
        return 130
    finally:
        if "torch.distributed" in sys.modules:   # leave a torchrun process group cleanly
            teardown()
