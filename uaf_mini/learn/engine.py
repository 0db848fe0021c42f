"""The one training engine: step loop, resume identity, log and checkpoints of every trainer.

Three trainers use it: the ACT policies of the ablation (:mod:`uaf_mini.learn.train`), the pretext
training of the frozen encoder (:mod:`uaf_mini.learn.encoder`) and the vision-free diagnostic
(:mod:`uaf_mini.learn.privileged`). Each says what a step is (a :class:`Job`: how to draw the batch of
a step, how to update the model on it, when to validate and how to write a checkpoint); the engine
owns what they share:

* :func:`run`: the step loop, with a progress bar, one row of ``log.csv`` per log interval, the
  trainer's validation, periodic checkpoints and Ctrl-C, which keeps the newest checkpoint;
* :func:`check_identity` and :func:`check_run_dir`: what a ``--resume`` must match, refused in one
  line that lists every difference;
* :class:`RunLog` and :data:`LOG_COLUMNS`: one log layout for all three, with empty cells where a
  column does not apply (the encoder has no L1, KL or epoch);
* :func:`save_checkpoint` and :func:`restore`: one checkpoint writer (a folder holding
  :data:`STATE_FILE` and the trainer's own files, written into a temporary folder after a free-space
  check and then renamed, so a crash leaves the old checkpoint or the new one) and its reader.
"""

from __future__ import annotations

import csv
import logging
import random
import shutil
import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uaf_mini.learn.policy import set_torch_threads
from uaf_mini.learn.presets import ActPreset, get_preset, upgrade_preset_dict
from uaf_mini.utils.files import read_json, reading

logger = logging.getLogger(__name__)

#: The columns of every ``log.csv``; a cell is empty where it does not apply.
LOG_COLUMNS = (
    "step",
    "epoch",
    "loss",
    "l1",
    "kl",
    "lr",
    "samples_per_s",
    "data_wait_frac",
    "wall_time_s",
    "val_l1",
)
#: The engine's file in every checkpoint folder: step, optimiser, random state, wall time.
STATE_FILE = "training_state.pt"


# ------------------------------------------------------------- the step loop
@dataclass
class Job:
    """What one trainer hands the engine.

    Attributes:
        name: Label of the progress bar and of the log messages (``train A``).
        steps: Gradient steps in all (the run stops there).
        batch_size: Samples per step (for ``samples_per_s``).
        draw: ``draw(step)``: the batch of the 0-based ``step``.
        update: ``update(batch)``: one optimisation step; returns the loss tensor and an info dict
            (``l1_loss`` and ``kld_loss`` fill the ``l1`` and ``kl`` columns where present).
        optimizer: The optimiser (its first group's learning rate is logged).
        log_every: Steps between log rows.
        checkpoint_every: Steps between checkpoints.
        checkpoint: ``checkpoint(step, wall_time_s)``: writes the checkpoint after ``step`` steps
            (with :func:`save_checkpoint`) and returns its folder.
        start_step: Steps already done (a resumed run).
        wall_before: Training time of the earlier sessions of the run.
        steps_per_epoch: For the ``epoch`` column; ``None`` leaves it empty.
        validate: ``validate(step)``: the validation loss after ``step`` steps, or ``None`` when none is
            due; a validation also writes a log row.
        checkpoint_at_end: Also write a checkpoint after the last step.
        last_checkpoint: The checkpoint the run continues from, if any (named on Ctrl-C).
    """

    name: str
    steps: int
    batch_size: int
    draw: Callable[[int], Any]
    update: Callable[[Any], tuple[torch.Tensor, dict]]
    optimizer: torch.optim.Optimizer
    log_every: int
    checkpoint_every: int
    checkpoint: Callable[[int, float], Path]
    start_step: int = 0
    wall_before: float = 0.0
    steps_per_epoch: float | None = None
    validate: Callable[[int], float | None] | None = None
    checkpoint_at_end: bool = True
    last_checkpoint: Path | None = None

    def checkpoint_due(self, step: int) -> bool:
        """Whether a checkpoint is written after ``step`` steps."""
        if step == self.steps:
            return self.checkpoint_at_end
        return step % self.checkpoint_every == 0


