"""The parts of a scale's configuration tree: frozen dataclasses that check themselves.

A scale (:class:`uaf_mini.scale.Scale`, returned by :func:`uaf_mini.scale.get_scale`) is
one tree: its environment and recording sizes, and these parts:

* :class:`ActPreset`: the ACT model and its training. The model fields carry the names of
  lerobot's ``ACTConfig`` and are passed to it as they are
  (:func:`uaf_mini.learn.presets.build_act_config`), so lerobot's own checks run there;
  the checks lerobot lacks (ranges, finite numbers) run here, once.
* :class:`EncoderPreset`: the pretext training of the frozen image encoder (``uaf encoder``).
* :class:`DiffusionPreset`: lerobot's Diffusion Policy as the policy class (``uaf train --policy-class
  diffusion``).
* :data:`PRIVILEGED`: the vision-free diagnostic's :class:`ActPreset` (``uaf train --policy privileged``).
* :class:`NotebookSizes`: the sizes of the book's live experiments.

A field's range sits in its metadata (:func:`bounded`): :func:`range_problems` checks it,
and the ``uaf train`` flags take their argument types from it.
"""

from __future__ import annotations

import math
import re
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any


def bounded(
    low: float,
    high: float = math.inf,
    *,
    low_open: bool = False,
    high_open: bool = True,
    act: bool = False,
    default: Any = MISSING,
) -> Any:
    """A dataclass field whose value must lie in a range (``None`` always passes).

    Args:
        low: Smallest value.
        high: Largest value (``inf``: none).
        low_open: ``low`` itself is refused.
        high_open: ``high`` itself is refused.
        act: The field is one of lerobot's ``ACTConfig`` fields, passed to it under its name.
        default: The field's default (none: required).
    """
    meta = {"bounds": (low, high, low_open, high_open), "act": act}
    return field(default=default, metadata=meta)


def act_field(default: Any = MISSING) -> Any:
    """A dataclass field that is one of lerobot's ``ACTConfig`` fields, with no range of its own."""
    return field(default=default, metadata={"act": True})


def describe_bounds(bounds: tuple[float, float, bool, bool]) -> str:
    """``bounds`` in words: ``> 0``, ``>= 1``, ``in [0, 1)``."""
    low, high, low_open, high_open = bounds
    if math.isinf(high):
        return f"{'>' if low_open else '>='} {low:g}"
    return f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


def in_bounds(value: float, bounds: tuple[float, float, bool, bool]) -> bool:
    """Whether a finite ``value`` lies in ``bounds``."""
    low, high, low_open, high_open = bounds
    v = float(value)
    return (
        math.isfinite(v)
        and (v > low if low_open else v >= low)
        and (math.isinf(high) or (v < high if high_open else v <= high))
    )


def range_problems(obj: Any) -> list[str]:
    """One line for every field of the dataclass ``obj`` outside its :func:`bounded` range."""
    problems = []
    for f in fields(obj):
        bounds = f.metadata.get("bounds")
        v = getattr(obj, f.name)
        if bounds is None or v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            problems.append(f"{f.name} must be a number, got {v!r}")
        elif not in_bounds(v, bounds):
            if isinstance(v, int) and math.isinf(bounds[1]) and not bounds[2]:
                problems.append(f"{f.name} must be at least {bounds[0]:g}, got {v}")
            elif isinstance(v, float) and math.isinf(bounds[1]):
                optional = "None or " if "None" in str(f.type) else ""
                problems.append(
                    f"{f.name} must be {optional}a finite number {describe_bounds(bounds)}, got {v}"
                )
            else:
                problems.append(f"{f.name} must be {describe_bounds(bounds)}, got {v}")
    return problems


def field_docs(cls: type) -> dict[str, str]:
    """The one-line description of every attribute in the ``Attributes:`` section of ``cls``'s docstring."""
    doc = cls.__doc__ or ""
    if "Attributes:" not in doc:
        return {}
    out: dict[str, str] = {}
    name = None
    for line in doc.split("Attributes:", 1)[1].splitlines():
        m = re.match(r"^\s{8}(\w+): (.*)$", line)
        if m:
            name, out[m.group(1)] = m.group(1), m.group(2).strip()
        elif name and line.startswith(" " * 12) and line.strip():
            out[name] += " " + line.strip()
        elif line.strip() and not line.startswith(" " * 8):
            break
    return out


#: How a policy's actions are expressed (:attr:`ActPreset.action_frame`).
ACTION_FRAMES = ("absolute", "relative")


