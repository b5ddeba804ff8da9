"""Uncertainty for small evaluation sets: bootstrap intervals over shapes, and over shapes and seeds.

An ablation row is evaluated on the same held-out shapes as the reference row, so the honest
comparison is per shape: the difference a − b of the two rows' values on each shape, and a
percentile bootstrap over shapes (resample shape indices with replacement) for its interval
(docs/design.md §7). A row trained with several seeds has a second source of noise, the training
run itself; its interval resamples both levels. The functions:

- :func:`paired_bootstrap` — a statistic of per-shape values (Chamfer, F-score, IoU …) of one run
  per row: the estimate is ``statistic(a − b)``, the bootstrap resamples shapes.
- :func:`hierarchical_bootstrap` — the same with a (seeds, shapes) array per row: each resample
  draws the shapes (the same for both rows, so they stay paired) and, for each row on its own,
  its seeds; with one seed per row it is :func:`paired_bootstrap` exactly.
- :func:`hierarchical_mean` — one row's own mean with the same two-level resampling; its
  building blocks :func:`shape_draws` and :func:`means_at_draws` let a caller resample several
  rows on the same shapes (e.g. a row's quality across training budgets).
- :func:`bootstrap_set_difference` — a statistic of the whole set (a Fréchet distance, KID) that
  is not a mean of per-shape numbers: each resample draws one set of shape indices and the
  caller's function evaluates both rows on exactly those shapes.
- :func:`hierarchical_set_difference` — the same with several seeds per row: the caller's
  function gives every seed's value on the drawn shapes, and each resample averages each row's
  drawn seeds.
- :func:`ratio_of_means` — ``mean(a) / mean(b)`` of one run over shapes.

:func:`seed_spread` is the seeds column of a table: the sample standard deviation of a row's
value over training seeds, shown beside the mean. The two-level intervals fold that training
noise into the comparison; with few seeds (the ablation's 3) the seed level of a bootstrap sees
only those few runs, so it under-states the seed spread (by the factor (S − 1) / S in variance, and
more in the tails) — an interval that excludes 0 is then the weaker guarantee, not a stronger one.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

MINUS = "\u2212"   # typographic minus, as the tables print it


def _fmt(x: float, digits: int) -> str:
    text = f"{x:.{digits}f}"
    return MINUS + text[1:] if text.startswith("-") else text


@dataclass
class Interval:
    """A point estimate with a two-sided percentile-bootstrap interval at ``level`` over ``n``
    shapes. ``n`` precedes ``level`` so that the one field with a default comes last."""

    estimate: float
    low: float
    high: float
    n: int
    level: float = 0.95

    @property
    def excludes_zero(self) -> bool:
        """True when 0 lies outside [low, high] — the difference is resolved at ``level``."""
        return self.low > 0 or self.high < 0

    @property
    def width(self) -> float:
        """high − low."""
        return self.high - self.low

    def format(self, digits: int = 4) -> str:
        """``"−0.0021 [−0.0030, −0.0012]"``: estimate and interval with ``digits`` decimals and
        a typographic minus."""
        return f"{_fmt(self.estimate, digits)} [{_fmt(self.low, digits)}, {_fmt(self.high, digits)}]"

    def __str__(self) -> str:
        return self.format()


def _check_level(level: float) -> None:
    if not 0 < level < 1:
        raise ValueError(f"level must lie in (0, 1), got {level}")


def _percentiles(boots: np.ndarray, level: float) -> tuple[float, float]:
    if not np.isfinite(boots).all():
        raise ValueError(f"{int((~np.isfinite(boots)).sum())} bootstrap values are not finite")
    lo, hi = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def _resample_indices(n: int, n_boot: int, seed: int) -> np.ndarray:
    """(n_boot, n) shape indices drawn with replacement — the same draws for the same seed in
    both bootstrap functions, so they agree exactly on a statistic both can express."""
    if n_boot < 1:
        raise ValueError(f"n_boot must be ≥ 1, got {n_boot}")
    return np.random.default_rng(seed).integers(0, n, size=(n_boot, n))


def paired_bootstrap(a, b, n_boot: int = 2000, seed: int = 0, level: float = 0.95,
                     statistic: Callable = np.mean) -> Interval:
    """Percentile-bootstrap interval of ``statistic(a − b)`` over shapes.

    ``a`` and ``b`` are one value per shape, the same shapes in the same order — ``a`` of the
    row, ``b`` of the reference row. The estimate is ``statistic(a − b)`` on all shapes; each of
    ``n_boot`` resamples draws n shape indices with replacement
    (``np.random.default_rng(seed)``) and recomputes the statistic of those differences.
    ``statistic`` is called once on the (n_boot, n) array with ``axis=1`` when it accepts that
    (``np.mean``, ``np.median``), otherwise once per resample. Non-finite values raise: a failed
    shape has to be given a value (e.g. the metric's worst) before it is compared, not dropped.
    """
    _check_level(level)
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.ndim != 1 or a.shape != b.shape:
        raise ValueError(f"a and b must be 1-D with one value per shape, got {a.shape} and {b.shape}")
    if len(a) == 0:
        raise ValueError("no shapes to compare")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("per-shape values must be finite")
    d = a - b
    idx = _resample_indices(len(d), n_boot, seed)
    try:
        boots = np.asarray(statistic(d[idx], axis=1), np.float64)
        if boots.shape != (n_boot,):
            raise TypeError
    except TypeError:
        boots = np.array([statistic(d[i]) for i in idx], np.float64)
    low, high = _percentiles(boots, level)
    return Interval(float(statistic(d)), low, high, len(d), level)


#: the seed-draw stream of the two-level bootstraps, apart from the shape draws' stream so that
#: those stay :func:`_resample_indices` at the same ``seed``
_SEED_STREAM = 0x5EED


def _seed_draws(n_boot: int, seed: int, *n_seeds: int) -> list[np.ndarray]:
    """One (n_boot, S) array of seed indices drawn with replacement per row of S seeds, each row's
    drawn on its own, from a generator apart from the shape draws'."""
    rng = np.random.default_rng([seed, _SEED_STREAM])
    return [rng.integers(0, s, size=(n_boot, s)) for s in n_seeds]


def _seed_weights(draws: np.ndarray, n_seeds: int) -> np.ndarray:
    """(n_boot, S) weights of each seed in each resample's mean over its drawn seeds (counts / S)."""
    counts = np.zeros((len(draws), n_seeds))
    np.add.at(counts, (np.arange(len(draws))[:, None], draws), 1.0)
    return counts / n_seeds


def _as_seeds_by_shapes(x, name: str) -> np.ndarray:
    x = np.asarray(x, np.float64)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"{name} must be (seeds, shapes), got shape {x.shape}")
    return x


