"""Precision choice: bf16 autocast only where the hardware computes bf16."""

import pytest

from dg3dlab import hardware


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
    if flags:   # Linux: x86 always lists sse2, Arm asimd/fp
        assert {"sse2", "fp", "asimd"} & flags


def test_training_records_its_precision(smoke_pairs, tmp_path, monkeypatch):
    from dataclasses import replace

    from dg3dlab.train import train_vae, vae_presets

    monkeypatch.setenv("DG3DLAB_BF16", "0")
    model_cfg, train_cfg = vae_presets("smoke")
    result = train_vae(tmp_path / "v.pt", model_cfg, replace(train_cfg, steps=2, bf16=True),
                       smoke_pairs, progress=False)
    assert result.precision == "fp32" and result.history[-1]["precision"] == "fp32"
