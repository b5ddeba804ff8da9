"""The ablation's comparisons against the reference row (``full``): each row's difference on every
per-shape metric and on KID, with a 95 % interval that resamples the shapes (the same for both rows)
and each row's training seeds on its own (:mod:`dg3dlab.experiments.stats`), as ablation.json records
them (``vs_full``: estimate, low, high, excludes_zero, n_shapes, n_seeds, resampled).
"""

from __future__ import annotations

import numpy as np

from dg3dlab.experiments.frechet import MultiViewFeatures, multiview_difference_fn
from dg3dlab.experiments.stats import hierarchical_bootstrap, hierarchical_set_difference
from dg3dlab.metrics import KEYS

REFERENCE_ROW = "full"
N_BOOT = 1000          # bootstrap resamples of the per-shape intervals (and 500 for KID's)

#: what an interval resampled, as ablation.json records it (``resampled``)
SHAPES_AND_SEEDS = "shapes and seeds"
SHAPES_AND_PAIRED_SEEDS = "shapes and seeds, one seed draw for both (the same models at two settings)"
SHAPES = "shapes"                          # one run per row: nothing else to resample
NO_INTERVAL = "none (the render features are not kept)"    # a KID Δ of seed means, without an interval


def run_seeds(results: dict, row: str, seeds: list[int]) -> list[int]:
    """The seeds of ``row``'s distinct runs: all of ``seeds``, but only the first for a seed-free
    row, whose other seeds reuse that result (``reused_from_seed``) and are no further runs."""
    own = [s for s in seeds if "reused_from_seed" not in results[(row, s)]]
    return own or list(seeds[:1])


def _per_shape(rs: list[dict], key: str, metrics: str = "metrics") -> np.ndarray:
    """(runs, shapes): the per-shape values of ``key`` of each of a row's runs (shape-paired with
    any row)."""
    return np.array([[shape[key] for shape in r[metrics]["per_shape"]] for r in rs], np.float64)


def _interval_dict(interval, n_row: int, n_ref: int, paired_seeds: bool = False) -> dict:
    """An interval of ablation.json, with how many runs of each side it resampled and what."""
    resampled = SHAPES if max(n_row, n_ref) == 1 else SHAPES_AND_PAIRED_SEEDS if paired_seeds else SHAPES_AND_SEEDS
    out = {"estimate": interval.estimate, "low": interval.low, "high": interval.high,
           "excludes_zero": resolvable(interval.n, n_row, n_ref) and bool(interval.excludes_zero),
           "n_shapes": interval.n, "n_seeds": {"row": n_row, "reference": n_ref}, "resampled": resampled}
    if not resolvable(interval.n, n_row, n_ref):
        out["resolvable"] = False
    return out


def resolvable(n_shapes: int, n_row: int, n_ref: int) -> bool:
    """Whether a bootstrap of a difference can resolve anything: with one shape and one run a
    side every resample is the same draw, so its "interval" is a point and excludes 0 by
    construction — that difference is not called (no ≠)."""
    return n_shapes > 1 or max(n_row, n_ref) > 1


def _per_seed_kid(features: dict, row: str, row_seeds: list[int], ref_seeds: list[int]):
    """``fn(idx) -> (row KIDs, full KIDs)`` on the shapes ``idx``: the KID of each of the row's
    runs (``row_seeds``) and of each of full's (``ref_seeds``) against the fine shapes ``idx``
    (:func:`~dg3dlab.experiments.frechet.multiview_difference_fn` per seed), for
    :func:`~dg3dlab.experiments.stats.hierarchical_set_difference`."""
    fine = MultiViewFeatures(features["fine"], "")
    fns = {s: multiview_difference_fn(MultiViewFeatures(features[(row, s)], ""),
                                      MultiViewFeatures(features[(REFERENCE_ROW, s)], ""), fine, "kid")
           for s in sorted(set(row_seeds) | set(ref_seeds))}

    def fn(idx):
        values = {s: f(idx) for s, f in fns.items()}                    # seed: (row, full)
        return [values[s][0] for s in row_seeds], [values[s][1] for s in ref_seeds]
    return fn


