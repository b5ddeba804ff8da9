"""Training loops with checkpoints, progress, exact resume and determinism.

VAE (paper §3.1): truncated-SDF L1 on uniform + near-surface samples of fine *and* coarse
shapes, plus a small KL term. Every random choice of step k (which shapes, which points,
which SDF queries, which FPS start, the reparameterisation noise) is drawn from generators
seeded by (seed, k) — so a resumed run reproduces an uninterrupted one exactly.
"""

from __future__ import annotations

import json
import math
import time
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from ._atomic import atomic_write_text
from .checkpoint import load_checkpoint, load_state_strict, save_checkpoint, weights_digest
from .data.pairs import PairDataset, near_sample_blocks
from .distributed import (batch_shard, is_main_process, keep_local, mean_over_processes, randn_local,
                          rank_and_world)
from .errors import CheckpointError, DataError, UsageError
from .hardware import retain_freed_memory, training_precision
from .models.vae import VAE_PRESETS, VAEConfig, VecSetVAE


@dataclass(frozen=True)
class VAETrainConfig:
    """Optimisation settings of the VAE.

    fine_fraction: share of fine shapes in a batch (coarse ones are smooth: the easy half)
    near_fraction: share of SDF queries drawn from the near-surface samples
    sharp_share:   share of those drawn from the tightest σ of the pairs' ``near_sigmas``
                   (None: uniformly from all near-surface samples, i.e. in proportion)
    truncation:    SDF targets are clamped to ±truncation (a truncated-SDF regression)
    anchor_jitter: σ (world units) of Gaussian noise on the anchors a *local* decoder reads,
                   so it still decodes well from matched coarse query points (≈ 0.01 away)
    ema_decay:     None: the checkpoint holds the last weights. A decay d: it holds their
                   exponential moving average over the last ~1/(1 − d) steps (:class:`WeightEMA`),
                   which is also what the periodic held-out evaluation measures
    """

    steps: int = 12000
    batch_size: int = 8
    lr: float = 1e-3
    warmup: int = 200
    min_lr_ratio: float = 0.05
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    bf16: bool = True
    n_sdf_queries: int = 2048
    near_fraction: float = 0.75
    sharp_share: float | None = None
    truncation: float = 0.05
    kl_weight: float = 1e-4
    fine_fraction: float = 0.75
    anchor_jitter: float = 0.0
    ema_decay: float | None = None
    eval_every: int = 250
    checkpoint_every: int = 250
    eval_shapes: int = 16
    seed: int = 0
    n_pairs: int = 800
    data_seed: int = 0
    data_preset: str = "classroom"


VAE_TRAIN_PRESETS: dict[str, VAETrainConfig] = {
    "smoke": VAETrainConfig(steps=40, batch_size=4, warmup=5, n_sdf_queries=512, eval_every=20,
                            checkpoint_every=20, eval_shapes=2, n_pairs=8, data_preset="smoke",
                            bf16=False),
    "lecture": VAETrainConfig(steps=1450, n_pairs=400, anchor_jitter=0.01),
    "classroom": VAETrainConfig(steps=10000, anchor_jitter=0.01),
    "paper": VAETrainConfig(steps=200_000, batch_size=64, n_sdf_queries=16384, n_pairs=100_000,
                            data_preset="paper", eval_every=2000, checkpoint_every=2000),
}


# ------------------------------------------------------------------ data in memory

