"""``uaf sweep`` and its registry: cells, selection, and a real sweep on a local Ray instance (smoke scale).

The sweep test kills a sweep with SIGKILL after its first cell is published, runs it again, and
checks that every cell is made exactly once; then it marks one published cell stale and checks
that only that one is re-made.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from uaf_mini.ablation.naming import parse
from uaf_mini.cli import main
from uaf_mini.experiments.registry import CELLS, Cell, CellError, select, table_i_rows, validate
from uaf_mini.experiments.sweep import plan, stale_reason

ROOT = Path(__file__).resolve().parents[1]

DRIVER = """
import sys
from pathlib import Path
from uaf_mini.experiments.registry import Cell, validate
from uaf_mini.experiments.sweep import sweep
root = Path(sys.argv[1])
cells = validate([
    Cell("expert", "cube_in_box", "expert", 1, scale="smoke", video=False),
    Cell("A", "cube_in_box", "A", 1, steps=2, scale="smoke", video=False),
    Cell("A@held_out", "cube_in_box", "A", 1, steps=2, scale="smoke", video=False, run="A",
         cube_region="held_out"),
])
sys.exit(sweep(cells, root / "results", root / "work", 1))
"""


def test_the_registry_holds_the_course_results_and_the_table_i_campaign():
    course = {(c.task, c.name) for c in CELLS if "course" in c.groups}
    committed = {
        (p.parent.name, p.name)
        for p in (ROOT / "data" / "course_eval").glob("*/*")
        if p.parent.name in ("cube_in_box", "sort_cans")
        and (p / "summary.json").is_file()
        and p.name not in ("train", "encoder", "dataset")
    }
    assert course <= committed  # every course cell is committed ...
    assert committed <= {(c.task, c.name) for c in CELLS if c.scale == "course"}  # ... and nothing else is
    shown = {(c.task, c.name) for c in CELLS if c.shown}
    assert shown == {(p.parent.parent.name, p.parent.name) for p in ROOT.glob("data/course_eval/*/*/videos")}
    campaign = [c for c in CELLS if "table-i" in c.groups]
    assert len(campaign) == 15 * 3 and len(table_i_rows()) == 15
    assert [c.seed for c in campaign[:15]] == [0] * 15  # seed 0 first
    assert {c.trials for c in campaign if c.task == "cube_in_box"} == {50}
    assert {c.trials for c in campaign if c.task == "sort_cans"} == {30}
    # the campaign's WA-P seed 0 on the cube is the course cell WA-P_enc, made once
    assert any(c.name == "WA-P_enc" and c.task == "cube_in_box" for c in campaign)


def test_a_course_cell_names_the_commands_that_made_it():
    cell = next(c for c in CELLS if c.task == "cube_in_box" and c.name == "A_enc")
    made = json.loads((ROOT / "data/course_eval/cube_in_box/A_enc/manifest.json").read_text())["command"]
    assert " ".join(cell.eval_command(Path("runs/course"))) == made
    train = json.loads((ROOT / "data/course_eval/cube_in_box/train/A_enc/manifest.json").read_text())[
        "command"
    ]
    assert set(cell.train_command(Path("runs/course"))) - {"uaf"} <= set(train.split()) | {"--no-progress"}


def test_shared_prerequisites_are_planned_once():
    cells = select(patterns=["table-i"], task="cube_in_box", seeds=[0, 1])
    steps, chain = plan(cells, Path("w"))
    kinds = [s.kind for s in steps]
    assert kinds.count("record") == 1 and kinds.count("encoder") == 1
    assert kinds.count("train") == kinds.count("eval") == len(cells) == 14
    assert all(chain[k][0] == "record cube_in_box" for k in chain)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(task="stack_cups"), "cell 'x': task: unknown task 'stack_cups'"),
        (dict(policy="Q"), "cell 'x': policy:"),
        (dict(recipe="magic"), "cell 'x': recipe: unknown recipe 'magic'"),
        (dict(trials=0), "cell 'x': trials: 0 is not a positive integer"),
        (dict(steps=-3), "cell 'x': steps: -3 is not a positive integer"),
        (dict(demos=10_000), "cell 'x': demos: 10000 exceeds"),
        (dict(steps=100, checkpoint=200), "cell 'x': checkpoint: step 200 is past the run's 100 steps"),
        (dict(overrides=(("no_such_field", 1),)), "cell 'x': overrides:"),
        (dict(cube_region="moon"), "cell 'x': cube_region:"),
        (dict(ensemble="lots"), "cell 'x': ensemble: --ensemble takes a coefficient"),
        (
            dict(ensemble="0.01", n_action_steps=2),
            "cell 'x': n_action_steps: applies only with ensemble 'off'",
        ),
        (dict(n_action_steps=0), "cell 'x': n_action_steps: 0 is not a positive integer"),
        (dict(master=100, demos=200), "cell 'x': demos: 200 exceeds the 100 episodes of the master dataset"),
        (dict(policy="expert", master=100), "cell 'x': policy: the operator (expert) is not trained"),
        (
            dict(policy="privileged", overrides=(("optimizer_lr_backbone", 1e-5),)),
            "cell 'x': overrides: optimizer_lr_backbone: not a setting of the privileged rung",
        ),
        (dict(policy="expert", overrides=(("dropout", 0.2),)), "cell 'x': policy: the operator (expert)"),
        (dict(pressure_noise=1.0), "cell 'x': pressure_noise: 1.0 is not a factor >= 0 other than 1"),
        (dict(pressure_noise=-2), "cell 'x': pressure_noise: -2 is not a factor"),
        (dict(policy="expert", pressure_noise=2.0), "cell 'x': policy: the operator (expert) is not trained"),
        (dict(dart=-0.01), "cell 'x': dart: -0.01 is not a positive number of radians"),
        (dict(dart=float("nan")), "cell 'x': dart: nan is not a positive number of radians"),
        (dict(dart="0.02"), "cell 'x': dart: '0.02' is not a positive number of radians"),
        (dict(policy="expert", dart=0.02), "cell 'x': policy: the operator (expert) is not trained"),
        (dict(task="sort_cans", clearance=0.0), "cell 'x': clearance: 0.0: give metres in (0, 0.2]"),
        (dict(task="sort_cans", clearance=0.5), "cell 'x': clearance: 0.5: give metres in (0, 0.2]"),
        (dict(clearance=0.06), "cell 'x': clearance: 0.06: give metres in (0, 0.2], on sort_cans only"),
        (
            dict(task="sort_cans", policy="expert", clearance=0.06),
            "cell 'x': policy: the operator (expert) is not trained",
        ),
    ],
)
def test_a_bad_cell_is_refused_with_one_line_naming_the_field(kwargs, message):
    args = dict(name="x", task="cube_in_box", policy="A", trials=5) | kwargs
    with pytest.raises(CellError) as err:
        Cell(**args)
    assert str(err.value).startswith(message) and "\n" not in str(err.value)


def test_a_data_scaling_point_trains_on_the_first_episodes_of_one_shared_master_dataset():
    from uaf_mini.experiments.registry import CEILING_DEMOS, ceiling_steps

    cells = select(patterns=["ceiling"], seeds=[0])
    points = {
        c.demos or c.master: c
        for c in cells
        if c.policy == "privileged" and "@" not in c.name and c.ensemble is None
    }
    assert sorted(points) == sorted(CEILING_DEMOS)
    steps, _ = plan(cells, Path("w"))
    assert [s.kind for s in steps].count("record") == 1  # one recording serves every point
    small = points[15]
    assert small.train_command(Path("w"))[-4:] == ["--steps", "1000", "--episodes", "15"]
    assert small.dataset(Path("w")) == Path("w/cube_in_box@242") == points[242].dataset(Path("w"))
    assert small.record_command(Path("w"))[-2:] == ["--episodes", "242"]
    assert [ceiling_steps(n) for n in (15, 30, 60, 120, 242)] == [1000, 1500, 3000, 6000, 12000]
    ens = next(c for c in cells if c.name.endswith("_exec1"))
    assert ens.eval_command(Path("w"))[-5:] == ["--ensemble", "off", "--n-action-steps", "1", "--no-video"]
    assert {c.seed_set for c in cells} == {"selection"}  # the recipe is chosen before the evaluation seeds


def test_the_levers_share_one_base_recording_and_dart_records_its_own():
    from uaf_mini.experiments.registry import LEVER_DART, LEVER_FPS, LEVER_MASTER, LEVER_STEPS

    cells = select(patterns=["levers"], seeds=[0])
    by = {c.name: c for c in cells}
    assert set(by) == {
        "priv60_s0",
        "priv60_dart_s0",
        f"priv60_steps{LEVER_STEPS}_s0",
        "priv60_relative_s0",
        f"priv60_fps{LEVER_FPS}_s0",
    }
    fast = by[f"priv60_fps{LEVER_FPS}_s0"]  # the same seconds of chunk at twice the rate, twice the steps
    assert fast.dataset(Path("w")) == Path("w") / f"cube_in_box@{LEVER_MASTER}_fps{LEVER_FPS}"
    assert fast.record_command(Path("w"))[-2:] == ["--fps", str(LEVER_FPS)]
    assert fast.train_command(Path("w"))[-6:] == [
        "--steps",
        "6000",
        "--chunk-size",
        "40",
        "--n-action-steps",
        "20",
    ]
    with pytest.raises(CellError, match="cell 'x': fps: 0 is not a positive integer"):
        Cell("x", "cube_in_box", "privileged", 5, fps=0)
    with pytest.raises(CellError, match="give no steps, checkpoint, demos, master, dart, fps"):
        Cell("x", "cube_in_box", "expert", 5, fps=20)
    rel = by["priv60_relative_s0"]
    assert rel.train_command(Path("w"))[-2:] == ["--action-frame", "relative"] and rel.dataset(Path("w")) == (
        Path("w") / f"cube_in_box@{LEVER_MASTER}"
    )
    w = Path("w")
    base, dart, steps = by["priv60_s0"], by["priv60_dart_s0"], by[f"priv60_steps{LEVER_STEPS}_s0"]
    assert base.dataset(w) == steps.dataset(w) == w / f"cube_in_box@{LEVER_MASTER}"
    assert dart.dataset(w) == w / f"cube_in_box@{LEVER_MASTER}_dart{LEVER_DART:g}"
    assert dart.record_command(w)[-4:] == ["--episodes", str(LEVER_MASTER), "--dart-noise", f"{LEVER_DART:g}"]
    assert "--dart-noise" not in base.record_command(w)
    assert base.train_steps == dart.train_steps == 3000 and steps.train_steps == LEVER_STEPS
    plan_steps, _ = plan(cells, w)
    assert [s.kind for s in plan_steps].count(
        "record"
    ) == 3  # the base recording, the DART one, the 20 Hz one
    assert {c.seed_set for c in cells} == {"selection"}


def test_the_snr_cells_record_their_own_master_dataset_per_noise_factor():
    from uaf_mini.experiments.registry import SNR_NOISE, SNR_POLICIES

    cells = select(patterns=["snr"], seeds=[0])
    assert {(c.policy, c.pressure_noise) for c in cells} == {(p, k) for p in SNR_POLICIES for k in SNR_NOISE}
    w = Path("w")
    c = next(c for c in cells if c.pressure_noise == 8.0)
    assert c.dataset(w) == w / "sort_cans_pn8" and c.record_command(w)[-2:] == ["--pressure-noise", "8"]
    assert c.encoder(w) == w / "encoder" / "sort_cans_pn8"
    steps, _ = plan(cells, w)
    assert [s.kind for s in steps].count("record") == len(SNR_NOISE)
    # the default factor is the campaign's own cells, not a second copy of them
    assert 1.0 not in SNR_NOISE and all(c.task == "sort_cans" and c.recipe == "encoder" for c in cells)


def test_the_modes_cells_evaluate_the_campaigns_a_runs_again_or_train_other_chunks():
    from uaf_mini.experiments.registry import MODES_CHUNKS

    cells = select(patterns=["modes"], seeds=[0])
    by = {c.name: c for c in cells}
    w = Path("w")
    campaign_a = next(c for c in CELLS if c.name == "T1_A_s0" and c.task == "sort_cans")
    for name in ("modes_A_ens_off_s0", "modes_A_latent_s0"):  # the campaign's run, evaluated again
        assert by[name].run == "T1_A_s0" and by[name].training() == campaign_a.training()
    assert by["modes_A_latent_s0"].eval_command(w)[-5:-1] == ["--ensemble", "off", "--latent", "sample"]
    assert "--latent" not in by["modes_A_ens_off_s0"].eval_command(w)
    for k in MODES_CHUNKS:
        assert by[f"modes_A_chunk{k}_s0"].train_command(w)[-2:] == ["--chunk-size", str(k)]
    assert {c.trials for c in cells} == {30} and {c.seed_set for c in cells} == {"evaluation"}
    with pytest.raises(CellError, match="cell 'x': latent: 'often': give 'sample'"):
        Cell("x", "sort_cans", "A", 5, latent="often")
    with pytest.raises(CellError, match="cell 'x': latent: the privileged recipe has no ACT latent"):
        Cell("x", "cube_in_box", "privileged", 5, latent="sample")


def test_the_hover_cells_blank_the_static_camera_of_the_campaigns_runs():
    from uaf_mini.experiments.registry import HOVER_BLANK, HOVER_ROWS

    cells = select(patterns=["hover"])
    assert {(c.policy, c.seed) for c in cells} == {(p, s) for p in HOVER_ROWS for s in (0, 1)}
    w = Path("w")
    for c in cells:
        twin = next(t for t in CELLS if t.name == f"T1_{c.policy}_s{c.seed}" and t.task == "cube_in_box")
        assert c.run == twin.run and c.training() == twin.training()  # the campaign's run, made once
        assert c.eval_command(w)[-3:-1] == ["--blank-cameras", ",".join(HOVER_BLANK)]
    with pytest.raises(CellError, match="cell 'x': blank: cam_left_high: not a camera the policy sees"):
        Cell("x", "cube_in_box", "A", 5, blank=("cam_left_high",))
    with pytest.raises(CellError, match="cell 'x': blank: 'cam_left_high': give a tuple of camera names"):
        Cell("x", "cube_in_box", "S", 5, blank="cam_left_high")
    with pytest.raises(CellError, match="cell 'x': blank: .*none"):
        Cell("x", "cube_in_box", "expert", 5, blank=("cam_left_high",))


def test_a_reader_that_leaves_early_gets_no_error_line():
    p = subprocess.run(
        f"{sys.executable} -m uaf_mini.cli sweep --cells table-i --dry-run | head -n 1",
        shell=True,
        capture_output=True,
        text=True,
        cwd=ROOT,
    )
    assert p.stdout.startswith("[sweep]") and p.stdout.count("\n") == 1
    assert p.stderr == ""  # no "Broken pipe" error, no traceback


def test_the_vision_steps_cells_set_the_campaigns_a_runs_against_four_times_the_steps():
    cells = {c.name: c for c in select(patterns=["vision-steps"], seeds=[0])}
    assert set(cells) == {"vsteps_A_s0", "vsteps_A_steps16000_s0"}
    base, more = cells["vsteps_A_s0"], cells["vsteps_A_steps16000_s0"]
    campaign_a = next(c for c in CELLS if c.name == "T1_A_s0" and c.task == "cube_in_box")
    assert base.run == "T1_A_s0" and base.training() == campaign_a.training()  # evaluated again
    assert more.train_steps == 4 * campaign_a.train_steps and more.recipe == "encoder"
    assert base.seed_set == more.seed_set == "selection"  # a recipe is chosen off the evaluation seeds


def test_duplicate_names_and_twins_are_refused():
    a = Cell("x", "cube_in_box", "A", 5)
    with pytest.raises(CellError, match="cell 'x': name: defined twice"):
        validate([a, Cell("x", "cube_in_box", "WA-P", 5)])
    with pytest.raises(CellError, match="cell 'y': name: the same experiment as cell 'x'"):
        validate([a, Cell("y", "cube_in_box", "A", 5)])
    with pytest.raises(CellError, match="cell 'y': run: shares run 'x' with cell 'x' but trains differently"):
        validate([a, Cell("y", "cube_in_box", "A", 5, seed=1, run="x")])


def test_dry_run_lists_the_cells_to_make_with_their_commands(capsys):
    assert main(["sweep", "--cells", "T1_WA-P_s*", "--task", "sort_cans", "--seeds", "1,2", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "sort_cans/T1_WA-P_s1: not made yet" in out and "sort_cans/T1_WA-P_s2: not made yet" in out
    assert "T1_WA-P_s0" not in out and "cube_in_box" not in out
    assert "uaf train --policy WA-P --dataset runs/course/sort_cans --scale course --seed 2" in out
    # the committed course cells are current and skipped, but those on the cube's frozen encoder: the
    # cube was recorded again (with the environment state) and its encoder trained again since
    assert main(["sweep", "--cells", "course", "--dry-run"]) == 0
    out = capsys.readouterr().out
    stale = [line for line in out.splitlines() if line and not line.startswith((" ", "["))]
    assert all(line.startswith("cube_in_box/") and ": trained on encoder " in line for line in stale)
    assert any(line.startswith("cube_in_box/A_enc:") for line in stale)


def test_bad_selection_gets_one_line(capsys):
    assert main(["sweep", "--cells", "nothing*", "--dry-run"]) == 2
    assert capsys.readouterr().err.strip() == (
        "uaf sweep: error: --cells 'nothing*' matches no cell; uaf sweep --dry-run lists them"
    )
    assert main(["sweep", "--seeds", "one", "--dry-run"]) == 2


def _journal(root: Path) -> list[dict]:
    return [json.loads(line) for line in (root / "work" / "sweep.jsonl").read_text().splitlines()]


def _default_sigint() -> None:
    """In the child: SIGINT back to its default, so that Python turns it into KeyboardInterrupt. A
    test runner started in the background (``cmd &`` in a script) ignores SIGINT, and an ignored
    signal stays ignored across exec."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _run(root: Path, env: dict, driver: str = DRIVER) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", driver, str(root)],
        cwd=root,
        env=env,
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=_default_sigint,
    )


