"""The README's result statements, rendered from the committed results under data/.

The README is not executed, so its results are generated: the block between
``<!-- results:start -->`` and ``<!-- results:end -->`` (the committed results
in "Where the results come from") and every inline value written as
``<!-- result:NAME -->text<!-- /result -->`` (timings in the tables) are
rendered here from the committed JSON and manifests, and from the presets for
settings. Nothing in them is typed by hand.

    python scripts/readme_results.py           # rewrite README.md
    python scripts/readme_results.py --check   # exit 1 when README.md is out of date

``tests/test_readme.py`` runs the check.
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import sys
import textwrap
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uaf_mini.analysis.campaign import trained_encoder  # noqa: E402
from uaf_mini.evaluation.diagnostics import hand_choice  # noqa: E402
from uaf_mini.learn.presets import ON_CACHED_MAPS, PRESETS  # noqa: E402

DATA = ROOT / "data"
EVAL = DATA / "course_eval"
BLOCK = re.compile(r"(<!-- results:start -->\n)(.*?)(<!-- results:end -->)", re.S)
INLINE = re.compile(r"(<!-- result:(?P<name>[\w@.-]+) -->)(?P<old>.*?)(<!-- /result -->)", re.S)


def load(path: Path) -> dict:
    return json.loads(path.read_text())


def summary(task: str, name: str, region: str = "") -> dict:
    base = EVAL / region / task if region else EVAL / task
    return load(base / name / "summary.json")


def train(task: str, name: str) -> dict:
    return load(EVAL / task / "train" / name / "summary.json")


def pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def ci(s: dict, key: str = "success_ci95") -> str:
    lo, hi = s[key]
    return f"{100 * lo:.0f}-{100 * hi:.0f} %"


def minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min"


def hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h"


def thousands(n: int) -> str:
    return f"{n:,}".replace(",", " ")


def completed(s: dict) -> str:
    return "none completed" if s["completed"] == 0 else f"{s['completed']} completed"


def hands(task_dir: Path) -> Counter:
    """Per evaluation: trials with the hand on the cube's side alone ("correct"), and per moving hand."""
    rows = hand_choice(task_dir)
    return (
        Counter(r["moving_hand"] for r in rows)
        + Counter(correct=sum(r["right_hand"] for r in rows))
        + Counter(cube_right=sum(r["cube_side"] == "right" for r in rows))
    )


def overlap(a: dict, b: dict) -> bool:
    """Whether the 95 % intervals of two mean successes overlap."""
    return a["success_ci95"][0] <= b["success_ci95"][1] and b["success_ci95"][0] <= a["success_ci95"][1]


def paper_order(task: str, first: str, second: str) -> bool:
    """Whether Table I puts ``first`` ahead of ``second`` on ``task``."""
    import csv

    with open(DATA / "paper_table1.csv") as fh:
        rows = [r for r in csv.DictReader(line for line in fh if not line.startswith("#"))]
    sr = {r["policy"]: float(r["success_rate_pct"]) for r in rows if r["task"] == task}
    return sr[first] > sr[second]


def drops(s: dict) -> dict:
    return s["sorting"]["lifted"] | {"lifted": s["sorting"]["lifted_cans"]}


def recording(task: str) -> dict:
    """The committed course recording of a task: episodes, skipped takes, wall time."""
    folder = EVAL / task / "dataset"
    info, rec = load(folder / "info.json"), load(folder / "uaf_recording.json")
    seeds = [json.loads(line)["seed"] for line in (folder / "uaf_episodes.jsonl").read_text().splitlines()]
    takes = max(seeds) - rec["seed"] * 100003 + 1  # episode_seed(seed, take) = seed * 100003 + take
    return {
        "episodes": info["total_episodes"],
        "skipped": takes - info["total_episodes"],
        "wall": rec["last_run_wall_time_s"],
    }


