"""Is a master dataset complete? ``uaf check`` and :func:`check_dataset`.

A LeRobotDataset v3.0 keeps the same facts in several places: ``info.json``
describes every stream (its dtype and shape) and counts episodes and frames,
the episodes metadata gives each episode's length, frame numbers and the files
that hold it, the data parquet files hold the frames, video streams live in mp4
files, and ``meta/uaf_episodes.jsonl`` (this project's log) holds one record
per episode. A crash, a lost file or a hand edit can make them disagree; lerobot
then refuses the dataset with a long Arrow schema dump or, worse, loads fewer or
other frames without a word.

:func:`check_dataset` compares them all. It reads metadata, parquet footers and
schemas, the small index columns of the data files and the header of one image
per camera and file, and probes video containers; no image or video frame is
decoded. Every data file's columns must be exactly the ones lerobot builds
from ``info.json`` (``lerobot.datasets.feature_utils.get_hf_features_from_features``),
with the same dtypes and shapes. Each disagreement becomes one problem line
that names the file and the column; ``uaf train`` and ``uaf eval`` refuse a
dataset with one.
"""

from __future__ import annotations

import copy
import io
import json
from dataclasses import dataclass, field
from pathlib import Path

#: Columns of the episodes metadata that lerobot and the loader read, and their kind.
EPISODE_COLUMNS: dict[str, str] = {
    "episode_index": "int",
    "length": "int",
    "data/chunk_index": "int",
    "data/file_index": "int",
    "dataset_from_index": "int",
    "dataset_to_index": "int",
}
#: The same for every video stream ``{key}``.
VIDEO_EPISODE_COLUMNS: dict[str, str] = {
    "videos/{key}/chunk_index": "int",
    "videos/{key}/file_index": "int",
    "videos/{key}/from_timestamp": "float",
    "videos/{key}/to_timestamp": "float",
}
_INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
_TIMESTAMP_TOLERANCE_S = 1e-4  # lerobot's default tolerance_s
_FIX_DATA = "restore the file from a copy or record the dataset again"
_FIX_INFO = "fix meta/info.json or restore it from a copy"


@dataclass
class DatasetReport:
    """What :func:`check_dataset` found.

    Attributes:
        root: The dataset folder.
        episodes: Episodes according to ``info.json`` (``None`` if unreadable).
        frames: Frames according to ``info.json`` (``None`` if unreadable).
        data_files: Data parquet files found.
        problems: One line per disagreement; empty for a consistent dataset.
    """

    root: Path
    episodes: int | None = None
    frames: int | None = None
    data_files: int = 0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def add(self, problem: str) -> None:
        """Record one problem, as a single line."""
        self.problems.append(" ".join(str(problem).split()))

    def format(self) -> str:
        if self.episodes is None and self.frames is None:
            head = f"{self.root}: not a readable dataset"
        else:
            head = (
                f"{self.root}: {self.episodes} episodes, {self.frames} frames, {self.data_files} data file(s)"
            )
        if self.ok:
            return head + " -- consistent"
        return "\n".join([head, *(f"  problem: {p}" for p in self.problems)])


@dataclass
class _Info:
    """What the later checks need from ``info.json`` (``None`` where it is unusable)."""

    features: dict = field(default_factory=dict)  # the well-formed features, shapes as tuples
    malformed: set = field(default_factory=set)  # features info.json lists in a form lerobot cannot use
    schema: object = None  # the Arrow schema lerobot expects of a data file
    fps: int | None = None
    episodes: int | None = None
    frames: int | None = None
    tasks: int | None = None
    data_path: str | None = None
    video_path: str | None = None

    def keys_of(self, dtype: str) -> list[str]:
        return [k for k, ft in self.features.items() if ft["dtype"] == dtype]


def _short(err: BaseException) -> str:
    """``Type: first line of the message`` of an exception, at most about 160 characters."""
    lines = str(err).strip().splitlines()
    text = lines[0] if lines else ""
    if len(text) > 160:
        text = text[:157] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _read_json(path: Path, report: DatasetReport, what: str) -> dict | None:
    if not path.is_file():
        report.add(f"{what} is missing ({path.relative_to(report.root)})")
        return None
    try:
        text = path.read_text()
        if not text.strip():
            raise ValueError("the file is empty")
        return json.loads(text)
    except (OSError, ValueError) as err:
        report.add(f"{what} cannot be read ({path.relative_to(report.root)}: {_short(err)})")
        return None