@pytest.mark.slow
def test_a_killed_sweep_resumes_and_makes_each_cell_once(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(ROOT), UAF_SCALE="smoke", RAY_ADDRESS="")
    results = tmp_path / "results" / "cube_in_box"
    proc = _run(tmp_path, env)
    deadline = time.time() + 600
    while not any(results.glob("*/summary.json")) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.5)
    assert proc.poll() is None, "the sweep ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    first = {p.parent.name for p in results.glob("*/summary.json")}
    assert first and len(first) < 3
    time.sleep(3)  # Ray's own processes go with the killed sweep
    again = _run(tmp_path, env)
    out, _ = again.communicate(timeout=900)
    assert again.returncode == 0, out
    assert f"{len(first)} current (skipped), {3 - len(first)} to make" in out
    assert {p.parent.name for p in results.glob("*/summary.json")} == {"expert", "A", "A@held_out"}
    for name in ("expert", "A", "A@held_out"):
        assert stale_reason(results / name, "cube_in_box") is None
        assert len((results / name / "trials.jsonl").read_text().splitlines()) == 1
    for record in ("dataset", "train/A"):  # the records beside the cells, with their manifests
        m = json.loads((results / record / "manifest.json").read_text())
        assert isinstance(m["sim_fingerprint"], dict) and m["command"].startswith("uaf ")
    assert str(tmp_path) not in (results / "A" / "summary.json").read_text()
    events = _journal(tmp_path)
    done = [e["step"] for e in events if e["event"] == "done" and not e["step"].startswith("publish")]
    assert sorted(done) == sorted(set(done))  # no step was finished twice
    assert {"record cube_in_box", "train cube_in_box/A", "eval cube_in_box/expert"} <= set(done)
    # a stale cell is re-made and a current one is skipped
    manifest = results / "A" / "manifest.json"
    m = json.loads(manifest.read_text())
    m["sim_fingerprint"]["model"]["cube_in_box"] = "0" * 16
    manifest.write_text(json.dumps(m))
    assert "model" in stale_reason(results / "A", "cube_in_box")
    expert_made = (results / "expert" / "summary.json").stat().st_mtime_ns
    n = len(events)
    third = _run(tmp_path, env)
    out, _ = third.communicate(timeout=900)
    assert third.returncode == 0 and "2 current (skipped), 1 to make" in out, out
    assert stale_reason(results / "A", "cube_in_box") is None
    assert (results / "expert" / "summary.json").stat().st_mtime_ns == expert_made
    assert [e["step"] for e in _journal(tmp_path)[n:]] == ["publish cube_in_box/A"]


