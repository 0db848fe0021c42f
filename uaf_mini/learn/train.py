"""Training one augmented-ACT policy: ``uaf train`` and :func:`train_policy`.

A plain PyTorch loop over lerobot's ``ACTPolicy`` with lerobot's pre- and
post-processors. The data come from the masked view of the master dataset
(:class:`uaf_mini.learn.loader.MaskedDataset`), so every configuration trains on the
same frames and validates on the same held-out episodes.

A run folder looks like this::

    <out>/
      run.json              what was trained (policy, dataset, scale, seed, preset, split)
      log.csv               one row per log interval (see LOG_COLUMNS)
      summary.json          totals, written when the run finishes
      checkpoints/000250/   lerobot policy + processors + training_state.pt
      final/                lerobot policy + processors of the last step

Determinism: the batch order is a function of ``(seed, step)`` only, and the
torch RNG state (dropout, CVAE sampling) is stored in every checkpoint, so a
resumed run reaches the same weights as an uninterrupted one on the same
machine with the same number of threads.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import random
import shutil
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.ablation.masking import as_config, policy_image_size, split_episodes
from uaf_mini.ablation.naming import TABLE_I_POLICIES, TABLE_I_RUNS
from uaf_mini.learn.backbone_norm import frozen_batchnorm, has_trainable_batchnorm, load_into_trainable
from uaf_mini.learn.loader import MaskedDataset
from uaf_mini.learn.policy import (
    act_config,
    build_policy,
    count_parameters,
    gradient_step,
    make_optimizer,
    set_torch_threads,
    token_count,
    write_sensor_file,
)
from uaf_mini.learn.presets import (
    PRESET_FLAGS,
    ActPreset,
    add_preset_flags,
    flag_help,
    get_preset,
    upgrade_preset_dict,
)
from uaf_mini.scale import get_scale
from uaf_mini.utils.files import DamagedFileError, read_json, reading

logger = logging.getLogger(__name__)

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
STATE_FILE = "training_state.pt"


@dataclass(frozen=True)
class TrainResult:
    """What :func:`train_policy` returns.

    Attributes:
        run_dir: The run folder.
        final_dir: Folder of the final policy (loads with lerobot alone).
        steps: Gradient steps done in total.
        wall_time_s: Training wall-clock time over all sessions of the run.
        final_l1: Training L1 of the last log interval.
        final_val_l1: Last validation L1 (``nan`` without validation episodes).
        log_csv: Path of the CSV log.
        summary: The contents of ``summary.json``.
    """

    run_dir: Path
    final_dir: Path
    steps: int
    wall_time_s: float
    final_l1: float
    final_val_l1: float
    log_csv: Path
    summary: dict


# ------------------------------------------------------------- data order
def batch_rows(train_rows: np.ndarray, batch_size: int, seed: int, step: int) -> np.ndarray:
    """Return the rows of the batch used at ``step`` (0-based).

    Each epoch is a fresh permutation drawn from ``(seed, epoch)``; incomplete
    tail batches are dropped. Only ``step`` is needed to continue, which makes
    resuming exact.
    """
    per_epoch = len(train_rows) // batch_size
    if per_epoch == 0:
        raise ValueError(
            f"the training episodes hold {len(train_rows)} frames, fewer than one batch of {batch_size}"
        )
    epoch, k = divmod(step, per_epoch)
    g = torch.Generator().manual_seed(int(seed) * 1_000_003 + epoch)
    perm = torch.randperm(len(train_rows), generator=g).numpy()
    return train_rows[perm[k * batch_size : (k + 1) * batch_size]]


# ------------------------------------------------------------- checkpoints
def _save_lerobot(directory: Path, policy, pre, post, cfg, extra: dict) -> None:
    # Trained BatchNorm layers are written as lerobot's FrozenBatchNorm2d with
    # their running statistics, so plain ACTPolicy.from_pretrained reloads it.
    with frozen_batchnorm(policy):
        policy.save_pretrained(directory)
    pre.save_pretrained(directory)
    post.save_pretrained(directory)
    write_sensor_file(directory, cfg, extra)


def _rng_state() -> dict:
    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "python": random.getstate(),
    }


def _set_rng_state(state: dict) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


class DiskFullError(OSError):
    """Not enough free disk space to write a checkpoint or the final policy."""


def _tensor_bytes(obj) -> int:
    if isinstance(obj, torch.Tensor):
        return obj.numel() * obj.element_size()
    if isinstance(obj, dict):
        return sum(_tensor_bytes(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(_tensor_bytes(v) for v in obj)
    return 0


def _free_bytes(directory: Path) -> int:
    return shutil.disk_usage(directory).free


def _disk_full(directory: Path, what: str, needed: int, free: int) -> DiskFullError:
    return DiskFullError(
        f"not enough disk space to write {what} in {directory}: it needs about "
        f"{needed / 1e6:.0f} MB and {free / 1e6:.0f} MB are free. Free some space (or train into an "
        "--out folder on another disk) and rerun with --resume; everything saved before is kept."
    )


def _write_atomically(target: Path, what: str, needed: int, write: Callable[[Path], None]) -> None:
    """Write a folder through ``write(tmp)`` into a temporary sibling, then rename it to ``target``.

    The free space is checked first (``needed`` bytes plus a margin). On any
    failure the temporary folder is removed and ``target`` is left as it was; a
    failure while the disk is (nearly) full is reported as :class:`DiskFullError`
    instead of torch's terse "unexpected pos" or "file write failed".
    """
    parent = target.parent
    parent.mkdir(parents=True, exist_ok=True)
    needed = int(needed * 1.05) + 8_000_000  # processors, configs, zip headers
    free = _free_bytes(parent)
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
        free = _free_bytes(parent)
        if free < needed:
            raise _disk_full(parent, what, needed, free) from err
        raise
    except BaseException:  # Ctrl-C: no half-written folder is left behind
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if target.exists():  # two renames: at no moment is neither the old nor the new folder there
        old = parent / f".old-{target.name}"
        if old.exists():
            shutil.rmtree(old)
        target.rename(old)
        tmp.rename(target)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(target)


def save_checkpoint(
    run_dir: Path, step: int, policy, pre, post, optimizer, cfg, wall_time_s: float, extra: dict
) -> Path:
    """Write ``checkpoints/<step>`` atomically (temporary folder, then rename).

    Raises:
        DiskFullError: the disk has too little free space; earlier checkpoints are untouched.
    """
    final = run_dir / "checkpoints" / f"{step:06d}"
    state = {
        "step": step,
        "optimizer": optimizer.state_dict(),
        "rng": _rng_state(),
        "wall_time_s": wall_time_s,
    }

    def write(tmp: Path) -> None:
        _save_lerobot(tmp, policy, pre, post, cfg, extra)
        torch.save(state, tmp / STATE_FILE)

    needed = _tensor_bytes(policy.state_dict()) + _tensor_bytes(state["optimizer"])
    _write_atomically(final, f"checkpoint {step}", needed, write)
    return final


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """Return the newest complete checkpoint folder of a run, or ``None``."""
    root = Path(run_dir) / "checkpoints"
    if not root.is_dir():
        return None
    done = [p for p in root.iterdir() if p.is_dir() and p.name.isdigit() and (p / STATE_FILE).is_file()]
    return max(done, key=lambda p: int(p.name)) if done else None


# ------------------------------------------------------------------- log
class _CsvLog:
    def __init__(self, path: Path, keep_until_step: int | None) -> None:
        self.path = path
        rows = []
        if keep_until_step is not None and path.is_file():
            with path.open() as f:
                rows = [r for r in csv.DictReader(f) if int(r["step"]) <= keep_until_step]
        with path.open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=LOG_COLUMNS)
            w.writeheader()
            w.writerows(rows)
        self.rows = rows

    def write(self, row: dict) -> None:
        row = {k: row.get(k, "") for k in LOG_COLUMNS}
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=LOG_COLUMNS).writerow(row)
        self.rows.append(row)


def read_log(run_dir: str | Path):
    """Return a run's ``log.csv`` as a pandas DataFrame."""
    import pandas as pd

    return pd.read_csv(Path(run_dir) / "log.csv")


