"""The whole benchmark suite (``dg3dlab bench``): kernels, training MFU, decoding, refinement,
allocator and thread scaling, checked against the targets in :data:`TARGETS`, with a text
summary, a markdown table and a plot.
"""

from __future__ import annotations

import textwrap
import time

import torch

from dg3dlab.bench import models as bm
from dg3dlab.bench.common import BenchRow, format_rows
from dg3dlab.bench.kernels import run_bench
from dg3dlab.bench.mfu import mfu_text

# Grid decoding counts grid points resolved per second (best of 64³ / 128³, narrow band: the
# mesh is the dense grid's); the decoder's own queries/s stand beside it with their fp32 bound.
TARGETS = {"refine_seconds": ("<=", 2.0), "train_mfu": (">=", 0.30), "nn_match_ms": ("<=", 10.0),
           "grid_decode_points_per_s": (">=", 1e6)}


def check_targets(result: dict) -> dict:
    """Each of :data:`TARGETS` against ``result``: ``{"target", "value", "met"}``; a value that is
    ``None`` is unknown (``met`` None), with the reason (``result[key + "_error"]``, e.g. an MFU
    above 1) as ``error`` where there is one."""
    out = {}
    for k, (op, v) in TARGETS.items():
        value = result.get(k)
        out[k] = {"target": f"{op} {v:g}", "value": value,
                  "met": None if value is None else (value <= v if op == "<=" else value >= v)}
        if value is None and result.get(f"{k}_error"):
            out[k]["error"] = result[f"{k}_error"]
    return out


def _target_value(t: dict) -> str:
    if t.get("error"):
        return "measurement error"
    return "n/a" if t["value"] is None else f"{t['value']:.4g}"


def run_full_bench(quick: bool = False, progress: bool = True) -> dict:
    """Every benchmark: the kernel rows (:func:`~dg3dlab.bench.kernels.run_bench`) plus matmul peak,
    training MFU, decoding, allocator, refine, scaling and memory (:mod:`dg3dlab.bench.models`), as
    one JSON-ready dict (with the :data:`TARGETS` and whether each holds)."""
    import os

    from dg3dlab.core.hardware import native_bf16, training_precision

    def say(msg):
        if progress:
            print(f"bench: {msg}", flush=True)

    t_start = time.perf_counter()
    say("micro benchmarks (fps, nn, sdf, marching cubes)")
    rows = run_bench(quick)
    say("matmul peak")
    n = 1024 if quick else 2048
    # emulated bf16 runs a 2048² matmul at well under 1 GFLOP/s on some CPUs: a smaller one, once
    bf16_n, bf16_repeat = (n, 5) if native_bf16("cpu") else (512, 1)
    peaks = {"fp32": bm.matmul_peak(torch.float32, n),
             "bf16": bm.matmul_peak(torch.bfloat16, bf16_n, bf16_repeat)}
    # MFUs divide by a peak timed interleaved with each workload (dg3dlab.bench.mfu), not by these
    say("training steps (VAE, DiT), interleaved with the matmul peak")
    train_rows, mfu = bm.bench_training(quick, peak_n=n)
    say("decoder throughput")
    decode_rows, decode = bm.bench_decode(quick, peak_n=n)
    say("decoder: freed memory kept vs glibc's default allocator (fresh processes)")
    alloc_rows, allocator = bm.bench_allocator(quick)
    decode_rows += alloc_rows
    decode["allocator"] = allocator
    say("refine latency")
    refine_rows, refine = bm.bench_refine(quick)
    say("scaling with M and N")
    scaling = bm.bench_scaling(quick)
    rows += train_rows + decode_rows + refine_rows
    nn = next(r for r in rows if r.name.startswith("nn "))
    result = {
        "threads": torch.get_num_threads(), "cpus": os.cpu_count(), "quick": quick,
        "native_bf16": native_bf16("cpu"), "training_precision": training_precision("cpu", True),
        "refine_seconds": refine.get("refine_seconds"),
        "refine_baseline_dense_seconds": refine.get("refine_dense_seconds"),
        "refine_stages_seconds": refine.get("stages"),
        "train_mfu": mfu["best"], "train_mfu_rounds": mfu["rounds"], "train_detail": mfu["per_model"],
        "nn_match_ms": nn.seconds * 1e3, "nn_match_baseline_ms": nn.baseline_seconds * 1e3,
        "nn_match_baseline": nn.baseline,
        "grid_decode_queries_per_s": decode["queries_per_s"],
        "grid_decode_points_per_s": decode["grid_points_per_s"], "decode_detail": decode,
        "matmul_peak_flops": peaks, "scaling": scaling,
        "peak_memory_mib": bm.peak_memory_mib(),
        "rows": [r.as_dict() for r in rows],
        "seconds": time.perf_counter() - t_start,
    }
    if mfu["best"] is None:
        result["train_mfu_error"] = mfu["best_error"]
    result["targets"] = check_targets(result)
    return result