def frames_per_episode(data_file: Path) -> dict[int, int]:
    """``{episode_index: frames}`` of one data parquet file (reads only its episode column).

    Raises:
        Exception: Whatever pyarrow raises for a missing, empty or damaged file.
    """
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    t = pq.read_table(data_file, columns=["episode_index"])
    return {int(c["values"]): int(c["counts"]) for c in pc.value_counts(t["episode_index"]).to_pylist()}


def check_dataset(root: str | Path) -> DatasetReport:
    """Check that a master dataset's metadata, data files, videos and episode log agree.

    The check never raises: whatever is damaged becomes a line in
    ``report.problems``. A dataset it passes opens with ``LeRobotDataset`` and
    :class:`uaf_mini.learn.loader.MaskedDataset` and yields the frames ``info.json``
    counts.

    Args:
        root: The dataset folder.

    Returns:
        A :class:`DatasetReport`; ``report.ok`` is true for a consistent dataset.
    """
    root = Path(root)
    report = DatasetReport(root)
    try:
        _check(root, report)
    except Exception as err:  # a damage no check above names: still a report, never a traceback
        report.add(
            f"the check stopped at an unexpected error ({_short(err)}); the dataset is damaged in a way "
            "uaf check cannot name: restore it from a copy or record it again"
        )
    return report


def _check(root: Path, report: DatasetReport) -> None:
    if not root.is_dir():
        report.add("the folder does not exist" if not root.exists() else "this is not a folder")
        return
    raw = _read_json(root / "meta" / "info.json", report, "meta/info.json")
    if raw is None:
        return
    if not isinstance(raw, dict):
        report.add(f"meta/info.json holds a JSON {type(raw).__name__}, not an object; {_FIX_INFO}")
        return
    info = _check_info(raw, report)
    report.episodes, report.frames = info.episodes, info.frames
    _check_stats(root, info, report)
    n_tasks = _check_tasks(root, info, report)
    rows = _check_episodes_metadata(root, info, report)
    report.data_files = len(list((root / "data").rglob("*.parquet"))) if (root / "data").is_dir() else 0
    _check_data_files(root, info, rows, n_tasks, report)
    _check_videos(root, info, rows, report)

    if (root / ".uaf_journal").is_dir():
        report.add(
            "an episode save was interrupted (.uaf_journal is present); uaf record --resume rolls it back"
        )
    log = root / "meta" / "uaf_episodes.jsonl"
    if log.is_file() and report.episodes is not None:
        try:
            n_log = sum(1 for line in log.read_text().splitlines() if line.strip())
        except (OSError, ValueError) as err:
            report.add(f"meta/uaf_episodes.jsonl cannot be read ({_short(err)})")
            return
        if n_log != report.episodes:
            report.add(
                f"meta/uaf_episodes.jsonl has {n_log} records for {report.episodes} episodes "
                "(uaf record --resume repairs it)"
            )


# ------------------------------------------------------------------ info.json
def _whole(raw: dict, key: str, report: DatasetReport, minimum: int) -> int | None:
    v = raw.get(key)
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        shown = "missing" if key not in raw else repr(v)
        report.add(f"meta/info.json: '{key}' is {shown}, it must be a whole number of at least {minimum}")
        return None
    return v


def _feature_text(ft: dict) -> str:
    """A feature of ``info.json`` in words, e.g. ``float32[110]`` or ``image 24x32x3``."""
    shape = tuple(ft.get("shape") or ())
    if ft.get("dtype") in ("image", "video"):
        return f"{ft['dtype']} {'x'.join(map(str, shape))}"
    return str(ft.get("dtype")) if shape == (1,) else f"{ft.get('dtype')}[{','.join(map(str, shape))}]"


