"""Property-based tests: ``uaf check`` on randomly damaged datasets, and the policy-name parser on any text.

* Damaged copies of one tiny master dataset: :func:`check_dataset` always
  returns a report (never raises), and whenever the report says the dataset
  is consistent, the dataset really opens with ``LeRobotDataset`` and
  :class:`~uaf_mini.learn.loader.MaskedDataset` and yields the episodes and frames
  ``info.json`` counts.
* Any text given to :func:`uaf_mini.ablation.naming.parse` either fails with a
  ``ValueError`` whose reason is one line (followed by the grammar), or gives a
  configuration whose canonical name parses back to the same configuration.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from unittest import mock

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
from hypothesis import assume, event, given, settings
from hypothesis import strategies as st

from uaf_mini.ablation.naming import GRAMMAR, parse
from uaf_mini.dataset.integrity import DatasetReport, check_dataset
from uaf_mini.dataset.synthetic import make_synthetic_master_dataset

INFO = "meta/info.json"
STATS = "meta/stats.json"
TASKS = "meta/tasks.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"
DATA = "data/chunk-000/file-000.parquet"
FILES = (INFO, STATS, TASKS, EPISODES, DATA)
PARQUETS = (TASKS, EPISODES, DATA)
JSONS = (INFO, STATS)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Three episodes of three frames, 8x8 PNG images: the dataset every example damages a copy of."""
    root = tmp_path_factory.mktemp("properties") / "tiny"
    make_synthetic_master_dataset(root, n_episodes=3, frames_per_episode=3, image_size=(8, 8), seed=3)
    assert sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()) == sorted(FILES)
    assert check_dataset(root).ok
    return root


# ---------------------------------------------------------------- damage
def _json_leaves(obj, path=()):
    """Paths of every leaf of a JSON value (numbers, strings, null; lists of numbers count per item)."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _json_leaves(v, (*path, k))
    elif isinstance(obj, list) and obj:
        for i, v in enumerate(obj):
            yield from _json_leaves(v, (*path, i))
    else:
        yield path


def _json_keys(obj, path=()):
    """Paths of every key of every object in a JSON value."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield (*path, k)
            yield from _json_keys(v, (*path, k))


def _set(obj, path, value):
    for k in path[:-1]:
        obj = obj[k]
    if value is _DELETE:
        del obj[path[-1]]
    else:
        obj[path[-1]] = value


_DELETE = object()
_ODD_VALUES = st.one_of(
    st.integers(-3, 40),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=3),
    st.none(),
    st.booleans(),
    st.just([]),
)


def _column_like(t: pa.Table, column: str, kind: str) -> pa.Array:
    """A column of ``t`` with another type, keeping its values where a cast can."""
    col = t[column].combine_chunks()
    if kind == "resize" and pa.types.is_fixed_size_list(col.type):
        n = col.type.list_size + (1 if t.num_rows % 2 else -1)
        flat = pc.list_flatten(col).to_pylist()
        width = col.type.list_size
        rows = [(flat[i * width : (i + 1) * width] + [0.0])[:n] for i in range(t.num_rows)]
        return pa.array(rows, pa.list_(col.type.value_type, n))
    target = {
        "int32": pa.int32(),
        "int64": pa.int64(),
        "float32": pa.float32(),
        "float64": pa.float64(),
        "string": pa.string(),
        "list": pa.list_(pa.float32()),
        "resize": pa.float64(),
    }[kind]
    try:
        return pc.cast(col, target)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return pa.array([None] * t.num_rows, target) if kind != "list" else pa.array([[0.0]] * t.num_rows)


