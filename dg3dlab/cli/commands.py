"""The sub-commands of ``dg3dlab``: each ``cmd_<name>(args)`` runs one stage from parsed
arguments, prints its result and returns the exit status (``dg3dlab.cli`` wires them)."""

from __future__ import annotations

import json
import shlex
from pathlib import Path


def cmd_pairs(args) -> int:
    from dataclasses import replace

    from ..config import pair_preset
    from ..data.pairs import generate_pairs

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
    from ..data.degrade import degrade
    from ..geometry.io import load_mesh, normalize_mesh, save_mesh

    mesh = load_mesh(args.input, max_faces=args.max_faces)
    unit, norm = normalize_mesh(mesh)
    coarse = degrade(args.method, unit, seed=args.seed)
    save_mesh(norm.inverse_mesh(coarse), args.output)
    print(f"{args.output}: {len(coarse.faces)} faces ({args.method} of {len(mesh.faces)} faces)")
    return 0


def cmd_compare(args) -> int:
    from ..geometry.io import load_mesh
    from ..metrics import compare_meshes

    pred, gt = load_mesh(args.pred), load_mesh(args.gt)
    m = compare_meshes(pred, gt, n_points=args.points, tau=args.tau)
    if args.json:
        print(json.dumps(m.as_dict()))
    else:
        for k, v in m.as_dict().items():
            print(f"{k:>20s}  {v:.5f}")
    return 0


def cmd_curation_table(args) -> int:
    from ..data.report import degradation_table, write_table

    rows = degradation_table(per_family=args.per_family, seed=args.seed, preset=args.preset,
                             n_points=args.points, progress=not args.quiet)
    paths = write_table(rows, args.out)
    print(Path(paths["md"]).read_text())
    return 0


def cmd_samples(args) -> int:
    from ..data.samples import export_samples

    readme = export_samples(args.out, seed=args.seed)
    print(f"wrote {readme}")
    return 0


def cmd_demo(args) -> int:
    from ..viz.demo import run_demo

    result = run_demo(args.samples, args.out)
    print(result.summary())
    from ..data.samples import default_refiner_checkpoint, default_vae_checkpoint

    refiner = default_refiner_checkpoint()
    if not refiner.exists():
        print(f"(no refiner checkpoint at {refiner}: skipping the refinement part of the demo)")
        return 0
    from ..viz.demo import run_refine_demo

    print(run_refine_demo(args.samples, args.out, refiner, default_vae_checkpoint()).summary())
    return 0


def _pairs_for(preset_name: str, n: int, seed: int, data: str | None, workers: int,
               quiet: bool, only_split: str | None = None) -> Path:
    """The pair folder to use: ``data`` if given (it must hold pairs), else made (or reused)
    under runs/."""
    from ..config import pair_preset
    from ..data.pairs import generate_pairs, read_pair_manifest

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
    from ..train import train_vae, vae_presets

    from .. import distributed

    model_cfg, train_cfg = vae_presets(args.preset, args.steps, args.lr, args.batch_size,
                                       decoder_window=True if args.decoder_window else None)
    if args.init is not None:   # an unusable start checkpoint fails before any pair is made
        from ..checkpoint import load_checkpoint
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
    from .._provenance import git_commit, machine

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
    from .._atomic import atomic_write_text

    path = ckpt.with_suffix(".manifest.json")
    data = json.loads(path.read_text()) if path.exists() else {}
    data.update(fields)
    atomic_write_text(path, json.dumps(data, indent=1))
    return path


def cmd_eval_vae(args) -> int:
    from ..data.samples import default_vae_checkpoint
    from ..evaluate import evaluate_vae
    from ..train import build_vae_from_checkpoint

    ckpt = Path(args.ckpt) if args.ckpt else default_vae_checkpoint()
    model, payload = build_vae_from_checkpoint(ckpt, device=args.device)
    tc = payload["train_config"]
    root = _pairs_for(tc["data_preset"], tc["n_pairs"], tc["data_seed"], args.data, args.workers,
                      args.quiet or args.json, only_split="heldout")
    report = evaluate_vae(model, root, resolution=args.resolution, n_points=args.points,
                          max_shapes=args.max_shapes, progress=not (args.quiet or args.json),
                          narrow_band=args.narrow_band,
                          keep_examples=args.preview_shapes if args.preview else 0,
                          encodings=args.encodings, level=args.level)
    print(json.dumps(report.as_json()) if args.json else report.table())
    if args.preview:
        from ..viz.preview import save_vae_preview

        picture = save_vae_preview(report, args.preview)
        if not args.json:
            print(f"picture: {picture}")
    if args.record:
        from .._provenance import git_commit

        _update_manifest(ckpt, {"eval": {
            "command": f"dg3dlab eval-vae --ckpt {ckpt} --resolution {args.resolution} "
                       f"--points {args.points}" + (f" --max-shapes {args.max_shapes}" if args.max_shapes else "")
                       + (f" --narrow-band {args.narrow_band}" if args.narrow_band else "")
                       + (f" --encodings {args.encodings}" if args.encodings > 1 else "")
                       + (f" --level {args.level}" if args.level else ""),
            "commit": git_commit(), **report.as_json()}})
    return 0


def _load_vae(path: str | None, device: str):
    from ..data.samples import default_vae_checkpoint
    from ..train import build_vae_from_checkpoint

    ckpt = Path(path) if path else default_vae_checkpoint()
    model, payload = build_vae_from_checkpoint(ckpt, device=device)
    return model, payload, ckpt


