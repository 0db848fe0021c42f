"""The one reader of a master dataset's uaf metadata, beside lerobot's own files.

* ``meta/uaf_episodes.jsonl``: one line per episode (seed, object positions,
  colour sequence, expert success and subtask scores);
* ``meta/uaf_recording.json``: the recording's task, scale, sizes, options and
  simulator fingerprint;
* ``meta/uaf_skipped_takes.jsonl``: the failed takes the recorder skipped.

It imports neither the simulator nor the recorder, so that learning and
evaluation read datasets through it alone.
"""

from __future__ import annotations

from pathlib import Path

from uaf_mini.utils.files import read_json, read_jsonl

EPISODE_META_FILE = "meta/uaf_episodes.jsonl"
SKIPPED_FILE = "meta/uaf_skipped_takes.jsonl"
RECORDING_FILE = "meta/uaf_recording.json"
TASK_STRINGS = {
    "sort_cans": "Sort the cans by colour: red cans into the red box, green cans into the green box.",
    "cube_in_box": "Pick up the small cube and put it into the box.",
}


def episode_seed(seed: int, take: int) -> int:
    """The trial seed of take ``take`` of a dataset recorded with ``seed``.

    Without skipped takes, episode ``k`` is take ``k``; the episode metadata
    lists each episode's seed.
    """
    return int(seed) * 100003 + int(take)


def load_skipped_takes(root: str | Path) -> list[dict]:
    """The failed takes a recording skipped, one dict each (take, seed, reason, scores); ``[]`` if none."""
    out, seen = [], set()
    # a line cut by a crash is skipped: that take runs again on resume
    for rec in read_jsonl(Path(root) / SKIPPED_FILE, damaged="skip"):
        if rec.get("take") not in seen:
            seen.add(rec.get("take"))
            out.append(rec)
    return out


def read_episode_meta(root: Path) -> list[dict]:
    """The lines of ``meta/uaf_episodes.jsonl`` (``[]`` if absent); a damaged file is one line naming it."""
    return read_jsonl(Path(root) / EPISODE_META_FILE, "restore it, or record the dataset again")


def recording_info(root: str | Path) -> dict:
    """``meta/uaf_recording.json`` of a dataset (task, scale, sizes...); ``{}`` if absent.

    Raises:
        uaf_mini.utils.files.DamagedFileError: The file exists but cannot be read (one line naming it).
    """
    path = Path(root) / RECORDING_FILE
    return read_json(path, "restore it, or record the dataset again") if path.is_file() else {}


def load_episode_metadata(root: str | Path) -> list[dict]:
    """Per-episode metadata of a recorded dataset (one dict per episode)."""
    return read_episode_meta(Path(root))