# ------------------------------------------------------------------ train
@torch.no_grad()
def validation_l1(
    policy, pre, dataset: MaskedDataset, rows: np.ndarray, batch_size: int, features=None
) -> float:
    """Mean L1 over ``rows`` in eval mode (no dropout, zero latent, no RNG use).

    ``features`` (a :class:`uaf_mini.learn.encoder.FeatureCache`) supplies cached
    image maps in place of the images.
    """
    was_training = policy.training
    policy.eval()
    total, n = 0.0, 0
    for s in range(0, len(rows), batch_size):
        batch = _batch(pre, dataset, rows[s : s + batch_size], features)
        with _maybe_cached(policy, features):
            _, info = policy.forward(batch)
        k = len(rows[s : s + batch_size])
        total += float(info["l1_loss"]) * k
        n += k
    policy.train(was_training)
    return total / max(n, 1)


def _batch(pre, dataset: MaskedDataset, rows, features) -> dict:
    """A pre-processed batch; with a feature cache, the cached maps stand in for the images."""
    batch = pre(dataset.get_batch(rows))
    if features is not None:  # on the device the pre-processor moved the batch to
        device = batch[layout.STATE_KEY].device
        batch.update({k: v.to(device) for k, v in features.lookup(rows).items()})
    return batch


def _maybe_cached(policy, features):
    from contextlib import nullcontext

    if features is None:
        return nullcontext()
    from uaf_mini.learn.encoder import cached_backbone

    return cached_backbone(policy)


#: Preset fields that may differ on resume: a run can be extended to more steps.
RESUMABLE_FIELDS = ("steps",)


def run_identity(
    policy: str, dataset_root: Path, scale: str, seed: int, preset: ActPreset, encoder: dict | None = None
) -> dict:
    """What must be equal for ``--resume`` to continue a run (the whole preset but ``steps``, the encoder)."""
    fixed = {k: v for k, v in preset.to_dict().items() if k not in RESUMABLE_FIELDS}
    identity = {
        "policy": policy,
        "dataset": str(Path(dataset_root).resolve()),
        "scale": scale,
        "seed": int(seed),
        "preset_fixed": fixed,
        "encoder": encoder,  # None: end to end
    }
    return identity


