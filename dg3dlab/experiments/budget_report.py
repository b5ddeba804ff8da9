"""The training-budget sweep's report (:mod:`dg3dlab.experiments.budget`): budget.json (every
number), budget.md (the row × budget table, the steps to each quality level and how they were
made), budget.png (CD-L1 against the budget) and budget-curves.png (the training curves at the
largest budget). Written by ``dg3dlab budget``.
"""

from __future__ import annotations

import json
from pathlib import Path

from dg3dlab.core.atomic import atomic_path, atomic_write_text
from dg3dlab.experiments.budget import (LEVEL, N_BOOT, QUALITY, RESAMPLED, BudgetSummary, read_sweep,
                                        summarise_budget)
from dg3dlab.experiments.frechet import kid_label_of
from dg3dlab.experiments.report import weights_text
from dg3dlab.experiments.table2 import direction
from dg3dlab.experiments.versus import REFERENCE_ROW

COLOURS = ("#d95f02", "#1b9e77", "#7570b3", "#e7298a", "#66a61e", "#e6ab02", "#a6761d", "#666666")


def _num(x: float, digits: int) -> str:
    return f"{x:.{digits}f}"


def _pct(share: float, digits: int | None = None) -> str:
    """"95 %": a share as a percentage (``digits`` decimals; None: as short as it goes)."""
    return f"{share * 100:g} %" if digits is None else f"{share * 100:.{digits}f} %"


def fraction_text(q: float) -> str:
    """A quality fraction as the tables print it: 1.0, 0.8, 0.75."""
    return f"{q:.1f}" if round(q, 1) == q else f"{q:g}"


def interval_text(rec: dict, digits: int) -> str:
    """"0.0097 [0.0091, 0.0102]": a mean with its interval."""
    return f"{_num(rec['estimate'], digits)} [{_num(rec['low'], digits)}, {_num(rec['high'], digits)}]"


def delta_text(rec: dict | None, key: str, digits: int) -> str:
    """"tie +0.0000 [-0.0001, +0.0001]" / "worse …" / "better …": the call first (tie where the
    interval includes 0), then the difference and its interval; "" without one."""
    if not rec:
        return ""
    return (f"{direction(rec, key)} {rec['estimate']:+.{digits}f} "
            f"[{rec['low']:+.{digits}f}, {rec['high']:+.{digits}f}]")


def bound_text(b: dict | None, digits: int = 0) -> str:
    """A value of :func:`~dg3dlab.experiments.budget.bounded` as text: "660", "≤ 250", "> 1000",
    "≥ 2.64", "480–660" or "undetermined"."""
    if b is None:
        return "–"
    f = (lambda x: _num(x, digits))
    c = b["censored"]
    if c is None:
        return f(b["value"])
    if c == "≤":
        return f"≤ {f(b['upper'])}"
    if c == "between":
        return f"{f(b['lower'])}–{f(b['upper'])}"
    if c == "unknown":
        return "undetermined"
    return f"{c} {f(b['lower'])}"


def _kid_text(kid: dict | None) -> str:
    return "–" if not kid else f"{kid['mean']:.5f} ± {kid['std']:.5f}"


