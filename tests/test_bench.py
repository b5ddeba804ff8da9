"""Benchmark plumbing against closed forms (timings themselves are a command, not a test)."""

import platform

import pytest
import torch

from dg3dlab.bench.suite import TARGETS, format_summary
from dg3dlab.bench.common import BenchRow
from dg3dlab.bench.models import count_flops, matmul_peak


def test_flop_counter_counts_a_matmul_and_a_linear_exactly():
    a, b = torch.randn(64, 32), torch.randn(32, 16)
    assert count_flops(lambda: a @ b) == 2 * 64 * 32 * 16
    lin = torch.nn.Linear(32, 8)
    x = torch.randn(5, 32, requires_grad=True)
    # forward 2·5·32·8; backward: grad input and grad weight, the same again each
    assert count_flops(lambda: lin(x).sum().backward()) == 3 * 2 * 5 * 32 * 8


def test_matmul_peak_is_flops_over_the_best_time(monkeypatch):
    import dg3dlab.bench.models as bm

    monkeypatch.setattr(bm, "best_of", lambda fn, repeat=3: 0.5)   # a known time
    assert bm.matmul_peak(torch.float32, n=64, repeat=2) == 2 * 64 ** 3 / 0.5


def test_matmul_peak_agrees_with_an_independent_timing():
    import time

    n = 256
    rate = matmul_peak(torch.float32, n=n, repeat=3)
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    independent = 2 * n ** 3 / min(times)
    assert independent / 8 < rate < independent * 8   # same op, same machine: same order


def test_summary_reports_targets_met_and_missed():
    row = BenchRow("nn 2048 into 20480 (cKDTree)", 0.004, "torch.cdist", 0.04, 2048)
    result = {"rows": [row.as_dict()], "matmul_peak_flops": {"fp32": 1e11, "bf16": 4e11}, "threads": 2,
              "native_bf16": False, "training_precision": "fp32",
              "train_detail": {"VAE": {"flops_per_step": 2e10, "mfu_bf16": 0.05, "mfu_fp32": 0.2,
                                       "precision_used": "fp32", "mfu_used": 0.2}},
              "refine_stages_seconds": {"encode": 0.1}, "peak_memory_mib": 900.0, "seconds": 50.0,
              "scaling": {"tokens_M": {"values": [64, 128], "seconds": [0.1, 0.2], "loglog_slope": 1.0}},
              "targets": {"nn_match_ms": {"target": "<= 10", "value": 4.0, "met": True},
                          "train_mfu": {"target": ">= 0.3", "value": 0.2, "met": False}}}
    text = format_summary(result)
    assert "10.0x" in text and "target nn_match_ms <= 10: 4 met" in text
    assert "target train_mfu >= 0.3: 0.2 NOT met" in text
    assert "no, so training runs in fp32" in text and "(training uses fp32)" in text
    assert set(TARGETS) == {"refine_seconds", "train_mfu", "nn_match_ms", "grid_decode_points_per_s"}
    # without native bf16 the step's time is shown, not an MFU against the emulated peak;
    # --quick does not time that (emulated, unused) step at all
    result["train_detail"]["VAE"]["bf16_seconds"] = 12.5
    assert "MFU bf16 emulated, 12.5 s a step, fp32 0.200" in format_summary(result)
    result["train_detail"]["VAE"]["mfu_bf16"] = None
    assert "MFU bf16 not timed (emulated), fp32 0.200" in format_summary(result)
    result["native_bf16"] = True
    result["train_detail"]["VAE"]["mfu_bf16"] = 0.05
    assert "MFU bf16 0.050, fp32 0.200" in format_summary(result)