def _check_run_dir(run_dir: Path, resume: bool, identity: dict) -> dict | None:
    """Refuse to overwrite; on resume, check the run matches. Returns run.json or None."""
    if run_dir.exists() and not run_dir.is_dir():
        raise FileExistsError(f"--out {run_dir} is a file; give a folder for the training run")
    run_json = run_dir / "run.json"
    if resume:
        if not run_json.is_file():
            if run_dir.exists() and any(run_dir.iterdir()):
                raise FileExistsError(f"{run_dir} is not a uaf training run (no run.json); cannot resume")
            return None
        info = read_json(run_json, f"restore it, or start the run again in another --out than {run_dir}")
        if "preset_fixed" not in info and "preset" in info:  # runs written before preset_fixed existed
            info["preset_fixed"] = {k: v for k, v in info["preset"].items() if k not in RESUMABLE_FIELDS}
        if isinstance(info.get("preset_fixed"), dict):  # runs written before the fields took lerobot's names
            info["preset_fixed"] = upgrade_preset_dict(info["preset_fixed"])
        diff = {k: (info.get(k), v) for k, v in identity.items() if info.get(k) != v}
        if "preset_fixed" in diff:
            a, b = diff.pop("preset_fixed")
            a, b = a or {}, b or {}
            for k in sorted(set(a) | set(b)):
                if a.get(k) != b.get(k):
                    diff[f"preset.{k}"] = (a.get(k), b.get(k))
        if diff:
            desc = ", ".join(f"{k}: run has {a!r}, asked {b!r}" for k, (a, b) in diff.items())
            raise ValueError(f"cannot resume {run_dir}: it was started with different settings ({desc})")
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


def train_policy(
    policy_name: str,
    dataset_root: str | Path,
    out_dir: str | Path,
    scale: str | None = None,
    seed: int = 0,
    steps: int | None = None,
    resume: bool = False,
    *,
    preset: ActPreset | None = None,
    overrides: dict[str, Any] | None = None,
    threads: int | None = None,
    progress: bool = True,
    verbose: bool = True,
    callback: Callable[[int, dict], None] | None = None,
    device: str = "cpu",
    encoder: str | Path | None = None,
) -> TrainResult:
    """Train one policy of the ablation on the master dataset.

    Args:
        policy_name: Policy name of the grammar, e.g. ``"WA-P"``.
        dataset_root: Root folder of the master LeRobotDataset.
        out_dir: Run folder; must be absent or empty unless ``resume``.
        scale: ``smoke``, ``course`` or ``paper`` (``None`` reads ``UAF_SCALE``).
        seed: Seed of initialisation, data order and episode split.
        steps: Gradient steps (default: the preset's).
        resume: Continue from the newest checkpoint in ``out_dir``.
        preset: Use this preset instead of the scale's.
        overrides: Preset fields to replace (e.g. ``{"batch_size": 4}``).
        threads: Torch threads (default: :func:`uaf_mini.learn.policy.set_torch_threads`).
        progress: Show a tqdm progress bar.
        verbose: Print what is being trained.
        callback: Called as ``callback(step, info)`` after every step
            (``step`` counts finished steps); may raise ``KeyboardInterrupt``
            to stop the run like Ctrl-C.
        device: Torch device (``auto``: a GPU if there is one). A run started
            on one device can be resumed on another.
        encoder: A trained encoder folder (:mod:`uaf_mini.learn.encoder`): the
            backbone is that frozen encoder, and training reads its cached
            ``layer4`` maps instead of the images (lever (a) of the course
            recipe). ``None``: end to end.

    Returns:
        A :class:`TrainResult`.

    Raises:
        FileExistsError: ``out_dir`` holds something and ``resume`` is false.
        ValueError: Malformed policy name, a stream missing from the dataset,
            or a resume with different settings.
        KeyboardInterrupt: On Ctrl-C; the newest checkpoint is kept.
    """
    t = _prepare(
        policy_name,
        dataset_root,
        out_dir,
        scale,
        seed,
        steps,
        resume,
        preset,
        overrides,
        threads,
        device,
        verbose,
        encoder,
    )
    _build(t)
    _resume(t, resume, verbose)
    _write_run_info(t, verbose)
    _loop(t, progress, callback)
    return _finish(t, verbose)


@dataclass
class _Session:
    """Everything one call of :func:`train_policy` works with, filled in stage by stage."""

    cfg: Any
    sc: Any
    p: ActPreset
    seed: int
    dataset_root: Path
    run_dir: Path
    identity: dict
    prev: dict | None
    n_threads: int
    device: str
    meta: Any = None
    split: Any = None
    image_size: Any = None
    policy_config: Any = None
    data: Any = None
    train_rows: Any = None
    val_rows_all: Any = None
    val_rows: Any = None
    per_epoch: int = 0
    recording: dict = field(default_factory=dict)
    sensor_extra: dict = field(default_factory=dict)
    policy: Any = None
    pre: Any = None
    post: Any = None
    optimizer: Any = None
    backbone_pretrained: bool = False
    trainable_bn: bool = False
    start_step: int = 0
    wall_before: float = 0.0
    ckpt: Path | None = None
    run_info: dict = field(default_factory=dict)
    log: Any = None
    step: int = 0
    wall: float = 0.0
    encoder_dir: Path | None = None
    features: Any = None