def hierarchical_bootstrap(a, b, n_boot: int = 2000, seed: int = 0, level: float = 0.95,
                           statistic: Callable = np.mean, paired_seeds: bool = False) -> Interval:
    """Percentile-bootstrap interval of a row's difference from a reference row over shapes and
    seeds (a two-level bootstrap).

    ``a`` is the row's values as a (S_a, N) array — S_a training seeds × N shapes — and ``b`` the
    reference row's (S_b, N), the same N shapes in the same order (a 1-D array is one seed). The
    estimate is ``statistic`` of the per-shape difference of the seed means,
    ``statistic(a.mean(0) − b.mean(0))`` — for ``np.mean`` the difference of the all-seeds
    all-shapes means. Each of ``n_boot`` resamples draws

    - N shape indices with replacement (``np.random.default_rng(seed)``: the draws of
      :func:`paired_bootstrap` at that seed), the same for both rows, so shapes stay paired;
    - for each row on its own, S of its seeds with replacement (S_a for ``a``, S_b for ``b``): the
      seeds of one row are independent training runs, and a seed number of one row has nothing
      to do with the other's. With ``paired_seeds`` the same seed draws serve both (S_a = S_b):
      for two evaluations of the same models, e.g. one row at two inference settings;

    and takes ``statistic`` of (mean over the drawn seeds of ``a`` at the drawn shapes) − (the
    same for ``b``), over the drawn shapes. With one seed per row this is :func:`paired_bootstrap`
    exactly (same draws, same numbers). ``statistic`` is called once on the (n_boot, N) array with
    ``axis=1`` when it accepts that, otherwise once per resample. Non-finite values raise.

    The seed level resamples the S runs there are: with few seeds it under-states the training
    noise (the bootstrap variance of a mean of S values is (S − 1) / S of the usual estimate).
    """
    _check_level(level)
    a, b = _as_seeds_by_shapes(a, "a"), _as_seeds_by_shapes(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ValueError(f"a and b must hold the same shapes, got {a.shape[1]} and {b.shape[1]}")
    if a.shape[1] == 0:
        raise ValueError("no shapes to compare")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("per-shape values must be finite")
    if paired_seeds and a.shape[0] != b.shape[0]:
        raise ValueError(f"paired seeds need as many seeds in both rows, got {a.shape[0]} and {b.shape[0]}")
    n = a.shape[1]
    idx = _resample_indices(n, n_boot, seed)
    if paired_seeds:
        (draws,) = _seed_draws(n_boot, seed, a.shape[0])
        w_a = w_b = _seed_weights(draws, a.shape[0])
    else:
        draws_a, draws_b = _seed_draws(n_boot, seed, a.shape[0], b.shape[0])
        w_a, w_b = _seed_weights(draws_a, a.shape[0]), _seed_weights(draws_b, b.shape[0])
    # (n_boot, N): each resample's seed mean at its drawn shapes; one seed: weight 1, exact
    d = np.einsum("rs,srn->rn", w_a, a[:, idx]) - np.einsum("rs,srn->rn", w_b, b[:, idx])
    try:
        boots = np.asarray(statistic(d, axis=1), np.float64)
        if boots.shape != (n_boot,):
            raise TypeError
    except TypeError:
        boots = np.array([statistic(row) for row in d], np.float64)
    low, high = _percentiles(boots, level)
    return Interval(float(statistic(a.mean(0) - b.mean(0))), low, high, n, level)


def shape_draws(n_shapes: int, n_boot: int, seed: int = 0) -> np.ndarray:
    """(n_boot, n_shapes) shape indices drawn with replacement: the shape draws every bootstrap
    of this module makes at ``seed``, for a caller that evaluates several rows (or budgets) on
    the same resampled shapes."""
    return _resample_indices(n_shapes, n_boot, seed)


def means_at_draws(a, shapes: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """(n_boot,) resampled means of a row's (S, N) values ``a`` (1-D: one seed): resample r is
    the mean over the seeds ``seeds[r]`` (S indices, repeats counted) and the shapes
    ``shapes[r]`` (N indices). With one seed it is ``a[shapes].mean(axis=1)``."""
    a = _as_seeds_by_shapes(a, "a")
    shapes, seeds = np.asarray(shapes), np.asarray(seeds)
    if seeds.shape != (len(shapes), a.shape[0]):
        raise ValueError(f"seed draws must be (n_boot, {a.shape[0]}), got {seeds.shape}")
    w = _seed_weights(seeds, a.shape[0])
    return np.einsum("rs,srn->rn", w, a[:, shapes]).mean(axis=1)


def hierarchical_mean(a, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> Interval:
    """Percentile-bootstrap interval of one row's mean over shapes and seeds: the one-row
    :func:`hierarchical_bootstrap`.

    ``a`` is the row's (S, N) values (S training seeds × N shapes; 1-D: one seed). The estimate
    is ``a.mean()``; each of ``n_boot`` resamples draws N shapes with replacement (the shape draws
    of :func:`paired_bootstrap` at ``seed``) and S seeds with replacement (the draws
    :func:`hierarchical_bootstrap` makes for its row ``a``) and takes the mean over both
    (:func:`means_at_draws`). It equals ``hierarchical_bootstrap(a, zeros((1, N)))`` exactly, and
    with one seed the plain shape bootstrap of the mean. The same caveat: with few seeds the seed
    level under-states the training noise."""
    _check_level(level)
    a = _as_seeds_by_shapes(a, "a")
    if a.shape[1] == 0:
        raise ValueError("no shapes to resample")
    if not np.isfinite(a).all():
        raise ValueError("per-shape values must be finite")
    (draws,) = _seed_draws(n_boot, seed, a.shape[0])
    boots = means_at_draws(a, shape_draws(a.shape[1], n_boot, seed), draws)
    low, high = _percentiles(boots, level)
    return Interval(float(a.mean()), low, high, a.shape[1], level)


def bootstrap_set_difference(fn: Callable[[np.ndarray], tuple[float, float]], n_shapes: int,
                             n_boot: int = 500, seed: int = 0, level: float = 0.95) -> Interval:
    """Percentile-bootstrap interval of a set statistic's difference between two rows.

    ``fn(idx) -> (row_value, ref_value)`` evaluates the statistic of both rows on the shapes
    ``idx`` (an int array, repeats allowed, length ``n_shapes``): it indexes whatever arrays it
    needs with the same ``idx`` — the row's features, the reference row's and, for a metric
    against a target set, the target's too, so every resample keeps the shapes paired. The
    estimate is ``row − ref`` on all shapes (``idx = arange(n_shapes)``); each of ``n_boot``
    resamples draws one index set with replacement (``np.random.default_rng(seed)``; the
    same draws :func:`paired_bootstrap` makes at that seed).

    Taking indices rather than the arrays themselves is what lets ``fn`` resample a third set:
    the multi-view FD against the fine shapes' features is
    ``frechet.multiview_difference_fn(row, ref, fine, "fd")`` (``"kid"`` for KID), which works
    from Gram matrices formed once so that a resample costs nothing per feature dimension; the
    same values, written out by hand (slower: every resample touches all D dimensions)::

        def fn(idx):
            target = fine.subset(idx)
            return (multiview_fd(row.subset(idx), target).mean,
                    multiview_fd(ref.subset(idx), target).mean)

    A resample repeats shapes: FD then sees fewer distinct shapes (more of its small-set bias)
    and KID counts a repeated pair as two samples (a k(x, x) term per repeat), so a resample's
    single values are not the full set's; both rows meet the same repeats in the same draw,
    which is why the interval is of the difference and not of either row's value.
    """
    _check_level(level)
    if n_shapes < 1:
        raise ValueError("no shapes to compare")

    def diff(idx: np.ndarray) -> float:
        row, ref = fn(idx)
        return float(row) - float(ref)

    estimate = diff(np.arange(n_shapes))
    if not math.isfinite(estimate):
        raise ValueError(f"the statistic on all shapes is not finite ({estimate})")
    boots = np.array([diff(i) for i in _resample_indices(n_shapes, n_boot, seed)])
    low, high = _percentiles(boots, level)
    return Interval(estimate, low, high, n_shapes, level)


def hierarchical_set_difference(fn: Callable[[np.ndarray], tuple], n_shapes: int, n_seeds_row: int,
                                n_seeds_ref: int, n_boot: int = 500, seed: int = 0,
                                level: float = 0.95, paired_seeds: bool = False) -> Interval:
    """Percentile-bootstrap interval of a set statistic's difference between two rows over shapes
    and seeds: :func:`bootstrap_set_difference` for rows of several training seeds.

    ``fn(idx) -> (row_values, ref_values)`` gives the statistic of every seed of each row on the
    shapes ``idx`` (an int array, repeats allowed, length ``n_shapes``): ``n_seeds_row`` values
    for the row, ``n_seeds_ref`` for the reference row, each evaluated on exactly those shapes
    (and, for a metric against a target set, against the target's same shapes). The estimate is
    the mean of the row's seeds minus the mean of the reference's on all shapes. Each of
    ``n_boot`` resamples draws one shape index set with replacement (the draws of
    :func:`bootstrap_set_difference` at that seed), the same for both rows, and for each row on
    its own its seeds with replacement (the draws of :func:`hierarchical_bootstrap` at that seed;
    ``paired_seeds``: one draw for both), and takes the mean of the row's drawn seeds' values
    minus the reference's. With one seed per row this is :func:`bootstrap_set_difference`
    exactly; with ``fn`` the per-seed means of per-shape arrays it is :func:`hierarchical_bootstrap`
    to rounding.
    """
    _check_level(level)
    if n_shapes < 1:
        raise ValueError("no shapes to compare")
    if n_seeds_row < 1 or n_seeds_ref < 1:
        raise ValueError(f"each row needs a seed, got {n_seeds_row} and {n_seeds_ref}")
    if paired_seeds and n_seeds_row != n_seeds_ref:
        raise ValueError(f"paired seeds need as many seeds in both rows, got {n_seeds_row} and {n_seeds_ref}")

    def values(idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        row, ref = fn(idx)
        row, ref = np.asarray(row, np.float64).ravel(), np.asarray(ref, np.float64).ravel()
        if row.shape != (n_seeds_row,) or ref.shape != (n_seeds_ref,):
            raise ValueError(f"fn must give {n_seeds_row} and {n_seeds_ref} values per resample, "
                             f"got {row.shape[0]} and {ref.shape[0]}")
        return row, ref

    row, ref = values(np.arange(n_shapes))
    estimate = float(row.mean() - ref.mean())
    if not math.isfinite(estimate):
        raise ValueError(f"the statistic on all shapes is not finite ({estimate})")
    if paired_seeds:
        (draws_row,) = _seed_draws(n_boot, seed, n_seeds_row)
        draws_ref = draws_row
    else:
        draws_row, draws_ref = _seed_draws(n_boot, seed, n_seeds_row, n_seeds_ref)
    boots = []
    for i, sr, sf in zip(_resample_indices(n_shapes, n_boot, seed), draws_row, draws_ref):
        row, ref = values(i)
        boots.append(float(row[sr].mean()) - float(ref[sf].mean()))
    low, high = _percentiles(np.array(boots), level)
    return Interval(estimate, low, high, n_shapes, level)


def ratio_of_means(a, b, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> Interval:
    """Percentile-bootstrap interval of ``mean(a) / mean(b)`` over shapes (paired: ``a`` and ``b``
    one positive value per shape, the same shapes in the same order), e.g. refined CD-L1 over the
    coarse input's: each resample draws n shape indices with replacement (the draws of
    :func:`paired_bootstrap` at that seed) and recomputes both means."""
    _check_level(level)
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.ndim != 1 or a.shape != b.shape or len(a) == 0:
        raise ValueError(f"a and b must be 1-D with one value per shape, got {a.shape} and {b.shape}")
    if not (np.isfinite(a).all() and np.isfinite(b).all() and (b > 0).all()):
        raise ValueError("per-shape values must be finite, and b's positive")
    idx = _resample_indices(len(a), n_boot, seed)
    boots = a[idx].mean(axis=1) / b[idx].mean(axis=1)
    low, high = _percentiles(boots, level)
    return Interval(float(a.mean() / b.mean()), low, high, len(a), level)


def seed_spread(values) -> float:
    """Sample standard deviation (ddof = 1) of a row's value over training seeds; 0 for one seed."""
    v = np.asarray(values, np.float64).ravel()
    if len(v) == 0:
        raise ValueError("no seeds")
    return float(v.std(ddof=1)) if len(v) > 1 else 0.0
