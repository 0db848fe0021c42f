"""The graders tell right answers from plausible wrong ones: a mutation suite for the exercise notebooks.

Every exercise question of the six exercise notebooks has a set of wrong answers
(:data:`MUTANTS`) that a student could really write: off by one, the wrong
level, axis or order, a hard-coded shape, an ignored argument, a normal
approximation for the bootstrap, or a call to the library function that the
exercise asks the student to write (those compute the right values; the text
forbids them). Each is graded with the test files that ``otter assign`` puts
into the autograder zip, public and hidden alike, run by otter's own runner
(:class:`otter.test_files.ExceptionTestFile`) against the namespace of the
executed solution notebook in which the question's functions are replaced by
the wrong answer. Every wrong answer must score below full marks for its
question, and the solution full marks.

One submission also goes through ``otter run`` with a built autograder zip,
so that the in-process grading is checked against the real one.
"""

from __future__ import annotations

import ast
import json
import os
import subprocess
import sys
import zipfile
from dataclasses import dataclass
from pathlib import Path
from textwrap import dedent

import nbformat
import pytest
import yaml
from otter.test_files import ExceptionTestFile

from uaf_mini import course
from uaf_mini.course import handout

#: Every test here grades with the handout's autograders, which take a minute to build.
pytestmark = pytest.mark.slow


@dataclass(frozen=True)
class Mutant:
    """A wrong answer to one exercise question.

    Attributes:
        name: What is wrong with it, in a few words.
        source: Python code that (re)defines some of the question's functions; it runs
            in the notebook's namespace after the solution's functions.
        forbidden: The answer computes the right values, but by calling a function that
            the exercise forbids (so it must pass the question's public tests).
    """

    name: str
    source: str
    forbidden: bool = False


def _m(name: str, source: str, forbidden: bool = False) -> Mutant:
    return Mutant(name, dedent(source).strip() + "\n", forbidden)


