"""``dg3dlab ablate``: the paper's ablation table (Table 2) at classroom scale — run, resume or
only re-report a suite folder."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.loading import load_vae
from dg3dlab.cli.options import (add_data, add_device, add_guidance, add_noise_level, add_quiet, add_vae,
                                 add_workers)
from dg3dlab.cli.records import recorded_command, relative_path, write_run_manifest
from dg3dlab.core.errors import UsageError
from dg3dlab.core.provenance import git_commit, machine
from dg3dlab.data.resolve import training_pairs
from dg3dlab.data.samples import default_paper_vae_checkpoint, families_vae_checkpoint
from dg3dlab.experiments.ablation import (ABLATION_PRESETS, PROTOCOLS, ROWS, check_rows, rewrite_report,
                                         run_ablation)
from dg3dlab.vae.train import build_vae_from_checkpoint
from dg3dlab.workbench import smoke_setup

NAME = "ablate"
HELP = "the paper's ablation table (Table 2) at classroom scale"
COMMIT_AT_START = True   # the manifest records the commit the run started from


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``dg3dlab ablate``."""
    parser.add_argument("--preset", choices=tuple(ABLATION_PRESETS), default="classroom",
                        help="ablation preset: flow size, training and evaluation budget (default: classroom)")
    parser.add_argument("--seeds", type=arg.positive_int, default=1, help="seeds 0 … K-1 per trained row")
    parser.add_argument("--out", required=True, type=arg.output_dir, help="output folder (a rerun resumes it)")
    parser.add_argument("--rows", default=None, help="comma-separated subset of the rows (default: all)")
    add_vae(parser, "VAE checkpoint (default: the families-only classroom VAE, vae_classroom.pt; under "
                    "--protocol paper the global-decoder one; smoke: a tiny one made on the spot)")
    add_data(parser, "the VAE's")
    parser.add_argument("--report-only", action="store_true",
                        help="only rebuild the table and plots from the stored results in --out")
    parser.add_argument("--inception", default=None, metavar="WEIGHTS",
                        help="Inception-v3 weights file: report FID instead of the offline FD-HOG")
    add_device(parser)
    add_workers(parser, "processes for pair generation and for the row × seed runs "
                        "(the CPU threads are split between them)")
    parser.add_argument("--protocol", choices=sorted(PROTOCOLS), default=None,
                        help="how rows meet the VAE's decoder: paper (the paper's global decoder, rows "
                             "exactly the paper's; default VAE data_samples/checkpoints/vae_paper_decoder.pt) "
                             "or local (the classroom VAE, every row decoded at its own target's anchors); "
                             "default: the preset as configured")
    parser.add_argument("--test-data", default=None, metavar="DIR",
                        help="an untouched pair folder for the final evaluation (all its pairs); "
                             "default: the held-out split of --data")
    parser.add_argument("--eval-shapes", type=arg.positive_int, default=None,
                        help="how many evaluation shapes (default: the preset's)")
    parser.add_argument("--steps", type=arg.positive_int, default=None,
                        help="flow-training steps of every trained row (default: the preset's, 250 in "
                             "classroom); a convergence point every 50 steps")
    add_noise_level(parser, None, "sampling noise level of every row (default: the preset's, 0)")
    add_guidance(parser, arg.positive_float, None,
                 "sampling guidance scale of every row (default: the preset's, 1)")
    parser.add_argument("--pixel-aligned", action="store_true",
                        help="every row's image pathway also samples the prompt's features where each "
                             "token's anchor projects, as the shipped refiner does (--protocol local only)")
    parser.add_argument("--paper-inference", action="store_true",
                        help="also evaluate `full` at the paper's inference settings (noise level 100, "
                             "guidance 4) beside ours")
    add_quiet(parser)


def ablation_config(args: argparse.Namespace):
    """The preset's :class:`~dg3dlab.experiments.ablation.AblationConfig` with the options given
    on the command line (a :class:`UsageError` for a combination that cannot run)."""
    cfg = ABLATION_PRESETS[args.preset]
    changes = {"protocol": args.protocol, "eval_shapes": args.eval_shapes, "steps": args.steps,
               "noise_level": args.noise_level, "guidance": args.guidance,
               "paper_inference": args.paper_inference or None,
               "pixel_aligned": args.pixel_aligned or None}
    if changes["pixel_aligned"] and args.protocol == "paper":
        raise UsageError("--pixel-aligned needs --protocol local: the paper protocol is the paper's "
                         "rows exactly, whose image pathway is cross-attention only")
    return replace(cfg, **{k: v for k, v in changes.items() if v is not None})


def selected_rows(text: str | None) -> list[str]:
    """The rows of ``--rows`` (comma-separated; None: every default row), each one a suite can run."""
    rows = [r.strip() for r in text.split(",") if r.strip()] if text else list(ROWS)
    try:
        return check_rows(rows)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def report_only(out: Path) -> int:
    """Rebuild the table and plots of the suite in ``out`` from its stored results and print it."""
    if not (out / "manifest.json").is_file():
        raise UsageError(f"{out}: no ablation run here (no manifest.json) to report on")
    rewrite_report(out)
    print((out / "ablation.md").read_text())
    return 0


def run(args: argparse.Namespace) -> int:
    """Run (or resume, or only re-report) the ablation table in ``--out`` and print it."""
    rows = selected_rows(args.rows)
    out = Path(args.out)
    if args.report_only:
        return report_only(out)
    cfg = ablation_config(args)   # a bad combination of options fails before any set-up work
    t0 = time.perf_counter()
    if args.preset == "smoke" and args.vae is None:
        # The smoke suite is self-contained: tiny pairs and a tiny VAE made on the spot, with
        # the decoder its protocol needs.
        root, vae_ckpt = smoke_setup(out / "setup", progress=not args.quiet,
                                     decoder=PROTOCOLS.get(cfg.protocol))
        vae, _ = build_vae_from_checkpoint(vae_ckpt, device=args.device)
    else:
        # the committed tables' VAEs: the global decoder under `paper`, else the families-only VAE
        vae_path = args.vae or (default_paper_vae_checkpoint() if args.protocol == "paper"
                                else families_vae_checkpoint())
        vae, vae_payload, vae_ckpt = load_vae(vae_path, args.device)
        root = training_pairs(vae_payload["train_config"], args.data, args.workers, quiet=args.quiet)
    summary = run_ablation(out, vae, root, cfg, list(range(args.seeds)),
                           rows, features="inception" if args.inception else "hog",
                           inception=args.inception, device=args.device, progress=not args.quiet,
                           preset=args.preset, workers=args.workers, eval_data=args.test_data,
                           eval_split=None)
    write_run_manifest(out, {
        "command": recorded_command(args),
        "commit": git_commit(), "preset": args.preset, "seeds": args.seeds, "rows": rows,
        "workers": args.workers, "protocol": cfg.protocol or "as configured",
        "evaluation": summary.get("evaluation"),
        "vae": relative_path(vae_ckpt), "vae_sha256": summary["vae_sha256"], "data": relative_path(root),
        "device": args.device, "seconds_this_call": round(time.perf_counter() - t0, 1),
        "machine": machine()})
    print((out / "ablation.md").read_text())
    print(f"{out}: ablation.json, ablation.csv, ablation.md, bars.png, curves.png")
    return 0
