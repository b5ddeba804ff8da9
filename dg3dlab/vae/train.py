"""Training the VAE (paper §3.1, :func:`train_vae`): truncated-SDF L1 on uniform + near-surface
samples of fine *and* coarse shapes, plus a small KL term, on the shared loop of
:mod:`dg3dlab.core.training`. Every random choice of step k (which shapes, which points, which SDF
queries, which FPS start, the reparameterisation noise) is drawn from generators seeded by
(seed, k) — so a resumed run reproduces an uninterrupted one exactly.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from dg3dlab.core.checkpoint import load_checkpoint, load_state_strict, weights_digest
from dg3dlab.core.distributed import is_main_process, keep_local, randn_local
from dg3dlab.core.errors import CheckpointError, DataError
from dg3dlab.core.training import TrainingRun, TrainResult
from dg3dlab.data.pairs import PairDataset, near_sample_blocks
from dg3dlab.vae.config import VAEConfig, VAETrainConfig
from dg3dlab.vae.model import VecSetVAE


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