@dataclass
class Outcome:
    """What :func:`run` returns.

    Attributes:
        step: Steps done in all.
        wall_time_s: Training time over every session of the run.
        losses: The loss of every step of this session.
    """

    step: int
    wall_time_s: float
    losses: list[float] = field(default_factory=list)


def due(step: int, every: int, steps: int) -> bool:
    """Whether something done every ``every`` steps (and after the last one) is due after ``step``."""
    return step % every == 0 or step == steps


class _Interval:
    """Sums over the steps of one log interval."""

    def __init__(self) -> None:
        self.n, self.loss, self.l1, self.kl, self.data_s, self.step_s = 0, 0.0, 0.0, 0.0, 0.0, 0.0
        self.has_l1 = self.has_kl = False

    def add(self, loss: float, info: Mapping, data_s: float, step_s: float) -> None:
        self.n += 1
        self.loss += loss
        if "l1_loss" in info:
            self.has_l1, self.l1 = True, self.l1 + float(info["l1_loss"])
        if "kld_loss" in info:
            self.has_kl, self.kl = True, self.kl + float(info["kld_loss"])
        self.data_s += data_s
        self.step_s += step_s

    def row(self, step: int, job: Job, val: float | None, wall: float) -> dict:
        n = max(self.n, 1)
        return {
            "step": step,
            "epoch": f"{step / job.steps_per_epoch:.3f}" if job.steps_per_epoch else "",
            "loss": f"{self.loss / n:.6g}",
            "l1": f"{self.l1 / n:.6g}" if self.has_l1 else "",
            "kl": f"{self.kl / n:.6g}" if self.has_kl else "",
            "lr": f"{job.optimizer.param_groups[0]['lr']:.3g}",
            "samples_per_s": f"{self.n * job.batch_size / max(self.step_s, 1e-9):.4g}",
            "data_wait_frac": f"{self.data_s / max(self.step_s, 1e-9):.4f}",
            "wall_time_s": f"{wall:.2f}",
            "val_l1": f"{val:.6g}" if val is not None else "",
        }


def run(
    job: Job, log: RunLog, progress: bool = True, callback: Callable[[int, dict], None] | None = None
) -> Outcome:
    """Run the steps of ``job`` from ``job.start_step`` to ``job.steps``.

    Args:
        job: The trainer's steps.
        log: The run's ``log.csv``.
        progress: Show a tqdm progress bar.
        callback: Called as ``callback(step, info)`` after every step (``step`` counts finished
            steps, ``info`` holds ``loss`` and the trainer's info); may raise ``KeyboardInterrupt``
            to stop the run like Ctrl-C.

    Returns:
        An :class:`Outcome`.

    Raises:
        KeyboardInterrupt: On Ctrl-C; the newest checkpoint is kept and named in a warning.
    """
    from tqdm import tqdm

    outcome = Outcome(job.start_step, job.wall_before)
    acc, last = _Interval(), job.last_checkpoint
    session_start = time.perf_counter()
    step = job.start_step
    bar = tqdm(total=job.steps, initial=step, desc=job.name, disable=not progress, dynamic_ncols=True)
    try:
        while step < job.steps:
            t0 = time.perf_counter()
            batch = job.draw(step)
            t1 = time.perf_counter()
            loss, info = job.update(batch)
            t2 = time.perf_counter()
            step += 1
            value = float(loss.detach())
            outcome.losses.append(value)
            acc.add(value, info, t1 - t0, t2 - t0)
            bar.update(1)
            postfix = {"loss": f"{value:.3f}"}
            if "l1_loss" in info:
                postfix["l1"] = f"{float(info['l1_loss']):.3f}"
            bar.set_postfix(postfix)
            val = job.validate(step) if job.validate is not None else None
            if due(step, job.log_every, job.steps) or val is not None:
                log.write(acc.row(step, job, val, job.wall_before + time.perf_counter() - session_start))
                acc = _Interval()
            if job.checkpoint_due(step):
                last = job.checkpoint(step, job.wall_before + time.perf_counter() - session_start)
            if callback is not None:
                callback(step, {"loss": value, **info})
    except KeyboardInterrupt:
        bar.close()
        where = f"the last checkpoint is {last}" if last else "no checkpoint was written yet"
        logger.warning(f"[{job.name}] interrupted at step {step}; {where}. Resume with --resume.")
        raise
    bar.close()
    outcome.step = step
    outcome.wall_time_s = job.wall_before + time.perf_counter() - session_start
    return outcome


