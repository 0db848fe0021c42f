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
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uaf_mini.scale import TASKS, check_task, get_scale
from uaf_mini.utils.arguments import check_folder_arg
from uaf_mini.utils.files import exclusive_lock, read_json, read_jsonl

#: Evaluation seeds are ``EVAL_SEED_BASE + i``: far from the recorded episodes'
#: seeds (``dataset_seed * 100003 + k``, see :func:`uaf_mini.dataset.metadata.episode_seed`).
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
        **({"sorting": sorting_summary(trials)} if trials and all("sorting" in t for t in trials) else {}),
    }


def trial_sorting(subtasks: list[dict], drops: list[dict]) -> dict:
    """The sorting record of one ``sort_cans`` trial.

    Args:
        subtasks: The trial's per-can subtask scores (``in_box`` is 1 for a can
            resting in its own box).
        drops: Where each lifted can came down (:func:`uaf_mini.evaluation.diagnostics.classify_drops`).

    Returns:
        ``{"cans": n, "in_correct_box": k, "lifted": {place: count}}`` over
        :data:`~uaf_mini.evaluation.diagnostics.DROP_PLACES`.
    """
    from uaf_mini.evaluation.diagnostics import DROP_PLACES

    lifted = {place: 0 for place in DROP_PLACES}
    for d in drops:
        lifted[d["where"]] += 1
    return {
        "cans": len(subtasks),
        "in_correct_box": int(sum(o["in_box"] >= 1.0 for o in subtasks)),
        "lifted": lifted,
    }


def sorting_summary(trials: list[dict], level: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES) -> dict:
    """Colour-correct sorting over the trials of a ``sort_cans`` evaluation.

    The paper's partial-credit mean can hide a policy that lifts every can and
    puts it in the wrong box. These figures count cans instead: the fraction
    resting in their own box at the end, and, of the cans that were lifted,
    the fractions that came down in the correct box, the wrong box, between the
    boxes or elsewhere. The cans of one trial are not independent (one
    policy, one scene), so the intervals resample whole trials (a percentile
    bootstrap of the ratio of sums), not cans.

    Args:
        trials: Trial records that carry ``sorting`` (:func:`trial_sorting`).
        level: Coverage of the intervals.
        resamples: Bootstrap resamples.
    """
    from uaf_mini.evaluation.diagnostics import DROP_PLACES

    rec = [t["sorting"] for t in trials]
    cans = np.array([r["cans"] for r in rec], float)
    correct = np.array([r["in_correct_box"] for r in rec], float)
    lifted = {p: np.array([r["lifted"].get(p, 0) for r in rec], float) for p in DROP_PLACES}
    n_lifted = sum(lifted.values())
    return {
        "cans": int(cans.sum()),
        "in_correct_box": int(correct.sum()),
        "in_correct_box_fraction": _ratio(correct, cans),
        "in_correct_box_ci95": ratio_ci(correct, cans, level, resamples),
        "trials_all_in_correct_box": int(np.sum(correct == cans)),
        "lifted_cans": int(n_lifted.sum()),
        "lifted": {p: int(v.sum()) for p, v in lifted.items()},
        "lifted_fraction": {p: _ratio(v, n_lifted) for p, v in lifted.items()},
        "lifted_fraction_ci95": {p: ratio_ci(v, n_lifted, level, resamples) for p, v in lifted.items()},
        "interval": "trial-level percentile bootstrap of the ratio of sums",
    }


def _ratio(num: np.ndarray, den: np.ndarray) -> float | None:
    return float(num.sum() / den.sum()) if den.sum() > 0 else None


def ratio_ci(
    num: np.ndarray, den: np.ndarray, level: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0
) -> list:
    """Percentile bootstrap of ``sum(num) / sum(den)``, resampling trials (rows) together.

    The interval of a fraction of things that cluster within trials (cans, carries): ``num`` and
    ``den`` are per-trial counts.
    """
    if den.sum() <= 0:
        return [None, None]
    idx = np.random.default_rng(seed).integers(0, num.size, (resamples, num.size))
    d = den[idx].sum(axis=1)
    r = np.divide(num[idx].sum(axis=1), d, out=np.full(resamples, np.nan), where=d > 0)
    a = (1.0 - level) / 2.0
    return [float(np.nanquantile(r, a)), float(np.nanquantile(r, 1.0 - a))]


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
    from uaf_mini.evaluation.runner import read_sensor_file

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
    from uaf_mini.learn.privileged import MARKER_FILE, is_privileged

    run_dir = path.parent if path.name == "final" else path.parent.parent
    if is_privileged(path):
        info = read_json(path / MARKER_FILE, "retrain or restore the checkpoint")
        # the dataset from the run's run.json; checkpoints written before it named it in the marker
        dataset = _read_json(run_dir / "run.json").get("dataset") or info.get("dataset")
        return EvalTarget(
            "privileged", path, info, {"dataset": dataset}, _read_json(run_dir / "summary.json")
        )
    info = read_sensor_file(path)
    run_info = _read_json(run_dir / "run.json")
    summary = _read_json(run_dir / "summary.json")
    return EvalTarget(info.get("policy", path.name), path, info, run_info, summary)