def _check_info(raw: dict, report: DatasetReport) -> _Info:
    """Check the counts, paths and features of ``info.json``; return what later checks use."""
    from lerobot.datasets.dataset_metadata import CODEBASE_VERSION
    from lerobot.datasets.feature_utils import get_hf_features_from_features
    from lerobot.datasets.utils import DatasetInfo

    from uaf_mini.ablation import masking, naming

    n_before = len(report.problems)
    info = _Info()
    if raw.get("codebase_version") != CODEBASE_VERSION:
        report.add(
            f"meta/info.json: codebase_version is {raw.get('codebase_version')!r}, lerobot here reads "
            f"{CODEBASE_VERSION!r} datasets; {_FIX_INFO}"
        )
    _check_counts(raw, info, report)
    _check_data_path(raw, info, report)

    feats = raw.get("features")
    if not isinstance(feats, dict) or not feats:
        report.add(f"meta/info.json lists no features; {_FIX_INFO}")
        return info
    info.malformed = set(feats)
    for key, ft in feats.items():
        checked = _check_feature(key, ft, report)
        if checked is not None:
            info.features[key] = checked
            info.malformed.discard(key)
    _check_default_features(feats, info, report)
    try:
        masking.check_streams(naming.parse("SWA-PVT"), info.features, where="meta/info.json")
    except Exception as err:  # a missing stream (ValueError) or malformed names
        report.add(f"meta/info.json does not describe a master dataset: {err}")
    _check_video_path(raw, info, report)

    if len(report.problems) == n_before:  # lerobot's own validation, once everything above agrees
        try:
            DatasetInfo.from_dict(copy.deepcopy(raw))
        except Exception as err:
            report.add(f"meta/info.json is not one lerobot reads ({_short(err)}); {_FIX_INFO}")
    try:
        info.schema = get_hf_features_from_features(info.features).arrow_schema
    except Exception as err:  # pragma: no cover - every feature passed the same call alone
        report.add(f"meta/info.json: lerobot cannot build the data files' columns ({_short(err)})")
    return info


def _check_counts(raw: dict, info: _Info, report: DatasetReport) -> None:
    """The whole-number counts of ``info.json`` (fps, episodes, frames, tasks, file sizes)."""
    info.fps = _whole(raw, "fps", report, 1)
    info.episodes = _whole(raw, "total_episodes", report, 1)
    info.frames = _whole(raw, "total_frames", report, 1)
    info.tasks = _whole(raw, "total_tasks", report, 1)
    for key in ("chunks_size", "data_files_size_in_mb", "video_files_size_in_mb"):  # lerobot has defaults
        if key in raw:
            _whole(raw, key, report, 1)


def _check_data_path(raw: dict, info: _Info, report: DatasetReport) -> None:
    """``data_path`` must name files ``data/<chunk>/<file>.parquet``, the only ones lerobot loads."""
    from lerobot.datasets.utils import DEFAULT_DATA_PATH

    data_path = raw.get("data_path", DEFAULT_DATA_PATH)
    try:
        parts = Path(data_path.format(chunk_index=0, file_index=0)).parts
        if len(parts) != 3 or parts[0] != "data" or not parts[2].endswith(".parquet"):
            raise ValueError
        info.data_path = data_path
    except Exception:  # not a str, unknown placeholders, or a path lerobot does not load
        report.add(
            f"meta/info.json: data_path {data_path!r} does not name files data/<chunk>/<file>.parquet, "
            f"the only data files lerobot loads; {_FIX_INFO}"
        )


def _check_feature(key: str, ft, report: DatasetReport) -> dict | None:
    """One feature of ``info.json`` as lerobot stores it (shape a tuple), or ``None`` if it is malformed."""
    from lerobot.datasets.feature_utils import get_hf_features_from_features

    if not isinstance(ft, dict):
        report.add(f"meta/info.json: feature '{key}' is not an object with dtype and shape; {_FIX_INFO}")
        return None
    dtype, shape, names = ft.get("dtype"), ft.get("shape"), ft.get("names")
    if not (
        isinstance(shape, list | tuple)
        and shape
        and all(isinstance(s, int) and not isinstance(s, bool) and s > 0 for s in shape)
    ):
        report.add(
            f"meta/info.json: feature '{key}' has shape {shape!r}; a shape is a list of positive "
            f"whole numbers; {_FIX_INFO}"
        )
        return None
    ft = {**copy.deepcopy(ft), "shape": tuple(shape)}
    try:
        get_hf_features_from_features({key: ft}).arrow_schema  # noqa: B018 - raises for a bad dtype
    except Exception as err:
        report.add(
            f"meta/info.json: feature '{key}' (dtype {dtype!r}, shape {list(shape)}) is not one lerobot "
            f"can store ({_short(err)}); {_FIX_INFO}"
        )
        return None
    if dtype in ("image", "video"):
        if len(shape) != 3 or not isinstance(names, list) or len(names) != 3:
            report.add(
                f"meta/info.json: camera feature '{key}' needs a 3-D shape and three names "
                f"(height, width, channels), it has shape {list(shape)} and names {names!r}; {_FIX_INFO}"
            )
            return None
    elif len(shape) == 1 and isinstance(names, list) and len(names) != shape[0]:
        report.add(
            f"meta/info.json: feature '{key}' has shape {list(shape)} but {len(names)} names; {_FIX_INFO}"
        )
        return None
    return ft