# ------------------------------------------------------------------- the log
class RunLog:
    """A run's ``log.csv`` in the :data:`LOG_COLUMNS` layout, one row appended per log interval.

    Args:
        path: The file.
        keep_until_step: On resume, the step of the checkpoint being continued: the rows up to it are
            kept, later ones (written after that checkpoint) dropped. ``None`` starts an empty log.
    """

    def __init__(self, path: Path, keep_until_step: int | None) -> None:
        self.path = path
        rows = []
        if keep_until_step is not None and path.is_file():
            with path.open() as f:
                rows = [r for r in csv.DictReader(f) if r.get("step") and int(r["step"]) <= keep_until_step]
            rows = [{k: r.get(k) or "" for k in LOG_COLUMNS} for r in rows]
        with path.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=LOG_COLUMNS)
            w.writeheader()
            w.writerows(rows)
        self.rows = rows

    def write(self, row: dict) -> None:
        """Append one row (missing columns stay empty)."""
        row = {k: row.get(k, "") for k in LOG_COLUMNS}
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=LOG_COLUMNS).writerow(row)
        self.rows.append(row)

    def column(self, name: str) -> list[float]:
        """The non-empty values of one column, as floats."""
        return [float(r[name]) for r in self.rows if r[name] not in ("", None)]


def read_log(run_dir: str | Path):
    """Return a run's ``log.csv`` as a pandas DataFrame."""
    import pandas as pd

    return pd.read_csv(Path(run_dir) / "log.csv")


# ----------------------------------------------------------- resume identity
def identity_differences(old: Mapping, new: Mapping, prefix: str = "") -> list[str]:
    """Every key (``preset.lr``, nested keys joined by dots) in which two identities differ, one line each."""
    out = []
    for k in sorted(set(old) | set(new)):
        a, b = old.get(k), new.get(k)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += identity_differences(a, b, f"{prefix}{k}.")
        elif a != b:
            out.append(f"{prefix}{k}: run has {a!r}, asked {b!r}")
    return out


def check_identity(saved: Mapping, asked: Mapping, where: str | Path) -> None:
    """Refuse to continue a run whose identity differs from the one asked for.

    Raises:
        ValueError: One line naming the run and every setting that differs.
    """
    keys = set(asked) | ({"policy_class"} if "policy_class" in saved else set())

    def of(identity: Mapping) -> dict:  # an identity without the key is ACT's (runs before the flag)
        return {k: identity.get(k, "act") if k == "policy_class" else identity.get(k) for k in keys}

    diff = identity_differences(of(saved), of(asked))
    diff = [d.replace("preset_fixed.", "preset.", 1) if d.startswith("preset_fixed.") else d for d in diff]
    if diff:
        raise ValueError(
            f"cannot resume {where}: it was started with different settings ({', '.join(diff)}); "
            "use those settings, or another --out for a new run"
        )