SLOW_DRIVER = """
import sys
from pathlib import Path
from uaf_mini.experiments.registry import Cell, validate
from uaf_mini.experiments.sweep import sweep
root = Path(sys.argv[1])
cells = validate([Cell("expert", "cube_in_box", "expert", 40, scale="smoke", video=False)])
sys.exit(sweep(cells, root / "results", root / "work", 1))
"""


@pytest.mark.slow
def test_ctrl_c_stops_a_sweep_at_once_and_a_rerun_finishes_it(tmp_path):
    """SIGINT to the sweep while a long step runs (40 operator trials): it stops within seconds, not
    when the step ends, and the same command run again finishes the cell."""
    env = dict(os.environ, PYTHONPATH=str(ROOT), UAF_SCALE="smoke", RAY_ADDRESS="")
    proc = _run(tmp_path, env, SLOW_DRIVER)
    journal = tmp_path / "work" / "sweep.jsonl"
    deadline = time.time() + 300
    while proc.poll() is None and time.time() < deadline:
        if journal.is_file() and any(e["event"] == "start" for e in _journal(tmp_path)):
            break
        time.sleep(0.2)
    assert proc.poll() is None, "the sweep ended before it could be interrupted"
    time.sleep(2)
    asked = time.time()
    os.kill(proc.pid, signal.SIGINT)  # to the sweep's own process: Ray's are left to it
    proc.communicate(timeout=300)
    stopped = time.time() - asked
    results = tmp_path / "results" / "cube_in_box" / "expert"
    assert proc.returncode != 0 and not (results / "summary.json").is_file()
    assert stopped < 15, f"the sweep took {stopped:.0f} s to stop after Ctrl-C"
    time.sleep(3)
    again = _run(tmp_path, env, SLOW_DRIVER)
    out, _ = again.communicate(timeout=900)
    assert again.returncode == 0, out
    assert len((results / "trials.jsonl").read_text().splitlines()) == 40