@dataclass(frozen=True)
class ActPreset:
    """ACT and training hyper-parameters for one scale.

    The fields from ``chunk_size`` to ``optimizer_weight_decay`` are lerobot's
    ``ACTConfig`` fields, under its names (:meth:`act_fields`); the others are
    the training loop's.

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
        optimizer_lr: AdamW learning rate of everything but the backbone.
        optimizer_lr_backbone: Learning rate of the ResNet18 backbone.
        optimizer_weight_decay: AdamW weight decay.
        batch_size: Frames per gradient step.
        steps: Gradient steps.
        pretrained_backbone: Start ResNet18 from ImageNet weights if available
            (``ACTConfig.pretrained_backbone_weights`` names them then, else ``None``).
        grad_clip: Gradient-norm clip.
        log_every: Steps between CSV log rows.
        val_every: Steps between validation losses.
        val_batches: Batches of held-out episodes per validation (0: none).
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
        action_frame: ``"absolute"``: the policy predicts the joint targets themselves (the
            paper's ACT). ``"relative"``: each action of a chunk is predicted as its offset from
            the joint positions measured when the chunk is predicted, and the measured positions
            are added back before execution (so far for the privileged rung only; temporal
            ensembling, which averages chunks predicted from different states, is refused).
    """

    chunk_size: int = bounded(1, act=True)
    n_action_steps: int = bounded(1, act=True)
    temporal_ensemble_coeff: float | None = bounded(0.0, act=True)
    dim_model: int = bounded(1, act=True)
    n_heads: int = bounded(1, act=True)
    dim_feedforward: int = bounded(1, act=True)
    n_encoder_layers: int = bounded(1, act=True)
    n_decoder_layers: int = bounded(1, act=True)
    n_vae_encoder_layers: int = bounded(1, act=True)
    latent_dim: int = bounded(1, act=True)
    kl_weight: float = bounded(0.0, act=True)
    dropout: float = bounded(0.0, 1.0, act=True)
    optimizer_lr: float = bounded(0.0, low_open=True, act=True)
    optimizer_lr_backbone: float = bounded(0.0, act=True)
    optimizer_weight_decay: float = bounded(0.0, act=True)
    batch_size: int = bounded(1)
    steps: int = bounded(1)
    pretrained_backbone: bool
    grad_clip: float = bounded(0.0, low_open=True, default=10.0)
    log_every: int = bounded(1, default=50)
    val_every: int = bounded(1, default=500)
    val_batches: int = bounded(0, default=8)
    checkpoint_every: int = bounded(1, default=1000)
    val_fraction: float = bounded(0.0, 1.0, default=0.1)
    image_downsample: int = bounded(1, default=1)
    backbone_norm: str = field(default="batchnorm", metadata={"choices": ("batchnorm", "frozen")})
    action_frame: str = field(default="absolute", metadata={"choices": ACTION_FRAMES})

    def __post_init__(self) -> None:
        problems = range_problems(self)
        if self.n_heads >= 1 and self.dim_model % self.n_heads:
            problems.append(f"dim_model ({self.dim_model}) must be a multiple of n_heads ({self.n_heads})")
        if not isinstance(self.pretrained_backbone, bool):
            problems.append(f"pretrained_backbone must be true or false, got {self.pretrained_backbone!r}")
        if self.backbone_norm not in ("batchnorm", "frozen"):
            problems.append(f"backbone_norm must be 'batchnorm' or 'frozen', got {self.backbone_norm!r}")
        if self.action_frame not in ACTION_FRAMES:
            problems.append(f"action_frame must be 'absolute' or 'relative', got {self.action_frame!r}")
        if self.action_frame == "relative" and self.temporal_ensemble_coeff is not None:
            problems.append(
                "action_frame 'relative' needs temporal_ensemble_coeff off: ensembling averages chunks "
                "predicted from different measured states"
            )
        if problems:
            raise ValueError("invalid ACT preset: " + "; ".join(problems))

    def act_fields(self) -> dict[str, Any]:
        """The fields that are lerobot's ``ACTConfig`` fields, by name (for ``ACTConfig(**fields)``)."""
        return {f.name: getattr(self, f.name) for f in fields(self) if f.metadata.get("act")}

    def to_dict(self) -> dict:
        """Return the preset as a plain dict (for JSON)."""
        return asdict(self)


