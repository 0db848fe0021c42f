"""Recording a master dataset: ``uaf record``.

The emulated operator performs each episode in the simulated workcell while
every sensor is recorded into a LeRobotDataset v3.0 through lerobot's own API
(``create`` / ``add_frame`` / ``save_episode`` / ``finalize``).

Safety: after every saved episode the dataset is finalised and reopened with
``LeRobotDataset.resume``, so a crash or Ctrl-C loses at most the episode in
progress; ``--resume`` continues where a run stopped. Per-episode metadata
(seed, object positions, colour sequence, expert success and subtask scores)
is stored beside lerobot's files in ``meta/uaf_episodes.jsonl``.

Failed takes: as a person discards a failed take, a demonstration in which
the operator does not complete the task (expert success below 1) is not
written into the dataset. The recorder goes on with the next take and lists
every skipped take, with its seed and the reason, in
``meta/uaf_skipped_takes.jsonl`` (``--keep-failed`` keeps them instead).

Determinism: take ``t`` of a dataset recorded with seed ``S`` uses trial seed
``S * 100003 + t`` for the layout, the sensors and the operator; without
skipped takes, episode ``k`` is take ``k``. The same seed gives the same
dataset, and a resumed run the same episodes as an uninterrupted one.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from uaf_mini import layout
from uaf_mini.dataset.metadata import (
    EPISODE_META_FILE,
    RECORDING_FILE,
    SKIPPED_FILE,
    TASK_STRINGS,
    episode_seed,
    load_episode_metadata,
    load_skipped_takes,
    read_episode_meta,
    recording_info,
)
from uaf_mini.recording import shards
from uaf_mini.recording.journal import EpisodeJournal, cut_back, recover
from uaf_mini.recording.takes import (
    MAX_TAKES_PER_EPISODE,  # noqa: F401 (part of this module's API)
    SHARDS_DIR,
    RecordingSettings,
    Takeover,
)
from uaf_mini.recording.takes import is_dataset as _is_dataset
from uaf_mini.recording.takes import next_take as _next_take
from uaf_mini.recording.takes import saved_episodes as _saved_episodes
from uaf_mini.scale import TASKS, check_task, get_scale
from uaf_mini.utils.files import BusyError, exclusive_lock, to_jsonable

log = logging.getLogger(__name__)

#: PNG encoding runs in lerobot's background writer threads, overlapping the
#: simulation (MuJoCo releases the GIL while it steps and renders).
IMAGE_WRITER_THREADS = 2


def take_failure(out: dict) -> str | None:
    """Why a demonstration is a failed take, or ``None`` if the operator completed the task.

    Args:
        out: What :func:`uaf_mini.teleop.operator.run_demonstration` returned.
    """
    if float(out["success"]) >= 1.0:
        return None
    missed = [
        f"object {i} {name} {score:.2f}"
        for i, o in enumerate(out["subtasks"])
        for name, score in o.items()
        if score < 1.0
    ]
    return f"expert success {float(out['success']):.2f} < 1 ({'; '.join(missed) or 'unscored'})"


def _prune_skipped(root: Path, done: int) -> None:
    """Drop logged skips that came after the last kept episode (a cut-back dataset lost those episodes)."""
    path = root / SKIPPED_FILE
    if not path.is_file():
        return
    keep = [r for r in load_skipped_takes(root) if int(r.get("before_episode", 0)) <= done]
    text = "".join(json.dumps(r) + "\n" for r in keep)
    if path.read_text() != text:
        tmp = path.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(path)


def _append_skipped(root: Path, record: dict) -> None:
    if any(r.get("take") == record["take"] for r in load_skipped_takes(root)):
        return
    with open(root / SKIPPED_FILE, "a") as fh:
        fh.write(json.dumps(to_jsonable(record)) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _append_episode_meta(root: Path, record: dict) -> None:
    path = root / EPISODE_META_FILE
    with open(path, "a") as fh:
        fh.write(json.dumps(record) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _episode_record(index: int, seed: int, task: str, out: dict) -> dict:
    return to_jsonable(
        {
            "episode_index": index,
            "seed": seed,
            "task": task,
            "steps": out["steps"],
            "expert_success": out["success"],
            "subtasks": out["subtasks"],
            "returned_home": out["returned_home"],
            "execution_time": out["execution_time"],
            "event_counts": out["event_counts"],
            **{k: v for k, v in out["metadata"].items() if k != "seed"},
            **({"takeover": out["takeover"]} if "takeover" in out else {}),
        }
    )


def _episodes_kept(root: Path) -> int | None:
    """The episodes a ``--resume`` keeps: those before an interrupted save, else ``total_episodes``."""
    from uaf_mini.recording.journal import JOURNAL

    journal = root / JOURNAL / "journal.json"
    if journal.is_file():
        try:
            return int(json.loads(journal.read_text())["episode"])
        except (OSError, ValueError, KeyError, TypeError):
            return None
    return _saved_episodes(root)


def _check_root(root: Path, resume: bool) -> None:
    if resume:
        if not _is_dataset(root):
            if root.is_dir() and any(root.iterdir()):
                raise FileNotFoundError(
                    f"--resume was given but {root} holds no dataset (no meta/info.json) and is not empty. "
                    "Choose another --root (nothing was changed)."
                )
            raise FileNotFoundError(
                f"--resume was given but {root} holds no dataset (no meta/info.json). "
                "Drop --resume to start a new recording there."
            )
        return
    if _is_dataset(root):
        raise FileExistsError(
            f"{root} already holds a dataset. Pass --resume to add the missing episodes, "
            "or choose another --root (nothing was changed)."
        )
    if (root / SHARDS_DIR).is_dir():
        raise FileExistsError(
            f"{root} holds an unfinished sharded recording ({SHARDS_DIR}). Pass --resume to finish it, "
            "or choose another --root (nothing was changed)."
        )
    if root.exists() and any(root.iterdir()):
        raise FileExistsError(
            f"{root} exists and is not empty. Choose an empty or new --root (nothing was changed)."
        )


def record_dataset(
    task: str,
    root: str | Path,
    episodes: int | None = None,
    scale: str | None = None,
    seed: int = 0,
    resume: bool = False,
    image_size: tuple[int, int] | None = None,
    fps: int | None = None,
    use_videos: bool = False,
    repo_id: str | None = None,
    progress: bool = True,
    env_options: dict | None = None,
    keep_failed: bool = False,
    command: str | None = None,
    workers: int | None = None,
    dart_noise: float = 0.0,
    carry_clearance: float | None = None,
    takeover: Takeover | None = None,
) -> Path:
    """Record (or finish recording) a master dataset.

    Args:
        task: ``sort_cans`` or ``cube_in_box``.
        root: Dataset folder; must be new or empty unless ``resume``.
        episodes: Number of episodes; default from the scale.
        scale: ``smoke``, ``course`` or ``paper``; default ``UAF_SCALE``.
        seed: Dataset seed.
        resume: Continue a dataset in ``root`` up to ``episodes``.
        image_size: ``(height, width)``; default from the scale.
        fps: Recording rate; default from the scale.
        use_videos: Store cameras as AV1 video instead of PNG images.
        repo_id: lerobot repo id stored in the dataset (default
            ``uaf_mini/<task>_master``).
        progress: Show a progress bar.
        env_options: Extra options for :func:`uaf_mini.make_env`.
        keep_failed: Write failed takes into the dataset too (by default they
            are skipped and listed in ``meta/uaf_skipped_takes.jsonl``).
        command: The command line, stored in ``meta/uaf_recording.json``.
        workers: Worker processes that record shards of the takes in parallel
            (:mod:`uaf_mini.recording.shards`); ``None`` or 1 records in this
            process. A resumed sharded recording keeps its number of workers
            unless one is given.
        dart_noise: Standard deviation (rad) of the noise injected into the executed arm
            targets (DART, :class:`uaf_mini.teleop.dart.ActionNoise`); the recorded actions
            stay the operator's own. 0: none.
        carry_clearance: Clearance (m) of a carried can above the cans standing in the boxes
            (:attr:`uaf_mini.teleop.operator.OperatorStyle.carry_clearance`); ``None``: the
            operator's default. ``sort_cans`` only.
        takeover: A DAgger round (:class:`~uaf_mini.recording.takes.Takeover`): a policy begins
            the later takes, the re-planning operator finishes them (``cube_in_box``, one worker).

    Returns:
        The dataset folder.

    Raises:
        ValueError: For an unknown task or scale, or a bad size.
        FileExistsError: If ``root`` already holds a dataset or files and
            ``resume`` is not set.
        FileNotFoundError: If ``resume`` is set and ``root`` holds no dataset.
    """
    settings = _settings(
        task, root, episodes=episodes, scale=scale, seed=seed, image_size=image_size, fps=fps,
        use_videos=use_videos, repo_id=repo_id, progress=progress, env_options=env_options,
        keep_failed=keep_failed, command=command, dart_noise=dart_noise, carry_clearance=carry_clearance,
    )  # fmt: skip
    if workers is not None and int(workers) < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    if takeover is not None:
        settings = _with_takeover(settings, takeover, workers)
    if resume and episodes is not None and _is_dataset(settings.root):
        _check_not_fewer(settings.root, settings.n_episodes)
    settings.root.parent.mkdir(parents=True, exist_ok=True)
    with writer_lock(settings.root), quiet_datasets():
        shards.remove_leftovers(settings.root)
        if shards.is_sharded(settings.root, resume, workers):
            return _record_in_shards(settings, resume, workers, episodes_given=episodes is not None)
        if resume and workers is not None and int(workers) > 1:
            log.info("uaf record --resume: %s is not a sharded recording; it goes on with one worker", root)
        return _record(settings, resume, takeover)


def _with_takeover(s: RecordingSettings, takeover: Takeover, workers: int | None) -> RecordingSettings:
    """``s`` recording the takeovers of a DAgger round (one line for what it cannot be combined with)."""
    if s.task != "cube_in_box":
        raise ValueError(f"a takeover recording (DAgger) re-plans the cube only, not {s.task}")
    if workers is not None and int(workers) > 1:
        raise ValueError("a takeover recording runs in one worker: leave out --workers")
    if s.dart_noise > 0:
        raise ValueError("a takeover recording takes no DART noise: leave out --dart-noise")
    k = takeover.from_episode
    if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k < s.n_episodes:
        raise ValueError(f"the takeovers must start at an episode in [0, {s.n_episodes}), got {k!r}")
    return replace(s, takeover={"from_episode": k, **to_jsonable(takeover.identity)})


def _settings(
    task: str, root: str | Path, *, episodes: int | None, scale: str | None, seed: int,
    image_size: tuple[int, int] | None, fps: int | None, use_videos: bool, repo_id: str | None,
    progress: bool, env_options: dict | None, keep_failed: bool, command: str | None,
    dart_noise: float = 0.0, carry_clearance: float | None = None,
) -> RecordingSettings:  # fmt: skip
    """Check the arguments of :func:`record_dataset` (one line for a bad one) and resolve the defaults.

    The arguments are those of :func:`record_dataset`, by keyword.
    """
    from uaf_mini.utils.arguments import check_folder_arg

    check_task(task)
    sc = get_scale(scale)
    root = Path(root)
    check_folder_arg(root, "--root", "the dataset")
    n_episodes = int(episodes if episodes is not None else sc.episodes[task])
    if n_episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {n_episodes}")
    if int(seed) < 0:
        raise ValueError(f"--seed must be 0 or more, got {seed}")
    try:
        dart_noise = float(dart_noise)
    except (TypeError, ValueError):
        raise ValueError(f"--dart-noise must be a number of radians, got {dart_noise!r}") from None
    if not (np.isfinite(dart_noise) and dart_noise >= 0):
        raise ValueError(f"--dart-noise must be a finite number of radians >= 0, got {dart_noise}")
    carry_clearance = _check_clearance(task, carry_clearance)
    return RecordingSettings(
        task=task,
        root=root,
        n_episodes=n_episodes,
        scale=sc.name,
        seed=int(seed),
        image_size=image_size if image_size is not None else sc.image_size,
        fps=fps if fps is not None else sc.fps,
        use_videos=bool(use_videos),
        repo_id=repo_id or f"uaf_mini/{task}_master",
        progress=bool(progress),
        env_options=dict(env_options or {}),
        keep_failed=bool(keep_failed),
        command=command,
        dart_noise=dart_noise,
        carry_clearance=carry_clearance,
    )


def _check_clearance(task: str, carry_clearance) -> float | None:
    """``--carry-clearance`` as a number of metres in (0, 0.2], or ``None`` (one line for a bad one)."""
    if carry_clearance is None:
        return None
    if task != "sort_cans":
        raise ValueError("--carry-clearance applies to sort_cans only (the cube is not carried over a rim)")
    try:
        m = float(carry_clearance)
    except (TypeError, ValueError):
        raise ValueError(f"--carry-clearance must be a number of metres, got {carry_clearance!r}") from None
    if not (np.isfinite(m) and 0 < m <= 0.2):
        raise ValueError(
            f"--carry-clearance must be in metres, above 0 and at most 0.2, got {carry_clearance}"
        )
    return m


def _check_not_fewer(root: Path, n_episodes: int) -> None:
    saved = _episodes_kept(root)
    if saved is not None and saved > n_episodes:
        raise ValueError(
            f"{root} already holds {saved} episodes; --episodes {n_episodes} is fewer. Pass --episodes "
            f"{saved} or more to add episodes, or choose another --root (nothing was changed)."
        )


def make_recording_env(s: RecordingSettings, **options):
    """The environment a recording with settings ``s`` runs in (a bad size fails here, before any file)."""
    from uaf_mini.env import make_env

    return make_env(s.task, image_size=s.image_size, fps=s.fps, scale=s.scale, **{**s.env_options, **options})


def recording_identity(s: RecordingSettings, env) -> dict:
    """What a resume must match; also written (with the scale, repo id and version) into RECORDING_FILE."""
    return {
        "task": s.task,
        "seed": s.seed,
        "image_size": list(env.image_size),
        "fps": env.fps,
        "n_cans": env.n_cans,
        "use_videos": s.use_videos,
        "env_options": to_jsonable(s.env_options),
        "cube_region": to_jsonable(env.cube_region) if s.task == "cube_in_box" else None,
        "keep_failed": s.keep_failed,
        "dart_noise": s.dart_noise,
        "sim_fingerprint": _fingerprint(s.scale),
        # written only when set, so that a default recording's files stay as they were
        **({} if s.carry_clearance is None else {"carry_clearance": s.carry_clearance}),
        **({} if s.takeover is None else {"takeover": s.takeover}),
    }


#: Identity keys written only when set, with the value their absence means.
_ABSENT_MEANS = {"carry_clearance": None, "takeover": None}


def _record(s: RecordingSettings, resume: bool, takeover: Takeover | None = None) -> Path:
    """Record into ``s.root``: check it, open (or repair and reopen) the dataset, record the takes."""
    _check_root(s.root, resume)
    # Build the environment first: a bad image size fails before any file is written.
    env = make_recording_env(s)
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    identity = recording_identity(s, env)
    if resume:
        resume = _repair_for_resume(s.root, identity)
    if resume:
        ds = open_master_dataset(s.root, s.repo_id, create=False)
        done = int(ds.meta.total_episodes)
        _align_episode_meta(s, done, env, takeover)
        _prune_skipped(s.root, done)
    else:
        ds = _create_dataset(s, env, identity)
        done = 0
    t0 = time.time()
    _record_takes(s, env, ds, done, takeover)
    _write_recording_time(s.root, time.time() - t0)
    return s.root


def _record_in_shards(s: RecordingSettings, resume: bool, workers: int | None, episodes_given: bool) -> Path:
    """Record (or resume) ``s`` in shards (:mod:`.shards`) on worker processes running :func:`_shard_main`."""
    t0 = time.time()
    if not resume:
        _check_root(s.root, resume=False)
        make_recording_env(s, render_cameras=False).close()  # a bad size fails before any file
    shards.record_sharded(s, resume, workers, episodes_given, worker=_shard_main)
    _write_recording_time(s.root, time.time() - t0)
    return s.root


def _shard_main(fields: dict) -> None:
    """A worker process: record one shard with the sequential recorder (resuming what it holds)."""
    fields = {**fields, "root": Path(fields["root"]), "image_size": tuple(fields["image_size"])}
    s = RecordingSettings(**fields)
    err = shards.error_file(s.root)
    err.unlink(missing_ok=True)
    try:
        if not _is_dataset(s.root):
            shutil.rmtree(s.root, ignore_errors=True)  # a dataset lerobot never finished creating
        with writer_lock(s.root), quiet_datasets():
            _record(s, resume=_is_dataset(s.root))
    except KeyboardInterrupt:
        sys.exit(130)
    except BaseException as e:
        err.write_text(f"{type(e).__name__}: {' '.join(str(e).split())}\n")
        sys.exit(1)


def _repair_for_resume(root: Path, identity: dict) -> bool:
    """Check that a resume records what the dataset holds, then make the folder consistent.

    Rolls back an interrupted episode save (the journal), else cuts a damaged
    dataset back to its consistent episodes; both say what they did.

    Returns:
        Whether there is a dataset to continue (``False``: it was rolled back to no episode).
    """
    info = recording_info(root)
    for key, want in {**_ABSENT_MEANS, **identity}.items():
        have = info.get(key, _ABSENT_MEANS[key]) if key in _ABSENT_MEANS else info.get(key, want)
        if have != want:
            raise ValueError(
                f"cannot resume: the dataset in {root} was recorded with {key}={have}, "
                f"not {want}. Use the same settings or another --root."
            )
    what = recover(root)
    if what:
        log.warning("uaf record --resume: %s", what)
    if _saved_episodes(root) == 0:
        return False  # rolled back to a dataset without episodes: start it again
    what = cut_back(root)
    if what:
        log.warning("uaf record --resume: %s", what)
    return True


def _create_dataset(s: RecordingSettings, env, identity: dict):
    """A new, empty master dataset in ``s.root``, with its ``uaf_recording.json``."""
    root = s.root
    if _is_dataset(root):
        shutil.rmtree(root)  # this recorder's own dataset, holding no episode
    if root.exists():
        root.rmdir()  # empty (checked before); lerobot creates it itself
    root.parent.mkdir(parents=True, exist_ok=True)
    ds = open_master_dataset(
        root,
        s.repo_id,
        create=True,
        fps=env.fps,
        image_size=env.image_size,
        use_videos=s.use_videos,
        task=s.task,
    )
    (root / RECORDING_FILE).write_text(
        json.dumps(
            {
                **identity,
                "scale": s.scale,
                "repo_id": s.repo_id,
                "uaf_mini_version": _version(),
                "command": s.command,
                "machine": _machine(),
                "libraries": _libraries(),
            },
            indent=2,
        )
    )
    (root / SKIPPED_FILE).unlink(missing_ok=True)
    return ds


def _record_takes(s: RecordingSettings, env, ds, done: int, takeover: Takeover | None = None) -> None:
    """Record takes until ``s.n_episodes`` episodes are saved (or a shard's takes are done).

    A crash or Ctrl-C keeps every saved episode: the unfinished one is dropped
    and the files are closed before the error goes on.
    """
    from tqdm import tqdm

    bar = tqdm(total=s.n_episodes, initial=done, desc=f"record {s.task}", unit="ep", disable=not s.progress)
    journal = EpisodeJournal(s.root)
    policy = takeover.policy(env) if takeover is not None else None
    take = _next_take(s.root, s.seed, read_episode_meta(s.root)[:done], s.first_take)
    k = done
    try:
        while k < s.n_episodes:
            if take >= s.take_limit:
                if s.stop_take is not None:
                    break  # a shard's takes are all decided
                raise RuntimeError(
                    f"the operator failed {len(load_skipped_takes(s.root))} takes (listed in "
                    f"{s.root / SKIPPED_FILE}) and only {k} of {s.n_episodes} episodes succeeded within "
                    f"{s.take_limit} takes; check the scene settings, or record with --keep-failed"
                )
            journal.begin(k)  # from here until commit(), a kill is rolled back by the next --resume
            saved, out = _record_take(s, env, ds, journal, k, take, policy)
            if saved:
                bar.update(1)
                bar.set_postfix(success=f"{out['success']:.2f}", steps=out["steps"])
                k += 1
            else:
                bar.set_postfix(skipped=len(load_skipped_takes(s.root)), steps=out["steps"])
            take += 1
            if saved and k < s.n_episodes:
                ds = open_master_dataset(s.root, s.repo_id, create=False)
    except BaseException:
        _close_after_error(s.root, ds, bar, env)
        raise
    bar.close()
    env.close()


def demonstrate(env, seed: int, noise=None, callback=None, style=None, agent=None) -> dict:
    """One take of the operator: :func:`~uaf_mini.teleop.operator.run_demonstration`, executed with
    the DART ``noise`` (:class:`~uaf_mini.teleop.dart.ActionNoise`) when given; ``callback`` then
    receives the operator's own actions. ``style``: the operator's
    :class:`~uaf_mini.teleop.operator.OperatorStyle` (``None``: the default). ``agent``: another
    agent that performs the take instead (a DAgger round's
    :class:`~uaf_mini.teleop.takeover.TakeoverAgent`)."""
    from uaf_mini.rollout import rollout
    from uaf_mini.teleop.operator import run_demonstration

    if agent is not None:
        return rollout(env, agent, seed, callback=callback).as_dict()
    if noise is None:
        return run_demonstration(env, seed, callback=callback, style=style)
    from uaf_mini.teleop.dart import NoisyAgent
    from uaf_mini.teleop.operator import OperatorAgent

    agent = NoisyAgent(OperatorAgent(env, style=style, cameras=None), noise)
    return rollout(env, agent, seed, callback=callback).as_dict()


def _record_take(s: RecordingSettings, env, ds, journal: EpisodeJournal, k: int, take: int, policy=None):
    """Record take ``take`` as episode ``k``; save it, or skip it if the operator failed.

    From the takeovers' first episode on (``s.takeover``), ``policy`` begins the take and only the
    re-planning operator's part is recorded; a take whose trial ends before the switch is skipped.

    Returns:
        ``(saved, out)``: whether the episode was saved, and what the operator's run returned.
    """
    task_string = TASK_STRINGS[s.task]
    seed = episode_seed(s.seed, take)
    with_env_state = layout.ENV_STATE_KEY in ds.features  # a dataset recorded before it has none

    def store(obs, action, info):
        frame = {key: obs[key] for key in obs}
        if with_env_state:  # the object's true pose, at the time of the observation
            frame[layout.ENV_STATE_KEY] = env.environment_state()
        frame[layout.ACTION_KEY] = np.asarray(action, dtype=np.float32)
        frame["task"] = task_string
        ds.add_frame(frame)

    agent = _takeover_agent(s, env, k, policy)

    def keep(obs, action, info):  # of a takeover, only the operator's part is a demonstration
        if agent is None or agent.expert_acting:
            store(obs, action, info)

    out = demonstrate(env, seed, s.noise, callback=keep, style=s.style, agent=agent)  # all six cameras
    hide_map_bars()  # lerobot's loaders switch the datasets bars back on
    reason = None if s.keep_failed else take_failure(out)
    if agent is not None:
        if not agent.expert_acting:
            reason = f"the trial ended at tick {out['steps']}, before the operator was to take over"
        _note_takeover(out, agent)
    if reason is not None:  # a failed take: discarded as a person would, and listed
        ds.clear_episode_buffer()
        journal.commit()  # nothing was saved
        _append_skipped(
            s.root,
            {
                "take": take,
                "seed": seed,
                "before_episode": k,
                "reason": reason,
                "expert_success": out["success"],
                "subtasks": out["subtasks"],
                **({"takeover": out["takeover"]} if "takeover" in out else {}),
            },
        )
        log.info("uaf record: skipped take %d (seed %d): %s", take, seed, reason)
        return False, out
    ds.save_episode()
    ds.finalize()
    _remove_empty_dirs(s.root / "images")
    _append_episode_meta(s.root, _episode_record(k, seed, s.task, out))
    journal.commit()
    return True, out


def _takeover_agent(s: RecordingSettings, env, k: int, policy):
    """The :class:`~uaf_mini.teleop.takeover.TakeoverAgent` of episode ``k``, or ``None`` for an
    ordinary take."""
    if s.takeover is None or k < int(s.takeover["from_episode"]):
        return None
    from uaf_mini.teleop.takeover import TakeoverAgent

    return TakeoverAgent(env, policy, style=s.style)


def _note_takeover(out: dict, agent) -> None:
    """Make a takeover's ``out`` describe the episode recorded: its ``steps`` are the operator's
    ticks, and ``takeover`` says where the switch came (its tick, the phase, the trial's ticks)."""
    out["takeover"] = {"tick": agent.switch, "phase": agent.phase_at_switch, "trial_steps": out["steps"]}
    out["steps"] = agent.expert_ticks


def _close_after_error(root: Path, ds, bar, env) -> None:
    """Keep every saved episode after an error: drop the unfinished one, close the files.

    A failure here must not hide the error that brought us here: it is reported on stderr.
    """
    try:
        if ds.has_pending_frames():
            ds.clear_episode_buffer()
        ds.finalize()
        recover(root)  # back to the last complete episode, whatever the save had written
    except Exception as cleanup:  # reported, then the original error is raised
        print(
            f"uaf record: while closing the dataset after an error: {type(cleanup).__name__}: {cleanup}",
            file=sys.stderr,
        )
    finally:
        bar.close()
        env.close()


def open_master_dataset(
    root: Path,
    repo_id: str,
    *,
    create: bool,
    fps: int | None = None,
    image_size=None,
    use_videos: bool = False,
    task: str | None = None,
):
    """Create a master dataset in ``root``, or reopen it to add episodes.

    The one way the recorder and the recording benchmark open a dataset, with
    the same lerobot settings (one metadata row per write, PyAV, image threads).

    Args:
        root: Dataset folder (lerobot creates it; it must not exist when ``create``).
        repo_id: lerobot repo id stored in the dataset.
        create: Make a new dataset (``fps`` and ``image_size`` needed), else resume the one in ``root``.
        fps: Recording rate.
        image_size: ``(height, width)`` of the six cameras.
        use_videos: Store cameras as video instead of PNG.
        task: The task recorded (its environment state is a feature, see
            :func:`uaf_mini.layout.dataset_features`).
    """
    from lerobot.datasets import LeRobotDataset

    if not create:
        return LeRobotDataset.resume(
            repo_id, root=root, video_backend="pyav", image_writer_threads=IMAGE_WRITER_THREADS
        )
    return LeRobotDataset.create(
        repo_id,
        fps=fps,
        features=layout.dataset_features(image_size, use_videos=use_videos, task=task),
        root=root,
        robot_type=layout.ROBOT_TYPE,
        use_videos=use_videos,
        metadata_buffer_size=1,
        video_backend="pyav",
        image_writer_threads=IMAGE_WRITER_THREADS,
    )


@contextlib.contextmanager
def quiet_datasets():
    """Hide the ``datasets`` library's per-episode "Map" bars (lerobot embeds images with ``Dataset.map``).

    The recorder shows its own progress bar; the previous setting is restored afterwards.
    """
    from datasets.utils import are_progress_bars_disabled, disable_progress_bars, enable_progress_bars

    was_disabled = are_progress_bars_disabled()
    disable_progress_bars()
    try:
        yield
    finally:
        if not was_disabled:
            enable_progress_bars()


def hide_map_bars() -> None:
    # lerobot's SuppressProgressBars re-enables the bars on exit, whatever they were before.
    from datasets.utils import disable_progress_bars

    disable_progress_bars()


class DatasetBusyError(BusyError):
    """Another process is writing the same dataset folder."""


@contextlib.contextmanager
def writer_lock(root: Path):
    """Hold an advisory lock on a dataset folder for the whole recording.

    The lock is a file beside the folder (``.<name>.uaf-lock``, since lerobot
    creates the folder itself), held with :func:`uaf_mini.utils.files.exclusive_lock`;
    a second writer fails at once with :class:`DatasetBusyError`.
    """
    with exclusive_lock(
        root.parent / f".{root.name}.uaf-lock",
        f"another uaf record (pid {{pid}}) is writing {root}; wait for it to finish or choose another --root",
        DatasetBusyError,
    ):
        yield


def _remove_empty_dirs(path: Path) -> None:
    """Remove lerobot's temporary image folders once they are empty."""
    if not path.is_dir():
        return
    for sub in sorted(path.rglob("*"), reverse=True):
        if sub.is_dir() and not any(sub.iterdir()):
            sub.rmdir()
    if not any(path.iterdir()):
        path.rmdir()


def _write_recording_time(root: Path, seconds: float) -> None:
    path = root / RECORDING_FILE
    info = json.loads(path.read_text()) if path.is_file() else {}
    info["last_run_wall_time_s"] = round(seconds, 2)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(info, indent=2))
    os.replace(tmp, path)


def _align_episode_meta(s: RecordingSettings, done: int, env, takeover: Takeover | None = None) -> None:
    """Make ``uaf_episodes.jsonl`` list exactly the ``done`` saved episodes.

    A damaged dataset cut back without its log can leave the metadata short;
    the missing records are recomputed by replaying the (deterministic) takes
    that follow the last listed one without rendering, skipping failed takes
    by the same rule as the recording.
    """
    records = read_episode_meta(s.root)[:done]
    if len(records) < done:
        opts = to_jsonable(
            {k: v for k, v in s.env_options.items() if k not in ("image_size", "fps", "n_cans")}
        )
        replay = type(env)(
            s.task,
            image_size=env.image_size,
            fps=env.fps,
            n_cans=env.n_cans,
            render_cameras=takeover is not None,  # a policy that begins the takes may look
            **opts,
        )
        # after the last listed episode; the replay re-decides the failed takes between them
        take = max(int(r["seed"]) - s.seed * 100003 for r in records) + 1 if records else s.first_take
        policy = takeover.policy(replay) if takeover is not None else None
        while len(records) < done:
            seed = episode_seed(s.seed, take)
            agent = _takeover_agent(s, replay, len(records), policy)
            out = demonstrate(replay, seed, s.noise, style=s.style, agent=agent)
            take += 1
            if not s.keep_failed and take_failure(out) is not None or agent and not agent.expert_acting:
                continue
            if agent is not None:
                _note_takeover(out, agent)
            records.append(_episode_record(len(records), seed, s.task, out))
        replay.close()
    path = s.root / EPISODE_META_FILE
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r) + "\n" for r in records))
    tmp.replace(path)


