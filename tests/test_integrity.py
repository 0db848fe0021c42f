"""uaf check: a dataset whose metadata, files and episode log disagree is reported and not trained on."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from uaf_mini import layout
from uaf_mini.cli import main as uaf
from uaf_mini.dataset.integrity import check_dataset
from uaf_mini.dataset.synthetic import make_synthetic_master_dataset
from uaf_mini.learn import train
from uaf_mini.learn.loader import MaskedDataset
from uaf_mini.recording.record import record_dataset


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


# ---------------------------------------------------------------- columns of the data files
DATA = "data/chunk-000/file-001.parquet"
WRIST = layout.image_key("cam_left_wrist")


def _rewrite(path, change):
    pq.write_table(change(pq.read_table(path)), path)


def _only_problem(root, capsys):
    """The one problem check_dataset finds; uaf check must list it and exit 1."""
    problems = check_dataset(root).problems
    assert len(problems) == 1, problems
    assert uaf(["check", str(root)]) == 1
    err = capsys.readouterr().err
    assert f"problem: {problems[0]}" in err and "Traceback" not in err
    return problems[0]


@pytest.mark.parametrize(
    "column, listed_as", [(WRIST, "image 24x32x3"), (layout.STATE_KEY, f"float32[{layout.STATE_DIM}]")]
)
def test_a_dropped_camera_or_state_column_is_named_with_its_file(copy, capsys, column, listed_as):
    _rewrite(copy / DATA, lambda t: t.drop_columns([column]))
    problem = _only_problem(copy, capsys)
    assert problem.startswith(
        f"data file {DATA}: column '{column}' is missing (meta/info.json lists it as {listed_as})"
    )


def test_an_extra_column_is_named_with_its_file(copy, capsys):
    _rewrite(copy / DATA, lambda t: t.append_column("observation.extra", pa.array([0.5] * t.num_rows)))
    problem = _only_problem(copy, capsys)
    assert problem.startswith(
        f"data file {DATA}: column 'observation.extra' is a column meta/info.json does not list"
    )


def test_a_video_column_in_the_parquet_is_an_extra_column(copy):
    info = json.loads((copy / "meta" / "info.json").read_text())
    info["features"][WRIST]["dtype"] = "video"  # the wrist camera now claims to live in mp4 files
    (copy / "meta" / "info.json").write_text(json.dumps(info))
    problems = check_dataset(copy).problems
    assert any(
        p.startswith(f"data file {DATA}: column '{WRIST}' is a video stream, which lives in the mp4 files")
        for p in problems
    ), problems
    assert any(p.startswith("meta/info.json: video_path None does not name the mp4 files") for p in problems)


def test_a_wrong_dtype_is_named_with_its_file(copy, capsys):
    def to_float64(t):
        i = t.schema.get_field_index("timestamp")
        return t.set_column(i, "timestamp", pc.cast(t["timestamp"], pa.float64()))

    _rewrite(copy / DATA, to_float64)
    problem = _only_problem(copy, capsys)
    assert problem.startswith(f"data file {DATA}: column 'timestamp' is float64, meta/info.json says float32")


def test_a_wrong_shape_is_named_with_its_file(copy, capsys):
    def shorter_action(t):
        flat = pc.list_flatten(t["action"]).combine_chunks()
        keep = pc.list_slice(pa.FixedSizeListArray.from_arrays(flat, layout.ACTION_DIM), 0, 29).cast(
            pa.list_(pa.float32(), 29)
        )
        return t.set_column(t.schema.get_field_index("action"), "action", keep)

    _rewrite(copy / DATA, shorter_action)
    problem = _only_problem(copy, capsys)
    assert problem.startswith(
        f"data file {DATA}: column 'action' is float32[29], meta/info.json says float32[30]"
    )


def test_an_image_size_that_info_json_does_not_state(copy, capsys):
    info = json.loads((copy / "meta" / "info.json").read_text())
    info["features"][WRIST]["shape"] = [24, 40, 3]
    (copy / "meta" / "info.json").write_text(json.dumps(info))
    problems = check_dataset(copy).problems
    for f in ("file-000", "file-001", "file-002"):  # the PNG header of every file's first frame is read
        assert (
            f"data file data/chunk-000/{f}.parquet: column '{WRIST}' holds 24x32 images, meta/info.json says "
            "shape [24, 40, 3]" in " ".join(problems)
        )
    with pytest.raises(ValueError, match="frames have shape"):  # what training would have met
        MaskedDataset(copy, "W", verbose=False)


def test_a_stray_data_file_is_named(copy):
    shutil.copy(copy / DATA, copy / "data" / "chunk-000" / "file-009.parquet")
    problems = check_dataset(copy).problems
    assert problems[0].startswith(
        "data file data/chunk-000/file-009.parquet belongs to no episode of the episodes metadata"
    )


def test_columns_in_another_order_are_consistent(copy):
    _rewrite(copy / DATA, lambda t: t.select(t.column_names[::-1]))
    assert check_dataset(copy).ok
    assert len(MaskedDataset(copy, "A", verbose=False, images=False)) == check_dataset(copy).frames


def test_a_missing_episodes_metadata_column_is_named(copy):
    path = copy / "meta" / "episodes" / "chunk-000" / "file-002.parquet"
    _rewrite(path, lambda t: t.drop_columns(["dataset_to_index"]))
    problems = check_dataset(copy).problems
    assert problems[0].startswith(
        "episodes metadata meta/episodes/chunk-000/file-002.parquet: column 'dataset_to_index' is missing"
    )


def test_a_wrong_fps_is_found_in_the_timestamps(copy):
    info = json.loads((copy / "meta" / "info.json").read_text())
    info["fps"] = 2 * info["fps"]
    (copy / "meta" / "info.json").write_text(json.dumps(info))
    problems = check_dataset(copy).problems
    assert len(problems) == 3 and all("column 'timestamp' of episode" in p for p in problems), problems


# ---------------------------------------------------------------- video files
@pytest.fixture(scope="module")
def video_ds(tmp_path_factory):
    root = tmp_path_factory.mktemp("video") / "ds"
    return make_synthetic_master_dataset(
        root, n_episodes=2, frames_per_episode=4, image_size=(32, 32), use_videos=True
    )


def test_video_files_are_probed(video_ds, tmp_path):
    assert check_dataset(video_ds).ok, check_dataset(video_ds).problems
    root = tmp_path / "v"
    shutil.copytree(video_ds, root)
    rel = f"videos/{WRIST}/chunk-000/file-000.mp4"
    blob = (root / rel).read_bytes()
    (root / rel).write_bytes(blob[: len(blob) * 9 // 10])  # the header survives, the last frames do not
    assert check_dataset(root).problems == [
        f"video file {rel} is cut short: the frame of episode 1 of '{WRIST}' at 0.70 s is missing or "
        "damaged; restore the file from a copy or record the dataset again"
    ]
    (root / rel).unlink()
    assert check_dataset(root).problems == [f"video file {rel} ('{WRIST}', episodes 0, 1) is missing"]
