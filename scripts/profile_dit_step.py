"""Where a classroom DiT training step spends its time, and flash vs math attention.

    python scripts/profile_dit_step.py

The same step as ``dg3dlab bench`` (random weights and batch, fp32): the top operators of five
profiled steps by self CPU time, then the step time with PyTorch's default SDPA backend (flash
attention on CPU) against the math backend.
"""

import contextlib
import time

import torch
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.profiler import ProfilerActivity, profile

from dg3dlab.bench_models import _dit_step_fn


def seconds_per_step(step, backend, n=10) -> float:
    with sdpa_kernel(backend) if backend else contextlib.nullcontext():
        for _ in range(2):
            step()
        t0 = time.perf_counter()
        for _ in range(n):
            step()
    return (time.perf_counter() - t0) / n


def main() -> None:
    torch.set_flush_denormal(True)   # as training does
    step, _ = _dit_step_fn(bf16=False)
    for _ in range(3):
        step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(5):
            step()
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))
    default, math = seconds_per_step(step, None), seconds_per_step(step, SDPBackend.MATH)
    print(f"step: default SDPA {default:.3f} s, math backend {math:.3f} s ({math / default:.2f}x)")


if __name__ == "__main__":
    main()