def _prepare(
    policy_name,
    dataset_root,
    out_dir,
    scale,
    seed,
    steps,
    resume,
    preset,
    overrides,
    threads,
    device,
    verbose,
    encoder=None,
) -> _Session:
    """Settings, run folder and data: everything that can fail before a model is built."""
    cfg = as_config(policy_name)
    sc = get_scale(scale)
    # None means "keep the preset's value"; "off" switches an optional field off.
    overrides = {k: (None if v == "off" else v) for k, v in (overrides or {}).items() if v is not None}
    if steps is not None:
        overrides["steps"] = int(steps)
    unknown = set(overrides) - set(ActPreset.__dataclass_fields__)
    if unknown:
        raise ValueError(f"unknown preset field(s) {sorted(unknown)}")
    p = replace(
        preset if preset is not None else get_preset(sc, cached_maps=encoder is not None), **overrides
    )
    dataset_root = Path(dataset_root)
    run_dir = Path(out_dir)
    enc_id = None
    if encoder is not None:
        from uaf_mini.learn.encoder import read_info

        enc_info = read_info(encoder)
        enc_id = {"dir": str(Path(encoder).resolve()), "backbone_sha256": enc_info["backbone_sha256"]}
    identity = run_identity(str(cfg), dataset_root, sc.name, seed, p, enc_id)
    prev = _check_run_dir(run_dir, resume, identity)
    last = latest_checkpoint(run_dir) if resume else None
    if last is not None and p.steps < int(last.name):  # before any data or model is loaded
        raise _fewer_steps(run_dir, int(last.name), p.steps)
    if threads is None and prev is not None and prev.get("threads"):
        threads = int(prev["threads"])  # same thread count as before: same floating-point reductions
    n_threads = set_torch_threads(threads)

    # Data first: a missing stream fails here, before any model is built.
    from lerobot.datasets import LeRobotDatasetMetadata

    if not (dataset_root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"no LeRobotDataset at {dataset_root} (meta/info.json is missing)")
    from uaf_mini.dataset.integrity import require_consistent

    require_consistent(dataset_root)  # fewer frames or files than the metadata says: refuse, naming what
    meta = LeRobotDatasetMetadata(f"local/{dataset_root.name}", root=dataset_root)
    from uaf_mini.ablation.masking import check_streams

    check_streams(cfg, meta.features, where=f"the dataset at {dataset_root}")
    split = split_episodes(meta.total_episodes, p.val_fraction, seed)
    lengths = dict(zip(meta.episodes["episode_index"], meta.episodes["length"]))
    train_frames = sum(int(lengths.get(e, 0)) for e in split.train)
    if train_frames < p.batch_size:  # before the frames are loaded
        raise ValueError(
            f"the {len(split.train)} training episode(s) of {dataset_root} hold {train_frames} frames, fewer "
            f"than one batch of {p.batch_size}; pass a --batch-size of at most {train_frames}"
        )
    image_size = policy_image_size(meta.features, p.image_downsample)

    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)
    from uaf_mini.utils.arguments import resolve_device

    dev = resolve_device(device)
    t = _Session(cfg, sc, p, int(seed), dataset_root, run_dir, identity, prev, n_threads, dev)
    t.meta, t.split, t.image_size = meta, split, image_size
    t.policy_config = act_config(cfg, sc, features=meta.features, preset=p, device=t.device)
    delta = {layout.ACTION_KEY: [i / meta.fps for i in t.policy_config.action_delta_indices]}
    t.data = MaskedDataset(
        dataset_root,
        cfg,
        delta_timestamps=delta,
        verbose=verbose,
        image_size=image_size,
        images=encoder is None,
    )
    if encoder is not None:
        from uaf_mini.learn.encoder import FeatureCache

        seen = tuple(image_size or meta.features[cfg.image_keys[0]]["shape"][:2])
        if tuple(enc_info["image_size"]) != seen:
            raise ValueError(
                f"the encoder in {encoder} was trained at {enc_info['image_size']} pixels, the policy sees "
                f"{list(seen)}; train the encoder with the preset's image_downsample"
            )
        t.encoder_dir = Path(encoder)
        t.features = FeatureCache(encoder, cfg.image_keys, t.data._index.numpy())
        if verbose:
            from uaf_mini.learn.loader import human_bytes

            logger.info(
                f"[train] {cfg}: frozen encoder {encoder}; cached maps of {len(cfg.image_keys)} camera(s) "
                f"= {human_bytes(t.features.nbytes)}"
            )
    t.train_rows = t.data.rows_of_episodes(split.train)
    t.val_rows_all = t.data.rows_of_episodes(split.val)
    vperm = np.random.default_rng(seed).permutation(len(t.val_rows_all))
    t.val_rows = np.sort(t.val_rows_all[vperm[: p.val_batches * p.batch_size]])
    t.per_epoch = len(t.train_rows) // p.batch_size
    if t.per_epoch == 0:
        raise ValueError(f"{len(t.train_rows)} training frames are fewer than one batch of {p.batch_size}")
    return t


