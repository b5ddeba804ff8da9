"""``dg3dlab eval-shapes``: coarse input, VAE(clean shape) and refined shape against the clean
shape, per shape, on named sets (in-family pairs, composed shapes, simple shapes, out-of-family
meshes) or any pair folder, mesh folder or mesh file (:mod:`dg3dlab.experiments.generalisation`)."""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.loading import load_refiner
from dg3dlab.cli.options import (add_points, add_quiet, add_refiner, add_sampler_options, add_workers,
                                 refine_settings)
from dg3dlab.cli.records import recorded_command, relative_path
from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.core.checkpoint import weights_digest
from dg3dlab.core.provenance import git_commit, machine
from dg3dlab.data.samples import default_vae_checkpoint
from dg3dlab.core.errors import DataError
from dg3dlab.experiments.generalisation import (NAMED_SETS, evaluate_cases, resolve_set, rows_table,
                                                side_by_side, summarise, summary_table)
from dg3dlab.pipeline import refine_mesh
from dg3dlab.refiner.ood import resolve_calibration
from dg3dlab.viz.preview import render_shape_panels, save_shape_sheet

NAME = "eval-shapes"
HELP = "refined vs coarse vs VAE(clean) per shape, in and beyond the ten families"
COMMIT_AT_START = True


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab eval-shapes``."""
    parser.add_argument("sets", nargs="+", metavar="SET",
                        help=f"{', '.join(NAMED_SETS)}, a pair folder, a folder of meshes or a mesh file")
    parser.add_argument("--out", required=True, type=arg.output_dir,
                        help="folder for README.md, summary.json and one folder per set (rows.json "
                             "— the resumable cache —, table.md, sheet*.jpg; the rendered panels/ stay for a "
                             "rerun's sheets)")
    parser.add_argument("--label", default="this run", help="this run's name in the --beside table")
    parser.add_argument("--beside", action="append", default=[], type=arg.labelled_folder,
                        metavar="LABEL=DIR",
                        help="another eval-shapes folder (its summary.json) to set beside this run in "
                             "README.md, set by set (repeatable)")
    parser.add_argument("--no-sheet", action="store_true", help="no picture sheets (faster)")
    add_refiner(parser)
    add_points(parser)
    add_workers(parser, "processes for pair generation (when a named set's pairs are made)")
    add_quiet(parser)
    add_sampler_options(parser)


def run(args: argparse.Namespace) -> int:
    """Measure every set, write its table and sheets, and the summary of all of them."""
    t0 = time.perf_counter()
    refiner, _, vae, _, ckpt = load_refiner(args.refiner, args.vae, args.device)
    vae_path = Path(args.vae) if args.vae else default_vae_checkpoint()
    settings = refine_settings(args)
    resolved = [resolve_set(spec, args.workers, args.quiet) for spec in args.sets]   # bad names fail first
    beside = {label: read_summary(Path(folder)) for label, folder in args.beside}
    calibration, where = resolve_calibration(vae, "auto", ckpt)

    def refine(coarse, image):   # `dg3dlab refine IN -o OUT`'s path (with --image for a pair's prompt)
        result = refine_mesh(refiner, vae, coarse, image, settings, calibration=calibration or None)
        return result.refined, result.ood

    refine_key = {"refiner": weights_digest(refiner)[:16],
                  "calibration": None if calibration is None else [calibration.score, calibration.threshold]}
    out = Path(args.out)
    summaries = []
    for name, cases in resolved:
        folder = out / name
        panels = None if args.no_sheet else (
            lambda shape, meshes, folder=folder: render_shape_panels(meshes, folder / "panels" / shape))
        rows = evaluate_cases(cases(), vae, refine, folder, refine_key, settings, args.points,
                              on_meshes=panels, progress=not args.quiet)
        summary = summarise(name, rows)
        summaries.append(summary)
        atomic_write_text(folder / "table.md", f"# {name}\n\n{rows_table(rows)}\n")
        if not args.no_sheet:
            save_shape_sheet(rows, folder, folder / "sheet.jpg", name)
    table = summary_table(summaries)
    record = {"command": recorded_command(args), "commit": git_commit(), "machine": machine(),
              "minutes": round((time.perf_counter() - t0) / 60, 1),
              "refiner": relative_path(ckpt), "refiner_sha256": weights_digest(refiner)[:16],
              "vae": relative_path(vae_path),
              "vae_sha256": weights_digest(vae)[:16], "settings": asdict(settings),
              "calibration": relative_path(Path(where)) if calibration is not None else where,
              "sets": {s.name: s.as_json() for s in summaries}}
    atomic_write_text(out / "summary.json", json.dumps(record, indent=1, default=str) + "\n")
    if beside:
        runs = {args.label: record["sets"], **{label: r["sets"] for label, r in beside.items()}}
        table += ("\n\nBeside " + ", ".join(f"*{label}* (`{folder}`: {beside[label]['command']}, "
                                               f"commit {beside[label]['commit']})"
                                               for label, folder in args.beside)
                  + ":\n\n" + side_by_side(runs))
    atomic_write_text(out / "README.md", readme(record, table))
    print(table)
    return 0


def read_summary(folder: Path) -> dict:
    """The ``summary.json`` of an earlier eval-shapes folder; a one-line DataError without one."""
    path = folder / "summary.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        raise DataError(f"{folder}: no readable summary.json of `dg3dlab eval-shapes` here") from None


def readme(record: dict, table: str) -> str:
    """The folder's README: what was run, on which models, and the summary table."""
    return (f"# Shapes in and beyond the ten families\n\n"
            f"Made by `{record['command']}` at commit {record['commit']} ({record['minutes']} min, "
            f"{record['machine']}).\n\n"
            f"Models: refiner `{record['refiner']}` (weights {record['refiner_sha256']}), VAE "
            f"`{record['vae']}` (weights {record['vae_sha256']}); OOD calibration: "
            f"{record['calibration']}.\n\n"
            f"Each shape's coarse input is its sparse-view degradation (pair sets: the stored one; "
            f"mesh sets: `dg3dlab degrade --method sparse_view --seed 0` of the normalised mesh). "
            f"CD-L1 to the clean shape; *refined / coarse* and *VAE(clean) / coarse* are ratios of "
            f"means with 95 % bootstrap intervals over shapes; *improved*: refined CD-L1 ≤ the "
            f"coarse input's; *VAE(clean)*: the clean shape through the VAE alone, the ceiling of "
            f"any refinement; *hurt ones warned*: of the shapes refinement makes > 1.2× worse, how "
            f"many the out-of-distribution check flags. Per-shape tables and picture sheets: one "
            f"folder per set.\n\n{table}\n")