#: (chapter, question) -> the wrong answers graded for that question.
MUTANTS: dict[tuple[str, str], tuple[Mutant, ...]] = {
    # ------------------------------------------------------------------ intro
    ("intro", "ranking"): (
        _m(
            "sorted ascending, then reversed (ties come out reversed)",
            """
            def ranking(table, task):
                rows = table[table.task == task]
                return rows.set_index("policy")["success_rate_pct"].sort_values(kind="stable")[::-1]
            """,
        ),
        _m(
            "the default sort, which is not stable",
            """
            def ranking(table, task):
                rows = table[table.task == task]
                return rows.set_index("policy")["success_rate_pct"].sort_values(ascending=False)
            """,
        ),
        _m(
            "every task's rows",
            """
            def ranking(table, task):
                rates = table.set_index("policy")["success_rate_pct"]
                return rates.sort_values(ascending=False, kind="stable")
            """,
        ),
    ),
    ("intro", "streams"): (
        _m(
            "velocity and torque count once, for the arm, the hand or both",
            """
            def n_streams(name):
                cfg = parse(name)
                return (len(cfg.cameras) + int(cfg.pressure) + int(cfg.velocity_arm or cfg.velocity_hand)
                        + int(cfg.torque_arm or cfg.torque_hand))
            """,
        ),
        _m(
            "joint positions counted as a stream",
            """
            def n_streams(name):
                cfg = parse(name)
                return 1 + len(cfg.cameras) + sum(bool(getattr(cfg, option)) for option in STATE_OPTIONS)
            """,
        ),
        _m(
            "Pearson correlation of the values, not of their ranks",
            """
            def sensor_correlation(table, task):
                rows = table[table.task == task]
                return float(rows.policy.map(n_streams).corr(rows.success_rate_pct))
            """,
        ),
        _m(
            "the correlation over the whole table",
            """
            def sensor_correlation(table, task):
                return float(table.policy.map(n_streams).rank().corr(table.success_rate_pct.rank()))
            """,
        ),
    ),
    # ------------------------------------------------------------------ simulated_g1
    ("simulated_g1", "footprint"): (
        _m(
            "fovy used as radians",
            """
            def focal_px(fovy_deg, height_px):
                return (height_px / 2) / np.tan(fovy_deg / 2)
            """,
        ),
        _m(
            "the whole height over tan(fovy / 2)",
            """
            def focal_px(fovy_deg, height_px):
                return height_px / np.tan(np.radians(fovy_deg) / 2)
            """,
        ),
        _m(
            "the exact disc radius f r / sqrt(d^2 - r^2), not the approximation asked for",
            """
            def sphere_footprint_px(fovy_deg, height_px, distance_m, radius_m):
                f = focal_px(fovy_deg, height_px)
                return np.pi * (f * radius_m / np.sqrt(distance_m**2 - radius_m**2)) ** 2
            """,
        ),
        _m(
            "the diameter in place of the radius",
            """
            def sphere_footprint_px(fovy_deg, height_px, distance_m, radius_m):
                return np.pi * (focal_px(fovy_deg, height_px) * 2 * radius_m / distance_m) ** 2
            """,
        ),
    ),
    ("simulated_g1", "pressure_snr"): (
        _m(
            "sample variances (ddof=1)",
            """
            def detection_snr(readings, loaded):
                x = np.asarray(readings, dtype=float)
                on = np.broadcast_to(np.asarray(loaded, dtype=bool).reshape(len(x), -1), x.shape)
                out = np.full(x.shape[1], np.nan)
                for j in range(x.shape[1]):
                    a, b = x[on[:, j], j], x[~on[:, j], j]
                    if a.size > 1 and b.size > 1:
                        out[j] = (a.mean() - b.mean()) / np.sqrt((a.var(ddof=1) + b.var(ddof=1)) / 2)
                return out
            """,
        ),
        _m(
            "the mean of the two standard deviations",
            """
            def detection_snr(readings, loaded):
                x = np.asarray(readings, dtype=float)
                on = np.broadcast_to(np.asarray(loaded, dtype=bool).reshape(len(x), -1), x.shape)
                out = np.full(x.shape[1], np.nan)
                for j in range(x.shape[1]):
                    a, b = x[on[:, j], j], x[~on[:, j], j]
                    if a.size and b.size:
                        out[j] = (a.mean() - b.mean()) / ((a.std() + b.std()) / 2)
                return out
            """,
        ),
        _m(
            "a (T, n) mask reduced to one state per step (loaded when any taxel is)",
            """
            def detection_snr(readings, loaded):
                x = np.asarray(readings, dtype=float)
                on = np.asarray(loaded, dtype=bool)
                if on.ndim == 2:
                    on = on.any(axis=1)
                out = np.full(x.shape[1], np.nan)
                for j in range(x.shape[1]):
                    a, b = x[on, j], x[~on, j]
                    if a.size and b.size:
                        out[j] = (a.mean() - b.mean()) / np.sqrt((a.var() + b.var()) / 2)
                return out
            """,
        ),
        _m(
            "the absolute difference of the means",
            """
            def detection_snr(readings, loaded):
                x = np.asarray(readings, dtype=float)
                on = np.broadcast_to(np.asarray(loaded, dtype=bool).reshape(len(x), -1), x.shape)
                out = np.full(x.shape[1], np.nan)
                for j in range(x.shape[1]):
                    a, b = x[on[:, j], j], x[~on[:, j], j]
                    if a.size and b.size:
                        out[j] = abs(a.mean() - b.mean()) / np.sqrt((a.var() + b.var()) / 2)
                return out
            """,
        ),
    ),
    # ------------------------------------------------------------------ recording
    ("recording", "min_jerk"): (
        _m(
            "t / T not clamped to [0, 1]",
            """
            def min_jerk_segment(q0, q1, duration, t):
                q0 = np.atleast_1d(np.asarray(q0, dtype=float))
                q1 = np.atleast_1d(np.asarray(q1, dtype=float))
                a = np.asarray(t, dtype=float) / duration
                s = a**3 * (10.0 - 15.0 * a + 6.0 * a**2)
                return q0[None, :] + s[:, None] * (q1 - q0)[None, :]
            """,
        ),
        _m(
            "the cubic smoothstep 3a^2 - 2a^3 (and its peak speed 1.5)",
            """
            def min_jerk_segment(q0, q1, duration, t):
                q0 = np.atleast_1d(np.asarray(q0, dtype=float))
                q1 = np.atleast_1d(np.asarray(q1, dtype=float))
                a = np.clip(np.asarray(t, dtype=float) / duration, 0.0, 1.0)
                s = 3 * a**2 - 2 * a**3
                return q0[None, :] + s[:, None] * (q1 - q0)[None, :]


            def min_duration(q0, q1, max_speed):
                dq = np.abs(np.asarray(q1, dtype=float) - np.asarray(q0, dtype=float))
                return float(1.5 * dq.max() / max_speed) if dq.size else 0.0
            """,
        ),
        _m(
            "the operator's min_jerk, imported under another name",
            """
            from uaf_mini.teleop.operator import min_jerk as _profile


            def min_jerk_segment(q0, q1, duration, t):
                q0 = np.atleast_1d(np.asarray(q0, dtype=float))
                q1 = np.atleast_1d(np.asarray(q1, dtype=float))
                s = np.array([_profile(x / duration) for x in np.asarray(t, dtype=float)])
                return q0[None, :] + s[:, None] * (q1 - q0)[None, :]
            """,
            forbidden=True,
        ),
        _m(
            "min_duration without the factor s'(1/2)",
            """
            def min_duration(q0, q1, max_speed):
                dq = np.abs(np.asarray(q1, dtype=float) - np.asarray(q0, dtype=float))
                return float(dq.max() / max_speed) if dq.size else 0.0
            """,
        ),
        _m(
            "min_duration from the length of the whole move, not its largest coordinate",
            """
            def min_duration(q0, q1, max_speed):
                dq = np.asarray(q1, dtype=float) - np.asarray(q0, dtype=float)
                return float(1.875 * np.linalg.norm(dq) / max_speed)
            """,
        ),
    ),
    ("recording", "episodes"): (
        _m(
            "every episode of ds.meta, not those ds holds",
            """
            def episode_seconds(ds):
                return np.asarray(ds.meta.episodes["length"], dtype=float) / ds.fps
            """,
        ),
        _m(
            "last timestamp minus first (one frame short)",
            """
            def episode_seconds(ds):
                cols = ds.hf_dataset.select_columns(["timestamp", "episode_index"]).with_format("numpy")[:]
                episodes = sorted(ds.episodes) if ds.episodes is not None else range(ds.meta.total_episodes)
                return np.array([np.ptp(cols["timestamp"][cols["episode_index"] == e]) for e in episodes])
            """,
        ),
        _m(
            "episodes in the order ds.episodes lists them",
            """
            def episode_seconds(ds):
                ep = ds.hf_dataset.select_columns(["episode_index"]).with_format("numpy")[:]["episode_index"]
                episodes = ds.episodes if ds.episodes is not None else range(ds.meta.total_episodes)
                return np.array([np.count_nonzero(ep == e) / ds.fps for e in episodes], dtype=float)


            def action_range(ds, name):
                j = list(ds.features["action"]["names"]).index(name)
                cols = ds.hf_dataset.select_columns(["action", "episode_index"]).with_format("numpy")[:]
                act, ep = np.asarray(cols["action"])[:, j], cols["episode_index"]
                episodes = ds.episodes if ds.episodes is not None else range(ds.meta.total_episodes)
                return np.array([np.ptp(act[ep == e]) for e in episodes], dtype=float)
            """,
        ),
        _m(
            "one range over all frames, repeated per episode",
            """
            def action_range(ds, name):
                j = list(ds.features["action"]["names"]).index(name)
                act = np.asarray(ds.hf_dataset.select_columns(["action"]).with_format("numpy")[:]["action"])
                return np.full(ds.num_episodes, np.ptp(act[:, j]))
            """,
        ),
    ),
    ("recording", "expert"): (
        _m(
            "execution times of None counted as 0",
            """
            _right = expert_summary


            def expert_summary(results, task):
                out = _right(results, task)
                times = [r["execution_time"] or 0.0 for r in results[task]["per_trial"]]
                return {**out, "mean_time_s": float(np.mean(times))}
            """,
        ),
        _m(
            "the commonest event by its largest count in one trial",
            """
            _right = expert_summary


            def expert_summary(results, task):
                best, most = None, 0
                for r in results[task]["per_trial"]:
                    for k, v in r["event_counts"].items():
                        if v > most:
                            best, most = k, v
                return {**_right(results, task), "commonest_event": best}
            """,
        ),
        _m(
            "an event named even when every count is 0",
            """
            _right = expert_summary


            def expert_summary(results, task):
                totals = {}
                for r in results[task]["per_trial"]:
                    for k, v in r["event_counts"].items():
                        totals[k] = totals.get(k, 0) + v
                return {**_right(results, task), "commonest_event": max(totals, key=totals.get)}
            """,
        ),
        _m(
            "ties broken by the events' names",
            """
            _right = expert_summary


            def expert_summary(results, task):
                totals = {}
                for r in results[task]["per_trial"]:
                    for k, v in r["event_counts"].items():
                        totals[k] = totals.get(k, 0) + v
                best = max(sorted(totals), key=totals.get)
                return {**_right(results, task), "commonest_event": best if totals[best] > 0 else None}
            """,
        ),
    ),
    # ------------------------------------------------------------------ sensor_masking
    ("sensor_masking", "state_indices"): (
        _m(
            "the library's state_indices, imported under another name",
            """
            from uaf_mini.ablation.masking import state_indices as _library_state_indices


            def state_indices(name):
                return _library_state_indices(name).numpy()
            """,
            forbidden=True,
        ),
        _m(
            "SensorConfig.state_names looked up in the layout",
            """
            def state_indices(name):
                return np.array([layout.STATE_NAMES.index(n) for n in parse(name).state_names])
            """,
            forbidden=True,
        ),
        _m(
            "the camera angles kept for every policy",
            """
            def state_indices(name):
                cfg = parse(name)
                keep = []
                for part in layout.PARTS:
                    arm = part.endswith("arm")
                    for quantity in layout.PART_QUANTITIES[part]:
                        if quantity == "qpos":
                            use = True
                        elif quantity == "qvel":
                            use = cfg.velocity_arm if arm else cfg.velocity_hand
                        elif quantity == "torque":
                            use = cfg.torque_arm if arm else cfg.torque_hand
                        else:
                            use = cfg.pressure
                        if use:
                            sl = layout.state_slice(part, quantity)
                            keep += range(sl.start, sl.stop)
                return np.array(keep, dtype=np.int64)
            """,
        ),
        _m(
            "grouped by quantity, not in master order",
            """
            def state_indices(name):
                cfg = parse(name)
                active = any(c in layout.ACTIVE_CAMERAS for c in cfg.cameras)
                keep = []
                for quantity in ("qpos", "qvel", "torque", "pressure"):
                    for part in layout.PARTS:
                        if quantity not in layout.PART_QUANTITIES[part]:
                            continue
                        arm = part.endswith("arm")
                        use = {
                            "qpos": part != "camera" or active,
                            "qvel": cfg.velocity_arm if arm else cfg.velocity_hand,
                            "torque": cfg.torque_arm if arm else cfg.torque_hand,
                            "pressure": cfg.pressure,
                        }[quantity]
                        if use:
                            sl = layout.state_slice(part, quantity)
                            keep += range(sl.start, sl.stop)
                return np.array(keep, dtype=np.int64)
            """,
        ),
    ),
    ("sensor_masking", "mask_frame"): (
        _m(
            "the library's mask_observation, imported under another name",
            """
            from uaf_mini.ablation.masking import mask_observation as _mask


            def mask_frame(obs, name):
                return _mask(obs, name)
            """,
            forbidden=True,
        ),
        _m(
            "images not divided by 255",
            """
            def mask_frame(obs, name):
                out = {}
                for cam in parse(name).cameras:
                    key = layout.image_key(cam)
                    out[key] = torch.as_tensor(np.asarray(obs[key])).movedim(-1, -3).to(torch.float32)
                state = torch.as_tensor(np.asarray(obs[layout.STATE_KEY]), dtype=torch.float32)
                out[layout.STATE_KEY] = state[..., torch.as_tensor(state_indices(name))]
                return out
            """,
        ),
        _m(
            "permute(2, 0, 1), right for one frame only",
            """
            def mask_frame(obs, name):
                out = {}
                for cam in parse(name).cameras:
                    key = layout.image_key(cam)
                    out[key] = torch.as_tensor(np.asarray(obs[key])).permute(2, 0, 1).to(torch.float32) / 255
                state = torch.as_tensor(np.asarray(obs[layout.STATE_KEY]), dtype=torch.float32)
                out[layout.STATE_KEY] = state[..., torch.as_tensor(state_indices(name))]
                return out
            """,
        ),
        _m(
            "reshaped to channels first instead of moving the axis",
            """
            def mask_frame(obs, name):
                out = {}
                for cam in parse(name).cameras:
                    key = layout.image_key(cam)
                    img = torch.as_tensor(np.asarray(obs[key]))
                    h, w = img.shape[-3], img.shape[-2]
                    out[key] = img.reshape(*img.shape[:-3], 3, h, w).to(torch.float32) / 255
                state = torch.as_tensor(np.asarray(obs[layout.STATE_KEY]), dtype=torch.float32)
                out[layout.STATE_KEY] = state[..., torch.as_tensor(state_indices(name))]
                return out
            """,
        ),
    ),
    ("sensor_masking", "cache_bytes"): (
        _m(
            "frames ignored",
            """
            def cache_bytes(name, info, frames=None):
                per_frame = sum(int(np.prod(info["features"][k]["shape"])) for k in parse(name).image_keys)
                return int(info["total_frames"] * per_frame)
            """,
        ),
        _m(
            "frames=0 read as all frames",
            """
            def cache_bytes(name, info, frames=None):
                n = frames or info["total_frames"]
                per_frame = sum(int(np.prod(info["features"][k]["shape"])) for k in parse(name).image_keys)
                return int(n * per_frame)
            """,
        ),
        _m(
            "images of 96 x 128 x 3 hard-coded",
            """
            def cache_bytes(name, info, frames=None):
                n = info["total_frames"] if frames is None else frames
                return int(n * len(parse(name).cameras) * 96 * 128 * 3)
            """,
        ),
        _m(
            "the first camera's shape for every camera",
            """
            def cache_bytes(name, info, frames=None):
                n = info["total_frames"] if frames is None else frames
                keys = parse(name).image_keys
                return int(n * len(keys) * int(np.prod(info["features"][keys[0]]["shape"])))
            """,
        ),
    ),
    # ------------------------------------------------------------------ augmented_act
    ("augmented_act", "tokens"): (
        _m(
            "floor instead of ceil",
            """
            def encoder_tokens(name, height, width, downsample=1):
                h, w = height // downsample, width // downsample
                return 2 + len(parse(name).cameras) * (h // 32) * (w // 32)
            """,
        ),
        _m(
            "one token per state stream",
            """
            def encoder_tokens(name, height, width, downsample=1):
                cfg = parse(name)
                h, w = height // downsample, width // downsample
                options = ("pressure", "velocity_arm", "velocity_hand", "torque_arm", "torque_hand")
                state = 1 + sum(bool(getattr(cfg, o)) for o in options)
                return 1 + state + len(cfg.cameras) * math.ceil(h / 32) * math.ceil(w / 32)
            """,
        ),
        _m(
            "the downsampling folded into the stride (ceil(H / 32 d))",
            """
            def encoder_tokens(name, height, width, downsample=1):
                s = 32 * downsample
                return 2 + len(parse(name).cameras) * math.ceil(height / s) * math.ceil(width / s)
            """,
        ),
        _m(
            "the library's token_count of an ACT config",
            """
            from uaf_mini import layout as _layout
            from uaf_mini.learn.policy import act_config as _act_config
            from uaf_mini.learn.policy import token_count as _token_count


            def encoder_tokens(name, height, width, downsample=1):
                features = _layout.dataset_features((height, width))
                cfg = _act_config(name, "course", features=features, image_downsample=downsample)
                return _token_count(cfg)["total"]
            """,
            forbidden=True,
        ),
    ),
    ("augmented_act", "ensemble"): (
        _m(
            "the newest prediction first",
            """
            def ensembled_actions(chunks, m):
                chunks = np.asarray(chunks, dtype=float)
                T, k, _ = chunks.shape
                out = []
                for t in range(T):
                    first = max(0, t - k + 1)
                    preds = np.stack([chunks[s, t - s] for s in range(t, first - 1, -1)])
                    out.append(ensemble_weights(len(preds), m) @ preds)
                return np.stack(out)
            """,
        ),
        _m(
            "weights exp(+m i)",
            """
            def ensemble_weights(n, m):
                w = np.exp(m * np.arange(n))
                return w / w.sum()
            """,
        ),
        _m(
            "the oldest chunk still reaching t left out",
            """
            def ensembled_actions(chunks, m):
                chunks = np.asarray(chunks, dtype=float)
                T, k, _ = chunks.shape
                out = []
                for t in range(T):
                    first = max(0, t - k + 2)
                    preds = np.stack([chunks[s, t - s] for s in range(first, t + 1)])
                    out.append(ensemble_weights(len(preds), m) @ preds)
                return np.stack(out)
            """,
        ),
        _m(
            "lerobot's ACTTemporalEnsembler",
            """
            from lerobot.policies.act.modeling_act import ACTTemporalEnsembler as _Ensembler


            def ensembled_actions(chunks, m):
                chunks = np.asarray(chunks, dtype=float)
                ens = _Ensembler(m, chunks.shape[1])
                steps = [ens.update(torch.tensor(c[None], dtype=torch.float32))[0] for c in chunks]
                return torch.stack(steps).numpy()
            """,
            forbidden=True,
        ),
    ),
    ("augmented_act", "backbone"): (
        _m(
            "parameter tensors counted, not their values",
            """
            def backbone_share(policy):
                names = [n for n, _ in policy.named_parameters()]
                return sum("backbone" in n for n in names) / len(names)
            """,
        ),
        _m(
            "the state dict counted (buffers too)",
            """
            def backbone_share(policy):
                sd = policy.state_dict()
                backbone = sum(v.numel() for k, v in sd.items() if "backbone" in k)
                return backbone / sum(v.numel() for v in sd.values())
            """,
        ),
        _m(
            "the parameters of every module named backbone (nested ones counted again)",
            """
            def backbone_share(policy):
                total = sum(p.numel() for p in policy.parameters())
                inside = [m for n, m in policy.named_modules() if "backbone" in n]
                return sum(p.numel() for m in inside for p in m.parameters()) / total
            """,
        ),
        _m(
            "the library's count_parameters",
            """
            from uaf_mini.learn.policy import count_parameters as _count


            def backbone_share(policy):
                c = _count(policy)
                return c["backbone"] / c["total"]
            """,
            forbidden=True,
        ),
    ),
    # ------------------------------------------------------------------ evaluation
    ("evaluation", "wilson"): (
        _m(
            "z at the one-sided quantile inv_cdf(level)",
            """
            def wilson(k, n, level=0.95):
                z = NormalDist().inv_cdf(level)
                p = k / n
                denom = 1 + z * z / n
                centre = (p + z * z / (2 * n)) / denom
                half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
                return max(0.0, centre - half), min(1.0, centre + half)
            """,
        ),
        _m(
            "level ignored (z = 1.96)",
            """
            def wilson(k, n, level=0.95):
                z = 1.96
                p = k / n
                denom = 1 + z * z / n
                centre = (p + z * z / (2 * n)) / denom
                half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
                return max(0.0, centre - half), min(1.0, centre + half)
            """,
        ),
        _m(
            "the z^2 / 4n^2 term left out",
            """
            def wilson(k, n, level=0.95):
                z = NormalDist().inv_cdf(0.5 + level / 2)
                p = k / n
                denom = 1 + z * z / n
                centre = (p + z * z / (2 * n)) / denom
                half = z * math.sqrt(p * (1 - p) / n) / denom
                return max(0.0, centre - half), min(1.0, centre + half)
            """,
        ),
        _m(
            "the library's wilson_interval",
            """
            from uaf_mini.evaluation.evaluate import wilson_interval as _wilson


            def wilson(k, n, level=0.95):
                return _wilson(k, n, level)
            """,
            forbidden=True,
        ),
    ),
    ("evaluation", "bootstrap"): (
        _m(
            "a normal approximation",
            """
            def bootstrap_mean_ci(scores, level=0.95, resamples=10_000, seed=0):
                x = np.asarray(scores, dtype=float)
                half = NormalDist().inv_cdf(0.5 + level / 2) * x.std() / math.sqrt(x.size)
                return float(x.mean() - half), float(x.mean() + half)
            """,
        ),
        _m(
            "quantiles at 1 - level and level",
            """
            def bootstrap_mean_ci(scores, level=0.95, resamples=10_000, seed=0):
                x = np.asarray(scores, dtype=float)
                rng = np.random.default_rng(seed)
                means = x[rng.integers(0, x.size, (resamples, x.size))].mean(axis=1)
                return float(np.quantile(means, 1 - level)), float(np.quantile(means, level))
            """,
        ),
        _m(
            "level ignored (always 95 %)",
            """
            def bootstrap_mean_ci(scores, level=0.95, resamples=10_000, seed=0):
                x = np.asarray(scores, dtype=float)
                rng = np.random.default_rng(seed)
                means = x[rng.integers(0, x.size, (resamples, x.size))].mean(axis=1)
                return float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))
            """,
        ),
        _m(
            "seed ignored",
            """
            def bootstrap_mean_ci(scores, level=0.95, resamples=10_000, seed=0):
                x = np.asarray(scores, dtype=float)
                rng = np.random.default_rng(0)
                means = x[rng.integers(0, x.size, (resamples, x.size))].mean(axis=1)
                a = (1 - level) / 2
                return float(np.quantile(means, a)), float(np.quantile(means, 1 - a))
            """,
        ),
        _m(
            "one resample per column",
            """
            def bootstrap_mean_ci(scores, level=0.95, resamples=10_000, seed=0):
                x = np.asarray(scores, dtype=float)
                rng = np.random.default_rng(seed)
                means = x[rng.integers(0, x.size, (x.size, resamples))].mean(axis=0)
                a = (1 - level) / 2
                return float(np.quantile(means, a)), float(np.quantile(means, 1 - a))
            """,
        ),
        _m(
            "the library's bootstrap_ci",
            """
            from uaf_mini.evaluation.evaluate import bootstrap_ci as _bootstrap


            def bootstrap_mean_ci(scores, level=0.95, resamples=10_000, seed=0):
                return _bootstrap(scores, level=level, resamples=resamples, seed=seed)
            """,
            forbidden=True,
        ),
    ),
    ("evaluation", "hover"): (
        _m(
            "the distance one step early (steps 0 .. T-2)",
            """
            def hover_fraction(t, hand, obj, radius=0.03, max_speed=0.01):
                t, hand, obj = np.asarray(t, float), np.asarray(hand, float), np.asarray(obj, float)
                speed = np.linalg.norm(np.diff(hand, axis=0), axis=1) / np.diff(t)
                near = np.linalg.norm(hand - obj, axis=1)[:-1] < radius
                return float(np.mean(near & (speed < max_speed)))
            """,
        ),
        _m(
            "divided by all T steps",
            """
            def hover_fraction(t, hand, obj, radius=0.03, max_speed=0.01):
                t, hand, obj = np.asarray(t, float), np.asarray(hand, float), np.asarray(obj, float)
                speed = np.linalg.norm(np.diff(hand, axis=0), axis=1) / np.diff(t)
                near = np.linalg.norm(hand - obj, axis=1)[1:] < radius
                return float(np.sum(near & (speed < max_speed)) / len(t))
            """,
        ),
        _m(
            "one time step t[1] - t[0] for all steps",
            """
            def hover_fraction(t, hand, obj, radius=0.03, max_speed=0.01):
                t, hand, obj = np.asarray(t, float), np.asarray(hand, float), np.asarray(obj, float)
                speed = np.linalg.norm(np.diff(hand, axis=0), axis=1) / (t[1] - t[0])
                near = np.linalg.norm(hand - obj, axis=1)[1:] < radius
                return float(np.mean(near & (speed < max_speed)))
            """,
        ),
        _m(
            "the two hands' fractions added",
            """
            def trial_hover(npz):
                sides = ("ee_left", "ee_right")
                return sum(hover_fraction(npz["t"], npz[s], npz["object_cube"]) for s in sides)
            """,
        ),
        _m(
            "the two hands' fractions averaged",
            """
            def trial_hover(npz):
                sides = ("ee_left", "ee_right")
                return float(np.mean([hover_fraction(npz["t"], npz[s], npz["object_cube"]) for s in sides]))
            """,
        ),
    ),
}


