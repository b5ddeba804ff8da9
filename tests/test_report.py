"""The ablation report's intervals: what they resample (shapes and each row's seeds), what they
record, what the tables say about it, and the KID Δ without an interval where the features are gone."""

from dataclasses import asdict

import numpy as np
import pytest

from dg3dlab.experiments.ablation import ABLATION_PRESETS
from dg3dlab.experiments.frechet import MultiViewFeatures, multiview_difference_fn
from dg3dlab.experiments.report import markdown_table, summarise_ablation
from dg3dlab.experiments.stats import hierarchical_bootstrap, hierarchical_set_difference, paired_bootstrap
from dg3dlab.experiments.versus import (N_BOOT, SHAPES, SHAPES_AND_PAIRED_SEEDS, SHAPES_AND_SEEDS,
                                        NO_INTERVAL, kid_without_interval)
from dg3dlab.metrics import KEYS

CFG = ABLATION_PRESETS["smoke"]
IDENTITY = {"config": asdict(CFG), "vae_sha256": "ab", "data": {}, "features": "FD-HOG"}
N = 12


def _result(values, seed, kid=None, trained=True, paper=None):
    """A result whose every per-shape metric on shape i is ``values[i]``."""
    per_shape = [{k: float(v) for k in KEYS} for v in values]
    metrics = {**{k: float(np.mean(values)) for k in KEYS}, "fd": 1.0, "failures": 0, "per_shape": per_shape}
    if kid is not None:
        metrics["kid"] = kid
    out = {"seed": seed, "metrics": metrics, "train_seconds": 3.0 if trained else 0.0, "seconds": 1.0,
           "curve": [{"step": 0, "chamfer_l1": 0.02}, {"step": 5, "chamfer_l1": 0.01}] if trained else [],
           "curve_coarse_chamfer_l1": 0.015, "inference": {"noise_level": 0, "guidance": 1.0}}
    if paper is not None:
        out["paper_inference"] = {"noise_level": 100, "guidance": 4.0}
        out["metrics_paper_inference"] = {**metrics, "per_shape": [{k: float(v) for k in KEYS} for v in paper]}
    return out


@pytest.fixture(scope="module")
def suite():
    """coarse (seed-free: seeds 1, 2 reuse seed 0), no-image and full over 3 seeds, each run
    shifted by its own offset; full also at the paper's inference settings."""
    rng = np.random.default_rng(0)
    shape = rng.normal(0.01, 0.002, N)
    values = {("no-image", s): shape + rng.normal(0, 0.001) + rng.normal(0, 1e-4, N) for s in range(3)}
    values.update({("full", s): shape + rng.normal(0, 0.001) + rng.normal(0, 1e-4, N) for s in range(3)})
    paper = {s: values[("full", s)] + 2e-4 + rng.normal(0, 1e-4, N) for s in range(3)}
    coarse = shape + 0.004
    results = {}
    for s in range(3):
        results[("coarse", s)] = {**_result(coarse, s, trained=False), **({"reused_from_seed": 0} if s else {})}
        results[("no-image", s)] = _result(values[("no-image", s)], s)
        results[("full", s)] = _result(values[("full", s)], s, paper=paper[s])
    return results, values, paper, coarse


def test_every_per_shape_interval_resamples_shapes_and_each_rows_seeds(suite):
    results, values, _, _ = suite
    summary = summarise_ablation(results, ["coarse", "no-image", "full"], [0, 1, 2], CFG, IDENTITY, "smoke")
    rows = {r["name"]: r for r in summary["rows"]}
    a = np.array([values[("no-image", s)] for s in range(3)])
    b = np.array([values[("full", s)] for s in range(3)])
    expect = hierarchical_bootstrap(a, b, n_boot=N_BOOT)
    for key in KEYS:
        d = rows["no-image"]["vs_full"][key]
        assert (d["estimate"], d["low"], d["high"]) == (expect.estimate, expect.low, expect.high)
        assert d["resampled"] == SHAPES_AND_SEEDS and d["n_seeds"] == {"row": 3, "reference": 3}
        assert d["n_shapes"] == N and d["excludes_zero"] == expect.excludes_zero
    # wider than the interval of the seed-averaged shapes alone, which leaves the runs' noise out
    flat = paired_bootstrap(a.mean(0), b.mean(0), n_boot=N_BOOT)
    assert expect.width > 2 * flat.width
    # the seed-free row is one run against full's three
    c = rows["coarse"]["vs_full"]["chamfer_l1"]
    assert c["n_seeds"] == {"row": 1, "reference": 3}
    one = hierarchical_bootstrap(suite[3], b, n_boot=N_BOOT)
    assert (c["estimate"], c["low"], c["high"]) == pytest.approx((one.estimate, one.low, one.high), abs=1e-15)


