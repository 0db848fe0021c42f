"""Recording in parallel shards: ``uaf record --workers N``.

Each worker process records a **shard**: a fixed, contiguous range of takes
into its own LeRobotDataset under ``<root>/.shards/<k>/``, with the sequential
recorder's own crash safety (the episode journal, ``--resume``). When every
shard is done, lerobot's :func:`lerobot.datasets.aggregate.aggregate_datasets`
merges them, in take order, into ``<root>``, and the uaf metadata files follow
with their episode indices renumbered.

**Which takes a shard records.** The sequential recorder records takes
``0, 1, 2, ...``, skips the failed ones and stops at the ``N``-th success; it
never decides a take beyond the one that gives it its ``N``-th episode. The
sharded recorder decides the same takes, in **rounds**:

1. With ``S`` episodes saved so far and takes ``0 .. T-1`` decided, the next
   round assigns the ``N - S`` takes ``T .. T + N - S - 1``, split into up to
   ``N`` contiguous ranges, one shard (and worker) each. A shard records every
   take of its range, skipping the failed ones.
2. Each take gives at most one episode, so a sequential recording would need
   every one of these takes too: no shard records a take the sequential
   recorder would not. After the round, ``S`` grows by the round's successes;
   if it is still short of ``N``, another round assigns the next ``N - S``
   takes (with few failures the later rounds are short: a take or two).
3. The recorder gives up, as the sequential one does, once
   :data:`~uaf_mini.recording.takes.MAX_TAKES_PER_EPISODE` takes per
   episode are used.

So the shards together hold exactly the sequential recording's episodes and
skipped takes, and concatenated in shard order (which is take order) they
give the same episodes in the same order: the same frames, the same
per-episode metadata (its ``episode_index`` and each skip's
``before_episode`` renumbered). lerobot's statistics of the merged dataset
are aggregated per shard instead of per episode, so ``stats.json`` may differ
from the sequential one in its last digits.

**Crash safety.** ``<root>/.shards/plan.json`` lists the rounds' take ranges;
it is written before any shard starts. A kill of one worker loses at most the
episode that worker had in progress; the others finish their shards, and the
run ends with one line naming the shard that stopped. ``uaf record --resume``
resumes each unfinished shard (rolling back its interrupted save), then
plans the remaining rounds and merges. The merge is written into
``<root>/.shards/merged/`` and marked done before its folders are moved into
``<root>``; a resume after a kill during the move finishes the move. Once the
merge is in place, ``.shards`` is removed: ``<root>`` is then an ordinary
master dataset, and a later ``--resume --episodes M`` continues it with the
sequential recorder.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import multiprocessing
import os
import shutil
import signal
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

from uaf_mini.dataset.metadata import (
    EPISODE_META_FILE,
    RECORDING_FILE,
    SKIPPED_FILE,
    load_skipped_takes,
    read_episode_meta,
)
from uaf_mini.recording import takes
from uaf_mini.recording.journal import JOURNAL
from uaf_mini.recording.takes import SHARDS_DIR, RecordingSettings

log = logging.getLogger(__name__)

PLAN = "plan.json"
MERGED = "merged"
_MERGED_DONE = "merged.done"
_STAGING = SHARDS_DIR + ".tmp"
_GONE = SHARDS_DIR + ".done"
#: The plan's settings that a resume must match (the shards check the rest, such as the fingerprint).
_PLANNED = ("task", "scale", "seed", "image_size", "fps", "use_videos", "repo_id", "env_options")
_PLANNED += ("keep_failed", "dart_noise", "carry_clearance")
#: Planned settings added later, with the value a plan written before them means.
_PLANNED_LATER = {"dart_noise": 0.0, "carry_clearance": None}
_POLL_S = 0.5


class ShardFailedError(ChildProcessError):
    """A worker process stopped before its shard was recorded (killed, or an error in it)."""


def is_sharded(root: Path, resume: bool, workers: int | None) -> bool:
    """Whether this recording goes through the shards: a new one with several workers, or a sharded resume."""
    if resume:
        return (root / SHARDS_DIR / PLAN).is_file()
    return workers is not None and int(workers) > 1


def remove_leftovers(root: Path) -> None:
    """Remove what a kill can leave of this module's folders when nothing depends on it any more."""
    shutil.rmtree(root / _STAGING, ignore_errors=True)  # a plan that was never put in place
    shutil.rmtree(root / _GONE, ignore_errors=True)  # shards already merged, not yet all deleted


