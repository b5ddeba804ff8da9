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
                ``no-noise-aug``, ``cross-attn``, ``sort``, and the extra ``ot``); a variant added
                to that dict is a row of one's own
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

import numpy as np
import torch
import trimesh

from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.core.checkpoint import weights_digest
from dg3dlab.core.errors import CheckpointError, DataError
from dg3dlab.data.pairs import PairDataset
from dg3dlab.experiments.frechet import MultiViewFeatures, feature_extractor, multiview_fd
from dg3dlab.experiments.report import PAPER_FID as PAPER_FID  # re-exported: the paper's column
from dg3dlab.experiments.report import write_report
from dg3dlab.geometry.grid import EmptySurfaceError
from dg3dlab.geometry.sampling import sample_surface
from dg3dlab.metrics import KEYS, Reference, metric_row, point_metrics
from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS, VARIANTS, RefineSettings, variant_config
from dg3dlab.refiner.latents import encode_pairs
from dg3dlab.refiner.model import Refiner, build_refiner, build_refiner_from_checkpoint
from dg3dlab.refiner.sampling import refine_latent
from dg3dlab.refiner.train import set_scales, train_flow
from dg3dlab.vae.autoencoding import decode_mesh
from dg3dlab.vae.model import VecSetVAE

ROWS = ("coarse", "no-tm", "no-image", "no-noise-aug", "cross-attn", "sort", "no-train", "full", "ot")
TRAINED_ROWS = tuple(r for r in ROWS if r in VARIANTS)
SEED_FREE_ROWS = ("coarse", "no-train")   # run once; every seed reuses the first seed's result


def known_rows() -> tuple[str, ...]:
    """Every row a suite can run: the default ones, then any variant — read at call time, since a
    notebook may add a row of its own to ``VARIANTS``."""
    return ROWS + tuple(v for v in VARIANTS if v not in ROWS)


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


ABLATION_PRESETS = {
    "smoke": AblationConfig(flow_preset="smoke", dit_preset="smoke", steps=12, batch_size=4, warmup=5,
                            eval_shapes=2, resolution=32, n_points=5000, sampler_steps=2,
                            curve_every=6, curve_shapes=1, curve_resolution=24, curve_points=2000,
                            fd_resolution=64, fd_views=20, improvement=0.1, image_size=0),
    "classroom": AblationConfig(),
}


# ------------------------------------------------------------------ the shared held-out set

class HeldOutSet:
    """The first ``eval_shapes`` held-out pairs, with what every row is compared against."""

    def __init__(self, data_root, cfg: AblationConfig, extractor):
        ds = PairDataset(data_root, "heldout")
        if len(ds) == 0:
            raise DataError(f"{data_root}: no held-out pairs to evaluate on")
        self.cfg, self.extractor = cfg, extractor
        self.pairs = [ds[i] for i in range(min(cfg.eval_shapes, len(ds)))]
        self._fine_features = None
        self._references = None
        self.curve_pairs = self.pairs[:cfg.curve_shapes]
        self.curve_fine = [sample_surface(p.fine_mesh, cfg.curve_points, seed=1) for p in self.curve_pairs]
        self.curve_coarse_cd = float(np.mean([self._curve_cd(p.coarse_mesh, f)
                                              for p, f in zip(self.curve_pairs, self.curve_fine)]))

    @property
    def fine_features(self) -> MultiViewFeatures:
        """Multi-view render features of the fine shapes, computed on first use and kept."""
        if self._fine_features is None:
            self._fine_features = self._features([p.fine_mesh for p in self.pairs])
        return self._fine_features

    def _features(self, meshes) -> MultiViewFeatures:
        return MultiViewFeatures.of(meshes, self.extractor, self.cfg.fd_resolution, self.cfg.fd_views)

    def _curve_cd(self, mesh, fine) -> float:
        if mesh is None:
            return 0.5
        s = sample_surface(mesh, self.cfg.curve_points, seed=0)
        return point_metrics(s.points, s.normals, fine.points, fine.normals)["chamfer_l1"]

    def evaluate(self, meshes: list) -> dict:
        """Per-shape metric rows + FD of the row's meshes (None = empty decode) vs the fine ones."""
        if self._references is None:   # the fine side, once for every row and seed
            self._references = [Reference.of(p.fine_mesh, self.cfg.n_points, seed=i)
                                for i, p in enumerate(self.pairs)]
        rows = [metric_row(m, ref) for m, ref in zip(meshes, self._references)]
        # An empty decode renders as background only: it must count, not vanish from the set.
        safe = [m if m is not None else trimesh.Trimesh() for m in meshes]
        fd = multiview_fd(self._features(safe), self.fine_features)
        means = {k: float(np.mean([r[k] for r in rows])) for k in KEYS}
        return {**means, "fd": fd.mean, "failures": sum(m is None for m in meshes),
                "per_shape": rows, "fd_per_view": fd.per_view}

    def curve_point(self, refiner: Refiner, vae: VecSetVAE, steps: int) -> float:
        """Mean Chamfer-L1 of the refined curve shapes (cheap decode)."""
        was_training = refiner.training
        refiner.eval()
        cds = []
        for p, fine in zip(self.curve_pairs, self.curve_fine):
            cds.append(self._curve_cd(refined_mesh(refiner, vae, p, steps, self.cfg.curve_resolution),
                                      fine))
        refiner.train(was_training)
        return float(np.mean(cds))