# ------------------------------------------------------------------ the notebooks and their graders
@dataclass(frozen=True)
class Question:
    """One exercise question of an exercise notebook.

    Attributes:
        chapter: The notebook's chapter.
        name: The question's otter name.
        points: Its points (the question config).
        answer: The code of its solution cells.
        functions: The names of the functions the solution defines.
    """

    chapter: str
    name: str
    points: float
    answer: str
    functions: tuple[str, ...]


def _marker(cell) -> str:
    return cell.source.strip().splitlines()[0].strip().upper() if cell.source.strip() else ""


def read_questions(chapter: str) -> list[Question]:
    """The questions of an exercise notebook, with their solution code, in notebook order."""
    nb = nbformat.read(handout.exercises_dir() / f"{chapter}.ipynb", as_version=4)
    questions, config, answer, in_solution = [], None, [], False
    for cell in nb.cells:
        mark = _marker(cell) if cell.cell_type == "raw" else ""
        if mark == "# BEGIN QUESTION":
            config, answer = yaml.safe_load(cell.source.split("\n", 1)[1]), []
        elif mark == "# BEGIN SOLUTION":
            in_solution = True
        elif mark == "# END SOLUTION":
            in_solution = False
        elif mark == "# END QUESTION":
            code = "\n\n".join(answer)
            defs = tuple(n.name for n in ast.parse(code).body if isinstance(n, ast.FunctionDef))
            questions.append(Question(chapter, config["name"], config["points"], code, defs))
        elif in_solution and cell.cell_type == "code":
            answer.append(cell.source)
    return questions