def record_sharded(
    s: RecordingSettings, resume: bool, workers: int | None, episodes_given: bool, worker: Callable
) -> None:
    """Record ``s`` in shards on ``workers`` processes, or resume a sharded recording; merge the shards.

    Args:
        s: The recording's settings (for a new recording, ``s.root`` is checked to be new or empty).
        resume: Continue the sharded recording in ``s.root``.
        workers: Worker processes (default on resume: the plan's).
        episodes_given: Whether ``s.n_episodes`` was asked for (on resume the plan's count is the default).
        worker: What a worker process runs: a module-level function of a shard's settings (as a
            dict), that records the shard, resuming what its folder holds, and exits 0 once it is done.
    """
    if resume:
        plan = _load_plan(s.root)
        s = _check_plan(plan, s, episodes_given)
        workers = int(workers or plan["workers"])
    else:
        plan = _new_plan(s, int(workers))
    if not (s.root / SHARDS_DIR / _MERGED_DONE).is_file():
        _record_rounds(s, plan, workers, worker)
        _merge(s, plan, workers)
    _finish_merge(s.root)


# ------------------------------------------------------------------ the plan
def _plan_settings(s: RecordingSettings) -> dict:
    d = asdict(s)
    return json.loads(json.dumps({k: d[k] for k in _PLANNED}, default=list))


def _new_plan(s: RecordingSettings, workers: int) -> dict:
    """Write the plan of a new sharded recording (its folder built aside, then renamed into place)."""
    plan = {"settings": _plan_settings(s), "episodes": s.n_episodes, "workers": workers, "shards": []}
    stage = s.root / _STAGING
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir(parents=True)
    (stage / PLAN).write_text(json.dumps(plan, indent=2))
    os.replace(stage, s.root / SHARDS_DIR)
    return plan


def _load_plan(root: Path) -> dict:
    from uaf_mini.utils.files import read_json

    return read_json(root / SHARDS_DIR / PLAN, "remove the folder and record the dataset again")


def _save_plan(root: Path, plan: dict) -> None:
    path = root / SHARDS_DIR / PLAN
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(plan, indent=2))
    os.replace(tmp, path)


def _check_plan(plan: dict, s: RecordingSettings, episodes_given: bool) -> RecordingSettings:
    """The settings to resume with: the request, checked against the plan; the plan's episodes by default."""
    want = _plan_settings(s)
    for key in _PLANNED:
        had = plan["settings"].get(key, _PLANNED_LATER.get(key))
        if had != want[key]:
            raise ValueError(
                f"cannot resume: the sharded recording in {s.root} was started with "
                f"{key}={had}, not {want[key]}. "
                "Use the same settings or another --root."
            )
    planned = int(plan["episodes"])
    if not episodes_given:
        return replace(s, n_episodes=planned)
    if s.n_episodes < planned:
        raise ValueError(
            f"the sharded recording in {s.root} was started for {planned} episodes; --episodes "
            f"{s.n_episodes} is fewer. Pass --episodes {planned} or more (nothing was changed)."
        )
    if s.n_episodes > planned:
        plan["episodes"] = s.n_episodes
        _save_plan(s.root, plan)
    return s


