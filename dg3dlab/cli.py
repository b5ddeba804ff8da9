"""The ``dg3dlab`` command: one sub-command per stage, ``--help`` on each.

Errors a user can cause (bad mesh, missing data, bad option) print one line
``dg3dlab: error: …`` on stderr and exit with status 2 — never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from pathlib import Path


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, not {text}")
    return value


def _nonnegative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or a positive integer, not {text}")
    return value


def _seed(text: str) -> int:
    value = int(text)
    if not 0 <= value < 2**32:   # numpy's and torch's common range
        raise argparse.ArgumentTypeError(f"a seed must be in 0 .. 2**32 - 1, not {text}")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:   # also refuses nan
        raise argparse.ArgumentTypeError(f"must be a positive number, not {text}")
    return value


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a finite number, not {text}")
    return value


def _png_path(text: str) -> str:
    """A picture to write at the end of a long command: refused up front, not after the work."""
    path = Path(text)
    if path.suffix.lower() != ".png":
        raise argparse.ArgumentTypeError(f"a picture is written as PNG: {text} does not end in .png")
    return _output_file(text)


def _device(text: str) -> str:
    """cpu, cuda or cuda:N — refused at once where torch cannot compute (no CUDA here, a typo)."""
    from .errors import UsageError
    from .hardware import check_device

    try:
        return check_device(text)
    except UsageError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _output_file(text: str) -> str:
    """A file to write at the end: refused up front when it could not be written (a folder
    already there, or a plain file where one of its folders should be)."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder; give a file name")
    _writable_parent(path, text)
    return text


def _output_dir(text: str) -> str:
    """A folder to write into (made if missing): refused up front when a file is in the way."""
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, not a folder")
    _writable_parent(path, text)
    return text


def _writable_parent(path: Path, text: str) -> None:
    for parent in path.absolute().parents:   # the nearest one that exists must be a folder
        if parent.exists():
            if not parent.is_dir():
                raise argparse.ArgumentTypeError(f"cannot write {text}: {parent} is a file, not a folder")
            return


MIN_GRID_RESOLUTION = 8   # below this marching cubes cannot show a shape


def _grid_resolution(text: str) -> int:
    value = int(text)
    if value < MIN_GRID_RESOLUTION:
        raise argparse.ArgumentTypeError(f"a grid needs at least {MIN_GRID_RESOLUTION} points a side, not {text}")
    return value


def _noise_level(text: str) -> int:
    from .flow import NoiseSchedule

    value, top = int(text), NoiseSchedule().n_levels
    if not 0 <= value <= top:
        raise argparse.ArgumentTypeError(f"the noise-augmentation level is an integer in 0 .. {top}, not {text}")
    return value


def cmd_pairs(args) -> int:
    from dataclasses import replace

    from .config import pair_preset
    from .data.pairs import generate_pairs

    config = pair_preset(args.preset)
    if args.degrade:
        config = replace(config, degradation=args.degrade)
    report = generate_pairs(args.out, args.n, seed=args.seed, config=config, workers=args.workers,
                            progress=not args.quiet)
    print(f"{report.n} pairs in {args.out}: {report.generated} made, {report.reused} reused, "
          f"{report.seconds:.1f} s ({report.pairs_per_second:.2f} pairs/s); "
          f"train {len(report.train)}, held-out {len(report.heldout)}")
    return 0


def cmd_degrade(args) -> int:
    from .data.degrade import degrade
    from .geometry.io import load_mesh, normalize_mesh, save_mesh

    mesh = load_mesh(args.input, max_faces=args.max_faces)
    unit, norm = normalize_mesh(mesh)
    coarse = degrade(args.method, unit, seed=args.seed)
    save_mesh(norm.inverse_mesh(coarse), args.output)
    print(f"{args.output}: {len(coarse.faces)} faces ({args.method} of {len(mesh.faces)} faces)")
    return 0