QUESTIONS = [q for chapter in handout.CHAPTERS for q in read_questions(chapter)]
CASES = [(q, m) for q in QUESTIONS for m in MUTANTS.get((q.chapter, q.name), ())]


def _definitions(code: str) -> str:
    """The function definitions of ``code`` (imports and demonstration code left out)."""
    tree = ast.parse(code)
    return ast.unparse(ast.Module([n for n in tree.body if isinstance(n, ast.FunctionDef)], type_ignores=[]))


@dataclass
class Graders:
    """The built autograders and the executed solution notebooks of every chapter.

    Attributes:
        out: The folder ``otter assign`` wrote into.
        tests: ``{chapter: {question: test file source}}``, read from each autograder zip.
        namespaces: Executed solution notebooks, per chapter (filled on first use).
    """

    out: Path
    tests: dict[str, dict[str, str]]
    namespaces: dict[str, dict]

    def namespace(self, chapter: str) -> dict:
        """The global namespace of the chapter's solution notebook, run cell by cell here."""
        if chapter not in self.namespaces:
            nb = nbformat.read(self.out / "solutions" / f"{chapter}.ipynb", as_version=4)
            env: dict = {"__name__": "__main__"}
            for i, cell in enumerate(nb.cells):
                if cell.cell_type != "code" or "grader" in cell.source:  # otter's own cells
                    continue
                exec(compile(cell.source, f"<{chapter} cell {i}>", "exec"), env)
            self.namespaces[chapter] = env
        return self.namespaces[chapter]

    def grade(self, question: Question, mutant: Mutant | None = None) -> ExceptionTestFile:
        """Run the question's graded tests against the solution, or against ``mutant`` in its place.

        The question's solution functions are defined again in a copy of the
        notebook's namespace (so that they call each other there), then the
        mutant's code runs in it, as a student's cell would.
        """
        env = dict(self.namespace(question.chapter))
        exec(compile(_definitions(question.answer), f"<{question.name} solution>", "exec"), env)
        if mutant is not None:
            exec(compile(mutant.source, f"<{question.name}: {mutant.name}>", "exec"), env)
        source = self.tests[question.chapter][question.name]
        graded = ExceptionTestFile.from_string(source, path=f"tests/{question.name}.py")
        graded.run(env)
        return graded


