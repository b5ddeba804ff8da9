"""Data-parallel training: 2 CPU processes under torchrun (gloo) take the same steps as one."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from dg3dlab.core.checkpoint import load_checkpoint
from dg3dlab.core.distributed import batch_shard, global_size, keep_local, randn_local, spawn_local


def test_shards_of_a_global_draw_are_its_rows():
    def draw(rank, world):
        gen = torch.Generator().manual_seed(3)
        with batch_shard(rank, world):
            return randn_local((2, 5), generator=gen), global_size(2)

    (a, n), (b, _) = draw(0, 2), draw(1, 2)
    whole = torch.randn((4, 5), generator=torch.Generator().manual_seed(3))
    assert n == 4
    torch.testing.assert_close(torch.cat([a, b]), whole, rtol=0, atol=0)
    with batch_shard(1, 2):
        assert keep_local(np.arange(6)).tolist() == [3, 4, 5]
        assert keep_local({"x": torch.arange(4)})["x"].tolist() == [2, 3]
        keys = [s.spawn_key for s in spawn_local(7, 2)]
        with pytest.raises(ValueError, match="divide"):
            keep_local(np.arange(5))
    ref = np.random.SeedSequence(7).spawn(4)[2:]
    assert [s.spawn_key for s in spawn_local(7, 4)[2:]] == [s.spawn_key for s in ref]
    assert keys == [(2,), (3,)]
    # outside a shard everything is the identity
    assert keep_local(np.arange(5)).tolist() == [0, 1, 2, 3, 4]


def _run(cmd, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONHASHSEED": "0"}
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def _torchrun(args, tmp_path, n=2):
    return _run([sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={n}",
                 "-m", "dg3dlab.cli", *args], tmp_path)


def _single(args, tmp_path):
    torch_threads = ["-c", "import torch, sys; torch.set_num_threads(1); from dg3dlab.cli import main; "
                     "sys.exit(main(sys.argv[1:]))"]
    return _run([sys.executable, *torch_threads, *args], tmp_path)


def _assert_same_weights(a, b, kind, atol):
    wa, wb = load_checkpoint(a, kind)["model"], load_checkpoint(b, kind)["model"]
    assert wa.keys() == wb.keys()
    worst = max(float((wa[k].float() - wb[k].float()).abs().max()) for k in wa)
    assert worst <= atol, f"largest weight difference {worst:g}"
    return worst


def _changed(path, kind, reference_state):
    w = load_checkpoint(path, kind)["model"]
    return max(float((w[k].float() - reference_state[k].float()).abs().max()) for k in w)


def test_vae_trains_the_same_on_two_processes_as_on_one(smoke_pairs, tmp_path):
    args = ["train-vae", "--preset", "smoke", "--steps", "6", "--data", str(smoke_pairs), "--quiet"]
    _single(args + ["--out", "one/vae.pt"], tmp_path)
    _torchrun(args + ["--out", "two/vae.pt"], tmp_path)
    # Two processes sum the gradients in another order than one: after 6 Adam steps the weights
    # were ≤ 1e-5 apart on an AVX-512 Xeon and 1.06e-5 on an AVX2 EPYC (other kernels).
    _assert_same_weights(tmp_path / "one/vae.pt", tmp_path / "two/vae.pt", "vae", atol=3e-5)
    manifest = (tmp_path / "two/vae.manifest.json").read_text()
    assert '"processes": 2' in manifest
    # and the test can fail: one step fewer moves the weights by ~1e-3 (measured), 30× that
    _single(args[:4] + ["5"] + args[5:] + ["--out", "five/vae.pt"], tmp_path)
    ref = load_checkpoint(tmp_path / "two/vae.pt", "vae")["model"]
    assert _changed(tmp_path / "five/vae.pt", "vae", ref) > 1e-4


def test_flow_trains_the_same_on_two_processes_as_on_one(smoke_pairs, smoke_vae, tmp_path):
    _, vae_ckpt = smoke_vae
    args = ["train-flow", "--preset", "smoke", "--variant", "full", "--steps", "4", "--vae",
            str(vae_ckpt), "--data", str(smoke_pairs), "--quiet"]
    _single(args + ["--out", "one/flow.pt"], tmp_path)
    _torchrun(args + ["--out", "two/flow.pt"], tmp_path)
    _assert_same_weights(tmp_path / "one/flow.pt", tmp_path / "two/flow.pt", "flow", atol=1e-5)
    ref = load_checkpoint(tmp_path / "two/flow.pt", "flow")["model"]
    _single(args[:5] + ["--steps", "3"] + args[7:] + ["--out", "three/flow.pt"], tmp_path)
    assert _changed(tmp_path / "three/flow.pt", "flow", ref) > 1e-5