def cmd_compare(args) -> int:
    from .geometry.io import load_mesh
    from .metrics import compare_meshes

    pred, gt = load_mesh(args.pred), load_mesh(args.gt)
    m = compare_meshes(pred, gt, n_points=args.points, tau=args.tau)
    if args.json:
        print(json.dumps(m.as_dict()))
    else:
        for k, v in m.as_dict().items():
            print(f"{k:>20s}  {v:.5f}")
    return 0


def cmd_curation_table(args) -> int:
    from .data.report import degradation_table, write_table

    rows = degradation_table(per_family=args.per_family, seed=args.seed, preset=args.preset,
                             n_points=args.points, progress=not args.quiet)
    paths = write_table(rows, args.out)
    print(Path(paths["md"]).read_text())
    return 0


def cmd_samples(args) -> int:
    from .data.samples import export_samples

    readme = export_samples(args.out, seed=args.seed)
    print(f"wrote {readme}")
    return 0


def cmd_demo(args) -> int:
    from .viz.demo import run_demo

    result = run_demo(args.samples, args.out)
    print(result.summary())
    from .data.samples import default_refiner_checkpoint, default_vae_checkpoint

    refiner = default_refiner_checkpoint()
    if not refiner.exists():
        print(f"(no refiner checkpoint at {refiner}: skipping the refinement part of the demo)")
        return 0
    from .viz.demo import run_refine_demo

    print(run_refine_demo(args.samples, args.out, refiner, default_vae_checkpoint()).summary())
    return 0


def _pairs_for(preset_name: str, n: int, seed: int, data: str | None, workers: int,
               quiet: bool, only_split: str | None = None) -> Path:
    """The pair folder to use: ``data`` if given (it must hold pairs), else made (or reused)
    under runs/."""
    from .config import pair_preset
    from .data.pairs import generate_pairs, read_pair_manifest

    if data:   # a folder named by the user must hold pairs: a typo must not start making them
        read_pair_manifest(data)
        return Path(data)
    # One folder per (preset, seed): pair i depends only on (seed, i), so a smaller or larger
    # request reuses every pair already made.
    root = Path("runs") / f"pairs-{preset_name}-s{seed}"
    manifest = root / "manifest.json"
    if manifest.exists():
        held = read_pair_manifest(root)
        # Never shrink a folder's manifest: a smaller request (the lecture preset's 400 pairs in
        # the classroom preset's 800-pair folder) reuses it and reads only its first n pairs.
        if held["n"] >= n and held.get("only_split") in (None, only_split):
            return root
    generate_pairs(root, n, seed=seed, config=pair_preset(preset_name), workers=workers,
                   progress=not quiet, only_split=only_split)
    return root


def cmd_train_vae(args) -> int:
    from .train import train_vae, vae_presets

    from . import distributed

    model_cfg, train_cfg = vae_presets(args.preset, args.steps, args.lr, args.batch_size,
                                       decoder_window=True if args.decoder_window else None)
    if args.init is not None:   # an unusable start checkpoint fails before any pair is made
        from .checkpoint import load_checkpoint
        load_checkpoint(args.init, "vae")
    rank, world = distributed.setup(args.device)   # (0, 1) unless launched by torchrun
    with distributed.main_process_first():
        root = _pairs_for(train_cfg.data_preset, train_cfg.n_pairs, train_cfg.data_seed, args.data,
                          args.workers, args.quiet or rank > 0)
    result = train_vae(args.out, model_cfg, train_cfg, root, resume=args.resume,
                       device=args.device, progress=not args.quiet, preset=args.preset,
                       init=args.init)
    if rank > 0:
        return 0
    from ._provenance import git_commit, machine

    _update_manifest(Path(args.out), {
        "command": "dg3dlab " + " ".join(shlex.quote(a) for a in args.argv),
        "commit": git_commit(), "preset": args.preset, "device": args.device, "processes": world,
        "seed": train_cfg.seed, "data_seed": train_cfg.data_seed, "n_pairs": train_cfg.n_pairs,
        "steps": result.steps, "train_seconds": round(result.seconds, 1), "precision": result.precision,
        "lr": train_cfg.lr, "batch_size": train_cfg.batch_size,
        "decoder_window": model_cfg.decoder_window, "init": _init_record(args.init),
        "final_heldout_batch": result.final, "machine": machine()})
    print(f"{result.checkpoint}: {result.steps} steps in {result.seconds / 60:.1f} min; "
          f"last held-out: {json.dumps(result.final)}")
    return 0