def _read_json(path: Path) -> dict:
    """A training run's ``run.json`` or ``summary.json``: ``{}`` if absent, one-line error if damaged."""
    return read_json(path, "restore the training run's files or retrain it") if path.is_file() else {}


def check_target(target: EvalTarget, task: str, image_size, fps: int) -> None:
    """Refuse, in one line with the fix, a checkpoint of another task, image size or control rate."""
    info = target.sensor_info
    t = info.get("task")
    if t is not None and t != task:
        raise ValueError(
            f"checkpoint {target.checkpoint} was trained on {t}, not {task}; pass --task {t} "
            "or a checkpoint of the other task"
        )
    ds_size = info.get("dataset_image_size")
    ck_fps = info.get("fps")
    size_differs = ds_size is not None and tuple(ds_size) != tuple(image_size)
    fps_differs = ck_fps is not None and int(ck_fps) != int(fps)
    if size_differs or fps_differs:
        from uaf_mini.scale import SCALES

        fits = [
            s.name
            for s in SCALES.values()
            if (ds_size is None or tuple(s.image_size) == tuple(ds_size))
            and (ck_fps is None or int(s.fps) == int(ck_fps))
        ]
        fix = (
            f"pass --scale {' or --scale '.join(fits)}"
            if fits
            else "no scale renders these images at this rate: evaluate it with the code it was trained with"
        )
        trained = f"{ds_size[0]}x{ds_size[1]} images" if ds_size is not None else "its images"
        raise ValueError(
            f"checkpoint {target.checkpoint} was trained on {trained} at {ck_fps or fps} Hz, but the "
            f"evaluation renders {image_size[0]}x{image_size[1]} at {fps} Hz; {fix}"
        )


def _dataset_seeds(target: EvalTarget) -> set[int]:
    ds = target.run_info.get("dataset")
    if not ds:
        return set()
    from uaf_mini.dataset.metadata import load_episode_metadata

    try:
        return {int(m["seed"]) for m in load_episode_metadata(ds)}
    except (OSError, ValueError, KeyError):
        return set()


# ------------------------------------------------------------------ evaluation
def _trial_record(index: int, res, traj_file: str | None, colours: list[str] | None = None) -> dict:
    from uaf_mini.utils.files import to_jsonable

    info = res.info
    sorting = {}
    if colours is not None:  # sort_cans: where every lifted can came down, and which box it is in
        from uaf_mini.evaluation.diagnostics import classify_drops

        drops = classify_drops(res.trajectory.arrays(), colours)
        sorting = {"colours": list(colours), "sorting": trial_sorting(info["subtasks"], drops)}
    return to_jsonable(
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
            **sorting,
        }
    )


#: How :func:`read_trials` words two different records of one trial index (a folder written by two
#: evaluations), which an evaluation refuses to continue.
_CLASH = "appears twice with different results"


def read_trials(path: str | Path) -> tuple[dict[int, dict], list[str]]:
    """The trial records of a ``trials.jsonl``, keyed by trial index, and what is wrong with the file.

    A last line cut by a crash is dropped (its trial runs again) and reported;
    a damaged line before others, a record without a trial index, or two
    different records of one index are reported too. Of identical repeats one
    is kept.

    Returns:
        ``({trial index: record}, problems)``; ``problems`` is empty for a clean file.
    """
    records = read_jsonl(path, damaged="keep")
    out: dict[int, dict] = {}
    problems = []
    for k, rec in enumerate(records):
        try:
            index = int(rec["trial"])
        except (KeyError, TypeError, ValueError):  # a damaged line (None) too
            where = "the last line" if k == len(records) - 1 else f"line {k + 1}"
            problems.append(f"{TRIALS_FILE}: {where} is not a whole trial record")
            continue
        if index in out and out[index] != rec:
            problems.append(f"{TRIALS_FILE}: trial {index} {_CLASH}")
            continue
        if index in out:
            problems.append(f"{TRIALS_FILE}: trial {index} appears twice")
        out[index] = rec
    return out, problems