def test_finished_work_made_by_other_simulator_code_is_stale(tmp_path):
    cell = next(c for c in CELLS if c.task == "cube_in_box" and c.name == "A")
    steps, _ = plan([cell], tmp_path)
    step = next(s for s in steps if s.kind == "eval")
    folder = Path(step.folder)
    folder.mkdir(parents=True)
    summary = json.loads((ROOT / "data/course_eval/cube_in_box/A/summary.json").read_text())
    (folder / "summary.json").write_text(json.dumps(summary))
    assert step.done() and step.stale() is None
    summary["manifest"]["sim_fingerprint"]["model"]["cube_in_box"] = "0" * 16
    (folder / "summary.json").write_text(json.dumps(summary))
    assert "model" in step.stale()


def _encoder(folder: Path, sha: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "encoder.json").write_text(json.dumps({"backbone_sha256": sha}))


def test_a_cell_trained_on_another_encoder_than_its_tasks_is_stale(tmp_path):
    from uaf_mini.experiments.sweep import encoder_reason

    results, work = tmp_path / "results", tmp_path / "work"
    cell = Cell("A_e", "sort_cans", "A", 2, recipe="encoder")
    run = results / "sort_cans" / "train" / "A_e"
    run.mkdir(parents=True)
    (run / "run.json").write_text(json.dumps({"encoder": {"backbone_sha256": "aaaa"}}))
    _encoder(results / "sort_cans" / "encoder", "aaaa")
    assert encoder_reason(cell, results, work) is None
    _encoder(cell.encoder(work), "bbbb")  # the encoder a training would use now wins over the record
    assert (
        encoder_reason(cell, results, work) == "trained on encoder aaaa, but the task's encoder is now bbbb"
    )
    assert encoder_reason(replace(cell, recipe="end_to_end"), results, work) is None

    steps, _ = plan([cell], work)
    train = next(s for s in steps if s.kind == "train")
    Path(train.folder).mkdir(parents=True)
    (Path(train.folder) / "summary.json").write_text("{}")
    (Path(train.folder) / "run.json").write_text(json.dumps({"encoder": {"backbone_sha256": "aaaa"}}))
    assert train.done() and "the encoder is now bbbb" in train.stale()
    _encoder(cell.encoder(work), "aaaa")
    assert train.stale() is None


