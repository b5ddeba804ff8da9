"""Training the refiner on latent pairs (:func:`train_flow`): its objective's loss on (z0, z1)
pairs (:func:`flow_loss`: the rectified-flow loss with noise augmentation and condition dropout,
or a diffusion objective's ε- or v-prediction loss; :mod:`dg3dlab.refiner.objectives`), the
unit-scale latent and anchor scales (:func:`set_scales`), the latent-space held-out numbers of each
periodic evaluation (:func:`latent_eval`), on the shared loop of :mod:`dg3dlab.core.training`.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from dg3dlab.core.checkpoint import weights_digest
from dg3dlab.core.errors import CheckpointError
from dg3dlab.core.distributed import is_main_process, keep_local, main_process_first
from dg3dlab.core.training import TrainingRun, TrainResult
from dg3dlab.refiner.config import DiTConfig, FlowTrainConfig
from dg3dlab.refiner.latents import LatentPairs, encode_pairs
from dg3dlab.refiner.model import Refiner, build_refiner, build_refiner_from_checkpoint
from dg3dlab.refiner.sampling import sample_latents
from dg3dlab.vae.model import VecSetVAE


def _batch(lp: LatentPairs, idx: np.ndarray, model: Refiner, device) -> dict[str, torch.Tensor]:
    """Rows ``idx`` as flow states: z0 (coarse, anchor offset 0), z1 (fine, offset fine − coarse
    query point), the prompts and the coarse anchors."""
    def tensor(a):
        return torch.from_numpy(a[idx]).to(device)

    anchors = tensor(lp.coarse_queries)                                          # (B, M, 3)
    with torch.no_grad():
        return {"z0": model.to_state(tensor(lp.z0)),
                "z1": model.to_state(tensor(lp.z1), tensor(lp.fine_queries) - anchors),
                "images": tensor(lp.images), "anchors": anchors}


def flow_loss(model: Refiner, batch: dict[str, torch.Tensor], cfg: FlowTrainConfig,
              rng: np.random.Generator, gen: torch.Generator) -> torch.Tensor:
    """One training loss of ``model``'s objective (:meth:`Objective.loss`): the rectified-flow
    loss of the flows, the ε- or v-prediction loss of a diffusion path; every draw from ``rng``/``gen``."""
    return model.objective.loss(model, batch, cfg, rng, gen)


@torch.no_grad()
def latent_eval(model: Refiner, lp: LatentPairs, cfg: FlowTrainConfig, device) -> dict:
    """Cheap held-out numbers in latent space: mean ‖z − z1‖² of the refined vs the coarse latent
    (scaled token channels); with anchor transport also the mean anchor error (unit box)."""
    model.eval()
    n = min(cfg.eval_shapes, len(lp))
    batch = _batch(lp, np.arange(n), model, device)
    traj = sample_latents(model, batch["z0"], batch["images"], cfg.eval_sampler_steps,
                          seed=cfg.seed, anchors=batch["anchors"])
    c = model.latent_channels
    refined = float((traj.final - batch["z1"])[..., :c].pow(2).mean())
    coarse = float((batch["z0"] - batch["z1"])[..., :c].pow(2).mean())
    out = {"latent_mse_refined": refined, "latent_mse_coarse": coarse,
           "latent_mse_ratio": refined / max(coarse, 1e-12), "straightness": traj.straightness()}
    if model.transport_anchors:
        fine_anchors = model.from_state(batch["z1"], batch["anchors"])[1]
        moved = model.from_state(traj.final, batch["anchors"])[1]
        out["anchor_error"] = float((moved - fine_anchors).norm(dim=-1).mean())
        out["anchor_error_coarse"] = float((batch["anchors"] - fine_anchors).norm(dim=-1).mean())
    model.train()
    return out


def set_scales(model: Refiner, train_lp: LatentPairs) -> None:
    """Latent scale = 1 / std of the training z1; anchor scale = 1 / std of the training anchor
    offsets (fine − coarse query point), so every state channel has unit scale."""
    model.latent_scale.fill_(1.0 / max(float(train_lp.z1.std()), 1e-6))
    if model.transport_anchors:
        offsets = train_lp.fine_queries - train_lp.coarse_queries
        model.anchor_scale.fill_(1.0 / max(float(offsets.std()), 1e-6))


#: the FlowTrainConfig fields a warm start must share with its start checkpoint: what the network
#: reads and what it predicts (the optimisation fields may differ)
ARCHITECTURE_FIELDS = ("path", "image", "image_size", "pixel_aligned", "transport_anchors",
                       "anchor_features", "anchor_frequencies")


def warm_start(model: Refiner, init: str | Path, cfg: FlowTrainConfig, device) -> dict:
    """Load the weights of refiner checkpoint ``init`` into ``model`` (whatever VAE it was trained
    on); a :class:`CheckpointError` when its architecture or objective differs from ``cfg``'s."""
    start, payload = build_refiner_from_checkpoint(init, device=device)
    # the start's config as its loader reads it: fields newer than the checkpoint take their defaults
    start_cfg = FlowTrainConfig(**payload["train_config"])
    same = (start.dit.config == model.dit.config
            and all(getattr(start_cfg, k) == getattr(cfg, k) for k in ARCHITECTURE_FIELDS))
    if not same:
        raise CheckpointError(f"{init}: its architecture or objective differs from this run's; "
                              "--init needs the same preset and variant")
    model.load_state_dict(start.state_dict())
    model.train()
    return {"path": str(init), "model_sha256": weights_digest(start), "steps": payload.get("step"),
            "vae_sha256": payload["vae_sha256"]}