def _report(graded: ExceptionTestFile) -> str:
    lines = []
    for r in graded.test_case_results:
        outcome = "passed" if r.passed else r.message.splitlines()[-1]
        lines.append(f"  {r.test_case.name} ({r.test_case.points} pt): {outcome}")
    return "\n".join(lines)


@pytest.fixture(scope="module")
def bundle_env():
    """``UAF_BUNDLE`` points at the smoke bundle while the module runs (the notebooks read it)."""
    root = course.open_bundle("smoke").root
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(course.BUNDLE_ENV, str(Path(root).resolve()))
        mp.setenv("MPLBACKEND", "Agg")
        yield root


@pytest.fixture(scope="module")
def graders(tmp_path_factory, bundle_env) -> Graders:
    out = tmp_path_factory.mktemp("assigned")
    tests: dict[str, dict[str, str]] = {}
    for nb in handout.exercise_notebooks():
        made = handout.assign(nb, out, run_tests=False)
        with zipfile.ZipFile(made.autograder) as z:
            tests[made.chapter] = {
                Path(n).stem: z.read(n).decode()
                for n in z.namelist()
                if n.startswith("tests/") and n.endswith(".py")
            }
    return Graders(out=out, tests=tests, namespaces={})


# ------------------------------------------------------------------ the tests
def test_every_question_has_wrong_answers():
    questions = {(q.chapter, q.name) for q in QUESTIONS}
    assert len(questions) == len(QUESTIONS) == len(handout.exercise_table())
    assert set(MUTANTS) == questions, f"questions without mutants: {sorted(questions - set(MUTANTS))}"
    for q in QUESTIONS:
        mutants = MUTANTS[q.chapter, q.name]
        assert len(mutants) >= 3, f"{q.chapter}/{q.name}: {len(mutants)} wrong answers"
        assert len({m.name for m in mutants}) == len(mutants), (
            f"{q.chapter}/{q.name}: two mutants share a name"
        )
        for m in mutants:
            defined = {n.name for n in ast.parse(m.source).body if isinstance(n, ast.FunctionDef)}
            assert defined & set(q.functions), (
                f"{q.chapter}/{q.name} '{m.name}' replaces none of {q.functions}"
            )


