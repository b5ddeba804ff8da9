"""The ablation's report: ablation.json / .csv / .md beside bar and convergence plots.

Numbers across seeds: mean, sample standard deviation (0 for one seed) and every seed's value.
The efficiency measure: for each trained row and seed, the first evaluated step whose curve
Chamfer-L1 reaches (1 − improvement) · CD(coarse) on the curve shapes (None: not within the
budget); the report gives the ``cross-attn`` / ``full`` and ``no-tm`` / ``full`` ratios. The
paper's FID of each row (:data:`PAPER_FID`) is quoted beside ours for direction only.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from dg3dlab.core.atomic import atomic_path, atomic_write_text
from dg3dlab.metrics import KEYS, LABELS

METRICS = KEYS + ("fd",)
LOWER_IS_BETTER = {"chamfer_l1", "chamfer_l2", "fd"}

# Paper Table 2 (FID ↓, 350 Objaverse objects, ~100k training steps on 40k objects).
PAPER_FID = {"coarse": 20.33, "no-tm": 19.79, "no-image": 21.31, "no-noise-aug": 17.98,
             "cross-attn": 23.92, "sort": 20.58, "no-train": 24.22, "full": 19.32}


def _stats(values: list[float]) -> dict:
    v = np.asarray(values, float)
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
            "per_seed": [float(x) for x in v]}


def steps_to_target(curve: list[dict], target: float) -> int | None:
    """The first step of ``curve`` ({"step", "chamfer_l1"} points) with Chamfer-L1 ≤ ``target``,
    or None if it never gets there."""
    for point in curve:
        if point["chamfer_l1"] <= target:
            return int(point["step"])
    return None


def _mean_curve(curves: list[list[dict]]) -> list[dict]:
    if not curves or not curves[0]:
        return []
    steps = [p["step"] for p in curves[0]]
    out = []
    for i, step in enumerate(steps):
        vals = [c[i]["chamfer_l1"] for c in curves if i < len(c)]
        out.append({"step": step, "chamfer_l1": float(np.mean(vals)),
                    "min": float(np.min(vals)), "max": float(np.max(vals))})
    return out


def summarise_ablation(results: dict, rows: list[str], seeds: list[int], cfg, identity: dict,
                       preset: str | None) -> dict:
    """The ablation.json dict of ``results`` {(row, seed): result}: per row every metric's mean,
    sample std and per-seed values, failures, the mean curve, times, steps to target and the
    paper's FID; then the efficiency target and the steps-to-target ratios (or lower bounds)."""
    any_result = next(iter(results.values()))
    target = (1 - cfg.improvement) * any_result["curve_coarse_chamfer_l1"]
    out_rows = []
    for row in rows:
        rs = [results[(row, s)] for s in seeds]
        hits = [steps_to_target(r["curve"], target) for r in rs] if rs[0]["curve"] else []
        out_rows.append({
            "name": row, "seeds": list(seeds),
            "metrics": {k: _stats([r["metrics"][k] for r in rs]) for k in METRICS},
            "failures": int(sum(r["metrics"]["failures"] for r in rs)),
            "curve": _mean_curve([r["curve"] for r in rs]),
            "train_seconds": float(np.mean([r["train_seconds"] for r in rs])),
            "seconds": float(np.mean([r["seconds"] for r in rs])),
            "steps_to_target": hits,
            "paper_fid": PAPER_FID.get(row),
        })
    by_name = {r["name"]: r for r in out_rows}

    def mean_hits(name):
        hits = by_name.get(name, {}).get("steps_to_target") or []
        return float(np.mean(hits)) if hits and all(h is not None for h in hits) else None

    # A row that never reaches the target within the budget still bounds its ratio from below.
    ratios, lower_bounds = {}, {}
    for other in ("cross-attn", "no-tm"):
        a, b = mean_hits(other), mean_hits("full")
        ratios[f"{other}/full"] = a / b if a is not None and b else None
        hits = by_name.get(other, {}).get("steps_to_target")
        if a is None and b and hits:
            # a seed that never got there needs more than the whole budget
            lower_bounds[f"{other}/full"] = float(np.mean([cfg.steps if h is None else h for h in hits])) / b
    return {"preset": preset, "config": identity["config"], "vae_sha256": identity["vae_sha256"],
            "data": identity["data"], "fd_label": identity["features"], "seeds": list(seeds),
            "rows": out_rows,
            "efficiency": {"target_chamfer_l1": target, "improvement": cfg.improvement,
                           "curve_coarse_chamfer_l1": any_result["curve_coarse_chamfer_l1"],
                           "mean_steps_to_target": {r["name"]: mean_hits(r["name"]) for r in out_rows
                                                    if r["steps_to_target"]},
                           "ratios": ratios, "ratio_lower_bounds": lower_bounds}}