def manifests_wall_time(task: str, group: str = "course") -> float:
    """Sum of the wall times of a task's committed cells of a registry group (their manifests, and
    those of their trainings, master dataset and encoder)."""
    from uaf_mini.experiments.registry import select

    cells = select(patterns=[group], task=task)
    folders = {c.out(EVAL) for c in cells} | {EVAL / task / "train" / c.run for c in cells if c.trained}
    for c in cells:
        if c.trained:
            folders.add(EVAL / task / f"dataset{c.published_suffix('dataset')}")
            if c.recipe == "encoder":
                folders.add(EVAL / task / f"encoder{c.published_suffix('encoder')}")
    total = 0.0
    for folder in folders:
        if (folder / "manifest.json").is_file():
            total += load(folder / "manifest.json").get("wall_time_s") or 0.0
        if (folder / "encoder.json").is_file():
            total += load(folder / "encoder.json").get("cache_wall_time_s") or 0.0
    return total


def group_cost(group: str) -> str:
    """The committed cost of a registry group of cube cells, from its manifests."""
    from uaf_mini.experiments.registry import select

    cells = select(patterns=[group])
    made = sum((c.out(EVAL) / "summary.json").is_file() for c in cells)
    if not made:
        return f"none of its {len(cells)} cells committed yet"
    cost = hours(manifests_wall_time("cube_in_box", group))
    return f"{cost} for the {made} of {len(cells)} cells committed so far, from their manifests"


def campaign_cost() -> str:
    """The Table I campaign's cost: the committed cells' from their manifests, the rest projected
    (uaf_mini.experiments.cost)."""
    from uaf_mini.experiments import cost
    from uaf_mini.experiments.registry import select

    cells = select(patterns=["table-i"])
    made = [c for c in cells if (c.out(EVAL) / "summary.json").is_file()]
    left = [c for c in cells if c not in made]
    measured = []
    for c in made:  # training and evaluation of each committed cell, from its manifest
        m = load(c.out(EVAL) / "manifest.json")
        measured.append(m["wall_time_s"] + (m.get("training") or {}).get("wall_time_s", 0.0))
    p = cost.project(cells)
    machine = sorted(set(p["machine"].values()))[0]
    per = {r["name"]: r["total_s"] for r in p["cells"] if r["train_s"] > 0}
    done = (
        f"{len(made)} of {len(cells)} committed, {minutes(min(measured))} to {minutes(max(measured))} per "
        f"cell (training and evaluation, from their manifests), {hours(sum(measured))} in all; "
        if measured
        else f"none of {len(cells)} committed; "
    )
    if not left:
        return done + f"made on {machine}"
    rest = cost.project(left)
    rest_total = sum(r["total_s"] for r in rest["cells"])
    return done + (
        f"the {len(left)} remaining projected at {hours(rest_total)} "
        f"({minutes(min(per.get(c.name, rest_total) for c in left))} to "
        f"{minutes(max(per.get(c.name, 0.0) for c in left))} each), so about "
        f"{hours(sum(measured) + rest_total)} for the campaign's cells, besides the recordings and "
        f"encoders ({hours(sum(p['once_s'].values()))}), on the machine that made them ({machine})"
    )


def projected_cost(group: str) -> str:
    """The projected cost of a registry group of the encoder recipe (uaf_mini.experiments.cost)."""
    from uaf_mini.experiments import cost
    from uaf_mini.experiments.registry import select

    cells = select(patterns=[group])
    p = cost.project(cells)
    seed0 = sum(r["total_s"] for r in p["cells"] if r["name"].endswith("_s0")) + sum(p["once_s"].values())
    return (
        f"projected: {len(cells)} cells, {hours(p['total_s'])} in all ({hours(seed0)} for seed 0 with the "
        "recordings and encoders), from the committed cells' wall times"
    )


