"""Where a hot path spends its time: a classroom training step (DiT or VAE) or a grid decode.

    python scripts/profile_hot_path.py --what dit      # also: flash vs math attention
    python scripts/profile_hot_path.py --what vae      # also: flash vs math attention
    python scripts/profile_hot_path.py --what decode   # a 128³ narrow-band decode
    python scripts/profile_hot_path.py --what decode --against HEAD~1   # A/B of the local decoder

The same inputs as ``dg3dlab bench`` (training: random weights and batch, fp32; decoding: the
shipped VAE's latent of the first sample): the top operators by self CPU time, then for a step
its time with PyTorch's default SDPA backend (flash attention on CPU) against the math backend.
``--against REV`` times the narrow-band queries of a 128³ grid with this tree's local
cross-attention block and with ``dg3dlab/models/attention.py`` as it was at git revision REV,
alternating in one process (a busy machine's drift hits both alike).
"""

import argparse
import contextlib
import subprocess
import time
import types

import numpy as np
import torch
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.profiler import ProfilerActivity, profile

import dg3dlab.nn.attention as attention
import dg3dlab.vae.model as vae_module
from dg3dlab.bench.models import _decoder_and_latent, _dit_step_fn, _vae_step_fn
from dg3dlab.geometry.grid import evaluate_grid_narrow_band


def seconds_per_step(step, backend, n=10) -> float:
    with sdpa_kernel(backend) if backend else contextlib.nullcontext():
        for _ in range(2):
            step()
        t0 = time.perf_counter()
        for _ in range(n):
            step()
    return (time.perf_counter() - t0) / n


def profile_step(make, repeats: int) -> None:
    torch.set_flush_denormal(True)   # as training does
    step, _ = make(bf16=False)
    for _ in range(2):
        step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(repeats):
            step()
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))
    default, math = seconds_per_step(step, None, repeats), seconds_per_step(step, SDPBackend.MATH, repeats)
    print(f"step: default SDPA {default:.3f} s, math backend {math:.3f} s ({math / default:.2f}x)")


def narrow_band_queries(model, z, anchors, resolution: int = 128) -> np.ndarray:
    """The points a narrow-band decode of ``resolution``³ asks the decoder, its dense seed left out."""
    asked, sdf = [], model.sdf_function(z, anchors)
    evaluate_grid_narrow_band(lambda p: asked.append(np.asarray(p)) or sdf(p), resolution)
    return np.concatenate(asked[1:]).astype(np.float32)


def compare_with(rev: str, rounds: int = 6) -> None:
    source = subprocess.run(["git", "show", f"{rev}:dg3dlab/models/attention.py"],
                            capture_output=True, text=True, check=True).stdout
    old = types.ModuleType("attention_at_" + rev)
    exec(compile(source, f"attention.py@{rev}", "exec"), old.__dict__)
    model, z, anchors = _decoder_and_latent()
    xyz = narrow_band_queries(model, z, anchors)
    block = model.query_cross
    variants = {"this tree": (attention.LocalCrossAttentionBlock, attention.knn_index),
                rev: (old.LocalCrossAttentionBlock, old.knn_index)}
    seconds, values = {k: [] for k in variants}, {}
    for _ in range(rounds):
        for name, (cls, knn) in variants.items():
            block.__class__, vae_module.knn_index = cls, knn
            sdf = model.sdf_function(z, anchors)
            t0 = time.perf_counter()
            values[name] = sdf(xyz)
            seconds[name].append(time.perf_counter() - t0)
    new, ref = np.array(seconds["this tree"]), np.array(seconds[rev])
    print(f"{len(xyz):,} narrow-band queries of a 128^3 grid, {rounds} alternating rounds")
    for name, t in seconds.items():
        print(f"  {name:>10s}: {min(t):.2f}-{max(t):.2f} s (median {np.median(t):.2f})")
    print(f"  speed-up: best {ref.min() / new.min():.2f}x, median {np.median(ref) / np.median(new):.2f}x; "
          f"largest value difference {np.abs(values['this tree'] - values[rev]).max():.1e}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--what", choices=("dit", "vae", "decode"), default="dit")
    ap.add_argument("--against", default=None, metavar="REV", help="A/B the local decoder against a git revision")
    args = ap.parse_args()
    if args.against:
        compare_with(args.against)
    elif args.what == "decode":
        model, z, anchors = _decoder_and_latent()
        sdf = model.sdf_function(z, anchors)
        evaluate_grid_narrow_band(sdf, 128)                                   # warm-up
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            evaluate_grid_narrow_band(sdf, 128)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))
    else:
        profile_step(_dit_step_fn if args.what == "dit" else _vae_step_fn, 5 if args.what == "dit" else 3)


if __name__ == "__main__":
    main()
