"""lerobot's Diffusion Policy as a second policy class: ``uaf train --policy-class diffusion``.

ACT predicts one chunk of actions for an observation; trained with an L1 loss and evaluated at
the CVAE prior's mean (``z = 0``), it answers a bimodal demonstration set with the average of the
modes (the paper's first limitation; chapter *Mode averaging*). A Diffusion Policy learns the
distribution of the chunk instead: it is trained to remove noise from demonstrated chunks, and at
test time it denoises a draw of pure noise into one chunk, so that different draws can land in
different modes. This module builds lerobot's ``DiffusionPolicy`` for a sensor configuration of
the ablation and provides the few places where its training and its execution differ from ACT's;
everything else (the masked loader, the training engine and its checkpoints, the frozen encoder's
cached maps, the evaluation) is the same code.

What is fixed, and why:

* ``n_obs_steps = 1``: the policy sees the current frame, as ACT does (the masked loader serves
  one frame per row); lerobot's model then takes the state with a time axis of 1
  (:func:`with_time_axis`).
* One shared image encoder for all cameras (``use_separate_rgb_encoder_per_camera`` off), ResNet18
  up to ``layer4`` with lerobot's spatial-softmax keypoints: the same backbone as ACT's, so the
  cached ``layer4`` maps of the frozen encoder (:mod:`uaf_mini.learn.encoder`) feed it
  (:func:`use_encoder`, :func:`cached_backbone`). No crop and no resize: the policy sees the
  frames ACT sees.
* A DDIM noise schedule: its sampling is deterministic given the initial noise, which the
  evaluation draws from the trials' seeds (:class:`uaf_mini.evaluation.runner.PolicyRunner`),
  so the same seeds give the same evaluation.
* lerobot's cosine learning-rate schedule with warm-up (its Diffusion Policy preset), as a
  function of the step, so that a resumed run follows it exactly (:func:`lr_schedule`).

The model and optimiser fields are the scale's :class:`~uaf_mini.config.DiffusionPreset`; the
training loop (batch, steps, validation, checkpoints, image size) is the scale's ACT preset.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch

from uaf_mini import layout
from uaf_mini.ablation.masking import as_config, policy_features, policy_image_size
from uaf_mini.ablation.naming import SensorConfig
from uaf_mini.config import ActPreset, DiffusionPreset
from uaf_mini.learn.policy import POLICY_CLASSES as _POLICY_CLASSES
from uaf_mini.scale import Scale, get_scale

#: The policy classes ``uaf train --policy-class`` trains (lerobot's registered names).
POLICY_CLASSES = _POLICY_CLASSES
#: ResNet18's children up to ``layer4``, in order: the names of the encoder's state dict (lerobot
#: ACT's ``IntermediateLayerGetter``) against the indices of Diffusion Policy's ``nn.Sequential``.
RESNET_CHILDREN = ("conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4")


def check_policy_class(name: str) -> str:
    """``name`` if it is one of :data:`POLICY_CLASSES`, else one line saying what to give."""
    if name not in POLICY_CLASSES:
        raise ValueError(f"--policy-class {name!r}: use one of {', '.join(POLICY_CLASSES)}")
    return name


def is_diffusion(policy) -> bool:
    """Whether a lerobot policy (or its config) is a Diffusion Policy."""
    config = getattr(policy, "config", policy)
    return getattr(config, "type", None) == "diffusion"


def diffusion_config(
    cfg: SensorConfig | str,
    scale: str | Scale | None = None,
    features: Mapping | None = None,
    preset: ActPreset | None = None,
    head: DiffusionPreset | None = None,
    device: str = "cpu",
    allow_download: bool | None = None,
    *,
    encoder: bool = False,
):
    """Build lerobot's ``DiffusionConfig`` for one sensor configuration.

    Args:
        cfg: Sensor configuration or policy name (it must see at least one camera).
        scale: Scale name (``None`` reads ``UAF_SCALE``).
        features: The master dataset's ``meta.features``; default: the layout at the scale's size.
        preset: The training loop's ACT preset (its ``image_downsample`` and
            ``pretrained_backbone``); default: the scale's.
        head: The model's fields; default: the scale's :attr:`~uaf_mini.scale.Scale.diffusion`.
        device: Torch device.
        allow_download: See :func:`uaf_mini.learn.policy.resolve_backbone_weights`.
        encoder: The backbone will be a frozen encoder's (:func:`use_encoder`): it keeps ResNet18's
            BatchNorm layers for the encoder's statistics. Otherwise a backbone that starts from
            random weights gets GroupNorm, lerobot's choice for that case (BatchNorm statistics of
            small batches of one task's frames are poor), and one from ImageNet weights keeps
            BatchNorm.

    Raises:
        ValueError: A configuration without a camera, or a setting lerobot refuses (one line).
    """
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig

    from uaf_mini.learn.policy import resolve_backbone_weights

    cfg = as_config(cfg)
    sc = scale if isinstance(scale, Scale) else get_scale(scale)
    p = preset if preset is not None else sc.act
    h = head if head is not None else sc.diffusion
    if not cfg.cameras:
        raise ValueError(f"the Diffusion Policy here needs a camera; {cfg} sees none")
    if features is None:
        features = layout.dataset_features(sc.image_size)
    inp, out = policy_features(cfg, features, policy_image_size(features, p.image_downsample))
    fields = {k: v for k, v in h.to_dict().items() if k not in ("down_dims",)}
    weights = None if encoder else resolve_backbone_weights(p.pretrained_backbone, allow_download)
    try:
        return DiffusionConfig(
            n_obs_steps=1,
            down_dims=tuple(h.down_dims),
            **fields,
            input_features=inp,
            output_features=out,
            noise_scheduler_type="DDIM",
            use_separate_rgb_encoder_per_camera=False,
            use_group_norm=not encoder and weights is None,
            crop_shape=None,
            pretrained_backbone_weights=weights,
            device=device,
            push_to_hub=False,
        )
    except (ValueError, NotImplementedError) as err:
        reason = " ".join(str(err).split())
        raise ValueError(f"lerobot's DiffusionConfig refuses the preset: {reason}") from None


def build_policy(policy_config, stats: Mapping | None = None):
    """``DiffusionPolicy`` and its processors from a ``DiffusionConfig``.

    As for ACT (:func:`uaf_mini.learn.policy.build_policy`), the policy's own config forgets the
    torchvision weights once the backbone is built, so a saved checkpoint never asks for them.
    """
    from lerobot.policies import make_pre_post_processors
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy

    from uaf_mini.learn.policy import _stats_to_torch

    policy = DiffusionPolicy(copy.deepcopy(policy_config))
    policy.config.pretrained_backbone_weights = None
    pre, post = make_pre_post_processors(policy.config, dataset_stats=_stats_to_torch(stats))
    return policy, pre, post


def _backbone_holder(policy) -> torch.nn.Module:
    return policy.diffusion.rgb_encoder


def use_encoder(policy, encoder_dir: str | Path) -> int:
    """Load the frozen encoder (:mod:`uaf_mini.learn.encoder`) into the policy's ResNet18 and stop its
    gradients; returns the number of parameters frozen.

    The encoder is saved as lerobot ACT's backbone (children by name, ``FrozenBatchNorm2d``);
    Diffusion Policy's is an ``nn.Sequential`` of the same children with ``BatchNorm2d``, which in
    eval mode computes the same function from the same statistics.
    """
    from safetensors.torch import load_file

    from uaf_mini.learn.encoder import BACKBONE_FILE

    saved = load_file(str(Path(encoder_dir) / BACKBONE_FILE))
    renamed = {}
    for key, value in saved.items():
        child, rest = key.split(".", 1)
        renamed[f"{RESNET_CHILDREN.index(child)}.{rest}"] = value
    bb = _backbone_holder(policy).backbone
    missing, unexpected = bb.load_state_dict(renamed, strict=False)
    missing = [k for k in missing if not k.endswith("num_batches_tracked")]
    if missing or unexpected:
        raise RuntimeError(
            f"the encoder in {encoder_dir} does not fit the policy's ResNet18: {missing or unexpected}"
        )
    bb.eval()
    n = 0
    for q in bb.parameters():
        q.requires_grad_(False)
        n += q.numel()
    return n


def cached_backbone(policy):
    """Inside the block the policy takes cached ``layer4`` maps in place of images."""
    from uaf_mini.learn.encoder import replaced_backbone

    return replaced_backbone(_backbone_holder(policy), torch.nn.Identity())


def with_time_axis(batch: dict) -> dict:
    """The batch with the observation axis lerobot's Diffusion Policy takes (``n_obs_steps = 1``) on
    the state (and the environment state); the images get theirs inside lerobot's ``forward``."""
    out = dict(batch)
    for key in (layout.STATE_KEY, layout.ENV_STATE_KEY):
        if key in out and out[key].ndim == 2:
            out[key] = out[key].unsqueeze(1)
    return out