def inline_values() -> dict[str, str]:
    """The inline values of the README's tables, by name."""
    course, cached = PRESETS["course"], ON_CACHED_MAPS["course"]
    rec = recording("cube_in_box")
    from uaf_mini.analysis.campaign import encoder_record, trained_encoder

    a_enc = trained_encoder(EVAL / "cube_in_box" / "train" / "A_enc" / "run.json")
    enc = load(encoder_record(EVAL / "cube_in_box", a_enc) / "encoder.json")  # the encoder A_enc used
    t = {n: train("cube_in_box", n) for n in ("A", "A_native", "WA-P", "privileged")}
    e = {n: summary("cube_in_box", n) for n in ("A_native", "A_enc", "expert")}
    a_enc_cans = train("sort_cans", "A_enc")
    return {
        "course_preset": f"{thousands(course.steps)} ACT steps of batch {course.batch_size}",
        "course_train_time": f"{minutes(t['A']['wall_time_s'])} for `A` on `cube_in_box`",
        "encoder_time": minutes(enc["wall_time_s"] + (enc.get("cache_wall_time_s") or 0)),
        "cached_preset": f"{thousands(cached['steps'])} steps of batch {cached['batch_size']}",
        "cached_batch": str(cached["batch_size"]),
        "cached_steps": thousands(cached["steps"]),
        "course_steps_batch": f"{thousands(course.steps)} steps of batch {course.batch_size}",
        "cached_train_time": f"{minutes(a_enc_cans['wall_time_s'])} for `A` on `sort_cans`",
        "record": f"{rec['episodes']} `cube_in_box` episodes ({rec['skipped']} failed takes skipped): "
        f"{minutes(rec['wall'])}",
        "train": f"`A`, {thousands(t['A']['steps'])} steps: {minutes(t['A']['wall_time_s'])} at 48×64, "
        f"{minutes(t['A_native']['wall_time_s'])} at 96×128; `WA-P`: {minutes(t['WA-P']['wall_time_s'])}; "
        f"`privileged`: {minutes(t['privileged']['wall_time_s'])}",
        "encoder": f"{minutes(enc['wall_time_s'])} training + {minutes(enc['cache_wall_time_s'])} caching "
        f"for the {rec['episodes']}-episode course cube dataset",
        "eval": f"{e['A_native']['trials']} trials of `A` on 96×128 images: "
        f"{minutes(e['A_native']['manifest']['wall_time_s'])}; of `A_enc`: "
        f"{minutes(e['A_enc']['manifest']['wall_time_s'])}; of the operator: "
        f"{minutes(e['expert']['manifest']['wall_time_s'])}",
        "cube_reach": minutes(load(DATA / "cube_reach.json")["manifest"]["wall_time_s"]),
        "ceiling": group_cost("ceiling"),
        "levers": group_cost("levers"),
        "dagger": group_cost("dagger"),
        "scaling": projected_cost("scaling"),
        "snr": projected_cost("snr"),
        "modes": projected_cost("modes"),
        "hover": projected_cost("hover"),
        "vision_steps": projected_cost("vision-steps"),
        "clearance": projected_cost("clearance"),
        "diffusion": projected_cost("diffusion"),
        "campaign": campaign_cost(),
        "course_results": f"about {hours(manifests_wall_time('cube_in_box'))} for `cube_in_box` and "
        f"{hours(manifests_wall_time('sort_cans'))} for `sort_cans` from the manifests' wall times",
    }


