"""Bootstrap intervals over shapes, over shapes and seeds, and the seeds column, against closed forms
and Monte Carlo."""

import numpy as np
import pytest

from dg3dlab.experiments.frechet import (MultiViewFeatures, multiview_difference_fn, multiview_fd,
                                         multiview_kid)
from dg3dlab.experiments.stats import (Interval, bootstrap_set_difference, hierarchical_bootstrap,
                                       hierarchical_set_difference, paired_bootstrap, seed_spread)


def test_constant_differences_give_a_zero_width_interval_at_that_constant():
    rng = np.random.default_rng(1)
    b = rng.normal(size=25)
    iv = paired_bootstrap(b + 0.25, b)
    assert iv.estimate == pytest.approx(0.25, abs=1e-12)
    assert iv.low == pytest.approx(0.25, abs=1e-12) and iv.high == pytest.approx(0.25, abs=1e-12)
    assert iv.width == pytest.approx(0, abs=1e-12) and iv.n == 25 and iv.level == 0.95


def test_the_95_percent_interval_covers_the_true_mean_about_95_percent_of_the_time():
    # a, b per-shape values whose differences are N(μ, 1): coverage of μ over repeated draws
    rng = np.random.default_rng(2024)
    mu, n, repeats = 0.3, 40, 200
    covered = widths = 0
    for r in range(repeats):
        b = rng.normal(size=n)
        a = b + rng.normal(mu, 1.0, size=n)
        iv = paired_bootstrap(a, b, n_boot=2000, seed=r)
        covered += iv.low <= mu <= iv.high
        widths += iv.width
    coverage = covered / repeats
    assert 0.90 <= coverage <= 0.99, coverage
    # and the width is the normal theory's 2 · 1.96 σ/√n, not merely wide enough to cover
    assert widths / repeats == pytest.approx(2 * 1.96 / np.sqrt(n), rel=0.1)


def test_a_too_narrow_interval_would_fail_the_coverage_check():
    # the coverage check above must be able to fail: a 50 % interval covers about half the time
    rng = np.random.default_rng(7)
    hits = []
    for i in range(200):
        iv = paired_bootstrap(rng.normal(size=30), np.zeros(30), level=0.5, seed=i)
        hits.append(iv.low <= 0 <= iv.high)
    assert not 0.90 <= np.mean(hits) <= 0.99


def test_determinism_by_seed():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=30), rng.normal(size=30)
    assert paired_bootstrap(a, b, seed=5) == paired_bootstrap(a, b, seed=5)
    assert paired_bootstrap(a, b, seed=5) != paired_bootstrap(a, b, seed=6)
    fn = lambda idx: (a[idx].mean(), b[idx].mean())  # noqa: E731
    assert bootstrap_set_difference(fn, 30, seed=5) == bootstrap_set_difference(fn, 30, seed=5)


def test_excludes_zero_both_ways_and_the_format():
    rng = np.random.default_rng(4)
    b = rng.normal(size=50)
    worse = paired_bootstrap(b + 1.0 + 0.1 * rng.normal(size=50), b)
    better = paired_bootstrap(b - 1.0 + 0.1 * rng.normal(size=50), b)
    same = paired_bootstrap(b + rng.normal(size=50), b + rng.normal(size=50))
    assert worse.excludes_zero and worse.low > 0
    assert better.excludes_zero and better.high < 0
    assert same.low < 0 < same.high and not same.excludes_zero
    assert not Interval(0.0, 0.0, 0.0, 3).excludes_zero
    iv = Interval(-0.0021, -0.0030, -0.0012, 12)
    assert iv.format(4) == "\u22120.0021 [\u22120.0030, \u22120.0012]"
    assert Interval(0.5, -0.25, 1.0, 12).format(2) == "0.50 [\u22120.25, 1.00]"


