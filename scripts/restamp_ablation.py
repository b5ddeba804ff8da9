"""Carry committed ablation rows over to the current code, once reruns have shown its numbers unchanged.

    .venv/bin/python scripts/restamp_ablation.py --rerun runs/eq-paper-new \
        --against runs/eq-paper-base [--restamp results/ablation-paper results/ablation-local …]

A stored row is reused only while its key (:func:`dg3dlab.experiments.ablation.row_identity`:
every config, the VAE, the pair folders and the code digest) is unchanged, so a change to the code
that computes the numbers marks every committed row stale, even a change that moves code without
changing a single number. This command checks that claim instead of assuming it:

1. **Compare.** ``--against`` is an ``ablate`` run made by the code that made the committed rows
   (a checkout of their commit), ``--rerun`` the same command run by the current code on the same
   machine (floating-point results differ between processors, so runs on two machines are not
   compared). Every row × seed of ``--rerun`` must equal its namesake in ``--against`` in every
   stored number (metrics, curve, coarse curve target, inference settings; not the seconds), and
   its key must equal the namesake's key restamped. Any difference: exit 1, nothing written.
2. **Restamp** (only with ``--restamp``, only when 1. passed, and only folders whose rows carry
   the code digest of ``--against``): every ``runs/*/result.json`` of each folder gets the
   current key (its own configs, VAE and pair folders, the current code digest and the current
   config fields), and ``ablation.json`` the current code digest. Numbers are not touched. Files
   are written atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.experiments.ablation import AblationConfig, code_version, row_identity

SUITE_KEYS = ("config", "vae_sha256", "data", "features", "eval")
"""The parts of a row's key that belong to the suite (everything but the code and the row)."""
NOT_NUMBERS = ("identity", "seconds", "train_seconds")
"""What a rerun may change in a result.json: its key and its timings."""


def current_identity(result: dict) -> dict:
    """The key a stored ``result`` (a result.json dict) has under the current code."""
    stored = result["identity"]
    suite = {k: stored[k] for k in SUITE_KEYS} | {"code_version": code_version()}
    return row_identity(suite, AblationConfig(**stored["config"]), result["row"])


def numbers(result: dict) -> dict:
    """Everything a result.json records but its key and timings."""
    return {k: v for k, v in result.items() if k not in NOT_NUMBERS}


def compare(rerun: Path, committed: Path) -> list[str]:
    """Lines naming each difference between the rows of ``rerun`` and their committed namesakes."""
    problems, files = [], sorted((rerun / "runs").glob("*/result.json"))
    if not files:
        return [f"{rerun}: no runs/*/result.json to compare"]
    for fresh_file in files:
        name = fresh_file.parent.name
        old_file = committed / "runs" / name / "result.json"
        if not old_file.is_file():
            problems.append(f"{name}: not in {committed}")
            continue
        fresh, old = json.loads(fresh_file.read_text()), json.loads(old_file.read_text())
        for key in sorted(set(numbers(fresh)) | set(numbers(old))):
            if fresh.get(key) != old.get(key):
                problems.append(f"{name}: '{key}' differs")
        if fresh["identity"] != current_identity(old):
            problems.append(f"{name}: the rerun's key is not the committed row's restamped key")
        else:
            print(f"{name}: every number equal, keys agree")
    return problems


def restamp(folder: Path) -> int:
    """Give every result.json of ``folder`` its current key, and ablation.json the current code
    digest; returns how many rows were restamped."""
    files = sorted((folder / "runs").glob("*/result.json"))
    for path in files:
        result = json.loads(path.read_text())
        result["identity"] = current_identity(result)
        atomic_write_text(path, json.dumps(result, indent=1))
    summary = folder / "ablation.json"
    if summary.is_file():
        table = json.loads(summary.read_text())
        if "code_version" in table:
            table["code_version"] = code_version()
            atomic_write_text(summary, json.dumps(table, indent=1))
    return len(files)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rerun", type=Path, required=True, help="an ablate folder made by the current code")
    ap.add_argument("--against", type=Path, required=True, help="the same command run by the committed rows' code")
    ap.add_argument("--restamp", type=Path, nargs="*", default=[],
                    help="committed folders to carry over once the comparison passes")
    args = ap.parse_args(argv)
    problems = compare(args.rerun, args.against)
    if problems:
        print("\n".join(problems), file=sys.stderr)
        print(f"not restamped: {len(problems)} difference(s)", file=sys.stderr)
        return 1
    reference = {json.loads(f.read_text())["identity"]["code_version"]
                 for f in (args.against / "runs").glob("*/result.json")}
    for folder in args.restamp:
        codes = {json.loads(f.read_text())["identity"]["code_version"]
                 for f in (folder / "runs").glob("*/result.json")}
        if not codes or not codes <= reference:
            print(f"{folder}: its rows carry code {', '.join(sorted(codes)) or 'none'}, not the "
                  f"compared code {', '.join(sorted(reference))}; not restamped", file=sys.stderr)
            return 1
    for folder in args.restamp:
        print(f"{folder}: {restamp(folder)} rows restamped to code {code_version()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
