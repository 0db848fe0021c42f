"""The campaign's committed cells read back per row, Table I side by side, and F4 on the carries."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from uaf_mini.analysis import campaign as cp
from uaf_mini.analysis import carries as C
from uaf_mini.analysis import findings as fd
from uaf_mini.analysis import stats

ROOT = Path(__file__).resolve().parents[1]
CANS = ROOT / "data" / "course_eval" / "sort_cans"


@dataclass(frozen=True)
class FakeCell:
    name: str
    task: str
    policy: str
    seed: int

    def out(self, root):
        return Path(root) / self.task / self.name


def _publish(root: Path, cell: FakeCell, success, completed, times, train_s=600.0) -> None:
    """A published evaluation folder as `uaf eval` leaves it: trials.jsonl and summary.json."""
    folder = cell.out(root)
    folder.mkdir(parents=True)
    with open(folder / "trials.jsonl", "w") as f:
        for i, (s, c, t) in enumerate(zip(success, completed, times, strict=True)):
            f.write(
                json.dumps(
                    {"trial": i, "seed": 900000000 + i, "success": s, "completed": c, "execution_time": t}
                )
            )
            f.write("\n")
    summary = {"trials": len(success), "mean_success": float(np.mean(success))}
    summary["manifest"] = {"command": "uaf eval ...", "training": {"wall_time_s": train_s}}
    (folder / "summary.json").write_text(json.dumps(summary))


@pytest.fixture
def committed(tmp_path):
    a0 = FakeCell("T1_A_s0", "sort_cans", "A", 0)
    a1 = FakeCell("T1_A_s1", "sort_cans", "A", 1)
    ap = FakeCell("T1_A-P_s0", "sort_cans", "A-P", 0)
    missing = FakeCell("T1_WA_s0", "sort_cans", "WA", 0)
    _publish(
        tmp_path, a1, [1.0, 0.5, 1.0, 0.5], [True, False, True, False], [200.0, None, 220.0, None], 900.0
    )
    _publish(
        tmp_path, a0, [1.0, 1.0, 0.0, 0.0], [True, True, False, False], [100.0, 140.0, None, None], 600.0
    )
    _publish(tmp_path, ap, [0.25, 0.25], [False, False], [None, None])
    return tmp_path, [a0, a1, ap, missing]


def test_committed_cells_are_read_per_row_and_seed(committed):
    root, cells = committed
    c = cp.load(cells, root)
    assert [r.name for r in c.row("sort_cans", "A")] == ["T1_A_s0", "T1_A_s1"]  # by seed
    a0 = c.row("sort_cans", "A")[0]
    np.testing.assert_array_equal(a0.success, [1.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(a0.execution_time_s, [100.0, 140.0])  # completed trials only
    assert a0.training_time_s == 600.0
    trials = c.trials("sort_cans", "A")
    assert len(trials) == 2 and trials[1].tolist() == [1.0, 0.5, 1.0, 0.5]
    assert c.trials("sort_cans", "WA") is None  # not made
    with pytest.raises(FileNotFoundError, match="T1_WA_s0 is not made yet"):
        cp.read_cell(cells[3].out(root), "T1_WA_s0", "sort_cans", "WA", 0)


def test_side_by_side_follows_the_papers_rows_and_pools_seeds(committed):
    root, cells = committed
    table = cp.side_by_side(cp.load(cells, root), n_boot=500)
    paper = cp.paper_rows()
    assert list(zip(table.task, table.policy)) == list(zip(paper.task, paper.policy))
    a = table.set_index(["task", "policy"]).loc[("sort_cans", "A")]
    assert a.paper_success == 94.4 and a.paper_trials == 11
    assert a.success == pytest.approx(100 * (0.5 + 0.75) / 2)  # the mean of the seed means
    assert a.success_lo <= a.success <= a.success_hi
    assert a.per_seed == [50.0, 75.0] and a.seeds == 2 and a.trials == 8
    assert a.completed == 4 and a.completed_fraction == 50.0
    assert a.execution_s == pytest.approx(165.0)  # pooled over the completed trials of both seeds
    assert a.training_min == pytest.approx(12.5)
    ap = table.set_index(["task", "policy"]).loc[("sort_cans", "A-P")]
    assert ap.completed == 0 and np.isnan(ap.execution_s)  # no completed trial: no execution time
    wa = table.set_index(["task", "policy"]).loc[("sort_cans", "WA")]
    assert wa.seeds == 0 and np.isnan(wa.success)


def test_the_nested_ratio_counts_things_per_trial_and_resamples_trials():
    per_seed = [([1, 0, 2], [2, 2, 2]), ([0, 0], [3, 1])]
    value, boot = stats.nested_ratio_bootstrap(per_seed, n_boot=300, seed=1)
    assert value == pytest.approx((3 / 6 + 0) / 2)
    assert boot.shape == (300,) and np.nanmin(boot) >= 0 and np.nanmax(boot) <= 1
    again = stats.nested_ratio_bootstrap(per_seed, n_boot=300, seed=1)[1]
    np.testing.assert_array_equal(boot, again)  # the same seed, the same interval
    with pytest.raises(ValueError, match="same, non-zero length"):
        stats.nested_ratio_bootstrap([([1, 2], [3])])
    with pytest.raises(ValueError, match="anything to count"):
        stats.nested_ratio_bootstrap([([0], [0])])


def test_two_fractions_are_ordered_only_with_two_seeds_a_side_and_a_clear_interval():
    rng = np.random.default_rng(0)

    def row(p, seeds):  # per seed, 30 trials of 3 carries each, each touching with probability p
        return [(rng.binomial(3, p, 30), np.full(30, 3)) for _ in range(seeds)]

    high, low = row(0.6, 2), row(0.1, 2)
    o = stats.compare_ratios(low, high, n_boot=500)
    assert (
        o.verdict == "lower"
        and o.ci95[1] < 0
        and o.difference
        == pytest.approx(stats.nested_ratio_bootstrap(low)[0] - stats.nested_ratio_bootstrap(high)[0])
    )
    assert stats.compare_ratios(high, low, n_boot=500).verdict == "higher"
    one = stats.compare_ratios(low[:1], high, n_boot=500)
    assert one.verdict == "inconclusive" and "2 training seeds" in one.why
    same = stats.compare_ratios(row(0.3, 2), row(0.3, 2), n_boot=500)
    assert same.verdict == "inconclusive" and same.ci95[0] < 0 < same.ci95[1]
    assert o.describe("the base").startswith("lower than the base (")


def test_the_clearance_guideline_is_judged_on_the_share_of_touching_carries():
    rng = np.random.default_rng(1)

    def row(p, seeds):
        return [(rng.binomial(3, p, 30), np.full(30, 3)) for _ in range(seeds)]

    word, o = fd.clearance(row(0.1, 2), row(0.5, 2), n_boot=500)
    assert word == "reproduced" and o.verdict == "lower"
    assert fd.clearance(row(0.6, 2), row(0.1, 2), n_boot=500)[0] == "not reproduced"
    assert fd.clearance(row(0.1, 1), row(0.5, 2), n_boot=500)[0] == "inconclusive"  # one seed
    assert fd.clearance(None, row(0.5, 2)) == ("inconclusive", None)
    assert fd.clearance([(np.zeros(3), np.zeros(3))] * 2, row(0.5, 2)) == ("inconclusive", None)


def test_f4_is_judged_on_the_share_of_carries_between_the_modes():
    always = [(np.full(20, 2), np.full(20, 2))] * 2  # two seeds, every carry between the modes
    never = [(np.zeros(20), np.full(20, 4))] * 2
    assert fd.mode_averaging(always).verdict == "reproduced"
    assert fd.mode_averaging(always).share == 1.0
    assert fd.mode_averaging(never).verdict == "not reproduced"
    assert fd.mode_averaging(always[:1]).verdict == "inconclusive"  # one seed cannot carry it
    some = [(np.r_[np.ones(2), np.zeros(18)], np.ones(20))] * 2  # 10 %: the interval holds 5 %
    assert fd.mode_averaging(some).verdict == "inconclusive"
    assert fd.mode_averaging(None) is None
    assert fd.mode_averaging([(np.zeros(3), np.zeros(3))] * 2) is None  # nothing was carried


def test_mode_counts_count_every_trial_of_a_committed_evaluation():
    rims = C.sort_rims()
    bands = C.operator_bands(C.carries_of_evaluation(CANS / "expert", rims))
    between, total = C.mode_counts(CANS / "expert", rims, bands)
    assert between.sum() == 0 and total.sum() == len(C.carries_of_evaluation(CANS / "expert", rims))
    assert between.size == len(list((CANS / "expert").glob("trajectories/seed_*.npz")))
    rows = C.carries_of_evaluation(CANS / "A", rims, bands)
    between, total = C.mode_counts(CANS / "A", rims, bands)
    assert between.sum() == sum(r["mode"] == "between the modes" for r in rows)
    assert total.sum() == len(rows) and np.all(between <= total)
    touching, carried = C.contact_counts(CANS / "A", rims)
    np.testing.assert_array_equal(carried, total)
    assert touching.sum() == sum(r["min_clearance_m"] < 0 for r in rows) > 0
    assert C.contact_counts(CANS / "expert", rims)[0].sum() == 0  # the operator touches nothing


def test_sorting_is_counted_per_can_and_agrees_with_the_summary():
    a = cp.read_cell(CANS / "A", "A", "sort_cans", "A", 0)
    s = cp.sorting_numbers([a, a], n_boot=300)  # the same seed twice: the same shares
    block = a.sorting
    assert s["cans"] == 2 * block["cans"] and s["lifted"] == 2 * block["lifted_cans"]
    assert s["own_box"] == pytest.approx(block["in_correct_box_fraction"])
    assert s["lifted_correct"] == pytest.approx(block["lifted_fraction"]["correct box"])
    assert s["lifted_between"] == pytest.approx(block["lifted_fraction"]["between the boxes"])
    assert s["own_box_lo"] <= s["own_box"] <= s["own_box_hi"]
    cube = cp.read_cell(ROOT / "data/course_eval/cube_in_box/A", "A", "cube_in_box", "A", 0)
    with pytest.raises(ValueError, match="sorting needs sort_cans"):
        cp.sorting_numbers([cube])


def test_judged_rows_give_the_numbers_of_each_comparison(committed):
    root, cells = committed
    c = cp.load(cells, root)
    f2 = next(f for f in fd.findings() if f.key == "F2")
    word, judged = fd.verdict(f2, c.trials, n_boot=300)
    (row,) = fd.judged_rows(f2, judged)
    assert row["comparison"] == "A-P vs A" and row["paper (points)"] == pytest.approx(67.3 - 94.4)
    assert row["simulation (points)"] == pytest.approx(100 * (0.25 - 0.625))
    assert row["seeds"] == "1 vs 2" and row["verdict"] == word == "inconclusive"  # A-P has one seed
    f3 = next(f for f in fd.findings() if f.key == "F3")
    rows = fd.judged_rows(f3, fd.verdict(f3, c.trials)[1])
    assert all("not made" in r["verdict"] and np.isnan(r["simulation (points)"]) for r in rows)


def test_stale_cells_are_listed_with_the_note_of_their_manifest(committed):
    root, cells = committed
    c = cp.load(cells, root)
    assert c.stale(lambda manifest, task: None) == []
    lines = c.stale(lambda manifest, task: "made with another simulator" if task == "sort_cans" else None)
    assert lines == [f"sort_cans/{r.name}: made with another simulator" for r in c.results]


def test_rank_agreement_compares_the_orders_of_the_made_rows():
    import pandas as pd

    rows = [("A", 90, 80), ("B", 70, 60), ("C", 50, 40), ("D", 30, 20)]
    table = pd.DataFrame(
        [{"task": "t", "policy": p, "paper_success": ps, "success": s, "seeds": 2} for p, ps, s in rows]
    )
    same = cp.rank_agreement(table, "t")
    assert same["rows"] == 4 and same["tau"] == pytest.approx(1.0)
    reversed_ = table.assign(success=table.success[::-1].to_numpy())
    assert cp.rank_agreement(reversed_, "t")["tau"] == pytest.approx(-1.0)
    few = table.assign(seeds=[2, 2, 0, 0])  # two rows made: an order of two says nothing
    assert cp.rank_agreement(few, "t")["rows"] == 2 and np.isnan(cp.rank_agreement(few, "t")["tau"])


def test_a_cell_trained_on_another_encoder_than_its_tasks_is_left_out(tmp_path):
    """A row must not mix encoders: the loader skips such a cell and names it."""
    import shutil

    from uaf_mini.analysis.campaign import load
    from uaf_mini.experiments.registry import select

    root = Path(__file__).resolve().parents[1] / "data" / "course_eval"
    cell = next(c for c in select(patterns=["table-i"], task="sort_cans") if c.policy == "A" and c.seed == 0)
    for sub in (cell.name, f"train/{cell.run}", "encoder"):
        shutil.copytree(root / "sort_cans" / sub, tmp_path / "sort_cans" / sub)
    assert len(load([cell], tmp_path).results) == 1
    record = tmp_path / "sort_cans" / "encoder" / "encoder.json"
    record.write_text(json.dumps(json.loads(record.read_text()) | {"backbone_sha256": "0" * 16}))
    campaign = load([cell], tmp_path)
    trained = json.loads((root / "sort_cans" / "encoder" / "encoder.json").read_text())["backbone_sha256"]
    assert campaign.results == [] and campaign.skipped == [
        f"sort_cans/{cell.name}: trained on encoder {trained}, but the task's encoder is now {'0' * 16}"
    ]
    assert campaign.stale(lambda m, task: None) == [f"not read: {campaign.skipped[0]}"]


def test_same_run_tells_a_test_time_switch_on_one_run_from_another_run(tmp_path):
    root = Path(__file__).resolve().parents[1] / "data" / "course_eval" / "sort_cans"
    names = ("T1_A_s0", "T1_A_s1", "modes_A_ens_off_s1")
    read = {n: cp.read_cell(root / n, n, "sort_cans", "A", int(n[-1])) for n in names}
    # ensembling off was evaluated on the campaign's own run of seed 1: the same weights
    assert cp.same_run(read["modes_A_ens_off_s1"], read["T1_A_s1"]) is None
    why = cp.same_run(read["T1_A_s0"], read["T1_A_s1"])
    assert why.startswith("T1_A_s0 and T1_A_s1 ran other weights") and "model.safetensors" in why

    def copy(name, **training):
        """The seed-1 evaluation with its training record changed, and without eval.json."""
        folder = tmp_path / name
        folder.mkdir()
        manifest = {"training": dict(read["T1_A_s1"].manifest["training"], **training)}
        return dataclasses.replace(read["T1_A_s1"], name=name, folder=folder, manifest=manifest)

    # without stored weights the training records decide: a re-made run whose last losses differ is
    # another computation; its wall time is not part of what a run is
    other = copy("again", final_l1=0.2, wall_time_s=1.0)
    assert "final_l1" in cp.same_run(other, read["T1_A_s1"]) and "wall_time" not in cp.same_run(
        other, read["T1_A_s1"]
    )
    assert cp.same_run(copy("slower", wall_time_s=1.0), read["T1_A_s1"]) is None
    bare = dataclasses.replace(other, manifest={})
    assert "has no training record" in cp.same_run(bare, read["T1_A_s1"])