def check_run_dir(run_dir: Path, resume: bool, identity: Mapping) -> dict | None:
    """Refuse to overwrite a run folder; on resume, check that its ``run.json`` matches ``identity``.

    Returns:
        The run's ``run.json`` when resuming a run that has one, else ``None``.

    Raises:
        FileExistsError: ``run_dir`` is a file, holds something that is no run, or (without ``resume``)
            holds anything.
        ValueError: The run was started with other settings (:func:`check_identity`).
    """
    if run_dir.exists() and not run_dir.is_dir():
        raise FileExistsError(f"--out {run_dir} is a file; give a folder for the training run")
    run_json = run_dir / "run.json"
    if resume:
        if not run_json.is_file():
            if run_dir.exists() and any(run_dir.iterdir()):
                raise FileExistsError(f"{run_dir} is not a uaf training run (no run.json); cannot resume")
            return None
        info = read_json(run_json, f"restore it, or start the run again in another --out than {run_dir}")
        if "preset_fixed" not in info and isinstance(info.get("preset"), dict):  # runs written before it
            info["preset_fixed"] = {k: v for k, v in info["preset"].items() if k != "steps"}
        if isinstance(info.get("preset_fixed"), dict):  # runs written before the fields took lerobot's names
            info["preset_fixed"] = upgrade_preset_dict(info["preset_fixed"])
        check_identity(info, identity, run_dir)
        return info
    if run_dir.exists() and any(run_dir.iterdir()):
        if not run_json.is_file():
            raise FileExistsError(
                f"{run_dir} already exists, is not empty and holds no training run (no run.json); "
                "choose another --out"
            )
        raise FileExistsError(
            f"{run_dir} already exists and is not empty; pass --resume (resume=True) to continue "
            "that run, or choose another --out"
        )
    return None


def fewer_steps(run_dir: Path, done: int, steps: int) -> ValueError:
    """The error for a resume asked to stop before the steps already done."""
    return ValueError(
        f"{run_dir} has already trained {done} steps; --steps {steps} is fewer. "
        f"Pass --steps {done} or more to continue it, or another --out for a new run"
    )


# ------------------------------------------------------------ run settings
#: Preset fields that may differ on resume: a run can be extended to more steps.
RESUMABLE_FIELDS = ("steps",)


def run_identity(
    policy: str,
    dataset_root: Path,
    scale: str,
    seed: int,
    preset: ActPreset,
    encoder: dict | None = None,
    episodes: int | None = None,
) -> dict:
    """What must be equal for ``--resume`` to continue a run (the whole preset but ``steps``, the encoder,
    the number of episodes taken from the dataset when it is limited)."""
    fixed = {k: v for k, v in preset.to_dict().items() if k not in RESUMABLE_FIELDS}
    identity = {
        "policy": policy,
        "dataset": str(Path(dataset_root).resolve()),
        "scale": scale,
        "seed": int(seed),
        "preset_fixed": fixed,
        "encoder": encoder,  # None: end to end
    }
    if episodes is not None:  # absent for a run on the whole dataset, as in runs written before the flag
        identity["episodes"] = int(episodes)
    return identity


def first_episodes(total: int, episodes: int | None, dataset_root: Path) -> int:
    """The number of episodes a run takes from the start of its dataset (``None``: all ``total``).

    Raises:
        ValueError: ``episodes`` is below 1 or above ``total``.
    """
    if episodes is None:
        return int(total)
    if not 1 <= int(episodes) <= int(total):
        raise ValueError(
            f"--episodes {episodes}: the dataset at {dataset_root} holds {total} episodes; "
            f"give a number from 1 to {total}"
        )
    return int(episodes)