@dataclass(frozen=True)
class DiffusionPreset:
    """lerobot's Diffusion Policy as the policy class (``uaf train --policy-class diffusion``).

    A Diffusion Policy run trains with the loop of the scale's :class:`ActPreset` (its batch,
    steps, logging, validation, checkpoints, image size and gradient clip, on the cached maps
    with the same recipe as ACT); these fields are the ones of lerobot's ``DiffusionConfig`` that
    replace ACT's model and optimiser. It sees one observation (``n_obs_steps`` 1, as ACT does),
    denoises a chunk of ``horizon`` actions with a 1-D convolutional U-Net conditioned on the
    state and each camera's spatial-softmax keypoints, and executes ``n_action_steps`` of it
    open loop. Its noise schedule is DDIM, whose sampling is deterministic given the initial
    noise, so that the same trial seeds give the same evaluation.

    Attributes:
        horizon: Actions denoised per query (a multiple of ``2 ** len(down_dims)``).
        n_action_steps: Actions executed from each chunk (at most ``horizon``).
        down_dims: Channels of each down-sampling stage of the U-Net.
        kernel_size: Kernel of the U-Net's temporal convolutions.
        n_groups: GroupNorm groups in the U-Net's blocks (divides every ``down_dims`` entry).
        diffusion_step_embed_dim: Width of the denoising-step embedding.
        spatial_softmax_num_keypoints: Keypoints per camera from its ``layer4`` map.
        num_train_timesteps: Steps of the forward (noising) schedule.
        num_inference_steps: Denoising steps per query at test time (at most ``num_train_timesteps``).
        optimizer_lr: Adam learning rate (lerobot's Diffusion Policy default).
        optimizer_weight_decay: Adam weight decay.
        scheduler_warmup_steps: Linear warm-up of the cosine learning-rate schedule.
    """

    horizon: int = bounded(1)
    n_action_steps: int = bounded(1)
    down_dims: tuple[int, ...] = (512, 1024, 2048)
    kernel_size: int = bounded(1, default=5)
    n_groups: int = bounded(1, default=8)
    diffusion_step_embed_dim: int = bounded(1, default=128)
    spatial_softmax_num_keypoints: int = bounded(1, default=32)
    num_train_timesteps: int = bounded(1, default=100)
    num_inference_steps: int = bounded(1, default=10)
    optimizer_lr: float = bounded(0.0, low_open=True, default=1e-4)
    optimizer_weight_decay: float = bounded(0.0, default=1e-6)
    scheduler_warmup_steps: int = bounded(0, default=500)

    def __post_init__(self) -> None:
        problems = range_problems(self)
        dims = self.down_dims
        if not (isinstance(dims, tuple) and dims and all(isinstance(d, int) and d >= 1 for d in dims)):
            problems.append(f"down_dims must be a tuple of whole numbers >= 1, got {dims!r}")
        elif not problems:
            factor = 2 ** len(dims)
            if self.horizon % factor:
                problems.append(
                    f"horizon ({self.horizon}) must be a multiple of {factor} (2 ** len(down_dims))"
                )
            if any(d % self.n_groups for d in dims):
                problems.append(f"every down_dims entry must be a multiple of n_groups ({self.n_groups})")
        if not problems and self.n_action_steps > self.horizon:
            problems.append(
                f"n_action_steps ({self.n_action_steps}) must be at most horizon ({self.horizon})"
            )
        if not problems and self.num_inference_steps > self.num_train_timesteps:
            problems.append(
                f"num_inference_steps ({self.num_inference_steps}) must be at most num_train_timesteps "
                f"({self.num_train_timesteps})"
            )
        if problems:
            raise ValueError("invalid Diffusion Policy preset: " + "; ".join(problems))

    def to_dict(self) -> dict:
        """Return the preset as a plain dict (for JSON)."""
        d = asdict(self)
        d["down_dims"] = list(self.down_dims)
        return d


#: ``ActPreset`` fields renamed to lerobot's names; a run written before reads with these.
FORMER_ACT_NAMES = {
    "lr": "optimizer_lr",
    "lr_backbone": "optimizer_lr_backbone",
    "weight_decay": "optimizer_weight_decay",
}