def _append(path: Path, records: list[dict]) -> None:
    import os

    with open(path, "a") as fh:
        for r in records:
            fh.write(json.dumps(r) + "\n")
        fh.flush()
        os.fsync(fh.fileno())


def _write_gif(path: Path, frames: list[np.ndarray], fps: float) -> None:
    import io

    from PIL import Image

    from uaf_mini.utils.files import write_bytes_atomic

    imgs = [Image.fromarray(f).quantize(colors=128, method=Image.Quantize.MEDIANCUT) for f in frames]
    buf = io.BytesIO()
    imgs[0].save(
        buf,
        format="GIF",
        save_all=True,
        append_images=imgs[1:],
        duration=int(1000 / fps),
        loop=0,
        optimize=True,
    )
    write_bytes_atomic(path, buf.getvalue())


# ------------------------------------------------------------------ the parts of an evaluation
@dataclass
class _Agents:
    """Who acts in the trials: the operator, a policy checkpoint or the privileged policy."""

    runner: object | None = None  # a PolicyRunner
    privileged: object | None = None  # a PrivilegedAgents

    @property
    def execution(self) -> dict | None:
        model = self.runner or self.privileged
        return model.execution if model is not None else None

    def for_group(self, envs) -> dict:
        """The ``agents`` / ``agent_batch`` argument of :func:`~uaf_mini.rollout.rollout_batch`."""
        if self.privileged is not None:
            self.privileged.envs = envs
            return {"agent_batch": self.privileged}
        if self.runner is not None:
            return {"agent_batch": self.runner}
        from uaf_mini.teleop.operator import OperatorAgent

        return {"agents": [OperatorAgent(e) for e in envs]}

    def trajectory_extras(self, k: int, steps: int) -> dict:
        """What the agent adds to trial ``k``'s trajectory file of the group just run: a vision
        policy's ``attention`` (``(steps, groups)``: each token group's share of the decoder's
        attention in the prediction behind each action) and ``attention_groups`` (their names)."""
        trace = self.runner.attention_trace() if self.runner is not None else None
        if trace is None:
            return {}
        names, shares = trace
        return {"attention": shares[:steps, k], "attention_groups": np.array(names)}

    def batched_ms_per_trial_step(self, group: int) -> float | None:
        model = self.runner or self.privileged
        if model is None or not model.inference_calls:
            return None
        return 1000 * model.inference_s / model.inference_calls / group


def _make_agents(
    target: EvalTarget, device: str, temporal_ensemble_coeff, n_action_steps, latent="zero", blank=()
) -> _Agents:
    from uaf_mini.evaluation.runner import LATENTS, ensemble_setting

    if latent not in LATENTS:
        raise ValueError(f"--latent {latent!r}: use one of {', '.join(LATENTS)}")
    vision = target.name != "privileged" and target.checkpoint is not None
    for flag, used in (("--latent", latent != "zero"), ("--blank-cameras", bool(blank))):
        if used and not vision:
            raise ValueError(f"{flag} applies to a vision policy's ACT checkpoint, not to {target.name}")

    temporal_ensemble_coeff = ensemble_setting(temporal_ensemble_coeff)
    overrides = temporal_ensemble_coeff is not None or n_action_steps is not None
    if n_action_steps is not None and int(n_action_steps) < 1:
        raise ValueError(f"--n-action-steps must be at least 1, got {n_action_steps}")
    if n_action_steps is not None and temporal_ensemble_coeff not in (None, "off"):
        raise ValueError(
            "--n-action-steps applies only with --ensemble off (ensembling executes one action per query)"
        )
    if target.name == "privileged":
        from uaf_mini.learn.privileged import PrivilegedAgents

        return _Agents(
            privileged=PrivilegedAgents(target.checkpoint, [], temporal_ensemble_coeff, n_action_steps)
        )
    if target.checkpoint is not None:
        from uaf_mini.evaluation.runner import PolicyRunner

        return _Agents(
            runner=PolicyRunner(
                target.checkpoint,
                device=device,
                temporal_ensemble_coeff=temporal_ensemble_coeff,
                n_action_steps=n_action_steps,
                latent=latent,
                blank_cameras=tuple(blank),
                record_attention=True,
            )
        )
    if overrides:
        raise ValueError("--ensemble and --n-action-steps apply to a policy checkpoint, not to the expert")
    return _Agents()


