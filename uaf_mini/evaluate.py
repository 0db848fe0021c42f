"""Closed-loop evaluation in the simulator: ``uaf eval`` and :func:`evaluate`.

A checkpoint (or the emulated operator, ``expert``) performs ``N`` trials of a
task on a fixed list of evaluation seeds (:func:`eval_seeds`), the same for
every policy of the task and disjoint from the seeds of the recorded
episodes. Per trial the record holds the per-object subtask scores, the
return home, the success (the mean of the per-object subtask scores, as in the
authors' scoring code), completion, execution time, truncation, contact
events, and the trajectory of both end effectors, the gaze and the objects
(``trajectories/seed_<s>.npz``) for the failure analyses.

An evaluation folder::

    <out>/
      eval.json        what is evaluated (checkpoint, task, seeds, settings): the resume identity
      trials.jsonl     one line per finished trial, appended as trials finish
      trajectories/    seed_<s>.npz per trial
      videos/          success.gif and failure.gif: overview camera + the policy's cameras
      trials.csv       the trials as a table (written at the end)
      summary.json     aggregate figures and the manifest (written at the end)

Trials run in groups of ``batch`` environments in lockstep, so a policy
answers the whole group with one forward pass (:func:`uaf_mini.rollout.rollout_batch`).
The group a trial belongs to is fixed by its index, so the same checkpoint and
seeds give the same results, and an interrupted evaluation, run again with
the same command, continues with the first unfinished group.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uaf_mini.scale import TASKS, check_task, get_scale

#: Evaluation seeds are ``EVAL_SEED_BASE + i``: far from the recorded episodes'
#: seeds (``dataset_seed * 100003 + k``, see :func:`uaf_mini.record.episode_seed`).
EVAL_SEED_BASE = 900_000_000
#: The seed lists of ``uaf eval --seed-set``: ``evaluation`` for the results that are reported,
#: ``selection`` for choosing a checkpoint or a setting first (disjoint from the evaluation seeds
#: and from every recorded episode's seed), so that a reported result is not the best of several
#: tries on its own seeds.
SEED_SETS = {"evaluation": EVAL_SEED_BASE, "selection": 800_000_000}
EXPERT = "expert"
TRIALS_FILE = "trials.jsonl"
EVAL_FILE = "eval.json"
SUMMARY_FILE = "summary.json"
BOOTSTRAP_RESAMPLES = 10_000


def eval_seeds(n: int, seed_set: str = "evaluation") -> list[int]:
    """The first ``n`` seeds of a seed list (the same list for every task and policy).

    Args:
        n: Number of trials.
        seed_set: ``evaluation`` (reported results) or ``selection`` (choosing a checkpoint
            or setting before it is evaluated); see :data:`SEED_SETS`.
    """
    if n < 1:
        raise ValueError(f"the number of trials must be at least 1, got {n}")
    if seed_set not in SEED_SETS:
        raise ValueError(f"unknown seed set {seed_set!r}; use one of {sorted(SEED_SETS)}")
    return [SEED_SETS[seed_set] + i for i in range(int(n))]


# ------------------------------------------------------------------ statistics
def bootstrap_ci(
    values, level: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``values``.

    Args:
        values: Per-trial scores.
        level: Coverage of the interval.
        resamples: Bootstrap resamples.
        seed: Seed of the resampling (fixed, so the interval is reproducible).

    Returns:
        ``(low, high)``; both equal the value for a single trial.
    """
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, (resamples, x.size))].mean(axis=1)
    a = (1.0 - level) / 2.0
    return (float(np.quantile(means, a)), float(np.quantile(means, 1.0 - a)))


