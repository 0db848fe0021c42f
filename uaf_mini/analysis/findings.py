"""The paper's findings as comparisons of Table I rows, and a verdict on each from the evidence.

Each finding of the paper rests on comparisons of two Table I rows of one task, with a direction
the paper observed:

* ``lower``: row X scores below row Y, by the paper's difference (``A-P`` below ``A`` on the cans);
* ``not_higher``: row X does not score above row Y by more than :data:`NEAR_BEST` (no row beats
  ``A`` by more than that: ``A`` is best or near best).

:func:`judge` turns one :class:`~uaf_mini.analysis.stats.Ordering` into *reproduced*, *not
reproduced* or *inconclusive*:

* ``lower`` is reproduced when X is ordered below Y (:func:`~uaf_mini.analysis.stats.compare`:
  two training seeds a side and an interval of the difference below 0); it is not reproduced when
  X is ordered above Y, or when the interval of the difference lies above the paper's
  difference (an effect as large as the paper's is ruled out);
* ``not_higher`` is not reproduced when X is ordered above Y by more than the margin, and
  reproduced when the upper end of the interval is below the margin (with the seeds an ordering
  needs).

Anything else, and any comparison of a row not made yet, is inconclusive. A finding is reproduced
when every one of its comparisons is, not reproduced when any one is not, and inconclusive
otherwise (:func:`verdict`).

F4, mode averaging, is not a comparison of success but a measure of the carries
(:mod:`uaf_mini.analysis.carries`): the share of a row's carries that cross the far rim between
the operator's two transport modes. :func:`mode_averaging` calls it reproduced when the nested
interval of that share lies above :data:`FREQUENT` (a frequent failure, as the paper saw it), not
reproduced when it lies below, each with the seeds an ordering needs, and inconclusive otherwise.

The fourth guideline, demonstrations with clearance, is judged by :func:`clearance`: the share of
carries that touch a rim or a standing can, for ``A`` trained on a recording with a larger carry
clearance against the campaign's ``A``, with the direction ``lower``
(:func:`~uaf_mini.analysis.stats.compare_ratios`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uaf_mini.analysis.stats import (
    MIN_SEEDS,
    Ordering,
    RatioOrdering,
    compare,
    compare_ratios,
    nested_ratio_bootstrap,
)

#: The paper's Table I as printed.
PAPER_TABLE_I = Path(__file__).resolve().parents[2] / "data" / "paper_table1.csv"
#: How far (mean success, 0-1) a row may score above ``A`` with ``A`` still "near best".
NEAR_BEST = 0.05
#: F4: the share of carries between the operator's modes above which mode averaging is "frequent".
FREQUENT = 0.05
DIRECTIONS = ("lower", "not_higher")
VERDICTS = ("reproduced", "not reproduced", "inconclusive")


@dataclass(frozen=True)
class Comparison:
    """Row ``x`` against row ``y`` of one task, as the paper saw it.

    Attributes:
        task: ``sort_cans`` or ``cube_in_box``.
        x: Policy name of row X.
        y: Policy name of row Y.
        direction: ``lower`` or ``not_higher`` (see the module docstring).
        paper_difference: X minus Y in the paper's Table I (mean success, 0-1).
    """

    task: str
    x: str
    y: str
    direction: str
    paper_difference: float

    def __post_init__(self) -> None:
        if self.direction not in DIRECTIONS:
            raise ValueError(f"direction {self.direction!r}: use one of {', '.join(DIRECTIONS)}")


@dataclass(frozen=True)
class Finding:
    """One of the paper's findings: a name, what it says, and the comparisons it rests on."""

    key: str
    claim: str
    comparisons: tuple[Comparison, ...]


def table_i(path=None) -> dict[tuple[str, str], float]:
    """The paper's mean success (0-1) per ``(task, policy)`` row of ``data/paper_table1.csv``."""
    import csv

    path = path or PAPER_TABLE_I
    with open(path, newline="") as f:
        rows = csv.DictReader(line for line in f if not line.startswith("#"))
        return {(r["task"], r["policy"]): float(r["success_rate_pct"]) / 100 for r in rows}