def test_other_statistics_and_bad_input():
    a = np.array([0.0, 0.0, 0.0, 10.0, 0.0])
    med = paired_bootstrap(a, np.zeros(5), statistic=np.median)
    assert med.estimate == 0.0
    # a statistic without an axis argument goes the per-resample way and agrees
    trimmed = paired_bootstrap(a, np.zeros(5), statistic=lambda d: float(np.median(d)))
    assert trimmed == med
    with pytest.raises(ValueError, match="one value per shape"):
        paired_bootstrap(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        paired_bootstrap(np.array([1.0, np.nan]), np.zeros(2))
    with pytest.raises(ValueError, match="level"):
        paired_bootstrap(np.zeros(3), np.zeros(3), level=95)


def test_the_set_bootstrap_of_a_mean_is_the_paired_bootstrap():
    rng = np.random.default_rng(5)
    b = rng.normal(size=20)
    a = b + rng.normal(0.2, 0.5, size=20)
    fn = lambda idx: (a[idx].mean(), b[idx].mean())  # noqa: E731
    paired = paired_bootstrap(a, b, n_boot=500, seed=0)
    as_set = bootstrap_set_difference(fn, 20, n_boot=500, seed=0)
    # the same estimate; the same index draws at one seed give the same interval
    assert as_set.estimate == pytest.approx(paired.estimate, abs=1e-12)
    assert as_set.low == pytest.approx(paired.low, abs=1e-9)
    assert as_set.high == pytest.approx(paired.high, abs=1e-9)
    # and other draws a similar one
    other = bootstrap_set_difference(fn, 20, n_boot=2000, seed=11)
    assert abs(other.low - paired.low) < 0.2 * paired.width
    assert abs(other.high - paired.high) < 0.2 * paired.width


def _features(rng, n_shapes, shift=0.0, views=3, dim=16):
    return MultiViewFeatures(rng.normal(shift, 1.0, size=(views, n_shapes, dim)), "FD-HOG")


@pytest.mark.parametrize("metric", ["fd", "kid"])
def test_the_set_bootstrap_of_the_multiview_metric_against_the_fine_shapes(metric):
    rng = np.random.default_rng(6)
    fine = _features(rng, 16)
    near = MultiViewFeatures(fine.features + 0.3 * rng.normal(size=fine.features.shape), "FD-HOG")
    far = MultiViewFeatures(fine.features + 0.3 * rng.normal(size=fine.features.shape) + 1.5, "FD-HOG")
    full = (lambda x: multiview_fd(x, fine).mean) if metric == "fd" else \
        (lambda x: multiview_kid(x, fine)[0])
    iv = bootstrap_set_difference(multiview_difference_fn(far, near, fine, metric), 16, n_boot=200)
    assert iv.estimate == pytest.approx(full(far) - full(near), rel=1e-9)
    assert iv.excludes_zero and iv.low > 0 and iv.n == 16
    same = bootstrap_set_difference(multiview_difference_fn(near, near, fine, metric), 16, n_boot=50)
    assert (same.estimate, same.low, same.high) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="same shapes"):
        multiview_difference_fn(far, near.subset(np.arange(8)), fine)
    with pytest.raises(ValueError, match="unknown metric"):
        multiview_difference_fn(far, near, fine, "fid")


@pytest.mark.parametrize("offset", [0.0, 5.0])
def test_the_gram_form_of_a_resample_equals_the_metrics_on_the_subset(offset):
    # fn works from Gram matrices formed once; on a resample with repeated shapes it must give
    # what multiview_fd / multiview_kid give on the resampled features — also for features far
    # from the origin (HOG is non-negative), where a careless Gram form loses digits
    rng = np.random.default_rng(8)
    fine, row, ref = (MultiViewFeatures(offset + rng.random((3, 12, 200)), "FD-HOG") for _ in range(3))
    idx = rng.integers(0, 12, size=12)
    assert len(set(idx)) < 12
    t = fine.subset(idx)
    fd_row, fd_ref = multiview_difference_fn(row, ref, fine, "fd")(idx)
    assert fd_row == pytest.approx(multiview_fd(row.subset(idx), t).mean, rel=1e-8)
    assert fd_ref == pytest.approx(multiview_fd(ref.subset(idx), t).mean, rel=1e-8)
    kid_row, kid_ref = multiview_difference_fn(row, ref, fine, "kid")(idx)
    assert kid_row == pytest.approx(multiview_kid(row.subset(idx), t)[0], rel=1e-8, abs=1e-12)
    assert kid_ref == pytest.approx(multiview_kid(ref.subset(idx), t)[0], rel=1e-8, abs=1e-12)


def test_seed_spread():
    assert seed_spread([0.7]) == 0.0
    assert seed_spread([1.0, 3.0]) == pytest.approx(np.sqrt(2.0))
    assert seed_spread([1.0, 2.0, 3.0, 4.0]) == pytest.approx(np.std([1, 2, 3, 4], ddof=1))
    with pytest.raises(ValueError):
        seed_spread([])


def test_ratio_of_means_against_a_hand_computed_resample_and_a_constant_ratio():
    from dg3dlab.experiments.stats import _resample_indices, ratio_of_means

    b = np.array([0.01, 0.02, 0.04, 0.03])
    flat = ratio_of_means(0.7 * b, b)                     # every shape at 0.7×: no spread at all
    assert np.isclose(flat.estimate, 0.7) and np.isclose(flat.low, 0.7) and np.isclose(flat.high, 0.7)
    a = np.array([0.005, 0.03, 0.02, 0.03])
    r = ratio_of_means(a, b, n_boot=400, seed=3)
    assert np.isclose(r.estimate, a.sum() / b.sum())
    idx = _resample_indices(4, 400, 3)
    boots = np.sort(a[idx].sum(1) / b[idx].sum(1))
    assert np.isclose(r.low, np.quantile(boots, 0.025)) and np.isclose(r.high, np.quantile(boots, 0.975))
    assert r.low < r.estimate < r.high
    with pytest.raises(ValueError, match="positive"):
        ratio_of_means(a, np.zeros(4))


