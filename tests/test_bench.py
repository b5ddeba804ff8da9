"""Benchmark plumbing against closed forms (timings themselves are a command, not a test)."""

import platform

import pytest
import torch

from dg3dlab.bench.suite import TARGETS, format_summary
from dg3dlab.bench.common import BenchRow
from dg3dlab.bench.mfu import MFU_ERROR
from dg3dlab.bench.models import count_flops, training_step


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


def test_summary_reports_targets_met_and_missed():
    row = BenchRow("nn 2048 into 20480 (cKDTree)", 0.004, "torch.cdist", 0.04, 2048)
    result = {"rows": [row.as_dict()], "matmul_peak_flops": {"fp32": 1e11, "bf16": 4e11}, "threads": 2,
              "native_bf16": False, "training_precision": "fp32",
              "train_detail": {"VAE": {"flops_per_step": 2e10, "bf16_seconds": None, "mfu_bf16": None,
                                       "mfu_fp32": 0.2, "precision_used": "fp32", "mfu_used": 0.2,
                                       "mfu_rounds": 5}},
              "refine_stages_seconds": {"encode": 0.1}, "peak_memory_mib": 900.0, "seconds": 50.0,
              "scaling": {"tokens_M": {"values": [64, 128], "seconds": [0.1, 0.2], "loglog_slope": 1.0}},
              "targets": {"nn_match_ms": {"target": "<= 10", "value": 4.0, "met": True},
                          "train_mfu": {"target": ">= 0.3", "value": 0.2, "met": False}}}
    text = format_summary(result)
    assert "10.0x" in text and "target nn_match_ms <= 10: 4 met" in text
    assert "target train_mfu >= 0.3: 0.2 NOT met" in text
    assert "no, so training runs in fp32" in text and "(training uses fp32; medians of 5 rounds" in text
    assert "bf16 (emulated) 400 GFLOP/s" in text
    assert set(TARGETS) == {"refine_seconds", "train_mfu", "nn_match_ms", "grid_decode_points_per_s"}
    # --quick does not time the emulated (unused) bf16 step at all; a full run times it, and
    # without native bf16 the step's time is shown, not an MFU against the emulated peak
    assert "MFU fp32 0.200, bf16 not timed (emulated)" in text
    result["train_detail"]["VAE"]["bf16_seconds"] = 12.5
    assert "MFU fp32 0.200, bf16 none (emulated, 12.5 s a step)" in format_summary(result)
    result["native_bf16"] = True
    result["train_detail"]["VAE"]["mfu_bf16"] = 0.05
    assert "MFU fp32 0.200, bf16 0.050" in format_summary(result)
    # an MFU above 1 is stored as None: the summary says so instead of a number
    result["train_detail"]["VAE"].update(mfu_bf16=None, mfu_fp32=None)
    result["targets"]["train_mfu"] = {"target": ">= 0.3", "value": None, "met": None, "error": MFU_ERROR}
    text = format_summary(result)
    assert "MFU fp32 measurement error, bf16 measurement error" in text
    assert "target train_mfu >= 0.3: measurement error" in text and "NOT met" not in text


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


def _tiny_step_fn(bf16: bool):
    """A small MLP training step in the shape of the bench's step makers: (step, fwd_bwd)."""
    torch.manual_seed(0)
    model = torch.nn.Sequential(torch.nn.Linear(256, 512), torch.nn.GELU(), torch.nn.Linear(512, 256))
    opt = torch.optim.SGD(model.parameters(), lr=1e-3)
    x = torch.randn(512, 256)

    return training_step(lambda: model(x).square().mean(), opt, bf16)


