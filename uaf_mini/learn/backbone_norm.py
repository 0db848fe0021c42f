"""Working normalisation for a ResNet18 backbone that starts from random weights.

lerobot 0.6.1 builds ACT's ResNet18 with ``FrozenBatchNorm2d`` whatever its
weights are. With ImageNet weights that is the usual fine-tuning recipe: the
frozen layers hold ImageNet's statistics. From a random start, as here (no
ImageNet weights can be downloaded), every frozen layer holds mean 0,
variance 1, scale 1 and shift 0, so the network has no normalisation at all.

The remedy used by :mod:`uaf_mini.learn.train`:

* during training every ``FrozenBatchNorm2d`` of the backbone is replaced by a
  real ``torch.nn.BatchNorm2d`` (:func:`use_trainable_batchnorm`), which
  normalises with batch statistics and keeps running averages;
* for saving, the trained layers are written back as ``FrozenBatchNorm2d``
  with the running statistics in its buffers (:func:`frozen_batchnorm`). In
  eval mode a ``BatchNorm2d`` and a ``FrozenBatchNorm2d`` with the same
  weight, bias, running mean and variance compute the same function (both use
  ``eps = 1e-5``), so plain lerobot ``ACTPolicy.from_pretrained`` reloads the
  checkpoint unchanged and computes the same actions.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch
from torchvision.ops.misc import FrozenBatchNorm2d

#: Values of the preset field ``backbone_norm``.
BACKBONE_NORMS = ("batchnorm", "frozen")


def _backbone(policy) -> torch.nn.Module | None:
    model = getattr(policy, "model", policy)
    return getattr(model, "backbone", None)


def _swap(module: torch.nn.Module, make) -> int:
    """Replace children for which ``make(child)`` returns a module; return how many."""
    n = 0
    for name, child in list(module.named_children()):
        new = make(child)
        if new is not None:
            setattr(module, name, new)
            n += 1
        else:
            n += _swap(child, make)
    return n


def _to_batchnorm(m: torch.nn.Module) -> torch.nn.BatchNorm2d | None:
    if not isinstance(m, FrozenBatchNorm2d):
        return None
    bn = torch.nn.BatchNorm2d(m.weight.numel(), eps=m.eps).to(m.weight.device)
    with torch.no_grad():
        bn.weight.copy_(m.weight)
        bn.bias.copy_(m.bias)
        bn.running_mean.copy_(m.running_mean)
        bn.running_var.copy_(m.running_var)
    return bn


def _to_frozen(m: torch.nn.Module) -> FrozenBatchNorm2d | None:
    if not isinstance(m, torch.nn.BatchNorm2d):
        return None
    fb = FrozenBatchNorm2d(m.num_features, eps=m.eps).to(m.weight.device)
    with torch.no_grad():
        fb.weight.copy_(m.weight.detach())
        fb.bias.copy_(m.bias.detach())
        fb.running_mean.copy_(m.running_mean)
        fb.running_var.copy_(m.running_var)
    return fb


def use_trainable_batchnorm(policy) -> int:
    """Replace the backbone's ``FrozenBatchNorm2d`` layers by trainable ``BatchNorm2d``.

    Call it before the optimizer is built, so that the new scale and shift
    parameters are optimised (they land in the backbone parameter group).

    Args:
        policy: An ``ACTPolicy`` (or its ``model``).

    Returns:
        The number of layers replaced (0 for a policy without cameras).
    """
    bb = _backbone(policy)
    return 0 if bb is None else _swap(bb, _to_batchnorm)


def has_trainable_batchnorm(policy) -> bool:
    """True if the backbone holds real ``BatchNorm2d`` layers."""
    bb = _backbone(policy)
    return bb is not None and any(isinstance(m, torch.nn.BatchNorm2d) for m in bb.modules())


def freeze_batchnorm(policy) -> int:
    """Write the backbone's ``BatchNorm2d`` layers back as ``FrozenBatchNorm2d`` (for good)."""
    bb = _backbone(policy)
    return 0 if bb is None else _swap(bb, _to_frozen)


@contextmanager
def frozen_batchnorm(policy) -> Iterator[None]:
    """Temporarily give the policy lerobot's own ``FrozenBatchNorm2d`` layers.

    Inside the block the policy has exactly the module structure (and state
    dict keys) that ``ACTPolicy.from_pretrained`` builds, with the trained
    running statistics folded in; after it the trainable layers are back,
    untouched, so training continues as before.
    """
    bb = _backbone(policy)
    if bb is None or not has_trainable_batchnorm(policy):
        yield
        return
    saved: dict[str, torch.nn.Module] = {}

    def collect(module, prefix=""):
        for name, child in module.named_children():
            if isinstance(child, torch.nn.BatchNorm2d):
                saved[prefix + name] = child
            else:
                collect(child, prefix + name + ".")

    collect(bb)
    freeze_batchnorm(policy)
    try:
        yield
    finally:
        for path, bn in saved.items():
            parent = bb
            *head, last = path.split(".")
            for part in head:
                parent = getattr(parent, part)
            setattr(parent, last, bn)


def load_into_trainable(policy, state_dict: dict) -> None:
    """Load a saved (frozen-layer) state dict into a policy with trainable BatchNorm.

    ``BatchNorm2d`` has one buffer more than ``FrozenBatchNorm2d``
    (``num_batches_tracked``, unused with the default momentum); it is kept.
    """
    missing, unexpected = policy.load_state_dict(state_dict, strict=False)
    missing = [k for k in missing if not k.endswith("num_batches_tracked")]
    if missing or unexpected:
        raise RuntimeError(
            f"checkpoint does not match the policy: missing {missing}, unexpected {unexpected}"
        )
