"""Model-level benchmarks: matmul peak, training-step MFU, refine latency, decoding, scaling.

Every number comes with a baseline measured in the same run (fp32 for bf16 paths, the dense
decode for the narrow-band one) and, for training and the dense decode, with the machine's own
arithmetic limit: MFU = (FLOPs of one call, counted by ``torch.utils.flop_counter``) / median
seconds / median matmul rate of the same dtype, the matmul timed interleaved with the workload
(:func:`dg3dlab.bench.mfu.interleaved_mfu`; above 1 it is a measurement error, stored as ``None``).
Emulated bf16 gets no MFU: its matmul rate is a software path, not the machine's limit. Models
are the classroom presets, randomly initialised (speed does not depend on the weights), except
refine, which uses the shipped checkpoints when they exist.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time

import numpy as np
import torch

from dg3dlab.bench.common import BenchRow, best_of
from dg3dlab.bench.mfu import MFU_NOT_POSITIVE, ROUNDS, interleaved_mfu


def matmul_peak(dtype: torch.dtype, n: int = 2048, repeat: int = 5) -> float:
    """Best measured FLOP/s of an n × n @ n × n matmul in ``dtype`` (2 n³ FLOPs)."""
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    torch.mm(a, b)                                                     # warm-up (packing, AMX init)
    return 2 * n ** 3 / best_of(lambda: torch.mm(a, b), repeat)


def count_flops(fn) -> int:
    """FLOPs of ``fn()`` (matmuls, convolutions, attention) as counted by torch's FlopCounterMode."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def training_step(loss_fn, opt, bf16: bool):
    """(step, fwd_bwd) for timing: ``fwd_bwd()`` runs ``loss_fn()`` (under bf16 autocast if asked)
    and its backward pass; ``step()`` is a whole optimiser step around it."""
    def fwd_bwd():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = loss_fn()
        loss.backward()

    def step():
        opt.zero_grad(set_to_none=True)
        fwd_bwd()
        opt.step()

    return step, fwd_bwd