class VAETrainingData:
    """Surface points and SDF samples of fine and coarse shapes, held in memory.

    points/normals: (P, 2, N, 3) with kind 0 = fine, 1 = coarse; sdf_points (P, 2, S, 3);
    sdf (P, 2, S); ``n_uniform`` leading samples are uniform, the rest near the surface.
    """

    def __init__(self, dataset: PairDataset, progress: bool = False):
        if len(dataset) == 0:
            raise DataError(f"{dataset.root}: no pairs in this split")
        items = range(len(dataset))
        if progress:
            from tqdm.auto import tqdm
            items = tqdm(items, desc="loading pairs", unit="pair", leave=False)
        pts, nrm, qs, ds, fams = [], [], [], [], []
        for i in items:
            p = dataset[i]
            pts.append(np.stack([p.fine_points, p.coarse_points]))
            nrm.append(np.stack([p.fine_normals, p.coarse_normals]).astype(np.float16))
            qs.append(np.stack([p.fine_sdf_points, p.coarse_sdf_points]))
            ds.append(np.stack([p.fine_sdf, p.coarse_sdf]).astype(np.float16))
            fams.append(p.family)
        self.points, self.normals = np.stack(pts), np.stack(nrm)
        self.sdf_points, self.sdf = np.stack(qs), np.stack(ds)
        self.families = fams
        config = dataset.manifest["config"]
        self.n_uniform = int(config["n_sdf_uniform"])
        # the sample indices of the tightest σ's near-surface block and of all the other blocks
        blocks = near_sample_blocks(self.n_uniform, int(config["n_sdf_near"]), len(config["near_sigmas"]))
        tightest = int(np.argmin(config["near_sigmas"]))
        self.sharp_indices = blocks.pop(tightest)
        self.other_near_indices = np.concatenate(blocks) if blocks else np.zeros(0, int)

    def __len__(self) -> int:
        return len(self.points)

    def batch(self, rng: np.random.Generator, batch_size: int, n_points: int, n_queries: int,
              near_fraction: float, fine_fraction: float, shapes: np.ndarray | None = None,
              kinds: np.ndarray | None = None, sharp_share: float | None = None
              ) -> dict[str, torch.Tensor]:
        """A random batch: points (B, n_points, 3), normals, queries (B, n_queries, 3), sdf (B, n_queries).

        ``sharp_share`` of the near-surface queries come from the tightest σ (None: from all).
        """
        if sharp_share is not None and not (
                0.0 <= sharp_share <= 1.0 and (sharp_share == 1.0 or len(self.other_near_indices))):
            raise ValueError(f"sharp_share must lie in [0, 1] (and be 1 for pairs with one near σ), "
                             f"got {sharp_share}")
        shapes = rng.integers(0, len(self), batch_size) if shapes is None else shapes
        kinds = (rng.random(len(shapes)) >= fine_fraction).astype(int) if kinds is None else kinds
        n_total = self.points.shape[2]
        s_total = self.sdf.shape[2]
        n_near = int(round(n_queries * near_fraction))
        out = {"points": [], "normals": [], "queries": [], "sdf": []}
        for s, k in zip(shapes, kinds):
            pi = rng.choice(n_total, n_points, replace=n_points > n_total)
            uniform = rng.integers(0, self.n_uniform, n_queries - n_near)
            if sharp_share is None:
                near = rng.integers(self.n_uniform, s_total, n_near)
            else:
                n_sharp = int(round(n_near * sharp_share))
                near = np.concatenate([
                    rng.choice(self.sharp_indices, n_sharp),
                    rng.choice(self.other_near_indices, n_near - n_sharp)])
            qi = np.concatenate([uniform, near])
            out["points"].append(self.points[s, k, pi])
            out["normals"].append(self.normals[s, k, pi])
            out["queries"].append(self.sdf_points[s, k, qi])
            out["sdf"].append(self.sdf[s, k, qi])
        return {key: torch.from_numpy(np.stack(v).astype(np.float32)) for key, v in out.items()}


# ------------------------------------------------------------------ loss and schedule

def vae_loss(model: VecSetVAE, batch: dict[str, torch.Tensor], cfg: VAETrainConfig,
             generator: torch.Generator | None, query_seed: int | None, sample: bool = True):
    """(total, sdf_l1, kl, predicted sdf (B, Q)): L1 to the SDF truncated at ±truncation + kl_weight · KL."""
    enc_points, normals = batch["points"], batch["normals"]
    query_points = model.select_query_points(enc_points, seed=query_seed)       # (B, M, 3)
    anchors = None
    if cfg.anchor_jitter and model.local and generator is not None:
        noise = randn_local(query_points.shape, generator=generator, device=query_points.device)
        anchors = query_points + cfg.anchor_jitter * noise                      # (B, M, 3)
    out = model(enc_points, normals, batch["queries"], query_points=query_points,
                sample=sample, generator=generator, decode_anchors=anchors)
    t = cfg.truncation
    # Clamp only the target: clamping the prediction too would zero the gradient wherever the
    # (untrained) network answers beyond ±t — it then never starts learning.
    sdf_l1 = (out.sdf.float() - batch["sdf"].clamp(-t, t)).abs().mean()
    kl = out.encoded.kl().float()
    return sdf_l1 + cfg.kl_weight * kl, sdf_l1, kl, out.sdf