def test_publishing_a_new_encoder_keeps_the_record_of_the_one_it_replaces(tmp_path):
    from uaf_mini.analysis.campaign import encoder_record
    from uaf_mini.experiments.sweep import _publish_prerequisites

    results, work = tmp_path / "results", tmp_path / "work"
    cell = Cell("A_e", "sort_cans", "A", 2, recipe="encoder")
    _encoder(results / "sort_cans" / "encoder", "aaaa")
    _encoder(cell.encoder(work), "bbbb")
    _publish_prerequisites(cell, work, results)
    assert json.loads((results / "sort_cans/encoder/encoder.json").read_text())["backbone_sha256"] == "bbbb"
    assert encoder_record(results / "sort_cans", "aaaa") == results / "sort_cans" / "encoder@aaaa"
    assert encoder_record(results / "sort_cans", "bbbb") == results / "sort_cans" / "encoder"
    _publish_prerequisites(cell, work, results)  # the same encoder again: nothing more is kept
    assert sorted(p.name for p in (results / "sort_cans").iterdir()) == ["encoder", "encoder@aaaa"]


def test_an_evaluation_of_other_weights_than_the_checkpoints_is_stale(tmp_path):
    from uaf_mini.utils.files import hash_files

    cell = Cell("A_w", "sort_cans", "A", 2)
    steps, _ = plan([cell], tmp_path)
    ev = next(s for s in steps if s.kind == "eval")
    ck = cell.checkpoint_dir(tmp_path)
    ck.mkdir(parents=True)
    (ck / "model.safetensors").write_bytes(b"one")
    Path(ev.folder).mkdir(parents=True)
    (Path(ev.folder) / "summary.json").write_text("{}")
    (Path(ev.folder) / "eval.json").write_text(json.dumps({"weights": hash_files(ck)}))
    assert ev.stale() is None
    (ck / "model.safetensors").write_bytes(b"two")  # retrained since
    assert ev.stale() == "it evaluated other weights than the checkpoint's now"


