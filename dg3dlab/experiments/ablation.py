"""The paper's ablation study (Table 2), re-run at classroom scale by one command.

Every row uses the same VAE, the same pairs, the same held-out shapes and (for trained rows)
the same training budget; each trained row × seed is one :func:`dg3dlab.refiner.train.train_flow`
run whose periodic evaluation also decodes a few held-out shapes, giving Chamfer-vs-step
convergence curves. Rows:

==============  ===================================================================================
``coarse``      the coarse input itself (no model)
``no-train``    the full method's network, untrained (zero-initialised output: the flow is the
                identity, so this is VAE(coarse) reached through the sampler)
``full`` …      every variant of :data:`dg3dlab.refiner.config.VARIANTS` (``no-tm``, ``no-image``,
                ``no-noise-aug``, ``cross-attn``, ``sort``, the extra ``ot``, and the diffusion
                rows ``diffusion`` (ε, linear schedule) and ``diffusion-v`` (v, cosine, zero
                terminal SNR)); a variant added to that dict is a row of one's own
==============  ===================================================================================

Layout of the output folder (a finished row × seed is reused, a half-trained one resumes)::

    DIR/manifest.json            command, commit, config, VAE sha256, seconds, machine
    DIR/runs/<row>-s<seed>/      refiner checkpoint + training state + result.json
    DIR/ablation.{json,csv,md}   the table (see :mod:`dg3dlab.experiments.report`)
    DIR/bars.png, DIR/curves.png

``coarse`` and ``no-train`` do not depend on the seed (no training, no random choice that the
seed reaches), so they run once and the other seeds reuse that result (tested). ``workers`` > 1
runs row × seed jobs in that many processes, the CPU's threads split between them: on 2 cores
2 × 1 thread keeps both busy through the single-threaded parts (renders, metrics, Python).
"""

from __future__ import annotations

import copy
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, replace
from multiprocessing import get_context
from pathlib import Path
from typing import Sequence

import torch

from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.core.checkpoint import weights_digest
from dg3dlab.core.errors import CheckpointError, UsageError
from dg3dlab.experiments.digest import code_digest as code_digest  # re-exported beside code_version
from dg3dlab.experiments.digest import code_version
from dg3dlab.experiments.frechet import feature_extractor, save_features
from dg3dlab.experiments.heldout import HeldOutSet, refined_mesh
from dg3dlab.experiments.report import PAPER_FID as PAPER_FID  # re-exported: the paper's column
from dg3dlab.experiments.report import write_report
from dg3dlab.refiner.config import DIT_PRESETS, FLOW_TRAIN_PRESETS, VARIANTS, variant_config
from dg3dlab.refiner.latents import encode_pairs
from dg3dlab.refiner.model import Refiner, build_refiner, build_refiner_from_checkpoint
from dg3dlab.refiner.objectives import get_objective
from dg3dlab.refiner.train import set_scales, train_flow
from dg3dlab.vae.model import VecSetVAE

ROWS = ("coarse", "no-tm", "no-image", "no-noise-aug", "cross-attn", "sort", "no-train", "full", "ot",
        "diffusion", "diffusion-v")
TRAINED_ROWS = tuple(r for r in ROWS if r in VARIANTS)
SEED_FREE_ROWS = ("coarse", "no-train")   # run once; every seed reuses the first seed's result


def known_rows() -> tuple[str, ...]:
    """Every row a suite can run: the default ones, then any variant — read at call time, since a
    notebook may add a row of its own to ``VARIANTS``."""
    return ROWS + tuple(v for v in VARIANTS if v not in ROWS)


class UnknownRowError(UsageError, ValueError):
    """A row name that is neither a default row nor a variant (:func:`check_rows`)."""


def check_rows(rows: Sequence[str]) -> list[str]:
    """``rows`` as a list, when every name is a row a suite can run (:func:`known_rows`); else an
    :class:`UnknownRowError` naming the unknown rows, the known ones and where a new row goes."""
    known = known_rows()
    unknown = [r for r in rows if r not in known]
    if unknown:
        raise UnknownRowError(f"unknown rows {', '.join(unknown)}; choose from {', '.join(known)} "
                              "or add one to dg3dlab.refiner.config.VARIANTS")
    return list(rows)


