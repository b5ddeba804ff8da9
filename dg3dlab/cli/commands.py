"""The sub-commands of ``dg3dlab``: each ``cmd_<name>(args)`` runs one stage from parsed
arguments through the library, prints its result and returns the exit status (``dg3dlab.cli``
wires them to the parser)."""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from dataclasses import replace
from importlib.metadata import version
from pathlib import Path

import numpy
import torch
import trimesh

from dg3dlab import __version__
from dg3dlab.bench.suite import format_markdown, format_summary, plot_bench, run_full_bench
from dg3dlab.cli.records import (init_record, recorded_command, relative_path, update_manifest,
                                 write_run_manifest)
from dg3dlab.core import distributed
from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.core.checkpoint import load_checkpoint
from dg3dlab.core.errors import UnsupportedFormatError, UsageError
from dg3dlab.core.provenance import git_commit, machine
from dg3dlab.data.config import pair_preset
from dg3dlab.data.degrade import degrade
from dg3dlab.data.pairs import generate_pairs
from dg3dlab.data.report import degradation_table, write_table
from dg3dlab.data.resolve import training_pairs
from dg3dlab.data.samples import (default_paper_vae_checkpoint, default_refiner_checkpoint, default_vae_checkpoint,
                                  export_samples)
from dg3dlab.experiments.ablation import ABLATION_PRESETS, ROWS, known_rows, rewrite_report, run_ablation
from dg3dlab.experiments.table2 import write_table2
from dg3dlab.geometry.io import load_mesh, normalize_mesh, save_mesh
from dg3dlab.metrics import compare_meshes
from dg3dlab.pipeline import load_image, refine_mesh
from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS, RefineSettings, variant_config
from dg3dlab.refiner.evaluate import evaluate_flow
from dg3dlab.refiner.model import build_refiner_from_checkpoint
from dg3dlab.refiner.train import train_flow
from dg3dlab.vae.config import vae_presets
from dg3dlab.vae.evaluate import evaluate_vae
from dg3dlab.vae.train import build_vae_from_checkpoint, train_vae
from dg3dlab.viz.demo import run_demo, run_refine_demo
from dg3dlab.viz.headless import egl_available
from dg3dlab.viz.preview import save_refine_preview, save_vae_preview
from dg3dlab.workbench import smoke_setup

MESH_SUFFIXES = (".obj", ".ply", ".stl", ".off", ".glb")   # the formats save_mesh writes



def cmd_pairs(args) -> int:
    """Make (or reuse) ``--n`` coarse–fine pairs in ``--out`` and print what was made."""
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
    """Write a coarse version of a mesh file, in the input's own frame."""
    mesh = load_mesh(args.input, max_faces=args.max_faces)
    unit, norm = normalize_mesh(mesh)
    coarse = degrade(args.method, unit, seed=args.seed)
    save_mesh(norm.inverse_mesh(coarse), args.output)
    print(f"{args.output}: {len(coarse.faces)} faces ({args.method} of {len(mesh.faces)} faces)")
    return 0


def cmd_compare(args) -> int:
    """Print the metrics of one mesh against another (a table, or one JSON object)."""
    pred, gt = load_mesh(args.pred), load_mesh(args.gt)
    m = compare_meshes(pred, gt, n_points=args.points, tau=args.tau)
    if args.json:
        print(json.dumps(m.as_dict()))
    else:
        for k, v in m.as_dict().items():
            print(f"{k:>20s}  {v:.5f}")
    return 0


def cmd_curation_table(args) -> int:
    """Write and print the coarse-vs-fine table per degradation × family."""
    rows = degradation_table(per_family=args.per_family, seed=args.seed, preset=args.preset,
                             n_points=args.points, progress=not args.quiet)
    paths = write_table(rows, args.out)
    print(Path(paths["md"]).read_text())
    return 0


def cmd_samples(args) -> int:
    """Regenerate the sample pairs (one per family) and their README in ``--out``."""
    readme = export_samples(args.out, seed=args.seed)
    print(f"wrote {readme}")
    return 0