def _init_record(init: str | None) -> dict | None:
    """Where a warm-started run began: the start checkpoint and its own manifest (its command,
    commit, steps), so a fine-tuned checkpoint's whole recipe stays on record."""
    if init is None:
        return None
    start = Path(init).with_suffix(".manifest.json")
    held = json.loads(start.read_text()) if start.exists() else {}
    return {"checkpoint": _relative(Path(init)),
            **{k: held[k] for k in ("command", "commit", "steps", "train_seconds", "lr", "init",
                                    "machine") if k in held}}


def _update_manifest(ckpt: Path, fields: dict) -> Path:
    """Merge ``fields`` into ``<ckpt>.manifest.json`` (atomic)."""
    from ._atomic import atomic_write_text

    path = ckpt.with_suffix(".manifest.json")
    data = json.loads(path.read_text()) if path.exists() else {}
    data.update(fields)
    atomic_write_text(path, json.dumps(data, indent=1))
    return path


def cmd_eval_vae(args) -> int:
    from .data.samples import default_vae_checkpoint
    from .evaluate import evaluate_vae
    from .train import build_vae_from_checkpoint

    ckpt = Path(args.ckpt) if args.ckpt else default_vae_checkpoint()
    model, payload = build_vae_from_checkpoint(ckpt, device=args.device)
    tc = payload["train_config"]
    root = _pairs_for(tc["data_preset"], tc["n_pairs"], tc["data_seed"], args.data, args.workers,
                      args.quiet or args.json, only_split="heldout")
    report = evaluate_vae(model, root, resolution=args.resolution, n_points=args.points,
                          max_shapes=args.max_shapes, progress=not (args.quiet or args.json),
                          narrow_band=args.narrow_band,
                          keep_examples=args.preview_shapes if args.preview else 0,
                          encodings=args.encodings)
    print(json.dumps(report.as_json()) if args.json else report.table())
    if args.preview:
        from .viz.preview import save_vae_preview

        picture = save_vae_preview(report, args.preview)
        if not args.json:
            print(f"picture: {picture}")
    if args.record:
        from ._provenance import git_commit

        _update_manifest(ckpt, {"eval": {
            "command": f"dg3dlab eval-vae --ckpt {ckpt} --resolution {args.resolution} "
                       f"--points {args.points}" + (f" --max-shapes {args.max_shapes}" if args.max_shapes else "")
                       + (f" --narrow-band {args.narrow_band}" if args.narrow_band else "")
                       + (f" --encodings {args.encodings}" if args.encodings > 1 else ""),
            "commit": git_commit(), **report.as_json()}})
    return 0


def _load_vae(path: str | None, device: str):
    from .data.samples import default_vae_checkpoint
    from .train import build_vae_from_checkpoint

    ckpt = Path(path) if path else default_vae_checkpoint()
    model, payload = build_vae_from_checkpoint(ckpt, device=device)
    return model, payload, ckpt


def _load_refiner(path: str | None, vae_path: str | None, device: str):
    from .data.samples import default_refiner_checkpoint
    from .refiner import build_refiner_from_checkpoint

    vae, vae_payload, _ = _load_vae(vae_path, device)
    ckpt = Path(path) if path else default_refiner_checkpoint()
    refiner, payload = build_refiner_from_checkpoint(ckpt, vae, device=device)
    return refiner, payload, vae, vae_payload, ckpt


def _settings(args):
    from .refine import RefineSettings

    return RefineSettings(steps=args.steps, guidance=args.cfg, noise_level=args.noise_aug,
                          sampler=args.sampler, resolution=args.resolution, seed=args.seed)