def test_the_paper_inference_difference_draws_one_set_of_seeds_for_both(suite):
    results, values, paper, _ = suite
    summary = summarise_ablation(results, ["coarse", "no-image", "full"], [0, 1, 2], CFG, IDENTITY, "smoke")
    vs = summary["rows"][2]["paper_inference"]["vs_ours"]["chamfer_l1"]
    a = np.array([paper[s] for s in range(3)])
    b = np.array([values[("full", s)] for s in range(3)])
    expect = hierarchical_bootstrap(a, b, paired_seeds=True)
    assert (vs["estimate"], vs["low"], vs["high"]) == (expect.estimate, expect.low, expect.high)
    assert vs["resampled"] == SHAPES_AND_PAIRED_SEEDS and vs["n_seeds"] == {"row": 3, "reference": 3}
    text = markdown_table(summary)
    assert "resampling shapes and seeds (each seed's model at both settings" in text


def test_one_seed_is_the_shapes_only_interval_and_the_caption_says_so(suite):
    results, values, _, _ = suite
    one = {k: v for k, v in results.items() if k[1] == 0}
    summary = summarise_ablation(one, ["no-image", "full"], [0], CFG, IDENTITY, "smoke")
    d = summary["rows"][0]["vs_full"]["chamfer_l1"]
    expect = paired_bootstrap(values[("no-image", 0)], values[("full", 0)], n_boot=N_BOOT)
    assert (d["estimate"], d["low"], d["high"]) == (expect.estimate, expect.low, expect.high)
    assert d["resampled"] == SHAPES
    text = markdown_table(summary)
    assert "interval over shapes (one run per row)" in text and "seeds averaged" not in text


def test_the_caption_names_shapes_and_seeds(suite):
    results = suite[0]
    text = markdown_table(summarise_ablation(results, ["coarse", "no-image", "full"], [0, 1, 2], CFG,
                                             IDENTITY, "smoke"))
    assert "interval over shapes and seeds" in text and "each row's training seeds on its own" in text
    assert "per shape (seeds averaged)" not in text


def _with_kid(results, rng):
    """The results with a KID per run, and render features (2 views, N shapes, 8 dims) per run."""
    features = {"fine": rng.random((2, N, 8))}
    out = {}
    for (row, s), r in results.items():
        source = r.get("reused_from_seed", s)
        features[(row, s)] = features.get((row, source), features["fine"] + rng.normal(0, 0.2, (2, N, 8)))
        out[(row, s)] = {**r, "metrics": {**r["metrics"], "kid": 0.001 * (1 + s)}}
    return out, features


def test_kid_resamples_shape_sets_and_seeds(suite):
    results, features = _with_kid(suite[0], np.random.default_rng(1))
    summary = summarise_ablation(results, ["coarse", "no-image", "full"], [0, 1, 2], CFG, IDENTITY, "smoke",
                                 features)
    rows = {r["name"]: r for r in summary["rows"]}
    fine = MultiViewFeatures(features["fine"], "")
    fns = [multiview_difference_fn(MultiViewFeatures(features[("no-image", s)], ""),
                                   MultiViewFeatures(features[("full", s)], ""), fine, "kid") for s in range(3)]

    def fn(idx):
        values = [f(idx) for f in fns]
        return [v[0] for v in values], [v[1] for v in values]
    expect = hierarchical_set_difference(fn, N, 3, 3, n_boot=500)
    kid = rows["no-image"]["vs_full"]["kid"]
    assert (kid["estimate"], kid["low"], kid["high"]) == pytest.approx((expect.estimate, expect.low, expect.high),
                                                                       abs=1e-15)
    assert kid["resampled"] == SHAPES_AND_SEEDS and rows["coarse"]["vs_full"]["kid"]["n_seeds"]["row"] == 1
    assert "KID-HOG's Δ resamples shape sets and seeds the same way" in markdown_table(summary)


def test_without_render_features_a_kid_delta_is_the_difference_of_seed_means_and_no_interval(suite):
    from dg3dlab.experiments.table2 import direction

    results, _ = _with_kid(suite[0], np.random.default_rng(2))
    for (row, seed), r in results.items():          # no-image's KID above full's by 0.0003 + seed noise
        if row == "no-image":
            r["metrics"]["kid"] += 0.0003 + 0.0001 * seed
    rows = ["coarse", "no-image", "full"]
    summary = kid_without_interval(summarise_ablation(results, rows, [0, 1, 2], CFG, IDENTITY, "smoke"))
    by = {r["name"]: r for r in summary["rows"]}
    kid = by["no-image"]["vs_full"]["kid"]
    expect = (np.mean([results[("no-image", s)]["metrics"]["kid"] for s in (0, 1, 2)])
              - np.mean([results[("full", s)]["metrics"]["kid"] for s in (0, 1, 2)]))
    assert kid["estimate"] == pytest.approx(expect, abs=1e-15) and expect == pytest.approx(0.0004)
    assert kid["low"] is None and kid["high"] is None and kid["excludes_zero"] is False
    assert kid["resampled"] == NO_INTERVAL and kid["n_seeds"] == {"row": 3, "reference": 3}
    assert by["coarse"]["vs_full"]["kid"]["n_seeds"] == {"row": 1, "reference": 3}
    assert direction(kid, "kid") == "n/a"
    text = markdown_table(summary)
    assert f"{kid['estimate']:+.4f} (no interval)" in text
    assert "is the difference of the seed means alone" in text
    # a row with its features keeps its interval over shapes and seeds
    results_f, features = _with_kid(suite[0], np.random.default_rng(2))
    full = kid_without_interval(summarise_ablation(results_f, rows, [0, 1, 2], CFG, IDENTITY, "smoke", features))
    assert next(r for r in full["rows"] if r["name"] == "no-image")["vs_full"]["kid"]["resampled"] == SHAPES_AND_SEEDS


