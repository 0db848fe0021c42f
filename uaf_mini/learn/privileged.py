"""Rung 2 of the diagnostic ladder: ACT without vision, given the object's pose.

A *privileged* policy sees the joint positions and the camera pan/tilt (the
state of :math:`A`) plus the cube's true state from the simulator
(``observation.environment_state``), and no image at all. It answers one
question: are the demonstrations and the control learnable from this many
episodes when perception is perfect? If it fails too, the images are not the
(only) bottleneck. It is a diagnostic, not one of the paper's policies, and it
exists only for ``cube_in_box``.

Which state it is given depends on the dataset:

* a dataset recorded with the environment state
  (:data:`uaf_mini.layout.ENV_STATE_NAMES`) gives the cube's *current* pose
  and each hand's grasp point relative to it, at every frame, and the
  evaluation reads the same from the simulator at every step
  (:meth:`uaf_mini.env.G1TaskEnv.environment_state`): the rung is a true
  perception ceiling;
* an older dataset gives only the cube's *start* pose (x, y, yaw, from the
  episode metadata), constant through the episode
  (:data:`START_POSE_NAMES`): a cube nudged during the approach is invisible.

It trains like every policy of ``uaf train``: its ACT config comes from
:func:`uaf_mini.learn.policy.act_config` (without the cameras, with the pose as
an environment-state input), its steps run through the training engine
(:mod:`uaf_mini.learn.engine`), and ``--scale``, ``--device``, ``--threads``,
``--seed``, ``--steps``, ``--resume`` and the preset flags that apply to a policy
without images work as for any policy. Its preset, :data:`PRIVILEGED_PRESET`,
is the same at every scale.

The checkpoint is a plain lerobot ``ACTPolicy`` folder (no backbone is built
without image features) with :data:`MARKER_FILE` beside lerobot's files;
:func:`uaf_mini.evaluation.evaluate.evaluate` recognises it and feeds the pose from the
environment's episode metadata (privileged information, as ACT's scripted
policies get ``env_state``).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.ablation.naming import parse
from uaf_mini.config import PRIVILEGED, ActPreset
from uaf_mini.learn import engine
from uaf_mini.learn.policy import (
    ENV_STATE_KEY,
    act_config,
    build_policy,
    chunk_execution,
    gradient_step,
    make_optimizer,
    set_chunk_execution,
)

logger = logging.getLogger(__name__)

MARKER_FILE = "uaf_privileged.json"
#: The environment state read from an older dataset without one: the cube's start pose.
START_POSE_NAMES = ("cube_x", "cube_y", "cube_yaw")
ENV_STATE_NAMES = START_POSE_NAMES  # the former name
#: The proprioceptive part: the state of policy A (joint positions and the camera pan/tilt).
STATE_CONFIG = "A"
#: The policy name of the run (``uaf train --policy privileged``).
POLICY = "privileged"

#: The privileged run's settings: the scale tree's ``privileged`` part, the same at every scale.
PRIVILEGED_PRESET = PRIVILEGED
#: Preset fields without meaning for a policy that sees no image (``uaf train`` refuses their flags).
NOT_APPLICABLE = (
    "pretrained_backbone",
    "optimizer_lr_backbone",
    "image_downsample",
    "backbone_norm",
    "val_batches",
)
#: Held-out frames per forward pass of the validation.
VAL_BATCH = 256


def pose_of_episode(meta: dict) -> np.ndarray:
    """The environment state of an episode from its metadata (episode log or ``env.episode_meta``)."""
    x, y = meta["object_positions"][0][:2]
    return np.array([x, y, meta["cube_yaw"]], dtype=np.float32)


def _load_frames(root: Path, episodes: int | None = None):
    """State, environment state, action and episode of every frame of the first ``episodes`` episodes.

    Returns:
        ``(state, env_state, action, episode, features, env_state_names, source)``; ``source`` is
        ``"recorded"`` (the dataset's environment state) or ``"start_pose"``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from uaf_mini.ablation.masking import state_indices, state_names_of
    from uaf_mini.dataset.metadata import load_episode_metadata

    info = json.loads((root / "meta" / "info.json").read_text())
    recorded = layout.ENV_STATE_KEY in info["features"]
    columns = [layout.STATE_KEY, layout.ACTION_KEY, "episode_index", "frame_index"]
    tables = [
        pq.read_table(p, columns=columns + ([layout.ENV_STATE_KEY] if recorded else []))
        for p in sorted((root / "data").rglob("*.parquet"))
    ]
    t = pa.concat_tables(tables)
    n_episodes = engine.first_episodes(int(info["total_episodes"]), episodes, root)
    if n_episodes < int(info["total_episodes"]):
        import pyarrow.compute as pc

        t = t.filter(pc.less(t["episode_index"], n_episodes))
    n = t.num_rows
    state = np.asarray(
        t[layout.STATE_KEY].combine_chunks().flatten().to_numpy(zero_copy_only=False), np.float32
    ).reshape(n, -1)
    action = np.asarray(
        t[layout.ACTION_KEY].combine_chunks().flatten().to_numpy(zero_copy_only=False), np.float32
    ).reshape(n, -1)
    ep = t["episode_index"].to_numpy()
    idx = state_indices(parse(STATE_CONFIG), state_names_of(info["features"])).numpy()
    meta = {m["episode_index"]: m for m in load_episode_metadata(root)}
    if meta and next(iter(meta.values())).get("task") != "cube_in_box":
        raise ValueError("the privileged policy exists for cube_in_box only")
    if recorded:
        env_state = np.asarray(
            t[layout.ENV_STATE_KEY].combine_chunks().flatten().to_numpy(zero_copy_only=False), np.float32
        ).reshape(n, -1)
        names = tuple(info["features"][layout.ENV_STATE_KEY]["names"])
    else:
        env_state = np.stack([pose_of_episode(meta[int(e)]) for e in ep])
        names = START_POSE_NAMES
    source = "recorded" if recorded else "start_pose"
    return state[:, idx], env_state, action, ep, info["features"], names, source


def _stats(x: np.ndarray) -> dict:
    return {
        "mean": torch.tensor(x.mean(0)),
        "std": torch.tensor(x.std(0) + 1e-6),
        "min": torch.tensor(x.min(0)),
        "max": torch.tensor(x.max(0)),
    }


def reference_index() -> np.ndarray:
    """Where, in the rung's state (that of :data:`STATE_CONFIG`), each action's measured counterpart is:
    ``<part>_qpos_<i>`` for the action ``<part>_target_<i>`` (the reference of a relative action)."""
    names = list(parse(STATE_CONFIG).state_names)
    return np.array([names.index(a.replace("_target_", "_qpos_")) for a in layout.ACTION_NAMES])


def _relative_stats(
    action: np.ndarray, state: np.ndarray, rows: np.ndarray, ends: np.ndarray, k: int
) -> dict:
    """Statistics of the chunks' offsets from the state at each row (every offset 0 .. k-1 within the
    episode), for the normalisation of a relative-action run."""
    ref = reference_index()
    out = []
    for j in range(k):
        q = np.minimum(rows + j, ends)
        out.append(action[q] - state[rows][:, ref])
    return _stats(np.concatenate(out))


def privileged_preset(
    preset: ActPreset | None = None, overrides: dict[str, Any] | None = None, steps: int | None = None
) -> ActPreset:
    """The preset of a privileged run: :data:`PRIVILEGED_PRESET` (or ``preset``) with overrides applied.

    Raises:
        ValueError: An override of a field in :data:`NOT_APPLICABLE`, an unknown field, or a value the
            preset refuses.
    """
    given = sorted(k for k, v in (overrides or {}).items() if v is not None and k in NOT_APPLICABLE)
    if given:
        flags = ", ".join("--" + k.replace("_", "-") for k in given)
        raise ValueError(
            f"{flags}: not a setting of the privileged diagnostic (it sees no image and validates every "
            f"held-out frame); drop {'it' if len(given) == 1 else 'them'}"
        )
    return engine.resolve_preset(None, preset or PRIVILEGED_PRESET, overrides, steps, cached_maps=False)


def privileged_identity(
    dataset_root: str | Path, scale: str, seed: int, p: ActPreset, episodes: int | None = None
) -> dict:
    """What a ``--resume`` of a privileged run must match (as for every policy: the preset but ``steps``,
    and the episode count when it is limited)."""
    return engine.run_identity(POLICY, Path(dataset_root), scale, seed, p, episodes=episodes)


@dataclass
class _Run:
    """Everything one call of :func:`train_privileged` works with, filled in stage by stage."""

    p: ActPreset
    scale: str
    seed: int
    root: Path
    out: Path
    identity: dict
    prev: dict | None
    n_threads: int
    device: str = "cpu"
    episodes: int | None = None  # the first episodes of the dataset taken (None: all)
    frames: Any = None  # (state, env_state, action, episode of every frame, features)
    env_state_names: tuple = ()
    env_state_source: str = "start_pose"
    split: Any = None
    train_rows: Any = None
    val_rows: Any = None
    ends: dict = field(default_factory=dict)
    relative: bool = False  # actions as offsets from the state at the chunk's start
    recording: dict = field(default_factory=dict)
    policy: Any = None
    pre: Any = None
    post: Any = None
    optimizer: Any = None
    sampler: Any = None
    start_step: int = 0
    wall_before: float = 0.0
    ckpt: Path | None = None
    log: Any = None
    last_val: float | None = None
    step: int = 0
    wall: float = 0.0


def train_privileged(
    dataset_root: str | Path,
    out_dir: str | Path,
    seed: int = 0,
    steps: int | None = None,
    preset: ActPreset | None = None,
    progress: bool = True,
    command: str | None = None,
    *,
    scale: str | None = None,
    resume: bool = False,
    overrides: dict[str, Any] | None = None,
    threads: int | None = None,
    device: str = "cpu",
    verbose: bool = True,
    callback=None,
    episodes: int | None = None,
) -> dict:
    """Train the privileged ACT on a ``cube_in_box`` master dataset, through the training engine.

    Args:
        dataset_root: The master dataset.
        out_dir: Run folder (``final/`` holds the checkpoint); absent or empty unless ``resume``.
        seed: Seed of the initialisation, batch order and episode split.
        steps: Gradient steps (default: the preset's).
        preset: Settings (default: :data:`PRIVILEGED_PRESET`).
        progress: Show a progress bar.
        command: The command line for the manifest.
        scale: The scale the run belongs to (``None`` reads ``UAF_SCALE``): recorded, checked against
            the dataset's and part of the resume identity; the preset is the same at every scale.
        resume: Continue from the newest checkpoint in ``out_dir``.
        overrides: Preset fields to replace (e.g. ``{"batch_size": 4}``).
        threads: Torch threads (default: :func:`uaf_mini.learn.policy.set_torch_threads`).
        device: Torch device (``auto``: a GPU if there is one).
        verbose: Log what is trained.
        callback: Called as ``callback(step, info)`` after every step; may raise ``KeyboardInterrupt``.
        episodes: Train on the first ``episodes`` episodes only (``None``: all), as ``uaf train
            --episodes``.

    Returns:
        The run summary (also written to ``summary.json``).

    Raises:
        FileExistsError: ``out_dir`` holds something and ``resume`` is false.
        ValueError: A resume with other settings, or a preset field that does not apply.
        KeyboardInterrupt: On Ctrl-C; the newest checkpoint is kept.
    """
    t = _settings(dataset_root, out_dir, seed, steps, preset, scale, resume, overrides, threads, episodes)
    _load(t)
    _build(t, device)
    _resume(t, resume, verbose)
    _write_run_info(t, verbose)
    _loop(t, progress, callback)
    return _finish(t, command, dataset_root, out_dir)


def _settings(
    dataset_root, out_dir, seed, steps, preset, scale, resume, overrides, threads, episodes
) -> _Run:
    """Preset, identity and run folder: what can fail before the frames are loaded."""
    from uaf_mini.scale import get_scale

    p = privileged_preset(preset, overrides, steps)
    sc = get_scale(scale)
    root, out = Path(dataset_root), Path(out_dir)
    identity = privileged_identity(root, sc.name, seed, p, episodes)
    prev = engine.check_run_dir(out, resume, identity)
    last = engine.latest_checkpoint(out / "checkpoints") if resume else None
    if last is not None and p.steps < int(last.name):
        raise engine.fewer_steps(out, int(last.name), p.steps)
    return _Run(
        p,
        sc.name,
        int(seed),
        root,
        out,
        identity,
        prev,
        engine.resume_threads(threads, prev),
        episodes=episodes,
    )


def _load(t: _Run) -> None:
    """The frames (state, cube pose, actions), the episode split and each episode's last row."""
    from uaf_mini.ablation.masking import split_episodes
    from uaf_mini.dataset.metadata import recording_info

    state, env_state, action, ep, features, t.env_state_names, t.env_state_source = _load_frames(
        t.root, t.episodes
    )
    t.frames = (state, env_state, action, ep, features)
    t.split = split_episodes(int(ep.max()) + 1, t.p.val_fraction, t.seed)
    t.train_rows = np.nonzero(np.isin(ep, t.split.train))[0]
    t.val_rows = np.nonzero(np.isin(ep, t.split.val))[0]
    if len(t.train_rows) < t.p.batch_size:
        raise ValueError(
            f"the training episodes of {t.root} hold {len(t.train_rows)} frames, fewer than one batch of "
            f"{t.p.batch_size}; pass a --batch-size of at most {len(t.train_rows)}"
        )
    t.ends = {int(e): int(np.nonzero(ep == e)[0].max()) for e in np.unique(ep)}
    t.relative = t.p.action_frame == "relative"
    t.recording = recording_info(t.root)
    engine.scale_warning(t.recording, t.scale, t.root)


def _batch(t: _Run, rows: np.ndarray) -> dict:
    """The raw batch of some rows: state, cube pose, and action chunks padded past each episode's end."""
    state, env_state, action, ep, _ = t.frames
    q = rows[:, None] + np.arange(t.p.chunk_size)[None, :]
    end = np.array([t.ends[int(ep[r])] for r in rows])[:, None]
    pad = q > end
    q = np.minimum(q, end)
    chunk = action[q]
    if t.relative:  # offsets from the joint positions measured at the chunk's first frame
        chunk = chunk - state[rows][:, None, reference_index()]
    return {
        layout.STATE_KEY: torch.from_numpy(state[rows]),
        ENV_STATE_KEY: torch.from_numpy(env_state[rows]),
        layout.ACTION_KEY: torch.from_numpy(np.ascontiguousarray(chunk, dtype=np.float32)),
        f"{layout.ACTION_KEY}_is_pad": torch.from_numpy(pad),
    }


def _build(t: _Run, device: str) -> None:
    """The ACT config (from the builder every policy uses), policy, processors, optimiser and sampler."""
    from uaf_mini.utils.arguments import resolve_device

    state, env_state, action, _, features = t.frames
    t.device = resolve_device(device)
    config = act_config(
        STATE_CONFIG,
        features=features,
        preset=t.p,
        device=t.device,
        images=False,
        env_state_dim=env_state.shape[1],
    )
    rows = t.train_rows
    _, _, _, ep, _ = t.frames
    ends = np.array([t.ends[int(e)] for e in ep[rows]])
    stats = {
        layout.STATE_KEY: _stats(state[rows]),
        ENV_STATE_KEY: _stats(env_state[rows]),
        layout.ACTION_KEY: (
            _relative_stats(action, state, rows, ends, t.p.chunk_size) if t.relative else _stats(action[rows])
        ),
    }
    engine.seed_everything(t.seed)
    t.policy, t.pre, t.post = build_policy(config, stats, backbone_norm="frozen")
    t.policy.to(t.device)
    t.optimizer = make_optimizer(t.policy)
    t.sampler = np.random.default_rng(t.seed)  # the batch order: one draw per step


def _resume(t: _Run, resume: bool, verbose: bool) -> None:
    """Load the newest checkpoint (weights, optimiser, random state, the sampler's state), if resuming."""
    t.ckpt = engine.latest_checkpoint(t.out / "checkpoints") if resume else None
    if t.ckpt is None:
        if resume and verbose:
            logger.info(f"[train] no checkpoint in {t.out}; starting {POLICY} from scratch")
        return
    state = engine.restore_policy(t.ckpt, t.policy, t.optimizer, t.device)
    t.sampler.bit_generator.state = state["sampler"]
    t.start_step, t.wall_before = state["step"], state["wall_time_s"]
    if verbose:
        logger.info(f"[train] resuming {POLICY} from {t.ckpt} (step {t.start_step})")


def _write_run_info(t: _Run, verbose: bool) -> None:
    """``run.json`` (the run's identity and sizes) and the log, continued on resume."""
    t.out.mkdir(parents=True, exist_ok=True)
    info = {
        **t.identity,
        "description": (
            "no camera; the joint state of A and the cube's current pose"
            if t.env_state_source == "recorded"
            else "no camera; the joint state of A and the cube's start pose"
        ),
        "state_config": STATE_CONFIG,
        "env_state": list(t.env_state_names),
        "env_state_source": t.env_state_source,
        "n_episodes": int(len(t.ends)),
        "split": asdict(t.split),
        "train_frames": int(len(t.train_rows)),
        "val_frames": int(len(t.val_rows)),
        "preset": t.p.to_dict(),
        "threads": t.n_threads,
        "device": t.device,
        "torch": torch.__version__,
        "dataset_sim_fingerprint": t.recording.get("sim_fingerprint"),
    }
    from uaf_mini.utils.files import write_json_atomic

    write_json_atomic(t.out / "run.json", info, indent=1)
    t.log = engine.RunLog(t.out / "log.csv", keep_until_step=t.start_step if t.ckpt is not None else None)
    if verbose:
        logger.info(
            f"[train] {POLICY}: {len(t.train_rows)} train / {len(t.val_rows)} val frames; "
            f"steps {t.start_step}->{t.p.steps}, batch {t.p.batch_size}, {t.n_threads} thread(s), {t.device}"
        )


@torch.no_grad()
def _validation_l1(t: _Run) -> float | None:
    """Mean over batches of :data:`VAL_BATCH` held-out frames of the L1 in eval mode; ``None`` without any."""
    if not len(t.val_rows):
        return None
    was_training = t.policy.training
    t.policy.eval()
    rows = t.val_rows
    val = [
        float(t.policy.forward(t.pre(_batch(t, rows[s : s + VAL_BATCH])))[1]["l1_loss"])
        for s in range(0, len(rows), VAL_BATCH)
    ]
    t.policy.train(was_training)
    return float(np.mean(val))


def _save_files(t: _Run, directory: Path) -> None:
    """The policy, its processors and :data:`MARKER_FILE`."""
    engine.save_policy_files(directory, t.policy, t.pre, t.post)
    marker = {
        "state_config": STATE_CONFIG,
        "env_state": list(t.env_state_names),
        "env_state_source": t.env_state_source,
        "action_frame": t.p.action_frame,
        "task": "cube_in_box",
        # no dataset path here: this file is hashed with the weights, and a path would make the same
        # weights differ between clones; the run's run.json names the dataset
        # the control rate of the demonstrations: uaf eval runs the rung at it
        "fps": int(json.loads((t.root / "meta" / "info.json").read_text())["fps"]),
    }
    (directory / MARKER_FILE).write_text(json.dumps(marker))


def _loop(t: _Run, progress: bool, callback) -> None:
    """The gradient steps through the engine: logging, validation, checkpoints, Ctrl-C safety."""
    p = t.p

    def validate(step: int) -> float | None:
        if not engine.due(step, p.val_every, p.steps):
            return None
        t.last_val = _validation_l1(t)
        return t.last_val

    def checkpoint(step: int, wall: float) -> Path:
        return engine.save_checkpoint(
            t.out / "checkpoints" / f"{step:06d}",
            step,
            t.optimizer,
            wall,
            lambda tmp: _save_files(t, tmp),
            engine.tensor_bytes(t.policy.state_dict()),
            extra={"sampler": t.sampler.bit_generator.state},
        )

    job = engine.Job(
        name=f"train {POLICY}",
        steps=p.steps,
        batch_size=p.batch_size,
        draw=lambda step: t.pre(_batch(t, t.sampler.choice(t.train_rows, p.batch_size, replace=False))),
        update=lambda batch: gradient_step(t.policy, t.optimizer, batch, p.grad_clip),
        optimizer=t.optimizer,
        log_every=p.log_every,
        checkpoint_every=p.checkpoint_every,
        checkpoint=checkpoint,
        start_step=t.start_step,
        wall_before=t.wall_before,
        steps_per_epoch=len(t.train_rows) / p.batch_size,
        validate=validate,
        last_checkpoint=t.ckpt,
    )
    t.policy.train()
    outcome = engine.run(job, t.log, progress, callback)
    t.step, t.wall = outcome.step, outcome.wall_time_s


def _finish(t: _Run, command: str | None, dataset_root, out_dir) -> dict:
    """The final policy folder and ``summary.json`` with its manifest."""
    from uaf_mini.utils.files import write_json_atomic
    from uaf_mini.utils.manifest import make_manifest

    engine.write_folder_atomically(
        t.out / "final",
        "the final policy",
        engine.tensor_bytes(t.policy.state_dict()),
        lambda tmp: _save_files(t, tmp),
    )
    l1s = t.log.column("l1")
    summary = {
        "policy": POLICY,
        "scale": t.scale,
        "seed": t.seed,
        "steps": t.step,
        "batch_size": t.p.batch_size,
        "wall_time_s": t.wall,
        "first_l1": l1s[0] if l1s else None,
        "final_l1": l1s[-1] if l1s else None,
        "final_val_l1": t.last_val,
        "train_frames": int(len(t.train_rows)),
        "n_episodes": int(len(t.ends)),
        "env_state_source": t.env_state_source,
        "preset": t.p.to_dict(),
        "split": asdict(t.split),
        "device": t.device,
    }
    summary["manifest"] = make_manifest(
        command or f"uaf train --policy privileged --dataset {dataset_root} --out {out_dir} --seed {t.seed}",
        t.scale,
        t.seed,
        t.wall,
        sim_fingerprint=t.recording.get("sim_fingerprint"),  # the data's: learning builds no scene
    )
    write_json_atomic(t.out / "summary.json", summary, indent=1)
    return summary


def is_privileged(checkpoint: str | Path) -> bool:
    """True for a checkpoint written by :func:`train_privileged`."""
    return (Path(checkpoint) / MARKER_FILE).is_file()


class PrivilegedAgents:
    """The privileged checkpoint as the batched agent of a group of environments.

    A checkpoint trained on a recorded environment state reads each environment's
    :meth:`~uaf_mini.env.G1TaskEnv.environment_state` at every step (the cube's current pose);
    an older one reads the episode metadata at reset (the cube's start pose). No real robot
    policy would have either.
    """

    cameras: tuple[str, ...] = ()

    def __init__(
        self, checkpoint: str | Path, envs, temporal_ensemble_coeff=None, n_action_steps: int | None = None
    ) -> None:

        from uaf_mini.ablation.masking import state_indices
        from uaf_mini.learn.policy import load_checkpoint
        from uaf_mini.utils.files import read_json

        self.policy, self.pre, self.post = load_checkpoint(checkpoint)
        self.policy.eval()
        self.envs = list(envs)
        marker = read_json(Path(checkpoint) / MARKER_FILE, "train the privileged policy again")
        self.source = marker.get("env_state_source", "start_pose")  # checkpoints written before it
        now = list(layout.ENV_STATE_NAMES["cube_in_box"])
        if self.source == "recorded" and marker.get("env_state") != now:
            raise ValueError(
                f"{checkpoint} was trained on the environment state {marker.get('env_state')}, the simulator "
                f"gives {now}; train the privileged policy again on a dataset recorded with this code"
            )
        self.relative = marker.get("action_frame", "absolute") == "relative"
        if temporal_ensemble_coeff is not None or n_action_steps is not None:
            set_chunk_execution(self.policy, temporal_ensemble_coeff, n_action_steps)
        if self.relative and self.policy.config.temporal_ensemble_coeff is not None:
            raise ValueError(
                f"{checkpoint} predicts actions relative to the state at each chunk's start; temporal "
                "ensembling would average chunks predicted from different states: evaluate it with "
                "--ensemble off"
            )
        self.index = state_indices(parse(STATE_CONFIG))
        self.reference = torch.from_numpy(reference_index())
        self.ref: torch.Tensor | None = None
        self.inference_s = 0.0
        self.inference_calls = 0

    @property
    def execution(self) -> dict:
        """How chunks are executed (:func:`uaf_mini.learn.policy.chunk_execution`)."""
        return chunk_execution(self.policy)

    def reset(self, seeds=None) -> None:
        self.policy.reset()
        if self.source == "start_pose":
            self.env_state = torch.from_numpy(np.stack([pose_of_episode(e.episode_meta) for e in self.envs]))

    def _env_state(self) -> torch.Tensor:
        if self.source == "start_pose":
            return self.env_state
        return torch.from_numpy(np.stack([e.environment_state() for e in self.envs]))

    @torch.no_grad()
    def act_batch(self, observations) -> np.ndarray:
        t = time.perf_counter()
        state = torch.from_numpy(np.stack([np.asarray(o[layout.STATE_KEY]) for o in observations]))
        own = state.index_select(-1, self.index)
        batch = {layout.STATE_KEY: own, ENV_STATE_KEY: self._env_state()}
        # a relative chunk is predicted now when the queue is empty: its reference is this state
        if self.relative and len(self.policy._action_queue) == 0:
            self.ref = own.index_select(-1, self.reference)
        out = self.post(self.policy.select_action(self.pre(batch))).reshape(-1, layout.ACTION_DIM)
        if self.relative:
            out = out + self.ref
        out = out.numpy()
        self.inference_s += time.perf_counter() - t
        self.inference_calls += 1
        return out.astype(np.float32)