def cmd_train_flow(args) -> int:
    from dataclasses import replace

    from .refiner import FLOW_TRAIN_PRESETS, train_flow, variant_config

    vae, vae_payload, vae_ckpt = _load_vae(args.vae, args.device)
    cfg = variant_config(FLOW_TRAIN_PRESETS[args.preset], args.variant)
    if args.steps is not None:
        cfg = replace(cfg, steps=args.steps)
    tc = vae_payload["train_config"]
    from . import distributed

    rank, world = distributed.setup(args.device)   # (0, 1) unless launched by torchrun
    with distributed.main_process_first():
        root = _pairs_for(tc["data_preset"], tc["n_pairs"], tc["data_seed"], args.data, args.workers,
                          args.quiet or rank > 0)
    result = train_flow(args.out, vae, root, cfg, dit_preset=args.preset, variant=args.variant,
                        resume=args.resume, device=args.device, progress=not args.quiet)
    if rank > 0:
        return 0
    from ._provenance import git_commit, machine

    _update_manifest(Path(args.out), {
        "command": "dg3dlab " + " ".join(shlex.quote(a) for a in args.argv),
        "commit": git_commit(), "preset": args.preset, "variant": args.variant,
        "device": args.device, "processes": world, "vae": str(vae_ckpt), "seed": cfg.seed, "steps": result.steps,
        "train_seconds": round(result.seconds, 1), "precision": result.precision, "final_heldout_latents": result.final,
        "machine": machine()})
    print(f"{result.checkpoint}: {result.steps} steps in {result.seconds / 60:.1f} min; "
          f"last held-out: {json.dumps(result.final)}")
    return 0


def cmd_eval_flow(args) -> int:
    from .refine import evaluate_flow

    refiner, payload, vae, vae_payload, ckpt = _load_refiner(args.ckpt, args.vae, args.device)
    tc = vae_payload["train_config"]
    root = _pairs_for(tc["data_preset"], tc["n_pairs"], tc["data_seed"], args.data, args.workers,
                      args.quiet or args.json, only_split="heldout")
    report = evaluate_flow(refiner, vae, root, settings=_settings(args), max_shapes=args.max_shapes,
                           n_points=args.points, progress=not (args.quiet or args.json))
    print(json.dumps(report.as_json()) if args.json else report.table())
    if args.record:
        from ._provenance import git_commit

        _update_manifest(ckpt, {"eval": {
            "command": "dg3dlab " + " ".join(shlex.quote(a) for a in args.argv),
            "commit": git_commit(), **report.as_json()}})
    return 0


def _smoke_setup(folder: Path, quiet: bool) -> tuple[Path, Path]:
    """Smoke pairs + a smoke VAE trained on them, inside ``folder`` (reused when present)."""
    from .config import pair_preset
    from .data.pairs import generate_pairs
    from .train import train_vae, vae_presets

    pairs, vae = folder / "pairs", folder / "vae.pt"
    if not (pairs / "manifest.json").exists():
        generate_pairs(pairs, 6, seed=0, config=pair_preset("smoke"), progress=not quiet)
    if not vae.exists():
        model_cfg, train_cfg = vae_presets("smoke")
        train_vae(vae, model_cfg, train_cfg, pairs, progress=not quiet, preset="smoke")
    return pairs, vae