def findings(paper: dict[tuple[str, str], float] | None = None) -> tuple[Finding, ...]:
    """F1-F3 of the paper as comparisons of its Table I rows (F4, mode averaging, is a measure of the
    carries, not of success: :mod:`uaf_mini.analysis.carries`)."""
    paper = paper if paper is not None else table_i()

    def cmp(task: str, x: str, y: str, direction: str) -> Comparison:
        return Comparison(task, x, y, direction, paper[(task, x)] - paper[(task, y)])

    f1 = tuple(
        cmp(task, policy, "A", "not_higher")
        for (task, policy) in paper
        if policy != "A" and (task, "A") in paper
    )
    f2 = (cmp("sort_cans", "A-P", "A", "lower"),)
    static = [
        ("S", "A"),  # the static wide-angle camera against the active one
        ("S_LWA-P", "WA-P"),  # the same rows with and without the static cameras beside the active one
        ("S_LWA-PV_AT_A", "WA-PV_AT_A"),
    ]
    f3 = tuple(cmp("cube_in_box", x, y, "lower") for x, y in static if (("cube_in_box", x) in paper))
    return (
        Finding("F1", "A alone is best or near best on both tasks", f1),
        Finding("F2", "fingertip pressure without wrist cameras hurts on the cans: A-P below A", f2),
        Finding("F3", "static wide-angle cameras, alone or beside the active ones, fail on the cube", f3),
    )


def judge(o: Ordering | None, c: Comparison, margin: float = NEAR_BEST) -> str:
    """The verdict on one comparison (see the module docstring); ``None``: a row not made yet."""
    if o is None:
        return "inconclusive"
    enough = min(o.seeds) >= MIN_SEEDS
    lo, hi = o.ci95
    if c.direction == "lower":
        if o.verdict == "lower":
            return "reproduced"
        if o.verdict == "higher" or (enough and lo > c.paper_difference):
            return "not reproduced"
        return "inconclusive"
    if enough and lo > margin:
        return "not reproduced"
    if enough and hi < margin:
        return "reproduced"
    return "inconclusive"


@dataclass(frozen=True)
class Judged:
    """One comparison with the evidence: its ordering (``None``: a row not made yet) and verdict."""

    comparison: Comparison
    ordering: Ordering | None
    verdict: str
    missing: tuple[str, ...]


def verdict(
    finding: Finding,
    trials: Callable[[str, str], Sequence[Sequence[float]] | None],
    margin: float = NEAR_BEST,
    n_boot: int = 2000,
) -> tuple[str, list[Judged]]:
    """The verdict on a finding and on each of its comparisons.

    Args:
        finding: The finding.
        trials: ``trials(task, policy)``: the row's trial scores, one array per training seed, or
            ``None`` when no seed of the row is made.
        margin: :data:`NEAR_BEST`.
        n_boot: Resamples of each comparison's intervals.

    Returns:
        ``(verdict, judged)``: the finding's verdict and one :class:`Judged` per comparison.
    """
    judged = []
    for c in finding.comparisons:
        x, y = trials(c.task, c.x), trials(c.task, c.y)
        missing = tuple(p for p, t in ((c.x, x), (c.y, y)) if not t)
        o = compare(x, y, n_boot=n_boot) if not missing else None
        judged.append(Judged(c, o, judge(o, c, margin), missing))
    words = [j.verdict for j in judged]
    if words and all(w == "reproduced" for w in words):
        return "reproduced", judged
    if "not reproduced" in words:
        return "not reproduced", judged
    return "inconclusive", judged


@dataclass(frozen=True)
class ModeAveraging:
    """F4 on one row: the share of carries between the modes, its interval and the verdict."""

    share: float
    ci95: tuple[float, float]
    seeds: int
    carries: int
    verdict: str


