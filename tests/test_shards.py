"""Sharded recording (``uaf record --workers N``): the merge equals a sequential recording; kill, resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from uaf_mini.dataset.integrity import check_dataset
from uaf_mini.dataset.metadata import RECORDING_FILE, load_episode_metadata, load_skipped_takes
from uaf_mini.recording.record import SHARDS_DIR, record_dataset

SIZE = (24, 32)
# As in test_takes.py: with 8 s per take, takes 0, 1 and 3 of seed 5 fail and takes 2 and 4 complete.
SHORT = {"max_duration": 8.0}
# What may differ between two recordings of the same content: where, when, how and by what command.
RUN_KEYS = {"command", "machine", "last_run_wall_time_s", "workers"}


def _content(root) -> dict:
    """Everything a recording holds, decoded: every data column (images as arrays) and the uaf files."""
    from lerobot.datasets import LeRobotDataset

    ds = LeRobotDataset("uaf_mini/cube_in_box_master", root=root, video_backend="pyav")
    hf = ds.hf_dataset.with_format("numpy")
    columns = {name: np.stack([np.asarray(v) for v in hf[name]]) for name in hf.column_names}
    info = json.loads((root / RECORDING_FILE).read_text())
    return {
        "columns": columns,
        "lengths": [int(ds.meta.episodes[i]["length"]) for i in range(ds.meta.total_episodes)],
        "episodes": load_episode_metadata(root),
        "skipped": load_skipped_takes(root),
        "recording": {k: v for k, v in info.items() if k not in RUN_KEYS},
    }


def _assert_same(a: dict, b: dict) -> None:
    assert a["columns"].keys() == b["columns"].keys()
    for name in a["columns"]:
        np.testing.assert_array_equal(a["columns"][name], b["columns"][name], err_msg=name)
    for key in ("lengths", "episodes", "skipped", "recording"):
        assert a[key] == b[key], key


def _record(root, episodes, **kw):
    return record_dataset("cube_in_box", root, episodes=episodes, image_size=SIZE, progress=False, **kw)


@pytest.mark.slow
def test_shards_with_failed_takes_merge_into_the_sequential_dataset(tmp_path):
    """Two workers, failed takes in every round: the merge holds the sequential episodes, in order."""
    seq = _record(tmp_path / "seq", 2, seed=5, env_options=SHORT)
    par = _record(tmp_path / "par", 2, seed=5, env_options=SHORT, workers=2)
    assert [s["take"] for s in load_skipped_takes(par)] == [0, 1, 3]
    assert [s["before_episode"] for s in load_skipped_takes(par)] == [0, 0, 1]
    _assert_same(_content(seq), _content(par))
    assert json.loads((par / RECORDING_FILE).read_text())["workers"] == 2
    assert check_dataset(par).ok
    assert not (par / SHARDS_DIR).exists()  # an ordinary master dataset once merged
    assert sorted(p.name for p in par.iterdir()) == sorted(p.name for p in seq.iterdir())
    # one data file per episode, as the sequential recording writes them (no repacking at the merge)
    files = [len(list((d / "data").rglob("*.parquet"))) for d in (seq, par)]
    assert files[0] == files[1] == 2


def _uaf_record(root, *args):
    cmd = [sys.executable, "-m", "uaf_mini.cli", "record", "--task", "cube_in_box", "--root", str(root)]
    cmd += ["--scale", "smoke", "--episodes", "3", "--image-size", *map(str, SIZE), *args]
    return cmd


def _wait_mid_second_episode(shard, proc, timeout=600):
    """Wait until ``shard`` has saved its first episode and records its second (its journal is open)."""
    t0 = time.time()
    while time.time() - t0 < timeout:
        log = shard / "meta" / "uaf_episodes.jsonl"
        lines = log.read_text().splitlines() if log.is_file() else []
        if len(lines) == 1 and (shard / ".uaf_journal").is_dir():
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    raise AssertionError(f"{shard} never started its second episode")


@pytest.mark.slow
def test_a_killed_shard_loses_only_its_episode_and_resume_completes_it(tmp_path):
    """SIGKILL one worker mid-episode: the other shard finishes, one line names the killed shard,
    and ``--resume`` completes the recording with the sequential recording's content."""
    seq = _record(tmp_path / "seq", 3)
    root = tmp_path / "par"
    proc = subprocess.Popen(_uaf_record(root, "--workers", "2"), stderr=subprocess.PIPE, text=True)
    shard0 = root / SHARDS_DIR / "000"
    _wait_mid_second_episode(shard0, proc)
    os.kill(int((root / SHARDS_DIR / "000.pid").read_text()), signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 2, err
    lines = [line for line in err.splitlines() if "shard" in line]
    assert lines == [
        "uaf record: error: shard 0 (takes 0-1) stopped: killed by SIGKILL; the other shards' episodes are "
        "kept: run the same command with --resume"
    ], err
    assert "Traceback" not in err
    # The other shard finished; the killed one kept its saved episode (its journal rolls back the other).
    assert len(load_episode_metadata(root / SHARDS_DIR / "001")) == 1
    assert json.loads((shard0 / ".uaf_journal" / "journal.json").read_text())["episode"] == 1
    assert not (root / "meta").exists()
    done = subprocess.run(_uaf_record(root, "--resume"), stderr=subprocess.PIPE, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "rolled back the unfinished save of episode 1" in done.stderr
    _assert_same(_content(seq), _content(root))
    assert check_dataset(root).ok
    assert not (root / SHARDS_DIR).exists()


def test_an_error_in_one_shard_is_one_line_and_the_others_finish(tmp_path):
    """A shard whose folder cannot be resumed (a damaged journal) fails alone, in one line."""
    from uaf_mini.recording import shards
    from uaf_mini.recording.record import _settings

    root = tmp_path / "ds"
    args = dict(episodes=2, scale="smoke", seed=0, image_size=SIZE, fps=None, use_videos=False)
    args.update(repo_id=None, progress=False, env_options=None, keep_failed=False, command=None)
    s = _settings("cube_in_box", root, **args)
    plan = shards._new_plan(s, 2)
    plan["shards"] = [[0, 1], [1, 2]]
    shards._save_plan(root, plan)
    bad = root / SHARDS_DIR / "001"
    (bad / "meta").mkdir(parents=True)
    (bad / "meta" / "info.json").write_text("{}")
    (bad / ".uaf_journal").mkdir()
    (bad / ".uaf_journal" / "journal.json").write_text("not json")
    with pytest.raises(shards.ShardFailedError) as failed:
        record_dataset("cube_in_box", root, episodes=2, image_size=SIZE, progress=False, resume=True)
    message = str(failed.value)
    assert "\n" not in message
    assert message.startswith("shard 1 (take 1) stopped: ValueError: the recording journal")
    assert "is damaged" in message and message.endswith("run the same command with --resume")
    assert len(load_episode_metadata(root / SHARDS_DIR / "000")) == 1  # shard 0 was recorded all the same
    assert not (root / "meta").exists()  # nothing merged


def test_bad_worker_counts_and_unfinished_shards_are_refused(tmp_path):
    with pytest.raises(ValueError, match="--workers must be at least 1"):
        _record(tmp_path / "a", 2, workers=0)
    assert not (tmp_path / "a").exists()
    root = tmp_path / "b"
    (root / SHARDS_DIR).mkdir(parents=True)
    with pytest.raises(FileExistsError, match="unfinished sharded recording"):
        _record(root, 2, workers=2)