def _check_default_features(feats: dict, info: _Info, report: DatasetReport) -> None:
    """The features every LeRobotDataset has (index, timestamp, ...), with lerobot's dtype and shape."""
    from lerobot.utils.constants import DEFAULT_FEATURES

    for key, want in DEFAULT_FEATURES.items():
        ft = info.features.get(key)
        if key not in feats:
            report.add(
                f"meta/info.json: feature '{key}' is missing (every LeRobotDataset has it); {_FIX_INFO}"
            )
        elif ft is not None and (ft["dtype"] != want["dtype"] or ft["shape"] != tuple(want["shape"])):
            report.add(
                f"meta/info.json: feature '{key}' is {_feature_text(ft)}, lerobot writes "
                f"{_feature_text(want)}; {_FIX_INFO}"
            )


def _check_video_path(raw: dict, info: _Info, report: DatasetReport) -> None:
    """With video features, ``video_path`` must name their mp4 files."""
    if not info.keys_of("video"):
        return
    video_path = raw.get("video_path")
    try:
        video_path.format(video_key=info.keys_of("video")[0], chunk_index=0, file_index=0)
        info.video_path = video_path
    except Exception:  # None, not a str, or unknown placeholders
        report.add(
            f"meta/info.json: video_path {video_path!r} does not name the mp4 files of the video "
            f"features {', '.join(info.keys_of('video'))}; {_FIX_INFO}"
        )


# ------------------------------------------------------------------ stats and tasks
def _check_stats(root: Path, info: _Info, report: DatasetReport) -> None:
    import numpy as np
    from lerobot.datasets.io_utils import cast_stats_to_numpy
    from lerobot.utils.constants import DEFAULT_FEATURES

    stats = _read_json(root / "meta" / "stats.json", report, "meta/stats.json")
    if stats is None:
        return
    if not isinstance(stats, dict) or not stats:
        report.add("meta/stats.json holds no statistics")
        return
    try:
        cast_stats_to_numpy(stats)  # what lerobot does on loading
    except Exception as err:
        report.add(f"meta/stats.json is not one lerobot reads ({_short(err)}); restore it from a copy")
        return
    for key, ft in info.features.items():
        if key in DEFAULT_FEATURES:
            continue
        st = stats.get(key)
        if not isinstance(st, dict):
            report.add(
                f"meta/stats.json has no statistics of '{key}' (training normalises it with them); "
                "restore the file from a copy"
            )
            continue
        want = (3, 1, 1) if ft["dtype"] in ("image", "video") else ft["shape"]
        bad = []
        for name in ("mean", "std", "min", "max"):
            try:
                arr = np.asarray(st[name], dtype=np.float64)
                if arr.shape != want or not np.isfinite(arr).all():
                    bad.append(
                        f"{name} {'shape ' + str(list(arr.shape)) if arr.shape != want else 'not finite'}"
                    )
            except Exception:  # missing, or not numbers
                bad.append(f"{name} missing" if name not in st else f"{name} not numbers")
        if bad:
            report.add(
                f"meta/stats.json: statistics of '{key}' are not {list(want)} finite numbers "
                f"({', '.join(bad)}); restore the file from a copy"
            )


def _check_tasks(root: Path, info: _Info, report: DatasetReport) -> int | None:
    """Check ``meta/tasks.parquet`` as lerobot loads it; return its number of tasks."""
    import pandas as pd
    from lerobot.datasets.io_utils import load_tasks

    try:
        tasks = load_tasks(root)
    except Exception as err:  # missing, empty or damaged parquet: pyarrow raises several kinds
        report.add(f"meta/tasks.parquet cannot be read ({_short(err)})")
        return None
    n = len(tasks)
    twice = _duplicates(list(tasks.columns))
    if twice:
        report.add(f"meta/tasks.parquet: column '{twice[0]}' appears more than once")
        return None
    if n < 1:
        report.add("meta/tasks.parquet lists no task")
    if info.tasks is not None and n != info.tasks:
        report.add(f"info.json counts {info.tasks} task(s), meta/tasks.parquet lists {n}")
    if "task_index" not in tasks.columns:
        report.add("meta/tasks.parquet: column 'task_index' is missing")
    elif not pd.api.types.is_integer_dtype(tasks["task_index"]):
        report.add(
            f"meta/tasks.parquet: column 'task_index' is {tasks['task_index'].dtype}, lerobot writes int64"
        )
    elif [int(v) for v in tasks["task_index"]] != list(range(n)):
        report.add(f"meta/tasks.parquet: column 'task_index' is not 0..{n - 1} in row order")
    if not all(isinstance(t, str) for t in tasks.index):
        report.add("meta/tasks.parquet: the task texts are lost (the index holds no strings)")
    return n