def _fmt(stat: dict, digits: int) -> str:
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def markdown_table(summary: dict) -> str:
    """ablation.md: one line per row (mean ± std of every metric, the paper's FID, training
    seconds, steps to target per seed), then how to read it and the efficiency ratios."""
    fd = summary["fd_label"]
    digits = {"chamfer_l1": 4, "chamfer_l2": 5, "fd": 2}
    head = ["row"] + [LABELS.get(k, fd) for k in METRICS] + ["paper FID", "train s", "steps to target"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in summary["rows"]:
        hits = r["steps_to_target"]
        hit = "" if not hits else ", ".join("–" if h is None else str(h) for h in hits)
        cells = [f"`{r['name']}`"] + [_fmt(r["metrics"][k], digits.get(k, 3)) for k in METRICS]
        cells += ["" if r["paper_fid"] is None else f"{r['paper_fid']:.2f}",
                  f"{r['train_seconds']:.1f}" if r["train_seconds"] else "", hit]
        lines.append("| " + " | ".join(cells) + " |")
    eff = summary["efficiency"]
    def ratio_text(k, v):
        if v is not None:
            return f"{k} = {v:.2f}"
        bound = eff.get("ratio_lower_bounds", {}).get(k)
        return f"{k} > {bound:.2f} (not reached)" if bound else f"{k}: not reached"

    ratio = ", ".join(ratio_text(k, v) for k, v in eff["ratios"].items())
    n_seeds = len(summary["seeds"])
    lines += ["", f"mean ± sample std over {n_seeds} seed(s); ↓ for CD and {fd}, ↑ otherwise. "
              f"{fd} is ours on {summary['config']['eval_shapes']} held-out shapes; the paper's FID "
              "(Table 2, 350 Objaverse objects, ~100k steps) is quoted beside it for direction only.",
              f"Steps to target: first evaluated step with curve CD-L1 ≤ {eff['target_chamfer_l1']:.4f} "
              + ("(the coarse input's own CD), " if eff["improvement"] == 0 else
                 f"(coarse improved by {eff['improvement']:.0%}), ")
              + f"per seed (– = not within "
              f"{summary['config']['steps']} steps). Ratios: {ratio}."]
    return "\n".join(lines) + "\n"


def csv_table(summary: dict) -> str:
    """ablation.csv: one line per row with every metric's mean and std, the paper's FID, training
    seconds and the per-seed steps to target."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["row"] + [f"{k}_{s}" for k in METRICS for s in ("mean", "std")]
               + ["paper_fid", "train_seconds", "steps_to_target"])
    for r in summary["rows"]:
        w.writerow([r["name"]] + [f"{r['metrics'][k][s]:.6g}" for k in METRICS for s in ("mean", "std")]
                   + ["" if r["paper_fid"] is None else r["paper_fid"], f"{r['train_seconds']:.1f}",
                      " ".join("" if h is None else str(h) for h in r["steps_to_target"])])
    return buf.getvalue()


def plot_bars(summary: dict, path: Path) -> None:
    """bars.png at ``path``: a panel per metric (CD-L1, F-score, normal consistency, IoU, FD), each
    row's mean with its std over seeds as error bar; written atomically."""
    from matplotlib.figure import Figure

    shown = ("chamfer_l1", "fscore", "normal_consistency", "iou", "fd")
    names = [r["name"] for r in summary["rows"]]
    fig = Figure(figsize=(3.2 * len(shown), 3.6))
    axes = fig.subplots(1, len(shown))
    colours = ["#888888" if n in ("coarse", "no-train") else "#d95f02" if n == "full" else "#1b9e77"
               for n in names]
    for ax, key in zip(axes, shown):
        means = [r["metrics"][key]["mean"] for r in summary["rows"]]
        stds = [r["metrics"][key]["std"] for r in summary["rows"]]
        ax.bar(range(len(names)), means, yerr=stds, color=colours, capsize=3)
        ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=8)
        label = LABELS.get(key, summary["fd_label"])
        ax.set_title(f"{label} {'↓' if key in LOWER_IS_BETTER else '↑'}", fontsize=10)
        lo, hi = min(m - s for m, s in zip(means, stds)), max(m + s for m, s in zip(means, stds))
        pad = 0.15 * (hi - lo or abs(hi) or 1)
        ax.set_ylim(max(0, lo - pad) if key != "fd" else 0, hi + pad)
    fig.suptitle(f"ablation ({summary['preset'] or 'custom'}, {len(summary['seeds'])} seed(s)); "
                 "error bars: sample std over seeds", fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def plot_curves(summary: dict, path: Path) -> None:
    """curves.png at ``path``: curve Chamfer-L1 vs training step of each row (mean over seeds,
    min–max band; log scale) with the coarse input's and the target's levels; written atomically."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.2))
    ax = fig.subplots()
    for r in summary["rows"]:
        if not r["curve"]:
            continue
        steps = [p["step"] for p in r["curve"]]
        ax.plot(steps, [p["chamfer_l1"] for p in r["curve"]], marker="o", ms=3, label=r["name"],
                lw=2.5 if r["name"] == "full" else 1.2)
        ax.fill_between(steps, [p["min"] for p in r["curve"]], [p["max"] for p in r["curve"]], alpha=0.15)
    eff = summary["efficiency"]
    ax.axhline(eff["curve_coarse_chamfer_l1"], color="grey", ls="--", lw=1, label="coarse input")
    ax.axhline(eff["target_chamfer_l1"], color="black", ls=":", lw=1, label="target")
    ax.set_yscale("log")
    ax.set_xlabel("training step")
    ax.set_ylabel("Chamfer-L1 to fine (curve shapes) ↓")
    ax.set_title("convergence: mean over seeds (band: min–max)", fontsize=10)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    _save(fig, path)


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def write_report(out: Path, results: dict, rows: list[str], seeds: list[int], cfg, identity: dict,
                 preset: str | None) -> dict:
    """Write ablation.{json,csv,md}, bars.png and curves.png into ``out``; returns the summary
    (:func:`summarise_ablation`)."""
    summary = summarise_ablation(results, rows, seeds, cfg, identity, preset)
    atomic_write_text(out / "ablation.json", json.dumps(summary, indent=1))
    atomic_write_text(out / "ablation.csv", csv_table(summary))
    atomic_write_text(out / "ablation.md", markdown_table(summary))
    plot_bars(summary, out / "bars.png")
    plot_curves(summary, out / "curves.png")
    return summary
