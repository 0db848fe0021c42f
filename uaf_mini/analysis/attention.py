"""Where an ACT policy looks: the share of its decoder's attention on each camera, the state and the latent.

lerobot's ACT encodes one token for the CVAE latent, one for the robot state (and one for an
environment state), and one per cell of every camera's ``layer4`` feature map, in that order; the
decoder's action queries read those tokens through the cross-attention of every decoder layer
(``model.decoder.layers[i].multihead_attn``, a ``torch.nn.MultiheadAttention``). The weights of a
query over the tokens sum to 1, so summing them over one group of tokens gives that group's share of
the attention.

:func:`attention_shares` reads those weights with forward hooks on lerobot's own modules while the
policy predicts a chunk (no copy of the model), averages them over heads, queries and decoder layers,
and sums them per group: ``latent``, ``state``, ``env_state`` (where the policy has one) and one entry
per camera. :func:`blank_cameras` (:func:`uaf_mini.evaluation.runner.blank_camera_tokens`) is the
intervention of the hovering analysis: it zeroes the projected tokens of some cameras while the
policy runs, so that they carry no content (their position embeddings remain).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

from uaf_mini.evaluation.runner import blank_camera_tokens


def token_groups(policy) -> list[tuple[str, int]]:
    """The groups of the encoder's tokens in order, with their sizes, for one forward pass.

    The camera groups' sizes are known only once the backbone has run; they are filled in by
    :func:`attention_shares` (0 here).
    """
    c = policy.config
    groups = [("latent", 1)]
    if c.robot_state_feature is not None:
        groups.append(("state", 1))
    if c.env_state_feature is not None:
        groups.append(("env_state", 1))
    groups += [(key.rsplit(".", 1)[-1], 0) for key in c.image_features]
    return groups


@torch.no_grad()
def attention_shares(policy, batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Each token group's share of the decoder's cross-attention, per sample.

    Args:
        policy: A lerobot ``ACTPolicy`` (in eval mode; the latent is then 0).
        batch: A pre-processed batch (normalised, as the policy's pre-processor returns it).

    Returns:
        Group name -> ``(B,)`` share; the shares of a sample sum to 1.
    """
    model = policy.model
    weights: list[torch.Tensor] = []
    sizes: list[int] = []

    def keep(module, args, output):
        weights.append(output[1])  # (B, queries, tokens), averaged over the heads

    def count(module, args, output):
        sizes.append(int(output.shape[-2] * output.shape[-1]))  # one call per camera: its h x w tokens

    hooks = [layer.multihead_attn.register_forward_hook(keep) for layer in model.decoder.layers]
    if policy.config.image_features:
        hooks.append(model.encoder_img_feat_input_proj.register_forward_hook(count))
    try:
        policy.eval()
        policy.predict_action_chunk(dict(batch))
    finally:
        for h in hooks:
            h.remove()
    w = torch.stack(weights).mean(dim=(0, 2))  # (B, tokens): mean over layers and queries
    groups = token_groups(policy)
    cams = iter(sizes)
    out, start = {}, 0
    for name, n in groups:
        n = n or next(cams)
        out[name] = w[:, start : start + n].sum(dim=1)
        start += n
    if start != w.shape[1]:
        raise RuntimeError(f"the policy has {w.shape[1]} tokens, the groups {start}; lerobot's ACT changed")
    return out


#: The test-time intervention of the hovering analysis (it lives with the runner, which applies it
#: to whole evaluations: ``uaf eval --blank-cameras``).
blank_cameras = blank_camera_tokens