# ------------------------------------------------------------------ episodes metadata
def _kind_ok(t, kind: str) -> bool:
    import pyarrow as pa

    return pa.types.is_integer(t) if kind == "int" else pa.types.is_floating(t)


def _check_episodes_metadata(root: Path, info: _Info, report: DatasetReport) -> list[dict]:
    """Check the episodes metadata files as lerobot reads them; return their rows in order."""
    import pyarrow.parquet as pq

    needed = dict(EPISODE_COLUMNS)
    for key in info.keys_of("video"):
        needed.update({c.format(key=key): kind for c, kind in VIDEO_EPISODE_COLUMNS.items()})
    files = sorted((root / "meta" / "episodes").glob("*/*.parquet"))  # lerobot's order
    if not files:
        report.add("meta/episodes/ holds no episodes metadata")
    rows: list[dict] = []
    first = None
    for f in files:
        rel = f.relative_to(root).as_posix()
        try:
            schema = pq.read_schema(f)
        except Exception as err:
            report.add(f"episodes metadata {rel} cannot be read ({_short(err)})")
            continue
        usable = _episodes_columns_usable(rel, schema, needed, report)
        if first is None:
            first = (rel, schema)
        else:
            differ = _schema_difference(schema, first[1])
            if differ:
                report.add(
                    f"episodes metadata {rel}: its columns differ from {first[0]} ({differ}); lerobot "
                    f"loads all episodes metadata files as one table; {_FIX_DATA}"
                )
        if not usable:
            continue
        try:
            table = pq.read_table(f, columns=list(needed))
        except Exception as err:
            report.add(f"episodes metadata {rel} cannot be read ({_short(err)})")
            continue
        empty = [c for c in needed if table[c].null_count]
        if empty:
            report.add(f"episodes metadata {rel}: column '{empty[0]}' has empty values; {_FIX_DATA}")
            continue
        rows.extend({**r, "_file": rel} for r in table.to_pylist())
    _check_episode_rows(rows, info, report)
    return rows


def _episodes_columns_usable(rel: str, schema, needed: dict[str, str], report: DatasetReport) -> bool:
    """Whether an episodes metadata file has each needed column once, of the kind lerobot writes."""
    usable = True
    for col in _duplicates(schema.names):
        report.add(
            f"episodes metadata {rel}: column '{col}' appears {schema.names.count(col)} times; {_FIX_DATA}"
        )
        usable = False
    for col, kind in needed.items():
        if schema.names.count(col) > 1:
            continue
        if col not in schema.names:
            report.add(f"episodes metadata {rel}: column '{col}' is missing; {_FIX_DATA}")
            usable = False
        elif not _kind_ok(schema.field(col).type, kind):
            report.add(
                f"episodes metadata {rel}: column '{col}' is {_type_text(schema.field(col).type)}, "
                f"lerobot writes {'int64' if kind == 'int' else 'float64'}; {_FIX_DATA}"
            )
            usable = False
    return usable


def _check_episode_rows(rows: list[dict], info: _Info, report: DatasetReport) -> None:
    """Episodes 0..n-1 in file order, counted as ``info.json`` counts them, each right after the last."""
    order = [r["episode_index"] for r in rows]
    if order != list(range(len(order))):
        report.add(
            f"episode indices in the episodes metadata are not 0..{len(order) - 1} in file order: "
            f"{order[:10]} (lerobot finds episode i in row i)"
        )
    if info.episodes is not None and len(rows) != info.episodes:
        report.add(f"info.json counts {info.episodes} episodes, the episodes metadata {len(rows)}")
    total = sum(r["length"] for r in rows)
    if rows and info.frames is not None and total != info.frames:
        report.add(f"info.json counts {info.frames} frames, the episodes metadata {total}")
    start = 0
    for r in rows:
        e, n, lo, hi = r["episode_index"], r["length"], r["dataset_from_index"], r["dataset_to_index"]
        if n < 1:
            report.add(f"episodes metadata {r['_file']}: episode {e} has length {n}; {_FIX_DATA}")
        elif (lo, hi) != (start, start + n):
            report.add(
                f"episodes metadata {r['_file']}: episode {e} has dataset_from_index {lo} and "
                f"dataset_to_index {hi}, expected {start} and {start + n} (the frames before it plus its "
                f"length {n}); {_FIX_DATA}"
            )
        start += max(n, 0)


# ------------------------------------------------------------------ data files
def _duplicates(names: list[str]) -> list[str]:
    """Names that appear more than once, in order."""
    return [n for n in dict.fromkeys(names) if names.count(n) > 1]


