"""Rung 2 of the diagnostic ladder: ACT without vision, given the object's pose.

A *privileged* policy sees the joint positions and the camera pan/tilt (the
state of :math:`A`) plus the cube's initial pose from the simulator
(``observation.environment_state``: x, y, yaw), and no image at all. It answers
one question: are the demonstrations and the control learnable from this many
episodes when perception is perfect? If it fails too, the images are not the
(only) bottleneck. It is a diagnostic, not one of the paper's policies, and it
exists only for ``cube_in_box``.

The checkpoint is a plain lerobot ``ACTPolicy`` folder (no backbone is built
without image features) with :data:`MARKER_FILE` beside lerobot's files;
:func:`uaf_mini.evaluation.evaluate.evaluate` recognises it and feeds the pose from the
environment's episode metadata (privileged information, as ACT's scripted
policies get ``env_state``).
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from uaf_mini import layout
from uaf_mini.ablation.naming import parse
from uaf_mini.config import PrivilegedPreset
from uaf_mini.scale import get_scale

MARKER_FILE = "uaf_privileged.json"
ENV_STATE_KEY = "observation.environment_state"
ENV_STATE_NAMES = ("cube_x", "cube_y", "cube_yaw")
#: The proprioceptive part: the state of policy A (joint positions and the camera pan/tilt).
STATE_CONFIG = "A"


def pose_of_episode(meta: dict) -> np.ndarray:
    """The environment state of an episode from its metadata (episode log or ``env.episode_meta``)."""
    x, y = meta["object_positions"][0][:2]
    return np.array([x, y, meta["cube_yaw"]], dtype=np.float32)


def _load_frames(root: Path):
    import pyarrow.parquet as pq

    from uaf_mini.ablation.masking import state_indices, state_names_of
    from uaf_mini.dataset.metadata import load_episode_metadata

    info = json.loads((root / "meta" / "info.json").read_text())
    tables = [
        pq.read_table(p, columns=[layout.STATE_KEY, layout.ACTION_KEY, "episode_index", "frame_index"])
        for p in sorted((root / "data").rglob("*.parquet"))
    ]
    import pyarrow as pa

    t = pa.concat_tables(tables)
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
    env_state = np.stack([pose_of_episode(meta[int(e)]) for e in ep])
    return state[:, idx], env_state, action, ep


def _stats(x: np.ndarray) -> dict:
    return {
        "mean": torch.tensor(x.mean(0)),
        "std": torch.tensor(x.std(0) + 1e-6),
        "min": torch.tensor(x.min(0)),
        "max": torch.tensor(x.max(0)),
    }


def train_privileged(
    dataset_root: str | Path,
    out_dir: str | Path,
    seed: int = 0,
    steps: int | None = None,
    preset: PrivilegedPreset | None = None,
    progress: bool = True,
    command: str | None = None,
) -> dict:
    """Train the privileged ACT on a ``cube_in_box`` master dataset.

    Args:
        dataset_root: The master dataset.
        out_dir: New folder for the run (``final/`` holds the checkpoint).
        seed: Seed of the initialisation, batch order and episode split.
        steps: Gradient steps (default: the preset's).
        preset: Settings.
        progress: Show a progress bar.

    Returns:
        The run summary (also written to ``summary.json``).
    """
    from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
    from lerobot.policies import make_pre_post_processors
    from lerobot.policies.act import ACTConfig, ACTPolicy
    from tqdm import tqdm

    from uaf_mini.ablation.masking import split_episodes
    from uaf_mini.dataset.metadata import recording_info

    p = preset or get_scale().privileged
    if steps is not None:
        p = replace(p, steps=int(steps))
    root, out = Path(dataset_root), Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} exists and is not empty; choose another folder")
    state, env_state, action, ep = _load_frames(root)
    n_ep = int(ep.max()) + 1
    split = split_episodes(n_ep, p.val_fraction, seed)
    train_rows = np.nonzero(np.isin(ep, split.train))[0]
    val_rows = np.nonzero(np.isin(ep, split.val))[0]
    # Action chunks with padding past each episode's end.
    ends = {int(e): int(np.nonzero(ep == e)[0].max()) for e in np.unique(ep)}
    offs = np.arange(p.chunk_size)

    def batch(rows):
        q = rows[:, None] + offs[None, :]
        end = np.array([ends[int(ep[r])] for r in rows])[:, None]
        pad = q > end
        q = np.minimum(q, end)
        return {
            layout.STATE_KEY: torch.from_numpy(state[rows]),
            ENV_STATE_KEY: torch.from_numpy(env_state[rows]),
            layout.ACTION_KEY: torch.from_numpy(action[q]),
            f"{layout.ACTION_KEY}_is_pad": torch.from_numpy(pad),
        }

    cfg = ACTConfig(
        input_features={
            layout.STATE_KEY: PolicyFeature(FeatureType.STATE, (state.shape[1],)),
            ENV_STATE_KEY: PolicyFeature(FeatureType.ENV, (env_state.shape[1],)),
        },
        output_features={layout.ACTION_KEY: PolicyFeature(FeatureType.ACTION, (layout.ACTION_DIM,))},
        device="cpu",
        push_to_hub=False,
        chunk_size=p.chunk_size,
        n_action_steps=p.n_action_steps,
        dim_model=p.dim_model,
        n_heads=p.n_heads,
        dim_feedforward=p.dim_feedforward,
        n_encoder_layers=p.n_encoder_layers,
        n_decoder_layers=p.n_decoder_layers,
        latent_dim=p.latent_dim,
        kl_weight=p.kl_weight,
        optimizer_lr=p.lr,
        pretrained_backbone_weights=None,
        normalization_mapping={
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.MEAN_STD,
            "ENV": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        },
    )
    torch.manual_seed(seed)
    policy = ACTPolicy(cfg)
    stats = {
        layout.STATE_KEY: _stats(state[train_rows]),
        ENV_STATE_KEY: _stats(env_state[train_rows]),
        layout.ACTION_KEY: _stats(action[train_rows]),
    }
    pre, post = make_pre_post_processors(cfg, dataset_stats=stats)
    opt = torch.optim.AdamW(policy.parameters(), lr=p.lr, weight_decay=1e-4, fused=True)
    rng = np.random.default_rng(seed)
    policy.train()
    t0 = time.time()
    log = []
    for step in tqdm(range(1, p.steps + 1), desc="train privileged", disable=not progress):
        rows = rng.choice(train_rows, p.batch_size, replace=False)
        loss, info = policy.forward(pre(batch(rows)))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        opt.step()
        if step % 25 == 0 or step == p.steps:
            log.append({"step": step, "l1": float(info["l1_loss"])})
    policy.eval()
    with torch.no_grad():
        val = (
            [
                float(policy.forward(pre(batch(val_rows[s : s + 256])))[1]["l1_loss"])
                for s in range(0, len(val_rows), 256)
            ]
            if len(val_rows)
            else []
        )
    final = out / "final"
    final.mkdir(parents=True)
    policy.save_pretrained(final)
    pre.save_pretrained(final)
    post.save_pretrained(final)
    (final / MARKER_FILE).write_text(
        json.dumps(
            {
                "state_config": STATE_CONFIG,
                "env_state": list(ENV_STATE_NAMES),
                "task": "cube_in_box",
                "dataset": str(root.resolve()),
            }
        )
    )
    summary = {
        "policy": "privileged",
        "steps": p.steps,
        "batch_size": p.batch_size,
        "wall_time_s": time.time() - t0,
        "first_l1": log[0]["l1"],
        "final_l1": log[-1]["l1"],
        "final_val_l1": float(np.mean(val)) if val else None,
        "train_frames": int(len(train_rows)),
        "n_episodes": n_ep,
        "preset": p.__dict__,
        "split": {"train": list(map(int, split.train)), "val": list(map(int, split.val))},
    }
    (out / "run.json").write_text(
        json.dumps(
            {
                "policy": "privileged",
                "dataset": str(root.resolve()),
                "seed": int(seed),
                "scale": recording_info(root).get("scale"),
                **summary,
            },
            indent=1,
        )
    )
    with (out / "log.csv").open("w") as f:
        f.write("step,l1,val_l1\n" + "".join(f"{r['step']},{r['l1']:.6g},\n" for r in log))
        f.write(f"{p.steps},{log[-1]['l1']:.6g},{summary['final_val_l1']}\n" if val else "")
    from uaf_mini.utils.manifest import make_manifest

    recording = recording_info(root)
    scale = recording.get("scale") or "course"
    summary["manifest"] = make_manifest(
        command or f"uaf train --policy privileged --dataset {dataset_root} --out {out_dir} --seed {seed}",
        scale,
        int(seed),
        summary["wall_time_s"],
        sim_fingerprint=recording.get("sim_fingerprint"),  # the data's: learning builds no scene
    )
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def is_privileged(checkpoint: str | Path) -> bool:
    """True for a checkpoint written by :func:`train_privileged`."""
    return (Path(checkpoint) / MARKER_FILE).is_file()


class PrivilegedAgents:
    """The privileged checkpoint as the batched agent of a group of environments.

    Reads each environment's episode metadata at reset: the cube's initial
    pose, which no real robot policy would have.
    """

    cameras: tuple[str, ...] = ()

    def __init__(self, checkpoint: str | Path, envs) -> None:

        from uaf_mini.ablation.masking import state_indices
        from uaf_mini.learn.policy import load_checkpoint

        self.policy, self.pre, self.post = load_checkpoint(checkpoint)
        self.policy.eval()
        self.envs = list(envs)
        self.index = state_indices(parse(STATE_CONFIG))
        self.inference_s = 0.0
        self.inference_calls = 0

    @property
    def execution(self) -> dict:
        c = self.policy.config
        return {
            "temporal_ensemble_coeff": c.temporal_ensemble_coeff,
            "n_action_steps": c.n_action_steps,
            "chunk_size": c.chunk_size,
        }

    def reset(self, seeds=None) -> None:
        self.policy.reset()
        self.env_state = torch.from_numpy(np.stack([pose_of_episode(e.episode_meta) for e in self.envs]))

    @torch.no_grad()
    def act_batch(self, observations) -> np.ndarray:
        t = time.perf_counter()
        state = torch.from_numpy(np.stack([np.asarray(o[layout.STATE_KEY]) for o in observations]))
        batch = {layout.STATE_KEY: state.index_select(-1, self.index), ENV_STATE_KEY: self.env_state}
        out = self.post(self.policy.select_action(self.pre(batch))).reshape(-1, layout.ACTION_DIM).numpy()
        self.inference_s += time.perf_counter() - t
        self.inference_calls += 1
        return out.astype(np.float32)
