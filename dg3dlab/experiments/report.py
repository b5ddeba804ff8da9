"""The ablation's report: ablation.json / .csv / .md beside bar and convergence plots.

Numbers across seeds: mean, sample standard deviation (0 for one seed) and every seed's value.
A row's difference from ``full`` (``vs_full``) is the mean over seeds and shapes with a 95 %
percentile-bootstrap interval that resamples the shapes (the same for both rows) and each row's
training seeds on its own (:mod:`dg3dlab.experiments.versus`); each interval records what it
resampled (``resampled``, ``n_seeds``). A seed-free row (``coarse``, ``no-train``: every seed reuses
the first seed's result) is one run.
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
from dg3dlab.experiments.frechet import kid_label_of, load_features
from dg3dlab.experiments.versus import (NO_INTERVAL, REFERENCE_ROW, SHAPES, SHAPES_AND_PAIRED_SEEDS,
                                        compare_to_reference, kid_without_interval, paper_inference_vs_ours)
from dg3dlab.metrics import KEYS, LABELS

METRICS = KEYS + ("fd",)
LOWER_IS_BETTER = {"chamfer_l1", "chamfer_l2", "fd", "kid"}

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


def _paper_inference_summary(rs: list[dict], metrics: tuple[str, ...]) -> dict:
    """``full`` at the paper's inference settings: those settings, each metric's statistics over
    seeds, and the difference (paper's − ours) of every per-shape metric with its 95 % interval
    over shapes and seeds (:func:`~dg3dlab.experiments.versus.paper_inference_vs_ours`)."""
    paper = [r["metrics_paper_inference"] for r in rs]
    return {"settings": rs[0]["paper_inference"],
            "metrics": {k: _stats([m[k] for m in paper]) for k in metrics if k in paper[0]},
            "vs_ours": paper_inference_vs_ours(rs)}


def _row_summary(row: str, rs: list[dict], seeds: list[int], metrics: tuple[str, ...], target: float,
                 vs_full: dict | None) -> dict:
    """One row of ablation.json from its results ``rs`` (one per seed)."""
    extra = {}
    if all("metrics_paper_inference" in r for r in rs):   # full at the paper's settings
        extra["paper_inference"] = _paper_inference_summary(rs, metrics)
    return {
        "name": row, "seeds": list(seeds), **extra,
        "vs_full": vs_full,
        "metrics": {k: _stats([r["metrics"][k] for r in rs]) for k in metrics},
        "failures": int(sum(r["metrics"]["failures"] for r in rs)),
        "curve": _mean_curve([r["curve"] for r in rs]),
        "train_seconds": float(np.mean([r["train_seconds"] for r in rs])),
        "seconds": float(np.mean([r["seconds"] for r in rs])),
        "steps_to_target": [steps_to_target(r["curve"], target) for r in rs] if rs[0]["curve"] else [],
        "paper_fid": PAPER_FID.get(row),
    }


def _mean_hits(row: dict | None) -> float | None:
    """A row's steps to target averaged over seeds; None when a seed never got there (or no curve)."""
    hits = (row or {}).get("steps_to_target") or []
    return float(np.mean(hits)) if hits and all(h is not None for h in hits) else None


def _efficiency_ratios(by_name: dict, budget: int) -> tuple[dict, dict]:
    """The ``cross-attn`` / ``full`` and ``no-tm`` / ``full`` steps-to-target ratios, and for a row
    that never reaches the target within ``budget`` steps a lower bound of its ratio instead."""
    ratios, lower_bounds = {}, {}
    for other in ("cross-attn", "no-tm"):
        if other not in by_name or "full" not in by_name:
            continue   # a suite without the row has no ratio to give, not one "not reached"
        a, b = _mean_hits(by_name[other]), _mean_hits(by_name["full"])
        ratios[f"{other}/full"] = a / b if a is not None and b else None
        hits = by_name[other].get("steps_to_target")
        if a is None and b and hits:
            # a seed that never got there needs more than the whole budget
            lower_bounds[f"{other}/full"] = float(np.mean([budget if h is None else h for h in hits])) / b
    return ratios, lower_bounds


def summarise_ablation(results: dict, rows: list[str], seeds: list[int], cfg, identity: dict,
                       preset: str | None, features=None) -> dict:
    """The ablation.json dict of ``results`` {(row, seed): result}: per row every metric's mean,
    sample std and per-seed values, failures, the mean curve, times, steps to target and the
    paper's FID; then the efficiency target and the steps-to-target ratios (or lower bounds)."""
    any_result = next(iter(results.values()))
    target = (1 - cfg.improvement) * any_result["curve_coarse_chamfer_l1"]
    metrics = METRICS + (("kid",) if all("kid" in r["metrics"] for r in results.values()) else ())
    versus = compare_to_reference(results, rows, seeds, features)
    out_rows = [_row_summary(row, [results[(row, s)] for s in seeds], seeds, metrics, target,
                             versus.get(row)) for row in rows]
    ratios, lower_bounds = _efficiency_ratios({r["name"]: r for r in out_rows}, cfg.steps)
    return {"preset": preset, "config": identity["config"], "vae_sha256": identity["vae_sha256"],
            "data": identity["data"], "fd_label": identity["features"], "seeds": list(seeds),
            "protocol": identity["config"].get("protocol") or "as configured",
            "evaluation": any_result.get("eval_split"), "inference": any_result.get("inference"),
            "code_version": identity.get("code_version"), "metric_keys": list(metrics),
            "ema_decay": ema_of(results.values()),
            "rows": out_rows,
            "efficiency": {"target_chamfer_l1": target, "improvement": cfg.improvement,
                           "curve_coarse_chamfer_l1": any_result["curve_coarse_chamfer_l1"],
                           "mean_steps_to_target": {r["name"]: _mean_hits(r) for r in out_rows
                                                    if r["steps_to_target"]},
                           "ratios": ratios, "ratio_lower_bounds": lower_bounds}}


def _fmt(stat: dict, digits: int) -> str:
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def _delta(row: dict, key: str, digits: int) -> str:
    """'−0.0021 [−0.0030, −0.0012] ≠' — the paired difference vs full, ≠ where its interval
    excludes 0; '' for full itself or when not computed."""
    d = (row.get("vs_full") or {}).get(key)
    if not d:
        return ""
    if d.get("resolvable") is False:
        return f"{d['estimate']:+.{digits}f} (one shape, one run: no interval)"
    if d.get("low") is None:
        return f"{d['estimate']:+.{digits}f} (no interval)"
    mark = " **≠**" if d["excludes_zero"] else ""
    return f"{d['estimate']:+.{digits}f} [{d['low']:+.{digits}f}, {d['high']:+.{digits}f}]{mark}"


#: decimals of a metric in the tables (3 for any other)
DIGITS = {"chamfer_l1": 4, "chamfer_l2": 5, "fd": 2, "kid": 4}


def _main_table(summary: dict, kid_label: str | None) -> list[str]:
    """The main table's lines: CD-L1, F@0.01, FD (and KID when ``kid_label``) as mean ± std over
    seeds with each row's Δ vs ``full``, the paper's FID and the steps to target per seed."""
    head = ["row", "CD-L1 ↓", "Δ CD-L1 vs full", "F@0.01 ↑", "Δ F@0.01 vs full", f"{summary['fd_label']} ↓"]
    if kid_label:
        head += [f"{kid_label} ↓", f"Δ {kid_label} vs full"]
    head += ["paper FID (paper's figure)", "steps to target"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in summary["rows"]:
        m = r["metrics"]
        cells = [f"`{r['name']}`", _fmt(m["chamfer_l1"], 4), _delta(r, "chamfer_l1", 4),
                 _fmt(m["fscore"], 3), _delta(r, "fscore", 3), _fmt(m["fd"], 2)]
        if kid_label:
            cells += [_fmt(m["kid"], 4), _delta(r, "kid", 4)]
        cells += ["" if r["paper_fid"] is None else f"{r['paper_fid']:.2f}",
                  ", ".join("–" if h is None else str(h) for h in r["steps_to_target"])]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _other_metrics_table(summary: dict) -> list[str]:
    """The second table's lines: every other per-shape metric with its Δ vs ``full``, and the
    training seconds (an empty cell for a row that does not train)."""
    others = [k for k in KEYS if k not in ("chamfer_l1", "fscore")]
    lines = ["| row | " + " | ".join(f"{LABELS[k]}" for k in others) + " | train s |",
             "|" + "---|" * (len(others) + 2)]
    for r in summary["rows"]:
        cells = [f"{_fmt(r['metrics'][k], DIGITS.get(k, 3))} {_delta(r, k, DIGITS.get(k, 3))}".strip()
                 for k in others]
        train = f" {r['train_seconds']:.1f} " if r["train_seconds"] else " "
        lines.append(f"| `{r['name']}` | " + " | ".join(cells) + f" |{train}|")
    return lines


def _paper_inference_table(summary: dict, r: dict) -> list[str]:
    """The lines comparing row ``r`` at the paper's inference settings with ours (Δ paired over shapes)."""
    pi, st, ours = r["paper_inference"], r["paper_inference"]["settings"], summary["inference"]
    vs_ours = {"vs_full": pi["vs_ours"]}
    over = "shapes"
    if pi["vs_ours"]["chamfer_l1"].get("resampled") == SHAPES_AND_PAIRED_SEEDS:
        over = "shapes and seeds (each seed's model at both settings: one draw of seeds for both)"
    return ["", f"`{r['name']}` at the paper's inference settings (noise level {st['noise_level']}, "
                f"guidance {st['guidance']}) beside ours (noise level {ours['noise_level']}, guidance "
                f"{ours['guidance']}); Δ = paper's − ours with its 95 % interval, resampling {over}:",
            "", f"| settings | CD-L1 ↓ | F@0.01 ↑ | {summary['fd_label']} ↓ |", "|---|---|---|---|",
            f"| ours | {_fmt(r['metrics']['chamfer_l1'], 4)} | {_fmt(r['metrics']['fscore'], 3)} | "
            f"{_fmt(r['metrics']['fd'], 2)} |",
            f"| paper's | {_fmt(pi['metrics']['chamfer_l1'], 4)} | {_fmt(pi['metrics']['fscore'], 3)} | "
            f"{_fmt(pi['metrics']['fd'], 2)} |",
            f"| Δ | {_delta(vs_ours, 'chamfer_l1', 4)} | {_delta(vs_ours, 'fscore', 3)} | |"]


def _ratio_text(eff: dict) -> str:
    """The efficiency ratios as text: a value, a lower bound "(not reached)", or "not reached"."""
    def one(k, v):
        if v is not None:
            return f"{k} = {v:.2f}"
        bound = eff.get("ratio_lower_bounds", {}).get(k)
        return f"{k} > {bound:.2f} (not reached)" if bound else f"{k}: not reached"
    return ", ".join(one(k, v) for k, v in eff["ratios"].items()) or "none (no cross-attn or no-tm row)"


def _delta_text(summary: dict, kid_label: str | None) -> str:
    """How the Δ columns were made: what their intervals resampled, from the intervals' records."""
    deltas = [r["vs_full"] for r in summary["rows"] if r.get("vs_full")]
    seeds = any(d[k].get("resampled", SHAPES) != SHAPES for d in deltas for k in KEYS if k in d)
    if seeds:
        text = ("Δ: the row minus `full`, mean over seeds and shapes, and its 95 % percentile-bootstrap "
                "interval over shapes and seeds: each resample draws the shapes (the same for both rows) "
                "and each row's training seeds on its own, so training noise is in the interval "
                "(a seed-free row, `coarse` or `no-train`, is one run)")
    else:
        text = ("Δ: the row minus `full`, mean over shapes, and its 95 % percentile-bootstrap interval "
                "over shapes (one run per row)")
    kids = [d["kid"] for d in deltas if "kid" in d]
    if kid_label and kids:
        if any(k.get("resampled") == NO_INTERVAL for k in kids):
            text += (f"; a {kid_label} Δ marked \"no interval\" is the difference of the seed means alone: "
                     "an interval over shapes and seeds needs each run's render features, which are not "
                     "kept with the stored results, and one over shapes alone would leave the training "
                     "noise out, so none is given and no direction is called")
        else:
            text += f"; {kid_label}'s Δ resamples shape sets {'and seeds ' if seeds else ''}the same way"
    return text + "."


def ema_of(results) -> list:
    """The distinct weight-EMA decays of the trained runs among ``results`` (their ``result.json``
    dicts), from each row's flow-training config; None for a trainer that kept no average."""
    decays = {(r.get("identity") or {}).get("flow_config", {}).get("ema_decay")
              for r in results if "flow_config" in (r.get("identity") or {})}
    return sorted(decays, key=lambda d: -1.0 if d is None else d)


def weights_text(decays: list) -> str:
    """Which weights the trained rows were scored with, from their EMA decays (:func:`ema_of`)."""
    if len(decays) > 1:
        return ("Weights: the trained rows differ in their weight EMA ("
                + ", ".join("none" if d is None else f"decay {d:g}" for d in decays) + ").")
    if not decays:
        return ""
    if decays[0] is None:
        return ("Weights: every trained row is scored with its last step's weights, no EMA — the same "
                "for every row.")
    return f"Weights: every trained row is scored with its EMA average (decay {decays[0]:g}), the same for every row."


def _reading_notes(summary: dict, kid_label: str | None) -> list[str]:
    """The closing lines: the protocol, the evaluation set, how to read Δ and ≠, and the efficiency."""
    fd, eff = summary["fd_label"], summary["efficiency"]
    ev = summary.get("evaluation") or {}
    where = (f"{ev.get('n_shapes', summary['config']['eval_shapes'])} shapes of "
             f"{ev.get('root', 'the held-out split')} (split: {ev.get('split') or 'all pairs'})" if ev
             else f"{summary['config']['eval_shapes']} shapes of the held-out split")   # a record older than these fields
    image_metrics = f"{fd} and {kid_label}" if kid_label else fd
    if eff["improvement"] == 0:
        target = "(the coarse input's own CD), "
    else:
        target = f"(coarse improved by {eff['improvement']:.0%}), "
    return ["", f"Protocol: {summary.get('protocol', 'as configured')}. Evaluated on {where}. "
            f"Values: mean ± sample std over {len(summary['seeds'])} seed(s) (training noise). "
            f"{_delta_text(summary, kid_label)} {weights_text(summary.get('ema_decay', []))} "
            "**≠** marks an interval that excludes 0 — only there does a row differ from `full`. "
            f"↓ for CD, {image_metrics}, ↑ otherwise. The paper's FID "
            "(Table 2, 350 Objaverse objects, ~100k steps) is quoted for direction only.",
            f"Steps to target: first evaluated step with curve CD-L1 ≤ {eff['target_chamfer_l1']:.4f} "
            f"{target}per seed (– = not within {summary['config']['steps']} steps). "
            f"Ratios: {_ratio_text(eff)}."]


def markdown_table(summary: dict) -> str:
    """ablation.md: the main table (CD-L1, F@0.01, FD, KID: mean ± std over seeds, and each row's
    difference against ``full`` with its 95 % interval over shapes and seeds), the other metrics,
    ``full`` at the paper's inference settings, then how to read it and the efficiency ratios."""
    kid_label = kid_label_of(summary["fd_label"]) if "kid" in summary.get("metric_keys", []) else None
    lines = _main_table(summary, kid_label) + [""] + _other_metrics_table(summary)
    for r in summary["rows"]:
        if r.get("paper_inference"):
            lines += _paper_inference_table(summary, r)
    lines += _reading_notes(summary, kid_label)
    return "\n".join(lines) + "\n"


def csv_table(summary: dict) -> str:
    """ablation.csv: one line per row with every metric's mean and std, the paper's FID, training
    seconds and the per-seed steps to target."""
    buf = io.StringIO()
    w = csv.writer(buf)
    keys = summary.get("metric_keys", list(METRICS))
    w.writerow(["row"] + [f"{k}_{s}" for k in keys for s in ("mean", "std")]
               + [f"{k}_vs_full_{s}" for k in keys for s in ("estimate", "low", "high")]
               + ["paper_fid", "train_seconds", "steps_to_target"])
    for r in summary["rows"]:
        vs = r.get("vs_full") or {}
        w.writerow([r["name"]] + [f"{r['metrics'][k][s]:.6g}" for k in keys for s in ("mean", "std")]
                   + [f"{vs[k][s]:.6g}" if vs.get(k, {}).get(s) is not None else "" for k in keys
                      for s in ("estimate", "low", "high")]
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


def _stored_features(out: Path, rows: list[str], seeds: list[int], results: dict | None = None) -> dict | None:
    """The render features the rows stored ({(row, seed): (V, N, D), "fine": (V, N, D)}), or None
    when the fine shapes' are missing (a result made before features were kept). A seed-free row's
    other seeds (``reused_from_seed`` in its result) share the features of the seed it came from."""
    def load(path):
        stored = load_features(path)
        return None if stored is None else stored.features

    fine = load(Path(out) / "fine_features.npz")
    if fine is None:
        return None
    found = {"fine": fine}
    for row in rows:
        for seed in seeds:
            source = ((results or {}).get((row, seed)) or {}).get("reused_from_seed", seed)
            f = load(Path(out) / "runs" / f"{row}-s{source}" / "features.npz")
            if f is not None and f.shape[:2] == fine.shape[:2]:
                found[(row, seed)] = f
    return found


def write_report(out: Path, results: dict, rows: list[str], seeds: list[int], cfg, identity: dict,
                 preset: str | None) -> dict:
    """Write ablation.{json,csv,md}, bars.png and curves.png into ``out``; returns the summary
    (:func:`summarise_ablation`). Where the render features are gone, a row's KID Δ is the
    difference of seed means, without an interval (:func:`kid_without_interval`)."""
    summary = summarise_ablation(results, rows, seeds, cfg, identity, preset,
                                 _stored_features(out, rows, seeds, results))
    kid_without_interval(summary)
    atomic_write_text(out / "ablation.json", json.dumps(summary, indent=1))
    atomic_write_text(out / "ablation.csv", csv_table(summary))
    atomic_write_text(out / "ablation.md", markdown_table(summary))
    plot_bars(summary, out / "bars.png")
    plot_curves(summary, out / "curves.png")
    return summary
