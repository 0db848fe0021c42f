"""Sensor masking: one master dataset, many sensor configurations.

The Unified Ablation Framework trains every policy on the same demonstrations
and changes only what the policy may see. This module turns a master
LeRobotDataset (six cameras, 110-D state, 30-D action, see
:mod:`uaf_mini.layout`) into a *masked view* for one
:class:`~uaf_mini.ablation.naming.SensorConfig`:

* excluded cameras and state entries are **dropped**, not zeroed; the state is
  sliced by name, so the policy's input sizes shrink;
* features and normalisation statistics are filtered to match, the action
  stays 30-D and comes in chunks with an ``action_is_pad`` mask, exactly as
  ``LeRobotDataset`` with ``delta_timestamps`` returns it;
* only the selected cameras are ever read and decoded (the loader,
  :class:`uaf_mini.learn.loader.MaskedDataset`, keeps them in an in-memory
  ``uint8`` cache so that training is limited by compute);
* the episode split depends only on the number of episodes and the seed, so
  every configuration sees the same training and validation frames.

:func:`mask_observation` is the one function that maps a full observation
(simulator or real robot, master layout) to the policy's inputs. The view uses
it for every batch, and :class:`uaf_mini.evaluation.runner.PolicyRunner` uses it at
inference.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.ablation.naming import SensorConfig, parse

#: Index-like columns returned with every frame, as ``LeRobotDataset`` does.
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
VIDEO_BACKEND = "pyav"  # avoids lerobot probing torchcodec (noisy without system FFmpeg)


def as_config(cfg: SensorConfig | str) -> SensorConfig:
    """Return ``cfg`` as a :class:`SensorConfig`, parsing it if it is a name."""
    return parse(cfg) if isinstance(cfg, str) else cfg


# --------------------------------------------------------------------- split
@dataclass(frozen=True)
class EpisodeSplit:
    """Training and validation episode indices (sorted).

    Attributes:
        train: Episodes used for gradient steps.
        val: Held-out episodes for the validation loss.
    """

    train: tuple[int, ...]
    val: tuple[int, ...]


def split_episodes(n_episodes: int, val_fraction: float = 0.1, seed: int = 0) -> EpisodeSplit:
    """Choose held-out validation episodes deterministically.

    The split depends only on ``n_episodes``, ``val_fraction`` and ``seed``,
    never on the sensor configuration, so all policies of one ablation share it.

    Args:
        n_episodes: Number of episodes in the master dataset.
        val_fraction: Fraction held out; at least one episode is held out
            whenever there are two or more episodes, and none for
            ``val_fraction == 0``.
        seed: Seed of the permutation.

    Raises:
        ValueError: For no episodes or a fraction outside ``[0, 1)``.
    """
    if n_episodes < 1:
        raise ValueError("the dataset has no episodes")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    n_val = 0
    if val_fraction > 0 and n_episodes >= 2:
        n_val = min(n_episodes - 1, max(1, round(n_episodes * val_fraction)))
    perm = np.random.default_rng(seed).permutation(n_episodes)
    val = sorted(int(e) for e in perm[:n_val])
    train = sorted(int(e) for e in perm[n_val:])
    return EpisodeSplit(train=tuple(train), val=tuple(val))


# ---------------------------------------------------------------- features
def state_names_of(features: Mapping) -> tuple[str, ...]:
    """Return the state entry names recorded in a dataset's ``features``."""
    feat = features.get(layout.STATE_KEY)
    if feat is None:
        return ()
    names = feat.get("names")
    if isinstance(names, Mapping):  # some datasets nest names, e.g. {"motors": [...]}
        names = next(iter(names.values()))
    if names is None:
        n = int(np.prod(feat["shape"]))
        return tuple(layout.STATE_NAMES) if n == layout.STATE_DIM else ()
    return tuple(names)