def cmd_demo(args) -> int:
    """Run the pipeline on the samples and write its picture; refine them too when the refiner
    checkpoint is there."""
    result = run_demo(args.samples, args.out)
    print(result.summary())
    refiner = default_refiner_checkpoint()
    if not refiner.exists():
        print(f"(no refiner checkpoint at {refiner}: skipping the refinement part of the demo)")
        return 0
    print(run_refine_demo(args.samples, args.out, refiner, default_vae_checkpoint()).summary())
    return 0


def cmd_train_vae(args) -> int:
    """Train (or resume, or warm-start) a VAE preset and record the run in its manifest."""
    model_cfg, train_cfg = vae_presets(args.preset, args.steps, args.lr, args.batch_size,
                                       decoder_window=True if args.decoder_window else None)
    if args.init is not None:   # an unusable start checkpoint fails before any pair is made
        load_checkpoint(args.init, "vae")
    rank, world = distributed.setup(args.device)   # (0, 1) unless launched by torchrun
    with distributed.main_process_first():
        root = training_pairs(train_cfg, args.data, args.workers, quiet=args.quiet or rank > 0)
    result = train_vae(args.out, model_cfg, train_cfg, root, resume=args.resume,
                       device=args.device, progress=not args.quiet, preset=args.preset,
                       init=args.init)
    if rank > 0:
        return 0
    update_manifest(Path(args.out), {
        "command": recorded_command(args),
        "commit": git_commit(), "preset": args.preset, "device": args.device, "processes": world,
        "seed": train_cfg.seed, "data_seed": train_cfg.data_seed, "n_pairs": train_cfg.n_pairs,
        "steps": result.steps, "train_seconds": round(result.seconds, 1), "precision": result.precision,
        "lr": train_cfg.lr, "batch_size": train_cfg.batch_size,
        "decoder_window": model_cfg.decoder_window, "init": init_record(args.init),
        "final_heldout_batch": result.final, "machine": machine()})
    print(f"{result.checkpoint}: {result.steps} steps in {result.seconds / 60:.1f} min; "
          f"last held-out: {json.dumps(result.final)}")
    return 0


def cmd_eval_vae(args) -> int:
    """Print a VAE checkpoint's metrics on the pairs of ``--split`` of ``--data`` (default: the
    held-out pairs of its own folder); optionally a picture, and a record in its manifest."""
    ckpt = Path(args.ckpt) if args.ckpt else default_vae_checkpoint()
    model, payload = build_vae_from_checkpoint(ckpt, device=args.device)
    root = training_pairs(payload["train_config"], args.data, args.workers,
                          quiet=args.quiet or args.json, only_split=_only_split(args.split))
    report = evaluate_vae(model, root, split=args.split, resolution=args.resolution, n_points=args.points,
                          max_shapes=args.max_shapes, progress=not (args.quiet or args.json),
                          narrow_band=args.narrow_band,
                          keep_examples=args.preview_shapes if args.preview else 0,
                          encodings=args.encodings, level=args.level)
    print(json.dumps(report.as_json()) if args.json else report.table())
    if args.preview:
        picture = save_vae_preview(report, args.preview)
        if not args.json:
            print(f"picture: {picture}")
    if args.record:
        # The canonical form: the checkpoint and the grid always named, the options that change
        # the numbers when they differ from the defaults.
        command = recorded_command(args, {
            "--ckpt": ckpt, "--resolution": args.resolution, "--points": args.points,
            "--split": args.split if args.split != "heldout" else None, "--max-shapes": args.max_shapes, "--narrow-band": args.narrow_band,
            "--encodings": args.encodings if args.encodings > 1 else None, "--level": args.level})
        update_manifest(ckpt, {"eval": {"command": command, "commit": git_commit(),
                                        **report.as_json()}})
    return 0


def _only_split(split: str) -> str | None:
    """The split a pair folder made on the spot needs: only the held-out pairs for ``heldout``."""
    return "heldout" if split == "heldout" else None


def _load_vae(path: str | None, device: str):
    """The VAE of checkpoint ``path`` (default: the shipped one) → (model, payload, path)."""
    ckpt = Path(path) if path else default_vae_checkpoint()
    model, payload = build_vae_from_checkpoint(ckpt, device=device)
    return model, payload, ckpt


