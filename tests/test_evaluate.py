"""Closed-loop evaluation: statistics, the rollout loop, uaf eval (fields, determinism, resume, errors)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import uaf_mini
from uaf_mini import layout
from uaf_mini.dataset.metadata import episode_seed
from uaf_mini.evaluation import evaluate as ev
from uaf_mini.recording.record import record_dataset
from uaf_mini.rollout import rollout, rollout_batch
from uaf_mini.teleop.operator import OperatorAgent, run_demonstration


# ------------------------------------------------------------------ statistics
def test_wilson_interval_matches_published_values():
    lo, hi = ev.wilson_interval(25, 50)
    assert lo == pytest.approx(0.366, abs=0.002) and hi == pytest.approx(0.634, abs=0.002)
    lo, hi = ev.wilson_interval(5, 50)
    assert lo == pytest.approx(0.043, abs=0.002) and hi == pytest.approx(0.214, abs=0.002)
    lo, hi = ev.wilson_interval(0, 3)
    assert lo == 0.0 and hi == pytest.approx(0.561, abs=0.002)


def test_bootstrap_interval_is_reproducible_and_brackets_the_mean():
    x = np.random.default_rng(0).uniform(size=40)
    a, b = ev.bootstrap_ci(x), ev.bootstrap_ci(x)
    assert a == b
    assert a[0] < x.mean() < a[1]
    assert ev.bootstrap_ci([0.5]) == (0.5, 0.5)
    # More trials, narrower interval.
    wide = np.subtract(*ev.bootstrap_ci(x[:10])[::-1])
    narrow = np.subtract(*ev.bootstrap_ci(np.tile(x, 10))[::-1])
    assert narrow < wide


def test_eval_seeds_are_disjoint_from_recorded_episode_seeds():
    seeds = set(ev.eval_seeds(200))
    assert len(seeds) == 200
    recorded = {episode_seed(s, k) for s in range(5) for k in range(1000)}
    assert seeds.isdisjoint(recorded)
    with pytest.raises(ValueError, match="at least 1"):
        ev.eval_seeds(0)
    selection = set(ev.eval_seeds(200, "selection"))
    assert len(selection) == 200 and selection.isdisjoint(seeds) and selection.isdisjoint(recorded)
    with pytest.raises(ValueError, match="unknown seed set"):
        ev.eval_seeds(3, "test")


# ------------------------------------------------------------------ rollout loop
def test_operator_rollout_matches_run_demonstration_and_lockstep_changes_nothing():
    envs = [uaf_mini.make_env("cube_in_box", scale="smoke", render_cameras=False) for _ in range(2)]
    single = [run_demonstration(envs[0], s) for s in (11, 12)]
    batch = rollout_batch(envs, [11, 12], agents=[OperatorAgent(e) for e in envs])
    for a, b in zip(single, batch):
        assert a["steps"] == b.steps and a["success"] == b.success
        assert a["subtasks"] == b.info["subtasks"]
    for e in envs:
        e.close()


def test_rollout_renders_only_the_agents_cameras():
    env = uaf_mini.make_env("cube_in_box", scale="smoke")
    seen = []

    class LookOnce:
        cameras = ("cam_left_active",)

        def reset(self, seed=None):
            self.k = 0

        def act(self, obs):
            seen.append({c: int(obs[layout.image_key(c)].max()) for c in layout.CAMERAS})
            return env.home_action

        @property
        def done(self):
            return len(seen) >= 3

    res = rollout(env, LookOnce(), seed=3, trajectory=True, settle_s=0.0)
    env.close()
    assert seen[0]["cam_left_active"] > 0
    assert all(v == 0 for c, v in seen[0].items() if c != "cam_left_active")
    traj = res.trajectory.arrays()
    assert traj["ee_left"].shape == (res.steps + 1, 3) and traj["gaze"].shape == (res.steps + 1, 2)


# ------------------------------------------------------------------ uaf eval
@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    """A smoke-scale cube_in_box dataset and an A policy trained on it for a few steps."""
    from uaf_mini.learn import train

    root = tmp_path_factory.mktemp("evalds")
    ds = record_dataset("cube_in_box", root / "ds", episodes=2, scale="smoke", progress=False)
    res = train.train_policy(
        "A",
        ds,
        root / "A",
        scale="smoke",
        seed=0,
        steps=4,
        overrides=dict(batch_size=4, log_every=2, val_every=4, val_batches=1, checkpoint_every=4),
        threads=1,
        progress=False,
        verbose=False,
    )
    return res.final_dir


def _eval(ck, out, **kw):
    kw.setdefault("trials", 2)
    kw.setdefault("batch", 2)
    return ev.evaluate(ck, "cube_in_box", out, progress=False, **kw)


@pytest.fixture(scope="module")
def first_eval(tiny_checkpoint, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "A"
    return out, _eval(tiny_checkpoint, out)


def test_eval_writes_every_field(first_eval):
    out, s = first_eval
    for key in (
        "trials",
        "mean_success",
        "success_ci95",
        "completed",
        "completed_fraction",
        "completed_ci95",
        "mean_execution_time_s",
        "truncations",
        "inference_ms_per_step",
        "subtask_means",
        "manifest",
    ):
        assert key in s, key
    assert s["trials"] == 2 and s["policy"] == "A" and s["task"] == "cube_in_box"
    assert s["inference_ms_per_step"] > 0
    for key in (
        "command",
        "checkpoint",
        "training",
        "scale",
        "seeds",
        "code_version",
        "machine",
        "wall_time_s",
    ):
        assert key in s["manifest"], key
    assert s["manifest"]["training"]["policy"] == "A"
    assert set(s["manifest"]["libraries"]) == {"mujoco", "numpy", "torch", "lerobot"}
    trials = ev.load_trials(out)
    assert list(trials["seed"]) == ev.eval_seeds(2)
    row = trials.iloc[0]
    assert set(row["subtasks"][0]) == {"move_to_object", "grasp", "move_to_box", "in_box"}
    assert row["success"] == pytest.approx(np.mean(list(row["subtasks"][0].values())))
    for key in ("returned_home", "execution_time", "truncated", "event_counts", "steps"):
        assert key in row.index
    traj = np.load(out / row["trajectory"])
    assert {"t", "ee_left", "ee_right", "gaze", "object_cube", "success"} <= set(traj.files)
    assert traj["ee_left"].shape[0] == row["steps"] + 1
    assert (out / "trials.csv").is_file()
    assert any((out / "videos").glob("*.gif"))


def test_eval_is_deterministic(tiny_checkpoint, first_eval, tmp_path):
    out, _ = first_eval
    _eval(tiny_checkpoint, tmp_path / "again", videos=False)
    a = (out / ev.TRIALS_FILE).read_text()
    b = (tmp_path / "again" / ev.TRIALS_FILE).read_text()
    assert a == b
    ta = np.load(out / "trajectories" / f"seed_{ev.EVAL_SEED_BASE}.npz")
    tb = np.load(tmp_path / "again" / "trajectories" / f"seed_{ev.EVAL_SEED_BASE}.npz")
    np.testing.assert_array_equal(ta["ee_right"], tb["ee_right"])


def test_eval_resumes_where_it_stopped(tiny_checkpoint, first_eval, tmp_path):
    out, _ = first_eval
    part = tmp_path / "part"
    _eval(tiny_checkpoint, part, batch=1, trials=1, videos=False)
    # Same settings but more trials is another evaluation; resume needs the same command.
    with pytest.raises(ValueError, match="other settings"):
        _eval(tiny_checkpoint, part, batch=1, trials=2, videos=False)
    full = tmp_path / "full"
    _eval(tiny_checkpoint, full, batch=1, videos=False)
    lines = (full / ev.TRIALS_FILE).read_text().splitlines()
    # A crash after the first trial, in the middle of writing the second line.
    (full / ev.TRIALS_FILE).write_text(lines[0] + "\n" + lines[1][:20])
    s = _eval(tiny_checkpoint, full, batch=1, videos=False)
    assert s["trials"] == 2
    assert (full / ev.TRIALS_FILE).read_text().splitlines() == lines


def test_eval_refuses_a_checkpoint_of_another_task(tiny_checkpoint, tmp_path):
    with pytest.raises(ValueError, match="trained on cube_in_box"):
        ev.evaluate(tiny_checkpoint, "sort_cans", tmp_path / "x", trials=1, progress=False)
    with pytest.raises(ValueError, match="trained on 48x64"):
        ev.evaluate(tiny_checkpoint, "cube_in_box", tmp_path / "y", trials=1, scale="course", progress=False)
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        ev.evaluate(tmp_path / "missing", "cube_in_box", tmp_path / "z", trials=1, progress=False)


def test_expert_on_the_same_seeds(tmp_path):
    s = ev.evaluate(
        "expert",
        "cube_in_box",
        tmp_path / "expert",
        trials=2,
        batch=2,
        scale="smoke",
        progress=False,
        videos=False,
    )
    # the operator completes the first evaluation trial and half of the second (its mean over
    # 50 course trials is 97 %, not 100 %)
    assert s["policy"] == "expert" and s["completed"] == 1 and s["mean_success"] >= 0.75
    assert list(ev.load_trials(tmp_path / "expert")["seed"]) == ev.eval_seeds(2)
    sel = ev.evaluate(
        "expert",
        "cube_in_box",
        tmp_path / "sel",
        trials=2,
        batch=2,
        scale="smoke",
        progress=False,
        videos=False,
        seed_set="selection",
    )
    assert list(ev.load_trials(tmp_path / "sel")["seed"]) == ev.eval_seeds(2, "selection")
    assert sel["seed_set"] == "selection" and "selection" in sel["manifest"]["seeds"]
    with pytest.raises(ValueError, match="other settings"):  # the same folder with the other list
        ev.evaluate(
            "expert",
            "cube_in_box",
            tmp_path / "sel",
            trials=2,
            batch=2,
            scale="smoke",
            progress=False,
            videos=False,
        )


def test_ensembling_override(tiny_checkpoint):
    from uaf_mini.evaluation.runner import PolicyRunner

    r = PolicyRunner(tiny_checkpoint, temporal_ensemble_coeff="off", n_action_steps=3)
    assert r.execution["temporal_ensemble_coeff"] is None and r.execution["n_action_steps"] == 3
    r.set_execution(0.01)
    assert r.execution == {"temporal_ensemble_coeff": 0.01, "n_action_steps": 1, "chunk_size": 5}
    obs = {layout.image_key(c): np.zeros((48, 64, 3), np.uint8) for c in layout.CAMERAS}
    obs[layout.STATE_KEY] = np.zeros(layout.STATE_DIM, np.float32)
    assert r.act(obs).shape == (layout.ACTION_DIM,)
    r.reset()  # the batch size is fixed between resets (the ensembler keeps one row per robot)
    assert r.act_batch([obs, obs]).shape == (2, layout.ACTION_DIM)


def test_sampled_latent_changes_the_chunk_and_repeats_with_the_seeds(tiny_checkpoint):
    from uaf_mini.evaluation.runner import PolicyRunner

    obs = {layout.image_key(c): np.zeros((48, 64, 3), np.uint8) for c in layout.CAMERAS}
    obs[layout.STATE_KEY] = np.zeros(layout.STATE_DIM, np.float32)

    def chunk(runner, seeds):
        runner.reset(seeds)
        return runner.act_batch([obs] * len(seeds))

    zero = PolicyRunner(tiny_checkpoint, temporal_ensemble_coeff="off", n_action_steps=1)
    sample = PolicyRunner(tiny_checkpoint, temporal_ensemble_coeff="off", n_action_steps=1, latent="sample")
    assert "latent" not in zero.execution and sample.execution["latent"] == "sample"
    proj = sample.policy.model.encoder_latent_input_proj
    assert proj._forward_hooks  # a hook on lerobot's own module, not a copy of the model
    a, b = chunk(zero, [1, 2]), chunk(zero, [1, 2])
    np.testing.assert_array_equal(a, b)  # z = 0: no randomness at test time
    s1, s2 = chunk(sample, [1, 2]), chunk(sample, [1, 2])
    np.testing.assert_array_equal(s1, s2)  # the same trial seeds draw the same latents
    assert not np.allclose(s1, a)  # a drawn latent moves the action away from z = 0's
    assert not np.allclose(s1[0], s1[1])  # each trial of a group draws its own latent
    assert not np.allclose(chunk(sample, [3, 4]), s1)  # other trials, other draws
    with pytest.raises(ValueError, match="latent 'often'"):
        PolicyRunner(tiny_checkpoint, latent="often")
    with pytest.raises(ValueError, match="applies to a vision policy's ACT checkpoint"):
        ev.evaluate("expert", "cube_in_box", "unused", trials=1, batch=1, latent="sample", progress=False)


def test_blanked_cameras_change_the_action_for_the_runners_life(tiny_checkpoint):
    from uaf_mini.evaluation.runner import PolicyRunner

    rng = np.random.default_rng(0)
    obs = {layout.image_key(c): rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for c in layout.CAMERAS}
    obs[layout.STATE_KEY] = np.zeros(layout.STATE_DIM, np.float32)
    seeing = PolicyRunner(tiny_checkpoint, temporal_ensemble_coeff="off", n_action_steps=1)
    blind = PolicyRunner(
        tiny_checkpoint, temporal_ensemble_coeff="off", n_action_steps=1, blank_cameras=["cam_left_active"]
    )
    assert blind.execution["blank_cameras"] == ["cam_left_active"] and "blank_cameras" not in seeing.execution
    first = blind.act(obs)
    assert not np.allclose(first, seeing.act(obs))  # the blanked camera's tokens carried something
    blind.reset()
    np.testing.assert_array_equal(blind.act(obs), first)  # still blanked after a reset: deterministic
    with pytest.raises(ValueError, match="not cam_left_high"):
        PolicyRunner(tiny_checkpoint, blank_cameras=["cam_left_high"])  # A sees no static camera


def test_cli_eval_bad_blank_camera_gives_one_line(tmp_path):
    p = subprocess.run(
        [sys.executable, "-m", "uaf_mini.cli", "eval", "--checkpoint", "expert", "--task", "cube_in_box"]
        + ["--out", str(tmp_path / "e"), "--blank-cameras", "cam_nose"],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2 and "cam_nose: give camera names of cam_left_high" in p.stderr
    assert not (tmp_path / "e").exists()
    with pytest.raises(ValueError, match="--blank-cameras applies to a vision policy"):
        ev.evaluate(
            "expert", "cube_in_box", tmp_path / "x", trials=1, batch=1, blank_cameras=["cam_left_high"]
        )


def test_a_vision_policys_trajectories_hold_its_attention_per_action(first_eval):
    out, s = first_eval
    files = sorted((out / "trajectories").glob("seed_*.npz"))
    assert files
    for f in files:
        z = np.load(f)
        groups = list(z["attention_groups"])
        assert groups == ["latent", "state", "cam_left_active", "cam_right_active"]
        a = z["attention"]
        assert a.shape == (len(z["t"]) - 1, len(groups))  # one row per action the trial executed
        np.testing.assert_allclose(a.sum(axis=1), 1.0, atol=1e-4)  # a query's shares sum to 1
        assert np.all(a >= 0) and np.all(a[:, 2:].sum(axis=1) > 0)  # the cameras get some of it


def test_a_policy_is_evaluated_at_the_control_rate_it_was_trained_at():
    from uaf_mini.scale import get_scale

    sc = get_scale("smoke")
    faster = ev.EvalTarget("privileged", Path("ck"), {"fps": 2 * sc.fps}, {}, {})
    assert ev._env_settings(faster, "cube_in_box", sc, None)["fps"] == 2 * sc.fps
    unknown = ev.EvalTarget("expert", None, {}, {}, {})  # the operator, or a checkpoint without a rate
    assert ev._env_settings(unknown, "cube_in_box", sc, None)["fps"] == sc.fps


def test_cli_eval_bad_checkpoint_gives_one_line(tmp_path):
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "uaf_mini.cli",
            "eval",
            "--checkpoint",
            str(tmp_path / "nope"),
            "--task",
            "cube_in_box",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
    assert "uaf eval: error: no checkpoint" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr


def test_open_loop_errors_per_body_part(tiny_checkpoint):
    from uaf_mini.evaluation.diagnostics import open_loop_errors

    ds = tiny_checkpoint.parent.parent / "ds"
    r = open_loop_errors(tiny_checkpoint, ds, max_frames=40, batch_size=16)
    assert r["frames"] == 40
    assert set(r["per_part_rad"]) == set(layout.PARTS)
    assert all(np.isfinite(v) and v > 0 for v in r["per_part_rad"].values())
    assert r["per_joint_rad"].shape == (layout.ACTION_DIM,)
    # The same frames give the same figures.
    again = open_loop_errors(tiny_checkpoint, ds, max_frames=40, batch_size=16)
    assert again["per_part_rad"] == r["per_part_rad"]


def test_privileged_diagnostic_trains_and_evaluates(tiny_checkpoint, tmp_path):
    """Rung 2 of the ladder: no cameras, the cube's pose from the simulator; a plain lerobot checkpoint."""
    from lerobot.policies.act import ACTPolicy

    from uaf_mini.learn.privileged import ENV_STATE_KEY, is_privileged, train_privileged

    ds = tiny_checkpoint.parent.parent / "ds"
    s = train_privileged(ds, tmp_path / "priv", steps=20, progress=False)
    final = tmp_path / "priv" / "final"
    assert s["steps"] == 20 and is_privileged(final)
    m = s["manifest"]  # a committed privileged run carries its manifest like every other result
    assert m["command"].startswith("uaf train --policy privileged") and m["seeds"] == 0
    assert m["sim_fingerprint"] and m["wall_time_s"] >= 0
    policy = ACTPolicy.from_pretrained(final)
    assert not policy.config.image_features and ENV_STATE_KEY in policy.config.input_features
    # The files hashed with the weights name no path, so the same training gives the same hash in any
    # clone; the evaluation still finds the dataset (for its held-out check) through run.json.
    assert all(str(ds.resolve()) not in f.read_text() for f in final.glob("*.json"))
    target = ev.describe_target(final)
    assert Path(target.run_info["dataset"]).resolve() == ds.resolve() and ev._dataset_seeds(target)
    out = ev.evaluate(
        final,
        "cube_in_box",
        tmp_path / "eval",
        trials=2,
        batch=2,
        scale="smoke",
        progress=False,
        videos=False,
    )
    assert out["policy"] == "privileged" and out["trials"] == 2
    assert (tmp_path / "priv" / "run.json").is_file() and (tmp_path / "priv" / "log.csv").is_file()
    # The dataset holds the environment state, so the rung is given the cube's current pose.
    run = json.loads((tmp_path / "priv" / "run.json").read_text())
    assert run["env_state_source"] == "recorded"
    assert run["env_state"] == list(layout.ENV_STATE_NAMES["cube_in_box"])
    # Its chunks can be executed otherwise at evaluation, as every policy's.
    other = ev.evaluate(
        final,
        "cube_in_box",
        tmp_path / "eval1",
        trials=2,
        batch=2,
        scale="smoke",
        progress=False,
        videos=False,
        n_action_steps=1,
        temporal_ensemble_coeff="off",
    )
    assert other["execution"]["n_action_steps"] == 1 and out["execution"]["n_action_steps"] != 1


