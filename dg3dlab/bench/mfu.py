"""Model-FLOPs utilisation measured under the conditions of the workload it describes.

MFU = FLOPs of one call of a workload / its median seconds / the median matmul rate, where the
matmul rate is timed *interleaved* with the workload: peak, workload, peak, workload, … for
:data:`ROUNDS` rounds (:func:`interleaved_mfu`). A peak timed once, at another moment, divides a
workload that ran on a machine of another speed (other jobs, clocks, a shared host): such ratios
came out above 1 and, under load, far too low. Each round's peak is the best of a few short
matmuls and its workload time a single call, so any bias left makes the MFU lower, not higher.

A ratio that still comes out above 1 (or not positive) is a measurement error, not a figure: the
record holds ``None`` with the reason beside it (:data:`MFU_ERROR`), and whoever reports it says
"measurement error" (:func:`mfu_text`).
"""

from __future__ import annotations

import math
import statistics
import time
from typing import Callable

import torch

from dg3dlab.bench.common import best_of

ROUNDS = 5
MFU_ERROR = "above 1: the peak was not measured under the same conditions"
MFU_NOT_POSITIVE = "not positive: no FLOPs counted or no time measured"


def time_call(fn: Callable[[], object]) -> float:
    """Wall seconds of one call of ``fn``."""
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def peak_sampler(dtype: torch.dtype, n: int = 1024, repeat: int = 3) -> Callable[[], float]:
    """A function that measures the matmul rate now: the best FLOP/s of ``repeat`` n × n @ n × n
    matmuls in ``dtype`` (2 n³ FLOPs each). The matrices are made, and packed by a first matmul,
    once, so that every call times only the arithmetic."""
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    torch.mm(a, b)                                                     # warm-up (packing, AMX init)

    def sample() -> float:
        return 2 * n ** 3 / best_of(lambda: torch.mm(a, b), repeat)

    return sample


def mfu_value(flops: float, seconds: float, peak_flops: float) -> tuple[float | None, str | None]:
    """``(flops / seconds / peak_flops, None)`` when that lies in (0, 1]; else ``(None, why)``:
    :data:`MFU_ERROR` above 1, :data:`MFU_NOT_POSITIVE` for a ratio that is not a positive number."""
    if not (seconds > 0 and peak_flops > 0):
        return None, MFU_NOT_POSITIVE
    mfu = flops / seconds / peak_flops
    if not math.isfinite(mfu) or mfu <= 0:
        return None, MFU_NOT_POSITIVE
    if mfu > 1:
        return None, MFU_ERROR
    return mfu, None


def interleaved_mfu(workload: Callable[[], object], flops: float, dtype: torch.dtype = torch.float32,
                    n: int = 1024, rounds: int = ROUNDS, repeat: int = 3) -> dict:
    """The MFU of ``workload`` (``flops`` per call): ``rounds`` times a peak sample
    (:func:`peak_sampler` in ``dtype``, best of ``repeat`` n × n matmuls) then one timed call of the
    workload, the median of each, and their ratio (:func:`mfu_value`). Warm the workload up first.

    Returns the JSON-ready record: ``mfu`` (``None`` with ``mfu_error`` beside it when the ratio is
    no MFU), ``rounds``, ``seconds_median``, ``peak_flops_median``, ``best_seconds`` (the fastest
    call, for the throughput rows), ``flops``, every round's ``seconds`` and ``peak_flops``, and the
    matmul's ``peak_dtype`` and ``peak_n``."""
    if rounds < 1:
        raise ValueError(f"rounds must be at least 1, got {rounds}")
    peak = peak_sampler(dtype, n, repeat)
    peaks, seconds = [], []
    for _ in range(rounds):
        peaks.append(peak())
        seconds.append(time_call(workload))
    seconds_median, peak_median = statistics.median(seconds), statistics.median(peaks)
    mfu, error = mfu_value(flops, seconds_median, peak_median)
    record = {"mfu": mfu, "rounds": rounds, "seconds_median": seconds_median,
              "peak_flops_median": peak_median, "best_seconds": min(seconds), "flops": flops,
              "seconds": seconds, "peak_flops": peaks,
              "peak_dtype": str(dtype).removeprefix("torch."), "peak_n": n}
    if error:
        record["mfu_error"] = error
    return record


def mfu_text(mfu: float | None, digits: int = 3) -> str:
    """An MFU for a summary: the number, or "measurement error" where there is none."""
    return "measurement error" if mfu is None else f"{mfu:.{digits}f}"
