"""Statistics that can carry a verdict: several training seeds, many trials per seed.

A Table I row is a few training runs (seeds), each evaluated on the same trials. Two sources of
variance add up: between seeds (a run is one draw of initialisation and batch order) and within a
seed (trials). A row's interval must carry both, so every interval here is a *nested* bootstrap:
resample the seeds with replacement, then the trials within each resampled seed.

* :func:`row_summary`: a row's mean over seeds (the mean of the seed means), its nested-bootstrap
  interval and each seed's value.
* :func:`probability_of_improvement`: :math:`P(X > Y)`, the chance that a trial of row X scores
  above a trial of row Y (ties count one half), averaged over every pair of seeds, as in
  Agarwal et al., *Deep RL at the edge of the statistical precipice* (2021; rliable's estimator);
  each pair's value is the Mann-Whitney :math:`U` statistic over the product of the trial counts.
  Its interval is the same nested bootstrap, on both rows independently.
* :func:`named_tests`: on the pooled trials, Barnard's exact test of the completed-trial counts
  (``scipy.stats.barnard_exact``) and a two-sided permutation test of the mean success
  (``scipy.stats.permutation_test``). Pooling ignores the seed structure: it answers "do these
  trials differ", not "do these training recipes differ"; the nested interval answers the latter.
* :func:`compare`: the verdict on two rows -- higher, lower or inconclusive -- from the seeds on
  each side and the nested interval of their difference.
* :func:`minimum_detectable_difference`: the smallest difference of two rows' means that a design
  of ``k`` seeds by ``n`` trials detects with the given power, from the variance components.
* :func:`compare_paired` and :func:`compare_ratios_paired`: the same verdicts for an intervention
  on the same training runs (a test-time switch, or a run re-trained with the same seed), each
  evaluated on the same trials: seeds and trials are resampled *together* on both sides, so that
  what the runs and the trials share cancels in the difference.

Every function takes per-seed arrays of trial scores (success in [0, 1], or completion 0/1) and a
seed for its random draws, so the same inputs give the same intervals.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: Bootstrap resamples of every interval.
N_BOOT = 4000


def _seeds(per_seed: Sequence[Sequence[float]], what: str = "row") -> list[np.ndarray]:
    arrays = [np.asarray(x, dtype=float).ravel() for x in per_seed]
    if not arrays or any(a.size == 0 for a in arrays):
        raise ValueError(f"the {what} needs at least one seed, and every seed at least one trial")
    if any(not np.all(np.isfinite(a)) for a in arrays):
        raise ValueError(f"the {what} holds a trial score that is not a finite number")
    return arrays


def nested_bootstrap(per_seed: Sequence[Sequence[float]], n_boot: int = N_BOOT, seed: int = 0) -> np.ndarray:
    """Resampled means of seed means: seeds with replacement, then trials within each seed.

    Args:
        per_seed: One array of trial scores per training seed.
        n_boot: Number of resamples.
        seed: Seed of the resampling.

    Returns:
        ``(n_boot,)`` resampled row means.
    """
    arrays = _seeds(per_seed)
    rng = np.random.default_rng(seed)
    k = len(arrays)
    out = np.empty(n_boot)
    picks = rng.integers(0, k, size=(n_boot, k))
    for b in range(n_boot):
        means = [arrays[i][rng.integers(0, arrays[i].size, arrays[i].size)].mean() for i in picks[b]]
        out[b] = float(np.mean(means))
    return out


def nested_ratio_bootstrap(
    per_seed: Sequence[tuple[Sequence[float], Sequence[float]]], n_boot: int = N_BOOT, seed: int = 0
) -> tuple[float, np.ndarray]:
    """A fraction of things that cluster within trials (carries, cans), over seeds and trials.

    Each seed's value is ``sum(num) / sum(den)`` over its trials; the row's value is the mean of the
    seed values. Resampling is nested as in :func:`nested_bootstrap`: seeds, then trials within
    each seed (a trial's ``num`` and ``den`` together). A resampled seed with no things at all
    (``den`` summing to 0) is left out of its resample's mean.

    Args:
        per_seed: Per training seed, ``(num, den)``: per-trial counts of the things counted and of
            all things.
        n_boot: Number of resamples.
        seed: Seed of the resampling.

    Returns:
        ``(value, resampled)``: the row's fraction and ``(n_boot,)`` resampled fractions.

    Raises:
        ValueError: No seed, mismatched counts, or no thing in any seed.
    """
    pairs = [(np.asarray(n, float).ravel(), np.asarray(d, float).ravel()) for n, d in per_seed]
    if not pairs or any(n.size != d.size or n.size == 0 for n, d in pairs):
        raise ValueError("each seed needs per-trial counts (num, den) of the same, non-zero length")
    if not any(d.sum() > 0 for _, d in pairs):
        raise ValueError("no seed holds anything to count (every den sums to 0)")
    value = float(np.mean([n.sum() / d.sum() for n, d in pairs if d.sum() > 0]))
    rng = np.random.default_rng(seed)
    out = np.full(n_boot, np.nan)
    for b in range(n_boot):
        vals = []
        for i in rng.integers(0, len(pairs), len(pairs)):
            n, d = pairs[i]
            idx = rng.integers(0, n.size, n.size)
            if d[idx].sum() > 0:
                vals.append(n[idx].sum() / d[idx].sum())
        out[b] = np.mean(vals) if vals else np.nan
    return value, out


@dataclass(frozen=True)
class RowSummary:
    """A row over its seeds: the mean of seed means, its 95 % nested interval, each seed's mean."""

    mean: float
    ci95: tuple[float, float]
    per_seed: tuple[float, ...]
    trials: tuple[int, ...]

    def as_dict(self) -> dict:
        return {
            "mean": self.mean,
            "ci95": list(self.ci95),
            "per_seed": list(self.per_seed),
            "trials": list(self.trials),
        }


def row_summary(per_seed: Sequence[Sequence[float]], n_boot: int = N_BOOT, seed: int = 0) -> RowSummary:
    """The mean over seeds with its nested-bootstrap 95 % interval (percentile) and each seed's mean."""
    arrays = _seeds(per_seed)
    boot = nested_bootstrap(arrays, n_boot, seed)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    means = tuple(float(a.mean()) for a in arrays)
    return RowSummary(float(np.mean(means)), (float(lo), float(hi)), means, tuple(a.size for a in arrays))


def _poi(xs: list[np.ndarray], ys: list[np.ndarray]) -> float:
    from scipy.stats import mannwhitneyu

    vals = []
    for x in xs:
        for y in ys:
            u = mannwhitneyu(x, y, alternative="two-sided", method="asymptotic").statistic
            vals.append(float(u) / (x.size * y.size))  # U of x: pairs with x > y, ties one half
    return float(np.mean(vals))


@dataclass(frozen=True)
class Improvement:
    """:math:`P(X > Y)` with its 95 % nested-bootstrap interval; 0.5 means no difference."""

    p: float
    ci95: tuple[float, float]

    def as_dict(self) -> dict:
        return {"p": self.p, "ci95": list(self.ci95)}


def probability_of_improvement(
    x_per_seed: Sequence[Sequence[float]],
    y_per_seed: Sequence[Sequence[float]],
    n_boot: int = 1000,
    seed: int = 0,
) -> Improvement:
    """The probability that a trial of row X scores above one of row Y (rliable's estimator).

    Args:
        x_per_seed: Row X, one array of trial scores per seed.
        y_per_seed: Row Y, the same.
        n_boot: Resamples of the nested bootstrap (each row resampled on its own).
        seed: Seed of the resampling.
    """
    xs, ys = _seeds(x_per_seed, "row X"), _seeds(y_per_seed, "row Y")
    rng = np.random.default_rng(seed)

    def resample(arrays):
        chosen = rng.integers(0, len(arrays), len(arrays))
        return [arrays[i][rng.integers(0, arrays[i].size, arrays[i].size)] for i in chosen]

    boot = [_poi(resample(xs), resample(ys)) for _ in range(n_boot)]
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return Improvement(_poi(xs, ys), (float(lo), float(hi)))


def named_tests(
    x_per_seed: Sequence[Sequence[float]],
    y_per_seed: Sequence[Sequence[float]],
    x_completed: Sequence[Sequence[float]] | None = None,
    y_completed: Sequence[Sequence[float]] | None = None,
    n_resamples: int = 9999,
    seed: int = 0,
) -> dict:
    """Two named tests on the pooled trials of two rows, with their p-values.

    Args:
        x_per_seed, y_per_seed: The rows' trial scores (success), per seed.
        x_completed, y_completed: The rows' completed trials (0/1), per seed; ``None``: a trial counts
            as completed when its score is 1.
        n_resamples: Permutations of the permutation test.
        seed: Seed of the permutations.

    Returns:
        ``{"permutation": {"difference", "p_value"}, "barnard": {"completed", "trials", "p_value"}}``:
        the permutation test of the difference of mean success (X minus Y, two-sided), and Barnard's
        exact test (two-sided, pooled score statistic) of the completed counts.
    """
    from scipy.stats import barnard_exact, permutation_test

    x = np.concatenate(_seeds(x_per_seed, "row X"))
    y = np.concatenate(_seeds(y_per_seed, "row Y"))
    perm = permutation_test(
        (x, y),
        lambda a, b, axis: np.mean(a, axis=axis) - np.mean(b, axis=axis),
        permutation_type="independent",
        alternative="two-sided",
        n_resamples=n_resamples,
        vectorized=True,
        random_state=np.random.default_rng(seed),
    )
    cx = np.concatenate(_seeds(x_completed, "row X")) if x_completed is not None else (x >= 1.0)
    cy = np.concatenate(_seeds(y_completed, "row Y")) if y_completed is not None else (y >= 1.0)
    sx, sy = int(np.sum(cx)), int(np.sum(cy))
    table = [[sx, sy], [cx.size - sx, cy.size - sy]]
    barnard = barnard_exact(table, alternative="two-sided")
    return {
        "permutation": {"difference": float(x.mean() - y.mean()), "p_value": float(perm.pvalue)},
        "barnard": {
            "completed": [sx, sy],
            "trials": [int(cx.size), int(cy.size)],
            "p_value": float(barnard.pvalue),
        },
    }


def variance_components(per_seed: Sequence[Sequence[float]]) -> tuple[float, float]:
    """The between-seed and within-seed variances of a row (one-way random-effects ANOVA, method of
    moments; the between part is clipped at 0).

    Returns:
        ``(sigma2_between, sigma2_within)``.
    """
    arrays = _seeds(per_seed)
    within = float(np.mean([a.var(ddof=1) if a.size > 1 else 0.0 for a in arrays]))
    means = np.array([a.mean() for a in arrays])
    n = float(np.mean([a.size for a in arrays]))
    between = float(max(0.0, (means.var(ddof=1) if means.size > 1 else 0.0) - within / n))
    return between, within


def minimum_detectable_difference(
    sigma2_between: float,
    sigma2_within: float,
    n_seeds: int,
    n_trials: int,
    alpha: float = 0.05,
    power: float = 0.8,
) -> float:
    """The smallest difference of two rows' means (each ``n_seeds`` x ``n_trials``) detected with ``power``.

    A row's mean of seed means has variance :math:`\\sigma_b^2/k + \\sigma_w^2/(k n)`; the difference of
    two rows twice that; a two-sided test at level ``alpha`` detects
    :math:`(z_{1-\\alpha/2} + z_{power}) \\sqrt{2 (\\sigma_b^2/k + \\sigma_w^2/(k n))}` (normal
    approximation).

    Raises:
        ValueError: Non-positive counts, negative variances, or ``alpha``/``power`` outside (0, 1).
    """
    from scipy.stats import norm

    if n_seeds < 1 or n_trials < 1:
        raise ValueError(f"a design needs at least one seed and one trial, got {n_seeds} x {n_trials}")
    if sigma2_between < 0 or sigma2_within < 0:
        raise ValueError("variances cannot be negative")
    if not (0 < alpha < 1 and 0 < power < 1):
        raise ValueError(f"alpha and power must lie in (0, 1), got {alpha} and {power}")
    var_row = sigma2_between / n_seeds + sigma2_within / (n_seeds * n_trials)
    return float((norm.ppf(1 - alpha / 2) + norm.ppf(power)) * np.sqrt(2 * var_row))


#: An ordering of two rows needs at least this many training seeds on each side.
MIN_SEEDS = 2


@dataclass(frozen=True)
class Ordering:
    """Row X against row Y: the verdict and the numbers that decide it.

    Attributes:
        verdict: ``higher`` or ``lower`` (X against Y), or ``inconclusive``.
        difference: Mean of X minus mean of Y (means of seed means).
        ci95: 95 % nested-bootstrap interval of the difference (each row resampled on its own).
        improvement: :math:`P(X > Y)` with its interval.
        seeds: Training seeds of X and of Y.
        why: Why the verdict is what it is, in a few words.
        paired: Whether X and Y are the same runs and trials (:func:`compare_paired`).
    """

    verdict: str
    difference: float
    ci95: tuple[float, float]
    improvement: Improvement
    seeds: tuple[int, int]
    why: str
    paired: bool = False

    def describe(self, against: str = "", scale: float = 100.0, unit: str = "points") -> str:
        """The ordering in words, e.g. ``higher than Y (+12.0 points, 95 % CI +3.1 to +20.5; ...)``.

        Args:
            against: What row Y is, for the words (``"the base"``); empty: the verdict alone.
            scale: Factor of the difference in the words (100: success in points).
            unit: Unit of the scaled difference.
        """
        p = self.improvement
        improvement = f"probability of improvement {p.p:.2f}, {p.ci95[0]:.2f}-{p.ci95[1]:.2f}; "
        return _describe(self, against, scale, unit, improvement)

    def as_dict(self) -> dict:
        return {
            "verdict": self.verdict,
            "difference": self.difference,
            "ci95": list(self.ci95),
            "improvement": self.improvement.as_dict(),
            "seeds": list(self.seeds),
            "why": self.why,
            "paired": self.paired,
        }


def compare(
    x_per_seed: Sequence[Sequence[float]],
    y_per_seed: Sequence[Sequence[float]],
    min_seeds: int = MIN_SEEDS,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> Ordering:
    """Whether row X scores higher or lower than row Y, or whether the evidence cannot tell.

    An ordering needs at least ``min_seeds`` training seeds on each side and a 95 % nested-bootstrap
    interval of the difference of the means that excludes 0; anything less is ``inconclusive``
    (with one seed a row's interval holds only its trials, not the variation between training runs).

    Args:
        x_per_seed: Row X, one array of trial scores per seed.
        y_per_seed: Row Y, the same.
        min_seeds: Seeds each row needs before it can be ordered.
        n_boot: Resamples of the difference's interval.
        seed: Seed of the resampling.
    """
    xs, ys = _seeds(x_per_seed, "row X"), _seeds(y_per_seed, "row Y")
    diff_boot = nested_bootstrap(xs, n_boot, seed) - nested_bootstrap(ys, n_boot, seed + 1)
    lo, hi = (float(v) for v in np.percentile(diff_boot, [2.5, 97.5]))
    diff = float(np.mean([x.mean() for x in xs]) - np.mean([y.mean() for y in ys]))
    poi = probability_of_improvement(xs, ys, n_boot=min(n_boot, 1000), seed=seed)
    verdict, why = _order((len(xs), len(ys)), lo, hi, min_seeds)
    return Ordering(verdict, diff, (lo, hi), poi, (len(xs), len(ys)), why)


def _order(seeds: tuple[int, int], lo: float, hi: float, min_seeds: int) -> tuple[str, str]:
    """The verdict of :func:`compare` and :func:`compare_ratios` from the seeds a side and the 95 %
    interval ``(lo, hi)`` of the difference, with why in a few words."""
    if min(seeds) < min_seeds:
        return "inconclusive", f"an ordering needs {min_seeds} training seeds on each side"
    if lo > 0:
        return "higher", "the interval of the difference lies above 0"
    if hi < 0:
        return "lower", "the interval of the difference lies below 0"
    return "inconclusive", "the interval of the difference holds 0"


@dataclass(frozen=True)
class RatioOrdering:
    """Row X against row Y on a fraction of things that cluster within trials (carries, cans).

    Attributes:
        verdict: ``higher`` or ``lower`` (X against Y), or ``inconclusive``.
        difference: X's fraction minus Y's (each the mean of its seeds' fractions).
        ci95: 95 % interval of the difference, each row resampled on its own by
            :func:`nested_ratio_bootstrap`.
        seeds: Training seeds of X and of Y.
        why: Why the verdict is what it is, in a few words.
        paired: Whether X and Y are the same runs and trials (:func:`compare_ratios_paired`).
    """

    verdict: str
    difference: float
    ci95: tuple[float, float]
    seeds: tuple[int, int]
    why: str
    paired: bool = False

    def describe(self, against: str = "", scale: float = 100.0, unit: str = "points") -> str:
        """The ordering in words, as :meth:`Ordering.describe` gives it (without the improvement)."""
        return _describe(self, against, scale, unit)


def _describe(o, against: str, scale: float, unit: str, middle: str = "") -> str:
    """The words of :meth:`Ordering.describe` and :meth:`RatioOrdering.describe`; ``middle`` goes
    between the interval and the seeds."""
    d, (lo, hi) = scale * o.difference, (scale * o.ci95[0], scale * o.ci95[1])
    word = o.verdict
    if against:
        word += f" against {against}" if o.verdict == "inconclusive" else f" than {against}"
    return (
        f"{word} ({d:+.1f} {unit}, 95 % CI {lo:+.1f} to {hi:+.1f}; {middle}{o.seeds[0]} and "
        f"{o.seeds[1]} training seeds{', paired by run and trial' if o.paired else ''}; {o.why})"
    )


def compare_ratios(
    x_per_seed: Sequence[tuple[Sequence[float], Sequence[float]]],
    y_per_seed: Sequence[tuple[Sequence[float], Sequence[float]]],
    min_seeds: int = MIN_SEEDS,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> RatioOrdering:
    """Whether row X's fraction is higher or lower than row Y's, or whether the evidence cannot tell.

    The rule of :func:`compare`: at least ``min_seeds`` training seeds on each side and a 95 %
    interval of the difference that excludes 0; anything less is ``inconclusive``.

    Args:
        x_per_seed: Row X, per training seed ``(num, den)``: per-trial counts of the things counted
            and of all things (:func:`nested_ratio_bootstrap`).
        y_per_seed: Row Y, the same.
        min_seeds: Seeds each row needs before it can be ordered.
        n_boot: Resamples of the difference's interval.
        seed: Seed of the resampling.

    Raises:
        ValueError: As :func:`nested_ratio_bootstrap`, for either row.
    """
    x, xb = nested_ratio_bootstrap(x_per_seed, n_boot, seed)
    y, yb = nested_ratio_bootstrap(y_per_seed, n_boot, seed + 1)
    lo, hi = (float(v) for v in np.nanpercentile(xb - yb, [2.5, 97.5]))
    n = (len(x_per_seed), len(y_per_seed))
    verdict, why = _order(n, lo, hi, min_seeds)
    return RatioOrdering(verdict, float(x - y), (lo, hi), n, why)


def _paired_seeds(x_per_seed, y_per_seed, ratio: bool) -> list[tuple]:
    """The pairs of :func:`compare_paired` (``ratio``: of :func:`compare_ratios_paired`), checked."""
    if len(x_per_seed) != len(y_per_seed) or not len(x_per_seed):
        raise ValueError(
            f"a paired comparison needs the same training seeds on both sides, got {len(x_per_seed)} "
            f"and {len(y_per_seed)}: pass only the seeds that both sides have, in the same order"
        )
    pairs = []
    for i, (x, y) in enumerate(zip(x_per_seed, y_per_seed)):
        if ratio:
            x, y = [tuple(np.asarray(a, float).ravel() for a in side) for side in (x, y)]
            sizes = {a.size for a in (*x, *y)}
        else:
            x, y = _seeds([x], "row X")[0], _seeds([y], "row Y")[0]
            sizes = {x.size, y.size}
        if len(sizes) != 1 or 0 in sizes:
            raise ValueError(
                f"training seed {i}: a paired comparison needs the same trials on both sides (same "
                f"evaluation seeds, in the same order), got trial counts {sorted(sizes)}"
            )
        pairs.append((x, y))
    return pairs


def compare_paired(
    x_per_seed: Sequence[Sequence[float]],
    y_per_seed: Sequence[Sequence[float]],
    min_seeds: int = MIN_SEEDS,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> Ordering:
    """Whether an intervention X raises or lowers a score against Y on the same runs and trials.

    ``x_per_seed[i]`` and ``y_per_seed[i]`` are one training seed, and their entries one trial each,
    in the same order (the same evaluation seeds). The interval of the difference resamples the
    seeds, then the trials within each, with the same picks on both sides: the difference of one
    resample is the mean over the picked seeds of the mean paired trial difference. The rule of
    :func:`compare` decides: ``min_seeds`` seeds (pairs) and an interval that excludes 0. The
    probability of improvement beside it is :func:`probability_of_improvement` of the two sides as
    rows (not paired): it says how the trials' scores overlap, the paired interval decides.

    Args:
        x_per_seed: X (the intervention), one array of trial scores per training seed.
        y_per_seed: Y (the runs without it), the same seeds and trials.
        min_seeds: Pairs of seeds needed before an ordering.
        n_boot: Resamples of the difference's interval.
        seed: Seed of the resampling.

    Raises:
        ValueError: The two sides differ in their seeds or in a seed's trials.
    """
    pairs = _paired_seeds(x_per_seed, y_per_seed, ratio=False)
    deltas = [x - y for x, y in pairs]
    boot = nested_bootstrap(deltas, n_boot, seed)
    lo, hi = (float(v) for v in np.percentile(boot, [2.5, 97.5]))
    xs, ys = [x for x, _ in pairs], [y for _, y in pairs]
    poi = probability_of_improvement(xs, ys, n_boot=min(n_boot, 1000), seed=seed)
    verdict, why = _order((len(pairs), len(pairs)), lo, hi, min_seeds)
    difference = float(np.mean([d.mean() for d in deltas]))
    return Ordering(verdict, difference, (lo, hi), poi, (len(pairs),) * 2, why, paired=True)


def compare_ratios_paired(
    x_per_seed: Sequence[tuple[Sequence[float], Sequence[float]]],
    y_per_seed: Sequence[tuple[Sequence[float], Sequence[float]]],
    min_seeds: int = MIN_SEEDS,
    n_boot: int = N_BOOT,
    seed: int = 0,
) -> RatioOrdering:
    """:func:`compare_ratios` for an intervention on the same runs and trials (see
    :func:`compare_paired`): per training seed ``(num, den)`` per trial on both sides, resampled with
    the same picks of seeds and trials. A resampled seed whose trials hold nothing to count on
    either side is left out of that resample.

    Raises:
        ValueError: The two sides differ in their seeds or in a seed's trials, or nothing is counted.
    """
    pairs = _paired_seeds(x_per_seed, y_per_seed, ratio=True)
    if not any(xd.sum() > 0 and yd.sum() > 0 for (_, xd), (_, yd) in pairs):
        raise ValueError("no training seed holds anything to count on both sides (every den sums to 0)")

    def diff(idx_of_seed):
        vals = []
        for (xn, xd), (yn, yd), idx in idx_of_seed:
            if xd[idx].sum() > 0 and yd[idx].sum() > 0:
                vals.append(xn[idx].sum() / xd[idx].sum() - yn[idx].sum() / yd[idx].sum())
        return np.mean(vals) if vals else np.nan

    value = float(diff([(x, y, slice(None)) for x, y in pairs]))
    rng = np.random.default_rng(seed)
    out = np.empty(n_boot)
    for b in range(n_boot):
        picks = rng.integers(0, len(pairs), len(pairs))
        out[b] = diff([(*pairs[i], rng.integers(0, pairs[i][0][0].size, pairs[i][0][0].size)) for i in picks])
    lo, hi = (float(v) for v in np.nanpercentile(out, [2.5, 97.5]))
    verdict, why = _order((len(pairs), len(pairs)), lo, hi, min_seeds)
    return RatioOrdering(verdict, value, (lo, hi), (len(pairs),) * 2, why, paired=True)