def test_privileged_agents_read_the_current_pose_at_every_step(tiny_checkpoint, tmp_path):
    """A checkpoint of a dataset with the environment state sees the cube move; an older one does not."""
    from uaf_mini import make_env
    from uaf_mini.learn.privileged import MARKER_FILE, PrivilegedAgents, train_privileged

    ds = tiny_checkpoint.parent.parent / "ds"
    train_privileged(ds, tmp_path / "priv", steps=2, progress=False, verbose=False)
    final = tmp_path / "priv" / "final"
    env = make_env("cube_in_box", scale="smoke", render_cameras=False)
    obs, _ = env.reset(seed=5)
    agents = PrivilegedAgents(final, [env])
    agents.reset()
    before = agents._env_state().clone()
    adr = env.model.jnt_qposadr[env.model.body("cube").jntadr[0]]
    env.data.qpos[adr] += 0.02
    import mujoco

    mujoco.mj_forward(env.model, env.data)
    after = agents._env_state()
    assert abs(float(after[0, 0] - before[0, 0]) - 0.02) < 1e-5
    assert agents.act_batch([obs]).shape == (1, layout.ACTION_DIM)
    # A checkpoint trained on other environment-state entries is refused in one line.
    marker = json.loads((final / MARKER_FILE).read_text())
    assert marker["fps"] == json.loads((ds / "meta" / "info.json").read_text())["fps"]  # uaf eval runs at it
    (final / MARKER_FILE).write_text(json.dumps(dict(marker, env_state=["cube_x"])))
    with pytest.raises(ValueError, match="was trained on the environment state"):
        PrivilegedAgents(final, [env])
    # A checkpoint written before the environment state was recorded keeps the start pose.
    marker.pop("env_state_source")
    (final / MARKER_FILE).write_text(json.dumps(marker))
    old = PrivilegedAgents(final, [env])
    assert old.source == "start_pose"
    env.close()