def _load_refiner(path: str | None, vae_path: str | None, device: str):
    """A refiner checkpoint and the VAE it works in (defaults: the shipped ones) → (refiner,
    payload, vae, vae payload, refiner path)."""
    vae, vae_payload, _ = _load_vae(vae_path, device)
    ckpt = Path(path) if path else default_refiner_checkpoint()
    refiner, payload = build_refiner_from_checkpoint(ckpt, vae, device=device)
    return refiner, payload, vae, vae_payload, ckpt


def _settings(args) -> RefineSettings:
    """The sampler settings of the refine options."""
    return RefineSettings(steps=args.steps, guidance=args.cfg, noise_level=args.noise_aug,
                          sampler=args.sampler, resolution=args.resolution, seed=args.seed)


def cmd_train_flow(args) -> int:
    """Train (or resume) the flow refiner of one ablation variant and record the run."""
    vae, vae_payload, vae_ckpt = _load_vae(args.vae, args.device)
    cfg = variant_config(FLOW_TRAIN_PRESETS[args.preset], args.variant)
    if args.steps is not None:
        cfg = replace(cfg, steps=args.steps)
    rank, world = distributed.setup(args.device)   # (0, 1) unless launched by torchrun
    with distributed.main_process_first():
        root = training_pairs(vae_payload["train_config"], args.data, args.workers,
                              quiet=args.quiet or rank > 0)
    result = train_flow(args.out, vae, root, cfg, dit_preset=args.preset, variant=args.variant,
                        resume=args.resume, device=args.device, progress=not args.quiet)
    if rank > 0:
        return 0
    update_manifest(Path(args.out), {
        "command": recorded_command(args),
        "commit": git_commit(), "preset": args.preset, "variant": args.variant,
        "device": args.device, "processes": world, "vae": str(vae_ckpt), "seed": cfg.seed, "steps": result.steps,
        "train_seconds": round(result.seconds, 1), "precision": result.precision, "final_heldout_latents": result.final,
        "machine": machine()})
    print(f"{result.checkpoint}: {result.steps} steps in {result.seconds / 60:.1f} min; "
          f"last held-out: {json.dumps(result.final)}")
    return 0


def cmd_eval_flow(args) -> int:
    """Print a refiner checkpoint's metrics and out-of-distribution scores on the pairs of
    ``--split`` of ``--data`` (default: the held-out pairs of its VAE's folder); optionally a
    record in its manifest."""
    refiner, payload, vae, vae_payload, ckpt = _load_refiner(args.ckpt, args.vae, args.device)
    root = training_pairs(vae_payload["train_config"], args.data, args.workers,
                          quiet=args.quiet or args.json, only_split=_only_split(args.split))
    report = evaluate_flow(refiner, vae, root, split=args.split, settings=_settings(args),
                           max_shapes=args.max_shapes, n_points=args.points,
                           progress=not (args.quiet or args.json), refiner_checkpoint=ckpt)
    print(json.dumps(report.as_json()) if args.json else report.table())
    if args.record:
        record = report.as_json()   # the manifest keeps the OOD summary, not every shape's score
        record["ood"] = {k: v for k, v in record["ood"].items() if k != "per_shape"}
        update_manifest(ckpt, {"eval": {"command": recorded_command(args), "commit": git_commit(),
                                        **record}})
    return 0


def ablation_config(args):
    """The preset's :class:`AblationConfig` with the options given on the command line."""
    cfg = ABLATION_PRESETS[args.preset]
    changes = {"protocol": args.protocol, "eval_shapes": args.eval_shapes, "steps": args.steps,
               "noise_level": args.noise_level, "guidance": args.guidance,
               "paper_inference": args.paper_inference or None,
               "pixel_aligned": args.pixel_aligned or None}
    if changes["pixel_aligned"] and args.protocol == "paper":
        raise UsageError("--pixel-aligned needs --protocol local: the paper protocol is the paper's "
                         "rows exactly, whose image pathway is cross-attention only")
    return replace(cfg, **{k: v for k, v in changes.items() if v is not None})


