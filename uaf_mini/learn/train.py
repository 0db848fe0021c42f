"""Training one augmented-ACT policy: ``uaf train`` and :func:`train_policy`.

lerobot's ``ACTPolicy`` with lerobot's pre- and post-processors, trained by the
one training engine (:mod:`uaf_mini.learn.engine`: step loop, log, checkpoints,
resume check). The data come from the masked view of the master dataset
(:class:`uaf_mini.learn.loader.MaskedDataset`), so every configuration trains on the
same frames and validates on the same held-out episodes. ``--policy privileged``
trains the vision-free diagnostic (:mod:`uaf_mini.learn.privileged`) through the
same engine and flags.

A run folder looks like this::

    <out>/
      run.json              what was trained (policy, dataset, scale, seed, preset, split)
      log.csv               one row per log interval (engine.LOG_COLUMNS, the same for every trainer)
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
import logging
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.ablation.masking import as_config, policy_image_size, split_episodes
from uaf_mini.ablation.naming import TABLE_I_POLICIES, TABLE_I_RUNS
from uaf_mini.learn import engine
from uaf_mini.learn.backbone_norm import has_trainable_batchnorm
from uaf_mini.learn.engine import (  # noqa: F401  (names of this module's API kept where they were)
    LOG_COLUMNS,
    RESUMABLE_FIELDS,
    STATE_FILE,
    DiskFullError,
    RunLog,
    check_run_dir,
    fewer_steps,
    read_log,
    resolve_preset,
    resume_threads,
    run_identity,
    save_policy_files,
    scale_warning,
    seed_everything,
    tensor_bytes,
    write_folder_atomically,
)
from uaf_mini.learn.loader import MaskedDataset
from uaf_mini.learn.policy import (
    act_config,
    build_policy,
    count_parameters,
    gradient_step,
    make_optimizer,
    token_count,
    write_sensor_file,
)
from uaf_mini.learn.presets import (
    PRESET_FLAGS,
    ActPreset,
    add_preset_flags,
    flag_help,
)
from uaf_mini.scale import get_scale
from uaf_mini.utils.files import DamagedFileError, read_json, reading, write_json_atomic

logger = logging.getLogger(__name__)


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
    save_policy_files(directory, policy, pre, post)
    write_sensor_file(directory, cfg, extra)


def save_checkpoint(
    run_dir: Path, step: int, policy, pre, post, optimizer, cfg, wall_time_s: float, extra: dict
) -> Path:
    """Write ``checkpoints/<step>`` atomically (:func:`uaf_mini.learn.engine.save_checkpoint`).

    Raises:
        DiskFullError: the disk has too little free space; earlier checkpoints are untouched.
    """
    return engine.save_checkpoint(
        run_dir / "checkpoints" / f"{step:06d}",
        step,
        optimizer,
        wall_time_s,
        lambda tmp: _save_lerobot(tmp, policy, pre, post, cfg, extra),
        tensor_bytes(policy.state_dict()),
    )


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """Return the newest complete checkpoint folder of a run, or ``None``."""
    return engine.latest_checkpoint(Path(run_dir) / "checkpoints")


# ------------------------------------------------------------------ train
@torch.no_grad()
def validation_l1(
    policy, pre, dataset: MaskedDataset, rows: np.ndarray, batch_size: int, features=None
) -> float:
    """Mean L1 over ``rows`` in eval mode (no dropout, zero latent, no RNG use).

    For a Diffusion Policy, the L1 of the executed part of chunks sampled from fixed noise
    (:func:`uaf_mini.learn.diffusion.validation_l1`). ``features`` (a
    :class:`uaf_mini.learn.encoder.FeatureCache`) supplies cached image maps in place of the images.
    """
    from uaf_mini.learn import diffusion

    if diffusion.is_diffusion(policy):
        batches = (
            _batch(pre, dataset, rows[s : s + batch_size], features) for s in range(0, len(rows), batch_size)
        )
        with _maybe_cached(policy, features):
            return diffusion.validation_l1(policy, batches, seed=0)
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
    from uaf_mini.learn import diffusion
    from uaf_mini.learn.encoder import cached_backbone

    return diffusion.cached_backbone(policy) if diffusion.is_diffusion(policy) else cached_backbone(policy)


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
    episodes: int | None = None,
    policy_class: str = "act",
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
        episodes: Train on the first ``episodes`` episodes of the dataset only (its nested subsets
            make a data-scaling curve); the validation episodes are split off them. The
            normalisation statistics stay the whole dataset's (lerobot's ``stats.json``). ``None``:
            every episode.
        policy_class: ``act``, or ``diffusion`` (lerobot's, :mod:`uaf_mini.learn.diffusion`).

    Returns:
        A :class:`TrainResult`.

    Raises:
        FileExistsError: ``out_dir`` holds something and ``resume`` is false.
        ValueError: Malformed policy name, a stream missing from the dataset,
            or a resume with different settings.
        KeyboardInterrupt: On Ctrl-C; the newest checkpoint is kept.
    """
    t = _settings(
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
        encoder,
        episodes,
        policy_class,
    )
    _load_data(t, device, verbose)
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
    device: str = "cpu"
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
    encoder_info: dict | None = None
    features: Any = None
    episodes: int | None = None  # the first episodes of the dataset taken (None: all)
    policy_class: str = "act"
    schedule: Any = None  # a Diffusion Policy's learning-rate schedule