#: protocol → the decoder the VAE must have
PROTOCOLS = {"paper": "global", "local": "local"}


@dataclass(frozen=True)
class AblationConfig:
    """One budget for every row.

    steps/batch_size/warmup: flow training of each trained row × seed (base: ``flow_preset``)
    eval_shapes, resolution, n_points: the final held-out evaluation (64³ narrow-band decode)
    curve_*: the cheap Chamfer-L1 evaluation every ``curve_every`` steps on the first shapes
    fd_*: renders of the image metric (the paper's 20 views at 299²)
    improvement: the fixed quality of the efficiency measure, CD ≤ (1 − improvement) · CD(coarse);
                 0 (classroom) asks "when does the refined shape first match the coarse input?",
                 the paper's claim being that the data-dependent flow gets there almost at once
    pixel_aligned, image_size: the image pathway of every row (image_size 0: the flow preset's).
                 Classroom: the paper's (cross-attention to a 64² prompt's patch tokens), as the
                 committed results/ablation-classroom was measured.
    transport_anchors: the flow state of every row (classroom: the paper's, tokens only).
    protocol:      how every row meets the VAE's decoder (:data:`PROTOCOLS`); "" keeps the fields
                   above as they are. ``paper``: a VAE with the paper's global decoder (blind to
                   token order and anchors), tokens only, no pixel-aligned features — the paper's
                   rows exactly. ``local``: the classroom VAE's local decoder, made fair to every
                   row: each row's flow also moves the anchors to those of its *own* target
                   (anchor transport on every path), and rows that start from noise get each
                   token's anchor as a per-token input (``anchor_features``).
    noise_level, guidance: inference settings of every row (ours: 0 and 1).
    paper_noise_level, paper_guidance: the paper's inference settings (noise level 100 "in all
                   experiments"; the paper gives no guidance scale, the official pipeline uses 4),
                   with which ``full`` is evaluated a second time when ``paper_inference``.
    """

    flow_preset: str = "classroom"
    dit_preset: str = "classroom"
    steps: int = 250
    batch_size: int = 8
    warmup: int = 50
    eval_shapes: int = 12
    resolution: int = 64
    n_points: int = 100_000
    sampler_steps: int = 10
    curve_every: int = 50
    curve_shapes: int = 4
    curve_resolution: int = 48
    curve_points: int = 20_000
    fd_resolution: int = 299
    fd_views: int = 20
    improvement: float = 0.0
    pixel_aligned: bool = False
    transport_anchors: bool = False
    image_size: int = 64
    protocol: str = ""
    noise_level: int = 0
    guidance: float = 1.0
    paper_inference: bool = False
    paper_noise_level: int = 100
    paper_guidance: float = 4.0

    def __post_init__(self):
        if self.protocol not in PROTOCOLS and self.protocol != "":
            raise UsageError(f"unknown protocol {self.protocol!r}; choose one of {', '.join(PROTOCOLS)}")


ABLATION_PRESETS = {
    "smoke": AblationConfig(flow_preset="smoke", dit_preset="smoke", steps=12, batch_size=4, warmup=5,
                            eval_shapes=2, resolution=32, n_points=5000, sampler_steps=2,
                            curve_every=6, curve_shapes=1, curve_resolution=24, curve_points=2000,
                            fd_resolution=64, fd_views=20, improvement=0.1, image_size=0),
    "classroom": AblationConfig(),
}


# ------------------------------------------------------------------ one row × seed

