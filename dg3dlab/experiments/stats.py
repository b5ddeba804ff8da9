"""Uncertainty for small evaluation sets: bootstrap intervals over shapes, and the spread over seeds.

An ablation row is evaluated on the same held-out shapes as the reference row, so the honest
comparison is per shape: the difference a − b of the two rows' values on each shape, and a
percentile bootstrap over shapes (resample shape indices with replacement) for its interval
(docs/design.md §7). Two cases:

- :func:`paired_bootstrap` — a statistic of per-shape values (Chamfer, F-score, IoU …): the
  estimate is ``statistic(a − b)``, the bootstrap resamples the differences.
- :func:`bootstrap_set_difference` — a statistic of the whole set (a Fréchet distance, KID) that
  is not a mean of per-shape numbers: each resample draws one set of shape indices and the
  caller's function evaluates both rows on exactly those shapes.

:func:`seed_spread` is the separate seeds column: the sample standard deviation of a row's
value over training seeds. It measures training noise, the intervals measure the finite set
of shapes; a table shows both and does not fold one into the other.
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