def _build(t: _Session) -> None:
    """The policy, its processors and the optimiser; the sensor file's contents."""
    t.backbone_pretrained = t.policy_config.pretrained_backbone_weights is not None
    norm = "frozen" if t.encoder_dir is not None else t.p.backbone_norm
    t.policy, t.pre, t.post = build_policy(t.policy_config, t.data.stats, backbone_norm=norm)
    if t.encoder_dir is not None:
        from uaf_mini.learn.encoder import use_encoder

        use_encoder(t.policy, t.encoder_dir)
    t.policy.to(t.device)
    t.trainable_bn = has_trainable_batchnorm(t.policy)
    t.optimizer = make_optimizer(t.policy)
    from uaf_mini.dataset.metadata import recording_info

    t.recording = recording = recording_info(t.dataset_root)
    if recording.get("scale") and recording["scale"] != t.sc.name:
        msg = (
            f"the dataset at {t.dataset_root} was recorded at scale '{recording['scale']}' but is trained "
            f"with the '{t.sc.name}' preset; pass --scale {recording['scale']} to match"
        )
        warnings.warn(msg, stacklevel=3)
        logger.warning("[train] warning: %s", msg)
    cfg, meta = t.cfg, t.meta
    t.sensor_extra = {
        "scale": t.sc.name,
        "seed": t.seed,
        "image_size": list(t.image_size) if t.image_size else None,
        # What the simulator must match at evaluation (checked by uaf eval).
        "task": recording.get("task"),
        "dataset_image_size": list(meta.features[cfg.image_keys[0]]["shape"][:2]) if cfg.image_keys else None,
        "fps": int(meta.fps),
        "n_cans": recording.get("n_cans") if recording.get("task") == "sort_cans" else None,
    }


def _resume(t: _Session, resume: bool, verbose: bool) -> None:
    """Load the newest checkpoint of the run (weights, optimiser, random state), if resuming."""
    t.ckpt = latest_checkpoint(t.run_dir) if resume else None
    if t.ckpt is not None:
        from lerobot.policies.act import ACTPolicy

        fix = (
            f"the checkpoint is damaged: delete {t.ckpt} to resume from the checkpoint before it, "
            "or train into another --out"
        )
        read_json(t.ckpt / "config.json", fix)
        with reading(t.ckpt / "model.safetensors", fix):
            loaded = ACTPolicy.from_pretrained(t.ckpt)
            load_into_trainable(t.policy, loaded.state_dict())
        del loaded
        with reading(t.ckpt / STATE_FILE, fix):
            state = torch.load(t.ckpt / STATE_FILE, weights_only=False, map_location=t.device)
            t.optimizer.load_state_dict(state["optimizer"])
            _set_rng_state(state["rng"])
            t.start_step, t.wall_before = int(state["step"]), float(state["wall_time_s"])
        if t.p.steps < t.start_step:
            raise _fewer_steps(t.run_dir, t.start_step, t.p.steps)
        if verbose:
            logger.info(f"[train] resuming {t.cfg} from {t.ckpt} (step {t.start_step})")
    elif resume and verbose:
        logger.info(f"[train] no checkpoint in {t.run_dir}; starting {t.cfg} from scratch")


def _fewer_steps(run_dir: Path, done: int, steps: int) -> ValueError:
    return ValueError(
        f"{run_dir} has already trained {done} steps; --steps {steps} is fewer. "
        f"Pass --steps {done} or more to continue it, or another --out for a new run"
    )


def _write_run_info(t: _Session, verbose: bool) -> None:
    """``run.json`` (the run's identity and sizes) and the CSV log, continued on resume."""
    cfg, meta, p = t.cfg, t.meta, t.p
    t.run_dir.mkdir(parents=True, exist_ok=True)
    params = count_parameters(t.policy)
    tokens = token_count(t.policy.config)
    t.run_info = {
        **t.identity,
        "description": cfg.describe(),
        "cameras": list(cfg.cameras),
        "state_dim": cfg.state_dim,
        "state_names": list(cfg.state_names),
        "n_episodes": meta.total_episodes,
        "split": asdict(t.split),
        "train_frames": int(len(t.train_rows)),
        "val_frames": int(len(t.val_rows_all)),
        "fps": int(meta.fps),
        "image_size": list(t.image_size or meta.features[cfg.image_keys[0]]["shape"][:2]),
        "preset": p.to_dict(),
        "parameters": params,
        "tokens": tokens["total"],
        "backbone_pretrained": t.backbone_pretrained if t.prev is None else t.prev.get("backbone_pretrained"),
        "backbone_norm_trained": t.trainable_bn,
        "threads": t.n_threads,
        "device": t.device,
        "torch": torch.__version__,
        "dataset_sim_fingerprint": t.recording.get("sim_fingerprint"),
    }
    (t.run_dir / "run.json").write_text(json.dumps(t.run_info, indent=2))
    t.log = _CsvLog(t.run_dir / "log.csv", keep_until_step=t.start_step if t.ckpt is not None else None)
    if verbose:
        logger.info(
            f"[train] {cfg} ({cfg.describe()}): state {cfg.state_dim}, {len(cfg.cameras)} camera(s), "
            f"{tokens['total']} tokens, {params['total'] / 1e6:.2f} M parameters; "
            f"{len(t.train_rows)} train / {len(t.val_rows_all)} val frames; "
            f"steps {t.start_step}->{p.steps}, batch {p.batch_size}, {t.n_threads} thread(s)",
        )