def lr_schedule(optimizer, warmup_steps: int, steps: int, start_step: int = 0):
    """lerobot's Diffusion Policy schedule (diffusers' cosine with warm-up), advanced to ``start_step``.

    Build it after the optimiser's state is restored, and step it after every optimiser step.
    """
    from diffusers.optimization import get_scheduler

    sched = get_scheduler(
        "cosine", optimizer=optimizer, num_warmup_steps=int(warmup_steps), num_training_steps=int(steps)
    )
    with warnings.catch_warnings():  # stepping the schedule to a resumed step, before any update
        warnings.simplefilter("ignore", UserWarning)
        for _ in range(start_step):
            sched.step()
    return sched


def gradient_step(policy, optimizer, schedule, batch: dict, grad_clip: float | None):
    """One optimisation step (the denoising loss), then one step of the learning-rate schedule."""
    from uaf_mini.learn.policy import gradient_step as step

    loss, _ = step(policy, optimizer, with_time_axis(batch), grad_clip)
    schedule.step()
    return loss, {}


@torch.no_grad()
def validation_l1(policy, batches: Iterator[dict], seed: int) -> float:
    """Mean L1, in the normalised action space, between the executed part of the sampled chunks and
    the demonstrated actions of held-out frames (padding excluded).

    Each batch is denoised from noise drawn from ``seed``, so the value is the same at every
    validation of the same weights and uses no global random state.
    """
    was_training = policy.training
    policy.eval()
    g = torch.Generator().manual_seed(int(seed))
    total, n = 0.0, 0
    for batch in batches:
        target = batch[layout.ACTION_KEY]
        noise = torch.randn(
            (target.shape[0], policy.config.horizon, target.shape[-1]), generator=g, dtype=target.dtype
        ).to(target.device)
        policy.reset()
        obs = {k: v for k, v in with_time_axis(batch).items() if k != layout.ACTION_KEY}
        pred = policy.predict_action_chunk(obs, noise=noise)
        k = pred.shape[1]
        keep = ~batch["action_is_pad"][:, :k]
        err = (pred - target[:, :k]).abs().mean(dim=-1)
        total += float(err[keep].sum())
        n += int(keep.sum())
    policy.reset()
    policy.train(was_training)
    return total / max(n, 1)