def lr_factor(step: int, cfg: VAETrainConfig) -> float:
    """Linear warm-up, then cosine decay to ``min_lr_ratio``."""
    if step < cfg.warmup:
        return (step + 1) / cfg.warmup
    progress = min(1.0, (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup))
    return cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def _step_generators(seed: int, step: int, device) -> tuple[np.random.Generator, torch.Generator]:
    rng = np.random.default_rng([seed, step])
    gen = torch.Generator(device=device).manual_seed(int(rng.integers(2 ** 62)))
    return rng, gen


@torch.no_grad()
def evaluate_batch(model: VecSetVAE, data: VAETrainingData, cfg: VAETrainConfig, device) -> dict:
    """Cheap held-out numbers on fixed shapes and queries: SDF L1 and sign accuracy near the surface."""
    model.eval()
    res = {}
    n = min(cfg.eval_shapes, len(data))
    for kind, name in ((0, "fine"), (1, "coarse")):
        rng = np.random.default_rng([cfg.seed, 999, kind])
        # queries drawn in proportion whatever cfg.sharp_share is: comparable across recipes
        batch = data.batch(rng, n, model.config.n_points, 4096, cfg.near_fraction, 1.0,
                           shapes=np.arange(n), kinds=np.full(n, kind))
        batch = {k: v.to(device) for k, v in batch.items()}
        _, l1, _, pred = vae_loss(model, batch, cfg, None, query_seed=cfg.seed, sample=False)
        near = batch["sdf"].abs() < 0.02
        sign_ok = ((pred > 0) == (batch["sdf"] > 0))[near].float().mean()
        res[f"{name}_sdf_l1"] = float(l1)
        res[f"{name}_sign_acc_near"] = float(sign_ok)
    model.train()
    return res


# ------------------------------------------------------------------ the loop

@dataclass
class TrainResult:
    checkpoint: Path
    steps: int
    seconds: float
    history: list[dict] = field(default_factory=list)
    precision: str = "fp32"   # what the steps ran in ('bf16' only where the hardware has it)

    @property
    def final(self) -> dict:
        return self.history[-1] if self.history else {}


def state_path(weights_path: Path) -> Path:
    """Where the resumable training state of ``weights_path`` lives (optimizer etc.)."""
    return weights_path.with_name(weights_path.stem + ".state.pt")


class _StepModule(torch.nn.Module):
    """Holds the model so DistributedDataParallel can wrap "one training step's loss" as a forward:
    the parameters the step touches get their gradients all-reduced."""

    def __init__(self, model: torch.nn.Module, step_loss):
        super().__init__()
        self.model, self.step_loss = model, step_loss

    def forward(self, rng, gen):
        return self.step_loss(rng, gen)


class WeightEMA:
    """An exponential moving average of a model's weights (Polyak averaging), kept beside it.

    After the t-th optimiser step every floating-point tensor of the average moves toward the
    model's by a share 1 − d_t, d_t = min(decay, (1 + t) / (10 + t)): the first steps follow
    the weights closely (no pull toward the random initialisation), later ones average about
    the last 1 / (1 − decay) steps. Integer buffers are copied. ``swapped_in`` lends the
    average to the model (for an evaluation) and puts the trained weights back.
    """

    def __init__(self, model: torch.nn.Module, decay: float):
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"ema_decay must be in [0, 1), got {decay}")
        self.decay, self.updates = float(decay), 0
        # state_dict() tensors share storage with the parameters: the optimiser's in-place
        # updates (and load_state_dict's copies) show through these references
        self._live = model.state_dict()
        self.average = {k: v.detach().clone() for k, v in self._live.items()}
        self._float = [k for k, v in self._live.items() if v.is_floating_point()]
        self._other = [k for k, v in self._live.items() if not v.is_floating_point()]

    def share(self) -> float:
        """1 − d_t for the next update: how far it moves the average toward the weights."""
        t = self.updates + 1
        return 1.0 - min(self.decay, (1 + t) / (10 + t))

    @torch.no_grad()
    def update(self) -> None:
        torch._foreach_lerp_([self.average[k] for k in self._float],
                             [self._live[k] for k in self._float], self.share())
        for k in self._other:
            self.average[k].copy_(self._live[k])
        self.updates += 1

    def state_dict(self) -> dict:
        return {"decay": self.decay, "updates": self.updates, "average": self.average}

    def load_state_dict(self, state: dict) -> None:
        self.updates = int(state["updates"])
        for k, v in state["average"].items():
            self.average[k].copy_(v)

    @contextmanager
    def swapped_in(self, model: torch.nn.Module):
        trained = {k: v.detach().clone() for k, v in self._live.items()}
        model.load_state_dict(self.average)
        try:
            yield
        finally:
            model.load_state_dict(trained)