@dataclass(frozen=True)
class EncoderPreset:
    """Settings of the pretext training of the frozen image encoder.

    Attributes:
        steps: Gradient steps.
        batch_size: Camera frames per step (each a random camera of a random training frame).
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay.
        shift: Random-shift augmentation in pixels (pad and crop back; 0: off).
        val_fraction: Fraction of episodes held out (the same split rule as policy training).
        image_downsample: Frames are area-downsampled by this factor, as the policy sees them.
        checkpoint_every: Steps between resumable states.
        val_frames: Held-out frames (per camera) used for the validation errors.
    """

    steps: int
    batch_size: int
    lr: float = 1e-3
    weight_decay: float = 1e-4
    shift: int = 2
    val_fraction: float = 0.1
    image_downsample: int = 2
    checkpoint_every: int = 100
    val_frames: int = 256

    def __post_init__(self) -> None:
        if self.steps < 1 or self.batch_size < 2:
            raise ValueError(
                f"encoder preset needs steps >= 1 and batch_size >= 2 (BatchNorm), got {self.steps}, "
                f"{self.batch_size}"
            )
        if self.image_downsample < 1 or self.shift < 0:
            raise ValueError("image_downsample must be >= 1 and shift >= 0")


@dataclass(frozen=True)
class NotebookSizes:
    """Sizes of the book's live experiments (each chapter runs them at the build's scale).

    Attributes:
        g1_layouts: Layouts per object for the pixel counts (*The simulated G1 and its sensors*).
        g1_demos: Demonstrations per task for the sensor plots (same chapter).
        recording_cube_episodes: ``cube_in_box`` episodes recorded in *Recording* (at most the
            scale's master-dataset episodes).
        recording_sort_episodes: ``sort_cans`` episodes recorded there (same bound).
        recording_mode_trials: Operator carries of the first can for the transport modes (same chapter).
        masking_train_steps: Steps of the two training runs of *Sensor masking* (``None``: the
            ACT preset's).
        encoder_demo_steps: Steps of the encoder and cached-map demonstration of *The augmented
            ACT* (``None``: the presets').
        cost_scale: Scale whose preset the cost table of *The augmented ACT* measures (the
            smoke models are too small to say anything).
        cost_train_steps: Training steps timed per configuration for that table.
        cost_latency_calls: Inference calls timed per configuration for that table.
        ceiling_episodes: ``cube_in_box`` episodes recorded for the live data-scaling run of
            *What limits imitation* (its largest point; the smaller one takes half of them).
        ceiling_steps_per_demo: Training steps of the privileged rung per demonstration there.
        ceiling_trials: Evaluation trials per point there (on the selection seeds).
        campaign_trials: Evaluation trials per cell of the live campaign of *Table I in
            simulation* (two rows of the cans, two training seeds each, made by ``uaf sweep``).
        campaign_steps: Training steps per cell there (``None``: the preset's).
    """

    g1_layouts: int = bounded(1)
    g1_demos: int = bounded(1)
    recording_cube_episodes: int = bounded(1)
    recording_sort_episodes: int = bounded(1)
    recording_mode_trials: int = bounded(1)
    masking_train_steps: int | None = bounded(1)
    encoder_demo_steps: int | None = bounded(1)
    cost_scale: str = field(default="course")
    cost_train_steps: int = bounded(1, default=5)
    cost_latency_calls: int = bounded(1, default=20)
    ceiling_episodes: int = bounded(2, default=4)
    ceiling_steps_per_demo: int = bounded(1, default=10)
    ceiling_trials: int = bounded(1, default=2)
    campaign_trials: int = bounded(1, default=2)
    campaign_steps: int | None = bounded(1, default=None)

    def __post_init__(self) -> None:
        problems = range_problems(self)
        if problems:
            raise ValueError("invalid notebook sizes: " + "; ".join(problems))


#: The privileged run's ACT and training settings (``uaf train --policy privileged``): a small ACT
#: without backbone, the same at every scale (a fixed diagnostic that trains in minutes on the
#: course CPU). Temporal ensembling off, chunks of 20 executed 10 at a time; 4 CVAE encoder layers
#: (lerobot's default). The held-out episodes are validated whole after the last step (and every
#: ``val_every`` steps), so ``val_batches`` does not apply.
PRIVILEGED = ActPreset(
    chunk_size=20,
    n_action_steps=10,
    temporal_ensemble_coeff=None,
    dim_model=128,
    n_heads=4,
    dim_feedforward=512,
    n_encoder_layers=2,
    n_decoder_layers=1,
    n_vae_encoder_layers=4,
    latent_dim=16,
    kl_weight=10.0,
    dropout=0.1,
    optimizer_lr=1e-4,
    optimizer_lr_backbone=1e-5,
    optimizer_weight_decay=1e-4,
    batch_size=32,
    steps=3000,
    pretrained_backbone=False,
    grad_clip=10.0,
    log_every=25,
    val_every=3000,
    checkpoint_every=500,
    val_fraction=0.1,
    backbone_norm="frozen",
)