def ceiling_item() -> str:
    """The committed cells of the registry group ``ceiling``, as one list item."""
    from uaf_mini.experiments.registry import CEILING_DEMOS, CEILING_EXECUTIONS, CEILING_MASTER, select

    cells = select(patterns=["ceiling"])
    made = {c.name: summary("cube_in_box", c.name) for c in cells if (c.out(EVAL) / "summary.json").is_file()}
    points = []
    for n in CEILING_DEMOS:
        for c in cells:
            if (
                c.name in made
                and c.policy == "privileged"
                and (c.demos or c.master) == n
                and c.checkpoint is None
                and c.ensemble is None
            ):
                s = made[c.name]
                points.append(
                    f"{n} demonstrations, {thousands(c.train_steps)} steps, seed {c.seed}: "
                    f"{pct(s['mean_success'])} ({ci(s)}, {completed(s)})"
                )
    execs = []
    for tag in CEILING_EXECUTIONS:
        name = f"priv_n{CEILING_MASTER}_s0_{tag}"
        if name in made:
            x = made[name]["execution"]
            how = (
                f"ensembled ({x['temporal_ensemble_coeff']})"
                if x["temporal_ensemble_coeff"] is not None
                else f"{x['n_action_steps']} of {x['chunk_size']} actions per query"
            )
            execs.append(f"{how} {pct(made[name]['mean_success'])}")
    op = made.get("expert_selection")
    text = (
        "`data/course_eval/cube_in_box/priv_n*`, `expert_selection`, `dataset@242/`: the registry group "
        "`ceiling` (`uaf sweep --cells ceiling`; chapter *What limits imitation*), on the 50 selection "
        f"seeds, {len(made)} of its {len(cells)} cells committed so far. "
    )
    if op:
        text += f"The operator {pct(op['mean_success'])} ({completed(op)}). "
    if points:
        text += "The privileged rung on the cube's current pose: " + "; ".join(points) + ". "
    if execs:
        text += "Its largest run with other chunk executions: " + ", ".join(execs) + ". "
    return text.strip()


def levers_item() -> str:
    """The committed cells of the registry group ``levers``, as one list item."""
    from uaf_mini.experiments.registry import LEVER_DART, LEVER_MASTER, LEVER_STEPS, select

    cells = select(patterns=["levers"])
    made = {c.name: summary("cube_in_box", c.name) for c in cells if (c.out(EVAL) / "summary.json").is_file()}
    what = {
        "": f"{thousands(cells[0].train_steps)} steps",
        "_dart": f"DART noise of {LEVER_DART} rad while recording, {thousands(cells[0].train_steps)} steps",
        f"_steps{LEVER_STEPS}": f"{thousands(LEVER_STEPS)} steps",
        "_relative": f"relative actions, {thousands(cells[0].train_steps)} steps",
    }
    parts = []
    for tag, label in what.items():
        mine = [c for c in cells if c.name == f"priv{LEVER_MASTER}{tag}_s{c.seed}" and c.name in made]
        runs = [f"seed {c.seed} {pct(made[c.name]['mean_success'])} ({ci(made[c.name])}, " for c in mine]
        runs = [r + f"{completed(made[c.name])})" for r, c in zip(runs, mine)]
        if runs:
            parts.append(f"{label}: " + ", ".join(runs))
    text = (
        f"`data/course_eval/cube_in_box/priv{LEVER_MASTER}*`, `dataset@{LEVER_MASTER}*/`: the registry group "
        f"`levers` (`uaf sweep --cells levers`; chapter *What limits imitation*), the privileged rung on "
        f"{LEVER_MASTER} demonstrations of its own recordings, on the 50 selection seeds, {len(made)} of its "
        f"{len(cells)} cells committed so far. "
    )
    if parts:
        text += "; ".join(parts) + "."
    return text.strip()