def _machine() -> str:
    from uaf_mini.utils.manifest import machine

    return machine()


def _fingerprint(scale: str) -> dict | None:
    from uaf_mini.fingerprint import safe_fingerprint

    return safe_fingerprint(scale)


def _version() -> str:
    from uaf_mini.utils.manifest import code_version

    return code_version()


def _libraries() -> dict[str, str]:
    from uaf_mini.utils.manifest import library_versions

    return library_versions()


def add_cli(subparsers) -> None:
    """Register ``uaf record``."""
    from uaf_mini.utils.arguments import non_negative_int, positive_int

    p = subparsers.add_parser(
        "record",
        help="record a master dataset with the emulated VR operator",
        description="Record a master dataset (all six cameras, 110-D state, 30-D action) "
        "as a LeRobotDataset v3.0.",
    )
    p.add_argument("--task", required=True, choices=TASKS)
    p.add_argument("--root", required=True, type=Path, help="dataset folder (new or empty)")
    p.add_argument(
        "--episodes", type=positive_int, default=None, help="number of episodes (default: from --scale)"
    )
    p.add_argument("--scale", default=None, help="smoke, course or paper (default: UAF_SCALE or course)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--resume", action="store_true", help="continue an interrupted recording in --root")
    p.add_argument("--video", action="store_true", help="store cameras as AV1 video instead of PNG")
    p.add_argument("--image-size", type=positive_int, nargs=2, metavar=("H", "W"), default=None)
    p.add_argument("--fps", type=positive_int, default=None)
    p.add_argument(
        "--keep-failed",
        action="store_true",
        help="also write takes the operator failed (by default they are skipped and listed in "
        f"{SKIPPED_FILE})",
    )
    p.add_argument(
        "--pressure-noise",
        type=float,
        default=None,
        metavar="K",
        help="multiply the pressure sensors' noise by K (default 1: the sensor model of the chapter "
        "The simulated G1 and its sensors); a policy trained on the dataset is evaluated with the same",
    )
    p.add_argument(
        "--dart-noise",
        type=float,
        default=0.0,
        metavar="RAD",
        help="inject noise of this standard deviation (rad) into the executed arm targets, keeping "
        "the operator's own actions as the labels, so that the demonstrations hold recoveries "
        "(DART; default 0: none)",
    )
    p.add_argument(
        "--carry-clearance",
        type=float,
        default=None,
        metavar="M",
        help="sort_cans: the operator carries each can this far (m) above the cans standing in the "
        "boxes (default 0.04), the paper's demonstrations with clearance",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="record shards of the takes in this many processes, then merge them (default 1; "
        "on --resume of a sharded recording: as it was started)",
    )
    p.set_defaults(func=_cli_record)