def resolve_preset(
    sc, preset: ActPreset | None, overrides: dict[str, Any] | None, steps: int | None, cached_maps: bool
) -> ActPreset:
    """The preset of a run: the given one or the scale's, with the overrides and the step count applied.

    ``None`` in ``overrides`` keeps the preset's value; ``"off"`` switches an optional field off.

    Raises:
        ValueError: An unknown preset field, or an override the preset refuses.
    """
    overrides = {k: (None if v == "off" else v) for k, v in (overrides or {}).items() if v is not None}
    if steps is not None:
        overrides["steps"] = int(steps)
    unknown = set(overrides) - set(ActPreset.__dataclass_fields__)
    if unknown:
        raise ValueError(f"unknown preset field(s) {sorted(unknown)}")
    return replace(preset if preset is not None else get_preset(sc, cached_maps=cached_maps), **overrides)


def resume_threads(threads: int | None, prev: dict | None) -> int:
    """Set torch's threads: those asked for, else the resumed run's (the same floating-point reductions)."""
    if threads is None and prev is not None and prev.get("threads"):
        threads = int(prev["threads"])
    return set_torch_threads(threads)


def seed_everything(seed: int) -> None:
    """Seed torch, numpy and Python's global generators."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def scale_warning(recording: dict, scale: str, dataset_root: Path) -> None:
    """Warn when a dataset recorded at one scale is trained with another scale's preset."""
    if recording.get("scale") and recording["scale"] != scale:
        msg = (
            f"the dataset at {dataset_root} was recorded at scale '{recording['scale']}' but is trained "
            f"with the '{scale}' preset; pass --scale {recording['scale']} to match"
        )
        warnings.warn(msg, stacklevel=4)
        logger.warning("[train] warning: %s", msg)


# --------------------------------------------------------------- checkpoints
class DiskFullError(OSError):
    """Not enough free disk space to write a checkpoint or the final policy."""