def dagger_item() -> str:
    """The committed cells of the registry group ``dagger``, as one list item."""
    from uaf_mini.experiments.registry import DAGGER_MASTER, select

    cells = select(patterns=["dagger"])
    made = {c.name: summary("cube_in_box", c.name) for c in cells if (c.out(EVAL) / "summary.json").is_file()}
    runs = [
        f"seed {c.seed} {pct(made[c.name]['mean_success'])} ({ci(made[c.name])}, {completed(made[c.name])})"
        for c in cells
        if c.name in made
    ]
    first = cells[0]
    text = (
        f"`data/course_eval/cube_in_box/{first.name.rsplit('_s', 1)[0]}*`, "
        f"`dataset{first.published_suffix('dataset')}/`: the registry group `dagger` (`uaf sweep --cells "
        f"dagger`; chapter *What limits imitation*), one round of DAgger on the privileged rung: "
        f"`{first.takeover}` begins takes {first.takeover_from} to {DAGGER_MASTER - 1}, the re-planning "
        f"operator finishes them, and the rung is trained on all {DAGGER_MASTER} episodes with "
        f"{thousands(first.train_steps)} steps, on the 50 selection seeds; {len(made)} of its {len(cells)} "
        "cells committed so far. "
    )
    if runs:
        text += "Mean success by training seed: " + ", ".join(runs) + "."
    return text.strip()


