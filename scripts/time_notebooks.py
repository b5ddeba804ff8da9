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
from nbclient import NotebookClient

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from dg3dlab._atomic import atomic_write_text  # noqa: E402
from dg3dlab._provenance import git_commit, machine  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="DG3DLAB_SMOKE=1 (what the tests run)")
    ap.add_argument("--only", default=None, help="comma-separated notebook number prefixes")
    ap.add_argument("--out", default=str(REPO / "results" / "notebook_times.json"))
    ap.add_argument("--executed", default=None, help="also save the executed notebooks in this folder")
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
        nb = nbformat.read(path, as_version=4)
        t0 = time.perf_counter()
        NotebookClient(nb, timeout=900, kernel_name="python3",
                       resources={"metadata": {"path": str(path.parent)}}).execute()
        seconds = time.perf_counter() - t0
        record.setdefault(mode, {})[path.stem] = {"seconds": round(seconds, 1), "commit": git_commit(),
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