def _identity(target: EvalTarget, task: str, sc, env_kw: dict, seeds: list[int], batch: int, agents) -> dict:
    """What makes two runs into one folder the same evaluation (``eval.json``).

    ``weights`` is the content hash of every file of the checkpoint folder
    (weights, configs, processors, sensor file): changed weights at the same
    path are another evaluation.
    """
    from uaf_mini.utils.files import hash_files

    return {
        "policy": target.name,
        "checkpoint": str(target.checkpoint.resolve()) if target.checkpoint else EXPERT,
        "weights": hash_files(target.checkpoint) if target.checkpoint else None,
        "task": task,
        "scale": sc.name,
        "env": env_kw | {"image_size": list(sc.image_size)},
        "seeds": seeds,
        "batch": int(batch),
        "execution": agents.execution,
    }


def _differences(old: dict, identity: dict) -> str:
    diff = [k for k in identity if old.get(k) != identity[k]]
    if not diff:
        return ""
    if diff == ["weights"] and old.get("weights") is not None:
        changed = sorted(
            set(old["weights"]) ^ set(identity["weights"])
            | {f for f in identity["weights"] if old["weights"].get(f) not in (None, identity["weights"][f])}
        )
        return f"the checkpoint's files have changed since it began ({', '.join(changed[:3])} differ)"
    if "weights" in diff and "weights" not in old:
        return "it was begun by an earlier version that did not record the checkpoint's weights"
    return f"{', '.join(diff)} differ"


def _open_folder(out: Path, identity: dict, batch: int) -> dict[int, dict]:
    """Create or reopen an evaluation folder (the caller holds its lock); the whole groups done so far.

    Raises:
        ValueError: The folder holds another evaluation, or trials of two evaluations.
        FileExistsError: The folder is not empty and holds no evaluation.
    """
    from uaf_mini.utils.files import read_json, write_json_atomic, write_text_atomic

    eval_json = out / EVAL_FILE
    if eval_json.is_file():
        old = read_json(eval_json, f"delete {out} and evaluate again")
        why = _differences(old, identity)
        if why:
            raise ValueError(
                f"{out} holds an evaluation with other settings ({why}); give another --out, or delete {out} "
                "to start again"
            )
    elif any(p.name != LOCK_FILE for p in out.iterdir()):
        raise FileExistsError(f"{out} is not empty and holds no evaluation; give another --out")
    else:
        write_json_atomic(eval_json, identity)

    seeds = identity["seeds"]
    done, problems = read_trials(out / TRIALS_FILE)
    clash = [p for p in problems if _CLASH in p]
    wrong_seed = sorted(i for i, r in done.items() if i >= len(seeds) or r.get("seed") != seeds[i])
    if clash or wrong_seed:
        what = clash[0] if clash else f"trial {wrong_seed[0]} does not belong to this evaluation's seeds"
        raise ValueError(f"{out}: {what}; the folder mixes evaluations: delete it and evaluate again")
    # Keep only whole groups: a group cut by a crash runs again from its start.
    n = len(seeds)
    groups = [list(range(g, min(g + batch, n))) for g in range(0, n, batch)]
    keep = {i: done[i] for g in groups if all(i in done for i in g) for i in g}
    clean = "".join(json.dumps(keep[i]) + "\n" for i in sorted(keep))
    path = out / TRIALS_FILE
    if path.is_file() and path.read_text() != clean:
        write_text_atomic(path, clean)
    return keep