def cmd_ablate(args) -> int:
    """Run (or resume, or only re-report) the ablation table in ``--out`` and print it."""
    rows = [r.strip() for r in args.rows.split(",") if r.strip()] if args.rows else list(ROWS)
    known = known_rows()
    unknown = [r for r in rows if r not in known]
    if unknown:
        raise UsageError(f"unknown rows {', '.join(unknown)}; choose from {', '.join(known)}")
    out = Path(args.out)
    if args.report_only:
        if not (out / "manifest.json").is_file():
            raise UsageError(f"{out}: no ablation run here (no manifest.json) to report on")
        rewrite_report(out)
        print((out / "ablation.md").read_text())
        return 0
    cfg = ablation_config(args)   # a bad combination of options fails before any set-up work
    t0 = time.perf_counter()
    if args.preset == "smoke" and args.vae is None:
        # The smoke suite is self-contained: tiny pairs and a tiny VAE made on the spot.
        root, vae_ckpt = smoke_setup(out / "setup", progress=not args.quiet)
        vae, _ = build_vae_from_checkpoint(vae_ckpt, device=args.device)
    else:
        vae_path = args.vae or (default_paper_vae_checkpoint() if args.protocol == "paper" else None)
        vae, vae_payload, vae_ckpt = _load_vae(vae_path, args.device)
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


def cmd_table2(args) -> int:
    """Write and print the paper's Table 2 beside the given ablation folders."""
    folders = dict(args.sources)
    if len(folders) != len(args.sources):
        raise UsageError("table2: each --from needs its own label")
    print(write_table2(folders, Path(args.out),
                       provenance=f"Made by `{recorded_command(args)}` at commit {git_commit()}."))
    print(f"{args.out}: table2.md, table2.json, table2.png")
    return 0


def cmd_refine(args) -> int:
    """Refine a mesh file (with an optional prompt image) and write the result, in the input's
    frame; optionally a before/after picture."""
    out = Path(args.output)
    if out.suffix.lower() not in MESH_SUFFIXES:
        raise UnsupportedFormatError(f"{out}: output format must be .obj, .ply, .stl, .off or .glb")
    mesh = load_mesh(args.input, max_faces=args.max_faces)
    image = load_image(args.image) if args.image else None
    refiner, _, vae, _, ckpt = _load_refiner(args.ckpt, args.vae, args.device)
    result = refine_mesh(refiner, vae, mesh, image, _settings(args),
                         progress=not (args.quiet or args.json), calibration=ckpt)
    save_mesh(result.refined, out)
    if args.preview:
        save_refine_preview(result, args.preview)
    if result.ood.out_of_distribution:   # one line; the refinement is written all the same
        print(f"dg3dlab: {result.ood.warning()}", file=sys.stderr)
    if args.json:
        print(json.dumps({"output": str(out), "faces": len(result.refined.faces),
                          "prompt": result.image_source,
                          "seconds": {k: round(v, 3) for k, v in result.seconds.items()},
                          "ood": result.ood.as_json()}))
        return 0
    times = ", ".join(f"{k} {v:.2f} s" for k, v in result.seconds.items())
    print(f"{out}: {len(result.refined.faces)} faces (prompt: {result.image_source}; {times}); "
          f"{result.ood.describe()}")
    return 0


def cmd_bench(args) -> int:
    """Time the hot paths; print the summary (or JSON) and write the JSON, plot and tables asked for."""
    result = run_full_bench(quick=args.quick, progress=not args.json)
    result.update({"command": recorded_command(args),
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
    """Print the versions and backends in use (one JSON object)."""
    info = {"dg3dlab": __version__, "python": platform.python_version(), "torch": torch.__version__,
            "numpy": numpy.__version__, "trimesh": trimesh.__version__,
            "libigl": version("libigl"), "fpsample": version("fpsample"),
            "mesh_distance": "libigl AABB tree + fast winding number", "egl": egl_available(),
            "threads": torch.get_num_threads()}
    print(json.dumps(info, indent=1))
    return 0
