"""The one scale switch: ``smoke``, ``course`` or ``paper``, each one configuration tree.

Every episode count, image size, control rate, model size, training length and
size of the book's experiments in the project is read from the :class:`Scale`
returned by :func:`get_scale`: the tree of one scale, whose parts are the
dataclasses of :mod:`uaf_mini.config` (the ACT preset, the cached-map recipe, the
encoder and privileged presets, the notebook sizes).
The environment variable ``UAF_SCALE`` selects it everywhere (CI sets
``UAF_SCALE=smoke``); command-line tools also take ``--scale``.

* ``smoke``: seconds to minutes, for CI and for checking that things run.
* ``course``: sized for a laptop CPU (2 cores): the policies learn the tasks in
  minutes per run.
* ``paper``: the paper's own episode counts and ACT settings; meant for a GPU.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

from uaf_mini.config import PRIVILEGED, ActPreset, DiffusionPreset, EncoderPreset, NotebookSizes

SCALE_ENV = "UAF_SCALE"
DEFAULT_SCALE = "course"
TASKS = ("sort_cans", "cube_in_box")
#: The scales, smallest first (the keys of :data:`SCALES`).
SCALE_NAMES = ("smoke", "course", "paper")
#: The fields of :class:`Scale` that are parts of the tree rather than sizes of the environment.
PARTS = ("act", "act_on_cached_maps", "encoder", "privileged", "notebook", "diffusion")


@dataclass(frozen=True)
class Scale:
    """Everything that depends on the scale: one tree, checked when it is built.

    Attributes:
        name: ``smoke``, ``course`` or ``paper``.
        image_size: ``(height, width)`` of every dataset camera.
        fps: Control and recording rate in Hz.
        episodes: Master-dataset episodes per task.
        n_cans: Cans per ``sort_cans`` trial.
        eval_trials: Evaluation trials per policy and task.
        cube_region: Name of the cube's start region in
            :data:`uaf_mini.sim.scene.CUBE_REGIONS` (``workspace``: the whole
            reachable table; ``course``: two small patches, one per hand).
        act: The ACT preset (model and training, :class:`~uaf_mini.config.ActPreset`).
        act_on_cached_maps: The fields of ``act`` that change when a policy trains on the
            cached maps of a frozen encoder (``uaf train --encoder``), see :meth:`act_preset`.
        encoder: The pretext training of the frozen encoder (``uaf encoder``).
        privileged: The vision-free diagnostic (``uaf train --policy privileged``).
        notebook: The sizes of the book's live experiments.
        diffusion: lerobot's Diffusion Policy as the policy class (``uaf train --policy-class
            diffusion``): its model, optimiser and execution; it trains with the loop of ``act``.
    """

    name: str
    image_size: tuple[int, int]
    fps: int
    episodes: Mapping[str, int]
    n_cans: int
    eval_trials: Mapping[str, int]
    cube_region: str
    act: ActPreset
    act_on_cached_maps: Mapping[str, Any]
    encoder: EncoderPreset
    privileged: ActPreset
    notebook: NotebookSizes
    diffusion: DiffusionPreset

    def __post_init__(self) -> None:
        problems = []
        h_w = tuple(self.image_size)
        if len(h_w) != 2 or not all(isinstance(v, int) and v >= 1 for v in h_w):
            problems.append(f"image_size must be two whole numbers >= 1, got {self.image_size!r}")
        for key in ("fps", "n_cans"):
            if not isinstance(getattr(self, key), int) or getattr(self, key) < 1:
                problems.append(f"{key} must be a whole number >= 1, got {getattr(self, key)!r}")
        for key in ("episodes", "eval_trials"):
            per_task = getattr(self, key)
            if set(per_task) != set(TASKS):
                problems.append(f"{key} must name every task ({', '.join(TASKS)}), got {sorted(per_task)}")
            elif not all(isinstance(v, int) and v >= 1 for v in per_task.values()):
                problems.append(f"{key} must be whole numbers >= 1, got {dict(per_task)}")
        if self.name not in SCALE_NAMES:
            problems.append(f"name must be one of {', '.join(SCALE_NAMES)}, got {self.name!r}")
        if getattr(self.notebook, "cost_scale", None) not in SCALE_NAMES:
            problems.append(f"notebook.cost_scale must name a scale ({', '.join(SCALE_NAMES)})")
        for key, kind in (
            ("act", ActPreset),
            ("encoder", EncoderPreset),
            ("privileged", ActPreset),
            ("notebook", NotebookSizes),
            ("diffusion", DiffusionPreset),
        ):
            if not isinstance(getattr(self, key), kind):
                problems.append(f"{key} must be a {kind.__name__}, got {type(getattr(self, key)).__name__}")
        unknown = set(self.act_on_cached_maps) - {f.name for f in fields(ActPreset)}
        if unknown:
            problems.append(f"act_on_cached_maps names unknown ACT preset field(s) {sorted(unknown)}")
        elif not problems:
            cached = self.act_preset(cached_maps=True)  # raises for a value out of range
            if self.encoder.image_downsample != cached.image_downsample:
                problems.append(
                    f"encoder.image_downsample ({self.encoder.image_downsample}) must equal the cached-map "
                    f"preset's image_downsample ({cached.image_downsample}), whose maps the policy reads"
                )
        if problems:
            raise ValueError(f"invalid scale {self.name!r}: " + "; ".join(problems) + "; fix its tree")

    def act_preset(self, cached_maps: bool = False) -> ActPreset:
        """The ACT preset; with ``cached_maps``, the one for training on a frozen encoder's cached maps."""
        return replace(self.act, **self.act_on_cached_maps) if cached_maps else self.act

    def sizes(self) -> dict[str, Any]:
        """The environment and recording sizes: every field but the :data:`PARTS`."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in PARTS}


SCALES: dict[str, Scale] = {
    "smoke": Scale(
        name="smoke",
        image_size=(48, 64),
        fps=10,
        episodes={"sort_cans": 2, "cube_in_box": 3},
        n_cans=2,
        eval_trials={"sort_cans": 1, "cube_in_box": 2},
        cube_region="course",
        act=ActPreset(
            chunk_size=5,
            n_action_steps=5,
            temporal_ensemble_coeff=None,
            dim_model=32,
            n_heads=2,
            dim_feedforward=64,
            n_encoder_layers=1,
            n_decoder_layers=1,
            n_vae_encoder_layers=1,
            latent_dim=8,
            kl_weight=10.0,
            dropout=0.0,
            optimizer_lr=1e-3,
            optimizer_lr_backbone=1e-4,
            optimizer_weight_decay=1e-4,
            batch_size=4,
            steps=30,
            pretrained_backbone=False,
            log_every=5,
            val_every=15,
            val_batches=2,
            checkpoint_every=15,
            val_fraction=0.2,
        ),
        act_on_cached_maps={},
        encoder=EncoderPreset(steps=6, batch_size=4, image_downsample=1, checkpoint_every=3, val_frames=8),
        privileged=PRIVILEGED,
        notebook=NotebookSizes(
            g1_layouts=3,
            g1_demos=1,
            recording_cube_episodes=1,
            recording_sort_episodes=2,
            recording_mode_trials=8,
            masking_train_steps=40,
            encoder_demo_steps=None,
            cost_scale="course",
            cost_train_steps=1,
            cost_latency_calls=3,
            ceiling_episodes=4,
            ceiling_steps_per_demo=10,
            ceiling_trials=2,
            campaign_trials=2,
            campaign_steps=2,
        ),
        # Tiny, to check that the path runs: a two-stage U-Net over 8 actions, 4 denoising steps.
        diffusion=DiffusionPreset(
            horizon=8,
            n_action_steps=4,
            down_dims=(16, 32),
            kernel_size=3,
            n_groups=4,
            diffusion_step_embed_dim=16,
            spatial_softmax_num_keypoints=8,
            num_train_timesteps=20,
            num_inference_steps=4,
            scheduler_warmup_steps=2,
        ),
    ),
    "course": Scale(
        name="course",
        image_size=(96, 128),
        fps=10,
        episodes={"sort_cans": 10, "cube_in_box": 60},
        n_cans=4,
        eval_trials={"sort_cans": 5, "cube_in_box": 10},
        cube_region="course",
        # 2 s of actions at 10 fps (= the paper's 60 steps at 30 fps); the ensembling
        # coefficient is scaled by 3 so the weights fall off equally fast per second; a
        # narrow transformer and half-size images because the ResNet18 dominates CPU time;
        # lr 1e-4 for the backbone too, and trained BatchNorm, because it starts from
        # scratch here (no ImageNet weights offline); 3000 steps of batch 8 (1200 were far
        # too few; the book's chapter *Course-scale results* gives the current closed-loop figures).
        act=ActPreset(
            chunk_size=20,
            n_action_steps=1,
            temporal_ensemble_coeff=0.015,
            dim_model=128,
            n_heads=4,
            dim_feedforward=512,
            n_encoder_layers=2,
            n_decoder_layers=1,
            n_vae_encoder_layers=2,
            latent_dim=16,
            kl_weight=10.0,
            dropout=0.1,
            optimizer_lr=1e-4,
            optimizer_lr_backbone=1e-4,
            optimizer_weight_decay=1e-4,
            batch_size=8,
            steps=3000,
            pretrained_backbone=False,
            log_every=25,
            val_every=250,
            val_batches=4,
            checkpoint_every=500,
            image_downsample=2,
        ),
        # On a frozen encoder's cached maps a step costs only the transformer side (on the
        # course machine, a step of batch 32 on cached maps takes about a quarter of an
        # end-to-end step of batch 8), so the same minutes buy four times the batch and more
        # steps. 4000 steps of batch 32 (128 000 samples, against 24 000 end to end) were
        # chosen in closed loop on the selection seeds (uaf eval --seed-set selection) from
        # the checkpoints of one 10 000-step run of A on cube_in_box, on an earlier operator's
        # demonstrations, where success fell beyond 4000 steps; the value was kept for the
        # current demonstrations, whose selection curve (in the book's chapter *Course-scale
        # results*) shows no such fall.
        act_on_cached_maps={"batch_size": 32, "steps": 4000, "checkpoint_every": 1000},
        encoder=EncoderPreset(steps=900, batch_size=32),
        privileged=PRIVILEGED,
        notebook=NotebookSizes(
            g1_layouts=8,
            g1_demos=3,
            recording_cube_episodes=2,
            recording_sort_episodes=3,
            recording_mode_trials=16,
            masking_train_steps=None,
            encoder_demo_steps=100,
            cost_scale="course",
            cost_train_steps=5,
            cost_latency_calls=20,
            ceiling_episodes=8,
            ceiling_steps_per_demo=25,
            ceiling_trials=6,
            campaign_trials=4,
            campaign_steps=200,
        ),
        # The course ACT's chunk (20 actions, 2 s) as the horizon, half of it executed per query
        # (Diffusion Policy cannot ensemble); a two-stage U-Net of 128 and 256 channels, a
        # CPU-sized version of lerobot's three stages of 512 to 2048; 10 DDIM steps per query.
        diffusion=DiffusionPreset(
            horizon=20,
            n_action_steps=10,
            down_dims=(128, 256),
            diffusion_step_embed_dim=64,
            num_inference_steps=10,
        ),
    ),
    "paper": Scale(
        name="paper",
        image_size=(240, 320),
        fps=30,
        episodes={"sort_cans": 20, "cube_in_box": 242},
        n_cans=6,
        eval_trials={"sort_cans": 10, "cube_in_box": 15},
        cube_region="workspace",
        # The paper's settings, see uaf_mini.learn.policy.
        act=ActPreset(
            chunk_size=60,
            n_action_steps=1,
            temporal_ensemble_coeff=0.005,
            dim_model=512,
            n_heads=8,
            dim_feedforward=3200,
            n_encoder_layers=4,
            n_decoder_layers=7,
            n_vae_encoder_layers=4,
            latent_dim=32,
            kl_weight=10.0,
            dropout=0.1,
            optimizer_lr=5e-5,
            optimizer_lr_backbone=1e-5,
            optimizer_weight_decay=1e-4,
            batch_size=12,
            steps=80_000,
            pretrained_backbone=True,
            log_every=100,
            val_every=2000,
            val_batches=20,
            checkpoint_every=5000,
        ),
        act_on_cached_maps={},
        encoder=EncoderPreset(
            steps=20_000, batch_size=64, lr=3e-4, image_downsample=1, checkpoint_every=1000
        ),
        privileged=PRIVILEGED,
        notebook=NotebookSizes(
            g1_layouts=20,
            g1_demos=6,
            recording_cube_episodes=3,
            recording_sort_episodes=4,
            recording_mode_trials=24,
            masking_train_steps=None,
            encoder_demo_steps=100,
            cost_scale="paper",
            cost_train_steps=5,
            cost_latency_calls=20,
            ceiling_episodes=8,
            ceiling_steps_per_demo=25,
            ceiling_trials=6,
            campaign_trials=4,
            campaign_steps=500,
        ),
        # lerobot's Diffusion Policy defaults (horizon 64, 32 actions executed, U-Net of 512, 1024,
        # 2048 channels) with DDIM over all 100 steps: a GPU run.
        diffusion=DiffusionPreset(horizon=64, n_action_steps=32, num_inference_steps=100),
    ),
}


def get_scale(name: str | None = None) -> Scale:
    """Return the scale named ``name``, or the one ``UAF_SCALE`` selects.

    Args:
        name: ``smoke``, ``course`` or ``paper``; ``None`` reads ``UAF_SCALE``
            (default ``course``).

    Raises:
        ValueError: For an unknown scale name.
    """
    if name is None:
        name = os.environ.get(SCALE_ENV, DEFAULT_SCALE) or DEFAULT_SCALE
    key = name.strip().lower()
    if key not in SCALES:
        raise ValueError(
            f"unknown scale {name!r}. Use one of {', '.join(SCALES)} (set {SCALE_ENV} or pass --scale)."
        )
    return SCALES[key]


def check_task(task: str) -> str:
    """Return ``task`` if it names a task, else raise a ``ValueError`` listing them."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}. Available tasks: {', '.join(TASKS)}.")
    return task