def refined_mesh(refiner: Refiner, vae: VecSetVAE, pair, steps: int, resolution: int):
    """One held-out pair through the user's path (coarse surface → flow → decode); None if empty."""
    settings = RefineSettings(steps=steps, resolution=resolution, seed=pair.index)
    image = pair.image if refiner.uses_image else None
    traj, anchors = refine_latent(refiner, vae, pair.coarse_points, pair.coarse_normals, image, settings)
    try:
        z, at = refiner.from_state(traj.final, anchors)
        return decode_mesh(vae, z, resolution, at, settings.narrow_band)
    except EmptySurfaceError:
        return None


# ------------------------------------------------------------------ one row × seed

def _row_flow_config(cfg: AblationConfig, row: str, seed: int):
    base = replace(FLOW_TRAIN_PRESETS[cfg.flow_preset], steps=cfg.steps, batch_size=cfg.batch_size,
                   warmup=cfg.warmup, eval_every=cfg.curve_every, checkpoint_every=cfg.curve_every,
                   eval_shapes=min(8, cfg.eval_shapes), seed=seed, pixel_aligned=cfg.pixel_aligned,
                   transport_anchors=cfg.transport_anchors)
    if cfg.image_size:
        base = replace(base, image_size=cfg.image_size)
    return variant_config(base, "full" if row == "no-train" else row)


def run_row(row: str, seed: int, cfg: AblationConfig, vae: VecSetVAE, data_root, held: HeldOutSet,
            folder: Path, device: str = "cpu", progress: bool = True) -> dict:
    """Train (if the row trains) and evaluate one row × seed; the result dict of result.json."""
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    curve, train_seconds = [], 0.0
    if row == "coarse":
        metrics = held.evaluate([p.coarse_mesh for p in held.pairs])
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
        meshes = [refined_mesh(refiner, vae, p, cfg.sampler_steps, cfg.resolution) for p in held.pairs]
        metrics = held.evaluate(meshes)
    return {"row": row, "seed": seed, "metrics": metrics, "curve": curve,
            "train_seconds": train_seconds, "seconds": time.perf_counter() - t0,
            "curve_coarse_chamfer_l1": held.curve_coarse_cd}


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