def _vae_step_fn(bf16: bool, train_overrides: dict | None = None, **model_overrides):
    """A classroom VAE training step on a random batch (``model_overrides``: VAEConfig fields;
    ``train_overrides``: VAETrainConfig fields, e.g. ``batch_size`` or ``n_sdf_queries``)."""
    from dataclasses import replace

    from dg3dlab.vae.config import VAE_PRESETS, VAE_TRAIN_PRESETS
    from dg3dlab.vae.model import VecSetVAE
    from dg3dlab.vae.train import vae_loss

    torch.manual_seed(0)
    cfg = replace(VAE_PRESETS["classroom"], **model_overrides)
    tc = replace(VAE_TRAIN_PRESETS["classroom"], **(train_overrides or {}))
    model = VecSetVAE(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    g = torch.Generator().manual_seed(0)
    b, n, q = tc.batch_size, cfg.n_points, tc.n_sdf_queries
    pts = torch.rand(b, n, 3, generator=g) - 0.5
    batch = {"points": pts, "normals": torch.nn.functional.normalize(pts, dim=-1),
             "queries": torch.rand(b, q, 3, generator=g) - 0.5, "sdf": torch.rand(b, q, generator=g) * 0.1}

    return training_step(lambda: vae_loss(model, batch, tc, g, query_seed=0)[0], opt, bf16)


def _dit_step_fn(bf16: bool):
    from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS
    from dg3dlab.refiner.model import build_refiner
    from dg3dlab.refiner.train import flow_loss
    from dg3dlab.vae.config import VAE_PRESETS

    torch.manual_seed(0)
    cfg = FLOW_TRAIN_PRESETS["classroom"]
    vae_cfg = VAE_PRESETS["classroom"]
    model = build_refiner("classroom", cfg, vae_cfg.latent_channels, vae_cfg.n_tokens)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    g = torch.Generator().manual_seed(0)
    shape = (cfg.batch_size, vae_cfg.n_tokens, model.state_channels)   # the flow state
    batch = {"z0": torch.randn(shape, generator=g), "z1": torch.randn(shape, generator=g),
             "images": torch.randint(0, 255, (cfg.batch_size, cfg.image_size, cfg.image_size, 3),
                                     generator=g, dtype=torch.uint8),
             "anchors": torch.rand(shape[:2] + (3,), generator=g) - 0.5}
    rng = np.random.default_rng(0)

    return training_step(lambda: flow_loss(model, batch, cfg, rng, g), opt, bf16)


EMULATED_BF16_NOTE = ("emulated bf16: no MFU (its matmul rate is a software path, not the "
                      "machine's arithmetic limit)")


def bench_training(quick: bool, peak_n: int = 1024, rounds: int = ROUNDS) -> tuple[list[BenchRow], dict]:
    """Classroom VAE and DiT steps (batch 8, bf16 autocast as trained) vs fp32, and the MFU of each
    precision the machine computes natively, its step timed ``rounds`` times interleaved with an
    n × n matmul peak of its dtype (``peak_n``; :func:`~dg3dlab.bench.mfu.interleaved_mfu`).
    Emulated bf16 is timed (not in ``quick``) but gets no MFU: its row says "(emulated)"."""
    from dg3dlab.core.hardware import native_bf16, training_precision

    torch.set_flush_denormal(True)   # as TrainingRun does (denormals made DiT steps 4× slower)
    rows, mfu = [], {}
    emulated = not native_bf16("cpu")   # an emulated bf16 step took 13× an fp32 one: time one;
    # --quick skips it there (18 of its 50 s on an AVX2 EPYC); training does not use it anyway
    time_bf16 = not (quick and emulated)
    used = training_precision("cpu", True)
    for name, make in (("VAE", _vae_step_fn), ("DiT", _dit_step_fn)):
        step32, fb32 = make(False)
        flops = count_flops(fb32)
        t16, rec16 = None, None
        if time_bf16:
            step16, _ = make(True)
            if emulated:
                t16 = best_of(step16, 1)
            else:
                step16()                                              # warm-up
                rec16 = interleaved_mfu(step16, flops, torch.bfloat16, peak_n, rounds)
                t16 = rec16["best_seconds"]
        step32()                                                      # warm-up
        rec32 = interleaved_mfu(step32, flops, torch.float32, peak_n, rounds)
        t32 = rec32["best_seconds"]
        if t16 is not None:
            rows.append(BenchRow(f"{name} classroom train step, bf16 autocast"
                                 + (" (emulated)" if emulated else ""), t16, "fp32", t32, 1))
        d = {"flops_per_step": flops, "bf16_seconds": t16, "fp32_seconds": t32,
             "fp32_seconds_median": rec32["seconds_median"], "mfu_fp32": rec32["mfu"],
             "mfu_bf16": None if rec16 is None else rec16["mfu"], "precision_used": used,
             "mfu_rounds": rounds, "interleaved": {"fp32": rec32, "bf16": rec16}}
        if "mfu_error" in rec32:
            d["mfu_fp32_error"] = rec32["mfu_error"]
        if rec16 is not None and "mfu_error" in rec16:
            d["mfu_bf16_error"] = rec16["mfu_error"]
        elif rec16 is None:
            d["mfu_bf16_note"] = EMULATED_BF16_NOTE if t16 is not None else "bf16 not timed (emulated, quick)"
        d["mfu_used"] = d[f"mfu_{used}"]
        if d["mfu_used"] is None:
            d["mfu_used_error"] = d.get(f"mfu_{used}_error", MFU_NOT_POSITIVE)
        mfu[name] = d
    # The MFU that counts is the one of the precision training really uses on this machine; a
    # model whose MFU is a measurement error does not count, and with none left there is none.
    valid = [v["mfu_used"] for v in mfu.values() if v["mfu_used"] is not None]
    out = {"per_model": mfu, "best": max(valid) if valid else None, "rounds": rounds}
    if not valid:
        out["best_error"] = next(v["mfu_used_error"] for v in mfu.values())
    return rows, out


def _decoder_and_latent():
    """(VAE, z, anchors): the shipped VAE with the first sample's fine surface encoded — a real
    field, so the narrow band has a real surface to follow — or a random classroom VAE."""
    from dg3dlab.data.samples import default_vae_checkpoint, list_samples
    from dg3dlab.geometry.io import load_mesh, normalize_mesh
    from dg3dlab.geometry.sampling import sample_surface
    from dg3dlab.vae.autoencoding import encode_surface
    from dg3dlab.vae.config import VAE_PRESETS
    from dg3dlab.vae.model import VecSetVAE
    from dg3dlab.vae.train import build_vae_from_checkpoint

    torch.manual_seed(0)
    samples = list_samples()
    if default_vae_checkpoint().exists() and samples:
        model, _ = build_vae_from_checkpoint(default_vae_checkpoint())
        unit, _ = normalize_mesh(load_mesh(samples[0].fine))
        surface = sample_surface(unit, model.config.n_points, seed=0)
        enc = encode_surface(model, surface.points, surface.normals, seed=0)
        return model, enc.z, enc.query_points
    cfg = VAE_PRESETS["classroom"]
    return (VecSetVAE(cfg).eval(), torch.randn(1, cfg.n_tokens, cfg.latent_channels),
            torch.rand(1, cfg.n_tokens, 3) - 0.5)


# One timing in a fresh interpreter — argv: what ("decode" dense, "band" narrow band, "vae-step"),
# resolution, repeats — printed as JSON with whether freed memory was retained.
_FRESH_TIMING = """
import json, sys
import numpy as np
import torch
from dg3dlab.bench import best_of
from dg3dlab.bench.models import _decoder_and_latent, _vae_step_fn
from dg3dlab.geometry.grid import evaluate_grid_narrow_band, grid_points
from dg3dlab.core.hardware import retain_freed_memory
what, r, repeat = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
if what == "vae-step":
    retain_freed_memory()   # as the dg3dlab command does at start (a no-op under DG3DLAB_MALLOC=default)
    torch.set_flush_denormal(True)
    step, _ = _vae_step_fn(bf16=False)
    step()
    seconds = best_of(step, repeat)
else:
    model, z, anchors = _decoder_and_latent()
    sdf = model.sdf_function(z, anchors)
    pts = grid_points(r).astype(np.float32)
    run = (lambda: sdf(pts)) if what == "decode" else (lambda: evaluate_grid_narrow_band(sdf, r))
    seconds = best_of(run, repeat)
print(json.dumps({"seconds": seconds, "memory_retained": retain_freed_memory()}))
"""


def time_in_fresh_process(what: str, resolution: int, repeat: int, default_malloc: bool) -> dict:
    """{"seconds", "memory_retained"}: best of ``repeat`` of a dense ``resolution``³ decode
    (``what="decode"``), a narrow-band one (``"band"``) or a classroom VAE training step
    (``"vae-step"``), timed in a new Python process — the only way to time glibc's default
    allocator once this process has retained its freed memory
    (:func:`dg3dlab.core.hardware.retain_freed_memory`)."""
    env = {**os.environ, "DG3DLAB_MALLOC": "default"} if default_malloc else {
        k: v for k, v in os.environ.items() if k != "DG3DLAB_MALLOC"}
    done = subprocess.run([sys.executable, "-c", _FRESH_TIMING, what, str(resolution), str(repeat)],
                          env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def bench_allocator(quick: bool) -> tuple[list[BenchRow], dict]:
    """Freed memory retained against glibc's defaults, each side in fresh processes, alternated
    (a busy machine's drift hits both alike): a dense decode, the narrow-band decode the
    library uses, and a VAE training step (the last two not in ``quick``)."""
    cases = [("decode", 32, 2)] if quick else [("decode", 64, 2), ("band", 64, 3), ("vae-step", 0, 4)]
    rows, detail = [], {}
    for what, r, repeat in cases:
        runs = {"kept": [], "default": []}
        for _ in range(1 if quick else 2):
            for side in runs:
                runs[side].append(time_in_fresh_process(what, r, repeat, side == "default"))
        kept = min(x["seconds"] for x in runs["kept"])
        default = min(x["seconds"] for x in runs["default"])
        retained = all(x["memory_retained"] for x in runs["kept"])
        how = "freed memory kept" if retained else "allocator untouched (not glibc, or opted out)"
        name = {"decode": f"decoder {r}^3 dense queries", "band": f"decode a {r}^3 grid, narrow band",
                "vae-step": "VAE classroom train step, fp32"}[what]
        rows.append(BenchRow(f"{name}, {how} (fresh process)", kept,
                             "glibc's default allocator (fresh process)", default,
                             1 if what == "vae-step" else r ** 3))
        detail[what] = {"resolution": r or None, "kept_seconds": kept, "default_seconds": default,
                        "memory_retained": retained, "speedup": default / kept}
    return rows, detail


def bench_decode(quick: bool, peak_n: int = 1024, rounds: int = ROUNDS) -> tuple[list[BenchRow], dict]:
    """The classroom decoder on a dense 64³ (``quick``: 32³) grid: queries/s of the library's path
    against the masked-SDPA reference and bf16, FLOPs per query and the arithmetic bound they
    imply (fp32 matmul peak / FLOPs per query) with the decode's MFU — the fp32 decode timed
    ``rounds`` times interleaved with an fp32 ``peak_n``² matmul
    (:func:`~dg3dlab.bench.mfu.interleaved_mfu`) — and grid points resolved per second with the
    narrow band (exact queries only near the surface; 128³ seeded by the 64³ one) at 64³ and
    128³, against the dense grid at the measured rate."""
    from dg3dlab.core.hardware import native_bf16
    from dg3dlab.geometry.grid import evaluate_grid_narrow_band, grid_points

    model, z, anchors = _decoder_and_latent()
    local = model.query_cross if model.local else None
    pts = grid_points(32 if quick else 64).astype(np.float32)
    repeat = 1 if quick else 2
    fp32, bf16 = model.sdf_function(z, anchors), model.sdf_function(z, anchors, bf16=True)
    # counted over the whole grid (a chunk's logits span only the tokens its queries read); the
    # count is also the decode's warm-up
    flops = count_flops(lambda: fp32(pts))
    rec = interleaved_mfu(lambda: fp32(pts), flops, torch.float32, peak_n, rounds)
    t32 = rec["best_seconds"]
    # emulated bf16 was 8× slower than fp32: timed on an eighth of the grid, scaled to all of it
    native = native_bf16("cpu")
    sub = pts if native else pts[:len(pts) // 8]
    t16 = best_of(lambda: bf16(sub), repeat) * len(pts) / len(sub)
    res = round(len(pts) ** (1 / 3))
    rows = [BenchRow(f"decoder {res}^3 dense queries, bf16" + ("" if native else " (emulated)"),
                     t16, "fp32", t32, len(pts))]
    if local is not None:
        local.masked_reference = True
        try:
            t_masked = best_of(lambda: fp32(pts), repeat)
        finally:
            local.masked_reference = False
        rows.append(BenchRow(f"decoder {res}^3 dense queries, fp32 (k-NN logits gathered)", t32,
                             "masked SDPA over all M tokens", t_masked, len(pts)))
    flops_per_query = flops / len(pts)
    qps = len(pts) / min(t16, t32)
    bound = rec["peak_flops_median"] / flops_per_query     # the peak measured beside the decode
    band = {}
    for r in ((64,) if quick else (64, 128)):
        fractions = []
        seconds = best_of(lambda: fractions.append(evaluate_grid_narrow_band(fp32, r)[1]), repeat)
        fraction = fractions[-1]
        dense_seconds = r ** 3 * t32 / len(pts)          # at the dense fp32 rate measured above
        band[str(r)] = {"seconds": seconds, "exact_fraction": fraction,
                        "grid_points_per_s": r ** 3 / seconds, "dense_seconds": dense_seconds}
        rows.append(BenchRow(f"decode a {r}^3 grid, narrow band ({fraction:.0%} queried)", seconds,
                             f"dense {r}^3 (the fp32 rate above)", dense_seconds, r ** 3))
    out = {"queries_per_s": qps, "fp32_queries_per_s": len(pts) / t32,
           "fp32_queries_per_s_median": len(pts) / rec["seconds_median"],
           "flops_per_query": flops_per_query, "fp32_bound_queries_per_s": bound,
           "decode_mfu_fp32": rec["mfu"], "decode_mfu_rounds": rounds, "interleaved_fp32": rec,
           "narrow_band": band, "grid_points_per_s": max(b["grid_points_per_s"] for b in band.values())}
    if "mfu_error" in rec:
        out["decode_mfu_fp32_error"] = rec["mfu_error"]
    return rows, out


def bench_refine(quick: bool) -> tuple[list[BenchRow], dict]:
    """One shipped sample refined at 64³ (narrow band) vs the dense decode; stage split."""
    from dg3dlab.data.samples import default_refiner_checkpoint, default_vae_checkpoint, list_samples
    from dg3dlab.geometry.grid import evaluate_grid_narrow_band, marching_cubes
    from dg3dlab.geometry.io import load_mesh, normalize_mesh
    from dg3dlab.geometry.sampling import sample_surface
    from dg3dlab.pipeline import refine_mesh
    from dg3dlab.refiner.config import RefineSettings
    from dg3dlab.refiner.model import build_refiner_from_checkpoint
    from dg3dlab.refiner.sampling import sample_latents
    from dg3dlab.vae.autoencoding import encode_surface
    from dg3dlab.vae.train import build_vae_from_checkpoint

    if not (default_vae_checkpoint().exists() and default_refiner_checkpoint().exists()):
        return [], {}
    vae, _ = build_vae_from_checkpoint(default_vae_checkpoint())
    refiner, _ = build_refiner_from_checkpoint(default_refiner_checkpoint(), vae)
    sample = list_samples()[0]
    mesh = load_mesh(sample.coarse)
    settings = RefineSettings(resolution=64)
    refine_mesh(refiner, vae, mesh, None, settings)                   # warm-up
    t_nb = best_of(lambda: refine_mesh(refiner, vae, mesh, None, settings), 1 if quick else 2)
    dense = RefineSettings(resolution=64, narrow_band=None)
    t_dense = best_of(lambda: refine_mesh(refiner, vae, mesh, None, dense), 1)

    # Stage by stage, the same work as refine_mesh.
    unit, _ = normalize_mesh(mesh)
    stages = {}
    t0 = time.perf_counter()
    surface = sample_surface(unit, settings.n_points, seed=0)
    stages["sample surface"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    enc = encode_surface(vae, surface.points, surface.normals, seed=0)
    stages["encode"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    image = None
    if refiner.uses_image:
        from dg3dlab.data.pairs import front_image
        image = torch.from_numpy(front_image(unit, 128))[None]
    traj = sample_latents(refiner, refiner.to_state(enc.z), image, settings.steps,
                          anchors=enc.query_points)
    stages[f"flow ({settings.steps} Euler steps)"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    fn = vae.sdf_function(*refiner.from_state(traj.final, enc.query_points))
    values, _ = evaluate_grid_narrow_band(fn, 64, band=settings.narrow_band)
    stages["decode 64^3 (narrow band)"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    marching_cubes(values)
    stages["marching cubes"] = time.perf_counter() - t0
    return ([BenchRow(f"refine one shape ({sample.family}), 64^3", t_nb, "dense 64^3 decode", t_dense, 1)],
            {"refine_seconds": t_nb, "refine_dense_seconds": t_dense, "stages": stages})


def bench_scaling(quick: bool) -> dict:
    """VAE forward (encode N points into M tokens + decode 2048 queries) vs M and vs N; log-log slopes."""
    from dataclasses import replace

    from dg3dlab.vae.config import VAE_PRESETS
    from dg3dlab.vae.model import VecSetVAE

    base = VAE_PRESETS["classroom"]
    ms = [64, 128, 256, 512] if quick else [64, 128, 256, 512, 1024, 2048]
    ns = [1024, 2048, 4096] if quick else [1024, 2048, 4096, 8192, 16384]
    g = torch.Generator().manual_seed(0)

    def forward_time(m: int, n: int) -> float:
        torch.manual_seed(0)
        model = VecSetVAE(replace(base, n_tokens=m, n_points=n)).eval()
        pts = torch.rand(1, n, 3, generator=g) - 0.5
        q = torch.rand(1, 2048, 3, generator=g) - 0.5
        nrm = torch.nn.functional.normalize(pts, dim=-1)
        with torch.no_grad():
            model(pts, nrm, q, sample=False)
            return best_of(lambda: model(pts, nrm, q, sample=False), 2)

    out = {}
    for name, xs, fn in (("tokens_M", ms, lambda m: forward_time(m, max(4096, 4 * m))),
                         ("points_N", ns, lambda n: forward_time(256, n))):
        ts = [fn(x) for x in xs]
        slope = float(np.polyfit(np.log(xs), np.log(ts), 1)[0])
        out[name] = {"values": xs, "seconds": ts, "loglog_slope": slope}
    return out


def peak_memory_mib() -> float:
    """Peak resident memory of this process so far (Linux ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
