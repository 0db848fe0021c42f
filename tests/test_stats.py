"""The campaign's statistics: nested bootstrap, probability of improvement, named tests and power."""

from __future__ import annotations

import numpy as np
import pytest

from uaf_mini.analysis import stats


def test_row_summary_is_the_mean_of_seed_means_with_an_interval_around_it():
    rows = [[1, 0, 1, 1], [0, 0, 1, 0], [1, 1, 1, 1, 1, 1]]
    s = stats.row_summary(rows, seed=3)
    assert s.per_seed == (0.75, 0.25, 1.0) and s.trials == (4, 4, 6)
    assert s.mean == pytest.approx(2.0 / 3.0)
    assert s.ci95[0] < s.mean < s.ci95[1]
    assert stats.row_summary(rows, seed=3) == s  # the same seed gives the same interval
    flat = stats.row_summary([[1, 1, 1], [1, 1]])
    assert flat.ci95 == (1.0, 1.0)


def test_the_nested_interval_carries_the_variance_between_seeds():
    """Same pooled trials, different seed structure: seeds that disagree give a much wider interval."""
    agree = [[0, 1] * 25, [0, 1] * 25, [0, 1] * 25]
    disagree = [[1] * 50, [0] * 50, [0, 1] * 25]
    assert np.mean(np.concatenate(agree)) == np.mean(np.concatenate(disagree))
    wa = np.diff(stats.row_summary(agree).ci95)[0]
    wd = np.diff(stats.row_summary(disagree).ci95)[0]
    assert wd > 3 * wa


def test_probability_of_improvement():
    ones, zeros = [[1.0] * 10] * 3, [[0.0] * 10] * 3
    assert stats.probability_of_improvement(ones, zeros, n_boot=50).p == 1.0
    assert stats.probability_of_improvement(zeros, ones, n_boot=50).p == 0.0
    same = stats.probability_of_improvement(ones, ones, n_boot=50)
    assert same.p == 0.5 and same.ci95 == (0.5, 0.5)  # ties count one half
    rng = np.random.default_rng(0)
    x = [rng.uniform(0.2, 1.0, 30) for _ in range(3)]
    y = [rng.uniform(0.0, 0.8, 30) for _ in range(3)]
    xy, yx = (
        stats.probability_of_improvement(x, y, n_boot=200),
        stats.probability_of_improvement(y, x, n_boot=200),
    )
    assert xy.p + yx.p == pytest.approx(1.0)
    assert 0.5 < xy.p and xy.ci95[0] < xy.p < xy.ci95[1]


def test_named_tests_tell_clear_differences_from_none():
    a = [[1.0] * 25 + [0.0] * 5] * 2
    b = [[1.0] * 5 + [0.0] * 25] * 2
    t = stats.named_tests(a, b, n_resamples=999)
    assert t["barnard"]["completed"] == [50, 10] and t["barnard"]["trials"] == [60, 60]
    assert t["barnard"]["p_value"] < 1e-6 and t["permutation"]["p_value"] < 0.01
    assert t["permutation"]["difference"] == pytest.approx(40 / 60)
    same = stats.named_tests(a, a, n_resamples=999)
    assert same["barnard"]["p_value"] > 0.9 and same["permutation"]["p_value"] > 0.9
    # partial credit: completion given separately
    c = stats.named_tests([[0.9, 0.5]], [[0.9, 0.5]], x_completed=[[1, 0]], y_completed=[[0, 0]])
    assert c["barnard"]["completed"] == [1, 0]


def test_the_minimum_detectable_difference_has_its_stated_power():
    """Simulate two rows that differ by the MDD: a z-test on their seed means rejects ~80 % of the time."""
    sb, sw, k, n = 0.01, 0.2, 3, 50
    mdd = stats.minimum_detectable_difference(sb, sw, k, n)
    assert mdd == pytest.approx((1.959964 + 0.841621) * np.sqrt(2 * (sb / k + sw / (k * n))), rel=1e-5)
    rng = np.random.default_rng(1)
    se = np.sqrt(2 * (sb / k + sw / (k * n)))
    reject = 0
    for _ in range(4000):
        means = []
        for shift in (0.0, mdd):
            seed_means = rng.normal(shift, np.sqrt(sb), k) + rng.normal(0, np.sqrt(sw / n), k)
            means.append(seed_means.mean())
        reject += abs(means[1] - means[0]) / se > 1.959964
    assert 0.77 < reject / 4000 < 0.83
    assert stats.minimum_detectable_difference(sb, sw, 6, n) < mdd  # more seeds, smaller MDD
    assert stats.minimum_detectable_difference(0.0, sw, 1, k * n) == pytest.approx(
        stats.minimum_detectable_difference(0.0, sw, k, n)
    )


def test_variance_components_recover_a_simulated_design():
    rng = np.random.default_rng(2)
    rows = [rng.normal(m, 0.3, 400) for m in rng.normal(0.5, 0.1, 40)]
    sb, sw = stats.variance_components(rows)
    assert sb == pytest.approx(0.01, rel=0.5) and sw == pytest.approx(0.09, rel=0.1)


@pytest.mark.parametrize("bad", [[], [[]], [[1.0], []], [[np.nan, 1.0]]])
def test_bad_rows_are_refused(bad):
    with pytest.raises(ValueError, match="row"):
        stats.row_summary(bad)


def test_a_bad_design_is_refused():
    with pytest.raises(ValueError, match="at least one seed"):
        stats.minimum_detectable_difference(0.1, 0.1, 0, 50)
    with pytest.raises(ValueError, match="alpha and power"):
        stats.minimum_detectable_difference(0.1, 0.1, 3, 50, power=1.0)