#: Held by the process that writes an evaluation folder (removed when it finishes).
LOCK_FILE = ".uaf-eval.lock"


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
    latent: str = "zero",
    blank_cameras: Sequence[str] = (),
) -> dict:
    """Evaluate a checkpoint (or ``"expert"``) on ``trials`` trials of ``task``.

    One folder holds one evaluation of one set of weights: a second process
    writing the same folder fails at once, trials are keyed by their index
    (a duplicate cannot be counted twice), and a rerun continues only with the
    same settings and the same checkpoint files (their hashes are in ``eval.json``).

    Args:
        checkpoint: A training run's ``final`` folder (or a run folder, or a
            ``checkpoints/<step>`` folder), or ``"expert"`` for the operator.
        task: ``sort_cans`` or ``cube_in_box``.
        out_dir: Evaluation folder; a rerun with the same settings continues
            where the last one stopped.
        trials: Number of trials (default: the scale's ``eval_trials``).
        scale: Scale of the simulator (default: the checkpoint's, else ``UAF_SCALE``).
        batch: Trials run in lockstep per group (one batched forward pass).
        temporal_ensemble_coeff, n_action_steps, latent, blank_cameras: How the policy is executed:
            temporal ensembling (a coefficient, or ``"off"``), actions per query with it off, ACT's
            test-time latent (``zero`` or ``sample``) and cameras whose tokens are zeroed; see
            :class:`~uaf_mini.evaluation.runner.PolicyRunner`.
        device: Torch device for the policy (``auto``: GPU if there is one).
        videos: Write ``videos/success.gif`` and ``videos/failure.gif``.
        video_every: Ticks between video frames.
        progress: Show a progress bar.
        command: The command line, for the manifest.
        cube_region: Where the cube starts (cube_in_box): a name of :data:`~uaf_mini.sim.scene.CUBE_REGIONS`;
            default the scale's training region. ``held_out`` is the out-of-distribution check.
        seed_set: ``evaluation`` (default; the reported results) or ``selection`` (a disjoint list for
            choosing a checkpoint or a setting before evaluating it); see :data:`SEED_SETS`.

    Returns:
        The contents of ``summary.json``.

    Raises:
        ValueError: A checkpoint of another task or image size, bad counts,
            or an evaluation folder made with other settings or other weights.
        FileNotFoundError: No checkpoint at ``checkpoint``.
        uaf_mini.utils.files.BusyError: Another process is writing ``out_dir``.
    """
    check_task(task)
    target = describe_target(checkpoint)
    sc = get_scale(scale if scale is not None else target.sensor_info.get("scale"))
    n = int(trials if trials is not None else sc.eval_trials[task])
    seeds = _checked_seeds(target, n, batch, video_every, seed_set)
    env_kw = _env_settings(target, task, sc, cube_region)
    check_target(target, task, sc.image_size, env_kw["fps"])
    out = check_folder_arg(out_dir, "--out", "the evaluation")
    agents = _make_agents(target, device, temporal_ensemble_coeff, n_action_steps, latent, blank_cameras)
    identity = _identity(target, task, sc, env_kw, seeds, batch, agents)
    out.mkdir(parents=True, exist_ok=True)
    with exclusive_lock(
        out / LOCK_FILE, f"another uaf eval (pid {{pid}}) is writing {out}; wait for it or give another --out"
    ):
        done = _open_folder(out, identity, batch)
        command = command or f"uaf eval --checkpoint {checkpoint} --task {task} --out {out}"
        wall = _run_trials(
            out, task, env_kw, seeds, batch, agents, done, videos, video_every, progress, target.name
        )
        return _write_summary(
            out, target, task, sc, env_kw, seed_set, n, batch, agents, list(done.values()), wall, command
        )


def _checked_seeds(target: EvalTarget, n: int, batch: int, video_every: int, seed_set: str) -> list[int]:
    """The trial seeds, after checking the counts and that no seed recorded the training data."""
    if batch < 1:
        raise ValueError(f"--batch must be at least 1, got {batch}")
    if video_every < 1:
        raise ValueError(f"video_every must be at least 1, got {video_every}")
    seeds = eval_seeds(n, seed_set)
    overlap = _dataset_seeds(target) & set(seeds)
    if overlap:
        raise ValueError(f"evaluation seeds {sorted(overlap)[:5]} were used to record the training data")
    return seeds


def _env_settings(target: EvalTarget, task: str, sc, cube_region: str | None) -> dict:
    # the control rate the policy was trained at (a recording at another rate than the scale's)
    env_kw = {
        "scale": sc.name,
        "image_size": sc.image_size,
        "fps": int(target.sensor_info.get("fps") or sc.fps),
    }
    noise = target.sensor_info.get("pressure_noise")
    if noise is not None and float(noise) != 1.0:  # the sensor model the policy was trained on
        env_kw["pressure_noise"] = float(noise)
    if task == "sort_cans":
        env_kw["n_cans"] = int(target.sensor_info.get("n_cans") or sc.n_cans)
        if cube_region is not None:
            raise ValueError("--cube-region applies to cube_in_box, not to sort_cans")
    else:
        from uaf_mini.sim.tasks import region_rects

        env_kw["cube_region"] = str(cube_region or sc.cube_region)
        region_rects(env_kw["cube_region"])  # a clear error for an unknown name
    return env_kw