def _damage(root: Path, data) -> None:
    """Apply one randomly drawn damage to the dataset at ``root``."""
    kind = data.draw(
        st.sampled_from(
            [
                "delete",
                "truncate",
                "zero-fill",
                "drop column",
                "add column",
                "retype column",
                "reorder columns",
                "remove row",
                "edit parquet number",
                "edit info.json number",
                "delete info.json key",
                "break json",
                "edit stats.json number",
                "copy parquet",
                "harmless",
                "harmless",
            ]
        ),
        label="damage",
    )
    if kind == "harmless":  # changes a consistent dataset may go through: check and loading must agree
        _harmless(root, data)
        return
    if kind in ("delete", "truncate", "zero-fill"):
        path = root / data.draw(st.sampled_from(FILES), label="file")
        assume(path.is_file())
        blob = path.read_bytes()
        if kind == "delete":
            path.unlink()
        elif kind == "truncate":
            path.write_bytes(blob[: data.draw(st.integers(0, max(0, len(blob) - 1)), label="keep bytes")])
        else:
            path.write_bytes(bytes(len(blob)))
    elif kind in ("drop column", "add column", "retype column", "reorder columns", "remove row"):
        path = root / data.draw(st.sampled_from(PARQUETS), label="file")
        try:
            t = pq.read_table(path)
        except Exception:  # already damaged by an earlier step: nothing to edit
            assume(False)
        if kind == "drop column":
            t = t.drop_columns([data.draw(st.sampled_from(t.column_names), label="column")])
        elif kind == "add column":
            name = data.draw(st.one_of(st.sampled_from(t.column_names), st.text(max_size=12)), label="name")
            t = t.append_column(name, pa.array([1.5] * t.num_rows))
        elif kind == "retype column":
            column = data.draw(st.sampled_from(t.column_names), label="column")
            kinds = ["int32", "int64", "float32", "float64", "string", "list", "resize"]
            new = _column_like(t, column, data.draw(st.sampled_from(kinds), label="to"))
            t = t.set_column(t.schema.get_field_index(column), column, new)
        elif kind == "reorder columns":
            t = t.select(data.draw(st.permutations(t.column_names), label="order"))
        else:
            assume(t.num_rows > 0)
            row = data.draw(st.integers(0, t.num_rows - 1), label="row")
            t = pa.concat_tables([t.slice(0, row), t.slice(row + 1)])
        pq.write_table(t, path)
    elif kind == "edit parquet number":
        path = root / data.draw(st.sampled_from(PARQUETS), label="file")
        try:
            t = pq.read_table(path)
        except Exception:
            assume(False)
        numeric = [f.name for f in t.schema if pa.types.is_integer(f.type) or pa.types.is_floating(f.type)]
        assume(numeric and t.num_rows > 0)
        column = data.draw(st.sampled_from(numeric), label="column")
        row = data.draw(st.integers(0, t.num_rows - 1), label="row")
        values = t[column].to_pylist()
        values[row] = data.draw(st.integers(-2, 12), label="value")
        new = pa.array(values, t.schema.field(column).type)
        pq.write_table(t.set_column(t.schema.get_field_index(column), column, new), path)
    elif kind in ("edit info.json number", "delete info.json key", "edit stats.json number"):
        path = root / (STATS if kind.startswith("edit stats") else INFO)
        try:
            obj = json.loads(path.read_text())
        except Exception:
            assume(False)
        if kind == "delete info.json key":
            keys = list(_json_keys(obj))
            assume(keys)
            _set(obj, data.draw(st.sampled_from(keys), label="key"), _DELETE)
        else:
            leaves = [p for p in _json_leaves(obj) if p and isinstance(_get(obj, p), int | float)]
            assume(leaves)
            where = data.draw(st.sampled_from(leaves), label="number at")
            _set(obj, where, data.draw(_ODD_VALUES, label="value"))
        path.write_text(json.dumps(obj))
    elif kind == "break json":
        path = root / data.draw(st.sampled_from(JSONS), label="file")
        assume(path.is_file())
        text = path.read_text(errors="replace")
        at = data.draw(st.integers(0, len(text)), label="at")
        if data.draw(st.booleans(), label="cut (else insert)"):
            path.write_text(text[:at])
        else:
            path.write_text(
                text[:at] + data.draw(st.sampled_from(list('{}[],:"x0\x00')), label="char") + text[at:]
            )
    else:  # copy parquet: a second data or episodes file that lerobot would load too
        src = root / data.draw(st.sampled_from((EPISODES, DATA)), label="file")
        assume(src.is_file())
        dst = data.draw(
            st.sampled_from(("chunk-000/file-001.parquet", "chunk-001/file-000.parquet")), label="as"
        )
        (src.parent.parent / dst).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(src, src.parent.parent / dst)