def _loop(t: _Session, progress: bool, callback) -> None:
    """The gradient steps, with logging, validation and checkpoints; Ctrl-C keeps the newest checkpoint."""
    from tqdm import tqdm

    p, policy, optimizer = t.p, t.policy, t.optimizer
    policy.train()
    acc = {"loss": 0.0, "l1": 0.0, "kl": 0.0, "n": 0, "data_s": 0.0, "step_s": 0.0}
    last_val = float("nan")
    session_start = time.perf_counter()
    step = t.start_step
    bar = tqdm(
        total=p.steps, initial=t.start_step, desc=f"train {t.cfg}", disable=not progress, dynamic_ncols=True
    )
    try:
        while step < p.steps:
            t0 = time.perf_counter()
            batch = _batch(t.pre, t.data, batch_rows(t.train_rows, p.batch_size, t.seed, step), t.features)
            t1 = time.perf_counter()
            with _maybe_cached(policy, t.features):
                loss, info = gradient_step(policy, optimizer, batch, p.grad_clip)
            t2 = time.perf_counter()
            step += 1
            acc["loss"] += float(loss.detach())
            acc["l1"] += float(info["l1_loss"])
            acc["kl"] += float(info.get("kld_loss", 0.0))
            acc["n"] += 1
            acc["data_s"] += t1 - t0
            acc["step_s"] += t2 - t0
            bar.update(1)
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}", l1=f"{float(info['l1_loss']):.3f}")
            do_val = len(t.val_rows) > 0 and (step % p.val_every == 0 or step == p.steps)
            if do_val:
                last_val = validation_l1(policy, t.pre, t.data, t.val_rows, p.batch_size, t.features)
            if step % p.log_every == 0 or step == p.steps or do_val:
                n = max(acc["n"], 1)
                t.log.write(
                    {
                        "step": step,
                        "epoch": f"{step / t.per_epoch:.3f}",
                        "loss": f"{acc['loss'] / n:.6g}",
                        "l1": f"{acc['l1'] / n:.6g}",
                        "kl": f"{acc['kl'] / n:.6g}",
                        "lr": f"{optimizer.param_groups[0]['lr']:.3g}",
                        "samples_per_s": f"{acc['n'] * p.batch_size / max(acc['step_s'], 1e-9):.4g}",
                        "data_wait_frac": f"{acc['data_s'] / max(acc['step_s'], 1e-9):.4f}",
                        "wall_time_s": f"{t.wall_before + time.perf_counter() - session_start:.2f}",
                        "val_l1": f"{last_val:.6g}" if do_val else "",
                    }
                )
                acc = {k: 0.0 if k != "n" else 0 for k in acc}
            if step % p.checkpoint_every == 0 or step == p.steps:
                save_checkpoint(
                    t.run_dir,
                    step,
                    policy,
                    t.pre,
                    t.post,
                    optimizer,
                    t.cfg,
                    t.wall_before + time.perf_counter() - session_start,
                    t.sensor_extra,
                )
            if callback is not None:
                callback(step, {"loss": float(loss.detach()), **info})
    except KeyboardInterrupt:
        bar.close()
        last = latest_checkpoint(t.run_dir)
        where = f"the last checkpoint is {last}" if last else "no checkpoint was written yet"
        logger.warning(f"[train] interrupted at step {step}; {where}. Resume with --resume.")
        raise
    bar.close()
    t.step = step
    t.wall = t.wall_before + time.perf_counter() - session_start