def _row_flow_config(cfg: AblationConfig, row: str, seed: int):
    base = replace(FLOW_TRAIN_PRESETS[cfg.flow_preset], steps=cfg.steps, batch_size=cfg.batch_size,
                   warmup=cfg.warmup, eval_every=cfg.curve_every, checkpoint_every=cfg.curve_every,
                   eval_shapes=min(8, cfg.eval_shapes), seed=seed, pixel_aligned=cfg.pixel_aligned,
                   transport_anchors=cfg.transport_anchors)
    if cfg.image_size:
        base = replace(base, image_size=cfg.image_size)
    if cfg.protocol == "paper":
        base = replace(base, transport_anchors=False, pixel_aligned=False)
    elif cfg.protocol == "local":
        base = replace(base, transport_anchors=True)
    row_cfg = variant_config(base, "full" if row == "no-train" else row)
    if cfg.protocol:   # under ``local`` a row whose flow starts from noise also sees each token's anchor
        row_cfg = replace(row_cfg, anchor_features=cfg.protocol == "local"
                          and get_objective(row_cfg.path).starts_from_noise)
    return row_cfg


def check_protocol(cfg: AblationConfig, vae: VecSetVAE) -> None:
    """A :class:`UsageError` when the protocol needs a decoder the VAE does not have."""
    want = PROTOCOLS.get(cfg.protocol)
    if want and vae.config.decoder_attention != want:
        hint = (" (data_samples/checkpoints/vae_paper_decoder.pt has it)" if want == "global" else
                " (data_samples/checkpoints/vae_classroom.pt has it)")
        raise UsageError(f"protocol {cfg.protocol!r} needs a VAE with a {want} decoder; this one "
                         f"decodes {vae.config.decoder_attention}ly{hint}")


def run_row(row: str, seed: int, cfg: AblationConfig, vae: VecSetVAE, data_root, held: HeldOutSet,
            folder: Path, device: str = "cpu", progress: bool = True) -> dict:
    """Train (if the row trains) and evaluate one row × seed; the result dict of result.json."""
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    curve, train_seconds, extra = [], 0.0, {}
    if row == "coarse":
        metrics, features = held.evaluate([p.coarse_mesh for p in held.pairs])
    else:
        fcfg = _row_flow_config(cfg, row, seed)
        if row == "no-train":
            refiner = untrained_refiner(cfg, fcfg, vae, data_root, device, progress)
        else:
            start = untrained_refiner(cfg, fcfg, vae, data_root, device, progress)
            curve = [{"step": 0, "chamfer_l1": held.curve_point(start, vae, cfg.sampler_steps)}]
            refiner = _train_row(row, fcfg, cfg, vae, data_root, held, folder, device, progress)
            history = json.loads((folder / "refiner.history.json").read_text())
            curve += [{"step": h["step"], "chamfer_l1": h["curve_chamfer_l1"]} for h in history]
            train_seconds = history[-1]["seconds"] if history else 0.0
        refiner.eval()
        meshes = [refined_mesh(refiner, vae, p, cfg.sampler_steps, cfg.resolution, cfg.noise_level,
                               cfg.guidance) for p in held.pairs]
        metrics, features = held.evaluate(meshes)
        if row == "full" and cfg.paper_inference:   # the same network at the paper's settings
            meshes = [refined_mesh(refiner, vae, p, cfg.sampler_steps, cfg.resolution,
                                   cfg.paper_noise_level, cfg.paper_guidance) for p in held.pairs]
            extra["metrics_paper_inference"] = held.evaluate(meshes)[0]
            extra["paper_inference"] = {"noise_level": cfg.paper_noise_level,
                                        "guidance": cfg.paper_guidance}
    # The render features, for intervals of FD / KID over shapes (a few MB: kept beside, not in
    # result.json).
    save_features(folder / "features.npz", features)
    return {"row": row, "seed": seed, "metrics": metrics, "curve": curve,
            "train_seconds": train_seconds, "seconds": time.perf_counter() - t0,
            "curve_coarse_chamfer_l1": held.curve_coarse_cd,
            "inference": {"noise_level": cfg.noise_level, "guidance": cfg.guidance},
            "eval_split": {"root": str(held.root), "split": held.split, "n_shapes": len(held.pairs)},
            **extra}