def _settings(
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
    encoder,
    episodes,
    policy_class="act",
) -> _Session:
    """Settings and run folder: what can fail before any data is loaded."""
    from uaf_mini.learn import diffusion

    diffusion.check_policy_class(policy_class)
    cfg = as_config(policy_name)
    sc = get_scale(scale)
    p = resolve_preset(sc, preset, overrides, steps, cached_maps=encoder is not None)
    if p.action_frame != "absolute":
        raise ValueError(
            f"--action-frame {p.action_frame}: implemented for the privileged rung only so far "
            "(uaf train --policy privileged); train this policy with --action-frame absolute"
        )
    dataset_root, run_dir = Path(dataset_root), Path(out_dir)
    enc_id = enc_info = None
    if encoder is not None:
        from uaf_mini.learn.encoder import read_info

        enc_info = read_info(encoder)
        enc_id = {"dir": str(Path(encoder).resolve()), "backbone_sha256": enc_info["backbone_sha256"]}
    identity = run_identity(str(cfg), dataset_root, sc.name, seed, p, enc_id, episodes)
    if policy_class != "act":  # absent for ACT, as in the runs written before the flag
        if not cfg.cameras:
            raise ValueError(f"the Diffusion Policy here needs a camera; {cfg} sees none")
        identity |= diffusion.run_settings(sc.diffusion)
    prev = check_run_dir(run_dir, resume, identity)
    last = latest_checkpoint(run_dir) if resume else None
    if last is not None and p.steps < int(last.name):  # before any data or model is loaded
        raise fewer_steps(run_dir, int(last.name), p.steps)
    t = _Session(cfg, sc, p, int(seed), dataset_root, run_dir, identity, prev, resume_threads(threads, prev))
    t.episodes, t.policy_class = episodes, policy_class
    if encoder is not None:
        t.encoder_dir, t.encoder_info = Path(encoder), enc_info
    return t


def open_dataset(dataset_root: Path):
    """lerobot's metadata of a master dataset, after checking that its files agree with it."""
    from lerobot.datasets import LeRobotDatasetMetadata

    from uaf_mini.dataset.integrity import require_consistent

    if not (dataset_root / "meta" / "info.json").is_file():
        raise FileNotFoundError(f"no LeRobotDataset at {dataset_root} (meta/info.json is missing)")
    require_consistent(dataset_root)  # fewer frames or files than the metadata says: refuse, naming what
    return LeRobotDatasetMetadata(f"local/{dataset_root.name}", root=dataset_root)