def _main_table(s: BudgetSummary, kid_label: str) -> list[str]:
    head = ["row", "steps", "seeds", "CD-L1 ↓ [95 %]", "Δ CD-L1 vs full", "F@0.01 ↑ [95 %]",
            "Δ F@0.01 vs full", f"{kid_label} ↓ (± std)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    if s.coarse:
        c = s.coarse
        lines.append(f"| coarse input | any | 1 | {interval_text(c['metrics']['chamfer_l1'], 4)} |  | "
                     f"{interval_text(c['metrics']['fscore'], 3)} |  | {_kid_text(c['kid'])} |")
    for e in s.table:
        if not e["run"]:
            lines.append(f"| `{e['row']}` | {e['steps']} | – | not run at this budget |  |  |  |  |")
            continue
        vs, m = e["vs_full"] or {}, e["metrics"]
        cells = [f"`{e['row']}`", str(e["steps"]), str(e["n_seeds"]),
                 interval_text(m["chamfer_l1"], 4), delta_text(vs.get("chamfer_l1"), "chamfer_l1", 4),
                 interval_text(m["fscore"], 3), delta_text(vs.get("fscore"), "fscore", 3), _kid_text(e["kid"])]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _quality_table(s: BudgetSummary) -> list[str]:
    lines = ["| row | level (CD-L1) | steps to reach it [95 %] | resamples: reached by the smallest "
             "budget / never | steps ÷ full's [95 %] |", "|---|---|---|---|---|"]
    for q in s.quality.values():
        for row, c in q["rows"].items():
            r = c["ratio_to_full"]
            if r is None:
                ratio = "–"
            elif r["ratio"]["censored"] == "unknown":
                ratio = "undetermined (both censored)"
            else:
                ratio = f"{bound_text(r['ratio'], 2)} [{bound_text(r['low'], 2)}, {bound_text(r['high'], 2)}]"
            lines.append(f"| `{row}` | {fraction_text(q['fraction'])} × coarse = {q['level']:.4f} | "
                         f"{bound_text(c['steps'])} [{bound_text(c['low'])}, {bound_text(c['high'])}] | "
                         f"{_pct(c['at_smallest'], 0)} / {_pct(c['never'], 0)} | {ratio} |")
    return lines


def _caption(s: BudgetSummary, kid_label: str) -> str:
    ev = s.identity.get("evaluation") or {}
    seeds = sorted({e["n_seeds"] for e in s.table if e["run"]})
    return (f"Protocol {s.identity['protocol']}, VAE sha256 {s.identity['vae_sha256'][:12]}, "
            f"{s.identity['n_shapes']} test shapes of {ev.get('root')}; budgets {', '.join(map(str, s.budgets))} "
            f"steps, {'/'.join(map(str, seeds))} seed(s) per trained row. "
            f"{weights_text(s.ema_decay)} "
            f"CD-L1 and F@0.01: the mean over seeds and shapes with its {_pct(s.level)} percentile-bootstrap "
            f"interval ({s.n_boot} resamples) over {RESAMPLED['metrics']}. "
            f"Δ vs full: the row minus `full` at the same budget, resampling {RESAMPLED['vs_full']}; "
            "the call comes first — tie where the interval includes 0, else worse or better. The "
            "Δ intervals pair the shapes, so they can resolve a difference where the rows' own "
            "intervals, which carry the spread between shapes, overlap. "
            f"{kid_label}: {RESAMPLED['kid']}. With few seeds the seed level of a bootstrap sees only "
            "those runs, so the intervals under-state the training noise.")


def _quality_caption(s: BudgetSummary) -> str:
    return ("Steps to reach a level: the budget at which the seed-mean test CD-L1 first falls to the "
            "level (a fraction of the coarse input's CD-L1), CD-L1 interpolated linearly in log(steps) "
            "between the two budgets around the crossing. Censored, not a number: \"≤ smallest\" where "
            "the smallest budget already reaches it, \"> largest\" where the largest does not. "
            f"The {_pct(s.level)} interval: {s.n_boot} resamples, each drawing {RESAMPLED['steps_to_quality']}; "
            "its ends are empirical quantiles, and an end among censored resamples stays a bound. "
            "\"never\": the share of resamples that do not reach the level within the row's largest budget. "
            "Steps ÷ full's: the ratio of the two crossings in the same resamples (≥ or ≤ where one of "
            "them is censored; undetermined where both are censored the same way).")


def markdown(s: BudgetSummary, provenance: str = "") -> str:
    """budget.md: the row × budget table, the steps-to-quality table, what was resampled and how
    the crossing is interpolated and censored, the sources and any warnings."""
    kid_label = kid_label_of(s.identity.get("fd_label", "FD"))
    lines = _main_table(s, kid_label) + ["", _caption(s, kid_label), ""]
    if s.quality:
        lines += _quality_table(s) + ["", _quality_caption(s), ""]
    else:
        lines += ["No folder has a `coarse` row: no quality levels, no steps to reach them.", ""]
    for b, src in s.sources.items():
        calls = [src] + src["earlier_calls"]
        lines.append(f"- {b} steps: `{src['folder']}` — " + "; ".join(
            f"`{c['command']}` at commit {c['commit']}" for c in calls)
            + f" (code version {', '.join(src['code_versions'])}).")
    lines += [f"- Note: {w}." for w in s.warnings]
    if provenance:
        lines += ["", provenance]
    return "\n".join(lines) + "\n"


def budget_figure(s: BudgetSummary):
    """A matplotlib Figure: CD-L1 against the budget (log x; log y where the values span more
    than a factor 3), one line per row with its 95 % interval as error bars and band, the coarse
    input as a horizontal line (its interval shaded) and the quality levels dotted."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.2, 4.4))   # 792 px at the saved 110 dpi: fits a notebook output unscaled
    ax = fig.subplots()
    for i, row in enumerate(s.rows):
        es = [e for e in s.table if e["row"] == row and e["run"]]
        xs = [e["steps"] for e in es]
        cd = [e["metrics"]["chamfer_l1"] for e in es]
        colour, est = COLOURS[i % len(COLOURS)], [c["estimate"] for c in cd]
        err = [[e - c["low"] for e, c in zip(est, cd)], [c["high"] - e for e, c in zip(est, cd)]]
        ax.errorbar(xs, est, yerr=err, marker="o", color=colour, label=row,
                    lw=2.5 if row == REFERENCE_ROW else 1.4, capsize=3)
        ax.fill_between(xs, [c["low"] for c in cd], [c["high"] for c in cd], color=colour, alpha=0.12)
    if s.coarse:
        c = s.coarse["metrics"]["chamfer_l1"]
        ax.axhline(c["estimate"], color="grey", ls="--", lw=1.2, label="coarse input")
        ax.axhspan(c["low"], c["high"], color="grey", alpha=0.08)
    for q in s.quality.values():
        ax.axhline(q["level"], color="black", ls=":", lw=1)
        ax.annotate(f"{fraction_text(q['fraction'])} × coarse", (1.0, q["level"]),
                    xycoords=("axes fraction", "data"), xytext=(-4, 3), textcoords="offset points",
                    ha="right", fontsize=7)
    ax.set_xscale("log")
    low, high = ax.get_ylim()
    if low > 0 and high / low > 3:   # an order of magnitude apart (a row far off): log CD-L1
        from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter

        ax.set_yscale("log")
        ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
        ax.yaxis.set_minor_formatter(NullFormatter())
    ax.set_xticks(s.budgets, [str(b) for b in s.budgets])
    ax.minorticks_off()
    ax.set_xlim(s.budgets[0] / 1.3, s.budgets[-1] * 1.3)
    ax.set_xlabel("training budget (steps, log scale)")
    ax.set_ylabel("CD-L1 to fine, test shapes ↓")
    ax.set_title(f"CD-L1 against the training budget: mean over seeds and shapes\n"
                 f"(band: {_pct(s.level)} interval over shapes and seeds)", fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    return fig


def _band(ax, points: list[dict], colour: str, label: str, lw: float) -> None:
    steps = [p["step"] for p in points]
    ax.plot(steps, [p["mean"] for p in points], color=colour, label=label, lw=lw, marker="o", ms=2)
    ax.fill_between(steps, [p["min"] for p in points], [p["max"] for p in points], color=colour, alpha=0.15)


def curves_figure(s: BudgetSummary):
    """A matplotlib Figure of the training curves of each row at its largest budget (mean over
    seeds, band min–max): curve CD-L1 against step, and where the runs kept their training
    history the train loss and the latent-MSE ratio (refined / coarse) against step."""
    from matplotlib.figure import Figure

    rows = s.curves.get("rows", {})
    keys = [k for k in ("train_loss", "latent_mse_ratio") if any(k in r for r in rows.values())]
    fig = Figure(figsize=(5.6 * (1 + len(keys)), 4.2))
    axes = fig.subplots(1, 1 + len(keys), squeeze=False)[0]
    titles = {"curve_chamfer_l1": "curve CD-L1 (4 curve shapes) ↓", "train_loss": "train loss (smoothed)",
              "latent_mse_ratio": "latent MSE, refined / coarse ↓"}
    for ax, key in zip(axes, ["curve_chamfer_l1"] + keys):
        for i, row in enumerate(s.rows):
            if key in rows.get(row, {}):
                _band(ax, rows[row][key], COLOURS[i % len(COLOURS)], f"{row} ({rows[row]['steps']} steps)",
                      2.2 if row == REFERENCE_ROW else 1.2)
        ax.set_yscale("log")
        ax.set_xlabel("training step")
        ax.set_title(titles[key], fontsize=10)
    coarse = s.curves.get("coarse_curve_chamfer_l1")
    if coarse:
        axes[0].axhline(coarse, color="grey", ls="--", lw=1, label="coarse input")
    if "latent_mse_ratio" in keys:
        axes[-1].axhline(1.0, color="grey", ls="--", lw=1, label="coarse latent")
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    note = "" if keys else "\n(no training histories kept: no loss curves)"
    fig.suptitle(f"training curves at each row's largest budget: mean over seeds, band min–max{note}",
                 fontsize=9)
    fig.tight_layout()
    return fig


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")


def write_budget(folders: dict[int, str | Path], out, rows: list[str] | None = None, fractions=QUALITY,
                 n_boot: int = N_BOOT, level: float = LEVEL, provenance: str = "") -> BudgetSummary:
    """budget.json, budget.md, budget.png and budget-curves.png in ``out`` from the ablation folders
    {budget steps: folder}; ``provenance`` (the command and commit that made it) ends the markdown.
    Returns the summary (:func:`~dg3dlab.experiments.budget.summarise_budget`)."""
    summary = summarise_budget(read_sweep(folders), rows, tuple(fractions), n_boot, level)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "budget.json", json.dumps(
        {**summary.to_json(), "quality_fractions": list(fractions), "provenance": provenance},
        indent=1, allow_nan=False, ensure_ascii=False))
    atomic_write_text(out / "budget.md", markdown(summary, provenance))
    _save(budget_figure(summary), out / "budget.png")
    _save(curves_figure(summary), out / "budget-curves.png")
    return summary
