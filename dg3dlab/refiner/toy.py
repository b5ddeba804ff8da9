"""A 2-D toy of DetailGen3D's central idea: a flow from *coarse* samples to their *fine* partners
versus a flow from noise to fine samples — same network, same budget.

Each "shape" is a point on a bumpy closed curve (the fine sample x1); its coarse partner x0 is the
same point with the bumps smoothed away (the point on the smooth curve at the same angle, plus a
little noise). The data-dependent flow learns v(x_t, t) with x_t = (1 − t)·x0 + t·x1 from these
pairs; the noise flow learns the same from x0 ~ N(0, I) with no pairing. Paths of the first are
short and nearly straight — one or two Euler steps get close — while the second must turn noise
into the curve and needs many steps. Everything uses :mod:`dg3dlab.refiner.flow`; the two paths
are the refiner's two flow objectives (:mod:`dg3dlab.refiner.objectives`), whose
``starts_from_noise`` picks the toy's starting points too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from dg3dlab.core.hardware import torch_threads
from dg3dlab.nn.embedding import FourierEmbedding
from dg3dlab.refiner.flow import Trajectory, euler, flow_matching_loss, interpolate
from dg3dlab.refiner.objectives import OBJECTIVES

TOY_PATHS = tuple(name for name, o in OBJECTIVES.items() if o.output == "velocity")
"""The toy's paths: the refiner's flow objectives ("data": coarse → fine, "noise": noise → fine)."""


@dataclass(frozen=True)
class ToyConfig:
    """The toy's curve (bumps, bump height, radius, coarse noise) and its training (hidden width,
    steps, batch size, learning rate, seed); ``shuffle_pairs`` breaks the coarse–fine pairing."""

    bumps: int = 6            # bumps around the curve (the "detail")
    bump_height: float = 0.15
    radius: float = 1.0
    coarse_noise: float = 0.02
    hidden: int = 128
    steps: int = 1500
    batch_size: int = 256
    lr: float = 2e-3
    seed: int = 0
    shuffle_pairs: bool = False   # pair each coarse point with a random fine one (no-tm, in 2-D)


def sample_pairs(n: int, cfg: ToyConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n (coarse, fine) pairs, each (n, 2): fine on r(θ) = R + h·sin(bθ), coarse on r = R."""
    theta = rng.uniform(0, 2 * math.pi, n)
    r_fine = cfg.radius + cfg.bump_height * np.sin(cfg.bumps * theta)
    direction = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    fine = r_fine[:, None] * direction
    coarse = cfg.radius * direction + rng.normal(0, cfg.coarse_noise, (n, 2))
    return coarse.astype(np.float32), fine.astype(np.float32)


def curve_distance(points: np.ndarray, cfg: ToyConfig) -> np.ndarray:
    """(n, 2) → (n,) radial distance to the fine curve at the point's own angle (≈ the error)."""
    theta = np.arctan2(points[:, 1], points[:, 0])
    return np.abs(np.linalg.norm(points, axis=1) - cfg.radius - cfg.bump_height * np.sin(cfg.bumps * theta))


class ToyVelocity(nn.Module):
    """v(x, t): an MLP of [Fourier features of x, sin/cos features of t] (2-D in, 2-D out)."""

    def __init__(self, hidden: int = 128, frequencies: int = 4):
        super().__init__()
        self.embed = FourierEmbedding(frequencies, in_dim=2)
        self.net = nn.Sequential(nn.Linear(self.embed.out_dim + 8, hidden), nn.SiLU(),
                                 nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, hidden),
                                 nn.SiLU(), nn.Linear(hidden, 2))

    def forward(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Points x (B, 2), times t (B,) in [0, 1] → velocities (B, 2)."""
        k = torch.arange(1, 5, dtype=x.dtype, device=x.device)                  # (4,)
        tf = torch.cat([torch.sin(math.pi * k * t[:, None]), torch.cos(math.pi * k * t[:, None])], 1)
        return self.net(torch.cat([self.embed(x / 2), tf], dim=1))             # (B, 2)


@dataclass
class ToyRun:
    """A trained toy flow: its path, its network and the training loss of every step."""

    path: str                 # "data" (coarse → fine) or "noise" (noise → fine): TOY_PATHS
    model: ToyVelocity
    losses: list = field(default_factory=list)

    @property
    def starts_from_noise(self) -> bool:
        """True on the noise path (its objective starts from N(0, I)), False on the data path."""
        return OBJECTIVES[self.path].starts_from_noise

    def source(self, coarse: np.ndarray, seed: int = 0) -> torch.Tensor:
        """Where sampling starts, (B, 2): the coarse points (data path), or N(0, I) noise of the
        same shape drawn from ``seed`` (noise path)."""
        if not self.starts_from_noise:
            return torch.from_numpy(coarse)
        g = torch.Generator().manual_seed(seed)
        return torch.randn(coarse.shape, generator=g)

    def sample(self, coarse: np.ndarray, steps: int, seed: int = 0) -> Trajectory:
        """Integrate from the coarse points (data path) or from noise (noise path)."""
        self.model.eval()
        # euler (dg3dlab.refiner.flow) works on (B, M, C); the toy's points are (B, 2): add and drop a token axis
        with torch_threads(1):
            traj = euler(lambda z, t: self.model(z[:, 0], t)[:, None],
                         self.source(coarse, seed)[:, None], steps)
        return Trajectory(traj.states[:, :, 0], traj.times)


def train_toy(path: str, cfg: ToyConfig = ToyConfig(), progress: bool = False) -> ToyRun:
    """Train the toy flow of ``path`` ("data" or "noise", :data:`TOY_PATHS`); deterministic for a
    given seed."""
    if path not in TOY_PATHS:
        raise ValueError(f"path must be {' or '.join(map(repr, TOY_PATHS))}, got {path!r}")
    with torch_threads(1):   # far too small a model to split over cores (dg3dlab.core.hardware)
        return _train_toy(path, cfg, progress)


def _train_toy(path: str, cfg: ToyConfig, progress: bool) -> ToyRun:
    torch.manual_seed(cfg.seed)
    model = ToyVelocity(cfg.hidden)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    run = ToyRun(path, model)
    rng = np.random.default_rng(cfg.seed)
    g = torch.Generator().manual_seed(cfg.seed)
    steps = range(cfg.steps)
    if progress:
        from tqdm.auto import tqdm
        steps = tqdm(steps, desc=f"toy {path}", leave=False)
    for _ in steps:
        coarse, fine = sample_pairs(cfg.batch_size, cfg, rng)
        if cfg.shuffle_pairs:   # the coupling is lost, not the data: both sets stay the same
            fine = fine[rng.permutation(len(fine))]
        x0 = (torch.randn(coarse.shape, generator=g) if run.starts_from_noise
              else torch.from_numpy(coarse))
        t = torch.rand(cfg.batch_size, generator=g)
        xt, target = interpolate(x0, torch.from_numpy(fine), t)
        loss = flow_matching_loss(model(xt, t), target)
        opt.zero_grad()
        loss.backward()
        opt.step()
        run.losses.append(float(loss.detach()))
    return run