def _load_data(t: _Session, device: str, verbose: bool) -> None:
    """The dataset, its split and the masked view: a missing stream fails here, before any model is built."""
    from uaf_mini.ablation.masking import check_streams
    from uaf_mini.utils.arguments import resolve_device

    cfg, p, meta = t.cfg, t.p, open_dataset(t.dataset_root)
    check_streams(cfg, meta.features, where=f"the dataset at {t.dataset_root}")
    n_episodes = engine.first_episodes(meta.total_episodes, t.episodes, t.dataset_root)
    split = split_episodes(n_episodes, p.val_fraction, t.seed)
    lengths = dict(zip(meta.episodes["episode_index"], meta.episodes["length"]))
    train_frames = sum(int(lengths.get(e, 0)) for e in split.train)
    if train_frames < p.batch_size:  # before the frames are loaded
        raise ValueError(
            f"the {len(split.train)} training episode(s) of {t.dataset_root} hold {train_frames} frames, "
            f"fewer than one batch of {p.batch_size}; pass a --batch-size of at most {train_frames}"
        )
    t.meta, t.split, t.image_size = meta, split, policy_image_size(meta.features, p.image_downsample)
    seed_everything(t.seed)
    t.device = resolve_device(device)
    if t.policy_class == "diffusion":
        from uaf_mini.learn import diffusion

        t.policy_config = diffusion.diffusion_config(
            cfg, t.sc, meta.features, p, device=t.device, encoder=t.encoder_dir is not None
        )
    else:
        t.policy_config = act_config(cfg, t.sc, features=meta.features, preset=p, device=t.device)
    delta = {layout.ACTION_KEY: [i / meta.fps for i in t.policy_config.action_delta_indices]}
    t.data = MaskedDataset(
        t.dataset_root,
        cfg,
        delta_timestamps=delta,
        verbose=verbose,
        image_size=t.image_size,
        images=t.encoder_dir is None,
        episodes=None if t.episodes is None else range(n_episodes),
    )
    if t.encoder_dir is not None:
        _attach_feature_cache(t, verbose)
    _choose_rows(t)


def _attach_feature_cache(t: _Session, verbose: bool) -> None:
    """The encoder's cached maps of the policy's cameras, checked against the image size the policy sees."""
    from uaf_mini.learn.encoder import FeatureCache

    cfg, encoder = t.cfg, t.encoder_dir
    seen = tuple(t.image_size or t.meta.features[cfg.image_keys[0]]["shape"][:2])
    if tuple(t.encoder_info["image_size"]) != seen:
        raise ValueError(
            f"the encoder in {encoder} was trained at {t.encoder_info['image_size']} pixels, the policy sees "
            f"{list(seen)}; train the encoder with the preset's image_downsample"
        )
    t.features = FeatureCache(encoder, cfg.image_keys, t.data._index.numpy())
    if verbose:
        from uaf_mini.learn.loader import human_bytes

        logger.info(
            f"[train] {cfg}: frozen encoder {encoder}; cached maps of {len(cfg.image_keys)} camera(s) "
            f"= {human_bytes(t.features.nbytes)}"
        )


def _choose_rows(t: _Session) -> None:
    """The training rows, and the validation rows the run computes its validation loss on."""
    p = t.p
    t.train_rows = t.data.rows_of_episodes(t.split.train)
    t.val_rows_all = t.data.rows_of_episodes(t.split.val)
    vperm = np.random.default_rng(t.seed).permutation(len(t.val_rows_all))
    t.val_rows = np.sort(t.val_rows_all[vperm[: p.val_batches * p.batch_size]])
    t.per_epoch = len(t.train_rows) // p.batch_size
    if t.per_epoch == 0:
        raise ValueError(f"{len(t.train_rows)} training frames are fewer than one batch of {p.batch_size}")