# ------------------------------------------------------------- two levels: shapes and seeds

def _seeded_rows(rng, n_seeds, n_shapes, true_diff, seed_sd=1.0, noise_sd=0.3):
    """(seeds, shapes) values of a row and a reference row: a shape effect both share (paired),
    each training run's own offset (seed_sd, independent between the rows) and per-value noise."""
    shape = rng.normal(0.0, 1.0, n_shapes)
    a = true_diff + rng.normal(0.0, seed_sd, (n_seeds, 1)) + shape + rng.normal(0.0, noise_sd, (n_seeds, n_shapes))
    b = rng.normal(0.0, seed_sd, (n_seeds, 1)) + shape + rng.normal(0.0, noise_sd, (n_seeds, n_shapes))
    return a, b


@pytest.mark.parametrize("statistic", [np.mean, np.median, lambda d: float(np.mean(d))])
def test_one_seed_per_row_is_the_paired_bootstrap_exactly(statistic):
    rng = np.random.default_rng(9)
    b = rng.normal(size=35)
    a = b + rng.normal(0.1, 0.4, size=35)
    for seed in (0, 4):
        paired = paired_bootstrap(a, b, n_boot=700, seed=seed, level=0.9, statistic=statistic)
        for args in ((a[None, :], b[None, :]), (a, b)):      # (1, N) or 1-D: one seed
            two = hierarchical_bootstrap(*args, n_boot=700, seed=seed, level=0.9, statistic=statistic)
            assert (two.estimate, two.low, two.high, two.n, two.level) == \
                (paired.estimate, paired.low, paired.high, paired.n, paired.level)


def test_the_estimate_is_the_difference_of_the_all_seeds_all_shapes_means():
    rng = np.random.default_rng(10)
    a, b = rng.normal(size=(3, 20)), rng.normal(size=(5, 20))   # seed counts may differ
    iv = hierarchical_bootstrap(a, b, n_boot=200)
    assert iv.estimate == pytest.approx(a.mean() - b.mean(), abs=1e-12) and iv.n == 20
    assert iv.low <= iv.estimate <= iv.high


def test_the_seed_level_by_hand_two_runs_against_one():
    # no shape effect: every resample's value is the mean of the row's two drawn runs minus the
    # reference's one run, i.e. c0, (c0 + c1)/2 or c1 with chances 1/4, 1/2, 1/4 — so the 95 %
    # interval is [c0, c1] − d; the shapes-only interval of the seed means has no width at all
    c, d = np.array([[0.1], [0.7]]) * np.ones((2, 12)), np.full((1, 12), 0.2)
    iv = hierarchical_bootstrap(c, d, n_boot=4000, seed=1)
    assert iv.estimate == pytest.approx(0.2) and iv.low == pytest.approx(-0.1) and iv.high == pytest.approx(0.5)
    flat = paired_bootstrap(c.mean(0), d.mean(0))
    assert flat.width == pytest.approx(0, abs=1e-12)


def test_each_rows_seeds_are_drawn_on_their_own_unless_paired():
    rng = np.random.default_rng(12)
    a = rng.normal(size=(3, 25))
    # the same numbers in both rows: drawn independently the two seed means differ, drawn
    # together (paired_seeds: the same models evaluated twice) every resample's difference is 0
    apart = hierarchical_bootstrap(a, a.copy(), n_boot=500)
    together = hierarchical_bootstrap(a, a.copy(), n_boot=500, paired_seeds=True)
    assert apart.estimate == 0 and apart.low < 0 < apart.high
    assert (together.estimate, together.low, together.high) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="paired seeds"):
        hierarchical_bootstrap(a, a[:2], paired_seeds=True)
    with pytest.raises(ValueError, match="same shapes"):
        hierarchical_bootstrap(a, a[:, :5])
    with pytest.raises(ValueError, match="finite"):
        hierarchical_bootstrap(np.full((2, 3), np.nan), np.zeros((2, 3)))