class TrainingRun:
    """The loop every trainer shares: AdamW + warm-up/cosine schedule, exact resume, per-step
    generators, a smoothed loss, timing, progress, periodic evaluation and atomic checkpoints.
    Under torchrun it trains data-parallel (:mod:`dg3dlab.distributed`): every process takes the
    same steps; only the first one evaluates, writes checkpoints and shows progress.

    ``kind`` names the weights checkpoint (the state file is ``kind + "-train"``); ``identity``
    holds what must match to resume (configs, the VAE's sha256 …) and goes into every checkpoint
    with ``info``. ``cfg`` needs steps, lr, weight_decay, grad_clip, bf16, seed, eval_every,
    checkpoint_every, warmup and min_lr_ratio; an optional ``ema_decay`` (None: off) makes the
    weights checkpoint, and the periodic evaluation, the weights' moving average
    (:class:`WeightEMA`; the state file keeps both).
    """

    def __init__(self, out: str | Path, kind: str, model: torch.nn.Module, cfg, identity: dict,
                 info: dict, device: str = "cpu"):
        self.out, self.spath = Path(out), state_path(Path(out))
        self.kind, self.model, self.cfg, self.device = kind, model, cfg, device
        self.identity, self.info = identity, info
        self.opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay,
                                     betas=(0.9, 0.99))
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, lambda s: lr_factor(s, cfg))
        decay = getattr(cfg, "ema_decay", None)
        self.ema = WeightEMA(model, decay) if decay is not None else None
        self.start, self.history, self.elapsed = 0, [], 0.0
        # bf16 only where the hardware has it: emulated bf16 is ~2× slower than fp32
        self.precision = training_precision(device, cfg.bf16)

    def resume(self) -> None:
        """Continue from the state file, if there is one and it was made with the same identity."""
        if not self.spath.exists():
            return
        state = load_checkpoint(self.spath, self.kind + "-train", map_location=self.device)
        differ = [k for k, v in self.identity.items() if state.get(k) != v]
        if differ:
            raise CheckpointError(f"{self.spath}: was made with other settings ({', '.join(differ)}); "
                                  "drop --resume or use the same ones")
        load_state_strict(self.model, state["model"], self.spath)
        self.opt.load_state_dict(state["optimizer"])
        self.sched.load_state_dict(state["scheduler"])
        if self.ema is not None:
            self.ema.load_state_dict(state["ema"])
        self.start, self.history, self.elapsed = state["step"], state["history"], state["seconds"]

    def save(self, step: int) -> None:
        common = {**self.identity, **self.info, "history": self.history, "step": step,
                  "seconds": self.elapsed}
        weights = self.ema.average if self.ema is not None else self.model.state_dict()
        save_checkpoint(self.out, {"kind": self.kind, "model": weights, **common})
        extra = {"ema": self.ema.state_dict()} if self.ema is not None else {}
        save_checkpoint(self.spath, {"kind": self.kind + "-train", "model": self.model.state_dict(),
                                     "optimizer": self.opt.state_dict(),
                                     "scheduler": self.sched.state_dict(), **extra, **common})

    def run(self, step_loss, evaluate, loss_name: str, progress: bool = True,
            stop_after: int | None = None, desc: str = "train") -> TrainResult:
        """``step_loss(rng, gen)`` → (loss to minimise, value to smooth and log as ``loss_name``,
        dict of instant values to log); ``evaluate()`` → dict of held-out numbers."""
        # Denormal floats are ~100× slower on x86 CPUs; zero-initialised layers (the DiT's
        # gates) drive Adam's second moments there: flushing made a flow step 4× faster. The
        # flag is process-wide CPU state (numpy sees it too), so it holds only while training.
        torch.set_flush_denormal(True)
        retain_freed_memory()   # a step's activations reuse the last step's pages
        try:
            return self._loop(step_loss, evaluate, loss_name, progress, stop_after, desc)
        finally:
            torch.set_flush_denormal(False)

    def _loop(self, step_loss, evaluate, loss_name, progress, stop_after, desc) -> TrainResult:
        cfg, model = self.cfg, self.model
        autocast = torch.autocast("cpu" if str(self.device).startswith("cpu") else "cuda",
                                  dtype=torch.bfloat16, enabled=self.precision == "bf16")
        rank, world = rank_and_world()
        main = rank == 0
        step_fn = _StepModule(model, step_loss)
        if world > 1:
            from torch.nn.parallel import DistributedDataParallel

            step_fn = DistributedDataParallel(step_fn)   # broadcasts rank 0's weights
        bar = None
        if progress and main:
            from tqdm.auto import tqdm
            bar = tqdm(total=cfg.steps, initial=self.start, desc=desc, unit="step")
        model.train()
        t_last, running, done = time.perf_counter(), None, self.start
        for step in range(self.start, cfg.steps):
            rng, gen = _step_generators(cfg.seed, step, self.device)
            with autocast, batch_shard(rank, world):
                loss, value, instant = step_fn(rng, gen)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
            self.opt.step()
            self.sched.step()
            if self.ema is not None:
                self.ema.update()
            if world > 1:   # log the whole global batch's loss, not this process's share
                logged = mean_over_processes({"_value": value, **instant})
                value, instant = logged.pop("_value"), logged
            running = value if running is None else 0.95 * running + 0.05 * value
            now = time.perf_counter()
            self.elapsed += now - t_last
            t_last = now
            done = step + 1
            if bar is not None:
                bar.update(1)
                bar.set_postfix({loss_name: f"{running:.4f}", **{k: f"{v:.3f}" for k, v in instant.items()}})
            if main and (done % cfg.eval_every == 0 or done == cfg.steps):
                with self.ema.swapped_in(model) if self.ema is not None else nullcontext():
                    held_out = evaluate()
                record = {"step": done, "seconds": round(self.elapsed, 1), "precision": self.precision,
                          loss_name: running,
                          **instant, "lr": self.sched.get_last_lr()[0], **held_out}
                self.history.append(record)
                if bar is not None:
                    bar.write(json.dumps({k: round(v, 5) if isinstance(v, float) else v
                                          for k, v in record.items()}))
                t_last = time.perf_counter()
            if main and (done % cfg.checkpoint_every == 0 or done == cfg.steps or done == stop_after):
                self.save(done)
                t_last = time.perf_counter()
            if done == stop_after:
                break
        if bar is not None:
            bar.close()
        if main and self.start >= cfg.steps and (cfg.steps == 0 or not self.out.exists()):
            self.save(cfg.steps)   # nothing left to train (or an untrained model): still write it
        if main:
            atomic_write_text(self.out.with_suffix(".history.json"), json.dumps(self.history, indent=1))
        return TrainResult(self.out, done if self.start < cfg.steps else cfg.steps, self.elapsed,
                           self.history, self.precision)