def _type_text(t) -> str:
    """An Arrow type in the words of ``info.json``: ``float32[110]``, ``image (PNG bytes)``, ``int64``."""
    import pyarrow as pa

    names = {"float": "float32", "double": "float64", "halffloat": "float16"}
    if pa.types.is_fixed_size_list(t):
        return f"{_type_text(t.value_type)}[{t.list_size}]"
    if pa.types.is_list(t) or pa.types.is_large_list(t):
        return f"a list of {_type_text(t.value_type)} of any length"
    if pa.types.is_struct(t):
        fields = sorted(t.field(i).name for i in range(t.num_fields))
        return "image (PNG bytes)" if fields == ["bytes", "path"] else f"struct<{', '.join(fields)}>"
    return names.get(str(t), str(t))


def _schema_difference(actual, expected) -> str:
    """Missing, extra and retyped columns of ``actual`` against ``expected``, in a few words."""
    have = {f.name: f.type for f in actual}
    want = {f.name: f.type for f in expected}
    missing = [n for n in want if n not in have]
    extra = [n for n in have if n not in want] + _duplicates(actual.names)
    retyped = [n for n in want if n in have and not have[n].equals(want[n])]
    parts = []
    for what, cols in (("missing", missing), ("extra", extra), ("other type", retyped)):
        if cols:
            parts.append(f"{what}: {', '.join(repr(c) for c in cols[:5])}{' ...' if len(cols) > 5 else ''}")
    return "; ".join(parts)


def _check_columns(rel: str, schema, info: _Info, report: DatasetReport) -> set[str]:
    """Compare one data file's columns with the ones lerobot builds from ``info.json``.

    Returns:
        The columns that are present with the expected type.
    """
    good = set()
    expected = info.schema
    for f in expected:
        if f.name not in schema.names:
            report.add(
                f"data file {rel}: column '{f.name}' is missing (meta/info.json lists it as "
                f"{_feature_text(info.features[f.name])}); {_FIX_DATA}"
            )
        elif schema.names.count(f.name) > 1:
            report.add(
                f"data file {rel}: column '{f.name}' appears {schema.names.count(f.name)} times; {_FIX_DATA}"
            )
        elif not schema.field(f.name).type.equals(f.type):
            report.add(
                f"data file {rel}: column '{f.name}' is {_type_text(schema.field(f.name).type)}, "
                f"meta/info.json says {_feature_text(info.features[f.name])}; {_FIX_DATA}"
            )
        else:
            good.add(f.name)
    for name in dict.fromkeys(schema.names):
        if name in expected.names or name in info.malformed:  # a malformed feature is named once, above
            continue
        if info.features.get(name, {}).get("dtype") == "video":
            why = "a video stream, which lives in the mp4 files and not in the parquet"
        else:
            why = "a column meta/info.json does not list"
        report.add(f"data file {rel}: column '{name}' is {why}; lerobot refuses the file; {_FIX_DATA}")
    return good


def _empty_values(pf) -> dict[str, int]:
    """``{column: empty values}`` from the row-group statistics in a parquet footer."""
    md = pf.metadata
    out: dict[str, int] = {}
    for g in range(md.num_row_groups):
        rg = md.row_group(g)
        for c in range(rg.num_columns):
            col = rg.column(c)
            path = col.path_in_schema
            if path.endswith(".path"):  # lerobot leaves the path of an embedded image empty or not
                continue
            st = col.statistics
            if st is not None and st.has_null_count and st.null_count:
                top = path.split(".list.")[0].removesuffix(".bytes")
                out[top] = out.get(top, 0) + st.null_count
    return out


def _first_image_size(pf, key: str) -> tuple[int, int] | str:
    """``(height, width)`` of the first image of a column (header only), or why it cannot be read."""
    from PIL import Image

    batch = next(pf.iter_batches(batch_size=1, columns=[key]))
    blob = batch.column(0).field("bytes")[0].as_py()
    if not blob:
        return "its first image holds no bytes"
    try:
        with Image.open(io.BytesIO(blob)) as im:  # reads the header, decodes nothing
            w, h = im.size
    except Exception as err:
        return f"its first image is not an image ({_short(err)})"
    return h, w