def chunk_execution(policy) -> dict:
    """How a Diffusion Policy executes: ``policy_class``, ``horizon``, ``n_action_steps`` (open loop)
    and ``num_inference_steps``."""
    c = policy.config
    return {
        "policy_class": "diffusion",
        "horizon": c.horizon,
        "n_action_steps": c.n_action_steps,
        "num_inference_steps": c.num_inference_steps,
    }


def set_chunk_execution(policy, temporal_ensemble_coeff, n_action_steps: int | None = None) -> None:
    """Change the actions executed per query (``uaf eval --n-action-steps``).

    Raises:
        ValueError: A temporal-ensembling coefficient (Diffusion Policy executes open loop), or
            ``n_action_steps`` outside ``1 .. horizon - n_obs_steps + 1``.
    """
    from uaf_mini.learn.policy import ensemble_setting

    if ensemble_setting(temporal_ensemble_coeff) not in (None, "off"):
        raise ValueError(
            "--ensemble: a Diffusion Policy executes its chunks open loop; give --ensemble off or drop it"
        )
    c = policy.config
    top = c.horizon - c.n_obs_steps + 1
    if n_action_steps is not None:
        if not 1 <= int(n_action_steps) <= top:
            raise ValueError(
                f"--n-action-steps must be between 1 and {top} (the horizon), got {n_action_steps}"
            )
        c.n_action_steps = int(n_action_steps)
    policy.reset()


def run_settings(head: DiffusionPreset) -> dict[str, Any]:
    """What a Diffusion Policy run adds to its identity and ``run.json``."""
    return {"policy_class": "diffusion", "diffusion": head.to_dict()}


def describe(head: DiffusionPreset) -> str:
    """One line on the model, for the training log."""
    return (
        f"Diffusion Policy: U-Net {list(head.down_dims)}, horizon {head.horizon} executing "
        f"{head.n_action_steps}, {head.num_inference_steps} DDIM steps"
    )


__all__ = [
    "POLICY_CLASSES",
    "build_policy",
    "cached_backbone",
    "check_policy_class",
    "chunk_execution",
    "diffusion_config",
    "gradient_step",
    "is_diffusion",
    "lr_schedule",
    "set_chunk_execution",
    "use_encoder",
    "validation_l1",
    "with_time_axis",
]