def _relative(path) -> str:
    """``path`` relative to the working directory when it lies below it (manifests stay portable)."""
    p = Path(path).resolve()
    try:
        return str(p.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def cmd_ablate(args) -> int:
    import time

    from ._atomic import atomic_write_text
    from ._provenance import git_commit, machine
    from .ablation import ABLATION_PRESETS, ROWS, known_rows, run_ablation
    from .errors import UsageError
    from .train import build_vae_from_checkpoint

    rows = [r.strip() for r in args.rows.split(",") if r.strip()] if args.rows else list(ROWS)
    known = known_rows()
    unknown = [r for r in rows if r not in known]
    if unknown:
        raise UsageError(f"unknown rows {', '.join(unknown)}; choose from {', '.join(known)}")
    out = Path(args.out)
    if args.report_only:
        from .ablation import rewrite_report

        if not (out / "manifest.json").is_file():
            raise UsageError(f"{out}: no ablation run here (no manifest.json) to report on")
        rewrite_report(out)
        print((out / "ablation.md").read_text())
        return 0
    t0 = time.perf_counter()
    if args.preset == "smoke" and args.vae is None:
        # The smoke suite is self-contained: tiny pairs and a tiny VAE made on the spot.
        root, vae_ckpt = _smoke_setup(out / "setup", args.quiet)
        vae, _ = build_vae_from_checkpoint(vae_ckpt, device=args.device)
    else:
        vae, vae_payload, vae_ckpt = _load_vae(args.vae, args.device)
        tc = vae_payload["train_config"]
        root = _pairs_for(tc["data_preset"], tc["n_pairs"], tc["data_seed"], args.data,
                          args.workers, args.quiet)
    summary = run_ablation(out, vae, root, ABLATION_PRESETS[args.preset], list(range(args.seeds)),
                           rows, features="inception" if args.inception else "hog",
                           inception=args.inception, device=args.device, progress=not args.quiet,
                           preset=args.preset, workers=args.workers)
    manifest = {"command": "dg3dlab " + " ".join(shlex.quote(a) for a in args.argv),
                "commit": git_commit(), "preset": args.preset, "seeds": args.seeds, "rows": rows,
                "workers": args.workers,
                "vae": _relative(vae_ckpt), "vae_sha256": summary["vae_sha256"], "data": _relative(root),
                "device": args.device, "seconds_this_call": round(time.perf_counter() - t0, 1),
                "machine": machine()}
    previous = out / "manifest.json"   # a folder grown over several calls keeps every call's record
    if previous.exists():
        try:
            earlier = json.loads(previous.read_text())
            manifest["earlier_calls"] = earlier.pop("earlier_calls", []) + [earlier]
        except ValueError:
            pass
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=1))
    print((out / "ablation.md").read_text())
    print(f"{out}: ablation.json, ablation.csv, ablation.md, bars.png, curves.png")
    return 0


def cmd_refine(args) -> int:
    from .errors import UnsupportedFormatError
    from .geometry.io import load_mesh, save_mesh
    from .refine import load_image, refine_mesh

    out = Path(args.output)
    if out.suffix.lower() not in (".obj", ".ply", ".stl", ".off", ".glb"):
        raise UnsupportedFormatError(f"{out}: output format must be .obj, .ply, .stl, .off or .glb")
    mesh = load_mesh(args.input, max_faces=args.max_faces)
    image = load_image(args.image) if args.image else None
    refiner, _, vae, _, _ = _load_refiner(args.ckpt, args.vae, args.device)
    result = refine_mesh(refiner, vae, mesh, image, _settings(args), progress=not args.quiet)
    save_mesh(result.refined, out)
    if args.preview:
        from .viz.preview import save_refine_preview

        save_refine_preview(result, args.preview)
    times = ", ".join(f"{k} {v:.2f} s" for k, v in result.seconds.items())
    print(f"{out}: {len(result.refined.faces)} faces (prompt: {result.image_source}; {times})")
    return 0


def cmd_bench(args) -> int:
    import os

    import torch

    from ._atomic import atomic_write_text
    from ._provenance import git_commit, machine
    from .bench import format_markdown, format_summary, plot_bench, run_full_bench

    result = run_full_bench(quick=args.quick, progress=not args.json)
    result.update({"command": "dg3dlab " + " ".join(shlex.quote(a) for a in args.argv),
                   "commit": git_commit(), "machine": machine(),
                   "torch_threads": torch.get_num_threads(), "os_cpus": os.cpu_count()})
    if args.out:
        atomic_write_text(args.out, json.dumps(result, indent=1))
    if args.plot:
        plot_bench(result, args.plot)
    if args.markdown:
        atomic_write_text(args.markdown, format_markdown(result))
    print(json.dumps(result) if args.json else format_summary(result))
    return 0