def test_where_seeds_dominate_the_two_level_interval_is_wider_and_covers_about_95_percent():
    # each training run shifts all its shapes by N(0, 1), against per-shape noise of 0.3: the
    # shapes-only interval of the seed means is far too narrow and rarely covers the true
    # difference; resampling seeds too covers it at about the nominal rate with 20 seeds
    rng = np.random.default_rng(2025)
    true, repeats = 0.5, 200
    two_hits = flat_hits = 0
    for r in range(repeats):
        a, b = _seeded_rows(rng, 20, 30, true)
        two = hierarchical_bootstrap(a, b, n_boot=500, seed=r)
        flat = paired_bootstrap(a.mean(0), b.mean(0), n_boot=500, seed=r)
        assert two.width > 5 * flat.width
        two_hits += two.low <= true <= two.high
        flat_hits += flat.low <= true <= flat.high
    assert 0.90 <= two_hits / repeats <= 0.99, two_hits / repeats
    assert flat_hits / repeats < 0.3, flat_hits / repeats


def test_with_three_seeds_the_seed_level_under_covers():
    # what the docstring warns of: three runs per row give the bootstrap few distinct seed means
    # and (S − 1)/S of their variance, so the 95 % interval covers about 3 times in 4 — still far
    # above the shapes-only interval's
    rng = np.random.default_rng(2025)
    hits = []
    for r in range(200):
        a, b = _seeded_rows(rng, 3, 30, 0.5)
        iv = hierarchical_bootstrap(a, b, n_boot=500, seed=r)
        hits.append(iv.low <= 0.5 <= iv.high)
    assert 0.65 <= np.mean(hits) <= 0.88, np.mean(hits)


def test_the_set_version_with_seeds():
    rng = np.random.default_rng(13)
    a, b = rng.normal(size=(3, 20)), rng.normal(size=(2, 20))
    fn = lambda idx: (a[:, idx].mean(1), b[:, idx].mean(1))  # noqa: E731
    as_set = hierarchical_set_difference(fn, 20, 3, 2, n_boot=300, seed=2)
    direct = hierarchical_bootstrap(a, b, n_boot=300, seed=2)
    assert as_set.estimate == pytest.approx(direct.estimate, abs=1e-12)
    assert as_set.low == pytest.approx(direct.low, abs=1e-9) and as_set.high == pytest.approx(direct.high, abs=1e-9)
    # one seed per row: bootstrap_set_difference exactly
    one = lambda idx: ([a[0, idx].mean()], [b[0, idx].mean()])  # noqa: E731
    plain = bootstrap_set_difference(lambda idx: (a[0, idx].mean(), b[0, idx].mean()), 20, n_boot=300, seed=2)
    assert hierarchical_set_difference(one, 20, 1, 1, n_boot=300, seed=2) == plain
    paired = hierarchical_set_difference(lambda idx: (a[:, idx].mean(1), a[:, idx].mean(1)), 20, 3, 3,
                                         n_boot=100, paired_seeds=True)
    assert (paired.low, paired.high) == (0.0, 0.0)
    with pytest.raises(ValueError, match="values per resample"):
        hierarchical_set_difference(fn, 20, 2, 2, n_boot=10)


def test_the_one_row_interval_with_one_seed_is_the_plain_shape_bootstrap_of_the_mean():
    from dg3dlab.experiments.stats import hierarchical_mean

    rng = np.random.default_rng(13)
    a = rng.normal(1.0, 0.5, size=30)
    iv = hierarchical_mean(a, n_boot=800, seed=3, level=0.9)
    idx = np.random.default_rng(3).integers(0, 30, size=(800, 30))   # the shape draws, by hand
    low, high = np.quantile(a[idx].mean(axis=1), [(1 - 0.9) / 2, (1 + 0.9) / 2])
    assert (iv.estimate, iv.low, iv.high, iv.n, iv.level) == (pytest.approx(a.mean()), low, high, 30, 0.9)
    assert hierarchical_mean(a[None, :], n_boot=800, seed=3, level=0.9) == iv


def test_the_one_row_interval_is_the_difference_from_a_zero_row_and_seeds_widen_it():
    from dg3dlab.experiments.stats import hierarchical_mean

    rng = np.random.default_rng(14)
    a = rng.normal(size=(3, 25)) * 0.2 + rng.normal(size=(3, 1))   # three runs, each shifted
    iv = hierarchical_mean(a, n_boot=500, seed=2)
    diff = hierarchical_bootstrap(a, np.zeros((1, 25)), n_boot=500, seed=2)
    assert (iv.estimate, iv.low, iv.high) == (pytest.approx(diff.estimate), diff.low, diff.high)
    assert iv.width > 3 * hierarchical_mean(a.mean(0), n_boot=500, seed=2).width
    with pytest.raises(ValueError, match="finite"):
        hierarchical_mean(np.array([1.0, np.nan]))