def test_relative_actions_are_offsets_from_the_state_where_each_chunk_starts(tiny_checkpoint, tmp_path):
    """A privileged run with --action-frame relative learns offsets from the measured joint positions;
    its agent adds back the state at which each chunk was predicted, the same for the whole chunk."""
    import torch

    from uaf_mini import make_env
    from uaf_mini.config import ActPreset
    from uaf_mini.learn.privileged import MARKER_FILE, PrivilegedAgents, train_privileged
    from uaf_mini.learn.train import train_policy

    ds = tiny_checkpoint.parent.parent / "ds"
    s = train_privileged(
        ds, tmp_path / "rel", steps=6, progress=False, verbose=False, overrides={"action_frame": "relative"}
    )
    final = tmp_path / "rel" / "final"
    assert json.loads((final / MARKER_FILE).read_text())["action_frame"] == "relative"
    assert s["steps"] == 6
    env = make_env("cube_in_box", scale="smoke", render_cameras=False)
    obs, _ = env.reset(seed=5)
    moved = dict(obs)
    moved[layout.STATE_KEY] = np.array(obs[layout.STATE_KEY]).copy()
    moved[layout.STATE_KEY][layout.STATE_NAMES.index("left_arm_qpos_0")] += 0.5
    agents = PrivilegedAgents(final, [env])
    n = agents.policy.config.n_action_steps
    assert n >= 2
    agents.reset()
    first = agents.act_batch([obs])
    # the first action is the chunk's first offset plus the state it was predicted from
    own = torch.from_numpy(np.array(obs[layout.STATE_KEY])[None]).index_select(-1, agents.index)
    batch = {layout.STATE_KEY: own, "observation.environment_state": agents._env_state()}
    chunk = agents.post(agents.policy.predict_action_chunk(agents.pre(batch)))
    np.testing.assert_allclose(first[0], (chunk[0, 0] + own[0, agents.reference]).numpy(), atol=1e-5)
    # within the chunk a changed state changes nothing: the reference is the chunk's start
    second_moved = agents.act_batch([moved])
    agents.reset()
    agents.act_batch([obs])
    second = agents.act_batch([obs])
    np.testing.assert_allclose(second_moved, second, atol=1e-6)
    # the next chunk starts from the state measured then
    for _ in range(n - 2):
        agents.act_batch([obs])
    j = list(layout.ACTION_NAMES).index("left_arm_target_0")
    a, b = agents.act_batch([moved]), None
    agents.reset()
    for _ in range(n):
        agents.act_batch([obs])
    b = agents.act_batch([obs])
    assert a[0, j] - b[0, j] == pytest.approx(0.5, abs=0.05)
    # ensembling averages chunks of different references: refused at evaluation and in a preset
    with pytest.raises(ValueError, match="--ensemble off"):
        PrivilegedAgents(final, [env], temporal_ensemble_coeff=0.01)
    env.close()
    from uaf_mini.config import PRIVILEGED

    with pytest.raises(ValueError, match="action_frame 'relative' needs temporal_ensemble_coeff off"):
        ActPreset(**{**PRIVILEGED.to_dict(), "action_frame": "relative", "temporal_ensemble_coeff": 0.01})
    with pytest.raises(ValueError, match="privileged rung only"):
        train_policy("A", ds, tmp_path / "A", scale="smoke", steps=1, overrides={"action_frame": "relative"})
    out = ev.evaluate(
        final, "cube_in_box", tmp_path / "eval", trials=1, scale="smoke", progress=False, videos=False
    )
    assert out["trials"] == 1


