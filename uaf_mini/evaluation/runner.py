"""A trained checkpoint, reloaded with plain lerobot, as an agent.

:class:`PolicyRunner` loads a folder written by :func:`uaf_mini.learn.train.train_policy`
with lerobot alone (``ACTPolicy.from_pretrained`` and
``make_pre_post_processors(pretrained_path=...)``), masks every full
master-layout observation with :func:`uaf_mini.ablation.masking.mask_observation` (the
function that prepared the training batches) and returns 30-D actions. It
implements both agent protocols of :mod:`uaf_mini.rollout`: one trial
(``reset`` / ``act``) and several trials in lockstep (``reset(seeds)`` /
``act_batch``), where one forward pass answers all of them.

ACT is a conditional VAE: at training time its decoder sees a latent ``z`` that the VAE encoder
infers from the demonstrated chunk; at test time lerobot sets ``z = 0``, the mean of the prior.
``PolicyRunner(..., latent="sample")`` draws ``z`` from the prior N(0, I) instead, with a forward
hook on lerobot's own ``encoder_latent_input_proj`` (the layer that turns ``z`` into the
transformer's latent token): a policy that has learnt several modes then picks one per chunk,
where ``z = 0`` gives their average (chapter *Mode averaging*). The draws come from a generator
seeded at every :meth:`PolicyRunner.reset` from the trials' seeds, so the same seeds give the same
evaluation.

A Diffusion Policy checkpoint (``uaf train --policy-class diffusion``, :mod:`uaf_mini.learn.diffusion`)
runs through the same runner: each new chunk is denoised from noise drawn from that generator (its
DDIM sampling is deterministic given the noise), so its evaluations repeat as ACT's do. It has no
latent to sample and no tokens to attend to or to blank; the runner records no attention for it.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.ablation.masking import mask_observation, state_indices
from uaf_mini.ablation.naming import parse
from uaf_mini.learn import diffusion
from uaf_mini.learn.policy import (  # noqa: F401  (ensemble_setting: part of this module's API)
    SENSOR_FILE,
    chunk_execution,
    ensemble_setting,
    load_checkpoint,
    set_chunk_execution,
)
from uaf_mini.utils.arguments import resolve_device
from uaf_mini.utils.files import read_json

#: How the CVAE latent is set at test time: lerobot's ``zero`` (the prior's mean) or ``sample``.
LATENTS = ("zero", "sample")


def read_sensor_file(checkpoint: str | Path) -> dict:
    """The :data:`~uaf_mini.learn.policy.SENSOR_FILE` of a checkpoint folder (``{}`` if absent)."""
    path = Path(checkpoint) / SENSOR_FILE
    if not path.is_file():
        return {}
    return read_json(path, "retrain or restore the checkpoint")


def token_groups(policy) -> list[tuple[str, int]]:
    """The groups of an ACT policy's encoder tokens in order, with their sizes: ``latent``, ``state``,
    ``env_state`` (where the policy has them) and one per camera (size 0: known only once the
    backbone has run, from its feature maps)."""
    c = policy.config
    groups = [("latent", 1)]
    if c.robot_state_feature is not None:
        groups.append(("state", 1))
    if c.env_state_feature is not None:
        groups.append(("env_state", 1))
    groups += [(key.rsplit(".", 1)[-1], 0) for key in c.image_features]
    return groups


class AttentionHooks:
    """Forward hooks on lerobot's ACT that keep the decoder's cross-attention of every forward pass.

    ``model.decoder.layers[i].multihead_attn`` (a ``torch.nn.MultiheadAttention``) returns the
    weights of every action query over the encoder's tokens, averaged over the heads; summed over
    one group of tokens (:func:`token_groups`) they give that group's share of the attention, and a
    query's shares sum to 1. :meth:`pop` returns the shares of the passes since the last call,
    averaged over decoder layers and queries.
    """

    def __init__(self, policy) -> None:
        self.policy = policy
        self.weights: list[torch.Tensor] = []
        self.sizes: list[int] = []
        model = policy.model

        def keep(module, args, output):
            self.weights.append(output[1].detach())  # (B, queries, tokens)

        def count(module, args, output):
            self.sizes.append(int(output.shape[-2] * output.shape[-1]))  # one call per camera

        self.handles = [layer.multihead_attn.register_forward_hook(keep) for layer in model.decoder.layers]
        if policy.config.image_features:
            self.handles.append(model.encoder_img_feat_input_proj.register_forward_hook(count))

    @property
    def names(self) -> list[str]:
        return [name for name, _ in token_groups(self.policy)]

    def pop(self) -> dict[str, torch.Tensor] | None:
        """Group name -> ``(B,)`` share, for the passes since the last call (``None``: none ran)."""
        if not self.weights:
            return None
        n_layers = len(self.policy.model.decoder.layers)
        w = torch.stack(self.weights[-n_layers:]).mean(dim=(0, 2))  # the last pass: mean over layers, queries
        n_cams = len(self.policy.config.image_features)
        cams, out, start = iter(self.sizes[len(self.sizes) - n_cams :]), {}, 0
        for name, n in token_groups(self.policy):
            n = n or next(cams)
            out[name] = w[:, start : start + n].sum(dim=1)
            start += n
        self.weights.clear()
        self.sizes.clear()
        if start != w.shape[1]:
            raise RuntimeError(
                f"the policy has {w.shape[1]} tokens, the groups {start}; lerobot's ACT changed"
            )
        return out

    def remove(self) -> None:
        for h in self.handles:
            h.remove()


@contextlib.contextmanager
def blank_camera_tokens(policy, cameras: Iterable[str]):
    """Zero the projected tokens of the given cameras while the block runs (a test-time intervention).

    Args:
        policy: A lerobot ``ACTPolicy``.
        cameras: Camera names (``cam_left_high``, ...) among the policy's.

    Raises:
        ValueError: A camera the policy does not see.
    """
    names = [key.rsplit(".", 1)[-1] for key in policy.config.image_features]
    blank = set(cameras)
    unknown = sorted(blank - set(names))
    if unknown:
        raise ValueError(f"the policy sees {', '.join(names) or 'no camera'}, not {', '.join(unknown)}")
    calls = [0]

    def zero(module, args, output):
        k = calls[0] % len(names)  # the backbone runs once per camera, in the config's order
        calls[0] += 1
        return torch.zeros_like(output) if names[k] in blank else output

    hook = policy.model.encoder_img_feat_input_proj.register_forward_hook(zero)
    try:
        yield
    finally:
        hook.remove()


class PolicyRunner:
    """Run a trained checkpoint on full master-layout observations.

    Args:
        checkpoint: A folder written by :func:`uaf_mini.learn.train.train_policy`
            (a ``checkpoints/<step>`` folder or the run's ``final`` folder).
        policy_name: Sensor configuration to use if the folder has no
            :data:`~uaf_mini.learn.policy.SENSOR_FILE`.
        device: Torch device, or ``auto``.
        temporal_ensemble_coeff: Override how chunks are executed: a
            coefficient switches temporal ensembling on (one action per
            query); ``"off"`` executes chunks open loop, ``n_action_steps`` at a
            time. ``None`` keeps the checkpoint's setting.
        n_action_steps: Actions executed per query when ensembling is off
            (default: the whole chunk).
        latent: ``zero`` (lerobot's test-time latent) or ``sample`` (one draw from the prior per
            query; see the module docs).
        blank_cameras: Cameras whose tokens are zeroed for the runner's whole life
            (:func:`blank_camera_tokens`; the hovering analysis's intervention).
        record_attention: Keep, for every action, each token group's share of the decoder's
            attention in the prediction that produced it (:class:`AttentionHooks`;
            :meth:`attention_trace`).
        latent_seed: Seed of the latent draws (and of a Diffusion Policy's noise); every :meth:`reset`
            restarts them from it and the trials' seeds, so a trial group draws the same latents in
            every run.

    Example:
        >>> runner = PolicyRunner("runs/WA-P/final")        # doctest: +SKIP
        >>> runner.reset(); action = runner.act(env_observation)  # doctest: +SKIP
    """

    def __init__(
        self,
        checkpoint: str | Path,
        policy_name: str | None = None,
        device: str = "cpu",
        temporal_ensemble_coeff: float | str | None = None,
        n_action_steps: int | None = None,
        latent: str = "zero",
        latent_seed: int = 0,
        blank_cameras: Sequence[str] = (),
        record_attention: bool = False,
    ) -> None:
        if latent not in LATENTS:
            raise ValueError(f"latent {latent!r}: use one of {', '.join(LATENTS)}")

        path = Path(checkpoint)
        if not (path / "config.json").is_file():
            raise FileNotFoundError(
                f"no lerobot policy checkpoint at {path} (config.json missing); pass a run's 'final' "
                "folder or one of its 'checkpoints/<step>' folders"
            )
        device = resolve_device(device)
        info = read_sensor_file(path)
        self.info = info
        if info:
            self.cfg = parse(policy_name or info["policy"])
        elif policy_name is not None:
            self.cfg = parse(policy_name)
        else:
            raise ValueError(f"{path} has no {SENSOR_FILE}; pass policy_name")
        source_names = info.get("source_state_names")
        self.source_state_names = tuple(source_names) if source_names else tuple(layout.STATE_NAMES)
        self._index = state_indices(self.cfg, self.source_state_names)
        self.policy, self.pre, self.post = load_checkpoint(
            path, preprocessor_overrides={"device_processor": {"device": device}}
        )
        self.policy.config.device = device
        self.policy.to(device)
        self.policy.eval()
        self.device = device
        self.diffusion = diffusion.is_diffusion(self.policy)
        if self.diffusion and (latent != "zero" or blank_cameras):
            raise ValueError(
                f"{path} is a Diffusion Policy: it has no CVAE latent to sample and no camera tokens to "
                "blank; drop --latent and --blank-cameras"
            )
        want = set(self.cfg.image_keys)
        have = set(self.policy.config.image_features)
        state_feat = self.policy.config.robot_state_feature
        if want != have or state_feat is None or tuple(state_feat.shape) != (self.cfg.state_dim,):
            raise ValueError(
                f"checkpoint {path} expects cameras {sorted(have)} and a "
                f"{None if state_feat is None else tuple(state_feat.shape)} state, but policy {self.cfg} "
                f"gives {sorted(want)} and ({self.cfg.state_dim},)"
            )
        shapes = {tuple(f.shape[1:]) for f in self.policy.config.image_features.values()}
        self.image_size: tuple[int, int] | None = shapes.pop() if len(shapes) == 1 else None
        if temporal_ensemble_coeff is not None or n_action_steps is not None:
            self.set_execution(temporal_ensemble_coeff, n_action_steps)
        self.latent, self.latent_seed = latent, int(latent_seed)
        self._latent_draws = torch.Generator().manual_seed(self.latent_seed)
        if latent == "sample":
            self._sample_latent()
        self.blank_cameras = tuple(blank_cameras)
        self._interventions = contextlib.ExitStack()  # hooks kept for the runner's life
        if self.blank_cameras:
            self._interventions.enter_context(blank_camera_tokens(self.policy, self.blank_cameras))
        self._attention = AttentionHooks(self.policy) if record_attention and not self.diffusion else None
        self._queries = 0  # act_batch calls since the last reset (a Diffusion Policy's chunk clock)
        self._attention_log: list[np.ndarray] = []
        self._attention_last: np.ndarray | None = None
        #: Seconds spent in inference (mask, pre-process, select_action, post-process).
        self.inference_s = 0.0
        self.inference_calls = 0

    # ---------------------------------------------------------------- config
    @property
    def cameras(self) -> tuple[str, ...]:
        """The dataset cameras this policy looks at (the only ones a rollout renders)."""
        return tuple(self.cfg.cameras)

    @property
    def execution(self) -> dict:
        """How chunks are executed: ``temporal_ensemble_coeff``, ``n_action_steps`` and ``chunk_size``,
        with ``latent`` and ``latent_seed`` when the latent is sampled and ``blank_cameras`` when some
        are blanked; for a Diffusion Policy, :func:`uaf_mini.learn.diffusion.chunk_execution` and the
        seed of its noise (``noise_seed``)."""
        out = diffusion.chunk_execution(self.policy) if self.diffusion else chunk_execution(self.policy)
        if self.diffusion:
            out["noise_seed"] = self.latent_seed
        if self.latent != "zero":
            out |= {"latent": self.latent, "latent_seed": self.latent_seed}
        if self.blank_cameras:
            out["blank_cameras"] = list(self.blank_cameras)
        return out

    def _sample_latent(self) -> None:
        """Replace lerobot's test-time ``z = 0`` by draws from the prior, with a forward hook."""
        import torch.nn.functional as F

        proj = getattr(getattr(self.policy, "model", None), "encoder_latent_input_proj", None)
        if proj is None:
            raise ValueError("latent 'sample' needs an ACT policy (no encoder_latent_input_proj found)")

        def hook(module, inputs, output):
            if module.training:  # training infers z from the chunk: leave it alone
                return output
            (z,) = inputs
            drawn = torch.randn(z.shape, generator=self._latent_draws, dtype=z.dtype).to(z.device)
            return F.linear(drawn, module.weight, module.bias)

        proj.register_forward_hook(hook)

    def set_execution(
        self, temporal_ensemble_coeff: float | str | None, n_action_steps: int | None = None
    ) -> None:
        """Switch temporal ensembling on (a coefficient) or off (``"off"``); see the class docs."""
        change = diffusion.set_chunk_execution if self.diffusion else set_chunk_execution
        change(self.policy, temporal_ensemble_coeff, n_action_steps)
        self._queries = 0

    # ---------------------------------------------------------------- agent
    def reset(self, seed=None) -> None:
        """Clear the action queue / ensembler (and restart the latent draws); call at every episode start."""
        self.policy.reset()
        self._queries = 0
        self._attention_log, self._attention_last = [], None
        trials = [] if seed is None else [int(x) for x in np.atleast_1d(seed)]
        state = np.random.SeedSequence([self.latent_seed, *trials]).generate_state(1)[0]
        self._latent_draws.manual_seed(int(state))

    @torch.no_grad()
    def act_batch(self, observations: Sequence[Mapping] | Mapping) -> np.ndarray:
        """Actions ``(B, 30)`` for ``B`` full observations (a list, or one dict of stacked arrays).

        ``B`` must stay the same until the next :meth:`reset`: the action
        queue and the temporal ensembler keep one row per robot.
        """
        t = time.perf_counter()
        if isinstance(observations, Mapping):
            stacked = observations
        else:
            keys = [*self.cfg.image_keys, layout.STATE_KEY]
            stacked = {k: np.stack([np.asarray(o[k]) for o in observations]) for k in keys}
        batch = mask_observation(stacked, self.cfg, self.source_state_names, self._index, self.image_size)
        if self.diffusion:
            action = self.post(self.policy.select_action(self.pre(batch), noise=self._chunk_noise(batch)))
        else:
            action = self.post(self.policy.select_action(self.pre(batch)))
        out = action.reshape(-1, layout.ACTION_DIM).detach().cpu().numpy().astype(np.float32)
        if self._attention is not None:
            self._log_attention(len(out))
        self.inference_s += time.perf_counter() - t
        self.inference_calls += 1
        return out

    def _chunk_noise(self, batch: Mapping) -> torch.Tensor | None:
        """The noise a Diffusion Policy denoises into its next chunk, drawn when one is due (lerobot
        predicts a chunk every ``n_action_steps`` calls, when its action queue is empty)."""
        c = self.policy.config
        due = self._queries % c.n_action_steps == 0
        self._queries += 1
        if not due:
            return None
        rows = len(batch[layout.STATE_KEY])
        noise = torch.randn((rows, c.horizon, layout.ACTION_DIM), generator=self._latent_draws)
        return noise.to(self.device)

    def _log_attention(self, rows: int) -> None:
        shares = self._attention.pop()  # None: this action came from a chunk predicted earlier
        if shares is not None:
            names = self._attention.names
            self._attention_last = np.stack([shares[n].cpu().numpy() for n in names], axis=1)
        last = self._attention_last
        self._attention_log.append(last if last is not None else np.full((rows, 0), np.nan))

    def attention_trace(self) -> tuple[list[str], np.ndarray] | None:
        """Since the last :meth:`reset`: the token groups and, per action, each group's share of the
        attention in the prediction that produced it, ``(actions, B, groups)``; ``None`` when the
        runner does not record attention."""
        if self._attention is None:
            return None
        names = self._attention.names
        rows = [r if r.shape[1] else np.full((r.shape[0], len(names)), np.nan) for r in self._attention_log]
        return names, (np.stack(rows) if rows else np.zeros((0, 0, len(names)))).astype(np.float32)

    def act(self, observation: Mapping) -> np.ndarray:
        """The 30-D action (float32) for one full observation."""
        return self.act_batch([observation])[0]

    __call__ = act