def _cost_records(root: Path, cells, train_s, eval_s) -> None:
    """Committed records of ``cells`` under ``root`` with the given wall times, and a task's
    dataset and encoder records."""
    for c, t, e in zip(cells, train_s, eval_s, strict=True):
        (root / c.task / c.name).mkdir(parents=True)
        summary = {"trials": c.trials, "manifest": {"wall_time_s": e}}
        (root / c.task / c.name / "summary.json").write_text(json.dumps(summary))
        (root / c.task / "train" / c.run).mkdir(parents=True)
        record = {"wall_time_s": t, "steps": c.train_steps}
        (root / c.task / "train" / c.run / "summary.json").write_text(json.dumps(record))
    for folder, name, record in (
        ("dataset", "manifest.json", {"wall_time_s": 600.0, "machine": "a test machine"}),
        ("encoder", "encoder.json", {"manifest": {"wall_time_s": 300.0}, "cache_wall_time_s": 60.0}),
    ):
        (root / "cube_in_box" / folder).mkdir(parents=True, exist_ok=True)
        (root / "cube_in_box" / folder / name).write_text(json.dumps(record))
    (root / "cube_in_box" / "dataset" / "uaf_episodes.jsonl").write_text("{}\n" * 60)


def test_the_cost_lines_are_fitted_through_every_committed_cell_and_resist_a_slow_one(tmp_path):
    from uaf_mini.experiments import cost

    # 1 s per step and camera plus 2 s, and 3 s per trial and camera: a cell that ran beside
    # another job took four times as long
    rows = [("A", 0), ("A", 1), ("WA", 0), ("WA", 1), ("S_LWA-P", 0), ("WA-P", 0)]
    cells = [Cell(f"T_{p}_s{s}", "cube_in_box", p, 10, recipe="encoder", seed=s, steps=100) for p, s in rows]
    cams = [len(parse(c.policy).cameras) for c in cells]
    train = [100 * (2 + k) for k in cams]
    ev = [10 * 3 * k for k in cams]
    train[-1], ev[-1] = 4 * train[-1], 4 * ev[-1]
    _cost_records(tmp_path, cells, train, ev)
    m = cost.measured("cube_in_box", tmp_path, cells)
    assert m["points"] == (6, 6) and m["machine"] == "a test machine"
    assert (m["train_per_step"].a, m["train_per_step"].b) == pytest.approx((2.0, 1.0))
    assert (m["eval_per_trial"].a, m["eval_per_trial"].b) == pytest.approx((0.0, 3.0))
    # a least-squares line would be pulled up by the slow cell
    assert np.polyfit(cams, np.array(train) / 100, 1)[0] > 1.5
    # one camera count only: the line falls back on the committed A_enc and WA-P_enc
    with pytest.raises(FileNotFoundError):
        cost.measured("cube_in_box", tmp_path, cells[:2])


