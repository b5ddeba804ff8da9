"""The training-budget sweep against closed forms: synthetic ablation folders whose per-shape CD-L1
falls as a power of the budget, so the steps to reach a level are known by hand; censoring, seeds,
the report's wording and the command's errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dg3dlab.cli import main
from dg3dlab.core.errors import UsageError
from dg3dlab.experiments.budget import crossing_bounds, read_sweep, summarise_budget
from dg3dlab.experiments.budget_report import bound_text, write_budget
from dg3dlab.metrics import KEYS

N_SHAPES = 6
C = 0.01 * (1 + np.arange(N_SHAPES) / N_SHAPES)      # the coarse input's per-shape CD-L1
BUDGETS = (250, 1000, 4000)


def _result(row, seed, steps, cd, *, protocol="paper", vae="ab" * 32, eval_seed=7919, code="v1",
            reused=None, kid=0.001):
    shapes = [{k: float(v) if k == "chamfer_l1" else float(1 - 10 * v) for k in KEYS} for v in cd]
    metrics = {k: float(np.mean([s[k] for s in shapes])) for k in KEYS}
    curve = [] if row == "coarse" else [{"step": s, "chamfer_l1": float(np.mean(cd)) * (1 + 50 / (s + 50))}
                                        for s in range(0, steps + 1, max(steps // 5, 1))]
    out = {"row": row, "seed": seed, "metrics": {**metrics, "kid": kid, "fd": 1.0, "failures": 0,
                                                 "per_shape": shapes},
           "curve": curve, "curve_coarse_chamfer_l1": 0.02, "train_seconds": 1.0,
           "identity": {"config": {"steps": steps, "protocol": protocol, "eval_shapes": N_SHAPES},
                        **({} if row == "coarse" else {"flow_config": {"steps": steps}}),
                        "vae_sha256": vae, "features": "FD-HOG", "code_version": code,
                        "eval": {"root": "/somewhere/test-pairs", "seed": eval_seed, "n": N_SHAPES,
                                 "config_digest": "d", "split": None}}}
    if reused is not None:
        out["reused_from_seed"] = reused
    return out


def _folder(tmp_path, steps, rows: dict, seeds=(0, 1, 2), history=False, **kw):
    """An ablation folder of ``steps`` with ``rows`` {row: cd(budget, seed) → per-shape CD-L1}."""
    folder = tmp_path / f"abl-{steps}"
    for row, cd in rows.items():
        for seed in seeds:
            run = folder / "runs" / f"{row}-s{seed}"
            run.mkdir(parents=True)
            reused = 0 if row == "coarse" and seed else None
            run.joinpath("result.json").write_text(json.dumps(_result(row, seed, steps, cd(steps, seed),
                                                                      reused=reused, **kw)))
            if history and row != "coarse":
                run.joinpath("refiner.history.json").write_text(json.dumps(
                    [{"step": s, "seconds": 0.1 * s, "train_loss": 1 / s, "lr": 1e-3,
                      "latent_mse_ratio": 1 - s / (2 * steps), "curve_chamfer_l1": 0.01}
                     for s in range(50, steps + 1, 50)]))
    folder.joinpath("manifest.json").write_text(json.dumps(
        {"command": f"dg3dlab ablate --steps {steps}", "commit": "abc1234", "rows": list(rows),
         "seeds": len(seeds)}))
    return folder


def power(scale, exponent):
    """Per-shape CD-L1 scale · C · (budget / 250)^(−exponent), the same for every seed."""
    return lambda b, s: scale * C * (b / 250) ** (-exponent)


ROWS = {"coarse": lambda b, s: C, "full": power(0.9, 0.5), "cross-attn": power(0.9, 0.25),
        "no-tm": power(0.95, 0.01)}


def _sweep(tmp_path, rows=ROWS, **kw):
    return {b: _folder(tmp_path, b, {r: f for r, f in rows.items() if r != "coarse" or b == 250}, **kw)
            for b in BUDGETS}


def test_the_crossing_of_a_power_law_is_the_hand_computed_one_and_its_interval_collapses(tmp_path):
    # full: m(b) = 0.9 C (b/250)^(−1/2), i.e. 0.9, 0.45, 0.225 × C at 250, 1000, 4000 steps; between
    # two budgets CD-L1 is a straight line in log(b), so a level q·C is crossed at
    # b_{k−1} · 4^t, t = (m_{k−1} − q)/(m_{k−1} − m_k)
    fractions = (1.0, 0.675, 0.36, 0.1)
    s = summarise_budget(read_sweep(_sweep(tmp_path)), None, fractions, n_boot=300)
    assert s.rows == ["full", "cross-attn", "no-tm"] and s.coarse["n_seeds"] == 1
    full = {q: s.quality[q]["rows"]["full"] for q in fractions}
    assert full[1.0]["steps"]["censored"] == "≤" and full[1.0]["steps"]["upper"] == 250   # 0.9 C ≤ C already
    assert full[1.0]["at_smallest"] == 1.0 and bound_text(full[1.0]["steps"]) == "≤ 250"
    assert full[0.675]["steps"]["value"] == pytest.approx(500)                  # t = 1/2
    assert full[0.36]["steps"]["value"] == pytest.approx(1000 * 4 ** 0.4)       # t = 0.4
    assert full[0.1]["steps"]["censored"] == ">" and full[0.1]["never"] == 1.0
    assert bound_text(full[0.1]["steps"]) == "> 4000"
    # the coarse input's per-shape CD is proportional to every row's, and the seeds agree: every
    # resample gives the same crossing, so the interval is the estimate
    for q in (0.675, 0.36):
        c = full[q]
        assert c["low"]["value"] == pytest.approx(c["steps"]["value"]) == pytest.approx(c["high"]["value"])
    cross = s.quality[0.675]["rows"]["cross-attn"]
    t = (0.9 - 0.675) / (0.9 - 0.9 / math.sqrt(2))
    assert cross["steps"]["value"] == pytest.approx(250 * 4 ** t)
    assert cross["ratio_to_full"]["ratio"]["value"] == pytest.approx(250 * 4 ** t / 500)
    assert cross["ratio_to_full"]["low"]["value"] == pytest.approx(250 * 4 ** t / 500)
    # no-tm barely moves: never reaches 0.675 C, so its ratio is only a bound, ≥ 4000 / 500
    never = s.quality[0.675]["rows"]["no-tm"]
    assert never["steps"]["censored"] == ">" and never["never"] == 1.0
    ratio = never["ratio_to_full"]["ratio"]
    assert ratio["censored"] == "≥" and ratio["lower"] == pytest.approx(8.0) and ratio["upper"] is None


def test_crossing_bounds_by_hand():
    budgets = [250, 1000, 4000]
    means = np.array([[0.9, 0.45, 0.225], [0.9, 0.5, 0.2], [0.3, 0.2, 0.1], [0.9, 0.8, 0.7]])
    lower, upper = crossing_bounds(means, np.array([0.45, 0.5, 0.5, 0.5]), budgets)
    assert lower[:2].tolist() == [1000, 1000] and upper[:2].tolist() == [1000, 1000]   # lands on a budget
    assert (lower[2], upper[2]) == (0, 250) and (lower[3], upper[3]) == (4000, math.inf)
    lower, upper = crossing_bounds([[0.4]], [0.5], [1000])                   # one budget
    assert (lower[0], upper[0]) == (0, 1000)


def test_seeds_widen_the_intervals_and_one_seed_resamples_shapes_only(tmp_path):
    noisy = dict(ROWS, full=lambda b, s: 0.9 * C * (b / 250) ** -0.5 * (1 + 0.1 * (s - 1)))
    many = summarise_budget(read_sweep(_sweep(tmp_path / "many", noisy)), None, (0.675,), n_boot=300)
    one = summarise_budget(read_sweep(_sweep(tmp_path / "one", noisy, seeds=(0,))), None, (0.675,), n_boot=300)
    e_many, e_one = many.entry("full", 1000), one.entry("full", 1000)
    assert e_many["n_seeds"] == 3 and e_many["metrics"]["chamfer_l1"]["resampled"] == "shapes and seeds"
    assert e_one["n_seeds"] == 1 and e_one["metrics"]["chamfer_l1"]["resampled"] == "shapes"
    assert e_many["kid"]["std"] == 0 and e_many["kid"]["per_seed"] == [0.001] * 3
    c_many, c_one = many.quality[0.675]["rows"]["full"], one.quality[0.675]["rows"]["full"]
    assert c_one["low"]["value"] == pytest.approx(c_one["high"]["value"])     # seed 0 alone: a power law
    assert c_many["high"]["value"] - c_many["low"]["value"] > 50               # the seeds disagree
    assert c_many["steps"]["value"] == pytest.approx(500)                     # their mean is the law


def test_a_row_missing_at_a_budget_is_reported_missing_and_its_crossing_uses_the_others(tmp_path):
    folders = _sweep(tmp_path)
    folders[250] = _folder(tmp_path / "more", 250, {"coarse": ROWS["coarse"], "full": ROWS["full"],
                                                    "diffusion": power(2.0, 0.5)})
    s = summarise_budget(read_sweep(folders), ["full", "diffusion"], (0.675,), n_boot=200)
    assert s.entry("diffusion", 1000) == {"row": "diffusion", "steps": 1000, "run": False}
    d = s.quality[0.675]["rows"]["diffusion"]
    assert d["steps"] == {"value": None, "censored": ">", "lower": 250.0, "upper": None}
    assert s.entry("diffusion", 250)["vs_full"]["chamfer_l1"]["excludes_zero"]


def test_the_report_says_what_it_resampled_and_keeps_every_number(tmp_path):
    summary = write_budget(_sweep(tmp_path, history=True), tmp_path / "out", fractions=(1.0, 0.675), n_boot=200,
                           provenance="Made by `dg3dlab budget` at commit abc.")
    text = (tmp_path / "out" / "budget.md").read_text()
    assert "interval (200 resamples) over shapes and the row's seeds" in text
    assert "each drawing the shapes once, the same for every row, budget and the coarse input" in text
    assert "interpolated linearly in log(steps)" in text and "Censored, not a number" in text
    assert "last step's weights, no EMA — the same for every row" in text
    assert "| `full` | 0.675 × coarse = 0.0096 | 500 [500, 500] | 0 % / 0 % | – |" in text
    assert "| `no-tm` | 0.675 × coarse = 0.0096 | > 4000 [> 4000, > 4000] | 0 % / 100 % | ≥ 8.00" in text
    assert "| `cross-attn` | 1000 | 3 |" in text and "worse +0.00" in text   # the call first
    assert text.rstrip().endswith("Made by `dg3dlab budget` at commit abc.")
    stored = json.loads((tmp_path / "out" / "budget.json").read_text())
    assert stored["ema_decay"] == [None]
    assert stored["n_boot"] == 200 and stored["budgets"] == [250, 1000, 4000]
    assert stored["sources"]["1000"]["command"] == "dg3dlab ablate --steps 1000"
    assert stored["sources"]["1000"]["commit"] == "abc1234" and "shapes" in stored["resampled"]["metrics"]
    assert stored["curves"]["rows"]["full"]["steps"] == 4000 and stored["curves"]["rows"]["full"]["train_loss"]
    assert summary.curves["rows"]["full"]["latent_mse_ratio"][0] == {"step": 50, "mean": 1 - 50 / 8000,
                                                                     "min": 1 - 50 / 8000, "max": 1 - 50 / 8000}
    for name in ("budget.png", "budget-curves.png"):
        assert (tmp_path / "out" / name).stat().st_size > 10_000


def test_mismatched_folders_are_refused_and_a_code_version_only_warns(tmp_path):
    folders = _sweep(tmp_path)
    folders[4000] = _folder(tmp_path / "v2", 4000, {"full": ROWS["full"]}, code="v2")
    s = summarise_budget(read_sweep(folders), None, (0.675,), n_boot=50)
    assert any("different code versions" in w for w in s.warnings)
    for kw, what in (({"protocol": "local"}, "protocol"), ({"vae": "cd" * 32}, "vae_sha256"),
                     ({"eval_seed": 1}, "evaluation")):
        bad = {**folders, 4000: _folder(tmp_path / what, 4000, {"full": ROWS["full"]}, **kw)}
        with pytest.raises(UsageError, match=f"has {what}"):
            read_sweep(bad)
    with pytest.raises(UsageError, match="trained 1000 steps, not 4000"):
        read_sweep({4000: folders[1000]})


def _one_error_line(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dg3dlab: error: "), err
    return err[0]


def test_the_command_writes_the_report_and_refuses_bad_input_in_one_line(tmp_path, capsys):
    folders = _sweep(tmp_path)
    froms = [a for b, f in folders.items() for a in ("--from", f"{b}={f}")]
    out = tmp_path / "report"
    assert main(["budget", *froms, "--rows", "coarse,full,no-tm", "--quality", "1.0,0.675", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| `full` | 0.675 × coarse = 0.0096 | 500 [500, 500]" in printed and "cross-attn" not in printed
    assert sorted(p.name for p in out.iterdir()) == ["budget-curves.png", "budget.json", "budget.md", "budget.png"]
    (tmp_path / "empty").mkdir()
    for name, text, message in (("broken", "{", "unreadable result"), ("other", "{}", "not an ablation result")):
        run = tmp_path / name / "runs" / "full-s0"
        run.mkdir(parents=True)
        run.joinpath("result.json").write_text(text)
        (tmp_path / name / "manifest.json").write_text("{}")
        assert message in _one_error_line(capsys, ["budget", "--from", f"250={tmp_path / name}", "--out", str(out)])
    assert "no manifest.json" in _one_error_line(capsys, ["budget", "--from", f"250={tmp_path / 'empty'}",
                                                           "--out", str(out)])
    assert "trained 250 steps, not 1000" in _one_error_line(
        capsys, ["budget", "--from", f"1000={folders[250]}", "--out", str(out)])
    assert "no folder has row(s) nope" in _one_error_line(capsys, ["budget", *froms, "--rows", "full,nope",
                                                                    "--out", str(out)])
    assert "its own number of steps" in _one_error_line(
        capsys, ["budget", "--from", f"250={folders[250]}", "--from", f"250={folders[250]}", "--out", str(out)])
    local = _folder(tmp_path / "local", 1000, {"full": ROWS["full"]}, protocol="local")
    assert "has protocol local" in _one_error_line(
        capsys, ["budget", "--from", f"250={folders[250]}", "--from", f"1000={local}", "--out", str(out)])
    for bad, message in ((f"many={folders[250]}", "must be its training steps"), (f"0={folders[250]}", "positive"),
                         (f"250={tmp_path / 'nowhere'}", "is not a folder")):
        with pytest.raises(SystemExit) as exit_info:
            main(["budget", "--from", bad, "--out", str(out)])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["budget", "--from", f"250={folders[250]}", "--quality", "0.8,-1", "--out", str(out)])
    assert "positive numbers" in capsys.readouterr().err
