"""Run every notebook top to bottom (classroom mode unless --smoke) and record the wall time of each.

    .venv/bin/python scripts/time_notebooks.py [--smoke] [--only 05,06] [--out results/notebook_times.json]

Uses nbclient (what nbmake uses) with notebooks/ as the working directory; outputs are discarded.
The times go to a JSON file (merged with what is there) with the commit and the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import nbformat

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "scripts"))

from dg3dlab.core.atomic import atomic_write_text  # noqa: E402
from dg3dlab.core.provenance import git_commit, machine  # noqa: E402
from build_book import BookError, execute  # noqa: E402  (the one notebook runner, with its retries)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="DG3DLAB_SMOKE=1 (what the tests run)")
    ap.add_argument("--only", default=None, help="comma-separated notebook number prefixes")
    ap.add_argument("--out", default=str(REPO / "results" / "notebook_times.json"))
    ap.add_argument("--executed", default=None, help="also save the executed notebooks in this folder")
    ap.add_argument("--cell-timeout", type=int, default=300, help="seconds one cell may take")
    ap.add_argument("--attempts", type=int, default=3, help="runs of a notebook whose cell timed out")
    args = ap.parse_args()
    mode = "smoke" if args.smoke else "classroom"
    os.environ["DG3DLAB_SMOKE"] = "1" if args.smoke else "0"
    os.environ.setdefault("DG3DLAB_STATIC", "1")
    notebooks = sorted((REPO / "notebooks").glob("*.ipynb"))
    if args.only:
        keep = tuple(args.only.split(","))
        notebooks = [p for p in notebooks if p.name.startswith(keep)]
    out = Path(args.out)
    record = json.loads(out.read_text()) if out.exists() else {}
    for path in notebooks:
        # build_book.execute reruns a notebook whose cell times out (a known jupyter_client /
        # nbclient race: kernel idle, client waiting) and names a failing cell in one line.
        try:
            nb, seconds, attempt = execute(path, args.cell_timeout, args.attempts)
        except BookError as err:
            print(f"time_notebooks: {err}", file=sys.stderr, flush=True)
            return 1
        record.setdefault(mode, {})[path.stem] = {"seconds": round(seconds, 1), "attempt": attempt,
                                                  "commit": git_commit(),
                                                  "machine": machine(),
                                                  "date": time.strftime("%Y-%m-%d %H:%M")}
        print(f"{path.stem:<40s} {seconds:7.1f} s ({mode})", flush=True)
        if args.executed:
            Path(args.executed).mkdir(parents=True, exist_ok=True)
            nbformat.write(nb, Path(args.executed) / path.name)
        atomic_write_text(out, json.dumps(record, indent=1, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