def _harmless(root: Path, data) -> None:
    """A change that leaves what lerobot reads intact (if the files it touches are still readable)."""
    what = data.draw(st.sampled_from(["rewrite parquet", "stray file", "storage setting"]), label="harmless")
    if what == "rewrite parquet":  # the same table, other row groups
        path = root / data.draw(st.sampled_from(PARQUETS), label="file")
        try:
            t = pq.read_table(path)
        except Exception:
            assume(False)
        pq.write_table(t, path, row_group_size=data.draw(st.integers(1, 4), label="row group size"))
    elif what == "stray file":  # files lerobot never reads
        rel = data.draw(
            st.sampled_from(["notes.txt", "data/extra.parquet", "meta/episodes/x.parquet"]), label="file"
        )
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(b"not a parquet file")
    else:  # settings lerobot only uses while writing
        try:
            info = json.loads((root / INFO).read_text())
        except Exception:
            assume(False)
        assume(isinstance(info, dict))
        key = data.draw(
            st.sampled_from(["chunks_size", "data_files_size_in_mb", "video_files_size_in_mb"]), label="key"
        )
        info[key] = data.draw(st.integers(1, 5000), label="value")
        (root / INFO).write_text(json.dumps(info))


def _get(obj, path):
    for k in path:
        obj = obj[k]
    return obj


# ---------------------------------------------------------------- what "consistent" promises
def _assert_trains(root: Path) -> None:
    """The dataset opens with lerobot and the loader and yields the frames info.json counts."""
    import datasets
    import lerobot.datasets.dataset_metadata as dataset_metadata
    import lerobot.datasets.lerobot_dataset as lerobot_dataset
    from lerobot.datasets import LeRobotDataset

    from uaf_mini.learn.loader import MaskedDataset

    info = json.loads((root / INFO).read_text())
    n_frames, n_episodes, fps = info["total_frames"], info["total_episodes"], info["fps"]
    delta = {"action": [i / fps for i in range(3)]}
    hub = "lerobot went to the Hub: a local file it needs is missing"
    with (
        mock.patch.object(dataset_metadata, "get_safe_version", side_effect=AssertionError(hub)),
        mock.patch.object(lerobot_dataset, "get_safe_version", side_effect=AssertionError(hub)),
        mock.patch.object(
            datasets.config, "HF_DATASETS_CACHE", root.parent / "hf-cache"
        ),  # goes with the copy
    ):
        ds = LeRobotDataset("local/tiny", root=root, delta_timestamps=delta, video_backend="pyav")
        assert ds.num_episodes == n_episodes and len(ds) == len(ds.hf_dataset) == n_frames
        seen = set()
        for i in range(n_frames):
            item = ds[i]
            assert int(item["index"]) == i and item["action"].shape == (3, 30)
            seen.add(int(item["episode_index"]))
        assert seen == set(range(n_episodes))
        view = MaskedDataset(root, "SWA-PVT", delta_timestamps=delta, verbose=False)
        assert len(view) == n_frames and view.episodes == tuple(range(n_episodes))
        batch = view.get_batch(list(range(n_frames)))
        assert batch["observation.state"].shape == (n_frames, 110)
        assert batch["action"].shape == (n_frames, 3, 30)


@pytest.mark.slow
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_check_dataset_on_damaged_copies(tiny, data):
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "tiny"
        shutil.copytree(tiny, root)
        for _ in range(data.draw(st.integers(1, 2), label="damages")):
            _damage(root, data)
        report = check_dataset(root)  # must not raise, whatever the damage
        assert isinstance(report, DatasetReport)
        assert all(p and "\n" not in p for p in report.problems), report.problems
        assert not any(p.startswith("the check stopped") for p in report.problems), report.problems
        event("passes uaf check" if report.ok else "fails uaf check")
        if report.ok:
            _assert_trains(root)
        else:
            assert "consistent" not in report.format()


# ---------------------------------------------------------------- policy names
_TOKENS = ["S", "W", "A", "P", "V", "T", "_L", "_R", "_A", "_H", "-", "R-", "_", " ", "a", "s", "X", "\n"]
_NEAR_MISS = st.lists(st.sampled_from(_TOKENS), max_size=8).map("".join)


@settings(max_examples=500, deadline=None)
@given(st.one_of(st.text(max_size=12), _NEAR_MISS))
def test_a_policy_name_fails_in_one_line_or_round_trips(name):
    try:
        cfg = parse(name)
    except ValueError as err:
        message = str(err)
        assert message.endswith("\n" + GRAMMAR), message
        reason = message[: -len(GRAMMAR) - 1]
        assert len(reason.splitlines()) == 1 and reason.strip() == reason and reason, message
        return
    canonical = str(cfg)
    assert parse(canonical) == cfg and str(parse(canonical)) == canonical
    # only the canonical spelling is accepted, give or take surrounding whitespace and the R- prefix
    assert canonical == name.strip().removeprefix("R-")