def test_the_cost_projection_adds_each_run_once_and_refuses_other_recipes():
    from uaf_mini.experiments import cost

    m = cost.measured("cube_in_box")
    assert min(m["points"]) >= 2 and m["train_per_step"](4) > 0 and m["eval_per_trial"](4) > 0
    a = Cell("x", "cube_in_box", "A", 50, recipe="encoder")
    b = Cell("y", "cube_in_box", "A", 20, recipe="encoder", run="x", checkpoint=2000)
    p = cost.project([a, b])
    assert p["cells"][1]["train_s"] == 0.0  # the shared run is paid once
    assert p["cells"][0]["train_s"] == pytest.approx(m["train_per_step"](2) * a.train_steps)
    assert p["total_s"] == pytest.approx(sum(r["total_s"] for r in p["cells"]) + p["once_s"]["cube_in_box"])
    with pytest.raises(ValueError, match="only cells of the encoder recipe"):
        cost.project([Cell("z", "cube_in_box", "A", 5)])


def test_the_projection_pays_each_master_dataset_and_encoder_once():
    from uaf_mini.experiments import cost
    from uaf_mini.experiments.registry import SCALING_DEMOS, scaling_steps

    m = cost.measured("cube_in_box")
    big = Cell("x", "cube_in_box", "A", 5, recipe="encoder", master=242, steps=1000)
    small = Cell("y", "cube_in_box", "WA-P", 5, recipe="encoder", master=242, demos=15, steps=1000)
    p = cost.project([big, small, replace(small, name="z", seed=1)])
    committed = json.loads((ROOT / "data/course_eval/cube_in_box/dataset@242/manifest.json").read_text())
    encoders = 2 * m["encoder_train"] + m["cache_per_episode"] * (242 + 15)
    assert p["once_s"]["cube_in_box"] == pytest.approx(committed["wall_time_s"] + encoders)
    # the course master dataset and its encoder: what their records say
    course = cost.project([Cell("a", "cube_in_box", "A", 5, recipe="encoder")])
    assert course["once_s"]["cube_in_box"] == pytest.approx(m["once"])
    cells = select(patterns=["scaling"])
    assert {(c.task, c.demos or c.master) for c in cells} == {
        (t, n) for t, ns in SCALING_DEMOS.items() for n in ns
    }
    assert [scaling_steps("cube_in_box", n) for n in (15, 60, 242)] == [1000, 4000, 16000]
    assert [scaling_steps("sort_cans", n) for n in (5, 10, 40)] == [2000, 4000, 16000]


