"""Reliability: crash-safe recording (journal, cut-back repair) and one-line errors of the CLI.

The commands run in this process through :func:`uaf_mini.cli.main`, which is what the ``uaf``
entry point calls, with their output captured (``tests/test_integrity.py`` and
``tests/test_record.py`` run the entry point in child processes). The kill test (SIGKILL during
an episode save) is in ``tests/test_kill.py``.
"""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest

from uaf_mini.cli import main
from uaf_mini.dataset.integrity import check_dataset
from uaf_mini.dataset.metadata import EPISODE_META_FILE
from uaf_mini.recording.journal import JOURNAL, EpisodeJournal, cut_back, recover
from uaf_mini.recording.record import record_dataset

ROOT = Path(__file__).resolve().parents[1]
SIZE = (24, 32)


def _kill_test():
    spec = importlib.util.spec_from_file_location("kill_test", ROOT / "scripts" / "kill_test.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def two_episodes(tmp_path_factory):
    root = tmp_path_factory.mktemp("crash") / "ds"
    record_dataset("cube_in_box", root, episodes=2, seed=5, scale="smoke", image_size=SIZE, progress=False)
    return root


@pytest.fixture
def uaf(capsys):
    """Run ``uaf <args>`` in this process; returns its exit status and what it printed."""

    def run(*args):
        capsys.readouterr()  # drop what came before
        status = main([str(a) for a in args])
        out = capsys.readouterr()
        return SimpleNamespace(returncode=status, stdout=out.out, stderr=out.err)

    return run


def test_journal_rolls_back_every_change_of_an_interrupted_save(two_episodes, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(two_episodes, root)
    before = _kill_test()._digest(root)
    journal = EpisodeJournal(root)
    journal.begin(2)
    assert (root / JOURNAL).is_dir()
    # what a save that is killed half-way leaves: new files, a rewritten info.json, a cut stats.json
    (root / "data" / "chunk-000" / "file-002.parquet").write_bytes(b"PAR1 half")
    (root / "images").mkdir()
    (root / "images" / "frame.png").write_bytes(b"png")
    info = json.loads((root / "meta" / "info.json").read_text())
    info["total_episodes"] = 3
    (root / "meta" / "info.json").write_text(json.dumps(info))
    (root / "meta" / "stats.json").write_text("")
    with open(root / EPISODE_META_FILE, "a") as f:
        f.write('{"episode_index": 2')
    report = check_dataset(root)
    assert any("an episode save was interrupted" in p for p in report.problems), report.problems
    what = recover(root)
    assert what.startswith("rolled back the unfinished save of episode 2")
    assert _kill_test()._digest(root) == before
    assert not (root / JOURNAL).exists() and check_dataset(root).ok
    assert recover(root) is None  # nothing left to do


def test_committed_journal_leaves_nothing(two_episodes, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(two_episodes, root)
    journal = EpisodeJournal(root)
    journal.begin(2)
    journal.commit()
    assert not any(p.name.startswith(".uaf_journal") for p in root.iterdir())
    assert recover(root) is None


def test_resume_cuts_back_a_dataset_with_a_lost_episode_file(two_episodes, tmp_path, uaf):
    """The reproduction of the issue: the last episodes-metadata file lost, the log one line short."""
    root = tmp_path / "ds"
    shutil.copytree(two_episodes, root)
    (root / "meta" / "episodes" / "chunk-000" / "file-001.parquet").unlink()
    lines = (root / EPISODE_META_FILE).read_text().splitlines()
    (root / EPISODE_META_FILE).write_text(lines[0] + "\n")
    assert not check_dataset(root).ok
    proc = uaf(
        "record", "--task", "cube_in_box", "--scale", "smoke", "--seed", 5, "--episodes", 2,
        "--image-size", *SIZE, "--root", root, "--resume",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "cut the dataset back to its 1 consistent episode(s)" in proc.stderr
    assert "data/chunk-000/file-001.parquet" in proc.stderr  # it says what it removed
    assert check_dataset(root).ok
    kill = _kill_test()
    assert kill._digest(root) == kill._digest(two_episodes)  # the same dataset as an uninterrupted run


def test_cut_back_of_an_empty_episodes_file(two_episodes, tmp_path):
    root = tmp_path / "ds"
    shutil.copytree(two_episodes, root)
    (root / "meta" / "episodes" / "chunk-000" / "file-001.parquet").write_bytes(b"")
    what = cut_back(root)
    assert what.startswith("cut the dataset back to its 1 consistent episode(s)")
    report = check_dataset(root)
    assert report.ok and report.episodes == 1

    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset("uaf_mini/cube_in_box_master", root=root, video_backend="pyav")
    assert ds.meta.total_episodes == 1


@pytest.mark.parametrize("damage", ["empty", "deleted"])
def test_resume_on_a_dataset_without_readable_info_is_one_line(two_episodes, tmp_path, damage, uaf):
    root = tmp_path / "ds"
    shutil.copytree(two_episodes, root)
    info = root / "meta" / "info.json"
    if damage == "empty":
        info.write_text("")
    else:
        info.unlink()
    args = ["--scale", "smoke", "--seed", 5, "--episodes", 2, "--image-size", *SIZE, "--root", root]
    proc = uaf("record", "--task", "cube_in_box", *args, "--resume")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert ("info.json is unreadable" in lines[0]) if damage == "empty" else ("holds no dataset" in lines[0])


# ------------------------------------------------------------------ one-line errors of uaf train
@pytest.fixture(scope="module")
def dataset(two_episodes):
    return two_episodes


def _one_line_error(proc, *needles):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [x for x in proc.stderr.strip().splitlines() if x.startswith("uaf ")]
    assert len(lines) == 1, proc.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_train_out_is_a_file(dataset, tmp_path, uaf):
    f = tmp_path / "afile"
    f.write_text("mine")
    proc = uaf("train", "--policy", "A", "--dataset", dataset, "--scale", "smoke", "--out", f)
    _one_line_error(proc, "is a file")
    assert f.read_text() == "mine"


@pytest.mark.parametrize("value", ["0", "-3"])
def test_train_batch_size_out_of_range_leaves_nothing(dataset, tmp_path, value, uaf):
    out = tmp_path / "run"
    args = ["--dataset", dataset, "--scale", "smoke", "--out", out, "--batch-size", value]
    proc = uaf("train", "--policy", "A", *args)
    _one_line_error(proc, "--batch-size: must be at least 1")
    assert not out.exists()


def test_train_into_a_location_that_cannot_be_written(dataset, uaf):
    # /proc refuses new folders even to root (file permissions do not stop root)
    out = "/proc/uaf_run/x"
    proc = uaf("train", "--policy", "A", "--dataset", dataset, "--scale", "smoke", "--out", out)
    _one_line_error(proc, "uaf train: error:")


def test_record_into_a_location_that_cannot_be_written(uaf):
    proc = uaf("record", "--task", "cube_in_box", "--scale", "smoke", "--root", "/proc/uaf_ds")
    _one_line_error(proc, "uaf record: error:")


def test_train_refuses_an_incomplete_dataset(dataset, tmp_path, uaf):
    root = tmp_path / "ds"
    shutil.copytree(dataset, root)
    (root / "data" / "chunk-000" / "file-001.parquet").unlink()
    proc = uaf("train", "--policy", "A", "--dataset", root, "--scale", "smoke", "--out", tmp_path / "run")
    _one_line_error(proc, "incomplete", "file-001.parquet")


def test_train_warns_when_the_dataset_was_recorded_at_another_scale(dataset, tmp_path, uaf):
    # the fixture dataset was recorded at the smoke scale; one step on one thread is enough
    msg = "was recorded at scale 'smoke' but is trained with the 'course' preset"
    with pytest.warns(UserWarning, match=msg):
        proc = uaf(
            "train", "--policy", "A", "--dataset", dataset, "--scale", "course", "--steps", 1,
            "--threads", 1, "--out", tmp_path / "r", "--no-progress",
        )  # fmt: skip
    assert (tmp_path / "r" / "final").is_dir()  # a warning: the run went on to the end
    assert proc.returncode == 0, proc.stderr
    assert msg in proc.stderr


def test_a_policy_list_is_checked_before_the_first_policy_trains(tmp_path, uaf):
    from uaf_mini.dataset.synthetic import make_synthetic_master_dataset

    root = make_synthetic_master_dataset(tmp_path / "ds", n_episodes=2, frames_per_episode=8, image_size=SIZE)
    info = json.loads((root / "meta" / "info.json").read_text())
    del info["features"]["observation.images.cam_left_high"]  # a dataset without one static camera
    (root / "meta" / "info.json").write_text(json.dumps(info))
    out = tmp_path / "runs"
    proc = uaf("train", "--policy", "A,S", "--dataset", root, "--scale", "smoke", "--out", out)
    _one_line_error(proc, "cam_left_high")
    assert not out.exists(), "A must not have been trained before S was found impossible"


def test_eval_out_is_a_file(tmp_path, uaf):
    f = tmp_path / "afile"
    f.write_text("mine")
    proc = uaf("eval", "--checkpoint", "expert", "--task", "cube_in_box", "--scale", "smoke", "--out", f)
    _one_line_error(proc, "is a file")
    assert f.read_text() == "mine"


def test_record_root_a_symlink_to_a_file(tmp_path, uaf):
    f = tmp_path / "afile"
    f.write_text("mine")
    link = tmp_path / "link"
    link.symlink_to(f)
    proc = uaf("record", "--task", "cube_in_box", "--scale", "smoke", "--root", link)
    _one_line_error(proc, "is a file")
    assert f.read_text() == "mine"
