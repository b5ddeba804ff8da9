"""The ``dg3dlab`` command: one sub-command per stage, ``--help`` on each.

Errors a user can cause (bad mesh, missing data, bad option) print one line
``dg3dlab: error: …`` on stderr and exit with status 2 — never a traceback.
"""

from __future__ import annotations

import argparse
import sys

from dg3dlab.cli import argtypes as arg
from dg3dlab.cli.commands import (cmd_pairs, cmd_degrade, cmd_compare, cmd_curation_table,
                                  cmd_samples, cmd_demo, cmd_train_vae, cmd_eval_vae,
                                  cmd_train_flow, cmd_eval_flow, cmd_ablate, cmd_table2, cmd_refine, cmd_bench,
                                  cmd_info)
from dg3dlab.core.distributed import teardown
from dg3dlab.core.errors import Dg3dError
from dg3dlab.core.hardware import retain_freed_memory
from dg3dlab.core.provenance import git_commit
from dg3dlab.data.config import PAIR_PRESETS
from dg3dlab.data.degrade import DEFAULT_DEGRADATION, DEGRADATIONS
from dg3dlab.experiments.ablation import ABLATION_PRESETS, PROTOCOLS
from dg3dlab.geometry.grid import EmptySurfaceError
from dg3dlab.refiner.config import DIT_PRESETS, FLOW_TRAIN_PRESETS, VARIANTS
from dg3dlab.refiner.flow import SAMPLERS
from dg3dlab.vae.config import VAE_PRESETS, VAE_TRAIN_PRESETS

# The --preset choices, from the preset tables: a preset needs an entry in every table it reads.
PAIR_PRESET_NAMES = tuple(PAIR_PRESETS)
VAE_PRESET_NAMES = tuple(n for n in VAE_TRAIN_PRESETS if n in VAE_PRESETS)
FLOW_PRESET_NAMES = tuple(n for n in FLOW_TRAIN_PRESETS if n in DIT_PRESETS)   # also the DiT preset
ABLATION_PRESET_NAMES = tuple(ABLATION_PRESETS)

# The --split choices of eval-vae and eval-flow.
SPLITS = ("train", "heldout", "all")

# Commands whose manifest records the commit they started from (read at once, cached).
RECORDS_COMMIT_AT_START = ("train-vae", "train-flow", "ablate", "pairs")


