"""The training-budget sweep: ablation folders of one protocol, VAE and evaluation set, one per
training budget (e.g. 250, 1000 and 4000 steps), read side by side.

Per row × budget: the mean over seeds and test shapes of every per-shape metric with a 95 %
interval of that mean over shapes and seeds (:func:`~dg3dlab.experiments.stats.hierarchical_mean`),
its difference from ``full`` at the same budget (:func:`~dg3dlab.experiments.stats.hierarchical_bootstrap`),
and KID, a statistic of the whole set, as mean ± sample std over seeds. The coarse input (row
``coarse`` of any folder: it does not train, so one run stands for every budget) is the reference.

Steps to reach a quality: for a level q × CD-L1(coarse), the budget at which a row's seed-mean
test CD-L1 first falls to the level, CD-L1 interpolated linearly in log(steps) between the two
budgets around the crossing; censored where the smallest budget already reaches it ("≤ smallest")
or the largest does not ("> largest"). Its interval comes from resamples that each draw the shapes
once — the same for every row, every budget and the coarse input, whose mean on those shapes sets
the resample's level — and per row × budget its seeds with replacement, then recompute the
crossing; the ratio row / ``full`` of the crossings uses the same resamples.

A censored value is kept as the bounds it is known between (``lower`` ≤ value ≤ ``upper``: 0 and
the smallest budget, or the largest budget and ∞), so an interval endpoint that falls among
censored resamples stays a bound ("≤ 250", "> 4000") instead of becoming a made-up number.
Written out by :mod:`dg3dlab.experiments.budget_report`.
"""

from __future__ import annotations

import json
import math
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dg3dlab.core.errors import UsageError
from dg3dlab.experiments.report import ema_of
from dg3dlab.experiments.stats import (hierarchical_bootstrap, hierarchical_mean, means_at_draws,
                                       seed_spread, shape_draws)
from dg3dlab.experiments.versus import REFERENCE_ROW, SHAPES, SHAPES_AND_SEEDS, resolvable, run_seeds
from dg3dlab.metrics import KEYS

COARSE_ROW = "coarse"
QUALITY = (1.0, 0.8)   # levels as fractions of the coarse input's CD-L1: match it, 20 % better
N_BOOT = 1000
LEVEL = 0.95
_RUN = re.compile(r"^(?P<row>.+)-s(?P<seed>\d+)$")
_SWEEP_STREAM = 0xB0D6   # the seed draws of the crossing bootstrap, apart from the shape draws'


@dataclass
class SweepFolder:
    """One ablation folder of the sweep: its budget, manifest and every run's result (and
    training history, None where the run kept none), keyed (row, seed)."""

    steps: int
    folder: Path
    manifest: dict
    results: dict
    histories: dict
    rows: list[str]

    def runs(self, row: str) -> list[dict]:
        """The results of ``row``'s distinct runs (a seed-free row, e.g. ``coarse``: one)."""
        seeds = sorted(s for r, s in self.results if r == row)
        return [self.results[(row, s)] for s in run_seeds(self.results, row, seeds)]

    def run_seeds(self, row: str) -> list[int]:
        """The seeds of ``row``'s distinct runs."""
        return run_seeds(self.results, row, sorted(s for r, s in self.results if r == row))


@dataclass
class Sweep:
    """Folders of one protocol, VAE and evaluation set, by budget (ascending), with what they share
    (``identity``) and what they do not but may (``warnings``: code versions, other settings)."""

    folders: dict[int, SweepFolder]
    identity: dict
    warnings: list[str] = field(default_factory=list)

    @property
    def budgets(self) -> list[int]:
        """The budgets in training steps, ascending."""
        return sorted(self.folders)

    def rows(self) -> list[str]:
        """Every row of any folder, in the folders' order (smallest budget first)."""
        out: list[str] = []
        for b in self.budgets:
            out += [r for r in self.folders[b].rows if r not in out]
        return out


def _read_json(path: Path, what: str):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: unreadable {what} ({type(exc).__name__})") from None