def format_summary(result: dict) -> str:
    """The text summary of a :func:`run_full_bench` result: the rows, matmul peaks, MFU per model,
    decoder, refine stages, scaling, peak memory and each target's verdict."""
    lines = [format_rows([BenchRow(**{k: r[k] for k in ("name", "seconds", "baseline",
                                                        "baseline_seconds", "unit_count")})
                          for r in result["rows"]]), ""]
    peaks = result["matmul_peak_flops"]
    emulated = "" if result["native_bf16"] else " (emulated)"
    lines.append(f"matmul peak at the start: fp32 {peaks['fp32'] / 1e9:.0f} GFLOP/s, bf16{emulated} "
                 f"{peaks['bf16'] / 1e9:.3g} GFLOP/s ({result['threads']} threads); native bf16: "
                 f"{'yes' if result['native_bf16'] else 'no'}, so training runs in {result['training_precision']}")
    for name, d in result["train_detail"].items():
        # against an emulated bf16 "peak" an MFU means nothing (it came out above 1): the time does
        if d.get("bf16_seconds") is None:
            bf16 = "not timed (emulated)"
        elif result["native_bf16"]:
            bf16 = mfu_text(d["mfu_bf16"])
        else:
            bf16 = f"none (emulated, {d['bf16_seconds']:.1f} s a step)"
        rounds = d.get("mfu_rounds")
        how = f"; medians of {rounds} rounds, peak interleaved" if rounds else ""
        lines.append(f"{name} step: {d['flops_per_step'] / 1e9:.1f} GFLOP, MFU fp32 {mfu_text(d['mfu_fp32'])}, "
                     f"bf16 {bf16} (training uses {d.get('precision_used', 'bf16')}{how})")
    d = result.get("decode_detail")
    if d:
        rec = d.get("interleaved_fp32")
        beside = " timed beside it" if rec else ""
        medians = f", medians of {rec['rounds']} rounds" if rec else ""
        lines.append(f"decoder: {d['fp32_queries_per_s'] / 1e3:.0f} k queries/s fp32, "
                     f"{d['flops_per_query'] / 1e3:.0f} kFLOP per query → arithmetic bound "
                     f"{d['fp32_bound_queries_per_s'] / 1e3:.0f} k queries/s at the fp32 peak{beside} "
                     f"(decode MFU {mfu_text(d['decode_mfu_fp32'], 2)}{medians}); narrow band: " +
                     ", ".join(f"{r}^3 {b['grid_points_per_s'] / 1e6:.2f} M grid points/s "
                               f"({b['exact_fraction']:.0%} exact)" for r, b in d["narrow_band"].items()))
    if result["refine_stages_seconds"]:
        lines.append("refine stages: " + ", ".join(f"{k} {v:.2f} s" for k, v in result["refine_stages_seconds"].items()))
    for name, d in result["scaling"].items():
        lines.append(f"scaling with {name}: log-log slope {d['loglog_slope']:.2f} over {d['values']}")
    lines.append(f"peak memory {result['peak_memory_mib']:.0f} MiB; {result['seconds']:.0f} s in all")
    for k, t in result["targets"].items():
        lines.append(f"target {k} {t['target']}: {_target_value(t)} "
                     f"{'' if t['met'] is None else ('met' if t['met'] else 'NOT met')}")
    return "\n".join(lines)


def format_markdown(result: dict) -> str:
    """The README's performance tables from a bench result: every row against its same-run
    baseline, then the targets (``dg3dlab bench --markdown PATH``)."""
    def ms(seconds: float) -> str:
        return f"{seconds:.2f} s" if seconds >= 1 else f"{seconds * 1e3:.1f} ms"

    lines = [f"`{result.get('command', 'dg3dlab bench')}` at commit {result.get('commit', '?')} on "
             f"{result.get('machine', '?')}: matmul peak fp32 "
             f"{result['matmul_peak_flops']['fp32'] / 1e9:.0f} GFLOP/s, bf16 "
             f"{result['matmul_peak_flops']['bf16'] / 1e9:.3g} GFLOP/s"
             f"{'' if result.get('native_bf16', True) else ' (emulated)'} at the start (MFUs divide "
             f"by a peak timed beside each workload); training runs in "
             f"{result['training_precision']}; {result['seconds']:.0f} s in all.", "",
             "| what | time | baseline (same run) | ratio |", "|---|---|---|---|"]
    for r in result["rows"]:
        lines.append(f"| {r['name']} | {ms(r['seconds'])} | {r['baseline']} {ms(r['baseline_seconds'])} "
                     f"| {r['speedup']:.2f}× |")
    lines += ["", "| target (this machine) | measured | met |", "|---|---|---|"]
    for k, t in result["targets"].items():
        met = "n/a" if t["met"] is None else ("yes" if t["met"] else "**no**")
        lines.append(f"| `{k}` {t['target']} | {_target_value(t)} | {met} |")
    return "\n".join(lines) + "\n"


def plot_bench(result: dict, path) -> None:
    """Speed-ups over the in-run baselines (left) and cost vs M and N, log-log (right)."""
    from matplotlib.figure import Figure

    from dg3dlab.core.atomic import atomic_path

    rows = result["rows"]
    fig = Figure(figsize=(13, 1.6 + 0.3 * len(rows)))
    (a, b) = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.4, 1]})
    # a name measured against several baselines says which (bars of one label would overlap);
    # long labels wrapped onto two lines; slower than the baseline (emulated bf16) in red
    names = [r["name"] for r in rows]
    labels = [textwrap.fill(r["name"] if names.count(r["name"]) == 1 else
                            f"{r['name']} vs {r['baseline']}", 48) for r in rows]
    a.barh(labels, [r["speedup"] for r in rows],
           color=["tab:green" if r["speedup"] >= 1 else "tab:red" for r in rows])
    a.axvline(1, color="k", lw=0.8)
    a.set_xscale("log"); a.set_xlabel("speed-up over the baseline measured in the same run")
    a.tick_params(axis="y", labelsize=7)
    for name, d in result["scaling"].items():
        b.loglog(d["values"], d["seconds"], "o-", label=f"{name} (slope {d['loglog_slope']:.2f})")
    b.set_xlabel("M tokens / N points"); b.set_ylabel("VAE forward seconds"); b.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png", bbox_inches="tight")
