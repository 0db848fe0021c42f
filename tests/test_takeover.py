"""DAgger's expert: the re-planning operator, takeover takes, their recording and their cells."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from uaf_mini import layout, make_env
from uaf_mini.rollout import rollout
from uaf_mini.teleop.dart import ActionNoise, NoisyAgent
from uaf_mini.teleop.operator import OperatorAgent
from uaf_mini.teleop.takeover import ReplanningOperator, TakeoverAgent, cube_phase

SIZE = (24, 32)


class Hold:
    """A policy that holds the home pose (the states of a policy that never moves)."""

    def __init__(self, env):
        self.env = env

    def reset(self, seed=None):
        pass

    def act(self, observation=None):
        return self.env.home_action.astype(np.float32)


class Operator:
    """The operator itself as the policy, with DART noise when given (states near the plan's)."""

    def __init__(self, env, noise=0.0):
        agent = OperatorAgent(env, cameras=())
        self.agent = NoisyAgent(agent, ActionNoise(noise)) if noise else agent

    def reset(self, seed=None):
        self.agent.reset(seed)

    def act(self, observation=None):
        return self.agent.act(observation)


@pytest.fixture(scope="module")
def env():
    e = make_env("cube_in_box", scale="course", render_cameras=False)
    yield e
    e.close()


def _take(env, policy, seed, window):
    agent = TakeoverAgent(env, policy, window_s=window)
    agent.cameras = ()  # nothing looks at the images here
    return agent, rollout(env, agent, seed)


def test_the_operator_finishes_takes_a_still_policy_began(env):
    for seed in range(3):
        agent, out = _take(env, Hold(env), 100 + seed, (1.0, 3.0))
        assert agent.phase_at_switch == "on_table"
        assert out.success == 1.0, (seed, out.info["subtasks"])


def test_the_operator_takes_over_in_every_phase(env):
    """Switches during the operator's own take come while the cube is on the table, held, or placed,
    and the re-planned rest finishes nearly all of them (the operator alone fails some 4 % of takes,
    two of these among them, before any switch)."""
    seen = {}
    for seed in range(200, 224):
        agent, out = _take(env, Operator(env), seed, (1.0, 12.0))
        if agent.phase_at_switch is not None:
            seen.setdefault(agent.phase_at_switch, []).append(out.success)
    assert set(seen) == {"on_table", "held", "placed"}, seen
    finished = [s == 1.0 for v in seen.values() for s in v]
    assert np.mean(finished) >= 0.85, seen


def test_the_operator_recovers_from_a_noisy_policy(env):
    results = [_take(env, Operator(env, noise=0.15), 300 + s, (2.0, 10.0))[1].success for s in range(6)]
    assert np.mean([r == 1.0 for r in results]) >= 0.5, results


def test_the_switch_is_drawn_from_the_take_seed(env):
    a = TakeoverAgent(env, Hold(env), window_s=(1.0, 12.0))
    switches = []
    for seed in (5, 5, 6, 7, 8):
        a.reset(seed)
        switches.append(a.switch)
    assert switches[0] == switches[1]
    assert len(set(switches)) > 2
    assert all(env.fps <= s <= 12 * env.fps for s in switches)
    with pytest.raises(ValueError, match="switch window"):
        TakeoverAgent(env, Hold(env), window_s=(3.0, 1.0))


def test_the_frames_before_the_switch_are_the_policy_s(env):
    agent = TakeoverAgent(env, Hold(env), window_s=(2.0, 2.0))
    agent.cameras = ()
    kept = []
    out = rollout(env, agent, 7, callback=lambda o, a, i: kept.append(agent.expert_acting))
    assert agent.switch == 2 * env.fps
    assert kept[: agent.switch] == [False] * agent.switch
    assert all(kept[agent.switch :])
    assert agent.expert_ticks == out.steps - agent.switch


def test_cube_phase_and_the_cans_refused():
    env = make_env("cube_in_box", scale="smoke", render_cameras=False)
    env.reset(seed=3)
    assert cube_phase(env) == "on_table"
    env.close()
    cans = make_env("sort_cans", scale="smoke", render_cameras=False, n_cans=2)
    cans.reset(seed=0)
    with pytest.raises(ValueError, match="cube only"):
        ReplanningOperator(cans, seed=0).take_over(cans.home_action)
    cans.close()


# --- the recording ---------------------------------------------------------------------------
def _frames(root):
    from lerobot.datasets import LeRobotDataset

    hf = LeRobotDataset("uaf_mini/cube_in_box_master", root=root, video_backend="pyav").hf_dataset
    hf = hf.with_format("numpy")
    return np.stack(hf[layout.ACTION_KEY]), np.asarray(hf["episode_index"])


def _hold_takeover(from_episode, policy="hold"):
    from uaf_mini.recording.takes import Takeover

    return Takeover(policy=Hold, from_episode=from_episode, identity={"policy": policy})


@pytest.fixture(scope="module")
def dagger_ds(tmp_path_factory):
    from uaf_mini.recording.record import record_dataset

    tmp = tmp_path_factory.mktemp("dagger")
    kw = dict(seed=2, image_size=SIZE, progress=False, scale="smoke")
    plain = record_dataset("cube_in_box", tmp / "plain", episodes=2, **kw)
    dagger = record_dataset("cube_in_box", tmp / "dagger", episodes=3, takeover=_hold_takeover(2), **kw)
    return plain, dagger


def test_a_dagger_recording_keeps_the_ordinary_takes_and_the_operator_s_part(dagger_ds):
    from uaf_mini.dataset.metadata import load_episode_metadata

    plain, dagger = dagger_ds
    pa, pe = _frames(plain)
    da, de = _frames(dagger)
    np.testing.assert_array_equal(da[de < 2], pa)  # the takes before the takeovers are the master's
    meta = load_episode_metadata(dagger)
    assert [("takeover" in m) for m in meta] == [False, False, True]
    took = meta[2]["takeover"]
    assert took["phase"] == "on_table" and took["tick"] >= 1
    assert meta[2]["steps"] == int((de == 2).sum()) == took["trial_steps"] - took["tick"]
    assert meta[2]["expert_success"] == 1.0
    info = json.loads((dagger / "meta" / "uaf_recording.json").read_text())
    assert info["takeover"] == {"from_episode": 2, "policy": "hold"}


def test_a_dagger_resume_with_another_policy_is_refused(dagger_ds, tmp_path):
    import shutil

    from uaf_mini.recording.record import record_dataset

    root = tmp_path / "copy"
    shutil.copytree(dagger_ds[1], root)
    kw = dict(seed=2, image_size=SIZE, progress=False, scale="smoke", resume=True)
    with pytest.raises(ValueError, match="cannot resume.*takeover"):
        record_dataset("cube_in_box", root, episodes=4, takeover=_hold_takeover(2, policy="other"), **kw)
    with pytest.raises(ValueError, match="cannot resume.*takeover"):
        record_dataset("cube_in_box", root, episodes=4, **kw)  # nor as an ordinary recording


def test_takeover_recordings_refuse_what_they_cannot_do(tmp_path):
    from uaf_mini.recording.record import record_dataset

    kw = dict(seed=0, image_size=SIZE, progress=False, scale="smoke")
    with pytest.raises(ValueError, match="cube only, not sort_cans"):
        record_dataset("sort_cans", tmp_path / "a", episodes=2, takeover=_hold_takeover(1), **kw)
    with pytest.raises(ValueError, match="one worker"):
        record_dataset("cube_in_box", tmp_path / "b", episodes=2, workers=2, takeover=_hold_takeover(1), **kw)
    with pytest.raises(ValueError, match="no DART"):
        record_dataset(
            "cube_in_box", tmp_path / "c", episodes=2, dart_noise=0.01, takeover=_hold_takeover(1), **kw
        )
    with pytest.raises(ValueError, match=r"episode in \[0, 2\)"):
        record_dataset("cube_in_box", tmp_path / "d", episodes=2, takeover=_hold_takeover(2), **kw)
    assert not any((tmp_path / x).exists() for x in "abcd")


# --- the registry and the sweep ---------------------------------------------------------------
def test_the_dagger_cells_make_their_base_run_first(tmp_path):
    from uaf_mini.experiments import registry
    from uaf_mini.experiments.sweep import plan

    cells = registry.select(patterns=["dagger"])
    assert [c.seed for c in cells] == list(registry.DAGGER_SEEDS)
    steps, chain = plan(cells, tmp_path)
    keys = chain[f"cube_in_box/{cells[0].name}"]
    assert keys[:2] == ["record cube_in_box@60", "train cube_in_box/priv60_s0"]
    assert keys[2] == "record cube_in_box@120_dagger-priv60_s0"
    record = next(s for s in steps if s.key == keys[2])
    assert record.command[:2] == ("uaf", "dagger")
    assert (
        "--takeover-from" in record.command
        and str(tmp_path / "train/cube_in_box/priv60_s0/final") in record.command
    )
    assert len({s.key for s in steps}) == len(steps)  # the base and the DAgger recording once for both seeds
    cmds = cells[0].commands(tmp_path)
    assert [c[1] for c in cmds] == ["record", "train", "dagger", "train", "eval"]


def test_bad_dagger_cells_get_one_line_errors():
    from uaf_mini.experiments.registry import Cell, CellError, validate

    kw = dict(seed=0, master=120, steps=100)
    with pytest.raises(CellError, match="together"):
        Cell("x", "cube_in_box", "privileged", 5, takeover="priv60_s0", **kw)
    with pytest.raises(CellError, match="cube_in_box only"):
        Cell("x", "sort_cans", "A", 5, takeover="r", takeover_from=5, **kw)
    with pytest.raises(CellError, match="master above it"):
        Cell("x", "cube_in_box", "privileged", 5, takeover="r", takeover_from=120, **kw)
    base = Cell("b", "cube_in_box", "privileged", 5, master=50, steps=100)
    odd = Cell("x", "cube_in_box", "privileged", 5, takeover="b", takeover_from=60, **kw)
    with pytest.raises(CellError, match="'b' is not the run of a cell of cube_in_box whose master"):
        validate([base, odd])
    with pytest.raises(CellError, match="'nobody'"):
        validate([Cell("x", "cube_in_box", "privileged", 5, takeover="nobody", takeover_from=60, **kw)])


def test_a_dagger_recording_is_stale_when_its_policy_changed(tmp_path):
    from uaf_mini.experiments import registry
    from uaf_mini.experiments.sweep import plan
    from uaf_mini.utils.files import hash_files

    cell = registry.select(patterns=["dagger"])[0]
    final = tmp_path / "train" / "cube_in_box" / cell.takeover / "final"
    final.mkdir(parents=True)
    (final / "model.safetensors").write_bytes(b"one")
    ds = cell.dataset(tmp_path)
    (ds / "meta").mkdir(parents=True)
    info = {"takeover": {"from_episode": 60, "policy": "privileged", "weights": hash_files(final)}}
    (ds / "meta" / "uaf_recording.json").write_text(json.dumps(info))
    steps, _ = plan([cell], tmp_path)
    record = next(s for s in steps if s.key == f"record {ds.name}")
    assert record._inputs_changed(ds) is None
    (final / "model.safetensors").write_bytes(b"two")
    assert "other weights than priv60_s0" in record._inputs_changed(ds)


@pytest.mark.slow
def test_uaf_dagger_end_to_end(tmp_path):
    """A privileged checkpoint trained for a few steps begins the takes of ``uaf dagger``."""

    def uaf(*args):
        return subprocess.run(
            [sys.executable, "-m", "uaf_mini.cli", *args], capture_output=True, text=True, cwd=tmp_path
        )

    ds, run = tmp_path / "ds", tmp_path / "run"
    done = uaf("record", "--task", "cube_in_box", "--scale", "smoke", "--root", str(ds), "--episodes", "2")
    assert done.returncode == 0, done.stderr[-2000:]
    done = uaf("train", "--policy", "privileged", "--dataset", str(ds), "--scale", "smoke", "--steps", "20",
               "--out", str(run), "--no-progress")  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    args = ["dagger", "--task", "cube_in_box", "--checkpoint", str(run / "final"), "--scale", "smoke"]
    done = uaf(
        *args, "--root", str(tmp_path / "dag"), "--episodes", "3", "--takeover-from", "2", "--no-progress"
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "3 episodes, 1 of them takeovers" in done.stderr or "skipped" in done.stderr
    info = json.loads((tmp_path / "dag" / "meta" / "uaf_recording.json").read_text())
    assert info["takeover"]["policy"] == "privileged" and "model.safetensors" in info["takeover"]["weights"]
    bad = uaf(*args, "--root", str(tmp_path / "dag2"), "--episodes", "2", "--takeover-from", "2")
    assert bad.returncode != 0 and "episode in [0, 2)" in bad.stderr.strip().splitlines()[-1]
    missing = uaf("dagger", "--task", "cube_in_box", "--checkpoint", str(tmp_path / "none"), "--root",
                  str(tmp_path / "dag3"), "--episodes", "2", "--takeover-from", "1")  # fmt: skip
    assert missing.returncode != 0 and "no checkpoint" in missing.stderr.strip().splitlines()[-1]
