"""Precision choice: bf16 autocast only where the hardware computes bf16."""

import ctypes
import os
import platform
import subprocess
import sys

import pytest

from dg3dlab.core import hardware


@pytest.mark.parametrize("flags, machine, native", [
    ({"avx2", "avx512f"}, "x86_64", False),            # AVX-512 without BF16: emulated
    ({"avx512f", "avx512_bf16"}, "x86_64", True),
    ({"amx_bf16", "amx_tile"}, "x86_64", True),
    ({"asimd", "bf16"}, "aarch64", True),
    ({"asimd"}, "aarch64", False),
])
def test_native_bf16_from_cpu_flags(monkeypatch, flags, machine, native):
    monkeypatch.delenv("DG3DLAB_BF16", raising=False)
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset(flags))
    monkeypatch.setattr(hardware.platform, "machine", lambda: machine)
    assert hardware.native_bf16("cpu") is native
    assert hardware.training_precision("cpu", True) == ("bf16" if native else "fp32")
    assert hardware.training_precision("cpu", False) == "fp32"


def test_environment_forces_the_choice(monkeypatch):
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset())
    monkeypatch.setenv("DG3DLAB_BF16", "1")
    assert hardware.training_precision("cpu", True) == "bf16"
    monkeypatch.setenv("DG3DLAB_BF16", "0")
    assert hardware.training_precision("cpu", True) == "fp32"


def test_this_machine_reads_its_flags():
    flags = hardware.cpu_flags()
    assert isinstance(flags, frozenset)
    machine = platform.machine().lower()
    if platform.system() == "Linux" and machine in ("x86_64", "amd64"):
        assert "sse2" in flags                 # every x86-64 CPU has it
    elif platform.system() == "Linux" and machine in ("aarch64", "arm64"):
        assert {"fp", "asimd"} & flags


def test_training_records_its_precision(smoke_pairs, tmp_path, monkeypatch):
    from dataclasses import replace

    from dg3dlab.vae.train import train_vae
    from dg3dlab.vae.config import vae_presets

    monkeypatch.setenv("DG3DLAB_BF16", "0")
    model_cfg, train_cfg = vae_presets("smoke")
    result = train_vae(tmp_path / "v.pt", model_cfg, replace(train_cfg, steps=2, bf16=True),
                       smoke_pairs, progress=False)
    assert result.precision == "fp32" and result.history[-1]["precision"] == "fp32"


# --- retain_freed_memory: glibc keeps freed blocks for reuse --------------------------------
_GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"

# In a fresh interpreter (no torch: nothing has moved glibc's dynamic threshold yet), allocate
# and free a 16 MiB block the size of a few decoder activations; report where it lived.
_BLOCK_FATE = """
import ctypes
from dg3dlab.core.hardware import retain_freed_memory
class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in ("arena", "ordblks", "smblks", "hblks",
                "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL(None)
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
libc.mallinfo2.restype = MallInfo2
applied = retain_freed_memory()
size = 16 << 20
block = libc.malloc(size)
ctypes.memset(block, 1, size)                      # touch it: the pages exist now
mapped = libc.mallinfo2().hblkhd >= size           # a block of its own, mmap'ed
libc.free(block)
kept = libc.mallinfo2().fordblks >= size           # still the heap's, free for the next one
print(applied, mapped, kept)
"""


def _fresh(code: str, **env: str) -> list[str]:
    clean = {k: v for k, v in os.environ.items()
             if k not in ("DG3DLAB_MALLOC", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")}
    done = subprocess.run([sys.executable, "-c", code], env={**clean, **env}, check=True,
                          capture_output=True, text=True)
    return done.stdout.split()


@pytest.mark.skipif(not (_GLIBC and hasattr(ctypes.CDLL(None), "mallinfo2")),
                    reason="mallopt is glibc's, mallinfo2 glibc >= 2.33's")
def test_a_freed_large_block_stays_with_the_process_for_reuse():
    # glibc's defaults: a 16 MiB block is mmap'ed on its own and handed back to the kernel when
    # freed, so the next one is zero-filled afresh by page faults
    assert _fresh(_BLOCK_FATE, DG3DLAB_MALLOC="default") == ["False", "True", "False"]
    # retained: it comes from the heap and stays there, free, after the free
    assert _fresh(_BLOCK_FATE) == ["True", "False", "True"]


@pytest.mark.skipif(not _GLIBC, reason="mallopt is glibc's")
def test_a_users_own_malloc_settings_are_left_alone():
    code = "from dg3dlab.core.hardware import retain_freed_memory; print(retain_freed_memory())"
    assert _fresh(code, MALLOC_TRIM_THRESHOLD_="1048576") == ["False"]
    assert _fresh(code) == ["True"]


def test_retain_freed_memory_is_a_no_op_off_glibc(monkeypatch):
    hardware.retain_freed_memory.cache_clear()
    monkeypatch.setattr(hardware.platform, "system", lambda: "Darwin")
    try:
        assert hardware.retain_freed_memory() is False
    finally:
        hardware.retain_freed_memory.cache_clear()
