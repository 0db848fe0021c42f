"""Crash-safe episode saves: a journal per episode, and a cut-back repair.

lerobot's writer is not atomic: saving one episode writes a data parquet file
and an episodes-metadata file and rewrites ``info.json`` and ``stats.json``,
one after the other. A kill in between leaves files that disagree, or a
half-written one (lerobot issue #3522). The recorder therefore keeps a
**journal** (:class:`EpisodeJournal`) for each episode:

1. Before an episode starts, it lists every file of the dataset and copies
   the files lerobot rewrites in place (``info.json``, ``stats.json``,
   ``tasks.parquet`` and the project's episode log) into
   ``<root>/.uaf_journal``. The folder is built under a temporary name and
   renamed into place, so it either exists complete or not at all.
2. The episode is recorded and saved.
3. The journal folder is removed. This is the commit.

A kill at any instant between 1 and 3 leaves the journal behind.
:func:`recover`, run by ``uaf record --resume`` first, rolls the dataset back
to the state in the journal: files that did not exist are deleted and the
copies are put back. That state is exactly the dataset after the previous
episode, so the resumed recording gives the same bytes as an uninterrupted
one.

A dataset damaged in another way (a file deleted by hand, a disk that
filled up) has no journal. :func:`cut_back` then cuts it back to its longest
consistent prefix of episodes and says what it cut.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from pathlib import Path

log = logging.getLogger(__name__)

JOURNAL = ".uaf_journal"
_STAGING = ".uaf_journal.tmp"
_DONE = ".uaf_journal.done"
_RECORD = "journal.json"
#: Files that lerobot (or the recorder) rewrites in place during an episode save.
REWRITTEN = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet", "meta/uaf_episodes.jsonl")
_OURS = (JOURNAL, _STAGING, _DONE)


def _files(root: Path) -> list[str]:
    """Every file under ``root`` (relative paths), the journal folders excluded."""
    out = []
    for p in root.rglob("*"):
        rel = p.relative_to(root)
        if rel.parts[0] in _OURS or not p.is_file():
            continue
        out.append(rel.as_posix())
    return sorted(out)


class EpisodeJournal:
    """The journal of one dataset folder (see the module docstring)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def begin(self, episode: int) -> None:
        """Record the dataset's state before ``episode`` is recorded and saved."""
        stage = self.root / _STAGING
        shutil.rmtree(stage, ignore_errors=True)
        (stage / "files").mkdir(parents=True)
        kept = []
        for rel in REWRITTEN:
            src = self.root / rel
            if src.is_file():
                dst = stage / "files" / rel
                dst.parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, dst)
                kept.append(rel)
        record = {"episode": int(episode), "files": _files(self.root), "copied": kept}
        (stage / _RECORD).write_text(json.dumps(record))
        shutil.rmtree(self.root / JOURNAL, ignore_errors=True)  # a committed journal is never left behind
        os.replace(stage, self.root / JOURNAL)

    def commit(self) -> None:
        """The episode is saved: drop the journal (renamed away first, so the removal is atomic)."""
        path = self.root / JOURNAL
        if path.is_dir():
            os.replace(path, self.root / _DONE)
        shutil.rmtree(self.root / _DONE, ignore_errors=True)


def recover(root: str | Path) -> str | None:
    """Roll an interrupted episode save back; return what was done, or ``None`` if nothing was needed.

    Raises:
        ValueError: The journal itself is damaged (not written by this project's recorder).
    """
    root = Path(root)
    shutil.rmtree(root / _STAGING, ignore_errors=True)  # a begin() that never finished: nothing changed
    shutil.rmtree(root / _DONE, ignore_errors=True)  # a commit() that never finished: the save is complete
    journal = root / JOURNAL
    if not journal.is_dir():
        return None
    try:
        record = json.loads((journal / _RECORD).read_text())
        before = set(record["files"])
        copied = list(record["copied"])
    except (OSError, ValueError, KeyError) as err:
        raise ValueError(
            f"the recording journal {journal} is damaged ({err}); remove it and run uaf check {root}"
        ) from err
    removed = [rel for rel in _files(root) if rel not in before]
    for rel in removed:
        (root / rel).unlink()
    for rel in REWRITTEN:
        target = root / rel
        if rel in copied:
            tmp = target.with_name(target.name + ".uaf-restore")
            shutil.copy2(journal / "files" / rel, tmp)
            os.replace(tmp, target)
        elif target.is_file():  # did not exist before the save
            target.unlink()
    _remove_empty_dirs(root)
    shutil.rmtree(journal)
    what = f"rolled back the unfinished save of episode {record['episode']}"
    if removed:
        what += f" (removed {len(removed)} file(s) it had written)"
    return what


def _remove_empty_dirs(root: Path) -> None:
    for sub in sorted(root.rglob("*"), key=lambda p: len(p.parts), reverse=True):
        if sub.is_dir() and sub.relative_to(root).parts[0] not in _OURS and not any(sub.iterdir()):
            sub.rmdir()