def _mfu_problems(obj, path="") -> list[str]:
    """Every MFU in a bench result that is neither in (0, 1] nor None beside its error (or note)."""
    bad = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            if "mfu" in k and not k.endswith(("_error", "_note", "_rounds")) and not isinstance(v, (dict, list)):
                if v is None:
                    if not (obj.get(f"{k}_error") or obj.get(f"{k}_note")):
                        bad.append(f"{path}{k}: None without an error or note")
                elif not (isinstance(v, float) and 0 < v <= 1):
                    bad.append(f"{path}{k}: {v!r}")
            bad += _mfu_problems(v, f"{path}{k}.")
        t = obj.get("targets", {}).get("train_mfu")
        if t and not ((t["value"] is None and t["met"] is None) or 0 < t["value"] <= 1):
            bad.append(f"{path}targets.train_mfu: {t}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            bad += _mfu_problems(v, f"{path}{i}.")
    return bad


def test_the_mfu_checker_catches_what_it_should():
    assert _mfu_problems({"a": {"mfu": 0.4}, "mfu_rounds": 5, "decode_mfu_fp32": 1.0}) == []
    assert _mfu_problems({"mfu": None, "mfu_error": MFU_ERROR, "mfu_bf16": None, "mfu_bf16_note": "x"}) == []
    assert len(_mfu_problems({"x": [{"mfu": 3.27}], "mfu_fp32": None, "m": {"mfu_used": 0.0}})) == 3


def test_interleaving_alternates_peak_and_workload(monkeypatch):
    """Each round measures the peak, then the workload — never all peaks first — and the MFU is
    the ratio of the two medians."""
    import dg3dlab.bench.mfu as mfu

    calls, peaks, times = [], iter([10e9, 30e9, 20e9, 50e9, 40e9]), iter([0.5, 0.1, 0.3, 0.2, 0.4])

    def fake_sampler(dtype, n=1024, repeat=3):
        calls.append("make peak")
        return lambda: calls.append("peak") or next(peaks)

    def fake_time(fn):
        fn()
        return next(times)

    monkeypatch.setattr(mfu, "peak_sampler", fake_sampler)
    monkeypatch.setattr(mfu, "time_call", fake_time)
    rec = mfu.interleaved_mfu(lambda: calls.append("work"), flops=1.5e9, rounds=5)
    assert calls == ["make peak"] + ["peak", "work"] * 5
    assert (rec["rounds"], rec["seconds_median"], rec["peak_flops_median"]) == (5, 0.3, 30e9)
    assert rec["best_seconds"] == 0.1 and rec["seconds"] == [0.5, 0.1, 0.3, 0.2, 0.4]
    assert rec["mfu"] == pytest.approx(1.5e9 / 0.3 / 30e9) and "mfu_error" not in rec


def test_an_impossible_mfu_is_reported_as_an_error_not_a_number(monkeypatch):
    """A workload "faster than the peak" (fake timers: MFU 2) comes out as None with the error, the
    bench's training MFU as unknown, its target neither met nor missed, the summary and the
    markdown as "measurement error"."""
    import dg3dlab.bench.mfu as mfu
    import dg3dlab.bench.models as bm
    from dg3dlab.bench.suite import check_targets, format_markdown

    monkeypatch.setattr(mfu, "peak_sampler", lambda dtype, n=1024, repeat=3: lambda: 1e9)
    monkeypatch.setattr(mfu, "time_call", lambda fn: (fn(), 0.5)[1])
    rec = mfu.interleaved_mfu(lambda: None, flops=1e9, rounds=3)       # 1e9 / 0.5 s / 1e9 = 2
    assert rec["mfu"] is None and rec["mfu_error"] == MFU_ERROR == mfu.MFU_ERROR
    assert mfu.mfu_value(0.0, 1.0, 1e9) == (None, mfu.MFU_NOT_POSITIVE)
    assert mfu.mfu_value(1e9, 1.0, 1e9) == (1.0, None)                   # 1 itself is possible

    monkeypatch.setenv("DG3DLAB_BF16", "0")
    monkeypatch.setattr(bm, "_vae_step_fn", _tiny_step_fn)
    monkeypatch.setattr(bm, "_dit_step_fn", _tiny_step_fn)
    rows, out = bm.bench_training(quick=True, peak_n=64, rounds=3)
    assert out["best"] is None and out["best_error"] == MFU_ERROR and _mfu_problems(out) == []
    for d in out["per_model"].values():
        assert d["mfu_fp32"] is None and d["mfu_fp32_error"] == MFU_ERROR and d["mfu_used"] is None

    result = {"train_mfu": out["best"], "train_mfu_error": out["best_error"], "refine_seconds": 1.0,
              "nn_match_ms": 3.0, "grid_decode_points_per_s": 2e6}
    targets = check_targets(result)
    assert targets["train_mfu"] == {"target": ">= 0.3", "value": None, "met": None, "error": MFU_ERROR}
    assert targets["refine_seconds"]["met"] is True and "error" not in targets["refine_seconds"]
    md = format_markdown({"rows": [], "matmul_peak_flops": {"fp32": 1e11, "bf16": 1e9}, "native_bf16": False,
                          "training_precision": "fp32", "seconds": 1.0, "targets": targets})
    assert "| `train_mfu` >= 0.3 | measurement error | n/a |" in md and "bf16 1 GFLOP/s (emulated)" in md


@pytest.mark.parametrize("bf16, quick", [("0", True), ("0", False), ("1", True)])
def test_every_mfu_the_training_bench_writes_lies_in_0_1_or_is_an_error(monkeypatch, bf16, quick):
    """bench_training with small models and real timers, as JSON: every MFU in (0, 1] or None with
    its error beside it; without native bf16 the bf16 step, where timed, is a row marked
    "(emulated)" with no MFU; with it (forced), the bf16 MFU is interleaved with a bf16 peak."""
    import json

    import dg3dlab.bench.models as bm

    monkeypatch.setenv("DG3DLAB_BF16", bf16)
    monkeypatch.setattr(bm, "_vae_step_fn", _tiny_step_fn)
    monkeypatch.setattr(bm, "_dit_step_fn", _tiny_step_fn)
    rows, out = bm.bench_training(quick=quick, peak_n=512, rounds=3)
    out = json.loads(json.dumps(out))                                  # as the bench JSON holds it
    assert _mfu_problems(out) == []
    assert out["best"] is None or 0 < out["best"] <= 1
    for d in out["per_model"].values():
        assert d["interleaved"]["fp32"]["rounds"] == 3 and len(d["interleaved"]["fp32"]["peak_flops"]) == 3
        if bf16 == "0":
            assert d["mfu_bf16"] is None and d["interleaved"]["bf16"] is None and "mfu_bf16_note" in d
            assert d["precision_used"] == "fp32"
        else:
            assert d["interleaved"]["bf16"]["peak_dtype"] == "bfloat16" and d["precision_used"] == "bf16"
    if bf16 == "0" and quick:
        assert rows == []
    else:
        assert len(rows) == 2 and all(("(emulated)" in r.name) == (bf16 == "0") for r in rows)