def _checked(result: dict, path: Path) -> dict:
    """``result`` if it holds what a sweep reads, else a :class:`UsageError` naming ``path``."""
    try:
        int(result["identity"]["config"]["steps"]), result["identity"]["vae_sha256"]
        [s["chamfer_l1"] for s in result["metrics"]["per_shape"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"{path}: not an ablation result (no {exc})") from None
    return result


def read_folder(folder, steps: int) -> SweepFolder:
    """The ablation folder ``folder`` labelled ``steps``: its manifest.json and every
    ``runs/<row>-s<seed>/result.json`` (with ``refiner.history.json`` beside it when kept). A
    :class:`UsageError` when it is no ablation folder or its runs trained another number of steps."""
    folder = Path(folder)
    if not (folder / "manifest.json").is_file():
        raise UsageError(f"{folder}: no manifest.json, not an ablation folder "
                         f"(made by `dg3dlab ablate --steps {steps} --out {folder}`)")
    manifest = _read_json(folder / "manifest.json", "manifest")
    results, histories = {}, {}
    for path in sorted((folder / "runs").glob("*/result.json")):
        m = _RUN.match(path.parent.name)
        if not m:
            continue
        key = (m["row"], int(m["seed"]))
        results[key] = _checked(_read_json(path, "result"), path)
        h = path.parent / "refiner.history.json"
        histories[key] = _read_json(h, "training history") if h.is_file() else None
    if not results:
        raise UsageError(f"{folder}: no runs/<row>-s<seed>/result.json (an ablation that has not run yet?)")
    trained = sorted({int(r["identity"]["config"]["steps"]) for r in results.values()})
    if trained != [steps]:
        raise UsageError(f"{folder}: its runs trained {', '.join(map(str, trained))} steps, not {steps} "
                         f"(label it --from {trained[0]}={folder})")
    found = {row for row, _ in results}
    rows = [r for r in manifest.get("rows", []) if r in found]
    rows += sorted(found - set(rows))
    return SweepFolder(steps, folder, manifest, results, histories, rows)


def _identity(result: dict) -> dict:
    """What every folder of a sweep must share: protocol, VAE and evaluation set (its folder
    compared by name: the same set read from another place is the same set)."""
    ident = result["identity"]
    ev = dict(ident.get("eval") or result.get("eval_split") or {})
    ev["root"] = Path(str(ev.get("root", ""))).name
    return {"protocol": ident["config"].get("protocol") or "as configured",
            "vae_sha256": ident["vae_sha256"], "evaluation": ev,
            "n_shapes": len(result["metrics"]["per_shape"])}


def read_sweep(folders: dict[int, str | Path]) -> Sweep:
    """The sweep of ablation folders {budget steps: folder}. A :class:`UsageError` when a folder's
    runs trained other than its label or when the folders (or the runs in one) differ in protocol,
    VAE or evaluation set; differing code versions or other settings are kept as warnings."""
    if not folders:
        raise UsageError("a budget sweep needs at least one folder")
    read = {int(s): read_folder(f, int(s)) for s, f in sorted(folders.items())}
    first_steps = min(read)
    first = next(iter(read[first_steps].results.values()))
    want = _identity(first)
    for steps, sf in read.items():
        for (row, seed), r in sf.results.items():
            got = _identity(r)
            for key in want:
                if got[key] != want[key]:
                    raise UsageError(f"{sf.folder}: {row}-s{seed} has {key} {got[key]}, but "
                                     f"{read[first_steps].folder} has {want[key]}: a sweep compares "
                                     "one protocol, VAE and evaluation set")
    return Sweep(read, {**want, "fd_label": first["identity"].get("features", "FD")}, _differences(read))


def _differences(read: dict[int, SweepFolder]) -> list[str]:
    """Warnings: the folders' runs come from different code versions, or differ in a setting
    other than the budget (the paper-inference settings left out)."""
    warnings = []
    versions = {s: sorted({str(r["identity"].get("code_version")) for r in sf.results.values()})
                for s, sf in read.items()}
    if len({v for vs in versions.values() for v in vs}) > 1:
        warnings.append("the runs come from different code versions: "
                        + "; ".join(f"{s} steps: {', '.join(v)}" for s, v in versions.items()))
    configs = {s: next(iter(sf.results.values()))["identity"]["config"] for s, sf in read.items()}
    # the paper-inference settings add a second evaluation of full and change none of its metrics
    keys = sorted({k for c in configs.values() for k in c if not k.startswith("paper_")} - {"steps"})
    differ = [k for k in keys if len({json.dumps(c.get(k)) for c in configs.values()}) > 1]
    if differ:
        warnings.append("the folders' settings differ beyond the budget: " + ", ".join(
            f"{k} ({'; '.join(f'{s}: {configs[s].get(k)}' for s in configs)})" for k in differ))
    return warnings


# --- the numbers ----------------------------------------------------------------------------

def per_shape(runs: list[dict], key: str) -> np.ndarray:
    """(runs, shapes): the per-shape values of metric ``key`` of each run."""
    return np.array([[s[key] for s in r["metrics"]["per_shape"]] for r in runs], np.float64)


def interval_record(iv, n_seeds: int, n_seeds_ref: int | None = None) -> dict:
    """An :class:`~dg3dlab.experiments.stats.Interval` as budget.json keeps it, with what it
    resampled: the difference intervals also say whether their interval excludes 0."""
    many = max(n_seeds, n_seeds_ref or 1) > 1
    out = {"estimate": iv.estimate, "low": iv.low, "high": iv.high, "n_shapes": iv.n,
           "resampled": SHAPES_AND_SEEDS if many else SHAPES}
    if n_seeds_ref is None:
        out["n_seeds"] = n_seeds
    else:
        out.update(excludes_zero=resolvable(iv.n, n_seeds, n_seeds_ref) and bool(iv.excludes_zero),
                   n_seeds={"row": n_seeds, "reference": n_seeds_ref})
        if not resolvable(iv.n, n_seeds, n_seeds_ref):
            out["resolvable"] = False
    return out


def cell(runs: list[dict], ref: list[dict] | None, n_boot: int = N_BOOT, level: float = LEVEL) -> dict:
    """One row at one budget from its runs: every per-shape metric's mean with its interval over
    shapes and seeds, the difference from ``full``'s runs ``ref`` (None: no Δ), KID's mean ± std
    over seeds and the mean training seconds."""
    out = {"n_seeds": len(runs),
           "metrics": {k: interval_record(hierarchical_mean(per_shape(runs, k), n_boot, 0, level), len(runs))
                       for k in KEYS},
           "vs_full": None, "kid": None,
           "train_seconds": float(np.mean([r.get("train_seconds", 0.0) for r in runs]))}
    if ref is not None:
        out["vs_full"] = {k: interval_record(hierarchical_bootstrap(
            per_shape(runs, k), per_shape(ref, k), n_boot=n_boot, level=level), len(runs), len(ref))
            for k in KEYS}
    kids = [r["metrics"].get("kid") for r in runs]
    if all(k is not None for k in kids):
        out["kid"] = {"mean": float(np.mean(kids)), "std": seed_spread(kids), "per_seed": kids}
    return out


def crossing_bounds(means: np.ndarray, level: np.ndarray, budgets) -> tuple[np.ndarray, np.ndarray]:
    """Where each resample's CD-L1 first reaches its level, as bounds (lower, upper) in steps.

    ``means`` (R, K): the CD-L1 at the K budgets (ascending, ``budgets``) of R resamples (one row
    of R = 1 for the point estimate); ``level`` (R,). For the first budget k with mean ≤ level:
    k = 0 → (0, smallest budget), the level is already reached there; none → (largest budget, ∞);
    else both the budget where the straight line through (log b_{k−1}, m_{k−1}) and
    (log b_k, m_k) meets the level."""
    means, level = np.atleast_2d(np.asarray(means, np.float64)), np.atleast_1d(np.asarray(level, np.float64))
    logb = np.log(np.asarray(budgets, np.float64))
    below = means <= level[:, None]
    reached, first = below.any(axis=1), below.argmax(axis=1)
    k = np.clip(first, 1, len(logb) - 1) if len(logb) > 1 else np.zeros_like(first)
    rows = np.arange(len(means))
    m0, m1 = means[rows, k - 1], means[rows, k]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(m0 > m1, (m0 - level) / (m0 - m1), 1.0)
    t = np.clip(t, 0, 1)
    inner = np.where(t == 1, np.asarray(budgets, np.float64)[k],   # exactly a budget where it lands on one
                     np.exp(logb[k - 1] + t * (logb[k] - logb[k - 1])))
    smallest, largest = float(budgets[0]), float(budgets[-1])
    lower = np.where(~reached, largest, np.where(first == 0, 0.0, inner))
    upper = np.where(~reached, np.inf, np.where(first == 0, smallest, inner))
    return lower, upper


def bounded(lower: float, upper: float, above: str = ">") -> dict:
    """A value known between ``lower`` and ``upper`` as budget.json keeps it: ``value`` where they
    agree, else None and ``censored``: "≤" (lower is 0: at most ``upper``), ``above`` (upper is ∞:
    beyond ``lower``), "between" (both finite) or "unknown" (neither bound); ``upper`` ∞ is None."""
    lower, upper = float(lower), float(upper)
    if lower == upper:
        censored = None
    elif lower == 0:
        censored = "unknown" if math.isinf(upper) else "≤"
    else:
        censored = above if math.isinf(upper) else "between"
    return {"value": lower if censored is None else None, "censored": censored, "lower": lower,
            "upper": None if math.isinf(upper) else upper}


def _quantile(x: np.ndarray, q: float) -> float:
    """The empirical quantile (inverted CDF: a resample's own value, ±∞ allowed)."""
    return float(np.quantile(x, q, method="inverted_cdf"))


def censored_interval(lower: np.ndarray, upper: np.ndarray, level: float = LEVEL,
                      above: str = ">") -> tuple[dict, dict]:
    """The ends of a percentile interval of resampled values known only between ``lower`` and
    ``upper`` (per resample): each end lies between that quantile of the lower bounds and the same
    quantile of the upper bounds (a value where they agree — always so where no resample is
    censored), as :func:`bounded`; quantiles are empirical (a resample's own value)."""
    return tuple(bounded(_quantile(lower, q), _quantile(upper, q), above)
                 for q in ((1 - level) / 2, (1 + level) / 2))


def _seed_draws_of(row: str, steps: int, n_seeds: int, n_boot: int, seed: int) -> np.ndarray:
    """(n_boot, S) seed indices of ``row`` at ``steps``: its own stream, so that a row's draws do
    not depend on which other rows are in the sweep."""
    rng = np.random.default_rng([seed, _SWEEP_STREAM, zlib.crc32(row.encode()), steps])
    return rng.integers(0, n_seeds, size=(n_boot, n_seeds))


def steps_to_quality(sweep: Sweep, rows: list[str], fractions=QUALITY, n_boot: int = N_BOOT,
                     seed: int = 0, level: float = LEVEL) -> dict:
    """Per quality level q (a fraction of the coarse input's CD-L1) and row: the steps to reach
    q · CD-L1(coarse), its interval and the share of resamples that never reach it or reach it
    by the smallest budget; and each row's ratio to ``full``'s steps (same resamples). Empty
    when no folder has a ``coarse`` row. See the module's docstring for the resampling."""
    coarse = coarse_runs(sweep)
    if coarse is None:
        return {}
    base = per_shape(coarse, "chamfer_l1").mean(axis=0)          # (N,) one run
    idx = shape_draws(len(base), n_boot, seed)
    boot_base = base[idx].mean(axis=1)
    curves = {}
    for row in rows:
        present = [b for b in sweep.budgets if row in sweep.folders[b].rows]
        if not present or row == COARSE_ROW:
            continue
        point, boots = [], []
        for b in present:
            a = per_shape(sweep.folders[b].runs(row), "chamfer_l1")
            point.append(a.mean())
            boots.append(means_at_draws(a, idx, _seed_draws_of(row, b, len(a), n_boot, seed)))
        curves[row] = (present, np.array(point)[None, :], np.stack(boots, axis=1))
    out = {}
    for q in fractions:
        bounds = {row: (crossing_bounds(p, np.array([q * base.mean()]), bs),
                        crossing_bounds(bt, q * boot_base, bs)) for row, (bs, p, bt) in curves.items()}
        out[q] = {"fraction": q, "level": float(q * base.mean()),
                  "rows": {row: _crossing_record(bounds, row, level) for row in bounds}}
    return out


def _crossing_record(bounds: dict, row: str, level: float) -> dict:
    """One row's steps to a level: estimate, interval, censored shares and ratio to ``full``."""
    (p_lo, p_hi), (b_lo, b_hi) = bounds[row]
    low, high = censored_interval(b_lo, b_hi, level)
    out = {"steps": bounded(p_lo[0], p_hi[0]), "low": low, "high": high,
           "never": float(np.isinf(b_hi).mean()), "at_smallest": float((b_lo == 0).mean()),
           "ratio_to_full": None}
    if row != REFERENCE_ROW and REFERENCE_ROW in bounds:
        (f_lo, f_hi), (fb_lo, fb_hi) = bounds[REFERENCE_ROW]
        with np.errstate(divide="ignore", invalid="ignore"):
            r_lo = np.where(np.isinf(fb_hi), 0.0, b_lo / fb_hi)
            r_hi = np.where(fb_lo == 0, np.inf, b_hi / np.where(fb_lo == 0, 1.0, fb_lo))
            est = (0.0 if math.isinf(f_hi[0]) else p_lo[0] / f_hi[0],
                   math.inf if f_lo[0] == 0 else p_hi[0] / f_lo[0])
        r_low, r_high = censored_interval(r_lo, r_hi, level, above="≥")
        out["ratio_to_full"] = {"ratio": bounded(*est, above="≥"), "low": r_low, "high": r_high,
                                "undetermined": float(((r_lo == 0) & np.isinf(r_hi)).mean())}
    return out


def coarse_runs(sweep: Sweep) -> list[dict] | None:
    """The coarse input's run (row ``coarse`` of the smallest budget that has it), or None."""
    for b in sweep.budgets:
        if COARSE_ROW in sweep.folders[b].rows:
            return sweep.folders[b].runs(COARSE_ROW)
    return None


def mean_band(series: list[list[tuple[float, float]]]) -> list[dict]:
    """Mean, min and max over seeds of (step, value) series, at the steps every series has."""
    if not series:
        return []
    common = sorted(set.intersection(*({s for s, _ in one} for one in series)))
    values = [dict(one) for one in series]
    return [{"step": s, "mean": float(np.mean([v[s] for v in values])),
             "min": float(np.min([v[s] for v in values])), "max": float(np.max([v[s] for v in values]))}
            for s in common]


def training_curves(sweep: Sweep, rows: list[str]) -> dict:
    """Per trained row, at the largest budget that has it: the curve CD-L1 against step (mean over
    seeds, min–max band) and, from the training histories where every seed kept one, the train
    loss and latent-MSE ratio against step; with the coarse input's curve CD-L1."""
    out = {}
    for row in rows:
        present = [b for b in sweep.budgets if row in sweep.folders[b].rows]
        if not present or row == COARSE_ROW:
            continue
        sf = sweep.folders[present[-1]]
        runs, seeds = sf.runs(row), sf.run_seeds(row)
        if not any(r.get("curve") for r in runs):
            continue
        hist = [sf.histories.get((row, s)) for s in seeds]
        entry = {"steps": sf.steps, "curve_chamfer_l1": mean_band(
            [[(p["step"], p["chamfer_l1"]) for p in r["curve"]] for r in runs])}
        for key in ("train_loss", "latent_mse_ratio"):
            if hist and all(hist):
                entry[key] = mean_band([[(h["step"], h[key]) for h in one if key in h] for one in hist])
        out[row] = entry
    first = next(iter(next(iter(sweep.folders.values())).results.values()))
    return {"coarse_curve_chamfer_l1": first.get("curve_coarse_chamfer_l1"), "rows": out}


# --- the whole sweep ------------------------------------------------------------------------

#: what the intervals resample, as budget.json and budget.md say it
RESAMPLED = {
    "metrics": "shapes and the row's seeds: each resample draws the test shapes and the row's "
               "training runs with replacement (a seed-free row, e.g. coarse, is one run)",
    "vs_full": "shapes (the same for both rows) and each row's seeds on its own, at the same budget",
    "kid": "not resampled: mean ± sample std over seeds (a statistic of the whole set)",
    "steps_to_quality": "the shapes once, the same for every row, budget and the coarse input "
                        "(whose CD-L1 on them sets that resample's level), and per row × budget its "
                        "seeds with replacement, then recomputes every crossing",
}


@dataclass
class BudgetSummary:
    """The sweep's numbers (:func:`summarise_budget`): ``table`` one entry per row × budget
    (``run`` False where the row did not run at that budget), the coarse input's entry, the steps
    to each quality level, the training curves, and where it all came from."""

    budgets: list[int]
    rows: list[str]
    table: list[dict]
    coarse: dict | None
    quality: dict
    curves: dict
    identity: dict
    sources: dict
    warnings: list[str]
    n_boot: int
    level: float = LEVEL
    ema_decay: list = field(default_factory=list)   # the trained runs' weight-EMA decays (None: none)

    def entry(self, row: str, steps: int) -> dict:
        """The table entry of ``row`` at ``steps``."""
        return next(e for e in self.table if e["row"] == row and e["steps"] == steps)

    def to_json(self) -> dict:
        """budget.json's dict: every number, with what was resampled, n_boot and the sources."""
        return {"budgets": self.budgets, "rows": self.rows, "identity": self.identity,
                "sources": self.sources, "warnings": self.warnings, "n_boot": self.n_boot,
                "level": self.level, "resampled": RESAMPLED, "ema_decay": self.ema_decay,
                "coarse": self.coarse,
                "table": self.table,
                "steps_to_quality": [{**v, "rows": [{"row": r, **c} for r, c in v["rows"].items()]}
                                     for v in self.quality.values()],
                "curves": self.curves}


def select_rows(sweep: Sweep, rows: list[str] | None) -> list[str]:
    """The rows to report (default: every row of any folder), the coarse input left out (it is
    the reference); a :class:`UsageError` for a row that no folder has."""
    have = sweep.rows()
    unknown = [r for r in rows or [] if r not in have]
    if unknown:
        raise UsageError(f"no folder has row(s) {', '.join(unknown)}; the folders have {', '.join(have)}")
    chosen = [r for r in (rows or have) if r != COARSE_ROW]
    if not chosen:
        raise UsageError("no row to report besides the coarse input (the reference line)")
    return chosen


def _sources(sweep: Sweep) -> dict:
    """Per budget: the folder and the command(s) and commit(s) that made it."""
    out = {}
    for b, sf in sweep.folders.items():
        m = sf.manifest
        out[str(b)] = {"folder": str(sf.folder), "command": m.get("command"), "commit": m.get("commit"),
                       "earlier_calls": [{"command": e.get("command"), "commit": e.get("commit")}
                                         for e in m.get("earlier_calls", [])],
                       "code_versions": sorted({str(r["identity"].get("code_version"))
                                                for r in sf.results.values()}),
                       "seeds": {row: sf.run_seeds(row) for row in sf.rows}}
    return out


def summarise_budget(sweep: Sweep, rows: list[str] | None = None, fractions=QUALITY,
                     n_boot: int = N_BOOT, level: float = LEVEL) -> BudgetSummary:
    """Every number of the sweep for ``rows`` (:func:`select_rows`) at quality levels
    ``fractions`` of the coarse input's CD-L1, intervals from ``n_boot`` resamples."""
    rows = select_rows(sweep, rows)
    table = []
    for row in rows:
        for b in sweep.budgets:
            sf = sweep.folders[b]
            if row not in sf.rows:
                table.append({"row": row, "steps": b, "run": False})
                continue
            ref = sf.runs(REFERENCE_ROW) if REFERENCE_ROW in sf.rows and row != REFERENCE_ROW else None
            table.append({"row": row, "steps": b, "run": True, "seeds": sf.run_seeds(row),
                          **cell(sf.runs(row), ref, n_boot, level)})
    coarse = coarse_runs(sweep)
    coarse_entry = None
    if coarse is not None:
        where = next(b for b in sweep.budgets if COARSE_ROW in sweep.folders[b].rows)
        coarse_entry = {"row": COARSE_ROW, "from_steps": where, **cell(coarse, None, n_boot, level)}
    return BudgetSummary(sweep.budgets, rows, table, coarse_entry,
                         steps_to_quality(sweep, rows, fractions, n_boot, 0, level),
                         training_curves(sweep, rows), sweep.identity, _sources(sweep),
                         list(sweep.warnings), n_boot, level,
                         ema_of(r for sf in sweep.folders.values() for r in sf.results.values()))