def tensor_bytes(obj) -> int:
    """The bytes of every tensor in a (nested) state dict."""
    if isinstance(obj, torch.Tensor):
        return obj.numel() * obj.element_size()
    if isinstance(obj, dict):
        return sum(tensor_bytes(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(tensor_bytes(v) for v in obj)
    return 0


def free_bytes(directory: Path) -> int:
    """Free bytes on the disk of ``directory``."""
    return shutil.disk_usage(directory).free


def _disk_full(directory: Path, what: str, needed: int, free: int) -> DiskFullError:
    return DiskFullError(
        f"not enough disk space to write {what} in {directory}: it needs about "
        f"{needed / 1e6:.0f} MB and {free / 1e6:.0f} MB are free. Free some space (or train into an "
        "--out folder on another disk) and rerun with --resume; everything saved before is kept."
    )


def write_folder_atomically(target: Path, what: str, needed: int, write: Callable[[Path], None]) -> None:
    """Write a folder through ``write(tmp)`` into a temporary sibling, then rename it to ``target``.

    The free space is checked first (``needed`` bytes plus a margin). On any
    failure the temporary folder is removed and ``target`` is left as it was; a
    failure while the disk is (nearly) full is reported as :class:`DiskFullError`
    instead of torch's terse "unexpected pos" or "file write failed".
    """
    parent = target.parent
    parent.mkdir(parents=True, exist_ok=True)
    needed = int(needed * 1.05) + 8_000_000  # processors, configs, zip headers
    free = free_bytes(parent)
    if free < needed:
        raise _disk_full(parent, what, needed, free)
    tmp = parent / f".tmp-{target.name}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        write(tmp)
    except (OSError, RuntimeError) as err:
        shutil.rmtree(tmp, ignore_errors=True)
        free = free_bytes(parent)
        if free < needed:
            raise _disk_full(parent, what, needed, free) from err
        raise
    except BaseException:  # Ctrl-C: no half-written folder is left behind
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _replace_folder(tmp, target)


def _replace_folder(tmp: Path, target: Path) -> None:
    """Rename ``tmp`` to ``target``; two renames, so that at no moment neither folder is there."""
    if target.exists():
        old = target.parent / f".old-{target.name}"
        if old.exists():
            shutil.rmtree(old)
        target.rename(old)
        tmp.rename(target)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(target)


def rng_state() -> dict:
    """The global random state of torch, numpy and Python."""
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def set_rng_state(state: Mapping) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


def save_checkpoint(
    folder: Path,
    step: int,
    optimizer: torch.optim.Optimizer,
    wall_time_s: float,
    write_files: Callable[[Path], None] | None = None,
    needed: int = 0,
    extra: Mapping | None = None,
) -> Path:
    """Write a checkpoint folder atomically: the trainer's files and :data:`STATE_FILE`.

    Args:
        folder: The checkpoint folder (replaced if it exists).
        step: Steps done.
        optimizer: Its state is saved.
        wall_time_s: Training time so far.
        write_files: ``write_files(tmp)`` writes the trainer's own files (weights, processors).
        needed: Bytes those files take (for the free-space check).
        extra: More entries of the state file (the trainer's own random generators, an identity).

    Returns:
        ``folder``.

    Raises:
        DiskFullError: The disk has too little free space; earlier checkpoints are untouched.
    """
    state = {
        "step": int(step),
        "optimizer": optimizer.state_dict(),
        "rng": rng_state(),
        "wall_time_s": float(wall_time_s),
        **(extra or {}),
    }

    def write(tmp: Path) -> None:
        if write_files is not None:
            write_files(tmp)
        torch.save(state, tmp / STATE_FILE)

    write_folder_atomically(folder, f"checkpoint {step}", needed + tensor_bytes(state["optimizer"]), write)
    return folder


def latest_checkpoint(root: str | Path) -> Path | None:
    """The newest complete checkpoint folder under ``root`` (``<root>/<step>/`` with its state file)."""
    root = Path(root)
    if not root.is_dir():
        return None
    done = [p for p in root.iterdir() if p.is_dir() and p.name.isdigit() and (p / STATE_FILE).is_file()]
    return max(done, key=lambda p: int(p.name)) if done else None


def restore(folder: Path, optimizer: torch.optim.Optimizer, fix: str, device: str = "cpu") -> dict:
    """Load the optimiser and the global random state of a checkpoint folder; return its state.

    Raises:
        uaf_mini.utils.files.DamagedFileError: The state file cannot be read (one line naming it).
    """
    with reading(folder / STATE_FILE, fix):
        state = torch.load(folder / STATE_FILE, weights_only=False, map_location=device)
        optimizer.load_state_dict(state["optimizer"])
        set_rng_state(state["rng"])
        state["step"], state["wall_time_s"] = int(state["step"]), float(state["wall_time_s"])
    return state


def restore_policy(folder: Path, policy, optimizer: torch.optim.Optimizer, device: str) -> dict:
    """Resume a policy (ACT, or a Diffusion Policy) from a checkpoint folder: weights, optimiser and
    random state.

    Returns:
        The checkpoint's state (``step``, ``wall_time_s`` and the trainer's own entries).
    """
    from uaf_mini.learn.backbone_norm import load_into_trainable
    from uaf_mini.learn.policy import checkpoint_policy_class

    fix = (
        f"the checkpoint is damaged: delete {folder} to resume from the checkpoint before it, "
        "or train into another --out"
    )
    cls = checkpoint_policy_class(folder, fix)
    with reading(folder / "model.safetensors", fix):
        loaded = cls.from_pretrained(folder)
        load_into_trainable(policy, loaded.state_dict())
    del loaded
    return restore(folder, optimizer, fix, device)


def save_policy_files(directory: Path, policy, pre, post) -> None:
    """Write an ACT policy and its processors as lerobot reloads them.

    Trained BatchNorm layers are written as lerobot's ``FrozenBatchNorm2d`` with
    their running statistics, so plain ``ACTPolicy.from_pretrained`` reloads it.
    """
    from uaf_mini.learn.backbone_norm import frozen_batchnorm

    with frozen_batchnorm(policy):
        policy.save_pretrained(directory)
    pre.save_pretrained(directory)
    post.save_pretrained(directory)