def _run_trials(
    out: Path,
    task: str,
    env_kw: dict,
    seeds: list[int],
    batch: int,
    agents: _Agents,
    done: dict[int, dict],
    videos: bool,
    video_every: int,
    progress: bool,
    name: str,
) -> float:
    """Run the groups not yet in ``done`` (which it extends); the wall time of all sessions, in s."""
    from tqdm import tqdm

    from uaf_mini.env import make_env
    from uaf_mini.rollout import rollout_batch
    from uaf_mini.utils.files import read_json, write_json_atomic

    n = len(seeds)
    have_video = {k: not videos or (out / "videos" / f"{k}.gif").is_file() for k in ("success", "failure")}
    progress_file = out / "progress.json"  # wall time of finished groups, summed over interrupted sessions
    wall_before = 0.0
    if done and progress_file.is_file():
        wall_before = float(read_json(progress_file, f"delete {progress_file}").get("wall_time_s", 0.0))
    todo = [i for i in range(n) if i not in done]
    envs = [make_env(task, **env_kw) for _ in range(min(batch, n))] if todo else []
    bar = tqdm(total=n, initial=len(done), desc=f"eval {name} on {task}", unit="trial", disable=not progress)
    t0 = time.time()
    try:
        for g0 in range(0, n, batch):
            idx = list(range(g0, min(g0 + batch, n)))
            if all(i in done for i in idx):
                continue
            group_envs = envs[: len(idx)]
            want_video = not all(have_video.values())
            res = rollout_batch(
                group_envs,
                [seeds[i] for i in idx],
                trajectory=True,
                video_every=video_every if want_video else 0,
                **agents.for_group(group_envs),
            )
            records = []
            (out / "trajectories").mkdir(exist_ok=True)
            for k, (i, r, env) in enumerate(zip(idx, res, group_envs)):
                fname = f"trajectories/seed_{r.seed}.npz"
                arrays = r.trajectory.arrays()
                arrays |= agents.trajectory_extras(k, len(arrays["t"]) - 1)
                np.savez_compressed(out / fname, **arrays)
                colours = env.episode_meta["colours"] if task == "sort_cans" else None
                rec = _trial_record(i, r, fname, colours)
                records.append(rec)
                kind = "success" if rec["completed"] else "failure"
                if r.frames and not have_video[kind]:
                    _write_gif(out / "videos" / f"{kind}.gif", r.frames, fps=env_kw["fps"] / video_every)
                    have_video[kind] = True
                    (out / "videos" / f"{kind}.json").write_text(
                        json.dumps({"seed": r.seed, "trial": i, "success": rec["success"]})
                    )
            _append(out / TRIALS_FILE, records)
            write_json_atomic(progress_file, {"wall_time_s": wall_before + time.time() - t0}, indent=None)
            done.update((rec["trial"], rec) for rec in records)
            bar.update(len(records))
            bar.set_postfix(success=f"{np.mean([d['success'] for d in done.values()]):.2f}")
    finally:
        bar.close()
        for e in envs:
            e.close()
    return wall_before + time.time() - t0


def _write_summary(
    out: Path,
    target: EvalTarget,
    task: str,
    sc,
    env_kw: dict,
    seed_set: str,
    n: int,
    batch: int,
    agents: _Agents,
    trials: list[dict],
    wall_total: float,
    command: str,
) -> dict:
    """Write ``trials.csv`` and ``summary.json`` (with the manifest) from the trials, in index order."""
    from uaf_mini.fingerprint import safe_fingerprint
    from uaf_mini.utils.files import write_json_atomic
    from uaf_mini.utils.manifest import make_manifest

    trials = sorted(trials, key=lambda r: r["trial"])
    runner = agents.runner
    summary = {
        "policy": target.name,
        "task": task,
        **({"cube_region": env_kw["cube_region"]} if "cube_region" in env_kw else {}),
        **({"seed_set": seed_set} if seed_set != "evaluation" else {}),
        **summarize(trials),
        "inference_ms_per_step": _single_latency(runner, task, env_kw) if runner is not None else None,
        "batched_inference_ms_per_trial_step": agents.batched_ms_per_trial_step(min(batch, n)),
        "execution": agents.execution,
    }
    summary["manifest"] = make_manifest(
        command,
        sc.name,
        f"eval_seeds({n}, {seed_set!r}) = {SEED_SETS[seed_set]} + i, i < {n}",
        wall_total,  # all sessions of this evaluation (groups cut by a crash excluded)
        sim_fingerprint=safe_fingerprint(sc.name),
        checkpoint=str(target.checkpoint) if target.checkpoint else EXPERT,
        training=_training_manifest(target),
        batch=int(batch),
    )
    _write_csv(out / "trials.csv", trials)
    write_json_atomic(out / SUMMARY_FILE, summary)
    return summary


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

    trials, _ = read_trials(Path(out_dir) / TRIALS_FILE)
    return pd.DataFrame([trials[i] for i in sorted(trials)])