def _finish(t: _Session, verbose: bool) -> TrainResult:
    """The final policy folder, ``summary.json`` with its manifest, and the result."""
    cfg, run_info, step, wall = t.cfg, t.run_info, t.step, t.wall
    final_dir = t.run_dir / "final"
    _write_atomically(
        final_dir,
        "the final policy",
        _tensor_bytes(t.policy.state_dict()),
        lambda tmp: _save_lerobot(tmp, t.policy, t.pre, t.post, cfg, t.sensor_extra),
    )

    rows = t.log.rows
    l1s = [float(r["l1"]) for r in rows if r["l1"] not in ("", None)]
    vals = [float(r["val_l1"]) for r in rows if r["val_l1"] not in ("", None)]
    waits = [float(r["data_wait_frac"]) for r in rows if r["data_wait_frac"] not in ("", None)]
    sps = [float(r["samples_per_s"]) for r in rows if r["samples_per_s"] not in ("", None)]
    summary = {
        **{k: run_info[k] for k in ("policy", "description", "scale", "seed", "state_dim", "tokens")},
        "n_cameras": len(cfg.cameras),
        "parameters": run_info["parameters"]["total"],
        "steps": step,
        "batch_size": t.p.batch_size,
        "wall_time_s": round(wall, 2),
        "wall_time_h": round(wall / 3600, 4),
        "mean_samples_per_s": round(float(np.mean(sps)), 3) if sps else None,
        "mean_data_wait_frac": round(float(np.mean(waits)), 5) if waits else None,
        "first_l1": l1s[0] if l1s else None,
        "final_l1": l1s[-1] if l1s else None,
        "final_val_l1": vals[-1] if vals else None,
        "backbone_pretrained": run_info["backbone_pretrained"],
        "backbone_norm_trained": t.trainable_bn,
        "encoder": run_info.get("encoder"),
        "final_dir": str(final_dir),
    }
    from uaf_mini.utils.manifest import command_line, make_manifest

    summary["manifest"] = make_manifest(
        command_line(prog="uaf"),
        t.sc.name,
        f"training seed {t.seed}; dataset {t.dataset_root}",
        wall,
        sim_fingerprint=t.recording.get("sim_fingerprint"),  # the data's: learning builds no scene
    )
    (t.run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    if verbose:
        logger.info(
            f"[train] {cfg}: {step} steps in {wall / 60:.1f} min; L1 {summary['first_l1']} -> "
            f"{summary['final_l1']}, val L1 {summary['final_val_l1']}; saved {final_dir}",
        )
    return TrainResult(
        run_dir=t.run_dir,
        final_dir=final_dir,
        steps=step,
        wall_time_s=wall,
        final_l1=float(l1s[-1]) if l1s else math.nan,
        final_val_l1=float(vals[-1]) if vals else math.nan,
        log_csv=t.run_dir / "log.csv",
        summary=summary,
    )


# -------------------------------------------------------------------- CLI
def dataset_task(dataset_root: str | Path) -> str | None:
    """The task a master dataset was recorded for (from ``meta/uaf_recording.json``), if known.

    Raises:
        uaf_mini.utils.files.DamagedFileError: That file exists but cannot be read.
    """
    from uaf_mini.dataset.metadata import recording_info

    return recording_info(dataset_root).get("task")


def policy_list(text: str, dataset_root: str | Path | None = None) -> list[str]:
    """Expand ``--policy``: a name, a comma list, or ``table-i``.

    ``table-i`` gives the Table I policies of the dataset's task (8 for
    ``sort_cans``, 7 for ``cube_in_box``); for a dataset of unknown task, all 11.
    """
    if text.strip().lower() in ("table-i", "table1", "all"):
        task = dataset_task(dataset_root) if dataset_root is not None else None
        return list(TABLE_I_RUNS[task]) if task in TABLE_I_RUNS else list(TABLE_I_POLICIES)
    return [t.strip() for t in text.split(",") if t.strip()]


def _policy_names(text: str, dataset_root: str | Path) -> list[str]:
    """``--policy`` expanded and checked: every name parses, none is listed twice (one line if not)."""
    names = policy_list(text, dataset_root)
    if not names:
        raise ValueError("--policy is empty; give a policy name such as A or WA-P, a comma list, or table-i")
    canonical = []
    for n in names:
        try:
            canonical.append(as_config(n).name)
        except ValueError as err:  # the grammar it appends is in uaf train --help
            first = str(err).splitlines()[0]
            raise ValueError(f"{first} (the policy-name grammar: uaf train --help)") from None
    twice = sorted({c for c in canonical if canonical.count(c) > 1})
    if twice:
        raise ValueError(f"--policy lists {', '.join(twice)} more than once; list each policy once")
    return names


def _check_dataset_arg(dataset: Path) -> dict:
    """``meta/info.json`` of ``--dataset``; one line naming the folder or the file if it is not a dataset."""
    info = dataset / "meta" / "info.json"
    if not info.is_file():
        what = (
            "does not exist"
            if not dataset.exists()
            else "is not a LeRobotDataset (meta/info.json is missing)"
        )
        raise FileNotFoundError(f"--dataset {dataset} {what}; record one with uaf record")
    doc = read_json(info, "restore the dataset or record it again")
    if not isinstance(doc.get("features"), dict):
        raise DamagedFileError(f"{info} lists no features; restore the dataset or record it again")
    return doc


def _privileged_cli(args) -> int:
    """``uaf train --policy privileged``: the vision-free diagnostic (:mod:`uaf_mini.learn.privileged`)."""
    from uaf_mini.learn.privileged import train_privileged
    from uaf_mini.utils.arguments import check_folder_arg

    given = [f for f, v in (("--encoder", args.encoder), ("--threads", args.threads)) if v is not None]
    given += [f for f, v in (("--device", args.device), ("--scale", args.scale)) if v is not None]
    given += ["--" + n.replace("_", "-") for n in PRESET_FLAGS if getattr(args, n, None) is not None]
    if given:
        raise ValueError(
            f"{', '.join(given)}: not a setting of the privileged diagnostic (it trains a fixed small ACT on "
            f"the CPU, see uaf_mini.learn.privileged); drop {'it' if len(given) == 1 else 'them'}"
        )
    if args.resume:
        raise ValueError("the privileged diagnostic trains in minutes and does not resume; drop --resume")
    dataset, out = Path(args.dataset), Path(args.out)
    _check_dataset_arg(dataset)
    task = dataset_task(dataset)
    if task not in (None, "cube_in_box"):
        raise ValueError(f"the privileged diagnostic exists for cube_in_box only; {dataset} holds {task}")
    from uaf_mini.dataset.metadata import EPISODE_META_FILE, load_episode_metadata

    with reading(dataset / EPISODE_META_FILE, "record the dataset again with uaf record"):
        episodes = load_episode_metadata(dataset)
    if not episodes or any("object_positions" not in m or "cube_yaw" not in m for m in episodes):
        raise ValueError(
            f"{dataset} has no cube poses in {EPISODE_META_FILE} (the privileged policy is given the cube's "
            "start pose); use a cube_in_box dataset recorded with uaf record"
        )
    check_folder_arg(out, "--out", "the training run")
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"--out {out} exists and is not empty; give a new or empty folder")
    from uaf_mini.utils.manifest import command_line

    s = train_privileged(
        dataset,
        out,
        seed=args.seed,
        steps=args.steps,
        progress=not args.no_progress,
        command=command_line(prog="uaf", argv=getattr(args, "argv", None)),
    )
    print(
        f"privileged: {s['steps']} steps in {s['wall_time_s'] / 60:.1f} min, L1 {s['first_l1']:.3f} -> "
        f"{s['final_l1']:.3f}, val L1 {s['final_val_l1']}; saved {out / 'final'}"
    )
    return 0


