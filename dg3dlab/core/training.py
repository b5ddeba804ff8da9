"""The training loop both stages share (:class:`TrainingRun`): AdamW with a warm-up + cosine
schedule (:func:`lr_factor`), per-step generators seeded by (seed, step) so a resumed run
reproduces an uninterrupted one exactly, an optional weight EMA, timing, progress, periodic
evaluation, atomic checkpoints and data parallelism under torchrun.
"""

from __future__ import annotations

import json
import math
import time
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import torch

from dg3dlab.core.atomic import atomic_write_text
from dg3dlab.core.checkpoint import load_checkpoint, load_state_strict, save_checkpoint
from dg3dlab.core.distributed import batch_shard, mean_over_processes, rank_and_world
from dg3dlab.core.errors import CheckpointError
from dg3dlab.core.hardware import training_precision


class Schedule(Protocol):
    """What the learning-rate schedule reads from a stage's training config (both stages have it)."""

    steps: int
    warmup: int
    min_lr_ratio: float


def lr_factor(step: int, cfg: Schedule) -> float:
    """Linear warm-up, then cosine decay to ``min_lr_ratio``."""
    if step < cfg.warmup:
        return (step + 1) / cfg.warmup
    progress = min(1.0, (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup))
    return cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))



ADAM_BETAS = (0.9, 0.99)
"""AdamW's (β1, β2) for a training config that does not set ``adam_beta1`` / ``adam_beta2``."""


def adam_betas(cfg) -> tuple[float, float]:
    """(β1, β2) of AdamW for a stage's training config: its ``adam_beta1`` / ``adam_beta2`` fields,
    each defaulting to :data:`ADAM_BETAS` where the config has none."""
    return (float(getattr(cfg, "adam_beta1", ADAM_BETAS[0])),
            float(getattr(cfg, "adam_beta2", ADAM_BETAS[1])))


def _step_generators(seed: int, step: int, device) -> tuple[np.random.Generator, torch.Generator]:
    rng = np.random.default_rng([seed, step])
    gen = torch.Generator(device=device).manual_seed(int(rng.integers(2 ** 62)))
    return rng, gen



@dataclass
class TrainResult:
    """What :meth:`TrainingRun.run` returns: the weights checkpoint written, the last step reached,
    the training seconds (resumed runs included) and the logged history (one dict per log point)."""

    checkpoint: Path
    steps: int
    seconds: float
    history: list[dict] = field(default_factory=list)
    precision: str = "fp32"   # what the steps ran in ('bf16' only where the hardware has it)

    @property
    def final(self) -> dict:
        """The last history entry ({} when nothing was logged)."""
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
        """Move the average toward the current weights by :meth:`share` (call after each optimiser step)."""
        torch._foreach_lerp_([self.average[k] for k in self._float],
                             [self._live[k] for k in self._float], self.share())
        for k in self._other:
            self.average[k].copy_(self._live[k])
        self.updates += 1

    def state_dict(self) -> dict:
        """The decay, the update count and the averaged tensors, for a checkpoint."""
        return {"decay": self.decay, "updates": self.updates, "average": self.average}

    def load_state_dict(self, state: dict) -> None:
        """Restore the update count and the averaged tensors from :meth:`state_dict`'s output."""
        self.updates = int(state["updates"])
        for k, v in state["average"].items():
            self.average[k].copy_(v)

    @contextmanager
    def swapped_in(self, model: torch.nn.Module):
        """Context manager: ``model`` holds the averaged weights inside it, its trained ones after."""
        trained = {k: v.detach().clone() for k, v in self._live.items()}
        model.load_state_dict(self.average)
        try:
            yield
        finally:
            model.load_state_dict(trained)



class TrainingRun:
    """The loop every trainer shares: AdamW + warm-up/cosine schedule, exact resume, per-step
    generators, a smoothed loss, timing, progress, periodic evaluation and atomic checkpoints.
    Under torchrun it trains data-parallel (:mod:`dg3dlab.core.distributed`): every process takes the
    same steps; only the first one evaluates, writes checkpoints and shows progress.

    ``kind`` names the weights checkpoint (the state file is ``kind + "-train"``); ``identity``
    holds what must match to resume (configs, the VAE's sha256 …) and goes into every checkpoint
    with ``info``. ``cfg`` needs steps, lr, weight_decay, grad_clip, bf16, seed, eval_every,
    checkpoint_every, warmup and min_lr_ratio; an optional ``ema_decay`` (None: off) makes the
    weights checkpoint, and the periodic evaluation, the weights' moving average
    (:class:`WeightEMA`; the state file keeps both); optional ``adam_beta1`` / ``adam_beta2`` set
    AdamW's moment decays (:func:`adam_betas`).
    """

    def __init__(self, out: str | Path, kind: str, model: torch.nn.Module, cfg, identity: dict,
                 info: dict, device: str = "cpu"):
        self.out, self.spath = Path(out), state_path(Path(out))
        self.kind, self.model, self.cfg, self.device = kind, model, cfg, device
        self.identity, self.info = identity, info
        self.opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay,
                                     betas=adam_betas(cfg))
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
        """Atomically write the weights checkpoint (the EMA average when on) and the resumable
        state file (model, optimiser, scheduler, EMA), both recording ``step`` and the history."""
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