def _build(t: _Session) -> None:
    """The policy, its processors and the optimiser; the sensor file's contents."""
    t.backbone_pretrained = t.policy_config.pretrained_backbone_weights is not None
    norm = "frozen" if t.encoder_dir is not None else t.p.backbone_norm
    if t.policy_class == "diffusion":
        from uaf_mini.learn import diffusion

        t.policy, t.pre, t.post = diffusion.build_policy(t.policy_config, t.data.stats)
        if t.encoder_dir is not None:
            diffusion.use_encoder(t.policy, t.encoder_dir)
    else:
        t.policy, t.pre, t.post = build_policy(t.policy_config, t.data.stats, backbone_norm=norm)
    if t.encoder_dir is not None and t.policy_class == "act":
        from uaf_mini.learn.encoder import use_encoder

        use_encoder(t.policy, t.encoder_dir)
    t.policy.to(t.device)
    t.trainable_bn = has_trainable_batchnorm(t.policy)
    t.optimizer = make_optimizer(t.policy)
    from uaf_mini.dataset.metadata import recording_info

    t.recording = recording = recording_info(t.dataset_root)
    scale_warning(recording, t.sc.name, t.dataset_root)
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
        # the pressure sensors' noise the data was recorded with (evaluated with the same)
        "pressure_noise": float((recording.get("env_options") or {}).get("pressure_noise", 1.0)),
    }
    if t.policy_class != "act":
        t.sensor_extra["policy_class"] = t.policy_class


def _resume(t: _Session, resume: bool, verbose: bool) -> None:
    """Load the newest checkpoint of the run (weights, optimiser, random state), if resuming."""
    t.ckpt = latest_checkpoint(t.run_dir) if resume else None
    if t.ckpt is not None:
        state = engine.restore_policy(t.ckpt, t.policy, t.optimizer, t.device)
        t.start_step, t.wall_before = state["step"], state["wall_time_s"]
        if t.p.steps < t.start_step:
            raise fewer_steps(t.run_dir, t.start_step, t.p.steps)
        if verbose:
            logger.info(f"[train] resuming {t.cfg} from {t.ckpt} (step {t.start_step})")
    elif resume and verbose:
        logger.info(f"[train] no checkpoint in {t.run_dir}; starting {t.cfg} from scratch")


