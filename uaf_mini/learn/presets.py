"""ACT presets by scale: the one place where model size, chunking and training settings are set.

:class:`ActPreset` is a frozen, self-validating dataclass (like lerobot's
``ACTConfig``); :data:`PRESETS` holds one per scale and :func:`get_preset`
returns the preset of a scale with optional field overrides. The reasoning
behind each value is in the book chapter *The augmented ACT*; the paper's
values are described in :mod:`uaf_mini.learn.policy`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

from uaf_mini.scale import Scale, get_scale


@dataclass(frozen=True)
class ActPreset:
    """ACT and training hyper-parameters for one scale.

    Attributes:
        chunk_size: Actions predicted per forward pass.
        n_action_steps: Actions executed from each chunk (1 with ensembling).
        temporal_ensemble_coeff: ``k`` of the exponential ensembling weights
            ``exp(-k i)``; ``None`` executes chunks open-loop.
        dim_model: Transformer width.
        n_heads: Attention heads.
        dim_feedforward: Feed-forward width.
        n_encoder_layers: Transformer encoder layers.
        n_decoder_layers: Transformer decoder layers.
        n_vae_encoder_layers: CVAE encoder layers.
        latent_dim: Size of the CVAE latent ``z``.
        kl_weight: Weight of the KL term.
        dropout: Dropout in the transformer.
        lr: AdamW learning rate of everything but the backbone.
        lr_backbone: Learning rate of the ResNet18 backbone.
        weight_decay: AdamW weight decay.
        batch_size: Frames per gradient step.
        steps: Gradient steps.
        pretrained_backbone: Start ResNet18 from ImageNet weights if available.
        grad_clip: Gradient-norm clip.
        log_every: Steps between CSV log rows.
        val_every: Steps between validation losses.
        val_batches: Batches of held-out episodes per validation.
        checkpoint_every: Steps between checkpoints.
        val_fraction: Fraction of episodes held out for validation.
        image_downsample: Integer factor by which camera frames are
            area-downsampled before the backbone (1: native resolution).
        backbone_norm: ``"batchnorm"`` trains real BatchNorm layers in a
            backbone that starts from random weights (folded back into
            lerobot's ``FrozenBatchNorm2d`` on saving, see
            :mod:`uaf_mini.learn.backbone_norm`); ``"frozen"`` keeps lerobot's frozen
            layers as they are (identity statistics from a random start).
            With ImageNet weights the layers always stay frozen.
    """

    chunk_size: int
    n_action_steps: int
    temporal_ensemble_coeff: float | None
    dim_model: int
    n_heads: int
    dim_feedforward: int
    n_encoder_layers: int
    n_decoder_layers: int
    n_vae_encoder_layers: int
    latent_dim: int
    kl_weight: float
    dropout: float
    lr: float
    lr_backbone: float
    weight_decay: float
    batch_size: int
    steps: int
    pretrained_backbone: bool
    grad_clip: float = 10.0
    log_every: int = 50
    val_every: int = 500
    val_batches: int = 8
    checkpoint_every: int = 1000
    val_fraction: float = 0.1
    image_downsample: int = 1
    backbone_norm: str = "batchnorm"

    def __post_init__(self) -> None:
        problems = []
        for name in (
            "chunk_size",
            "n_action_steps",
            "dim_model",
            "n_heads",
            "dim_feedforward",
            "n_encoder_layers",
            "n_decoder_layers",
            "n_vae_encoder_layers",
            "latent_dim",
            "batch_size",
            "steps",
            "log_every",
            "val_every",
            "checkpoint_every",
            "image_downsample",
        ):
            if int(getattr(self, name)) < 1:
                problems.append(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.n_action_steps > self.chunk_size:
            problems.append(
                f"n_action_steps ({self.n_action_steps}) cannot exceed chunk_size ({self.chunk_size})"
            )
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            problems.append(
                "temporal ensembling needs n_action_steps = 1 "
                f"(got {self.n_action_steps}); set temporal_ensemble_coeff to None"
            )
        if self.dim_model % max(int(self.n_heads), 1):
            problems.append(f"dim_model ({self.dim_model}) must be a multiple of n_heads ({self.n_heads})")
        for name, low, open_low in (
            ("lr", 0.0, True),
            ("lr_backbone", 0.0, False),
            ("weight_decay", 0.0, False),
            ("kl_weight", 0.0, False),
            ("grad_clip", 0.0, True),
        ):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < low or (open_low and v == low):
                problems.append(
                    f"{name} must be a finite number {'>' if open_low else '>='} {low:g}, got {v}"
                )
        if not 0.0 <= float(self.dropout) < 1.0:
            problems.append(f"dropout must be in [0, 1), got {self.dropout}")
        if self.temporal_ensemble_coeff is not None and not (
            math.isfinite(float(self.temporal_ensemble_coeff)) and self.temporal_ensemble_coeff >= 0.0
        ):
            problems.append(
                "temporal_ensemble_coeff must be None or a finite number >= 0, "
                f"got {self.temporal_ensemble_coeff}"
            )
        if not 0.0 <= self.val_fraction < 1.0:
            problems.append(f"val_fraction must be in [0, 1), got {self.val_fraction}")
        if self.backbone_norm not in ("batchnorm", "frozen"):
            problems.append(f"backbone_norm must be 'batchnorm' or 'frozen', got {self.backbone_norm!r}")
        if problems:
            raise ValueError("invalid ACT preset: " + "; ".join(problems))

    def to_dict(self) -> dict:
        """Return the preset as a plain dict (for JSON)."""
        return asdict(self)


PRESETS: dict[str, ActPreset] = {
    "paper": ActPreset(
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
        lr=5e-5,
        lr_backbone=1e-5,
        weight_decay=1e-4,
        batch_size=12,
        steps=80_000,
        pretrained_backbone=True,
        log_every=100,
        val_every=2000,
        val_batches=20,
        checkpoint_every=5000,
    ),
    # course: 2 s of actions at 10 fps (= the paper's 60 steps at 30 fps); the
    # ensembling coefficient is scaled by 3 so the weights fall off equally fast
    # per second; a narrow transformer and half-size images because the ResNet18
    # dominates CPU time; lr 1e-4 for the backbone too, and trained BatchNorm,
    # because it starts from scratch here (no ImageNet weights offline); 3000
    # steps of batch 8 (1200 were far too few, see the book's evaluation
    # chapter for the closed-loop figures).
    "course": ActPreset(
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
        lr=1e-4,
        lr_backbone=1e-4,
        weight_decay=1e-4,
        batch_size=8,
        steps=3000,
        pretrained_backbone=False,
        log_every=25,
        val_every=250,
        val_batches=4,
        checkpoint_every=500,
        image_downsample=2,
    ),
    "smoke": ActPreset(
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
        lr=1e-3,
        lr_backbone=1e-4,
        weight_decay=1e-4,
        batch_size=4,
        steps=30,
        pretrained_backbone=False,
        log_every=5,
        val_every=15,
        val_batches=2,
        checkpoint_every=15,
        val_fraction=0.2,
    ),
}


#: Fields of a scale's preset that change when a policy trains on the cached maps of a frozen
#: encoder (``uaf train --encoder``, :mod:`uaf_mini.learn.encoder`). A step then costs only the
#: transformer side (on the course machine, a step of batch 32 on cached maps takes about a
#: quarter of an end-to-end step of batch 8), so the same minutes buy four times the batch and
#: more steps. The course step count, 4000 of batch 32 (128 000 samples, against 24 000 end to
#: end), was chosen in closed loop on the selection seeds (``uaf eval --seed-set selection``)
#: from the checkpoints of one 10 000-step run of ``A`` on ``cube_in_box``: success rose to
#: 4000 steps and fell after it (the evaluation chapter shows the curve).
ON_CACHED_MAPS: dict[str, dict[str, Any]] = {
    "smoke": {},
    "course": {"batch_size": 32, "steps": 4000, "checkpoint_every": 1000},
    "paper": {},
}


def get_preset(scale: str | Scale | None = None, cached_maps: bool = False, **overrides: Any) -> ActPreset:
    """Return the preset of a scale, with optional field overrides.

    Args:
        scale: Scale name or :class:`~uaf_mini.scale.Scale`; ``None`` reads
            ``UAF_SCALE``.
        cached_maps: The preset for training on a frozen encoder's cached maps
            (:data:`ON_CACHED_MAPS` applied before the overrides).
        **overrides: Preset fields to replace (e.g. ``steps=200``); ``None``
            values are ignored.

    Raises:
        ValueError: For an unknown scale or preset field.
    """
    sc = scale if isinstance(scale, Scale) else get_scale(scale)
    preset = PRESETS[sc.name]
    if cached_maps:
        preset = replace(preset, **ON_CACHED_MAPS[sc.name])
    overrides = {k: v for k, v in overrides.items() if v is not None}
    unknown = set(overrides) - set(ActPreset.__dataclass_fields__)
    if unknown:
        raise ValueError(f"unknown preset field(s) {sorted(unknown)}")
    return replace(preset, **overrides)


# ------------------------------------------------------------ torch threads