# ------------------------------------------------------------------ repair without a journal
def consistent_prefix(root: str | Path) -> tuple[int, list[dict]]:
    """The number of leading episodes whose metadata row and data frames agree, and their rows.

    Reads the episodes metadata that can be read and the data files' episode
    columns (no images are decoded).
    """
    import pyarrow.parquet as pq

    from uaf_mini.dataset.integrity import frames_per_episode

    root = Path(root)
    rows: dict[int, dict] = {}
    for f in sorted((root / "meta" / "episodes").rglob("*.parquet")):
        try:
            for r in pq.read_table(f).to_pylist():
                rows[int(r["episode_index"])] = {**r, "_meta_file": f.relative_to(root).as_posix()}
        except Exception:  # an unreadable file holds no usable row
            continue
    info_path = root / "meta" / "info.json"
    try:
        data_path = json.loads(info_path.read_text()).get("data_path")
    except (OSError, ValueError):
        data_path = None
    data_path = data_path or "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    counts: dict[str, dict[int, int]] = {}
    n = 0
    while n in rows:
        r = rows[n]
        rel = data_path.format(chunk_index=r["data/chunk_index"], file_index=r["data/file_index"])
        if rel not in counts:
            try:
                counts[rel] = frames_per_episode(root / rel)
            except Exception:
                counts[rel] = {}
        if counts[rel].get(n, 0) != r["length"]:
            break
        r["_data_file"] = rel
        n += 1
    return n, [rows[k] for k in range(n)]


def cut_back(root: str | Path, log_file: str = "meta/uaf_episodes.jsonl") -> str | None:
    """Cut an inconsistent dataset back to its longest consistent prefix of episodes.

    Files that hold only later episodes are deleted; ``info.json`` and
    ``stats.json`` are rewritten for the episodes that stay (statistics
    aggregated in episode order, as lerobot does while recording); the
    episode log is cut to the same length. Nothing is done for a consistent
    dataset.

    Returns:
        What was cut, or ``None`` if the dataset was consistent.

    Raises:
        ValueError: The dataset cannot be repaired this way (``info.json`` is
            unreadable, or a file mixes kept and cut episodes); the message says
            what to do.
    """
    from uaf_mini.dataset.integrity import check_dataset

    root = Path(root)
    report = check_dataset(root)
    if report.ok:
        return None
    info_path = root / "meta" / "info.json"
    try:
        info = json.loads(info_path.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(
            f"cannot repair {root}: meta/info.json is unreadable ({err}). The dataset's layout is lost; "
            "record it again into a new --root"
        ) from err
    n, rows = consistent_prefix(root)
    if n == 0:
        raise ValueError(
            f"cannot repair {root}: not even its first episode is complete ({report.problems[0]}); "
            "record it again into a new --root"
        )
    keep_data = {r["_data_file"] for r in rows}
    keep_meta = {r["_meta_file"] for r in rows}
    removed = []
    for sub, keep in (("data", keep_data), ("meta/episodes", keep_meta)):
        for p in sorted((root / sub).rglob("*.parquet")):
            rel = p.relative_to(root).as_posix()
            if rel in keep:
                continue
            removed.append(rel)
    for rel in keep_data | keep_meta:
        _check_only_kept(root / rel, n)
    for rel in removed:
        (root / rel).unlink()
    shutil.rmtree(root / "images", ignore_errors=True)  # temporary frames of an unfinished episode

    info["total_episodes"] = n
    info["total_frames"] = int(sum(r["length"] for r in rows))
    info["splits"] = {"train": f"0:{n}"}
    _write_json(info_path, info)
    _write_json(root / "meta" / "stats.json", _aggregate_episode_stats(rows))
    log_path = root / log_file
    if log_path.is_file():
        lines = [line for line in log_path.read_text().splitlines() if line.strip()][:n]
        tmp = log_path.with_suffix(".tmp")
        tmp.write_text("".join(line + "\n" for line in lines))
        os.replace(tmp, log_path)
    _remove_empty_dirs(root)
    return (
        f"cut the dataset back to its {n} consistent episode(s) ({report.problems[0]}); "
        f"removed {len(removed)} file(s): {', '.join(removed) if removed else 'none'}"
    )


def _check_only_kept(path: Path, n: int) -> None:
    import pyarrow.parquet as pq

    idx = pq.read_table(path, columns=["episode_index"])["episode_index"].to_pylist()
    if any(int(i) >= n for i in idx):
        raise ValueError(
            f"cannot cut back: {path} holds episodes both before and after the last consistent one; "
            "record the dataset again into a new --root"
        )


def _aggregate_episode_stats(rows: list[dict]) -> dict:
    """``stats.json`` for these episodes, aggregated one episode at a time as lerobot's recorder does."""
    import numpy as np
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.io_utils import cast_stats_to_numpy
    from lerobot.datasets.utils import serialize_dict
    from lerobot.utils.utils import unflatten_dict

    stats = None
    for r in rows:
        flat = {k[len("stats/") :]: np.asarray(v) for k, v in r.items() if k.startswith("stats/")}
        ep = cast_stats_to_numpy(unflatten_dict(flat))
        stats = ep if stats is None else aggregate_stats([cast_stats_to_numpy(serialize_dict(stats)), ep])
    return serialize_dict(stats)


def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=4, ensure_ascii=False))
    os.replace(tmp, path)
