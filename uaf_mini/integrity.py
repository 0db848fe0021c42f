"""Is a master dataset complete? ``uaf check`` and :func:`check_dataset`.

A LeRobotDataset v3.0 keeps the same facts in several places: ``info.json``
counts episodes and frames, the episodes metadata gives each episode's length
and the data file that holds it, the data parquet files hold the frames, and
``meta/uaf_episodes.jsonl`` (this project's log) one record per episode. A
crash or a lost file can make them disagree; lerobot then either refuses the
dataset or, worse, loads fewer frames without a word. :func:`check_dataset`
reads only metadata and parquet footers (no images are decoded) and lists
every disagreement; ``uaf train`` and ``uaf eval`` refuse a dataset with one.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path


@dataclass
class DatasetReport:
    """What :func:`check_dataset` found.

    Attributes:
        root: The dataset folder.
        episodes: Episodes according to ``info.json`` (``None`` if unreadable).
        frames: Frames according to ``info.json``.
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

    def format(self) -> str:
        head = f"{self.root}: {self.episodes} episodes, {self.frames} frames, {self.data_files} data file(s)"
        if self.ok:
            return head + " -- consistent"
        return "\n".join([head, *(f"  problem: {p}" for p in self.problems)])


def _read_json(path: Path, report: DatasetReport, what: str) -> dict | None:
    if not path.is_file():
        report.problems.append(f"{what} is missing ({path.relative_to(report.root)})")
        return None
    try:
        text = path.read_text()
        if not text.strip():
            raise ValueError("the file is empty")
        return json.loads(text)
    except (OSError, ValueError) as err:
        report.problems.append(f"{what} cannot be read ({path.relative_to(report.root)}: {err})")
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
    """Check that a master dataset's metadata, data files and episode log agree.

    Args:
        root: The dataset folder.

    Returns:
        A :class:`DatasetReport`; ``report.ok`` is true for a consistent dataset.
    """
    import pyarrow.parquet as pq

    root = Path(root)
    report = DatasetReport(root)
    if not root.is_dir():
        report.problems.append("the folder does not exist" if not root.exists() else "this is not a folder")
        return report
    info = _read_json(root / "meta" / "info.json", report, "meta/info.json")
    if info is None:
        return report
    report.episodes = int(info.get("total_episodes", -1))
    report.frames = int(info.get("total_frames", -1))
    stats = _read_json(root / "meta" / "stats.json", report, "meta/stats.json")
    if stats is not None and not stats:
        report.problems.append("meta/stats.json holds no statistics")
    tasks = root / "meta" / "tasks.parquet"
    try:
        if pq.ParquetFile(tasks).metadata.num_rows < 1:
            report.problems.append("meta/tasks.parquet lists no task")
    except Exception as err:  # missing, empty or damaged parquet: pyarrow raises several kinds
        report.problems.append(f"meta/tasks.parquet cannot be read ({type(err).__name__})")

    # Episodes metadata: one row per episode with its length and data file.
    ep_files = sorted((root / "meta" / "episodes").rglob("*.parquet"))
    rows = []
    for f in ep_files:
        try:
            t = pq.read_table(
                f,
                columns=[
                    "episode_index",
                    "length",
                    "data/chunk_index",
                    "data/file_index",
                    "dataset_from_index",
                    "dataset_to_index",
                ],
            )
            rows.extend(t.to_pylist())
        except Exception as err:
            report.problems.append(
                f"episodes metadata {f.relative_to(root)} cannot be read ({type(err).__name__})"
            )
    if not ep_files:
        report.problems.append("meta/episodes/ holds no episodes metadata")
    index = sorted(r["episode_index"] for r in rows)
    if index != list(range(len(index))):
        report.problems.append(
            f"episode indices in the episodes metadata are not 0..{len(index) - 1}: {index[:10]}"
        )
    if len(rows) != report.episodes:
        report.problems.append(
            f"info.json counts {report.episodes} episodes, the episodes metadata {len(rows)}"
        )
    if rows and sum(r["length"] for r in rows) != report.frames:
        report.problems.append(
            f"info.json counts {report.frames} frames, the episodes metadata {sum(r['length'] for r in rows)}"
        )

    # Data files: every file the metadata names exists and holds the episodes' frames.
    data_path = info.get("data_path", "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet")
    by_file: dict[tuple[int, int], list[dict]] = {}
    for r in rows:
        by_file.setdefault((r["data/chunk_index"], r["data/file_index"]), []).append(r)
    report.data_files = len(list((root / "data").rglob("*.parquet"))) if (root / "data").is_dir() else 0
    for (chunk, fidx), eps in sorted(by_file.items()):
        rel = data_path.format(chunk_index=chunk, file_index=fidx)
        path = root / rel
        if not path.is_file():
            names = ", ".join(str(e["episode_index"]) for e in eps)
            report.problems.append(f"data file {rel} (episodes {names}) is missing")
            continue
        try:
            have = frames_per_episode(path)
        except Exception as err:
            report.problems.append(f"data file {rel} cannot be read ({type(err).__name__})")
            continue
        for e in eps:
            n = have.get(int(e["episode_index"]), 0)
            if n != e["length"]:
                report.problems.append(
                    f"episode {e['episode_index']} has {n} frames in {rel}, the metadata says {e['length']}"
                )
    for key, feat in info.get("features", {}).items():
        if feat.get("dtype") == "video" and info.get("video_path"):
            vdir = root / "videos" / key
            if not vdir.is_dir() or not any(vdir.rglob("*.mp4")):
                report.problems.append(f"the videos of {key} are missing")

    if (root / ".uaf_journal").is_dir():
        report.problems.append(
            "an episode save was interrupted (.uaf_journal is present); uaf record --resume rolls it back"
        )
    log = root / "meta" / "uaf_episodes.jsonl"
    if log.is_file():
        n_log = sum(1 for line in log.read_text().splitlines() if line.strip())
        if n_log != report.episodes:
            report.problems.append(
                f"meta/uaf_episodes.jsonl has {n_log} records for {report.episodes} episodes "
                "(uaf record --resume repairs it)"
            )
    return report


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


def add_cli(subparsers) -> None:
    """Register ``uaf check``."""
    p = subparsers.add_parser(
        "check",
        help="check that a master dataset is complete and consistent",
        description="Check that a LeRobotDataset's info.json, episodes metadata, data files and episode log "
        "agree. Exit code 0: consistent; 1: problems found (listed).",
    )
    p.add_argument("dataset", type=Path, help="dataset folder")
    p.set_defaults(func=_cli_check)


def _cli_check(args: argparse.Namespace) -> int:
    report = check_dataset(args.dataset)
    print(report.format(), file=sys.stdout if report.ok else sys.stderr)
    return 0 if report.ok else 1