def test_graders_hold_the_notebooks_questions(graders):
    for chapter in handout.CHAPTERS:
        assert set(graders.tests[chapter]) == {q.name for q in QUESTIONS if q.chapter == chapter}, chapter


@pytest.mark.parametrize("question", QUESTIONS, ids=lambda q: f"{q.chapter}/{q.name}")
def test_solution_gets_full_marks(graders, question):
    graded = graders.grade(question)
    assert graded.possible == question.points
    assert graded.score == graded.possible, f"{question.chapter}/{question.name}:\n{_report(graded)}"


@pytest.mark.parametrize(
    ("question", "mutant"), CASES, ids=[f"{q.chapter}/{q.name}: {m.name}" for q, m in CASES]
)
def test_wrong_answer_loses_points(graders, question, mutant):
    graded = graders.grade(question, mutant)
    assert graded.score < graded.possible, (
        f"{question.chapter}/{question.name} gives '{mutant.name}' full marks:\n{_report(graded)}"
    )
    if mutant.forbidden:
        # right values by a forbidden call: the public tests pass, the hidden ones see the call
        public = [r for r in graded.test_case_results if not r.test_case.hidden]
        assert public and all(r.passed for r in public), (
            f"'{mutant.name}' is not a right answer:\n{_report(graded)}"
        )
        hidden = [r for r in graded.test_case_results if r.test_case.hidden and not r.passed]
        assert hidden and all("must not call" in r.message for r in hidden), _report(graded)