def untrained_refiner(cfg: AblationConfig, fcfg, vae: VecSetVAE, data_root, device: str,
                      progress: bool) -> Refiner:
    """The network :func:`train_flow` starts from for ``fcfg`` (same seed, same latent scale)."""
    train_lp = encode_pairs(vae, data_root, "train", fcfg.strategy, seed=fcfg.match_seed,
                            progress=progress)
    torch.manual_seed(fcfg.seed)
    refiner = build_refiner(cfg.dit_preset, fcfg, vae.config.latent_channels,
                            vae.config.n_tokens).to(device)
    set_scales(refiner, train_lp)
    return refiner.eval()


def _train_row(row, fcfg, cfg, vae, data_root, held, folder, device, progress) -> Refiner:
    ckpt = folder / "refiner.pt"
    try:
        train_flow(ckpt, vae, data_root, fcfg, dit_preset=cfg.dit_preset, variant=row, resume=True,
                   device=device, progress=progress,
                   extra_eval=lambda model: {"curve_chamfer_l1": held.curve_point(model, vae,
                                                                                cfg.sampler_steps)})
    except CheckpointError as exc:
        raise CheckpointError(f"{folder}: a run with other settings is half-done here ({exc}); "
                              "use another output folder") from None
    refiner, _ = build_refiner_from_checkpoint(ckpt, vae, device=device)
    return refiner


# ------------------------------------------------------------------ the suite

def _folder_digest(root) -> dict:
    """Where pairs come from, as a row's numbers depend on it: the folder, its seed and config."""
    manifest = json.loads((Path(root) / "manifest.json").read_text())
    return {"root": str(Path(root).resolve()), "seed": manifest.get("seed"),
            "config_digest": manifest.get("config_digest"), "n": manifest.get("n")}


def _identity(cfg: AblationConfig, vae: VecSetVAE, data_root, feature_label: str,
              eval_data=None, eval_split: str | None = "heldout") -> dict:
    """What every row of a suite shares and its numbers depend on."""
    return {"config": asdict(cfg), "vae_sha256": weights_digest(vae),
            "data": _folder_digest(data_root), "features": feature_label,
            "eval": {**_folder_digest(eval_data or data_root),
                     "split": eval_split if eval_data is not None else "heldout"},
            "code_version": code_version()}


def row_identity(identity: dict, cfg: AblationConfig, row: str) -> dict:
    """A row's whole key: the suite's identity plus the row's own flow-training config and DiT
    (the seed is the folder's name); a stored row with another key is stale."""
    if row == "coarse":
        return {**identity, "row": row}
    fcfg = {k: v for k, v in asdict(_row_flow_config(cfg, row, 0)).items() if k != "seed"}
    return {**identity, "row": row, "flow_config": fcfg,
            "dit_config": asdict(DIT_PRESETS[cfg.dit_preset])}


def rewrite_report(out) -> dict:
    """Rebuild ablation.{json,csv,md} and the plots from the stored results of ``out`` (nothing is
    re-run): for a report format that changed after a long run."""
    out = Path(out)
    manifest = json.loads((out / "manifest.json").read_text())
    rows, seeds = manifest["rows"], list(range(manifest["seeds"]))
    results = {(r, s): json.loads((out / "runs" / f"{r}-s{s}" / "result.json").read_text())
               for r in rows for s in seeds}
    identity = next(iter(results.values()))["identity"]
    return write_report(out, results, rows, seeds, AblationConfig(**identity["config"]), identity,
                        manifest["preset"])


