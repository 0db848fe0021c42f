"""Where an ACT policy looks: the share of its decoder's attention on each camera, the state and the latent.

lerobot's ACT encodes one token for the CVAE latent, one for the robot state (and one for an
environment state), and one per cell of every camera's ``layer4`` feature map, in that order; the
decoder's action queries read those tokens through the cross-attention of every decoder layer
(``model.decoder.layers[i].multihead_attn``, a ``torch.nn.MultiheadAttention``). The weights of a
query over the tokens sum to 1, so summing them over one group of tokens gives that group's share of
the attention.

:func:`attention_shares` reads those weights with forward hooks on lerobot's own modules
(:class:`uaf_mini.evaluation.runner.AttentionHooks`, which ``uaf eval`` also uses to store every
action's shares in the trajectory files) while the policy predicts a chunk (no copy of the model),
averages them over heads, queries and decoder layers, and sums them per group: ``latent``,
``state``, ``env_state`` (where the policy has one) and one entry
per camera. :func:`blank_cameras` (:func:`uaf_mini.evaluation.runner.blank_camera_tokens`) is the
intervention of the hovering analysis: it zeroes the projected tokens of some cameras while the
policy runs, so that they carry no content (their position embeddings remain).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from uaf_mini.evaluation.runner import AttentionHooks, blank_camera_tokens, token_groups  # noqa: F401


@torch.no_grad()
def attention_shares(policy, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Each token group's share of the decoder's cross-attention, per sample.

    Args:
        policy: A lerobot ``ACTPolicy`` (in eval mode; the latent is then 0).
        batch: A pre-processed batch (normalised, as the policy's pre-processor returns it).

    Returns:
        Group name -> ``(B,)`` share; the shares of a sample sum to 1.
    """
    hooks = AttentionHooks(policy)
    try:
        policy.eval()
        policy.predict_action_chunk(dict(batch))
    finally:
        hooks.remove()
    return hooks.pop()


#: The test-time intervention of the hovering analysis (it lives with the runner, which applies it
#: to whole evaluations: ``uaf eval --blank-cameras``).
blank_cameras = blank_camera_tokens