def test_otter_run_grades_wrong_answers_as_the_suite_does(graders, tmp_path):
    """A submission with two wrong answers and one right one, graded by ``otter run`` with the zip."""
    chapter = "evaluation"
    wrong = {
        "wilson": next(m for m in MUTANTS[chapter, "wilson"] if m.forbidden),
        "bootstrap": next(m for m in MUTANTS[chapter, "bootstrap"] if m.name == "a normal approximation"),
    }
    questions = {q.name: q for q in QUESTIONS if q.chapter == chapter}
    student = nbformat.read(graders.out / "student" / f"{chapter}.ipynb", as_version=4)
    for cell in student.cells:  # a student's answers: the solution, or a wrong answer after it
        for name, q in questions.items():
            if cell.cell_type == "code" and f"def {q.functions[0]}(" in cell.source:
                cell.source = q.answer + ("\n\n" + wrong[name].source if name in wrong else "")
    submission = tmp_path / f"{chapter}.ipynb"
    nbformat.write(student, submission)
    (tmp_path / "graded").mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "otter", "run", "--no-logo", "-o", str(tmp_path / "graded")]
        + ["-a", str(graders.out / "autograder" / f"{chapter}-autograder.zip"), str(submission)],
        capture_output=True,
        text=True,
        timeout=600,
        env=os.environ.copy(),
    )
    assert proc.returncode == 0, f"otter run failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    tests = json.loads((tmp_path / "graded" / "results.json").read_text())["tests"]
    scores = {t["name"]: t["score"] for t in tests if t["name"] != "Public Tests"}
    want = {name: graders.grade(q, wrong.get(name)).score for name, q in questions.items()}
    assert scores == want, f"otter run: {scores}, in-process: {want}"
    assert scores["hover"] == questions["hover"].points
    assert all(scores[name] < questions[name].points for name in wrong), scores