def test_a_data_scaling_point_on_the_encoder_recipe_has_its_own_encoder():
    c = Cell("x", "cube_in_box", "A", 5, recipe="encoder", master=60, demos=15)
    work = Path("w")
    assert c.encoder(work) == Path("w/encoder/cube_in_box@60@15demos")
    assert c.encoder_command(work)[-2:] == ["--episodes", "15"]
    train = c.train_command(work)
    assert train[train.index("--episodes") + 1] == "15" and train[train.index("--encoder") + 1] == str(
        c.encoder(work)
    )
    assert c.published_suffix("encoder") == "@60@15demos" and c.published_suffix("dataset") == "@60"
    whole = Cell("y", "cube_in_box", "A", 5, recipe="encoder")
    assert whole.encoder(work) == Path("w/encoder/cube_in_box") and whole.published_suffix("encoder") == ""


def test_the_clearance_cells_record_their_own_master_dataset_with_the_larger_clearance():
    from uaf_mini.experiments.registry import CLEARANCE_M

    cells = select(patterns=["clearance"])
    assert sorted(c.name for c in cells) == ["clear_A_s0", "clear_A_s1"]
    w = Path("w")
    campaign = next(c for c in select(patterns=["table-i"], task="sort_cans", seeds=[0]) if c.policy == "A")
    one = cells[0]
    assert one.dataset(w) == w / f"sort_cans_clear{CLEARANCE_M:g}" != campaign.dataset(w)
    assert one.record_command(w)[-2:] == ["--carry-clearance", f"{CLEARANCE_M:g}"]
    assert "--carry-clearance" not in campaign.record_command(w)
    assert one.encoder(w) == w / "encoder" / f"sort_cans_clear{CLEARANCE_M:g}"  # its own encoder
    # the campaign's recipe on the other recording: the same command but for the paths
    train = one.train_command(w)
    assert train[train.index("--dataset") + 1] == str(one.dataset(w))
    assert train[train.index("--encoder") + 1] == str(one.encoder(w))
    assert [a for a in train if not a.startswith("w/")] == [
        a for a in campaign.train_command(w) if not a.startswith("w/")
    ]
    assert one.trials == campaign.trials and one.recipe == campaign.recipe == "encoder"
    plan_steps, _ = plan(cells, w)
    assert [s.kind for s in plan_steps].count("record") == 1  # both seeds share the recording


def test_a_re_made_run_keeps_the_committed_record_of_its_first_making(tmp_path):
    from uaf_mini.experiments.sweep import same_training

    made, committed = tmp_path / "made.json", tmp_path / "committed.json"
    record = {"policy": "A", "seed": 0, "n_episodes": 10, "steps": 4000, "batch_size": 32}
    record |= {"first_l1": 0.66, "final_l1": 0.111145, "final_val_l1": 0.112515}
    committed.write_text(json.dumps(record | {"wall_time_s": 470.9, "manifest": {"code_version": "a"}}))
    made.write_text(json.dumps(record | {"wall_time_s": 214.3, "manifest": {"code_version": "b"}}))
    assert same_training(made, committed)  # the same run, made again faster by newer code
    made.write_text(json.dumps(record | {"final_val_l1": 0.2}))
    assert not same_training(made, committed)  # another run: its record replaces the old one
    assert not same_training(made, tmp_path / "none.json")  # nothing committed yet
