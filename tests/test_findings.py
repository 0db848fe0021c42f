"""The paper's findings as comparisons of Table I rows, judged from synthetic evidence."""

from __future__ import annotations

import numpy as np
import pytest

from uaf_mini.analysis import findings as fd


def rows(means, seeds=3, trials=50, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.binomial(1, m, trials).astype(float) for m in [means] * seeds]


def test_the_findings_are_the_papers_table_i_comparisons():
    f1, f2, f3 = fd.findings()
    assert f1.key == "F1" and {c.y for c in f1.comparisons} == {"A"}
    assert len(f1.comparisons) == 13  # every other row of both tasks against A
    (ap,) = f2.comparisons
    assert (ap.task, ap.x, ap.y, ap.direction) == ("sort_cans", "A-P", "A", "lower")
    assert ap.paper_difference == pytest.approx(0.673 - 0.944)
    assert {(c.x, c.y) for c in f3.comparisons} == {
        ("S", "A"),
        ("S_LWA-P", "WA-P"),
        ("S_LWA-PV_AT_A", "WA-PV_AT_A"),
    }


@pytest.mark.parametrize(
    "x, y, want",
    [
        (0.4, 0.9, "reproduced"),  # clearly lower
        (0.9, 0.4, "not reproduced"),  # clearly higher
        (0.88, 0.9, "not reproduced"),  # no drop, and the paper's 27 points are ruled out
    ],
)
def test_a_lower_comparison_is_judged_from_the_interval(x, y, want):
    c = fd.Comparison("sort_cans", "A-P", "A", "lower", -0.27)
    data = {"A-P": rows(x, seed=1), "A": rows(y, seed=2)}
    v, (j,) = fd.verdict(fd.Finding("F", "claim", (c,)), lambda task, p: data.get(p), n_boot=500)
    assert j.verdict == want and v == want


def test_one_seed_or_a_missing_row_is_inconclusive():
    c = fd.Comparison("sort_cans", "A-P", "A", "lower", -0.27)
    f = fd.Finding("F", "claim", (c,))
    one = {"A-P": rows(0.3, seeds=1, seed=1), "A": rows(0.95, seeds=1, seed=2)}
    v, (j,) = fd.verdict(f, lambda task, p: one.get(p), n_boot=500)
    assert v == "inconclusive" and j.ordering.verdict == "inconclusive"
    v, (j,) = fd.verdict(f, lambda task, p: {"A": rows(0.9)}.get(p), n_boot=500)
    assert v == "inconclusive" and j.ordering is None and j.missing == ("A-P",)


def test_near_best_holds_within_the_margin_and_fails_beyond_it():
    c = fd.Comparison("cube_in_box", "WA", "A", "not_higher", -0.15)
    f = fd.Finding("F1", "claim", (c,))
    below = {"WA": rows(0.6, trials=100, seed=3), "A": rows(0.75, trials=100, seed=4)}
    assert fd.verdict(f, lambda t, p: below[p], n_boot=500)[0] == "reproduced"
    # the same means: 3 seeds cannot rule out that WA is 5 points better
    same = {"WA": rows(0.7, seed=3), "A": rows(0.7, seed=4)}
    assert fd.verdict(f, lambda t, p: same[p], n_boot=500)[0] == "inconclusive"
    beaten = {"WA": rows(0.95, seed=3), "A": rows(0.5, seed=4)}
    assert fd.verdict(f, lambda t, p: beaten[p], n_boot=500)[0] == "not reproduced"


def test_a_finding_is_reproduced_only_when_every_comparison_is():
    a = fd.Comparison("cube_in_box", "S", "A", "lower", -0.775)
    b = fd.Comparison("cube_in_box", "S_LWA-P", "WA-P", "lower", -0.266)
    f = fd.Finding("F3", "claim", (a, b))
    data = {
        "S": rows(0.1, seed=1),
        "A": rows(0.8, seed=2),
        "S_LWA-P": rows(0.4, seed=3),
        "WA-P": rows(0.7, seed=4),
    }
    assert fd.verdict(f, lambda t, p: data[p], n_boot=500)[0] == "reproduced"
    data["WA-P"] = None
    assert fd.verdict(f, lambda t, p: data[p], n_boot=500)[0] == "inconclusive"
    with pytest.raises(ValueError, match="direction"):
        fd.Comparison("cube_in_box", "S", "A", "sideways", 0.0)