def _split(first: int, count: int, parts: int) -> list[list[int]]:
    """``count`` takes from ``first`` as up to ``parts`` contiguous ranges ``[start, stop)``, in order."""
    parts = max(1, min(parts, count))
    sizes = [count // parts + (1 if i < count % parts else 0) for i in range(parts)]
    out, start = [], first
    for n in sizes:
        out.append([start, start + n])
        start += n
    return out


# ------------------------------------------------------------------ the rounds
def _shard_root(root: Path, k: int) -> Path:
    return root / SHARDS_DIR / f"{k:03d}"


def _shard_episodes(shard: Path) -> int:
    """Episodes listed in a shard's log (while it records: those saved so far)."""
    path = shard / EPISODE_META_FILE
    try:
        return sum(1 for line in path.read_text().splitlines() if line.strip())
    except OSError:
        return 0


def _shard_done(s: RecordingSettings, shard: Path, start: int, stop: int) -> bool:
    """Every take of the shard is decided and its dataset is consistent (no save left half done)."""
    if not takes.is_dataset(shard) or (shard / JOURNAL).exists():
        return False
    episodes = read_episode_meta(shard)
    if takes.saved_episodes(shard) != len(episodes):
        return False
    return takes.next_take(shard, s.seed, episodes, start) >= stop


def _record_rounds(s: RecordingSettings, plan: dict, workers: int, worker: Callable) -> None:
    """Finish the planned shards, then plan and record rounds until ``s.n_episodes`` episodes are saved."""
    limit = takes.MAX_TAKES_PER_EPISODE * s.n_episodes
    while True:
        ranges = plan["shards"]
        todo = [k for k, (a, b) in enumerate(ranges) if not _shard_done(s, _shard_root(s.root, k), a, b)]
        if todo:
            _run_shards(s, plan, todo, workers, worker)
        saved = sum(_shard_episodes(_shard_root(s.root, k)) for k in range(len(ranges)))
        if saved >= s.n_episodes:
            return
        next_take = ranges[-1][1] if ranges else 0
        if next_take >= limit:
            skipped = sum(len(load_skipped_takes(_shard_root(s.root, k))) for k in range(len(ranges)))
            raise RuntimeError(
                f"the operator failed {skipped} takes (listed in the shards under {s.root / SHARDS_DIR}) and "
                f"only {saved} of {s.n_episodes} episodes succeeded within {limit} takes; check the scene "
                "settings, or record with --keep-failed"
            )
        plan["shards"] = ranges + _split(next_take, min(s.n_episodes - saved, limit - next_take), workers)
        _save_plan(s.root, plan)


def _shard_settings(s: RecordingSettings, root: Path, start: int, stop: int) -> RecordingSettings:
    return replace(s, root=root, n_episodes=stop - start, first_take=start, stop_take=stop, progress=False)


def _run_shards(s: RecordingSettings, plan: dict, todo: list[int], workers: int, worker: Callable) -> None:
    """Record the shards ``todo`` on up to ``workers`` processes at a time, with one progress bar.

    A worker that stops early does not stop the others; once all have ended,
    :class:`ShardFailedError` names every shard that stopped (one line each).
    """
    from tqdm import tqdm

    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no forked simulator or threads
    shards = {k: _shard_root(s.root, k) for k in range(len(plan["shards"]))}
    count = lambda: sum(_shard_episodes(p) for p in shards.values())  # noqa: E731
    bar = tqdm(total=s.n_episodes, initial=count(), desc=f"record {s.task} ({workers} workers)",
               unit="ep", disable=not s.progress)  # fmt: skip
    pending, running, failed = list(todo), {}, []
    try:
        while pending or running:
            while pending and len(running) < workers:
                k = pending.pop(0)
                a, b = plan["shards"][k]
                proc = ctx.Process(target=worker, args=(asdict(_shard_settings(s, shards[k], a, b)),))
                proc.start()
                (s.root / SHARDS_DIR / f"{k:03d}.pid").write_text(str(proc.pid))
                running[k] = proc
            time.sleep(_POLL_S)
            for k, proc in list(running.items()):
                if proc.exitcode is None:
                    continue
                del running[k]
                (s.root / SHARDS_DIR / f"{k:03d}.pid").unlink(missing_ok=True)
                if proc.exitcode != 0:
                    failed.append(_failure_line(s.root, k, plan["shards"][k], proc.exitcode))
            if count() != bar.n:
                bar.n = count()
                bar.refresh()
    except BaseException:
        _stop_workers(running)
        for k in running:
            (s.root / SHARDS_DIR / f"{k:03d}.pid").unlink(missing_ok=True)
        raise
    finally:
        bar.close()
    if failed:
        raise ShardFailedError(
            "; ".join(failed) + "; the other shards' episodes are kept: run the same command with --resume"
        )


def error_file(shard: Path) -> Path:
    """Where a worker writes the one-line error that stopped the shard in folder ``shard``."""
    return shard.with_suffix(".error")


def _failure_line(root: Path, k: int, takes: list[int], exitcode: int) -> str:
    """What stopped shard ``k``: the signal that killed it, or the error it reported."""
    err = error_file(_shard_root(root, k))
    if exitcode < 0:
        why = f"killed by {signal.Signals(-exitcode).name}"
    elif err.is_file() and err.read_text().strip():
        why = err.read_text().strip().splitlines()[0]
    else:
        why = f"exit status {exitcode}"
    err.unlink(missing_ok=True)
    which = f"take {takes[0]}" if takes[1] - takes[0] == 1 else f"takes {takes[0]}-{takes[1] - 1}"
    return f"shard {k} ({which}) stopped: {why}"


def _stop_workers(running: dict) -> None:
    """After Ctrl-C or an error here: let every worker drop its episode in progress and close its files.

    A Ctrl-C at the terminal reaches the workers too; those still running after a few
    seconds get one SIGINT of their own, and are killed only if they do not end within a minute.
    """
    deadline = time.time() + 5
    for proc in running.values():
        proc.join(max(0.0, deadline - time.time()))
    for proc in running.values():
        if proc.exitcode is None:
            with contextlib.suppress(OSError):
                os.kill(proc.pid, signal.SIGINT)
    for proc in running.values():
        proc.join(60)
        if proc.exitcode is None:
            proc.kill()
            proc.join()


# ------------------------------------------------------------------ the merge
def _merge(s: RecordingSettings, plan: dict, workers: int) -> None:
    """Merge the shards into ``.shards/merged`` with lerobot's aggregate_datasets, the uaf files beside it."""
    from lerobot.datasets.aggregate import aggregate_datasets

    staging = s.root / SHARDS_DIR / MERGED
    shutil.rmtree(staging, ignore_errors=True)
    roots = [_shard_root(s.root, k) for k in range(len(plan["shards"]))]
    full = [r for r in roots if _shard_episodes(r)]
    with contextlib.redirect_stderr(io.StringIO()):  # lerobot's per-step bars
        # one data file per source file, as a sequential recording writes them (one per episode):
        # packing them into larger files rewrites the growing file at every append, which took over
        # an hour for 242 course episodes of six cameras
        aggregate_datasets(
            [s.repo_id] * len(full), s.repo_id, roots=full, aggr_root=staging, concatenate_data=False
        )
    episodes, skipped = _renumbered(roots)
    _write_lines(staging / EPISODE_META_FILE, episodes)
    if skipped:
        _write_lines(staging / SKIPPED_FILE, skipped)
    info = json.loads((roots[0] / RECORDING_FILE).read_text())
    info.pop("last_run_wall_time_s", None)
    info.update(command=s.command, workers=workers)
    (staging / RECORDING_FILE).write_text(json.dumps(info, indent=2))
    (s.root / SHARDS_DIR / _MERGED_DONE).write_text("")


def _renumbered(roots: list[Path]) -> tuple[list[dict], list[dict]]:
    """The shards' episode logs and skipped takes, in shard order, with the merged episode indices."""
    episodes, skipped = [], []
    for root in roots:
        offset = len(episodes)
        for rec in load_skipped_takes(root):
            skipped.append({**rec, "before_episode": int(rec["before_episode"]) + offset})
        for rec in read_episode_meta(root):
            episodes.append({**rec, "episode_index": len(episodes)})
    return episodes, skipped


def _write_lines(path: Path, records: list[dict]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in records))


def _finish_merge(root: Path) -> None:
    """Move the merged dataset's folders into ``root`` (each rename is atomic), then drop the shards."""
    staging = root / SHARDS_DIR / MERGED
    for entry in sorted(staging.iterdir()):
        os.replace(entry, root / entry.name)
    os.replace(root / SHARDS_DIR, root / _GONE)
    shutil.rmtree(root / _GONE)