def _check_data_files(
    root: Path, info: _Info, rows: list[dict], n_tasks: int | None, report: DatasetReport
) -> None:
    import numpy as np
    import pyarrow.parquet as pq

    if info.data_path is None:
        return
    by_file: dict[str, list[dict]] = {}
    for r in rows:
        rel = info.data_path.format(chunk_index=r["data/chunk_index"], file_index=r["data/file_index"])
        by_file.setdefault(rel, []).append(r)
    for rel, eps in by_file.items():
        if not (root / rel).is_file():
            names = ", ".join(str(e["episode_index"]) for e in eps)
            report.add(f"data file {rel} (episodes {names}) is missing")

    loaded = sorted((root / "data").glob("*/*.parquet"))  # the files lerobot and the loader read, in order
    n_before = len(report.problems)
    tables = []
    for path in loaded:
        rel = path.relative_to(root).as_posix()
        if rel not in by_file:
            report.add(
                f"data file {rel} belongs to no episode of the episodes metadata, but lerobot loads "
                "every data file: move it out of data/"
            )
        try:
            pf = pq.ParquetFile(path)
            schema = pf.schema_arrow
        except Exception as err:
            report.add(f"data file {rel} cannot be read ({_short(err)})")
            continue
        good = _check_columns(rel, schema, info, report) if info.schema is not None else set()
        for col, n in _empty_values(pf).items():
            report.add(f"data file {rel}: column '{col}' has {n} empty value(s); {_FIX_DATA}")
        for key in info.keys_of("image"):
            if key not in good or pf.metadata.num_rows == 0:
                continue
            try:
                size = _first_image_size(pf, key)
            except Exception as err:
                size = f"its images cannot be read ({_short(err)})"
            want = info.features[key]["shape"]
            if isinstance(size, str):
                report.add(f"data file {rel}: column '{key}': {size}; {_FIX_DATA}")
            elif (*size, 3) != tuple(want):
                report.add(
                    f"data file {rel}: column '{key}' holds {size[0]}x{size[1]} images, meta/info.json says "
                    f"shape {list(want)}; {_FIX_DATA}"
                )
        cols = [c for c in _INDEX_COLUMNS if c in good]
        if "episode_index" not in cols:
            continue
        try:
            t = pq.read_table(path, columns=cols)
        except Exception as err:
            report.add(f"data file {rel} cannot be read ({_short(err)})")
            continue
        tables.append((rel, t))
        _check_frames(rel, t, by_file.get(rel, []), info, n_tasks, report)

    # lerobot reads frame i from row i of the sorted data files: the index column must count 0, 1, 2, ...
    if len(report.problems) == n_before and tables and all("index" in t.column_names for _, t in tables):
        start = 0
        for rel, t in tables:
            idx = t["index"].to_numpy()
            if not np.array_equal(idx, np.arange(start, start + len(idx))):
                report.add(
                    f"data file {rel}: column 'index' does not continue the frame numbers (its first "
                    f"row holds {idx[0] if len(idx) else None}, expected {start}); lerobot reads frame i "
                    f"from row i of the sorted data files; {_FIX_DATA}"
                )
                break
            start += len(idx)


def _check_frames(
    rel: str, t, eps: list[dict], info: _Info, n_tasks: int | None, report: DatasetReport
) -> None:
    """Check the index columns of one data file against its episodes in the metadata."""
    import numpy as np

    ep = t["episode_index"].to_numpy()
    have = dict(zip(*np.unique(ep, return_counts=True)))
    placed = {int(e["episode_index"]) for e in eps}
    strays = sorted(int(e) for e in have if int(e) not in placed)
    if strays:
        report.add(
            f"data file {rel} holds frames of episode(s) {strays[:10]} that the episodes metadata does not "
            f"place in it; {_FIX_DATA}"
        )
    for e in eps:
        n = int(have.get(e["episode_index"], 0))
        if n != e["length"]:
            report.add(
                f"episode {e['episode_index']} has {n} frames in {rel}, the metadata says {e['length']}"
            )
            continue
        at = np.nonzero(ep == e["episode_index"])[0]
        lo, hi = e["dataset_from_index"], e["dataset_to_index"]
        if "index" in t.column_names:
            idx = t["index"].to_numpy()[at]
            if not np.array_equal(idx, np.arange(lo, hi)):
                report.add(
                    f"data file {rel}: column 'index' of episode {e['episode_index']} is not {lo}..{hi - 1} "
                    f"in row order, as the episodes metadata says; {_FIX_DATA}"
                )
        if "frame_index" in t.column_names:
            fi = t["frame_index"].to_numpy()[at]
            if not np.array_equal(fi, np.arange(n)):
                report.add(
                    f"data file {rel}: column 'frame_index' of episode {e['episode_index']} does not count "
                    f"0..{n - 1} in row order; {_FIX_DATA}"
                )
            elif "timestamp" in t.column_names and info.fps:
                ts = t["timestamp"].to_numpy()[at].astype(np.float64)
                if not np.all(np.abs(ts - fi / info.fps) <= _TIMESTAMP_TOLERANCE_S):
                    report.add(
                        f"data file {rel}: column 'timestamp' of episode {e['episode_index']} is not "
                        f"frame_index / fps with fps {info.fps} from meta/info.json; fix the fps in "
                        "meta/info.json or restore the file"
                    )
    if "task_index" in t.column_names and n_tasks is not None and t.num_rows:
        ti = t["task_index"].to_numpy()
        if ti.min() < 0 or ti.max() >= n_tasks:
            bad = int(ti.max()) if ti.max() >= n_tasks else int(ti.min())
            report.add(
                f"data file {rel}: column 'task_index' holds task {bad}, but meta/tasks.parquet lists "
                f"{n_tasks} task(s); {_FIX_DATA}"
            )