def test_a_policy_is_evaluated_with_the_pressure_noise_its_data_was_recorded_with(tmp_path):
    from uaf_mini.learn import train

    ds = record_dataset(
        "sort_cans",
        tmp_path / "ds",
        episodes=1,
        scale="smoke",
        progress=False,
        env_options={"pressure_noise": 4.0},
    )
    res = train.train_policy(
        "A-P",
        ds,
        tmp_path / "A-P",
        scale="smoke",
        steps=2,
        overrides=dict(batch_size=2, log_every=1, val_every=2, val_batches=0, checkpoint_every=2),
        threads=1,
        progress=False,
        verbose=False,
    )
    target = ev.describe_target(res.final_dir)
    assert target.sensor_info["pressure_noise"] == 4.0
    sc = uaf_mini.get_scale("smoke")
    assert ev._env_settings(target, "sort_cans", sc, None)["pressure_noise"] == 4.0
    out = ev.evaluate(res.final_dir, "sort_cans", tmp_path / "eval", trials=1, progress=False, videos=False)
    assert json.loads((tmp_path / "eval" / "eval.json").read_text())["env"]["pressure_noise"] == 4.0
    assert out["trials"] == 1


def test_the_environment_state_is_recorded_and_masked_away(tiny_checkpoint):
    import pyarrow.parquet as pq

    from uaf_mini.ablation.masking import masked_features, masked_stats
    from uaf_mini.dataset.metadata import load_episode_metadata

    ds = tiny_checkpoint.parent.parent / "ds"
    info = json.loads((ds / "meta" / "info.json").read_text())
    assert info["features"][layout.ENV_STATE_KEY]["names"] == list(layout.ENV_STATE_NAMES["cube_in_box"])
    import pandas as pd

    t = pd.concat([pq.read_table(f).to_pandas() for f in sorted((ds / "data").rglob("*.parquet"))])
    for m in load_episode_metadata(ds):  # each episode starts where its metadata puts the cube
        first = t[t.episode_index == m["episode_index"]].iloc[0][layout.ENV_STATE_KEY]
        np.testing.assert_allclose(first[:2], m["object_positions"][0][:2], atol=1e-4)
    for policy in ("A", "WA-P", "S_LWA-PV_AT_A"):  # no configuration of the paper sees it
        assert layout.ENV_STATE_KEY not in masked_features(policy, info["features"])
    stats = json.loads((ds / "meta" / "stats.json").read_text())
    assert layout.ENV_STATE_KEY in stats and layout.ENV_STATE_KEY not in masked_stats("A", stats)