def wilson_interval(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a success fraction ``successes / n``."""
    if n <= 0:
        return (math.nan, math.nan)
    from statistics import NormalDist

    z = NormalDist().inv_cdf(0.5 + level / 2.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(trials: list[dict]) -> dict:
    """Aggregate per-trial records into the figures of the evaluation table."""
    succ = [t["success"] for t in trials]
    done = [bool(t["completed"]) for t in trials]
    times = [t["execution_time"] for t in trials if t["completed"] and t["execution_time"] is not None]
    lo, hi = bootstrap_ci(succ)
    wlo, whi = wilson_interval(sum(done), len(done))
    events: dict[str, float] = {}
    for t in trials:
        for k, v in t["event_counts"].items():
            events[k] = events.get(k, 0) + v
    return {
        "trials": len(trials),
        "mean_success": float(np.mean(succ)) if succ else math.nan,
        "success_ci95": [lo, hi],
        "completed": int(sum(done)),
        "completed_fraction": float(np.mean(done)) if done else math.nan,
        "completed_ci95": [wlo, whi],
        "mean_execution_time_s": float(np.mean(times)) if times else None,
        "returned_home": float(np.mean([t["returned_home"] for t in trials])) if trials else math.nan,
        "truncations": int(sum(bool(t["truncated"]) for t in trials)),
        "events_per_trial": {k: v / max(len(trials), 1) for k, v in events.items()},
        "subtask_means": _subtask_means(trials),
    }


def _subtask_means(trials: list[dict]) -> dict[str, float]:
    from uaf_mini.sim.tasks import SUBTASKS

    rows = [obj for t in trials for obj in t["subtasks"]]
    return {k: float(np.mean([r[k] for r in rows])) for k in SUBTASKS} if rows else {}


# ------------------------------------------------------------------ checkpoint
@dataclass(frozen=True)
class EvalTarget:
    """What is evaluated: the operator, or a checkpoint with its training context."""

    name: str
    checkpoint: Path | None
    sensor_info: dict
    run_info: dict
    train_summary: dict


def describe_target(checkpoint: str | Path) -> EvalTarget:
    """Read a checkpoint's sensor file and its run's ``run.json``/``summary.json``."""
    if str(checkpoint) == EXPERT:
        return EvalTarget(EXPERT, None, {}, {}, {})
    from uaf_mini.runner import read_sensor_file

    path = Path(checkpoint)
    if not path.exists():
        raise FileNotFoundError(f"no checkpoint at {path}; pass a run's 'final' folder, or 'expert'")
    if not (path / "config.json").is_file() and (path / "final" / "config.json").is_file():
        path = path / "final"  # a run folder was given
    if not (path / "config.json").is_file():
        raise FileNotFoundError(
            f"{path} is not a lerobot policy checkpoint (config.json missing); pass a run's 'final' "
            "folder or one of its 'checkpoints/<step>' folders"
        )
    from uaf_mini.privileged import MARKER_FILE, is_privileged

    run_dir = path.parent if path.name == "final" else path.parent.parent
    if is_privileged(path):
        info = json.loads((path / MARKER_FILE).read_text())
        return EvalTarget(
            "privileged", path, info, {"dataset": info.get("dataset")}, _read_json(run_dir / "summary.json")
        )
    info = read_sensor_file(path)
    run_info = _read_json(run_dir / "run.json")
    summary = _read_json(run_dir / "summary.json")
    return EvalTarget(info.get("policy", path.name), path, info, run_info, summary)


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text()) if path.is_file() else {}
    except json.JSONDecodeError:
        return {}


def _check_target(target: EvalTarget, task: str, image_size, fps: int) -> None:
    info = target.sensor_info
    t = info.get("task")
    if t is not None and t != task:
        raise ValueError(
            f"checkpoint {target.checkpoint} was trained on {t}, not {task}; pass --task {t} "
            "or a checkpoint of the other task"
        )
    ds_size = info.get("dataset_image_size")
    if ds_size is not None and tuple(ds_size) != tuple(image_size):
        raise ValueError(
            f"checkpoint {target.checkpoint} was trained on {ds_size[0]}x{ds_size[1]} images, but the "
            f"evaluation renders {image_size[0]}x{image_size[1]}; pass --scale {info.get('scale')}"
        )
    ck_fps = info.get("fps")
    if ck_fps is not None and int(ck_fps) != int(fps):
        raise ValueError(
            f"checkpoint {target.checkpoint} was trained at {ck_fps} Hz, the evaluation runs at {fps} Hz"
        )


def _dataset_seeds(target: EvalTarget) -> set[int]:
    ds = target.run_info.get("dataset")
    if not ds:
        return set()
    from uaf_mini.record import load_episode_metadata

    try:
        return {int(m["seed"]) for m in load_episode_metadata(ds)}
    except (OSError, ValueError, KeyError):
        return set()


# ------------------------------------------------------------------ evaluation
def _trial_record(index: int, res, traj_file: str | None) -> dict:
    from uaf_mini.record import _to_jsonable

    info = res.info
    return _to_jsonable(
        {
            "trial": index,
            "seed": res.seed,
            "success": float(info["success"]),
            "completed": bool(info["success"] >= 1.0 - 1e-9),
            "subtasks": info["subtasks"],
            "returned_home": bool(info["returned_home"]),
            "execution_time": info["execution_time"],
            "elapsed_time": float(info["elapsed_time"]),
            "steps": res.steps,
            "terminated": res.terminated,
            "truncated": res.truncated,
            "event_counts": info["event_counts"],
            "trajectory": traj_file,
        }
    )


def _read_trials(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            break  # a line cut by a crash: that trial is run again
    return out


def _append(path: Path, records: list[dict]) -> None:
    import os

    with open(path, "a") as fh:
        for r in records:
            fh.write(json.dumps(r) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _write_gif(path: Path, frames: list[np.ndarray], fps: float) -> None:
    from PIL import Image

    imgs = [Image.fromarray(f).quantize(colors=128, method=Image.Quantize.MEDIANCUT) for f in frames]
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.gif")
    imgs[0].save(tmp, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0, optimize=True)
    tmp.replace(path)


def evaluate(
    checkpoint: str | Path,
    task: str,
    out_dir: str | Path,
    trials: int | None = None,
    scale: str | None = None,
    batch: int = 10,
    temporal_ensemble_coeff: float | str | None = None,
    n_action_steps: int | None = None,
    device: str = "auto",
    videos: bool = True,
    video_every: int = 2,
    progress: bool = True,
    command: str | None = None,
    cube_region: str | None = None,
    seed_set: str = "evaluation",
) -> dict:
    """Evaluate a checkpoint (or ``"expert"``) on ``trials`` trials of ``task``.

    Args:
        checkpoint: A training run's ``final`` folder (or a run folder, or a
            ``checkpoints/<step>`` folder), or ``"expert"`` for the operator.
        task: ``sort_cans`` or ``cube_in_box``.
        out_dir: Evaluation folder; a rerun with the same settings continues
            where the last one stopped.
        trials: Number of trials (default: the scale's ``eval_trials``).
        scale: Scale of the simulator (default: the checkpoint's, else ``UAF_SCALE``).
        batch: Trials run in lockstep per group (one batched forward pass).
        temporal_ensemble_coeff: Override the checkpoint's chunk execution
            (a coefficient, or ``"off"``); see :class:`uaf_mini.runner.PolicyRunner`.
        n_action_steps: Actions per query with ensembling off.
        device: Torch device for the policy (``auto``: GPU if there is one).
        videos: Write ``videos/success.gif`` and ``videos/failure.gif``.
        video_every: Ticks between video frames.
        progress: Show a progress bar.
        command: The command line, for the manifest.
        cube_region: Where the cube starts (``cube_in_box``): a name in
            :data:`uaf_mini.sim.scene.CUBE_REGIONS`; default the scale's
            training region. ``held_out`` is the out-of-distribution check.
        seed_set: ``evaluation`` (default; the reported results) or
            ``selection`` (a disjoint list for choosing a checkpoint or a
            setting before evaluating it); see :data:`SEED_SETS`.

    Returns:
        The contents of ``summary.json``.

    Raises:
        ValueError: A checkpoint of another task or image size, bad counts,
            or an evaluation folder made with other settings.
        FileNotFoundError: No checkpoint at ``checkpoint``.
    """
    from tqdm import tqdm

    from uaf_mini.env import make_env
    from uaf_mini.manifest import make_manifest
    from uaf_mini.rollout import rollout_batch

    check_task(task)
    target = describe_target(checkpoint)
    sc = get_scale(scale or target.sensor_info.get("scale"))
    n = int(trials if trials is not None else sc.eval_trials[task])
    if batch < 1:
        raise ValueError(f"--batch must be at least 1, got {batch}")
    if video_every < 1:
        raise ValueError(f"video_every must be at least 1, got {video_every}")
    seeds = eval_seeds(n, seed_set)
    overlap = _dataset_seeds(target) & set(seeds)
    if overlap:
        raise ValueError(f"evaluation seeds {sorted(overlap)[:5]} were used to record the training data")
    n_cans = target.sensor_info.get("n_cans") or sc.n_cans
    env_kw = {"scale": sc.name, "image_size": sc.image_size, "fps": sc.fps}
    if task == "sort_cans":
        env_kw["n_cans"] = int(n_cans)
        if cube_region is not None:
            raise ValueError("--cube-region applies to cube_in_box, not to sort_cans")
    else:
        from uaf_mini.sim.tasks import region_rects

        env_kw["cube_region"] = str(cube_region or sc.cube_region)
        region_rects(env_kw["cube_region"])  # a clear error for an unknown name
    _check_target(target, task, sc.image_size, sc.fps)

    runner = privileged = None
    if target.name == "privileged":
        from uaf_mini.privileged import PrivilegedAgents

        if temporal_ensemble_coeff is not None or n_action_steps is not None:
            raise ValueError(
                "--ensemble and --n-action-steps do not apply to the privileged diagnostic policy"
            )
        privileged = PrivilegedAgents(target.checkpoint, [])
    elif target.checkpoint is not None:
        from uaf_mini.runner import PolicyRunner

        runner = PolicyRunner(
            target.checkpoint,
            device=device,
            temporal_ensemble_coeff=temporal_ensemble_coeff,
            n_action_steps=n_action_steps,
        )
    elif temporal_ensemble_coeff is not None or n_action_steps is not None:
        raise ValueError("--ensemble and --n-action-steps apply to a policy checkpoint, not to the expert")

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out} is a file; give a folder for the evaluation")
    identity = {
        "policy": target.name,
        "checkpoint": str(target.checkpoint.resolve()) if target.checkpoint else EXPERT,
        "task": task,
        "scale": sc.name,
        "env": env_kw | {"image_size": list(sc.image_size)},
        "seeds": seeds,
        "batch": int(batch),
        "execution": (runner or privileged).execution if (runner or privileged) else None,
    }
    eval_json = out / EVAL_FILE
    if eval_json.is_file():
        old = _read_json(eval_json)
        diff = [k for k in identity if old.get(k) != identity[k]]
        if diff:
            raise ValueError(
                f"{out} holds an evaluation with other settings ({', '.join(diff)} differ); "
                "choose another --out or delete that folder"
            )
    elif out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} exists, is not empty and holds no evaluation; choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    if not eval_json.is_file():
        eval_json.write_text(json.dumps(identity, indent=1))

    trials_path = out / TRIALS_FILE
    done = _read_trials(trials_path)
    # Keep only whole groups: a group cut by a crash runs again from its start.
    n_keep = (len(done) // batch) * batch if len(done) < n else n
    done = [r for r in done if r["trial"] < n_keep][:n_keep]
    clean = "".join(json.dumps(r) + "\n" for r in done)
    if trials_path.is_file() and trials_path.read_text() != clean:
        tmp = trials_path.with_suffix(".tmp")
        tmp.write_text(clean)
        tmp.replace(trials_path)
    have_video = {k: (out / "videos" / f"{k}.gif").is_file() for k in ("success", "failure")}
    if not videos:
        have_video = {"success": True, "failure": True}

    envs = [make_env(task, **env_kw) for _ in range(min(batch, n))]
    bar = tqdm(
        total=n, initial=len(done), desc=f"eval {target.name} on {task}", unit="trial", disable=not progress
    )
    t0 = time.time()
    progress_file = out / "progress.json"  # wall time of finished groups, summed over interrupted sessions
    wall_before = float(_read_json(progress_file).get("wall_time_s", 0.0)) if done else 0.0
    try:
        for g0 in range(len(done), n, batch):
            idx = list(range(g0, min(g0 + batch, n)))
            group_envs = envs[: len(idx)]
            want_video = not all(have_video.values())
            if privileged is not None:
                privileged.envs = group_envs
                res = rollout_batch(
                    group_envs,
                    [seeds[i] for i in idx],
                    agent_batch=privileged,
                    trajectory=True,
                    video_every=video_every if want_video else 0,
                )
            elif runner is not None:
                res = rollout_batch(
                    group_envs,
                    [seeds[i] for i in idx],
                    agent_batch=_GroupRunner(runner, len(idx)),
                    trajectory=True,
                    video_every=video_every if want_video else 0,
                )
            else:
                from uaf_mini.teleop.operator import OperatorAgent

                res = rollout_batch(
                    group_envs,
                    [seeds[i] for i in idx],
                    agents=[OperatorAgent(e) for e in group_envs],
                    trajectory=True,
                    video_every=video_every if want_video else 0,
                )
            records = []
            for i, r in zip(idx, res):
                traj_dir = out / "trajectories"
                traj_dir.mkdir(exist_ok=True)
                fname = f"trajectories/seed_{r.seed}.npz"
                np.savez_compressed(out / fname, **r.trajectory.arrays())
                rec = _trial_record(i, r, fname)
                records.append(rec)
                kind = "success" if rec["completed"] else "failure"
                if r.frames and not have_video[kind]:
                    _write_gif(out / "videos" / f"{kind}.gif", r.frames, fps=sc.fps / video_every)
                    have_video[kind] = True
                    (out / "videos" / f"{kind}.json").write_text(
                        json.dumps({"seed": r.seed, "trial": i, "success": rec["success"]})
                    )
            _append(trials_path, records)
            progress_file.write_text(json.dumps({"wall_time_s": wall_before + time.time() - t0}))
            done.extend(records)
            bar.update(len(records))
            bar.set_postfix(success=f"{np.mean([d['success'] for d in done]):.2f}")
    finally:
        bar.close()
        for e in envs:
            e.close()
    wall = time.time() - t0

    latency = _single_latency(runner, task, env_kw) if runner is not None else None
    summary = {
        "policy": target.name,
        "task": task,
        **({"cube_region": env_kw["cube_region"]} if "cube_region" in env_kw else {}),
        **({"seed_set": seed_set} if seed_set != "evaluation" else {}),
        **summarize(done),
        "inference_ms_per_step": latency,
        "batched_inference_ms_per_trial_step": (
            1000 * runner.inference_s / max(runner.inference_calls, 1) / min(batch, n)
        )
        if runner and runner.inference_calls
        else None,
        "execution": (runner or privileged).execution if (runner or privileged) else None,
    }
    if privileged is not None and privileged.inference_calls:
        summary["batched_inference_ms_per_trial_step"] = (
            1000 * privileged.inference_s / privileged.inference_calls / min(batch, n)
        )
    wall_total = wall_before + wall  # all sessions of this evaluation (groups cut by a crash excluded)
    summary["manifest"] = make_manifest(
        command or f"uaf eval --checkpoint {checkpoint} --task {task} --out {out}",
        sc.name,
        f"eval_seeds({n}, {seed_set!r}) = {SEED_SETS[seed_set]} + i, i < {n}",
        wall_total,
        checkpoint=str(target.checkpoint) if target.checkpoint else EXPERT,
        training=_training_manifest(target),
        batch=int(batch),
    )
    _write_csv(out / "trials.csv", done)
    (out / SUMMARY_FILE).write_text(json.dumps(summary, indent=1))
    return summary


class _GroupRunner:
    """A :class:`~uaf_mini.runner.PolicyRunner` as the batched agent of one group."""

    def __init__(self, runner, size: int):
        self.runner = runner
        self.size = size
        self.cameras = runner.cameras

    def reset(self, seeds) -> None:
        self.runner.reset()

    def act_batch(self, observations) -> np.ndarray:
        return self.runner.act_batch(observations)


def _single_latency(runner, task: str, env_kw: dict, calls: int = 10) -> float:
    """Median ms per control step for one robot (batch 1), as a real robot would query it."""
    from uaf_mini.env import make_env

    env = make_env(task, **env_kw)
    env.set_rendered_cameras(runner.cameras)
    obs, _ = env.reset(seed=EVAL_SEED_BASE)
    env.close()
    runner.reset()
    out = []
    for i in range(calls + 2):
        t = time.perf_counter()
        runner.act(obs)
        if i >= 2:
            out.append(time.perf_counter() - t)
    runner.reset()
    return round(1000 * float(np.median(out)), 2)


def _training_manifest(target: EvalTarget) -> dict | None:
    if target.checkpoint is None:
        return None
    keep = (
        "policy",
        "dataset",
        "scale",
        "seed",
        "n_episodes",
        "train_frames",
        "preset",
        "backbone_pretrained",
        "backbone_norm_trained",
        "threads",
        "torch",
    )
    out = {k: target.run_info[k] for k in keep if k in target.run_info}
    for k in ("steps", "wall_time_s", "final_l1", "final_val_l1"):
        if k in target.train_summary:
            out[k] = target.train_summary[k]
    return out


def _write_csv(path: Path, trials: list[dict]) -> None:
    cols = [
        "trial",
        "seed",
        "success",
        "completed",
        "returned_home",
        "execution_time",
        "elapsed_time",
        "steps",
        "terminated",
        "truncated",
        "events",
        "subtasks",
    ]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for t in trials:
            row = {k: t.get(k) for k in cols}
            row["events"] = json.dumps(t["event_counts"])
            row["subtasks"] = json.dumps(t["subtasks"])
            w.writerow(row)


def load_trials(out_dir: str | Path):
    """The trials of an evaluation folder as a pandas DataFrame."""
    import pandas as pd

    return pd.DataFrame(_read_trials(Path(out_dir) / TRIALS_FILE))


def load_summary(out_dir: str | Path) -> dict:
    """``summary.json`` of an evaluation folder."""
    path = Path(out_dir) / SUMMARY_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no evaluation summary at {path}; run uaf eval first")
    return json.loads(path.read_text())


# ------------------------------------------------------------------ CLI
def add_cli(subparsers) -> None:
    """Register ``uaf eval``."""
    p = subparsers.add_parser(
        "eval",
        help="evaluate a trained policy (or the expert) in the simulator",
        description="Run N trials of a task with a trained checkpoint (or 'expert', the emulated operator) "
        "on the fixed evaluation seeds and write per-trial records, trajectories, videos and a summary "
        "with bootstrap and Wilson intervals. Rerunning the same command continues an interrupted run.",
    )
    p.add_argument("--checkpoint", required=True, help="a run's final/ folder, a run folder, or 'expert'")
    p.add_argument("--task", required=True, choices=TASKS)
    p.add_argument("--out", required=True, type=Path, help="evaluation folder")
    p.add_argument("--trials", type=int, default=None, help="number of trials (default: the scale's)")
    p.add_argument("--scale", default=None, help="smoke | course | paper (default: the checkpoint's)")
    p.add_argument("--batch", type=int, default=10, help="trials run in lockstep (one batched forward pass)")
    p.add_argument(
        "--ensemble",
        default=None,
        help="temporal ensembling: a coefficient, or 'off' (default: the checkpoint's setting)",
    )
    p.add_argument("--n-action-steps", type=int, default=None, help="actions per query with --ensemble off")
    p.add_argument("--device", default="auto", help="torch device (auto: a GPU if there is one)")
    p.add_argument(
        "--cube-region",
        default=None,
        help="cube_in_box: where the cube starts, a region of uaf_mini.sim.scene.CUBE_REGIONS "
        "(default: the scale's training region; held_out: the out-of-distribution check)",
    )
    p.add_argument(
        "--seed-set",
        default="evaluation",
        choices=sorted(SEED_SETS),
        help="evaluation (default): the seeds of reported results; selection: a disjoint list for "
        "choosing a checkpoint or a setting before it is evaluated on the evaluation seeds",
    )
    p.add_argument("--no-video", action="store_true", help="write no videos")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cli_eval)


def format_summary(s: dict) -> str:
    """One line per figure, for the terminal."""
    lo, hi = s["success_ci95"]
    clo, chi = s["completed_ci95"]
    t = s["mean_execution_time_s"]
    where = f" (cube region {s['cube_region']})" if s.get("cube_region") else ""
    where += f" ({s['seed_set']} seeds)" if s.get("seed_set") else ""
    lines = [
        f"{s['policy']} on {s['task']}{where}: {s['trials']} trials",
        f"  mean success    {100 * s['mean_success']:.1f} %  "
        f"(95 % bootstrap {100 * lo:.1f}-{100 * hi:.1f} %)",
        f"  completed       {s['completed']}/{s['trials']}  (95 % Wilson {100 * clo:.1f}-{100 * chi:.1f} %)",
        f"  execution time  {'-' if t is None else f'{t:.1f} s'} (completed trials)",
        f"  truncations     {s['truncations']}",
    ]
    if s.get("inference_ms_per_step") is not None:
        lines.append(f"  inference       {s['inference_ms_per_step']:.1f} ms per control step (batch 1)")
    return "\n".join(lines)


def _cli_eval(args: argparse.Namespace) -> int:
    from uaf_mini.manifest import command_line

    if args.trials is not None and args.trials < 1:
        raise ValueError(f"--trials must be at least 1, got {args.trials}")
    s = evaluate(
        args.checkpoint,
        args.task,
        args.out,
        trials=args.trials,
        scale=args.scale,
        batch=args.batch,
        temporal_ensemble_coeff=args.ensemble,
        n_action_steps=args.n_action_steps,
        device=args.device,
        videos=not args.no_video,
        progress=not args.no_progress,
        command=command_line(prog="uaf", argv=getattr(args, "argv", None)),
        cube_region=args.cube_region,
        seed_set=args.seed_set,
    )
    print(format_summary(s))
    print(f"wrote {args.out}/{SUMMARY_FILE}", file=sys.stderr)
    return 0


__all__ = [
    "evaluate",
    "eval_seeds",
    "bootstrap_ci",
    "wilson_interval",
    "summarize",
    "load_trials",
    "load_summary",
    "format_summary",
    "EXPERT",
]