def test_decoder_flops_per_query_match_the_closed_form():
    """The arithmetic bound `dg3dlab bench` reports rests on this count: per query, the
    Fourier-embedded position's projection, the local block (q/out/offset projections, dense
    logits and read over all M tokens, the anchors read with them as 3 more value channels per
    head), its MLP and the SDF head; per
    chunk, the tokens' key and value projections."""
    from dg3dlab.vae.model import build_vae

    model = build_vae("classroom").eval()
    cfg = model.config
    w, m, h = cfg.width, cfg.n_tokens, cfg.heads
    e, e_off = model.embed.out_dim, model.query_cross.offset_embed.out_dim
    per_query = 2 * (e * w + w * w + m * w + m * (w + 3 * h) + w * w + h * e_off * w
                     + 2 * 4 * w * w + w * w + w)
    sdf = model.sdf_function(torch.randn(1, m, cfg.latent_channels), torch.rand(1, m, 3) - 0.5,
                             chunk=4096)
    pts = (torch.rand(4096, 3) - 0.5).numpy()
    assert count_flops(lambda: sdf(pts)) == 4096 * per_query + 2 * 2 * m * w * w


def test_markdown_tables_come_from_the_result():
    from dg3dlab.bench.suite import format_markdown

    row = BenchRow("nn 2048 into 20480", 0.004, "torch.cdist", 0.4, 2048)
    result = {"rows": [row.as_dict()], "matmul_peak_flops": {"fp32": 1.2e11, "bf16": 1.2e9},
              "training_precision": "fp32", "seconds": 103.0, "command": "dg3dlab bench", "commit": "abc1234",
              "machine": "x86_64 2 cores",
              "targets": {"nn_match_ms": {"target": "<= 10", "value": 4.0, "met": True},
                          "grid_decode_points_per_s": {"target": ">= 1e+06", "value": 9.6e5, "met": False}}}
    text = format_markdown(result)
    assert "| nn 2048 into 20480 | 4.0 ms | torch.cdist 400.0 ms | 100.00× |" in text
    assert "| `nn_match_ms` <= 10 | 4 | yes |" in text
    assert "| `grid_decode_points_per_s` >= 1e+06 | 9.6e+05 | **no** |" in text
    assert "commit abc1234" in text and "fp32 120 GFLOP/s, bf16 1.2 GFLOP/s" in text


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_allocator_baseline_really_runs_with_glibc_defaults():
    """The bench's "glibc's default allocator" row is timed in a process that left malloc alone,
    its other side in one that retained freed memory."""
    from dg3dlab.bench.models import time_in_fresh_process

    baseline = time_in_fresh_process("band", 8, 1, default_malloc=True)
    kept = time_in_fresh_process("band", 8, 1, default_malloc=False)
    assert (baseline["memory_retained"], kept["memory_retained"]) == (False, True)
    assert baseline["seconds"] > 0 and kept["seconds"] > 0


def test_plot_gives_each_bar_its_own_label(tmp_path, monkeypatch):
    """One name timed against two baselines gets two labelled bars, not two bars on one label."""
    import matplotlib.axes

    from dg3dlab.bench.suite import plot_bench

    rows = [BenchRow("nn 2048 into 20480", 0.004, "torch.cdist", 0.4, 2048).as_dict(),
            BenchRow("nn 2048 into 20480", 0.004, "cKDTree", 0.01, 2048).as_dict(),
            BenchRow("VAE step, bf16", 10.0, "fp32", 1.0, 1).as_dict()]
    result = {"rows": rows, "scaling": {"tokens_M": {"values": [64, 128], "seconds": [0.01, 0.02],
                                                     "loglog_slope": 1.0}}}
    drawn = {}
    barh = matplotlib.axes.Axes.barh

    def spy(self, labels, widths, **kw):
        drawn.update(labels=list(labels), colors=list(kw["color"]))
        return barh(self, labels, widths, **kw)

    monkeypatch.setattr(matplotlib.axes.Axes, "barh", spy)
    plot_bench(result, tmp_path / "bench.png")
    assert (tmp_path / "bench.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(set(drawn["labels"])) == 3
    assert "torch.cdist" in drawn["labels"][0] and "cKDTree" in drawn["labels"][1]
    assert drawn["colors"] == ["tab:green", "tab:green", "tab:red"]   # slower than its baseline