def test_train_takes_the_first_episodes_of_a_dataset(tiny_checkpoint, tmp_path):
    from uaf_mini.learn import train
    from uaf_mini.learn.privileged import train_privileged

    ds = tiny_checkpoint.parent.parent / "ds"
    kw = dict(scale="smoke", seed=0, steps=2, threads=1, progress=False, verbose=False)
    kw["overrides"] = dict(batch_size=4, log_every=1, val_every=2, val_batches=1, checkpoint_every=2)
    res = train.train_policy("A", ds, tmp_path / "one", episodes=1, **kw)
    run = json.loads((tmp_path / "one" / "run.json").read_text())
    assert run["n_episodes"] == 1 and run["dataset_episodes"] == 2 and run["episodes"] == 1
    assert run["split"] == {"train": [0], "val": []} and res.summary["n_episodes"] == 1
    with pytest.raises(ValueError, match="holds 2 episodes; give a number from 1 to 2"):
        train.train_policy("A", ds, tmp_path / "three", episodes=3, **kw)
    with pytest.raises(ValueError):  # a resume with another episode count is another run
        train.train_policy("A", ds, tmp_path / "one", episodes=2, resume=True, **kw)
    s = train_privileged(ds, tmp_path / "p1", steps=2, episodes=1, progress=False, verbose=False)
    assert s["n_episodes"] == 1 and list(s["split"]["train"]) == [0] and not s["split"]["val"]