def results_block() -> str:
    """The committed results of "Where the results come from", as Markdown list items."""
    ex = load(DATA / "expert_success.json")["results"]
    six = load(DATA / "expert_success_paper_cans.json")["results"]["sort_cans"]
    cans, cube = ex["sort_cans"], ex["cube_in_box"]
    c = {
        n: summary("cube_in_box", n)
        for n in ("expert", "privileged", "A_enc", "WA-P_enc", "A", "A_native", "WA-P")
    }
    s = {n: summary("sort_cans", n) for n in ("expert", "A_enc", "WA-P_enc", "A", "WA-P")}
    f = {n: summary("cube_in_box", n, "former_region") for n in ("A", "WA-P", "A_native", "privileged")}
    h = {n: hands(EVAL / "cube_in_box" / n) for n in ("A_enc", "A", "A_native", "WA-P")}
    d = {n: drops(s[n]) for n in ("A_enc", "WA-P_enc", "A", "WA-P")}
    cached, course = ON_CACHED_MAPS["course"], PRESETS["course"]
    rec_cans = recording("sort_cans")
    trials = c["A"]["trials"]
    wpe_ahead = c["WA-P_enc"]["mean_success"] > c["A_enc"]["mean_success"]
    order = "the opposite of" if wpe_ahead == paper_order("cube_in_box", "A", "WA-P") else "as in"
    wpe = (
        f"{'ahead of' if wpe_ahead else 'behind'} `A_enc`, {order} the paper's order on this task, with "
        f"{'overlapping' if overlap(c['WA-P_enc'], c['A_enc']) else 'separate'} intervals and"
    )
    a_cans = "ahead of" if s["A"]["mean_success"] > s["WA-P"]["mean_success"] else "behind"
    enc = {n: trained_encoder(EVAL / "cube_in_box" / "train" / n / "run.json") for n in ("A_enc", "WA-P_enc")}
    same = enc["A_enc"] == enc["WA-P_enc"]
    maps = "on the same maps" if same else "on the maps of the task's later encoder"
    two = (
        ""
        if same
        else f" (and two encoders: `A_enc` was trained on {enc['A_enc']}, before the master dataset was "
        f"recorded again, `WA-P_enc` on {enc['WA-P_enc']})"
    )
    text = f"""\
  * `data/expert_success.json`: the emulated operator over {cans["trials"]} seeds per task at
    course scale (`python scripts/expert_success.py --scale course --seeds 50
    --out data/expert_success.json`): mean success {pct(cans["mean_success"])} for `sort_cans`
    ({cans["n_cans"]} cans; {100 * cans["perfect_trials"]:.0f} % of trials perfect,
    {cans["events_per_trial"]["placed_object_contact"]:.2f} touches of a placed can per trial)
    and {pct(cube["mean_success"])} for `cube_in_box` (15 mm cube, course region;
    {100 * cube["perfect_trials"]:.0f} % perfect);
  * `data/expert_success_paper_cans.json`: the same for `sort_cans` at paper
    scale, {six["n_cans"]} cans over {six["trials"]} seeds (`python scripts/expert_success.py --scale
    paper --tasks sort_cans --seeds 20 --out
    data/expert_success_paper_cans.json`): {pct(six["mean_success"])},
    {100 * six["perfect_trials"]:.0f} % of trials perfect, and
    {six["events_per_trial"]["placed_object_contact"]:.2f} touches of a placed can per trial
    (the target is at most 0.1);
  * `data/cube_reach.json`: the operator's success with the cube on a 2 cm grid
    (`python scripts/cube_reach.py --out data/cube_reach.json`), the map the
    cube's start regions were drawn on;
  * `data/visibility.json` and `data/pressure_snr.json`: per-phase visibility
    of the handled object in every camera, and the pressure signal's
    task-relevant SNR across the noise knob, over course demonstrations
    (`python scripts/visibility.py ...`, `python scripts/pressure_snr.py ...`;
    the Simulated G1 chapter shows both);
  * `data/course_runs/cube_in_box/`: training logs of an earlier course recipe
    (1200 steps, lerobot's frozen BatchNorm) for `A` and `WA-P`; loss curves only;
  * `data/course_eval/<task>/`: the closed-loop course-scale evaluations made by
    `bash scripts/course_results.sh` (the registry's cells of the group `course`, made by
    `uaf sweep`; `uaf sweep --cells course --dry-run` prints every command, and each
    `summary.json` carries its manifest): per-trial records, trajectories, GIFs
    and summaries on fixed evaluation seeds, the training logs (`train/`) and
    the master dataset's metadata (`dataset/`), and the frozen encoders'
    records (`encoder/`). On `cube_in_box`, with the cube in the course region
    ({trials} trials each), re-made on the head-gaze operator's demonstrations:
    the operator {pct(c["expert"]["mean_success"])} mean success ({completed(c["expert"])});
    the vision-free diagnostic policy {pct(c["privileged"]["mean_success"])} ({completed(c["privileged"])});
    with the frozen encoder recipe (`uaf encoder`, then `A` on its cached maps
    for {thousands(cached["steps"])} steps of batch {cached["batch_size"]}), `A_enc`
    {pct(c["A_enc"]["mean_success"])} (95 % CI {ci(c["A_enc"])}, {completed(c["A_enc"])}), with the
    correct hand alone in {h["A_enc"]["correct"]} of {trials} trials; {maps} `WA-P_enc`
    {pct(c["WA-P_enc"]["mean_success"])} (95 % CI {ci(c["WA-P_enc"])}, {completed(c["WA-P_enc"])}), {wpe}
    one training seed each{two}. End to end (the course preset, {thousands(course.steps)} steps of
    batch {course.batch_size}): the course `A` {pct(c["A"]["mean_success"])} (95 % CI {ci(c["A"])},
    {completed(c["A"])}), which sends both hands out in {h["A"]["both"]} of {trials} trials (the
    cube lies on the robot's right in {h["A"]["cube_right"]} of them); `A` on
    native 96×128 images {pct(c["A_native"]["mean_success"])} ({completed(c["A_native"])}),
    moving its right hand alone in {h["A_native"]["right"]} trials (the correct
    hand alone in {h["A_native"]["correct"]}); and `WA-P` {pct(c["WA-P"]["mean_success"])}
    ({completed(c["WA-P"])}), moving its right hand alone in {h["WA-P"]["right"]} trials (the correct hand
    alone in {h["WA-P"]["correct"]})
    (`uaf_mini.evaluation.diagnostics.hand_choice`). On `sort_cans`
    ({s["expert"]["trials"]} trials) the current operator reaches {pct(s["expert"]["mean_success"])}
    ({completed(s["expert"])}). On its {rec_cans["episodes"]} course demonstrations of
    {cans["n_cans"]} cans ({rec_cans["skipped"]} skipped) the encoder recipe gives `A_enc`
    {pct(s["A_enc"]["mean_success"])} (95 % CI {ci(s["A_enc"])}, {completed(s["A_enc"])}) and
    `WA-P_enc` {pct(s["WA-P_enc"]["mean_success"])} ({ci(s["WA-P_enc"])}, {completed(s["WA-P_enc"])}):
    `A_enc` brings {d["A_enc"]["between the boxes"]} of its {d["A_enc"]["lifted"]} lifted cans down
    between the two boxes (the paper's mode averaging) and {d["A_enc"]["wrong box"]} into the wrong
    box, `WA-P_enc` {d["WA-P_enc"]["between the boxes"]} of {d["WA-P_enc"]["lifted"]} between the boxes
    and {d["WA-P_enc"]["wrong box"]} into the wrong one. End to end, the course `A` reaches
    {pct(s["A"]["mean_success"])} (95 % CI {ci(s["A"])}, {completed(s["A"])}) and brings
    {d["A"]["wrong box"]} of its {d["A"]["lifted"]} lifted cans into the wrong box and
    {d["A"]["between the boxes"]} between the boxes (`uaf_mini.evaluation.diagnostics.can_drops`),
    and `WA-P` {pct(s["WA-P"]["mean_success"])} (95 % CI {ci(s["WA-P"])}, {completed(s["WA-P"])}),
    bringing {d["WA-P"]["correct box"]} of its {d["WA-P"]["lifted"]} lifted cans into the correct box,
    {d["WA-P"]["wrong box"]} into the wrong one and {d["WA-P"]["between the boxes"]} between the boxes,
    so end to end
    `A` is {a_cans} `WA-P` on the cans.
    The course policies are far from the paper's figures, and every comparison
    is one training seed. The chapter *Course-scale results* shows all of it
    beside the paper's values;
  * {ceiling_item()}
  * {levers_item()}
  * {dagger_item()}
  * `data/course_eval/former_region/cube_in_box/`: the earlier cube results,
    with the cube anywhere in one 10 × 40 cm patch (made with code version
    `{f["A"]["manifest"]["code_version"]}`; the book's appendix on the former cube region shows them):
    the course `A` {pct(f["A"]["mean_success"])}, `WA-P`
    {pct(f["WA-P"]["mean_success"])}, `A` on 96×128 images {pct(f["A_native"]["mean_success"])}, the
    vision-free policy {pct(f["privileged"]["mean_success"])}, and the learning-curve, ensembling and
    normalisation comparisons.
"""
    return "\n".join(wrap(item) for item in text.split("\n  * ")) + "\n"