# ------------------------------------------------------------------ videos
def _check_videos(root: Path, info: _Info, rows: list[dict], report: DatasetReport) -> None:
    """Every video file the episodes metadata names exists, has the stated size and lasts long enough."""
    if info.video_path is None or not info.fps:
        return
    import av

    for key in info.keys_of("video"):
        needs: dict[str, list[tuple[int, float]]] = {}
        for r in rows:
            rel = info.video_path.format(
                video_key=key,
                chunk_index=r[f"videos/{key}/chunk_index"],
                file_index=r[f"videos/{key}/file_index"],
            )
            lo, hi = r[f"videos/{key}/from_timestamp"], r[f"videos/{key}/to_timestamp"]
            if not 0 <= lo <= hi:
                report.add(
                    f"episodes metadata {r['_file']}: episode {r['episode_index']} of '{key}' runs from "
                    f"{lo} s to {hi} s in its video; {_FIX_DATA}"
                )
            last = lo + (r["length"] - 1) / info.fps  # the timestamp of the episode's last frame
            needs.setdefault(rel, []).append((r["episode_index"], last))
        for rel, eps in sorted(needs.items()):
            path = root / rel
            if not path.is_file():
                names = ", ".join(str(e) for e, _ in eps)
                report.add(f"video file {rel} ('{key}', episodes {names}) is missing")
                continue
            e, last = max(eps, key=lambda x: x[1])
            try:
                with av.open(str(path)) as container:  # reads the container header, decodes nothing
                    stream = container.streams.video[0]
                    w, h = stream.codec_context.width, stream.codec_context.height
                    if stream.duration is not None:
                        duration = float(stream.duration * stream.time_base)
                    else:
                        duration = float(container.duration / av.time_base)
                    reaches = _packet_at(container, stream, last)
            except Exception as err:
                report.add(f"video file {rel} ('{key}') cannot be opened ({_short(err)}); {_FIX_DATA}")
                continue
            want = info.features[key]["shape"]
            if (h, w, 3) != tuple(want):
                report.add(
                    f"video file {rel}: frames of '{key}' are {h}x{w}, meta/info.json says shape "
                    f"{list(want)}; {_FIX_DATA}"
                )
            if last > duration + 0.5 / info.fps:
                report.add(
                    f"video file {rel} lasts {duration:.2f} s, but episode {e} of '{key}' needs frames up "
                    f"to {last:.2f} s; {_FIX_DATA}"
                )
            elif not reaches:
                report.add(
                    f"video file {rel} is cut short: the frame of episode {e} of '{key}' at {last:.2f} s "
                    f"is missing or damaged; {_FIX_DATA}"
                )


def _packet_at(container, stream, t: float) -> bool:
    """Whether the video holds an intact packet at ``t`` seconds (demuxes from the keyframe before it).

    Reads a few compressed packets and decodes none: a file cut short keeps its
    header, which still promises the missing frames.
    """
    container.seek(int(t / stream.time_base), stream=stream, backward=True, any_frame=False)
    for packet in container.demux(stream):
        if packet.size == 0 or packet.is_corrupt:  # end of the file, or a packet cut by it
            return False
        if packet.pts is not None and float(packet.pts * stream.time_base) >= t - _TIMESTAMP_TOLERANCE_S:
            return True
    return False


# ------------------------------------------------------------------ use
def require_consistent(root: str | Path) -> DatasetReport:
    """Raise ``ValueError`` naming what is wrong if the dataset is inconsistent."""
    report = check_dataset(root)
    if not report.ok:
        more = (
            f" (and {len(report.problems) - 1} more; run uaf check {root})"
            if len(report.problems) > 1
            else ""
        )
        raise ValueError(f"the dataset at {root} is incomplete: {report.problems[0]}{more}")
    return report