def _run_cli(args) -> int:
    from uaf_mini.utils.arguments import check_folder_arg

    if args.policy.strip() == "privileged":
        return _privileged_cli(args)
    dataset, out = Path(args.dataset), Path(args.out)
    names = _policy_names(args.policy, dataset)  # every check here comes before the first run trains
    get_scale(args.scale)
    info = _check_dataset_arg(dataset)
    from uaf_mini.ablation.masking import check_streams

    for n in names:
        check_streams(as_config(n), info["features"], where=f"the dataset at {dataset}")
    check_folder_arg(out, "--out", "the training run")
    if args.encoder is not None:
        from uaf_mini.learn.encoder import read_info

        read_info(args.encoder)
    overrides = {name: getattr(args, name) for name in PRESET_FLAGS if getattr(args, name, None) is not None}
    for name in names:
        run_dir = out if len(names) == 1 else out / as_config(name).name
        train_policy(
            name,
            dataset,
            run_dir,
            scale=args.scale,
            seed=args.seed,
            steps=args.steps,
            resume=args.resume,
            overrides=overrides,
            threads=args.threads,
            progress=not args.no_progress,
            device=args.device or "cpu",
            encoder=args.encoder,
        )
    return 0


def add_cli(subparsers) -> None:
    """Register ``uaf train`` on an ``argparse`` sub-parser collection."""
    from uaf_mini.ablation.naming import GRAMMAR
    from uaf_mini.utils.arguments import non_negative_int, positive_int, torch_device

    p = subparsers.add_parser(
        "train",
        help="train one augmented-ACT policy (or several) on a master dataset",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Train augmented-ACT policies of the sensor ablation on one master LeRobotDataset.\n"
            "--policy takes a policy name of the grammar below (A, WA-P, S_LWA-PV_AT_A, ...), a comma\n"
            "separated list, or 'table-i' for the Table I policies of the dataset's task (8 for\n"
            "sort_cans, 7 for cube_in_box; each run goes to OUT/<policy>)."
        ),
        epilog=GRAMMAR,
    )
    p.add_argument(
        "--policy",
        required=True,
        help="policy name, comma list, 'table-i', or 'privileged' (the vision-free diagnostic)",
    )
    p.add_argument("--dataset", required=True, help="root folder of the master LeRobotDataset")
    p.add_argument("--out", required=True, help="run folder (must not exist unless --resume)")
    p.add_argument("--scale", default=None, help="smoke | course | paper (default: $UAF_SCALE or course)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--steps", type=positive_int, default=None, help=flag_help("steps"))
    p.add_argument(
        "--threads", type=positive_int, default=None, help="torch threads (default: all cores, max 8)"
    )
    p.add_argument(
        "--device",
        type=torch_device,
        default=None,
        help="torch device: cpu, cuda, mps or auto (default: cpu)",
    )
    p.add_argument(
        "--encoder",
        default=None,
        help="a trained encoder folder (uaf encoder): its frozen backbone and cached maps are used",
    )
    g = p.add_argument_group(
        "preset fields", "override any field of the scale's ACT preset (uaf_mini.scale.Scale.act)"
    )
    add_preset_flags(g)
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_cli)
