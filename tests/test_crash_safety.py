"""kill -9 in the middle of real work, then the same command again: it resumes, and what it makes
equals an uninterrupted run; a damaged file left behind is never read as if it were whole."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from dg3dlab.core.checkpoint import load_checkpoint

CLI = [sys.executable, "-m", "dg3dlab.cli"]
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


def _alive(pid: int) -> bool:
    """Running (not gone, not a zombie waiting to be reaped)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def _kill_when(cmd, cwd, ready, timeout=240) -> list[int]:
    """Start ``cmd``; SIGKILL it as soon as ``ready()`` holds (fail if it finishes first).
    Returns the pids of the children it had then (e.g. worker processes)."""
    proc = subprocess.Popen(cmd, cwd=cwd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    t0 = time.monotonic()
    while not ready():
        if proc.poll() is not None:
            pytest.fail(f"finished before it could be killed: {proc.stderr.read().decode()[-2000:]}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            pytest.fail("never reached the point to kill it at")
        time.sleep(0.05)
    children = _children(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    return children


def _run(cmd, cwd):
    done = subprocess.run(cmd, cwd=cwd, env=ENV, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return done


def test_killed_vae_training_resumes_to_the_uninterrupted_weights(smoke_pairs, tmp_path):
    base = ["train-vae", "--preset", "smoke", "--data", str(smoke_pairs), "--quiet"]
    ckpt = tmp_path / "killed" / "vae.pt"
    state = tmp_path / "killed" / "vae.state.pt"
    # smoke: 40 steps, a checkpoint every 20 — kill once the first one is on disk
    _kill_when(CLI + base + ["--out", str(ckpt)], tmp_path, state.exists)
    assert load_checkpoint(state, "vae-train")["step"] == 20   # whole, not half-written
    _run(CLI + base + ["--out", str(ckpt), "--resume"], tmp_path)
    _run(CLI + base + ["--out", str(tmp_path / "straight" / "vae.pt")], tmp_path)
    a = load_checkpoint(ckpt, "vae")
    b = load_checkpoint(tmp_path / "straight" / "vae.pt", "vae")
    assert a["step"] == b["step"] == 40
    assert a["model_sha256"] == b["model_sha256"]


def _finished(folder: Path) -> list[Path]:
    """Pair files under their final names (an interrupted write leaves only a hidden temp file)."""
    return sorted(p for p in (folder / "pairs").glob("*.npz") if not p.name.startswith("."))


def test_killed_pair_generation_resumes_and_rebuilds_a_damaged_pair(tmp_path):
    out = tmp_path / "pairs"
    cmd = CLI + ["pairs", "--preset", "smoke", "--n", "8", "--seed", "3", "--quiet", "--out", str(out)]
    _kill_when(cmd, tmp_path, lambda: len(_finished(out)) >= 2)
    assert not (out / "manifest.json").exists()            # an unfinished folder says so
    made = _finished(out)
    made[0].write_bytes(made[0].read_bytes()[: 200])        # and one file got damaged on top
    _run(cmd, tmp_path)
    ref = tmp_path / "ref"
    _run(CLI + ["pairs", "--preset", "smoke", "--n", "8", "--seed", "3", "--quiet", "--out", str(ref)],
         tmp_path)
    assert len(_finished(out)) == 8
    for name in (p.name for p in _finished(ref)):
        with np.load(out / "pairs" / name) as a, np.load(ref / "pairs" / name) as b:
            assert a.files == b.files
            for key in a.files:
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name}:{key}")


def test_killed_ablation_resumes_and_reuses_finished_rows(tmp_path):
    out = tmp_path / "ablate"
    cmd = CLI + ["ablate", "--preset", "smoke", "--seeds", "1", "--rows", "coarse,full,no-train",
                 "--out", str(out)]
    workers = _kill_when(cmd, tmp_path, lambda: (out / "runs" / "coarse-s0" / "result.json").exists())
    # Its worker processes (2 by default) do not train on without it.
    deadline = time.monotonic() + 10
    while any(map(_alive, workers)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert workers and not any(map(_alive, workers))
    first = (out / "runs" / "coarse-s0" / "result.json").read_bytes()
    _run(cmd, tmp_path)
    assert (out / "runs" / "coarse-s0" / "result.json").read_bytes() == first   # reused, not redone
    for row in ("full", "no-train"):
        assert (out / "runs" / f"{row}-s0" / "result.json").exists()
    assert (out / "ablation.json").exists()