def compare_to_reference(results: dict, rows: list[str], seeds: list[int], features=None,
                         n_boot: int = N_BOOT) -> dict:
    """Per row, its difference against ``full`` of every per-shape metric — the mean over its
    runs and the shapes minus full's — with a 95 % two-level bootstrap interval: each resample
    draws the shapes (the same for both rows) and, for each row on its own, its runs
    (:func:`~dg3dlab.experiments.stats.hierarchical_bootstrap`; a seed-free row is one run,
    :func:`run_seeds`). And of KID when the render features are given (``features`` {(row, seed)
    or "fine": (V, N, D) array}), resampling shape sets and runs the same way
    (:func:`~dg3dlab.experiments.stats.hierarchical_set_difference`). A row "differs" from
    ``full`` on a metric only where its interval excludes 0."""
    if REFERENCE_ROW not in rows:
        return {}
    ref_seeds = run_seeds(results, REFERENCE_ROW, seeds)
    ref = [results[(REFERENCE_ROW, s)] for s in ref_seeds]
    out = {}
    with_kid = features is not None and "fine" in features and features["fine"].shape[1] >= 3
    for row in rows:
        if row == REFERENCE_ROW:
            continue
        row_seeds = run_seeds(results, row, seeds)
        rs = [results[(row, s)] for s in row_seeds]
        sizes = (len(rs), len(ref))
        diffs = {k: _interval_dict(hierarchical_bootstrap(_per_shape(rs, k), _per_shape(ref, k),
                                                          n_boot=n_boot), *sizes) for k in KEYS}
        if with_kid and all((r, s) in features for r in (row, REFERENCE_ROW) for s in seeds):
            diffs["kid"] = _interval_dict(hierarchical_set_difference(
                _per_seed_kid(features, row, row_seeds, ref_seeds), features["fine"].shape[1],
                *sizes, n_boot=min(n_boot, 500)), *sizes)
        out[row] = diffs
    return out


def paper_inference_vs_ours(rs: list[dict]) -> dict:
    """The difference (paper's inference settings − ours) of every per-shape metric of one row's
    runs ``rs``, with its 95 % interval over shapes and seeds — one seed draw for both, as each
    seed's model is evaluated at both settings (:func:`hierarchical_bootstrap`, ``paired_seeds``)."""
    return {k: _interval_dict(hierarchical_bootstrap(
        _per_shape(rs, k, "metrics_paper_inference"), _per_shape(rs, k), paired_seeds=True),
        len(rs), len(rs), paired_seeds=True) for k in KEYS}


def kid_without_interval(summary: dict) -> dict:
    """Give every row whose KID Δ has no interval (its render features are not stored: they are not
    kept with the results) the difference of its seed-mean KID and ``full``'s, marked
    ``resampled`` :data:`NO_INTERVAL`, with ``low``/``high`` None and ``excludes_zero`` False: an
    interval over shapes alone would leave the training noise out, so none is given and no
    direction is called. Returns ``summary``."""
    rows = {r["name"]: r for r in summary["rows"]}
    ref_kid = (rows.get(REFERENCE_ROW, {}).get("metrics") or {}).get("kid")
    if not isinstance(ref_kid, dict):
        return summary
    for row in summary["rows"]:
        vs, kid = row.get("vs_full"), row["metrics"].get("kid")
        if vs is None or "kid" in vs or not isinstance(kid, dict):
            continue
        vs["kid"] = {"estimate": float(kid["mean"] - ref_kid["mean"]), "low": None, "high": None,
                     "excludes_zero": False, "n_seeds": vs[KEYS[0]]["n_seeds"], "resampled": NO_INTERVAL}
    return summary