def check_streams(cfg: SensorConfig | str, features: Mapping, where: str = "the dataset") -> None:
    """Fail early if the dataset lacks a stream the configuration needs.

    Args:
        cfg: Sensor configuration or policy name.
        features: A LeRobotDataset ``features`` dict (``meta.features``).
        where: How to name the dataset in the message.

    Raises:
        ValueError: Naming every missing camera and state entry.
    """
    cfg = as_config(cfg)
    problems = []
    for key in cfg.image_keys:
        feat = features.get(key)
        if feat is None:
            problems.append(f"camera stream '{key}'")
        elif feat.get("dtype") not in ("image", "video"):
            problems.append(f"camera stream '{key}' (stored as {feat.get('dtype')}, not image/video)")
    have = set(state_names_of(features))
    missing = [n for n in cfg.state_names if n not in have]
    if missing:
        groups = list(dict.fromkeys(n.rsplit("_", 1)[0] for n in missing))  # master order
        problems.append(
            f"state entries {', '.join(g + '_*' for g in groups)} ({len(missing)} values) "
            f"in '{layout.STATE_KEY}'"
        )
    act = features.get(layout.ACTION_KEY)
    if act is None:
        problems.append(f"the '{layout.ACTION_KEY}' stream")
    elif tuple(act["shape"]) != (layout.ACTION_DIM,):
        problems.append(f"a {layout.ACTION_DIM}-D '{layout.ACTION_KEY}' (it has shape {tuple(act['shape'])})")
    if problems:
        raise ValueError(
            f"policy {cfg} ({cfg.describe()}) needs " + "; ".join(problems) + f", which {where} lacks."
        )


def state_indices(cfg: SensorConfig | str, state_names: Sequence[str] | None = None) -> torch.Tensor:
    """Return the positions of the configuration's state entries in a state vector.

    Args:
        cfg: Sensor configuration or policy name.
        state_names: Names of the full state vector (default: the 110-D
            master layout).

    Raises:
        ValueError: If a needed entry is not in ``state_names``.
    """
    cfg = as_config(cfg)
    names = list(layout.STATE_NAMES if state_names is None else state_names)
    pos = {n: i for i, n in enumerate(names)}
    missing = [n for n in cfg.state_names if n not in pos]
    if missing:
        raise ValueError(f"policy {cfg} needs state entries the state vector lacks: {missing[:4]}...")
    return torch.tensor([pos[n] for n in cfg.state_names], dtype=torch.long)


def masked_features(
    cfg: SensorConfig | str, features: Mapping, image_size: tuple[int, int] | None = None
) -> dict:
    """Filter a dataset ``features`` dict to one configuration.

    Unselected cameras and the simulator's environment state
    (:data:`uaf_mini.layout.ENV_STATE_KEY`) are removed, the state gets the
    configuration's shape and names, everything else (action, index columns)
    is kept.

    Args:
        cfg: Sensor configuration or policy name.
        features: The master dataset's ``meta.features``.
        image_size: Policy image size if frames are resampled (see
            :func:`mask_observation`).
    """
    cfg = as_config(cfg)
    check_streams(cfg, features)
    out = {}
    for key, feat in features.items():
        if key.startswith(layout.IMAGE_KEY_PREFIX) and key not in cfg.image_keys:
            continue
        if key == layout.ENV_STATE_KEY:  # the simulator's truth: no configuration sees it
            continue
        feat = dict(feat)
        if key.startswith(layout.IMAGE_KEY_PREFIX) and image_size is not None:
            feat["shape"] = (*image_size, feat["shape"][2])
        if key == layout.STATE_KEY:
            feat["shape"] = (cfg.state_dim,)
            feat["names"] = list(cfg.state_names)
        out[key] = feat
    return out


def masked_stats(cfg: SensorConfig | str, stats: Mapping, state_names: Sequence[str] | None = None) -> dict:
    """Filter normalisation statistics (``meta.stats``) to one configuration.

    Per-entry state statistics are sliced by name; scalar ones (``count``) are
    kept; unselected cameras are dropped.
    """
    cfg = as_config(cfg)
    idx = state_indices(cfg, state_names).numpy()
    out: dict = {}
    for key, st in stats.items():
        if (
            key.startswith(layout.IMAGE_KEY_PREFIX) and key not in cfg.image_keys
        ) or key == layout.ENV_STATE_KEY:
            continue
        if key == layout.STATE_KEY:
            sliced = {}
            for name, val in st.items():
                arr = np.asarray(val)
                n_full = len(state_names) if state_names is not None else layout.STATE_DIM
                sliced[name] = arr[idx] if arr.ndim >= 1 and arr.shape[0] == n_full else arr
            out[key] = sliced
        else:
            out[key] = {name: np.asarray(val) for name, val in st.items()}
    return out


