"""uaf check: a dataset whose metadata, files and episode log disagree is reported and not trained on."""

from __future__ import annotations

import shutil
import subprocess
import sys

import pyarrow.parquet as pq
import pytest

from uaf_mini import train
from uaf_mini.integrity import check_dataset
from uaf_mini.record import record_dataset


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    root = tmp_path_factory.mktemp("integrity") / "ds"
    return record_dataset("cube_in_box", root, episodes=3, scale="smoke", image_size=(24, 32), progress=False)


@pytest.fixture
def copy(good, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(good, dst)
    return dst


def test_a_recorded_dataset_is_consistent(good):
    r = check_dataset(good)
    assert r.ok, r.problems
    assert r.episodes == 3 and r.data_files == 3


def _first(r):
    assert not r.ok
    return r.problems[0]


def test_missing_data_file(copy):
    (copy / "data" / "chunk-000" / "file-001.parquet").unlink()
    assert "file-001.parquet (episodes 1) is missing" in _first(check_dataset(copy))


def test_rows_dropped_from_a_valid_parquet(copy):
    path = copy / "data" / "chunk-000" / "file-000.parquet"
    t = pq.read_table(path)
    pq.write_table(t.slice(0, t.num_rows - 5), path)
    assert f"has {t.num_rows - 5} frames" in _first(check_dataset(copy))


@pytest.mark.parametrize("name", ["info.json", "stats.json"])
def test_empty_or_deleted_json(copy, name):
    (copy / "meta" / name).write_text("")
    assert f"meta/{name} cannot be read" in _first(check_dataset(copy))
    (copy / "meta" / name).unlink()
    assert f"meta/{name} is missing" in _first(check_dataset(copy))


def test_damaged_tasks_and_episodes_metadata(copy):
    (copy / "meta" / "tasks.parquet").write_bytes(b"")
    assert "tasks.parquet cannot be read" in _first(check_dataset(copy))
    ep = sorted((copy / "meta" / "episodes").rglob("*.parquet"))[1]
    ep.write_bytes(b"")
    problems = check_dataset(copy).problems
    assert any("episodes metadata" in p and "cannot be read" in p for p in problems)
    assert any("info.json counts 3 episodes, the episodes metadata 2" in p for p in problems)


def test_episode_log_out_of_step(copy):
    log = copy / "meta" / "uaf_episodes.jsonl"
    log.write_text("".join(log.read_text().splitlines(keepends=True)[:2]))
    assert "2 records for 3 episodes" in _first(check_dataset(copy))


def test_train_refuses_an_incomplete_dataset_before_building_a_model(copy, tmp_path):
    (copy / "data" / "chunk-000" / "file-002.parquet").unlink()
    with pytest.raises(ValueError, match="incomplete: data file"):
        train.train_policy("A", copy, tmp_path / "run", scale="smoke", progress=False, verbose=False)
    assert not (tmp_path / "run").exists()


def test_cli(good, copy):
    ok = subprocess.run(
        [sys.executable, "-m", "uaf_mini.cli", "check", str(good)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert ok.returncode == 0 and "consistent" in ok.stdout
    (copy / "data" / "chunk-000" / "file-000.parquet").unlink()
    bad = subprocess.run(
        [sys.executable, "-m", "uaf_mini.cli", "check", str(copy)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 1 and "problem: data file" in bad.stderr and "Traceback" not in bad.stderr