def cmd_info(args) -> int:
    import platform

    import numpy
    import torch
    import trimesh

    from importlib.metadata import version

    from . import __version__
    from .viz.headless import egl_available

    info = {"dg3dlab": __version__, "python": platform.python_version(), "torch": torch.__version__,
            "numpy": numpy.__version__, "trimesh": trimesh.__version__,
            "libigl": version("libigl"), "fpsample": version("fpsample"),
            "mesh_distance": "libigl AABB tree + fast winding number", "egl": egl_available(),
            "threads": torch.get_num_threads()}
    print(json.dumps(info, indent=1))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .config import PRESET_NAMES
    from .data.degrade import DEFAULT_DEGRADATION, DEGRADATIONS

    p = argparse.ArgumentParser(prog="dg3dlab", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("pairs", help="make coarse–fine training pairs (cached, resumable)")
    s.add_argument("--n", type=_positive_int, required=True, help="number of pairs")
    s.add_argument("--seed", type=_seed, default=0, help="dataset seed (fixes shapes and split)")
    s.add_argument("--out", required=True, type=_output_dir, help="output directory")
    s.add_argument("--degrade", choices=sorted(DEGRADATIONS), default=None,
                   help=f"degradation (default: {DEFAULT_DEGRADATION})")
    s.add_argument("--workers", type=_positive_int, default=1, help="processes")
    s.add_argument("--preset", choices=PRESET_NAMES, default="classroom")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=cmd_pairs)

    s = sub.add_parser("degrade", help="make a coarse version of any mesh file")
    s.add_argument("input", help="mesh file (OBJ/PLY/STL/OFF/GLB)")
    s.add_argument("-o", "--output", required=True, type=_output_file, help="output mesh (format from extension)")
    s.add_argument("--method", choices=sorted(DEGRADATIONS), default=DEFAULT_DEGRADATION)
    s.add_argument("--seed", type=_seed, default=0)
    s.add_argument("--max-faces", type=_positive_int, default=2_000_000)
    s.set_defaults(func=cmd_degrade)

    s = sub.add_parser("compare", help="Chamfer, F-score, normal consistency, IoU of two meshes")
    s.add_argument("pred")
    s.add_argument("gt")
    s.add_argument("--points", type=_positive_int, default=100_000)
    s.add_argument("--tau", type=_positive_float, default=0.01)
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_compare)

    s = sub.add_parser("curation-table",
                       help="coarse-vs-fine metrics per degradation × family (markdown + JSON)")
    s.add_argument("--per-family", type=_positive_int, default=3)
    s.add_argument("--seed", type=_seed, default=0)
    s.add_argument("--preset", choices=PRESET_NAMES, default="classroom")
    s.add_argument("--points", type=_positive_int, default=100_000)
    s.add_argument("--out", required=True, type=_output_dir)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_curation_table)

    s = sub.add_parser("samples", help="regenerate data_samples/ (one pair per family)")
    s.add_argument("--out", default="data_samples", type=_output_dir)
    s.add_argument("--seed", type=_seed, default=2025)
    s.set_defaults(func=cmd_samples)

    s = sub.add_parser("demo", help="run the pipeline on the shipped samples and write a picture")
    s.add_argument("--samples", default=None, help="samples folder (default: the shipped one)")
    s.add_argument("--out", default="out/demo", type=_output_dir)
    s.set_defaults(func=cmd_demo)

    s = sub.add_parser("train-vae", help="train the VecSet VAE (checkpoints, --resume)")
    s.add_argument("--preset", choices=("smoke", "lecture", "classroom", "paper"), default="classroom")
    s.add_argument("--out", required=True, type=_output_file, help="weights checkpoint to write (state saved beside it)")
    s.add_argument("--steps", type=_positive_int, default=None, help="override the preset's steps")
    s.add_argument("--resume", action="store_true", help="continue from the saved state")
    s.add_argument("--init", default=None, metavar="CKPT",
                   help="warm-start from this VAE checkpoint's weights (fine-tuning; same architecture)")
    s.add_argument("--lr", type=_positive_float, default=None, help="override the preset's peak learning rate")
    s.add_argument("--batch-size", type=_positive_int, default=None,
                   help="override the preset's shapes a step (over all processes)")
    s.add_argument("--decoder-window", action="store_true",
                   help="local decoder: weigh each token by 1 − d²/r² (r: the (k+1)-th nearest anchor's "
                        "distance), so the decoded field is continuous")
    s.add_argument("--data", default=None, help="a pair folder made by `dg3dlab pairs` (default: made under runs/)")
    s.add_argument("--device", default="cpu", type=_device, help="cpu (default) or cuda")
    s.add_argument("--workers", type=_positive_int, default=2, help="processes for pair generation")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_train_vae)

    s = sub.add_parser("eval-vae", help="held-out metrics of a VAE checkpoint")
    s.add_argument("--ckpt", default=None, help="default: the shipped classroom checkpoint")
    s.add_argument("--data", default=None, help="a pair folder made by `dg3dlab pairs` (default: the checkpoint's, made if missing)")
    s.add_argument("--resolution", type=_grid_resolution, default=64)
    s.add_argument("--points", type=_positive_int, default=100_000)
    s.add_argument("--max-shapes", type=_positive_int, default=None)
    s.add_argument("--device", default="cpu", type=_device)
    s.add_argument("--workers", type=_positive_int, default=2)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--record", action="store_true", help="store the metrics in the checkpoint's manifest")
    s.add_argument("--narrow-band", type=_positive_float, default=None,
                   help="decode exactly only near the surface: within this band and along every crossing "
                        "(e.g. 0.03; several times faster, the same mesh on measured shapes)")
    s.add_argument("--encodings", type=_positive_int, default=1,
                   help="mesh the mean field of this many encodings of each shape (other random points and "
                        "FPS anchors each; a test-time ensemble at this many times the decoding cost)")
    s.add_argument("--preview", default=None, metavar="PNG", type=_png_path,
                   help="also write a picture of a few held-out shapes: fine / VAE(fine) / coarse / VAE(coarse)")
    s.add_argument("--preview-shapes", type=_positive_int, default=6, help="shapes in --preview (one per family)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_eval_vae)

    def refine_options(s):
        s.add_argument("--steps", type=_positive_int, default=10, help="sampler steps")
        s.add_argument("--cfg", type=_finite_float, default=1.0, help="classifier-free guidance scale (1: off)")
        s.add_argument("--noise-aug", type=_noise_level, default=0, help="integer DDPM noise level added to z0")
        s.add_argument("--sampler", choices=("euler", "heun"), default="euler")
        s.add_argument("--resolution", type=_grid_resolution, default=64, help="marching-cubes grid")
        s.add_argument("--seed", type=_seed, default=0)
        s.add_argument("--vae", default=None, help="VAE checkpoint (default: the shipped classroom one)")
        s.add_argument("--device", default="cpu", type=_device, help="cpu (default) or cuda")

    from .refiner import FLOW_TRAIN_PRESETS, VARIANTS

    s = sub.add_parser("train-flow", help="train the flow refiner of one ablation variant")
    s.add_argument("--preset", choices=tuple(FLOW_TRAIN_PRESETS), default="classroom")
    s.add_argument("--variant", choices=tuple(VARIANTS), default="full")
    s.add_argument("--out", required=True, type=_output_file, help="weights checkpoint to write (state saved beside it)")
    s.add_argument("--steps", type=_nonnegative_int, default=None, help="override the preset's steps (0: untrained)")
    s.add_argument("--resume", action="store_true")
    s.add_argument("--vae", default=None, help="VAE checkpoint (default: the shipped classroom one)")
    s.add_argument("--data", default=None, help="a pair folder made by `dg3dlab pairs` (default: the VAE's, made if missing)")
    s.add_argument("--device", default="cpu", type=_device)
    s.add_argument("--workers", type=_positive_int, default=2)
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_train_flow)

    s = sub.add_parser("eval-flow", help="held-out metrics of a refiner checkpoint")
    s.add_argument("--ckpt", default=None, help="default: the shipped classroom refiner")
    s.add_argument("--data", default=None)
    s.add_argument("--points", type=_positive_int, default=100_000)
    s.add_argument("--max-shapes", type=_positive_int, default=None)
    s.add_argument("--workers", type=_positive_int, default=2)
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--record", action="store_true", help="store the metrics in the checkpoint's manifest")
    s.add_argument("--quiet", action="store_true")
    refine_options(s)
    s.set_defaults(func=cmd_eval_flow)

    from .ablation import ABLATION_PRESETS
    s = sub.add_parser("ablate", help="the paper's ablation table (Table 2) at classroom scale")
    s.add_argument("--preset", choices=tuple(ABLATION_PRESETS), default="classroom")
    s.add_argument("--seeds", type=_positive_int, default=1, help="seeds 0 … K-1 per trained row")
    s.add_argument("--out", required=True, type=_output_dir, help="output folder (a rerun resumes it)")
    s.add_argument("--rows", default=None, help="comma-separated subset of the rows (default: all)")
    s.add_argument("--vae", default=None,
                   help="VAE checkpoint (default: the shipped one; smoke: a tiny one made on the spot)")
    s.add_argument("--data", default=None, help="a pair folder made by `dg3dlab pairs` (default: the VAE's)")
    s.add_argument("--report-only", action="store_true",
                   help="only rebuild the table and plots from the stored results in --out")
    s.add_argument("--inception", default=None,
                   help="Inception-v3 weights file: report FID instead of the offline FD-HOG")
    s.add_argument("--device", default="cpu", type=_device)
    s.add_argument("--workers", type=_positive_int, default=2,
                   help="processes for pair generation and for the row × seed runs "
                        "(the CPU threads are split between them)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=cmd_ablate)

    s = sub.add_parser("refine", help="refine any coarse mesh (+ optional prompt image)")
    s.add_argument("input", help="mesh file (OBJ/PLY/STL/OFF/GLB)")
    s.add_argument("-o", "--output", required=True, type=_output_file, help="refined mesh (format from the extension)")
    s.add_argument("--image", default=None,
                   help="prompt image: the object's front view, as the training prompts (pixel-aligned "
                        "features read it by projecting each token with that camera); default: a "
                        "front view rendered from the input")
    s.add_argument("--ckpt", default=None, help="refiner checkpoint (default: the shipped one)")
    s.add_argument("--preview", default=None, type=_png_path, help="write an input-vs-refined PNG here")
    s.add_argument("--max-faces", type=_positive_int, default=2_000_000)
    s.add_argument("--quiet", action="store_true")
    refine_options(s)
    s.set_defaults(func=cmd_refine)

    s = sub.add_parser("bench", help="time the hot paths against baselines measured in the same run")
    s.add_argument("--quick", action="store_true", help="smaller sizes (≤ 60 s)")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.add_argument("--out", default=None, type=_output_file, help="also write the JSON here")
    s.add_argument("--plot", default=None, type=_png_path, help="write a PNG of speed-ups and scaling here")
    s.add_argument("--markdown", default=None, type=_output_file, help="write the README's tables (Markdown) here")
    s.set_defaults(func=cmd_bench)

    s = sub.add_parser("info", help="versions and backends in use")
    s.set_defaults(func=cmd_info)
    return p


def main(argv: list[str] | None = None) -> int:
    from .errors import Dg3dError
    from .geometry.grid import EmptySurfaceError

    parser = build_parser()
    args = parser.parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # recorded in manifests
    if args.command in ("train-vae", "train-flow", "ablate", "pairs"):
        from ._provenance import git_commit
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
            from .distributed import teardown

            teardown()


if __name__ == "__main__":
    sys.exit(main())