def check_evaluation(out_dir: str | Path) -> list[str]:
    """What is wrong with an evaluation folder; an empty list for a whole, consistent one.

    Checks that ``eval.json`` can be read; that ``trials.jsonl`` holds exactly
    one whole record per trial index ``0..n-1``, each on the seed ``eval.json``
    gives that index, with its trajectory file; and that ``summary.json``
    exists and agrees with the trials (count, mean success, completed trials).
    An evaluation still running, or cut short, lists the trials it lacks.

    Args:
        out_dir: An evaluation folder written by :func:`evaluate`.
    """
    from uaf_mini.utils.files import DamagedFileError

    out = Path(out_dir)
    try:
        identity = read_json(out / EVAL_FILE, "it is not an evaluation folder uaf eval can continue")
    except (FileNotFoundError, DamagedFileError) as err:
        return [str(err)]
    problems = []
    seeds = identity.get("seeds")
    if not isinstance(seeds, list) or not seeds:
        return [f"{out / EVAL_FILE} lists no evaluation seeds"]
    trials, file_problems = read_trials(out / TRIALS_FILE)
    problems += file_problems
    n = len(seeds)
    for i, r in sorted(trials.items()):
        if not 0 <= i < n:
            problems.append(f"{TRIALS_FILE}: trial {i} is outside this evaluation's {n} trials")
        elif r.get("seed") != seeds[i]:
            problems.append(f"{TRIALS_FILE}: trial {i} ran seed {r.get('seed')}, eval.json gives {seeds[i]}")
        traj = r.get("trajectory")
        if traj and not (out / traj).is_file():
            problems.append(f"trial {i}: its trajectory {traj} is missing")
    missing = [i for i in range(n) if i not in trials]
    if missing:
        problems.append(
            f"{len(missing)} of {n} trials are missing (first: {missing[0]}); rerun the same uaf eval "
            "command to finish the evaluation"
        )
    if (out / LOCK_FILE).is_file():
        problems.append(f"{LOCK_FILE} is present: a uaf eval is writing this folder, or one was killed")
    path = out / SUMMARY_FILE
    if not path.is_file():
        if not missing:
            problems.append(f"{SUMMARY_FILE} is missing; rerun the same uaf eval command to write it")
        return problems
    try:
        summary = read_json(path, "rerun the same uaf eval command to write it again")
    except DamagedFileError as err:
        return [*problems, str(err)]
    want = summarize([trials[i] for i in sorted(trials) if 0 <= i < n])
    for key in ("trials", "completed", "mean_success"):
        have = summary.get(key)
        if not isinstance(have, int | float) or not math.isclose(
            have, want[key], rel_tol=1e-9, abs_tol=1e-12
        ):
            problems.append(f"{SUMMARY_FILE} gives {key} = {have}, the trials give {want[key]}")
    if "sorting" in want:
        have = summary.get("sorting") or {}
        for key in ("cans", "in_correct_box", "lifted"):
            if have.get(key) != want["sorting"][key]:
                problems.append(
                    f"{SUMMARY_FILE} gives sorting {key} = {have.get(key)}, the trials give "
                    f"{want['sorting'][key]}"
                )
    for key in ("policy", "task"):
        if key in identity and summary.get(key) != identity[key]:
            problems.append(
                f"{SUMMARY_FILE} is of {key} {summary.get(key)!r}, eval.json of {identity[key]!r}"
            )
    return problems