def wrap(item: str) -> str:
    """One list item of the block, filled to the README's width."""
    words = " ".join(item.replace("  * ", "", 1).split())
    return textwrap.fill(
        words,
        width=80,
        initial_indent="  * ",
        subsequent_indent="    ",
        break_long_words=False,
        break_on_hyphens=False,
    )


def render(text: str) -> str:
    """``text`` (the README) with its results block and inline values rendered afresh."""
    if not BLOCK.search(text):
        raise SystemExit("README.md has no <!-- results:start --> ... <!-- results:end --> block")
    text = BLOCK.sub(lambda m: m.group(1) + results_block() + m.group(3), text)
    values = inline_values()

    def one(m: re.Match) -> str:
        name = m.group("name")
        if name not in values:
            raise SystemExit(
                f"README.md: unknown inline result '{name}' (known: {', '.join(sorted(values))})"
            )
        return m.group(1) + values[name] + m.group(4)

    return INLINE.sub(one, text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if README.md is out of date")
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md")
    args = parser.parse_args(argv)
    old = args.readme.read_text()
    new = render(old)
    if args.check:
        if new != old:
            diff = difflib.unified_diff(
                old.splitlines(), new.splitlines(), "README.md", "rendered", lineterm=""
            )
            print("\n".join(diff))
            print("README.md is out of date: python scripts/readme_results.py", file=sys.stderr)
            return 1
        return 0
    if new != old:
        args.readme.write_text(new)
        print(f"updated {args.readme}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
