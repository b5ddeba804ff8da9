"""What the machine can compute fast: native bfloat16, and the precision training should use.

bfloat16 autocast pays only where the hardware multiplies bf16 natively — NVIDIA GPUs from
Ampere on, x86 CPUs with AVX512-BF16 or AMX, Arm CPUs with the BF16 extension. Elsewhere
PyTorch emulates it: on a 2-core AVX-512 Xeon without AVX512-BF16 the classroom VAE step took
2.9 s in bf16 against 1.4 s in fp32 (on one with AMX: 0.46 s against 0.67 s). So ``bf16=True``
in a training config means "bf16 where it is native"; ``DG3DLAB_BF16=1`` / ``=0`` forces it.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import os
import platform
from pathlib import Path

_X86_BF16_FLAGS = ("avx512_bf16", "amx_bf16")


@functools.lru_cache(maxsize=None)
def cpuinfo_field(*keys: str) -> str | None:
    """The first of ``keys`` in /proc/cpuinfo, e.g. 'flags' (None where there is none, e.g. macOS)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in keys:
            return value.strip()
    return None


def cpu_flags() -> frozenset[str]:
    """The CPU feature flags (x86 'flags', Arm 'Features'); empty where unknown."""
    return frozenset((cpuinfo_field("flags", "Features") or "").split())


def cpu_model() -> str:
    """The CPU's model name (Linux /proc/cpuinfo; else what ``platform`` knows)."""
    return " ".join((cpuinfo_field("model name") or "").split()) or platform.processor() or "unknown CPU"


def native_bf16(device: str = "cpu") -> bool:
    """True when ``device`` computes bfloat16 in hardware (``DG3DLAB_BF16`` overrides)."""
    forced = os.environ.get("DG3DLAB_BF16")
    if forced in ("0", "1"):
        return forced == "1"
    if str(device).startswith("cuda"):
        import torch

        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    flags = cpu_flags()
    if platform.machine().lower() in ("arm64", "aarch64"):
        return "bf16" in flags
    return any(f in flags for f in _X86_BF16_FLAGS)


def check_device(name: str) -> str:
    """``name`` when torch can compute there (cpu, cuda, cuda:N); else a one-line
    :class:`~dg3dlab.core.errors.UsageError` — a typo, or CUDA asked of a machine without it — raised
    before any work starts (without it, loading a checkpoint onto a missing GPU read as a
    damaged file)."""
    from dg3dlab.core.errors import UsageError

    if name == "cpu":
        return name
    import torch

    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise UsageError(f"unknown device {name!r}: use cpu, cuda or cuda:N") from None
    if device.type not in ("cpu", "cuda"):
        raise UsageError(f"device {name!r}: dg3dlab runs on cpu or cuda")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            why = "this torch is built without CUDA" if torch.version.cuda is None else "no GPU is visible"
            raise UsageError(f"device {name!r}: CUDA is not available here ({why}); use --device cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise UsageError(f"device {name!r}: only {torch.cuda.device_count()} GPU(s) visible")
    return name


def training_precision(device: str, want_bf16: bool) -> str:
    """'bf16' when asked for and native on ``device``, else 'fp32'."""
    return "bf16" if want_bf16 and native_bf16(device) else "fp32"


@contextlib.contextmanager
def torch_threads(n: int):
    """Run the block with ``n`` intra-op threads (then restore): tiny models lose to threading.

    A 2-D toy flow step (128-wide MLP, batch 256) took 15 ms with 2 threads and 5.8 ms with one on
    a 2-core machine: splitting a 256 × 128 matmul costs more in synchronisation than it saves.
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(max(1, int(n)))
    try:
        yield
    finally:
        torch.set_num_threads(before)


# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_BYTES = 32 << 20    # glibc's largest: blocks below it come from the heap
_TRIM_THRESHOLD_BYTES = 256 << 20   # free memory kept at the heap's top before trimming


@functools.lru_cache(maxsize=None)
def retain_freed_memory() -> bool:
    """Let this process reuse the memory it frees instead of handing it back to the OS at once
    (glibc only); True when applied. Process-wide, so only entry points call it: the ``dg3dlab``
    command does, for every sub-command (grid decoding and training gain most).

    Why: a decoder chunk allocates tens of MB — a (4096, 512) MLP activation is 8 MB, the
    k-nearest-token index of a 64³ grid 34 MB — and frees them at once. Under glibc's
    defaults blocks that large go back to the kernel (``mmap`` above a threshold, heap
    trimming above another), and the next chunk's fresh pages are zero-filled again by page
    faults (``tests/test_hardware.py``: a freed 16 MiB block goes back to the kernel under the
    defaults and stays in the heap when retained). What that costs in time depends on the
    pattern of sizes — glibc raises its threshold after each large free — so ``dg3dlab
    bench`` times each side in fresh processes (the "… freed memory kept (fresh process)"
    rows; the README's performance section has the figures).
    The cost: up to 256 MiB freed memory stays with the process. Process-wide and lasting (it
    cannot be undone cleanly, and nothing needs it undone); ``DG3DLAB_MALLOC=default`` — or
    setting glibc's own ``MALLOC_MMAP_THRESHOLD_`` / ``MALLOC_TRIM_THRESHOLD_`` — leaves malloc
    alone.
    """
    if os.environ.get("DG3DLAB_MALLOC") == "default" or any(
            k in os.environ for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")):
        return False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt   # the process's own C library
    except (OSError, AttributeError):
        return False
    return (mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_BYTES) == 1
            and mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_BYTES) == 1)