def test_compare_orders_two_rows_only_with_seeds_and_an_interval_that_excludes_zero():
    rng = np.random.default_rng(0)
    good = [rng.binomial(1, 0.85, 50) for _ in range(3)]
    poor = [rng.binomial(1, 0.35, 50) for _ in range(3)]
    up = stats.compare(good, poor, n_boot=1000)
    assert (
        up.verdict == "higher"
        and up.ci95[0] > 0
        and up.difference
        == pytest.approx(np.mean([g.mean() for g in good]) - np.mean([p.mean() for p in poor]))
    )
    assert stats.compare(poor, good, n_boot=1000).verdict == "lower"
    # the same large difference with one seed a side is not an ordering of training recipes
    one = stats.compare(good[:1], poor[:1], n_boot=1000)
    assert one.verdict == "inconclusive" and "2 training seeds" in one.why and one.ci95[0] > 0
    # seeds that disagree widen the interval over 0, even with the same pooled means
    split = stats.compare([[1] * 50, [0.2] * 50], [[0.6] * 50, [0.55] * 50], n_boot=1000)
    assert split.verdict == "inconclusive" and split.ci95[0] < 0 < split.ci95[1]
    text = up.describe()
    assert text.startswith("higher (+") and "3 and 3 training seeds" in text
    assert up.describe("B").startswith("higher than B (+")
    assert one.describe("B").startswith("inconclusive against B (+")
    assert stats.compare(good, poor, n_boot=1000) == up  # the same seed gives the same verdict


def test_a_paired_comparison_sees_an_effect_that_the_spread_between_runs_hides():
    rng = np.random.default_rng(1)
    # two runs that differ widely, each trial's difficulty shared by both evaluations of its run
    base = [np.clip(rng.normal(m, 0.25, 50), 0, 1) for m in (0.25, 0.75)]
    switched = [np.clip(b + 0.08 + rng.normal(0, 0.02, 50), 0, 1) for b in base]
    unpaired = stats.compare(switched, base, n_boot=1000)
    paired = stats.compare_paired(switched, base, n_boot=1000)
    assert unpaired.verdict == "inconclusive" and unpaired.ci95[0] < 0
    assert paired.verdict == "higher" and 0 < paired.ci95[0] < paired.difference < paired.ci95[1]
    assert paired.difference == pytest.approx(np.mean([(s - b).mean() for s, b in zip(switched, base)]))
    assert stats.compare_paired(base, switched, n_boot=1000).verdict == "lower"
    # with one pair a side it is still no ordering of training runs
    one = stats.compare_paired(switched[:1], base[:1], n_boot=1000)
    assert one.verdict == "inconclusive" and "2 training seeds" in one.why and one.ci95[0] > 0
    # no effect at all: the paired interval holds 0
    same = stats.compare_paired([b + rng.normal(0, 0.02, 50) for b in base], base, n_boot=1000)
    assert same.verdict == "inconclusive" and same.ci95[0] < 0 < same.ci95[1]
    assert stats.compare_paired(switched, base, n_boot=1000) == paired


def test_a_paired_ratio_comparison_resamples_the_trials_of_both_sides_together():
    rng = np.random.default_rng(2)
    carries = [rng.integers(0, 5, 30) for _ in range(2)]
    # the base's share between the modes differs by run; the switch adds about one carry in five
    base = [(rng.binomial(c, p), c) for c, p in zip(carries, (0.1, 0.5))]
    switched = [(np.minimum(c, b + rng.binomial(c - b, 0.3)), c) for b, c in base]
    paired = stats.compare_ratios_paired(switched, base, n_boot=1000)
    unpaired = stats.compare_ratios(switched, base, n_boot=1000)
    assert paired.verdict == "higher" and paired.ci95[0] > 0
    assert paired.ci95[1] - paired.ci95[0] < unpaired.ci95[1] - unpaired.ci95[0]
    share = [n.sum() / d.sum() for n, d in switched]
    base_share = [n.sum() / d.sum() for n, d in base]
    assert paired.difference == pytest.approx(np.mean(share) - np.mean(base_share))
    assert "2 and 2 training seeds, paired by run and trial;" in paired.describe("the base")
    assert "paired" not in unpaired.describe("the base")


@pytest.mark.parametrize(
    "x, y, match",
    [
        ([[1, 0, 1]], [[1, 0, 1], [0, 0, 1]], "same training seeds"),
        ([[1, 0, 1], [1, 1, 1]], [[1, 0], [0, 0, 1]], "training seed 0: .*same trials"),
        ([], [], "same training seeds"),
    ],
)
def test_a_paired_comparison_refuses_sides_that_do_not_pair(x, y, match):
    with pytest.raises(ValueError, match=match):
        stats.compare_paired(x, y)


def test_a_paired_ratio_comparison_refuses_sides_that_do_not_pair():
    with pytest.raises(ValueError, match="same trials"):
        stats.compare_ratios_paired([([0, 1], [1, 1])], [([0, 1, 1], [1, 1, 1])])
    with pytest.raises(ValueError, match="anything to count"):
        stats.compare_ratios_paired([([0, 0], [0, 0])], [([0, 1], [1, 1])])


def test_a_paired_verdict_says_that_it_is_paired():
    base = [np.full(20, 0.4), np.full(20, 0.6)]
    up = [b + 0.1 for b in base]
    assert (
        stats.compare_paired(up, base, n_boot=200)
        .describe("the base")
        .endswith(
            "2 and 2 training seeds, paired by run and trial; the interval of the difference lies above 0)"
        )
    )