def mode_averaging(
    per_seed: Sequence[tuple[Sequence[float], Sequence[float]]] | None,
    frequent: float = FREQUENT,
    n_boot: int = 2000,
    seed: int = 0,
) -> ModeAveraging | None:
    """The verdict on F4 for one can row (see the module docstring).

    Args:
        per_seed: Per training seed, ``(between, carries)``: per trial, the carries that crossed the
            rim between the operator's modes and all its carries
            (:func:`uaf_mini.analysis.carries.carries_of_evaluation`); ``None``: no seed made.
        frequent: :data:`FREQUENT`.
        n_boot: Resamples of the nested interval.
        seed: Seed of the resampling.

    Returns:
        ``None`` when no seed is made or no seed carried a can (the verdict is then inconclusive).
    """
    if not per_seed or not any(np.sum(d) > 0 for _, d in per_seed):
        return None
    share, boot = nested_ratio_bootstrap(per_seed, n_boot=n_boot, seed=seed)
    lo, hi = (float(v) for v in np.nanpercentile(boot, [2.5, 97.5]))
    enough = len(per_seed) >= MIN_SEEDS
    if enough and lo > frequent:
        word = "reproduced"
    elif enough and hi < frequent:
        word = "not reproduced"
    else:
        word = "inconclusive"
    carries = int(sum(np.sum(d) for _, d in per_seed))
    return ModeAveraging(share, (lo, hi), len(per_seed), carries, word)


def clearance(
    larger: Sequence[tuple[Sequence[float], Sequence[float]]] | None,
    base: Sequence[tuple[Sequence[float], Sequence[float]]] | None,
    n_boot: int = 2000,
    seed: int = 0,
) -> tuple[str, RatioOrdering | None]:
    """The verdict on the fourth guideline: fewer carries touch a rim or a can with a larger clearance.

    Args:
        larger: Per training seed of the row trained on the larger clearance, ``(touching, carries)``
            per trial (:func:`uaf_mini.analysis.carries.contact_counts`); ``None``: not made.
        base: The same for the row trained on the default clearance.
        n_boot: Resamples of the interval.
        seed: Seed of the resampling.

    Returns:
        ``(word, ordering)``: ``reproduced`` when the larger clearance is ordered lower, ``not
        reproduced`` when it is ordered higher, ``inconclusive`` otherwise (also when a row is not
        made or carried nothing, with ``None`` for the ordering).
    """
    if not larger or not base or not all(any(np.sum(d) > 0 for _, d in r) for r in (larger, base)):
        return "inconclusive", None
    o = compare_ratios(larger, base, n_boot=n_boot, seed=seed)
    word = {"lower": "reproduced", "higher": "not reproduced"}.get(o.verdict, "inconclusive")
    return word, o


def judged_rows(finding: Finding, judged: Sequence[Judged]) -> list[dict]:
    """One table row per comparison of a finding, with the numbers that decide it (points, 0-100).

    Keys: ``finding``, ``task``, ``comparison`` (``"X vs Y"``), ``direction``, ``paper (points)``,
    ``simulation (points)`` (NaN for a row not made), ``95 % CI``, ``seeds`` and ``verdict`` (with the
    rows not made yet).
    """
    out = []
    for j in judged:
        c, o = j.comparison, j.ordering
        out.append(
            {
                "finding": finding.key,
                "task": c.task,
                "comparison": f"{c.x} vs {c.y}",
                "direction": c.direction.replace("_", " "),
                "paper (points)": 100 * c.paper_difference,
                "simulation (points)": 100 * o.difference if o else float("nan"),
                "95 % CI": f"{100 * o.ci95[0]:+.0f} to {100 * o.ci95[1]:+.0f}" if o else "",
                "seeds": f"{o.seeds[0]} vs {o.seeds[1]}" if o else "",
                "verdict": j.verdict + (f" (not made: {', '.join(j.missing)})" if j.missing else ""),
            }
        )
    return out