def test_a_record_without_an_evaluation_field_reads_as_the_held_out_split(suite):
    summary = summarise_ablation(suite[0], ["no-image", "full"], [0, 1, 2], CFG, IDENTITY, "smoke")
    summary["evaluation"] = None          # results made before eval_split was recorded
    assert f"Evaluated on {CFG.eval_shapes} shapes of the held-out split. " in markdown_table(summary)


def _with_flow_config(result: dict, **flow) -> dict:
    return {**result, "identity": {"flow_config": {"steps": 5, **flow}}}


def test_the_table_states_the_weights_every_trained_row_was_scored_with(suite):
    results, _, _, _ = suite
    rows, seeds = ["coarse", "no-image", "full"], [0, 1, 2]
    plain = {k: (_with_flow_config(r) if k[0] != "coarse" else r) for k, r in results.items()}
    summary = summarise_ablation(plain, rows, seeds, CFG, IDENTITY, "smoke")
    assert summary["ema_decay"] == [None]          # the refiner's config has no EMA field: none
    assert "last step's weights, no EMA — the same for every row" in markdown_table(summary)
    ema = {k: (_with_flow_config(r, ema_decay=0.999) if k[0] != "coarse" else r) for k, r in results.items()}
    assert "EMA average (decay 0.999), the same for every row" in markdown_table(
        summarise_ablation(ema, rows, seeds, CFG, IDENTITY, "smoke"))
    mixed = {**plain, **{k: r for k, r in ema.items() if k[0] == "full"}}
    text = markdown_table(summarise_ablation(mixed, rows, seeds, CFG, IDENTITY, "smoke"))
    assert "differ in their weight EMA (none, decay 0.999)" in text


def test_a_refiner_trainer_keeps_no_average_so_the_no_ema_statement_is_true():
    import torch

    from dg3dlab.core.training import TrainingRun
    from dg3dlab.refiner.config import FLOW_TRAIN_PRESETS

    cfg = FLOW_TRAIN_PRESETS["smoke"]
    assert "ema_decay" not in asdict(cfg)           # so a row's flow_config reads as None
    run = TrainingRun("unused", "flow", torch.nn.Linear(2, 2), cfg, identity={}, info={})
    assert run.ema is None


def test_one_shape_and_one_run_a_side_is_not_called_a_difference():
    """A bootstrap over one shape and one run per row draws the same thing every time: its
    'interval' is the point estimate, which excludes 0 by construction. No ≠, no direction."""
    from dg3dlab.experiments.table2 import agreement, direction

    results = {("coarse", 0): _result([0.02], 0, trained=False), ("no-image", 0): _result([0.013], 0),
               ("full", 0): _result([0.011], 0)}
    summary = summarise_ablation(results, ["coarse", "no-image", "full"], [0], CFG, IDENTITY, "smoke")
    iv = {r["name"]: r for r in summary["rows"]}["no-image"]["vs_full"]["chamfer_l1"]
    assert iv["low"] == iv["high"] == pytest.approx(0.002)      # a point …
    assert iv["excludes_zero"] is False and iv["resolvable"] is False   # … not called
    text = markdown_table(summary)
    assert "+0.0020 (one shape, one run: no interval)" in text and "≠" not in text.split("\n\n")[0]
    assert direction(iv, "chamfer_l1") == "unresolved"
    assert agreement("worse", {k: {"interval": iv if k == "chamfer_l1" else None, "direction": "unresolved"}
                               for k in ("chamfer_l1", "kid")}) == "n/a"
    two = summarise_ablation({**results, ("no-image", 1): _result([0.014], 1), ("full", 1): _result([0.0115], 1),
                              ("coarse", 1): {**_result([0.02], 1, trained=False), "reused_from_seed": 0}},
                             ["coarse", "no-image", "full"], [0, 1], CFG, IDENTITY, "smoke")
    iv2 = {r["name"]: r for r in two["rows"]}["no-image"]["vs_full"]["chamfer_l1"]
    assert "resolvable" not in iv2 and iv2["excludes_zero"]       # two seeds a side: an interval