def train_flow(out: str | Path, vae: VecSetVAE, data_root: str | Path, cfg: FlowTrainConfig,
               dit_preset: str | DiTConfig = "classroom", variant: str = "full",
               resume: bool = False, device: str = "cpu", progress: bool = True,
               stop_after: int | None = None, extra_eval=None,
               init: str | Path | None = None) -> TrainResult:
    """Train the flow of ``variant`` on latent pairs of ``data_root`` encoded by ``vae``.

    Checkpoints (weights + configs + latent scale + VAE sha256) go to ``out``; the resumable
    state (optimiser, scheduler, step, history) beside it. Every random choice of step k comes
    from generators seeded by (seed, k), so ``resume`` reproduces an uninterrupted run.
    ``extra_eval(model)`` → dict adds numbers to every periodic evaluation (the ablation's
    Chamfer curve). ``init`` warm-starts from the weights of a refiner checkpoint with the same
    configs (fine-tuning on another VAE's latents: fresh optimiser and schedule, the latent and
    anchor scales measured anew on this VAE's latents); its weights' digest joins the run's
    identity, so a resume from another start point is refused.
    """
    vae = vae.to(device).eval()
    vae_id = weights_digest(vae)
    with main_process_first():   # under torchrun: one process fills the latent cache
        train_lp = encode_pairs(vae, data_root, "train", cfg.strategy, seed=cfg.match_seed,
                                progress=progress and is_main_process())
        held_lp = encode_pairs(vae, data_root, "heldout", cfg.strategy, seed=cfg.match_seed,
                               max_pairs=cfg.eval_shapes, progress=progress and is_main_process())
    torch.manual_seed(cfg.seed)
    model = build_refiner(dit_preset, cfg, vae.config.latent_channels, vae.config.n_tokens).to(device)
    init_info = None
    if init is not None:
        init_info = warm_start(model, init, cfg, device)
    set_scales(model, train_lp)
    run = TrainingRun(out, "flow", model, cfg,
                      identity={"train_config": asdict(cfg), "dit_config": asdict(model.dit.config),
                                "vae_sha256": vae_id, "init": init_info},
                      info={"variant": variant, "vae_config": asdict(vae.config),
                            "data": {"root": str(data_root), "n_train": len(train_lp),
                                     "latents": train_lp.summary()}},
                      device=device)
    if resume:
        run.resume()
    def step_loss(rng, gen):
        rows = keep_local(rng.integers(0, len(train_lp), cfg.batch_size))
        batch = _batch(train_lp, rows, model, device)
        loss = flow_loss(model, batch, cfg, rng, gen)
        return loss, float(loss.detach()), {}

    def evaluate():
        return {**latent_eval(model, held_lp, cfg, device), **(extra_eval(model) if extra_eval else {})}

    return run.run(step_loss, evaluate, "train_loss", progress, stop_after,
                   desc=f"train-flow {variant}")