def policy_features(
    cfg: SensorConfig | str, features: Mapping, image_size: tuple[int, int] | None = None
) -> tuple[dict, dict]:
    """Return ``(input_features, output_features)`` for lerobot's ``ACTConfig``.

    The masked state becomes ``observation.state`` (type STATE), the selected
    cameras VISUAL features (CHW) and ``action`` the output.
    """
    from lerobot.configs import FeatureType
    from lerobot.utils.feature_utils import dataset_to_policy_features

    feats = masked_features(cfg, features, image_size)
    keep = {k: v for k, v in feats.items() if k.startswith("observation.") or k == layout.ACTION_KEY}
    pf = dataset_to_policy_features(keep)
    out = {k: f for k, f in pf.items() if f.type is FeatureType.ACTION}
    inp = {k: f for k, f in pf.items() if k not in out}
    return inp, out


# --------------------------------------------------------------- masking fn
def _image_to_chw_float(img, image_size: tuple[int, int] | None = None) -> torch.Tensor:
    t = torch.from_numpy(np.ascontiguousarray(img)) if isinstance(img, np.ndarray) else torch.as_tensor(img)
    if t.dtype != torch.uint8 or t.ndim < 3 or t.shape[-1] != 3:
        raise ValueError(f"camera images must be uint8 (..., H, W, 3), got {tuple(t.shape)} {t.dtype}")
    out = t.movedim(-1, -3).to(torch.float32).div(255)
    if image_size is not None and tuple(out.shape[-2:]) != tuple(image_size):
        lead = out.shape[:-3]
        flat = out.reshape(-1, *out.shape[-3:])
        flat = torch.nn.functional.interpolate(flat, size=tuple(image_size), mode="area")
        out = flat.reshape(*lead, *flat.shape[-3:])
    return out


def policy_image_size(features: Mapping, downsample: int = 1) -> tuple[int, int] | None:
    """Return the image size a policy sees when frames are downsampled by ``downsample``.

    ``None`` means native resolution (``downsample == 1``).
    """
    if downsample == 1:
        return None
    if downsample < 1:
        raise ValueError(f"image downsample factor must be >= 1, got {downsample}")
    for key, feat in features.items():
        if key.startswith(layout.IMAGE_KEY_PREFIX):
            h, w = feat["shape"][:2]
            return (max(1, h // downsample), max(1, w // downsample))
    return None


def mask_observation(
    obs: Mapping,
    cfg: SensorConfig | str,
    state_names: Sequence[str] | None = None,
    index: torch.Tensor | None = None,
    image_size: tuple[int, int] | None = None,
) -> dict[str, torch.Tensor]:
    """Map a full observation to the inputs of one policy.

    The same function prepares training batches and live observations, so the
    policy sees the same kind of tensors in both.

    Args:
        obs: ``observation.images.<cam>`` as uint8 ``(H, W, 3)`` arrays (or
            ``(B, H, W, 3)`` batches, numpy or torch) and ``observation.state``
            as float ``(110,)`` (or ``(B, 110)``). Cameras the policy does not
            use may be present or absent; they are never touched.
        cfg: Sensor configuration or policy name.
        state_names: Names of the entries of ``obs["observation.state"]``
            (default: the master layout).
        index: Precomputed :func:`state_indices` (a speed-up for loops).
        image_size: ``(height, width)`` the policy expects; frames of another
            size are area-resampled (``None``: keep the native size).

    Returns:
        ``observation.images.<cam>`` float32 ``(..., 3, H, W)`` in ``[0, 1]``
        for the selected cameras and ``observation.state`` float32
        ``(..., state_dim)``.

    Raises:
        ValueError: If a needed camera or the state is missing, or has the
            wrong size.
    """
    cfg = as_config(cfg)
    out: dict[str, torch.Tensor] = {}
    for key in cfg.image_keys:
        if key not in obs:
            raise ValueError(f"policy {cfg} needs camera '{key}', which the observation lacks")
        out[key] = _image_to_chw_float(obs[key], image_size)
    if layout.STATE_KEY not in obs:
        raise ValueError(f"the observation has no '{layout.STATE_KEY}'")
    state = obs[layout.STATE_KEY]
    state = torch.from_numpy(np.asarray(state)) if not isinstance(state, torch.Tensor) else state
    n_full = len(state_names) if state_names is not None else layout.STATE_DIM
    if state.shape[-1] != n_full:
        raise ValueError(f"'{layout.STATE_KEY}' has {state.shape[-1]} values, expected {n_full}")
    if index is None:
        index = state_indices(cfg, state_names)
    out[layout.STATE_KEY] = state.to(torch.float32).index_select(-1, index)
    return out


# ------------------------------------------------------------ image decoding
