"""Data-parallel training over processes or GPUs with PyTorch's DistributedDataParallel.

    torchrun --standalone --nproc_per_node 2 -m dg3dlab.cli train-vae --preset smoke --out runs/v.pt

(gloo on CPU, nccl on GPU). ``batch_size`` stays the *global* batch: each of the W processes
computes the loss of B / W rows and DDP averages the gradients, so a step sees the same B rows
as one process does.

Why the numbers are the same as one process, not just statistically alike: every random draw
of a training step (which shapes, which points, t, noise levels, ε) is made for the whole
global batch from the step's generators — on every process — and each process keeps its own
rows (:func:`local_rows`). So W processes take exactly the step one process takes, up to the
order of floating-point sums in the gradient all-reduce. Outside :func:`batch_shard` (held-out
evaluation, sampling) the helpers are the identity.
"""

from __future__ import annotations

import contextvars
import os
from contextlib import contextmanager

import numpy as np
import torch

_SHARD: contextvars.ContextVar[tuple[int, int]] = contextvars.ContextVar("dg3dlab_shard",
                                                                        default=(0, 1))


# ------------------------------------------------------------------ process group

def launched_by_torchrun() -> bool:
    """True inside a torchrun (or any env://) launch with more than one process."""
    return int(os.environ.get("WORLD_SIZE", "1")) > 1


def setup(device: str = "cpu") -> tuple[int, int]:
    """Join the process group torchrun set up (gloo on CPU, nccl on CUDA) → (rank, world size).

    Without a launcher (WORLD_SIZE unset or 1) nothing happens and (0, 1) is returned.
    """
    import torch.distributed as dist

    if not launched_by_torchrun():
        return 0, 1
    if not dist.is_initialized():
        backend = "nccl" if str(device).startswith("cuda") else "gloo"
        dist.init_process_group(backend=backend)
    if str(device).startswith("cuda"):
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    return dist.get_rank(), dist.get_world_size()


def rank_and_world() -> tuple[int, int]:
    """(rank, world size) of this process: (0, 1) when not distributed."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def is_main_process() -> bool:
    """True on rank 0 (and whenever not distributed): the process that logs and writes."""
    return rank_and_world()[0] == 0


def teardown() -> None:
    """Leave the process group. Ranks first wait for each other (at most 60 s), so none tears
    its gloo connections down while a peer still uses them — our guess at why a rank once
    aborted in CI (SIGABRT, "terminate called without an active exception"; not reproduced
    in 3 reruns)."""
    from datetime import timedelta

    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        if dist.get_world_size() > 1 and dist.get_backend() == "gloo":
            try:
                dist.monitored_barrier(timeout=timedelta(seconds=60))
            except RuntimeError:   # a peer already gone: nothing left to wait for
                pass
        dist.destroy_process_group()


# ------------------------------------------------------------------ one step's batch shard

@contextmanager
def batch_shard(rank: int, world_size: int):
    """Within this block, global-batch draws keep only this process's rows."""
    token = _SHARD.set((rank, world_size))
    try:
        yield
    finally:
        _SHARD.reset(token)


def local_rows(n_global: int) -> slice:
    """The rows of a global batch of ``n_global`` that this process computes."""
    rank, world = _SHARD.get()
    if n_global % world:
        raise ValueError(f"the global batch ({n_global}) must divide by the number of processes ({world})")
    per = n_global // world
    return slice(rank * per, (rank + 1) * per)


def global_size(n_local: int) -> int:
    """The global batch size of a local batch of ``n_local`` rows."""
    return n_local * _SHARD.get()[1]


def keep_local(batch):
    """A global batch (tensor, array, or dict of them, batch first) → this process's rows."""
    if isinstance(batch, dict):
        return {k: keep_local(v) for k, v in batch.items()}
    return batch[local_rows(len(batch))]


def randn_local(shape: tuple[int, ...], generator: torch.Generator | None = None,
                device=None, dtype=None) -> torch.Tensor:
    """``torch.randn(shape)`` for the local rows, drawn as the matching rows of the global batch's ε."""
    world = _SHARD.get()[1]
    if world == 1:
        return torch.randn(shape, generator=generator, device=device, dtype=dtype)
    full = torch.randn((shape[0] * world, *shape[1:]), generator=generator, device=device, dtype=dtype)
    return full[local_rows(len(full))]


def spawn_local(seed: int | None, n_local: int) -> list[np.random.SeedSequence]:
    """Per-item seed streams of the local rows: item i of the global batch always gets stream i."""
    streams = np.random.SeedSequence(seed).spawn(global_size(n_local))
    return streams[local_rows(len(streams))]


def mean_over_processes(values: dict[str, float]) -> dict[str, float]:
    """The mean of each logged number over all processes (the loss of the whole global batch)."""
    rank, world = rank_and_world()
    if world == 1 or not values:
        return values
    import torch.distributed as dist

    keys = sorted(values)
    t = torch.tensor([float(values[k]) for k in keys], dtype=torch.float64)
    dist.all_reduce(t)
    return {k: float(v) / world for k, v in zip(keys, t.tolist())}


@contextmanager
def main_process_first():
    """The first process runs the block before the others do (pair generation, latent caches):
    they then find its results on disk instead of all writing the same files at once."""
    import torch.distributed as dist

    rank, world = rank_and_world()
    if world > 1 and rank != 0:
        dist.barrier()
    try:
        yield
    finally:
        if world > 1 and rank == 0:
            dist.barrier()