def _write_run_info(t: _Session, verbose: bool) -> None:
    """``run.json`` (the run's identity and sizes) and the CSV log, continued on resume."""
    cfg, meta, p = t.cfg, t.meta, t.p
    t.run_dir.mkdir(parents=True, exist_ok=True)
    params = count_parameters(t.policy)
    diffusion_run = t.policy_class == "diffusion"
    tokens = {"total": None} if diffusion_run else token_count(t.policy.config)
    t.run_info = {
        **t.identity,
        "description": cfg.describe(),
        "cameras": list(cfg.cameras),
        "state_dim": cfg.state_dim,
        "state_names": list(cfg.state_names),
        "n_episodes": len(t.data.episodes),
        "dataset_episodes": meta.total_episodes,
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
    if diffusion_run:  # the U-Net conditions on the whole observation: there are no tokens
        del t.run_info["tokens"]
    write_json_atomic(t.run_dir / "run.json", t.run_info, indent=2)
    t.log = RunLog(t.run_dir / "log.csv", keep_until_step=t.start_step if t.ckpt is not None else None)
    if verbose:
        logger.info(
            f"[train] {cfg} ({cfg.describe()}): state {cfg.state_dim}, {len(cfg.cameras)} camera(s), "
            + (_diffusion_line(t) if diffusion_run else f"{tokens['total']} tokens")
            + f", {params['total'] / 1e6:.2f} M parameters; "
            f"{len(t.train_rows)} train / {len(t.val_rows_all)} val frames; "
            f"steps {t.start_step}->{p.steps}, batch {p.batch_size}, {t.n_threads} thread(s)",
        )


def _diffusion_line(t: _Session) -> str:
    from uaf_mini.learn import diffusion

    return diffusion.describe(t.sc.diffusion)


def _loop(t: _Session, progress: bool, callback) -> None:
    """The gradient steps through the engine: logging, validation, checkpoints, Ctrl-C safety."""
    p, policy = t.p, t.policy
    if t.policy_class == "diffusion":
        from uaf_mini.learn import diffusion

        head = t.sc.diffusion
        t.schedule = diffusion.lr_schedule(t.optimizer, head.scheduler_warmup_steps, p.steps, t.start_step)

    def draw(step: int) -> dict:
        return _batch(t.pre, t.data, batch_rows(t.train_rows, p.batch_size, t.seed, step), t.features)

    def update(batch: dict):
        with _maybe_cached(policy, t.features):
            if t.schedule is not None:
                return diffusion.gradient_step(policy, t.optimizer, t.schedule, batch, p.grad_clip)
            return gradient_step(policy, t.optimizer, batch, p.grad_clip)

    def validate(step: int) -> float | None:
        if len(t.val_rows) == 0 or not engine.due(step, p.val_every, p.steps):
            return None
        return validation_l1(policy, t.pre, t.data, t.val_rows, p.batch_size, t.features)

    def checkpoint(step: int, wall: float) -> Path:
        return save_checkpoint(
            t.run_dir, step, policy, t.pre, t.post, t.optimizer, t.cfg, wall, t.sensor_extra
        )

    job = engine.Job(
        name=f"train {t.cfg}",
        steps=p.steps,
        batch_size=p.batch_size,
        draw=draw,
        update=update,
        optimizer=t.optimizer,
        log_every=p.log_every,
        checkpoint_every=p.checkpoint_every,
        checkpoint=checkpoint,
        start_step=t.start_step,
        wall_before=t.wall_before,
        steps_per_epoch=t.per_epoch,
        validate=validate,
        last_checkpoint=t.ckpt,
    )
    policy.train()
    outcome = engine.run(job, t.log, progress, callback)
    t.step, t.wall = outcome.step, outcome.wall_time_s


def _finish(t: _Session, verbose: bool) -> TrainResult:
    """The final policy folder, ``summary.json`` with its manifest, and the result."""
    cfg, run_info, step, wall = t.cfg, t.run_info, t.step, t.wall
    final_dir = t.run_dir / "final"
    write_folder_atomically(
        final_dir,
        "the final policy",
        tensor_bytes(t.policy.state_dict()),
        lambda tmp: _save_lerobot(tmp, t.policy, t.pre, t.post, cfg, t.sensor_extra),
    )
    l1s, vals = t.log.column("l1"), t.log.column("val_l1")
    waits, sps = t.log.column("data_wait_frac"), t.log.column("samples_per_s")
    summary = {
        **{k: run_info.get(k) for k in ("policy", "description", "scale", "seed", "state_dim", "tokens")},
        "n_cameras": len(cfg.cameras),
        "n_episodes": run_info["n_episodes"],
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
    if t.policy_class != "act":  # its loss is the denoising error; its validation L1 that of sampled chunks
        losses = t.log.column("loss")
        summary["policy_class"] = t.policy_class
        summary["first_loss"], summary["final_loss"] = (losses[0], losses[-1]) if losses else (None, None)
    from uaf_mini.utils.manifest import command_line, make_manifest

    summary["manifest"] = make_manifest(
        command_line(prog="uaf"),
        t.sc.name,
        f"training seed {t.seed}; dataset {t.dataset_root}",
        wall,
        sim_fingerprint=t.recording.get("sim_fingerprint"),  # the data's: learning builds no scene
    )
    write_json_atomic(t.run_dir / "summary.json", summary, indent=2)
    if verbose:
        logger.info(
            f"[train] {cfg}: {step} steps in {wall / 60:.1f} min; "
            + (
                f"denoising loss {summary['first_loss']} -> {summary['final_loss']}"
                if t.policy_class != "act"
                else f"L1 {summary['first_l1']} -> {summary['final_l1']}"
            )
            + f", val L1 {summary['final_val_l1']}; saved {final_dir}",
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
    """``uaf train --policy privileged``: the vision-free diagnostic (:mod:`uaf_mini.learn.privileged`).

    Every flag of ``uaf train`` works as for any policy, but those without meaning for a policy that
    sees no image (``--encoder``, :data:`uaf_mini.learn.privileged.NOT_APPLICABLE`), which are refused.
    """
    from uaf_mini.learn import privileged
    from uaf_mini.utils.arguments import check_folder_arg

    if args.encoder is not None:
        raise ValueError("--encoder: the privileged diagnostic sees no image and uses no encoder; drop it")
    overrides = _preset_overrides(args)
    p = privileged.privileged_preset(None, overrides, args.steps)
    sc = get_scale(args.scale)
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
    info = _check_dataset_arg(dataset)
    if args.episodes is not None:
        engine.first_episodes(int(info.get("total_episodes", 0)), args.episodes, dataset)
    check_run_dir(
        out, args.resume, privileged.privileged_identity(dataset, sc.name, args.seed, p, args.episodes)
    )
    from uaf_mini.utils.manifest import command_line

    s = privileged.train_privileged(
        dataset,
        out,
        seed=args.seed,
        steps=args.steps,
        progress=not args.no_progress,
        command=command_line(prog="uaf", argv=getattr(args, "argv", None)),
        scale=args.scale,
        resume=args.resume,
        overrides=overrides,
        threads=args.threads,
        device=args.device or "cpu",
        episodes=args.episodes,
    )
    print(
        f"privileged: {s['steps']} steps in {s['wall_time_s'] / 60:.1f} min, L1 {s['first_l1']:.3f} -> "
        f"{s['final_l1']:.3f}, val L1 {s['final_val_l1']}; saved {out / 'final'}"
    )
    return 0


def _preset_overrides(args) -> dict:
    """The preset fields given as ``uaf train`` flags."""
    return {name: getattr(args, name) for name in PRESET_FLAGS if getattr(args, name, None) is not None}


def _run_cli(args) -> int:
    from uaf_mini.utils.arguments import check_folder_arg

    if args.policy.strip() == "privileged":
        if args.policy_class != "act":
            raise ValueError(
                "--policy-class: the privileged diagnostic is an ACT without images; drop the flag"
            )
        return _privileged_cli(args)
    dataset, out = Path(args.dataset), Path(args.out)
    names = _policy_names(args.policy, dataset)  # every check here comes before the first run trains
    get_scale(args.scale)
    info = _check_dataset_arg(dataset)
    from uaf_mini.ablation.masking import check_streams

    for n in names:
        check_streams(as_config(n), info["features"], where=f"the dataset at {dataset}")
    check_folder_arg(out, "--out", "the training run")
    if args.episodes is not None:  # before the first run trains
        engine.first_episodes(int(info.get("total_episodes", 0)), args.episodes, dataset)
    if args.encoder is not None:
        from uaf_mini.learn.encoder import read_info

        read_info(args.encoder)
    overrides = _preset_overrides(args)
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
            episodes=args.episodes,
            policy_class=args.policy_class,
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
    from uaf_mini.learn.diffusion import POLICY_CLASSES

    p.add_argument(
        "--policy-class",
        choices=POLICY_CLASSES,
        default="act",
        help="act (the paper's policy) or diffusion (lerobot's Diffusion Policy on the same inputs, "
        "with the scale's diffusion preset; default: act)",
    )
    p.add_argument("--dataset", required=True, help="root folder of the master LeRobotDataset")
    p.add_argument("--out", required=True, help="run folder (must not exist unless --resume)")
    p.add_argument("--scale", default=None, help="smoke | course | paper (default: $UAF_SCALE or course)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--steps", type=positive_int, default=None, help=flag_help("steps"))
    p.add_argument(
        "--episodes",
        type=positive_int,
        default=None,
        help="train on the first N episodes of the dataset only (a data-scaling point; default: all)",
    )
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