def _identity(cfg: AblationConfig, vae: VecSetVAE, data_root, feature_label: str) -> dict:
    return {"config": asdict(cfg), "vae_sha256": weights_digest(vae),
            "data": str(Path(data_root).resolve()), "features": feature_label}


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
                 on_result=None, workers: int = 1) -> dict:
    """Run (or resume) every row × seed and write the report; returns the ablation.json dict.

    A row × seed whose ``result.json`` exists with the same identity is reused; a row of
    :data:`SEED_FREE_ROWS` runs for the first seed only. ``workers`` > 1: that many processes
    (spawned), each with its share of the CPU threads. ``on_result`` (row, seed) is called after
    each new result — e.g. to stop a run half-way in a test.
    """
    # A row of one's own: add it to dg3dlab.refiner.config.VARIANTS (a dict of FlowTrainConfig fields).
    known = known_rows()
    unknown = [r for r in rows if r not in known]
    if unknown:
        raise ValueError(f"unknown rows {', '.join(unknown)}; choose from {', '.join(known)} "
                         "or add one to dg3dlab.refiner.config.VARIANTS")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    extractor = feature_extractor(features, inception, device)
    vae = vae.to(device).eval()
    identity = _identity(cfg, vae, data_root, extractor.label)
    results = {(r, s): _stored(out, r, s, identity) for r in rows for s in seeds}
    # Trained rows first: the long jobs start early and the pool ends evenly.
    todo = sorted(((r, s) for (r, s), res in results.items() if res is None
                   and not (r in SEED_FREE_ROWS and s != seeds[0])),
                  key=lambda item: item[0] in SEED_FREE_ROWS)
    bar = None
    if progress:
        from tqdm.auto import tqdm
        bar = tqdm(total=len(results), initial=len(results) - len(todo), desc="ablate", unit="run")

    def finished(row, seed, result):
        results[(row, seed)] = result
        if bar is not None:
            bar.update(1)
        if on_result is not None:
            on_result(row, seed)

    job = dict(cfg=cfg, data_root=str(data_root), out=str(out), identity=identity, device=device)
    if workers <= 1 or len(todo) <= 1:
        held = HeldOutSet(data_root, cfg, extractor) if todo else None
        for row, seed in todo:
            if bar is not None:
                bar.set_postfix_str(f"{row} seed {seed}")
            finished(row, seed, _run_and_store(row, seed, vae, held, progress=progress, **job))
    else:
        # Every latent cache a job reads, made here first: two processes must not build one twice.
        # (train_flow's held-out set is its first eval_shapes pairs: that cache, not the whole split.)
        configs = {c.strategy: c for c in (_row_flow_config(cfg, r, 0) for r, _ in todo if r != "coarse")}
        for fcfg in configs.values():
            encode_pairs(vae, data_root, "train", fcfg.strategy, seed=fcfg.match_seed, progress=progress)
            encode_pairs(vae, data_root, "heldout", fcfg.strategy, seed=fcfg.match_seed,
                         max_pairs=fcfg.eval_shapes, progress=progress)
        threads = max(1, torch.get_num_threads() // workers)
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_worker_start,
                                 initargs=(copy.deepcopy(vae).cpu(), features, inception, threads)) as pool:
            futures = {pool.submit(_worker_job, row, seed, **job): (row, seed) for row, seed in todo}
            try:
                for fut in as_completed(futures):
                    finished(*futures[fut], fut.result())
            except BaseException:
                # A failed job (or Ctrl-C): start nothing new; finished results are on disk.
                for fut in futures:
                    fut.cancel()
                raise
    for row in SEED_FREE_ROWS:            # the other seeds: the first seed's result, relabelled
        first = results.get((row, seeds[0]))
        for seed in seeds[1:]:
            if first is not None and results[(row, seed)] is None:
                results[(row, seed)] = {**first, "seed": seed, "reused_from_seed": seeds[0]}
                atomic_write_text(out / "runs" / f"{row}-s{seed}" / "result.json",
                                  json.dumps(results[(row, seed)], indent=1))
                finished(row, seed, results[(row, seed)])
    if bar is not None:
        bar.close()
    return write_report(out, results, rows, seeds, cfg, identity, preset)


def _stored(out: Path, row: str, seed: int, identity: dict) -> dict | None:
    """The finished result of a row × seed made with this identity, or None."""
    path = out / "runs" / f"{row}-s{seed}" / "result.json"
    if path.exists():
        stored = json.loads(path.read_text())
        if _with_new_fields(stored.get("identity"), identity) == identity:
            return stored
    return None


def _with_new_fields(stored: dict | None, identity: dict) -> dict | None:
    """A stored identity with the config fields added since it was written filled in at their
    defaults: each such field (``pixel_aligned``, ``transport_anchors``, ``image_size``) was added
    with the default that reproduces what ran before it existed."""
    if not stored or "config" not in stored:
        return stored
    defaults = asdict(AblationConfig())
    missing = {k: defaults[k] for k in identity["config"] if k not in stored["config"]}
    return {**stored, "config": {**stored["config"], **missing}}


def _run_and_store(row, seed, vae, held, cfg, data_root, out, identity, device, progress) -> dict:
    folder = Path(out) / "runs" / f"{row}-s{seed}"
    result = {**run_row(row, seed, cfg, vae, data_root, held, folder, device, progress),
              "identity": identity}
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


def _worker_job(row, seed, cfg, data_root, out, identity, device) -> dict:
    w = _WORKER
    if w["held"] is None:
        w["vae"] = w["vae"].to(device)
        w["held"] = HeldOutSet(data_root, cfg, feature_extractor(w["features"], w["inception"], device))
    return _run_and_store(row, seed, w["vae"], w["held"], cfg, data_root, out, identity, device,
                          progress=False)