def _load_refiner(path: str | None, vae_path: str | None, device: str):
    from ..data.samples import default_refiner_checkpoint
    from ..refiner import build_refiner_from_checkpoint

    vae, vae_payload, _ = _load_vae(vae_path, device)
    ckpt = Path(path) if path else default_refiner_checkpoint()
    refiner, payload = build_refiner_from_checkpoint(ckpt, vae, device=device)
    return refiner, payload, vae, vae_payload, ckpt


def _settings(args):
    from ..refine import RefineSettings

    return RefineSettings(steps=args.steps, guidance=args.cfg, noise_level=args.noise_aug,
                          sampler=args.sampler, resolution=args.resolution, seed=args.seed)


def cmd_train_flow(args) -> int:
    from dataclasses import replace

    from ..refiner import FLOW_TRAIN_PRESETS, train_flow, variant_config

    vae, vae_payload, vae_ckpt = _load_vae(args.vae, args.device)
    cfg = variant_config(FLOW_TRAIN_PRESETS[args.preset], args.variant)
    if args.steps is not None:
        cfg = replace(cfg, steps=args.steps)
    tc = vae_payload["train_config"]
    from .. import distributed

    rank, world = distributed.setup(args.device)   # (0, 1) unless launched by torchrun
    with distributed.main_process_first():
        root = _pairs_for(tc["data_preset"], tc["n_pairs"], tc["data_seed"], args.data, args.workers,
                          args.quiet or rank > 0)
    result = train_flow(args.out, vae, root, cfg, dit_preset=args.preset, variant=args.variant,
                        resume=args.resume, device=args.device, progress=not args.quiet)
    if rank > 0:
        return 0
    from .._provenance import git_commit, machine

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
    from ..refine import evaluate_flow

    refiner, payload, vae, vae_payload, ckpt = _load_refiner(args.ckpt, args.vae, args.device)
    tc = vae_payload["train_config"]
    root = _pairs_for(tc["data_preset"], tc["n_pairs"], tc["data_seed"], args.data, args.workers,
                      args.quiet or args.json, only_split="heldout")
    report = evaluate_flow(refiner, vae, root, settings=_settings(args), max_shapes=args.max_shapes,
                           n_points=args.points, progress=not (args.quiet or args.json))
    print(json.dumps(report.as_json()) if args.json else report.table())
    if args.record:
        from .._provenance import git_commit

        _update_manifest(ckpt, {"eval": {
            "command": "dg3dlab " + " ".join(shlex.quote(a) for a in args.argv),
            "commit": git_commit(), **report.as_json()}})
    return 0


def _smoke_setup(folder: Path, quiet: bool) -> tuple[Path, Path]:
    """Smoke pairs + a smoke VAE trained on them, inside ``folder`` (reused when present)."""
    from ..config import pair_preset
    from ..data.pairs import generate_pairs
    from ..train import train_vae, vae_presets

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

    from .._atomic import atomic_write_text
    from .._provenance import git_commit, machine
    from ..ablation import ABLATION_PRESETS, ROWS, known_rows, run_ablation
    from ..errors import UsageError
    from ..train import build_vae_from_checkpoint

    rows = [r.strip() for r in args.rows.split(",") if r.strip()] if args.rows else list(ROWS)
    known = known_rows()
    unknown = [r for r in rows if r not in known]
    if unknown:
        raise UsageError(f"unknown rows {', '.join(unknown)}; choose from {', '.join(known)}")
    out = Path(args.out)
    if args.report_only:
        from ..ablation import rewrite_report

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
    from ..errors import UnsupportedFormatError
    from ..geometry.io import load_mesh, save_mesh
    from ..refine import load_image, refine_mesh

    out = Path(args.output)
    if out.suffix.lower() not in (".obj", ".ply", ".stl", ".off", ".glb"):
        raise UnsupportedFormatError(f"{out}: output format must be .obj, .ply, .stl, .off or .glb")
    mesh = load_mesh(args.input, max_faces=args.max_faces)
    image = load_image(args.image) if args.image else None
    refiner, _, vae, _, _ = _load_refiner(args.ckpt, args.vae, args.device)
    result = refine_mesh(refiner, vae, mesh, image, _settings(args), progress=not args.quiet)
    save_mesh(result.refined, out)
    if args.preview:
        from ..viz.preview import save_refine_preview

        save_refine_preview(result, args.preview)
    times = ", ".join(f"{k} {v:.2f} s" for k, v in result.seconds.items())
    print(f"{out}: {len(result.refined.faces)} faces (prompt: {result.image_source}; {times})")
    return 0


def cmd_bench(args) -> int:
    import os

    import torch

    from .._atomic import atomic_write_text
    from .._provenance import git_commit, machine
    from ..bench import format_markdown, format_summary, plot_bench, run_full_bench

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

    from .. import __version__
    from ..viz.headless import egl_available

    info = {"dg3dlab": __version__, "python": platform.python_version(), "torch": torch.__version__,
            "numpy": numpy.__version__, "trimesh": trimesh.__version__,
            "libigl": version("libigl"), "fpsample": version("fpsample"),
            "mesh_distance": "libigl AABB tree + fast winding number", "egl": egl_available(),
            "threads": torch.get_num_threads()}
    print(json.dumps(info, indent=1))
    return 0