def run_ablation(out, vae: VecSetVAE, data_root, cfg: AblationConfig, seeds: list[int],
                 rows: list[str] = list(ROWS), features: str = "hog", inception=None,
                 device: str = "cpu", progress: bool = True, preset: str | None = None,
                 on_result=None, workers: int = 1, eval_data=None,
                 eval_split: str | None = "heldout") -> dict:
    """Run (or resume) every row × seed and write the report; returns the ablation.json dict.

    ``eval_data``: a pair folder used only for the final evaluation (an untouched test split;
    ``eval_split`` None: all its pairs); by default the held-out split of ``data_root``.
    A row × seed whose ``result.json`` exists with the same key (:func:`row_identity`: every
    config, the VAE, both pair folders, the code version) is reused, one with another key is
    stale and recomputed (its half-trained state dropped); a row of
    :data:`SEED_FREE_ROWS` runs for the first seed only. ``workers`` > 1: that many processes
    (spawned), each with its share of the CPU threads. ``on_result`` (row, seed) is called after
    each new result — e.g. to stop a run half-way in a test.
    """
    # A row of one's own: add it to dg3dlab.refiner.config.VARIANTS (a dict of FlowTrainConfig fields).
    rows = check_rows(rows)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    extractor = feature_extractor(features, inception, device)
    vae = vae.to(device).eval()
    check_protocol(cfg, vae)
    identity = _identity(cfg, vae, data_root, extractor.label, eval_data, eval_split)
    results = {(r, s): _stored(out, r, s, row_identity(identity, cfg, r), progress)
               for r in rows for s in seeds}
    todo = _todo(results, seeds)
    bar = _progress_bar(len(results), len(results) - len(todo)) if progress else None

    def finished(row, seed, result):
        results[(row, seed)] = result
        if bar is not None:
            bar.update(1)
        if on_result is not None:
            on_result(row, seed)

    job = dict(cfg=cfg, data_root=str(data_root), out=str(out), identity=identity, device=device)
    if workers <= 1 or len(todo) <= 1:
        held = HeldOutSet(data_root, cfg, extractor, eval_data, eval_split) if todo else None
        _run_here(todo, vae, held, job, finished, bar, progress)
    else:
        _make_latent_caches(cfg, vae, data_root, [r for r, _ in todo], progress)
        evaluation = dict(eval_data=None if eval_data is None else str(eval_data), eval_split=eval_split)
        _run_in_processes(todo, workers, (copy.deepcopy(vae).cpu(), features, inception),
                          {**job, **evaluation}, finished)
    _reuse_seed_free_rows(results, seeds, out, finished)
    if bar is not None:
        bar.close()
    return write_report(out, results, rows, seeds, cfg, identity, preset)


def _progress_bar(total: int, done: int):
    """A tqdm bar over the suite's ``total`` row × seed results, ``done`` of them already stored."""
    from tqdm.auto import tqdm
    return tqdm(total=total, initial=done, desc="ablate", unit="run")


def _todo(results: dict, seeds: list[int]) -> list[tuple[str, int]]:
    """The (row, seed) pairs to run: those without a stored result, a seed-free row's first seed
    only; trained rows first, so that the long jobs start early and a pool ends evenly."""
    return sorted(((r, s) for (r, s), res in results.items() if res is None
                   and not (r in SEED_FREE_ROWS and s != seeds[0])),
                  key=lambda item: item[0] in SEED_FREE_ROWS)


def _make_latent_caches(cfg: AblationConfig, vae: VecSetVAE, data_root, rows: list[str],
                        progress: bool) -> None:
    """Every latent cache the jobs of ``rows`` read, made before they start: two processes must
    not build one twice (train_flow's held-out set: its first eval_shapes pairs' cache)."""
    configs = {c.strategy: c for c in (_row_flow_config(cfg, r, 0) for r in rows if r != "coarse")}
    for fcfg in configs.values():
        encode_pairs(vae, data_root, "train", fcfg.strategy, seed=fcfg.match_seed, progress=progress)
        encode_pairs(vae, data_root, "heldout", fcfg.strategy, seed=fcfg.match_seed,
                     max_pairs=fcfg.eval_shapes, progress=progress)


def _run_here(todo: list[tuple[str, int]], vae: VecSetVAE, held: HeldOutSet | None, job: dict,
              finished, bar, progress: bool) -> None:
    """The ``todo`` jobs one after the other in this process, the progress bar naming the one running."""
    for row, seed in todo:
        if bar is not None:
            bar.set_postfix_str(f"{row} seed {seed}")
        finished(row, seed, _run_and_store(row, seed, vae, held, progress=progress, **job))