# ------------------------------------------------------------------ one evaluation per folder
def _copy_checkpoint(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_a_second_writer_of_the_folder_fails_at_once(tiny_checkpoint, tmp_path, capsys):
    from uaf_mini.cli import main
    from uaf_mini.utils.files import BusyError, exclusive_lock

    out = tmp_path / "busy"
    out.mkdir()
    with exclusive_lock(out / ev.LOCK_FILE, "held by pid {pid}"):
        with pytest.raises(BusyError, match=r"another uaf eval \(pid \d+\) is writing"):
            _eval(tiny_checkpoint, out, videos=False)
        argv = ["eval", "--checkpoint", str(tiny_checkpoint), "--task", "cube_in_box", "--out", str(out)]
        assert main([*argv, "--trials", "2", "--no-progress"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "another uaf eval" in err, err
    assert list(out.iterdir()) == []  # nothing was written by the refused runs


def test_duplicate_trial_lines_are_counted_once(tiny_checkpoint, first_eval, tmp_path):
    """Two writers that appended the same trials: the rerun de-duplicates, the summary is the truth."""
    import shutil

    out, s = first_eval
    dup = tmp_path / "dup"
    shutil.copytree(out, dup)
    lines = (dup / ev.TRIALS_FILE).read_text()
    (dup / ev.TRIALS_FILE).write_text(lines + lines)  # 4 lines for 2 trials
    assert any("appears twice" in p for p in ev.check_evaluation(dup))
    (dup / ev.SUMMARY_FILE).unlink()
    again = _eval(tiny_checkpoint, dup)
    assert again["trials"] == 2 and again["mean_success"] == s["mean_success"]
    assert (dup / ev.TRIALS_FILE).read_text() == lines
    assert ev.check_evaluation(dup) == []
    assert list(ev.load_trials(dup)["trial"]) == [0, 1]


def test_trials_of_two_evaluations_in_one_folder_are_refused(tiny_checkpoint, first_eval, tmp_path):
    import json
    import shutil

    out, _ = first_eval
    mixed = tmp_path / "mixed"
    shutil.copytree(out, mixed)
    rec = json.loads((mixed / ev.TRIALS_FILE).read_text().splitlines()[0])
    rec["success"] = 1.0 - rec["success"]  # the same trial index with another result
    with open(mixed / ev.TRIALS_FILE, "a") as fh:
        fh.write(json.dumps(rec) + "\n")
    assert any("different results" in p for p in ev.check_evaluation(mixed))
    before = (mixed / ev.TRIALS_FILE).read_text()
    with pytest.raises(ValueError, match="mixes evaluations"):
        _eval(tiny_checkpoint, mixed)
    assert (mixed / ev.TRIALS_FILE).read_text() == before  # nothing saved is lost or rewritten


def test_changed_weights_at_the_same_path_are_refused(tiny_checkpoint, tmp_path):
    """An interrupted evaluation does not continue on other weights (e.g. after train --resume)."""
    from safetensors.torch import load_file, save_file

    from uaf_mini.utils.files import read_json

    ck = _copy_checkpoint(tiny_checkpoint, tmp_path / "ck")
    out = tmp_path / "ev"
    _eval(ck, out, trials=2, batch=1, videos=False)
    lines = (out / ev.TRIALS_FILE).read_text().splitlines()
    (out / ev.TRIALS_FILE).write_text(lines[0] + "\n")  # interrupted after the first trial
    weights = load_file(ck / "model.safetensors")
    name = next(k for k, v in weights.items() if v.is_floating_point())
    weights[name] = weights[name] + 1e-3  # new weights at the same path
    save_file(weights, ck / "model.safetensors")
    with pytest.raises(ValueError, match=r"checkpoint's files have changed .*model\.safetensors"):
        _eval(ck, out, trials=2, batch=1, videos=False)
    assert (out / ev.TRIALS_FILE).read_text() == lines[0] + "\n"
    assert ev.EVAL_FILE in {p.name for p in out.iterdir()}
    identity = read_json(out / ev.EVAL_FILE)
    assert set(identity["weights"]) >= {"model.safetensors", "config.json"}


def test_check_evaluation_finds_what_is_wrong(first_eval, tmp_path):
    import json
    import shutil

    out, _ = first_eval
    assert ev.check_evaluation(out) == []
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    s = json.loads((bad / ev.SUMMARY_FILE).read_text())
    s["mean_success"] = min(1.0, s["mean_success"] + 0.25)
    (bad / ev.SUMMARY_FILE).write_text(json.dumps(s))
    assert any("mean_success" in p for p in ev.check_evaluation(bad))
    lines = (bad / ev.TRIALS_FILE).read_text().splitlines()
    (bad / ev.TRIALS_FILE).write_text(lines[1] + "\n")
    assert any("1 of 2 trials are missing" in p for p in ev.check_evaluation(bad))
    rec = json.loads(lines[0])
    rec["seed"] += 1
    (bad / ev.TRIALS_FILE).write_text(json.dumps(rec) + "\n" + lines[1] + "\n")
    assert any("ran seed" in p for p in ev.check_evaluation(bad))
    (bad / rec["trajectory"]).unlink()
    assert any("trajectory" in p and "missing" in p for p in ev.check_evaluation(bad))
    (bad / ev.EVAL_FILE).write_text("{")
    problems = ev.check_evaluation(bad)
    assert len(problems) == 1 and "eval.json is not valid JSON" in problems[0]


def test_uaf_check_reads_evaluation_folders(first_eval, tmp_path, capsys):
    import json
    import shutil

    from uaf_mini.cli import main

    out, _ = first_eval
    assert main(["check", str(out)]) == 0
    assert "complete and consistent" in capsys.readouterr().out
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    s = json.loads((bad / ev.SUMMARY_FILE).read_text())
    s["completed"] += 1
    (bad / ev.SUMMARY_FILE).write_text(json.dumps(s))
    assert main(["check", str(bad)]) == 1
    assert "summary.json gives completed" in capsys.readouterr().err


def test_committed_evaluations_are_complete_and_consistent():
    """Every evaluation folder committed under data/ passes the same check as uaf check."""
    from pathlib import Path

    data = Path(__file__).resolve().parent.parent / "data"
    folders = sorted(p.parent for p in data.rglob(ev.EVAL_FILE))
    assert folders, "no committed evaluation folders found"
    bad = {str(f.relative_to(data)): ev.check_evaluation(f) for f in folders}
    assert not {k: v for k, v in bad.items() if v}


# ------------------------------------------------------------------ load errors and messages
def test_damaged_checkpoint_files_give_one_line_naming_the_file(tiny_checkpoint, tmp_path, capsys):
    from uaf_mini.cli import main

    ck = _copy_checkpoint(tiny_checkpoint, tmp_path / "ck")
    data = (ck / "model.safetensors").read_bytes()
    (ck / "model.safetensors").write_bytes(data[: len(data) // 2])
    argv = ["eval", "--checkpoint", str(ck), "--task", "cube_in_box", "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "model.safetensors" in err and "Traceback" not in err, err
    (ck / "model.safetensors").write_bytes(data)
    (ck / "config.json").write_text('{"type": "act",')
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "config.json is not valid JSON" in err, err
    assert not (tmp_path / "o").exists()  # refused before anything was written


def test_out_of_range_action_steps_are_refused(tiny_checkpoint):
    from uaf_mini.evaluation.runner import PolicyRunner

    for k in (0, -1, 6):  # the tiny checkpoint's chunk size is 5
        with pytest.raises(ValueError, match="between 1 and 5"):
            PolicyRunner(tiny_checkpoint, temporal_ensemble_coeff="off", n_action_steps=k)
    with pytest.raises(ValueError, match="at least 1"):
        ev.evaluate(tiny_checkpoint, "cube_in_box", "unused", trials=1, n_action_steps=0, progress=False)
    with pytest.raises(ValueError, match="--ensemble takes a coefficient"):
        PolicyRunner(tiny_checkpoint, temporal_ensemble_coeff="often")


def test_scale_mismatch_names_the_scale_that_fits(tiny_checkpoint, tmp_path):
    with pytest.raises(ValueError, match=r"pass --scale smoke$"):
        ev.evaluate(tiny_checkpoint, "cube_in_box", tmp_path / "y", trials=1, scale="course", progress=False)


# ------------------------------------------------------------------ colour-correct sorting
def test_sorting_is_recorded_and_can_be_added_to_an_older_folder(tmp_path):
    """sort_cans trials carry where each lifted can came down; add_sorting re-derives the same records."""
    import json

    out = tmp_path / "cans"
    s = ev.evaluate(
        "expert", "sort_cans", out, trials=2, batch=2, scale="smoke", progress=False, videos=False
    )
    trials = ev.load_trials(out)
    for t in trials.itertuples():
        so = t.sorting
        assert so["cans"] == len(t.subtasks) == len(t.colours) == 2
        assert so["in_correct_box"] == sum(o["in_box"] >= 1.0 for o in t.subtasks)
        assert sum(so["lifted"].values()) >= so["in_correct_box"]  # a can in its box was lifted there
    summ = s["sorting"]
    assert summ["cans"] == 4 and summ["in_correct_box"] == sum(
        t.sorting["in_correct_box"] for t in trials.itertuples()
    )
    assert summ["lifted_cans"] == sum(summ["lifted"].values())
    assert ev.check_evaluation(out) == []
    # The same folder as an earlier uaf eval wrote it, without the sorting records.
    lines = (out / ev.TRIALS_FILE).read_text()
    stripped = [json.loads(line) for line in lines.splitlines()]
    for r in stripped:
        del r["sorting"], r["colours"]
    (out / ev.TRIALS_FILE).write_text("".join(json.dumps(r) + "\n" for r in stripped))
    summary = json.loads((out / ev.SUMMARY_FILE).read_text())
    del summary["sorting"]
    (out / ev.SUMMARY_FILE).write_text(json.dumps(summary))
    added = ev.add_sorting(out, command="test")
    assert added == summ
    assert (out / ev.TRIALS_FILE).read_text() == lines
    assert json.loads((out / ev.SUMMARY_FILE).read_text())["manifest"]["sorting_added"]["trials"] == 2
    assert ev.check_evaluation(out) == []


def test_sorting_summary_counts_cans_and_resamples_whole_trials():
    from uaf_mini.evaluation.diagnostics import DROP_PLACES

    def trial(correct, wrong, between, cans=4):
        lifted = dict.fromkeys(DROP_PLACES, 0) | {"correct box": correct, "wrong box": wrong}
        lifted["between the boxes"] = between
        return {"sorting": {"cans": cans, "in_correct_box": correct, "lifted": lifted}}

    # A colour-blind policy: every can it lifts goes into the wrong box.
    blind = ev.sorting_summary([trial(0, 4, 0)] * 10)
    assert blind["in_correct_box_fraction"] == 0.0 and blind["lifted_fraction"]["wrong box"] == 1.0
    assert blind["in_correct_box_ci95"] == [0.0, 0.0]
    mixed = [trial(4, 0, 0)] * 5 + [trial(0, 2, 2)] * 5
    s = ev.sorting_summary(mixed)
    assert s["in_correct_box"] == 20 and s["cans"] == 40 and s["trials_all_in_correct_box"] == 5
    assert s["lifted_fraction"]["correct box"] == pytest.approx(20 / 40)
    lo, hi = s["lifted_fraction_ci95"]["correct box"]
    assert lo < 0.5 < hi
    # Whole trials are resampled: the interval is wider than one that treats the 40 cans as independent.
    p, n = 0.5, 40
    assert hi - lo > 2 * 1.96 * (p * (1 - p) / n) ** 0.5


def test_a_replayed_trial_is_the_evaluated_one_with_close_up_frames(tiny_checkpoint, first_eval, tmp_path):
    """``evaluation.replay`` runs a trial's group again with the evaluation's checkpoint and settings:
    its paths are the stored ones, it keeps a close-up frame every ``frame_every`` ticks, and it
    refuses a checkpoint whose files differ from those evaluated."""
    import shutil

    from uaf_mini.evaluation import replay as rp

    out, summary = first_eval
    (r,) = rp.replay(out, [1], checkpoint=tiny_checkpoint, frame_every=3)
    trial = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()][1]
    assert r.trial == 1 and r.seed == trial["seed"] and r.deviation_m == 0.0
    assert r.success == pytest.approx(trial["success"])
    assert len(r.frames) == -(-trial["steps"] // 3) and r.frame_dt == pytest.approx(0.3)
    assert r.frames[0].shape == (rp.VIEW_SIZE[0], 2 * rp.VIEW_SIZE[1], 3) and r.frames[0].std() > 5
    sheet = rp.contact_sheet(r.frames[:5], r.frame_dt, columns=2)
    assert sheet.shape == (3 * rp.VIEW_SIZE[0], 4 * rp.VIEW_SIZE[1], 3)
    with pytest.raises(ValueError, match="trials \\[7\\] are not in the evaluation"):
        rp.replay(out, [7], checkpoint=tiny_checkpoint)
    other = tmp_path / "other"
    shutil.copytree(tiny_checkpoint, other)
    cfg = other / "config.json"
    cfg.write_text(cfg.read_text() + "\n")
    with pytest.raises(ValueError, match="not those the evaluation ran"):
        rp.replay(out, [0], checkpoint=other)