def _cli_record(args: argparse.Namespace) -> int:
    from uaf_mini.utils.manifest import command_line

    env_options = None
    if args.pressure_noise is not None:
        k = float(args.pressure_noise)
        if not (np.isfinite(k) and k >= 0):
            raise ValueError(f"--pressure-noise must be a finite factor >= 0, got {args.pressure_noise}")
        env_options = {"pressure_noise": k} if k != 1.0 else None
    root = record_dataset(
        args.task,
        args.root,
        episodes=args.episodes,
        scale=args.scale,
        seed=args.seed,
        resume=args.resume,
        image_size=tuple(args.image_size) if args.image_size else None,
        fps=args.fps,
        use_videos=args.video,
        keep_failed=args.keep_failed,
        workers=args.workers,
        dart_noise=args.dart_noise,
        carry_clearance=args.carry_clearance,
        env_options=env_options,
        command=command_line(prog="uaf", argv=getattr(args, "argv", None)),
    )
    meta = load_episode_metadata(root)
    succ = [m["expert_success"] for m in meta]
    skipped = load_skipped_takes(root)
    print(f"{root}: {len(meta)} episodes, mean expert success {np.mean(succ):.3f}", file=sys.stderr)
    if skipped:
        seeds = ", ".join(str(r["seed"]) for r in skipped)
        where = root / SKIPPED_FILE
        print(f"  {len(skipped)} failed take(s) skipped (seeds {seeds}); see {where}", file=sys.stderr)
    return 0


def remove_dataset(root: str | Path) -> None:
    """Delete a recorded dataset folder (used by tests and notebooks)."""
    shutil.rmtree(root, ignore_errors=True)