def build_vae_from_checkpoint(path: str | Path, device: str = "cpu") -> tuple[VecSetVAE, dict]:
    """Load a VAE weights checkpoint (kind 'vae'): the model in eval mode and the payload."""
    payload = load_checkpoint(path, "vae", map_location=device,
                              required=("model_config", "train_config"))
    try:
        config = VAEConfig(**payload["model_config"])
    except TypeError as exc:
        raise CheckpointError(f"{path}: model config does not fit this version ({exc})") from None
    model = VecSetVAE(config).to(device)
    load_state_strict(model, payload["model"], path)
    model.eval()
    return model, payload


def train_vae(out: str | Path, model_config: VAEConfig, train_config: VAETrainConfig,
              data_root: str | Path, resume: bool = False, device: str = "cpu",
              progress: bool = True, preset: str | None = None,
              stop_after: int | None = None, init: str | Path | None = None) -> TrainResult:
    """Train a VAE on the pairs in ``data_root``; write weights to ``out`` and state beside it.

    With ``resume`` the run continues from ``state_path(out)`` (same configs required) and
    gives exactly the numbers an uninterrupted run would have given. ``stop_after`` ends this
    run early after that many total steps (with a checkpoint) — a controlled interruption.
    ``init`` warm-starts from the weights of a VAE checkpoint with the same model config
    (fine-tuning: fresh optimiser and schedule); its file digest becomes part of the run's
    identity, so a resume from another start point is refused.
    """
    cfg = train_config
    torch.manual_seed(cfg.seed)
    model = VecSetVAE(model_config).to(device)
    init_info = None
    if init is not None:
        start, payload = build_vae_from_checkpoint(init, device=device)
        if start.config != model_config:
            raise CheckpointError(f"{init}: its model config differs from this preset's; "
                                  "--init needs the same architecture")
        model.load_state_dict(start.state_dict())
        model.train()
        init_info = {"path": str(init), "model_sha256": weights_digest(start), "steps": payload.get("step")}
    train_set = PairDataset(data_root, "train", limit=cfg.n_pairs)
    progress = progress and is_main_process()
    train_data = VAETrainingData(train_set, progress=progress)
    held_data = VAETrainingData(PairDataset(data_root, "heldout", limit=cfg.n_pairs), progress=progress)
    data_info = {"root": str(data_root), "n_train": len(train_data), "n_heldout": len(held_data),
                 "manifest_seed": train_set.manifest["seed"],
                 "config_digest": train_set.manifest["config_digest"]}
    run = TrainingRun(out, "vae", model, cfg,
                      identity={"model_config": asdict(model_config), "train_config": asdict(cfg),
                                "init": init_info},
                      info={"data": data_info, "preset": preset}, device=device)
    if resume:
        run.resume()

    def step_loss(rng, gen):
        batch = keep_local(train_data.batch(rng, cfg.batch_size, model_config.n_points,
                                            cfg.n_sdf_queries, cfg.near_fraction, cfg.fine_fraction,
                                            sharp_share=cfg.sharp_share))
        batch = {k: v.to(device) for k, v in batch.items()}
        loss, l1, kl, _ = vae_loss(model, batch, cfg, gen, query_seed=int(rng.integers(2 ** 31)))
        return loss, float(l1.detach()), {"kl": float(kl.detach())}

    return run.run(step_loss, lambda: evaluate_batch(model, held_data, cfg, device),
                   "train_sdf_l1", progress, stop_after, desc="train-vae")


def vae_presets(name: str, steps: int | None = None, lr: float | None = None,
                batch_size: int | None = None, decoder_window: bool | None = None
                ) -> tuple[VAEConfig, VAETrainConfig]:
    """The (model, training) configs of a preset, optionally with another step count / peak lr /
    batch size (shapes a step, over all processes) / local decoder window
    (``VAEConfig.decoder_window``; a :class:`UsageError` for a preset that decodes globally)."""
    if name not in VAE_PRESETS or name not in VAE_TRAIN_PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(VAE_TRAIN_PRESETS)}")
    model = VAE_PRESETS[name]
    if decoder_window is not None:
        if decoder_window and model.decoder_attention != "local":
            raise UsageError(f"the decoder window needs a local decoder; preset {name!r} decodes "
                             f"globally (every query reads all tokens: nothing to window)")
        model = replace(model, decoder_window=decoder_window)
    tc = VAE_TRAIN_PRESETS[name]
    if steps is not None:
        tc = replace(tc, steps=steps)
    if lr is not None:
        tc = replace(tc, lr=lr)
    if batch_size is not None:
        tc = replace(tc, batch_size=batch_size)
    return model, tc