def add_sorting(out_dir: str | Path, command: str | None = None) -> dict:
    """Add the sorting records to a ``sort_cans`` evaluation made before ``uaf eval`` wrote them.

    Each trial without ``sorting`` gets it from its logged trajectory and its
    replayed reset (the cans' colours), exactly as ``uaf eval`` computes it
    now; ``trials.jsonl`` is rewritten in index order and ``summary.json``
    gains the ``sorting`` block, with the command and code version that added
    it in its manifest (``sorting_added``). Nothing else changes.

    Args:
        out_dir: A complete, consistent ``sort_cans`` evaluation folder.
        command: The command line, for the manifest.

    Returns:
        The ``sorting`` block of the summary.

    Raises:
        ValueError: The folder is not a complete ``sort_cans`` evaluation.
    """
    from uaf_mini.evaluation.diagnostics import classify_drops, trial_colours
    from uaf_mini.utils.files import write_json_atomic, write_text_atomic
    from uaf_mini.utils.manifest import code_version

    out = Path(out_dir)
    problems = check_evaluation(out)
    if problems:
        raise ValueError(f"{out} is not a complete, consistent evaluation ({problems[0]}); finish it first")
    identity = read_json(out / EVAL_FILE)
    if identity.get("task") != "sort_cans":
        raise ValueError(f"{out} evaluates {identity.get('task')}; sorting applies to sort_cans")
    trials, _ = read_trials(out / TRIALS_FILE)
    todo = [i for i in sorted(trials) if "sorting" not in trials[i]]
    if todo:
        colours = trial_colours(
            [trials[i]["seed"] for i in todo], identity["scale"], identity["env"]["n_cans"]
        )
        for i in todo:
            t = trials[i]
            drops = classify_drops(np.load(out / t["trajectory"]), colours[t["seed"]])
            t["colours"] = colours[t["seed"]]
            t["sorting"] = trial_sorting(t["subtasks"], drops)
        write_text_atomic(out / TRIALS_FILE, "".join(json.dumps(trials[i]) + "\n" for i in sorted(trials)))
    summary = read_json(out / SUMMARY_FILE)
    summary["sorting"] = sorting_summary([trials[i] for i in sorted(trials)])
    if todo:
        summary["manifest"]["sorting_added"] = {
            "command": command or f"add_sorting({str(out)!r})",
            "code_version": code_version(),
            "trials": len(todo),
        }
    write_json_atomic(out / SUMMARY_FILE, summary)
    return summary["sorting"]


# ------------------------------------------------------------------ CLI
def add_cli(subparsers) -> None:
    """Register ``uaf eval``."""
    from uaf_mini.utils.arguments import positive_int, torch_device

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
    p.add_argument(
        "--trials", type=positive_int, default=None, help="number of trials (default: the scale's)"
    )
    p.add_argument("--scale", default=None, help="smoke | course | paper (default: the checkpoint's)")
    p.add_argument(
        "--batch", type=positive_int, default=10, help="trials run in lockstep (one batched forward pass)"
    )
    p.add_argument(
        "--ensemble",
        default=None,
        help="temporal ensembling: a coefficient, or 'off' (default: the checkpoint's setting)",
    )
    p.add_argument(
        "--n-action-steps",
        type=positive_int,
        default=None,
        help="actions per query with --ensemble off (1 to the chunk size)",
    )
    p.add_argument(
        "--latent",
        choices=("zero", "sample"),
        default="zero",
        help="ACT's test-time latent: zero (lerobot's, the prior's mean) or sample (a draw from the prior "
        "per query, seeded by the trials' seeds)",
    )
    p.add_argument(
        "--blank-cameras",
        type=_camera_list,
        default=(),
        help="cameras whose tokens are zeroed at test time, a comma list (the hovering analysis's "
        "intervention; default: none)",
    )
    p.add_argument(
        "--device", type=torch_device, default="auto", help="torch device (auto: a GPU if there is one)"
    )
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
    if s.get("sorting"):
        so = s["sorting"]
        lo, hi = so["in_correct_box_ci95"]
        lifted = ", ".join(f"{v} {k}" for k, v in so["lifted"].items())
        lines.append(
            f"  sorting         {so['in_correct_box']}/{so['cans']} cans in their own box "
            f"({100 * so['in_correct_box_fraction']:.0f} %, trial bootstrap "
            f"{100 * lo:.0f}-{100 * hi:.0f} %); lifted {so['lifted_cans']}: {lifted}"
        )
    if s.get("inference_ms_per_step") is not None:
        lines.append(f"  inference       {s['inference_ms_per_step']:.1f} ms per control step (batch 1)")
    return "\n".join(lines)


def _camera_list(text: str) -> tuple[str, ...]:
    """``--blank-cameras``: a comma list of camera names of the master layout."""
    from uaf_mini import layout

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in layout.CAMERAS]
    if not names or unknown:
        raise argparse.ArgumentTypeError(
            f"{', '.join(unknown) or repr(text)}: give camera names of {', '.join(layout.CAMERAS)}"
        )
    return names


def _cli_eval(args: argparse.Namespace) -> int:
    from uaf_mini.utils.manifest import command_line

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
        latent=args.latent,
        blank_cameras=args.blank_cameras,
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
    "read_trials",
    "check_evaluation",
    "add_sorting",
    "sorting_summary",
    "trial_sorting",
    "format_summary",
    "EXPERT",
]