def _run_in_processes(todo: list[tuple[str, int]], workers: int, worker_args: tuple, job: dict,
                      finished) -> None:
    """The ``todo`` jobs (:func:`_worker_job` with ``job``) in ``workers`` spawned processes, each
    with ``worker_args`` (vae, features, inception) and its share of the CPU threads."""
    threads = max(1, torch.get_num_threads() // workers)
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_worker_start,
                             initargs=(*worker_args, threads)) as pool:
        futures = {pool.submit(_worker_job, row, seed, **job): (row, seed) for row, seed in todo}
        try:
            for fut in as_completed(futures):
                finished(*futures[fut], fut.result())
        except BaseException:
            # A failed job (or Ctrl-C): start nothing new; finished results are on disk.
            for fut in futures:
                fut.cancel()
            raise


def _reuse_seed_free_rows(results: dict, seeds: list[int], out: Path, finished) -> None:
    """A seed-free row's other seeds: its first seed's result, relabelled and stored (then
    ``finished(row, seed, result)``)."""
    for row in SEED_FREE_ROWS:
        first = results.get((row, seeds[0]))
        for seed in seeds[1:]:
            if first is not None and results[(row, seed)] is None:
                reused = {**first, "seed": seed, "reused_from_seed": seeds[0]}
                atomic_write_text(out / "runs" / f"{row}-s{seed}" / "result.json",
                                  json.dumps(reused, indent=1))
                finished(row, seed, reused)


def _stored(out: Path, row: str, seed: int, identity: dict, progress: bool = False) -> dict | None:
    """The finished result of a row × seed made with this key, or None. A result or training
    state made with another key is stale: the training files go (the row retrains) and a line
    says which parts of the key changed."""
    folder = out / "runs" / f"{row}-s{seed}"
    path = folder / "result.json"
    stored = json.loads(path.read_text()) if path.exists() else None
    if stored is not None and stored.get("identity") == identity:
        return stored
    if stored is not None or (folder / "refiner.state.pt").exists():
        old = (stored or {}).get("identity") or {}
        changed = sorted(k for k in set(old) | set(identity) if old.get(k) != identity.get(k))
        if stored is not None and progress:
            print(f"ablate: {folder.name}: stored with another {', '.join(changed) or 'key'}; "
                  "recomputing", flush=True)
        if stored is not None:   # a finished stale row: its checkpoint must not be resumed
            for name in ("refiner.pt", "refiner.state.pt", "refiner.history.json", "features.npz"):
                (folder / name).unlink(missing_ok=True)
    return None


def _run_and_store(row, seed, vae, held, cfg, data_root, out, identity, device, progress) -> dict:
    folder = Path(out) / "runs" / f"{row}-s{seed}"
    fine = Path(out) / "fine_features.npz"
    if not fine.exists():   # the target of every row's FD / KID, for their intervals
        save_features(fine, held.fine_features)
    result = {**run_row(row, seed, cfg, vae, data_root, held, folder, device, progress),
              "identity": row_identity(identity, cfg, row)}
    atomic_write_text(folder / "result.json", json.dumps(result, indent=1))
    return result


# One worker process's state: the VAE and the held-out set, made once per process.
_WORKER: dict = {}


def _worker_start(vae: VecSetVAE, features: str, inception, threads: int) -> None:
    torch.set_num_threads(threads)
    _exit_with_parent()
    _WORKER.update(vae=vae.eval(), features=features, inception=inception, held=None)


def _exit_with_parent(poll_seconds: float = 0.5) -> None:
    """A worker whose parent was killed (kill -9: no chance to stop its pool) would train on
    unwatched; it exits instead. Its finished results are on disk, the rest resumes."""
    import threading

    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(poll_seconds)
        os._exit(1)

    threading.Thread(target=watch, daemon=True, name="exit-with-parent").start()


def _worker_job(row, seed, cfg, data_root, out, identity, device, eval_data, eval_split) -> dict:
    w = _WORKER
    if w["held"] is None:
        w["vae"] = w["vae"].to(device)
        w["held"] = HeldOutSet(data_root, cfg, feature_extractor(w["features"], w["inception"], device),
                               eval_data, eval_split)
    return _run_and_store(row, seed, w["vae"], w["held"], cfg, data_root, out, identity, device,
                          progress=False)