def build_parser() -> argparse.ArgumentParser:
    """The ``dg3dlab`` argument parser: one sub-parser per command, each option with its help and
    its type check (``argtypes``), each command's ``func`` the ``cmd_*`` that runs it."""
    p = argparse.ArgumentParser(prog="dg3dlab", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("pairs", help="make coarse–fine training pairs (cached, resumable)")
    s.add_argument("--n", type=arg.positive_int, required=True, help="number of pairs")
    s.add_argument("--seed", type=arg.seed, default=0, help="dataset seed (fixes shapes and split)")
    s.add_argument("--out", required=True, type=arg.output_dir, help="output directory")
    s.add_argument("--degrade", choices=sorted(DEGRADATIONS), default=None,
                   help=f"degradation (default: {DEFAULT_DEGRADATION})")
    s.add_argument("--workers", type=arg.positive_int, default=1, help="processes")
    s.add_argument("--preset", choices=PAIR_PRESET_NAMES, default="classroom",
                   help="pair preset: sample counts and mesh resolutions (default: classroom)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_pairs)

    s = sub.add_parser("degrade", help="make a coarse version of any mesh file")
    s.add_argument("input", help="mesh file (OBJ/PLY/STL/OFF/GLB)")
    s.add_argument("-o", "--output", required=True, type=arg.output_file, help="output mesh (format from extension)")
    s.add_argument("--method", choices=sorted(DEGRADATIONS), default=DEFAULT_DEGRADATION,
                   help=f"degradation (default: {DEFAULT_DEGRADATION})")
    s.add_argument("--seed", type=arg.seed, default=0, help="seed of the degradation's random choices")
    s.add_argument("--max-faces", type=arg.positive_int, default=2_000_000,
                   help="refuse an input with more faces than this (default: 2000000)")
    s.set_defaults(func=cmd_degrade)

    s = sub.add_parser("compare", help="Chamfer, F-score, normal consistency, IoU of two meshes")
    s.add_argument("pred", help="mesh to measure (OBJ/PLY/STL/OFF/GLB)")
    s.add_argument("gt", help="reference mesh (OBJ/PLY/STL/OFF/GLB)")
    s.add_argument("--points", type=arg.positive_int, default=100_000,
                   help="surface and volume samples per metric (default: 100000)")
    s.add_argument("--tau", type=arg.positive_float, default=0.01,
                   help="F-score distance threshold, in the meshes' units (default: 0.01)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=cmd_compare)

    s = sub.add_parser("curation-table",
                       help="coarse-vs-fine metrics per degradation × family (markdown + JSON)")
    s.add_argument("--per-family", type=arg.positive_int, default=3,
                   help="shapes averaged per family (default: 3)")
    s.add_argument("--seed", type=arg.seed, default=0, help="dataset seed (fixes the shapes)")
    s.add_argument("--preset", choices=PAIR_PRESET_NAMES, default="classroom",
                   help="pair preset the shapes are made with (default: classroom)")
    s.add_argument("--points", type=arg.positive_int, default=100_000,
                   help="surface and volume samples per metric (default: 100000)")
    s.add_argument("--out", required=True, type=arg.output_dir,
                   help="output folder for the table (markdown + JSON)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_curation_table)

    s = sub.add_parser("samples", help="regenerate data_samples/ (one pair per family)")
    s.add_argument("--out", default="data_samples", type=arg.output_dir,
                   help="output folder (default: data_samples)")
    s.add_argument("--seed", type=arg.seed, default=2025, help="seed of the sample pairs (default: 2025)")
    s.set_defaults(func=cmd_samples)

    s = sub.add_parser("demo", help="run the pipeline on the shipped samples and write a picture")
    s.add_argument("--samples", default=None, help="samples folder (default: the shipped one)")
    s.add_argument("--out", default="out/demo", type=arg.output_dir,
                   help="output folder for the pictures (default: out/demo)")
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("train-vae", help="train the VecSet VAE (checkpoints, --resume)")
    s.add_argument("--preset", choices=VAE_PRESET_NAMES, default="classroom",
                   help="VAE preset: architecture, training schedule and pairs (default: classroom)")
    s.add_argument("--out", required=True, type=arg.output_file, help="weights checkpoint to write (state saved beside it)")
    s.add_argument("--steps", type=arg.positive_int, default=None, help="override the preset's steps")
    s.add_argument("--resume", action="store_true", help="continue from the saved state")
    s.add_argument("--init", default=None, metavar="CKPT",
                   help="warm-start from this VAE checkpoint's weights (fine-tuning; same architecture)")
    s.add_argument("--lr", type=arg.positive_float, default=None, help="override the preset's peak learning rate")
    s.add_argument("--batch-size", type=arg.positive_int, default=None,
                   help="override the preset's shapes a step (over all processes)")
    s.add_argument("--decoder-window", action="store_true",
                   help="local decoder: weigh each token by 1 − d²/r² (r: the (k+1)-th nearest anchor's "
                        "distance), so the decoded field is continuous")
    s.add_argument("--data", default=None, help="a pair folder made by `dg3dlab pairs` (default: made under runs/)")
    s.add_argument("--device", default="cpu", type=arg.device, help="cpu (default) or cuda")
    s.add_argument("--workers", type=arg.positive_int, default=2, help="processes for pair generation")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=cmd_train_vae)

    s = sub.add_parser("eval-vae", help="metrics of a VAE checkpoint on a pair folder (default: held-out pairs)")
    s.add_argument("--ckpt", default=None, help="default: the shipped classroom checkpoint")
    s.add_argument("--data", default=None, metavar="DIR",
                   help="any pair folder made by `dg3dlab pairs` (default: the checkpoint's, made if missing)")
    s.add_argument("--split", choices=SPLITS, default="heldout",
                   help="which pairs of the folder: train, heldout (default) or all")
    s.add_argument("--resolution", type=arg.grid_resolution, default=64,
                   help="marching-cubes grid of the decoded meshes (default: 64)")
    s.add_argument("--points", type=arg.positive_int, default=100_000,
                   help="surface and volume samples per metric (default: 100000)")
    s.add_argument("--max-shapes", type=arg.positive_int, default=None,
                   help="evaluate only the first this many shapes of the split (default: all)")
    s.add_argument("--device", default="cpu", type=arg.device, help="cpu (default) or cuda")
    s.add_argument("--workers", type=arg.positive_int, default=2,
                   help="processes for pair generation (when the pairs are made)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--record", action="store_true", help="store the metrics in the checkpoint's manifest")
    s.add_argument("--narrow-band", type=arg.positive_float, default=None,
                   help="decode exactly only near the surface: within this band and along every crossing "
                        "(e.g. 0.03; several times faster, the same mesh on measured shapes)")
    s.add_argument("--encodings", type=arg.positive_int, default=1,
                   help="mesh the mean field of this many encodings of each shape (other random points and "
                        "FPS anchors each; a test-time ensemble at this many times the decoding cost)")
    s.add_argument("--level", type=arg.finite_float, default=0.0,
                   help="mesh the decoded SDF's level set at this value instead of 0 (world units; "
                        "> 0 thickens every part, < 0 thins it)")
    s.add_argument("--preview", default=None, metavar="PNG", type=arg.png_path,
                   help="also write a picture of a few held-out shapes: fine / VAE(fine) / coarse / VAE(coarse)")
    s.add_argument("--preview-shapes", type=arg.positive_int, default=6, help="shapes in --preview (one per family)")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=cmd_eval_vae)

    def refine_options(s):
        """The sampler options ``refine`` and ``eval-flow`` share."""
        s.add_argument("--steps", type=arg.positive_int, default=10, help="sampler steps")
        s.add_argument("--cfg", type=arg.finite_float, default=1.0, help="classifier-free guidance scale (1: off)")
        s.add_argument("--noise-aug", type=arg.noise_level, default=0, help="integer DDPM noise level added to z0")
        s.add_argument("--sampler", choices=tuple(SAMPLERS), default="euler",
                       help="ODE integrator of the flow (default: euler; heun: two velocity calls a step)")
        s.add_argument("--resolution", type=arg.grid_resolution, default=64, help="marching-cubes grid")
        s.add_argument("--seed", type=arg.seed, default=0,
                       help="seed of the surface samples, the query points and the noise (default: 0)")
        s.add_argument("--vae", default=None, help="VAE checkpoint (default: the shipped classroom one)")
        s.add_argument("--device", default="cpu", type=arg.device, help="cpu (default) or cuda")

    s = sub.add_parser("train-flow", help="train the flow refiner of one ablation variant")
    s.add_argument("--preset", choices=FLOW_PRESET_NAMES, default="classroom",
                   help="flow preset: DiT size and training schedule (default: classroom)")
    s.add_argument("--variant", choices=tuple(VARIANTS), default="full",
                   help="ablation variant of the method (default: full, the paper's)")
    s.add_argument("--out", required=True, type=arg.output_file, help="weights checkpoint to write (state saved beside it)")
    s.add_argument("--steps", type=arg.nonnegative_int, default=None, help="override the preset's steps (0: untrained)")
    s.add_argument("--resume", action="store_true", help="continue from the saved state")
    s.add_argument("--vae", default=None, help="VAE checkpoint (default: the shipped classroom one)")
    s.add_argument("--data", default=None, help="a pair folder made by `dg3dlab pairs` (default: the VAE's, made if missing)")
    s.add_argument("--device", default="cpu", type=arg.device, help="cpu (default) or cuda")
    s.add_argument("--workers", type=arg.positive_int, default=2, help="processes for pair generation")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=cmd_train_flow)

    s = sub.add_parser("eval-flow", help="metrics of a refiner checkpoint on a pair folder (default: held-out pairs)")
    s.add_argument("--ckpt", default=None, help="default: the shipped classroom refiner")
    s.add_argument("--data", default=None, metavar="DIR",
                   help="any pair folder made by `dg3dlab pairs` (default: the VAE's, made if missing)")
    s.add_argument("--split", choices=SPLITS, default="heldout",
                   help="which pairs of the folder: train, heldout (default) or all")
    s.add_argument("--points", type=arg.positive_int, default=100_000,
                   help="surface and volume samples per metric (default: 100000)")
    s.add_argument("--max-shapes", type=arg.positive_int, default=None,
                   help="evaluate only the first this many shapes of the split (default: all)")
    s.add_argument("--workers", type=arg.positive_int, default=2,
                   help="processes for pair generation (when the pairs are made)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--record", action="store_true", help="store the metrics in the checkpoint's manifest")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    refine_options(s)
    s.set_defaults(func=cmd_eval_flow)

    s = sub.add_parser("ablate", help="the paper's ablation table (Table 2) at classroom scale")
    s.add_argument("--preset", choices=ABLATION_PRESET_NAMES, default="classroom",
                   help="ablation preset: flow size, training and evaluation budget (default: classroom)")
    s.add_argument("--seeds", type=arg.positive_int, default=1, help="seeds 0 … K-1 per trained row")
    s.add_argument("--out", required=True, type=arg.output_dir, help="output folder (a rerun resumes it)")
    s.add_argument("--rows", default=None, help="comma-separated subset of the rows (default: all)")
    s.add_argument("--vae", default=None,
                   help="VAE checkpoint (default: the shipped one; smoke: a tiny one made on the spot)")
    s.add_argument("--data", default=None, help="a pair folder made by `dg3dlab pairs` (default: the VAE's)")
    s.add_argument("--report-only", action="store_true",
                   help="only rebuild the table and plots from the stored results in --out")
    s.add_argument("--inception", default=None,
                   help="Inception-v3 weights file: report FID instead of the offline FD-HOG")
    s.add_argument("--device", default="cpu", type=arg.device, help="cpu (default) or cuda")
    s.add_argument("--workers", type=arg.positive_int, default=2,
                   help="processes for pair generation and for the row × seed runs "
                        "(the CPU threads are split between them)")
    s.add_argument("--protocol", choices=sorted(PROTOCOLS), default=None,
                   help="how rows meet the VAE's decoder: paper (the paper's global decoder, rows "
                        "exactly the paper's; default VAE data_samples/checkpoints/vae_paper_decoder.pt) "
                        "or local (the classroom VAE, every row decoded at its own target's anchors); "
                        "default: the preset as configured")
    s.add_argument("--test-data", default=None,
                   help="an untouched pair folder for the final evaluation (all its pairs); "
                        "default: the held-out split of --data")
    s.add_argument("--eval-shapes", type=arg.positive_int, default=None,
                   help="how many evaluation shapes (default: the preset's)")
    s.add_argument("--steps", type=arg.positive_int, default=None,
                   help="flow-training steps of every trained row (default: the preset's, 250 in "
                        "classroom); a convergence point every 50 steps")
    s.add_argument("--noise-level", type=arg.noise_level, default=None,
                   help="inference noise level of every row (default: the preset's, 0)")
    s.add_argument("--guidance", type=arg.positive_float, default=None,
                   help="inference guidance scale of every row (default: the preset's, 1)")
    s.add_argument("--pixel-aligned", action="store_true",
                   help="every row's image pathway also samples the prompt's features where each "
                        "token's anchor projects, as the shipped refiner does (--protocol local only)")
    s.add_argument("--paper-inference", action="store_true",
                   help="also evaluate `full` at the paper's inference settings (noise level 100, "
                        "guidance 4) beside ours")
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=cmd_ablate)

    s = sub.add_parser("table2", help="the paper's Table 2 beside ablation folders of each protocol")
    s.add_argument("--from", dest="sources", action="append", required=True, type=arg.labelled_folder,
                   metavar="LABEL=FOLDER",
                   help="an ablation folder and its column label, e.g. paper=results/ablation-paper "
                        "(repeat for each protocol)")
    s.add_argument("--out", required=True, type=arg.output_dir,
                   help="output folder for table2.md, table2.json and table2.png")
    s.set_defaults(func=cmd_table2)

    s = sub.add_parser("refine", help="refine any coarse mesh (+ optional prompt image)")
    s.add_argument("input", help="mesh file (OBJ/PLY/STL/OFF/GLB)")
    s.add_argument("-o", "--output", required=True, type=arg.output_file, help="refined mesh (format from the extension)")
    s.add_argument("--image", default=None,
                   help="prompt image: the object's front view, as the training prompts (pixel-aligned "
                        "features read it by projecting each token with that camera); default: a "
                        "front view rendered from the input")
    s.add_argument("--ckpt", default=None, help="refiner checkpoint (default: the shipped one)")
    s.add_argument("--preview", default=None, type=arg.png_path, help="write an input-vs-refined PNG here")
    s.add_argument("--max-faces", type=arg.positive_int, default=2_000_000,
                   help="refuse an input with more faces than this (default: 2000000)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--json", action="store_true",
                   help="print one JSON object: the output, its faces, the prompt, the seconds per stage and "
                        "the input's out-of-distribution score and threshold")
    refine_options(s)
    s.set_defaults(func=cmd_refine)

    s = sub.add_parser("bench", help="time the hot paths against baselines measured in the same run")
    s.add_argument("--quick", action="store_true", help="smaller sizes (≤ 60 s)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--out", default=None, type=arg.output_file, help="also write the JSON here")
    s.add_argument("--plot", default=None, type=arg.png_path, help="write a PNG of speed-ups and scaling here")
    s.add_argument("--markdown", default=None, type=arg.output_file, help="write the README's tables (Markdown) here")
    s.set_defaults(func=cmd_bench)

    s = sub.add_parser("info", help="versions and backends in use")
    s.set_defaults(func=cmd_info)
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
    if args.command in RECORDS_COMMIT_AT_START:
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

