"""A DAgger round: a recording whose later takes a trained policy begins and the operator finishes.

``uaf dagger`` records a master dataset as ``uaf record`` does, with one difference: from episode
``--takeover-from`` on, each take is begun by the policy of ``--checkpoint`` and, at a switch time
drawn from the take's seed, finished by the re-planning operator
(:class:`uaf_mini.teleop.takeover.TakeoverAgent`); only the operator's part is recorded. The
episodes before are the ordinary takes of a recording with the same seed, so a DAgger dataset of
``N`` episodes from ``K`` on holds the ``K``-episode master and ``N - K`` demonstrations that start
in states of the policy's making. Training on it and evaluating the result against a policy trained
on ``N`` ordinary demonstrations separates covariate shift from capacity (the chapter *What limits
imitation*).

Everything else is the recorder's: crash safety per episode, ``--resume``, skipped takes (a take the
operator does not finish, or whose trial ends before the switch, is listed with its reason), and
``meta/uaf_recording.json``, which names the policy by a hash of its weights: a resume with other
weights is refused.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uaf_mini.recording.record import record_dataset
from uaf_mini.recording.takes import Takeover


class _OneEnv:
    """A batched agent (the privileged rung's) as the agent of one environment."""

    def __init__(self, agents) -> None:
        self.agents = agents

    def reset(self, seed=None) -> None:
        self.agents.reset([seed])

    def act(self, observation):
        return self.agents.act_batch([observation])[0]


def takeover(checkpoint: str | Path, task: str, from_episode: int, scale: str | None = None) -> Takeover:
    """The :class:`~uaf_mini.recording.takes.Takeover` of a checkpoint: its agent per environment,
    and its identity (the policy's name and a hash of its weights).

    Raises:
        FileNotFoundError: No checkpoint there.
        ValueError: A checkpoint of another task, image size or control rate than ``scale``'s.
    """
    from uaf_mini.evaluation.evaluate import check_target, describe_target
    from uaf_mini.scale import get_scale
    from uaf_mini.utils.files import hash_files

    target = describe_target(checkpoint)
    if target.checkpoint is None:
        raise ValueError("--checkpoint: give a trained policy's checkpoint; the operator needs no takeover")
    sc = get_scale(scale)
    check_target(target, task, sc.image_size, sc.fps)
    path = target.checkpoint

    def agent(env):
        if target.name == "privileged":
            from uaf_mini.learn.privileged import PrivilegedAgents

            return _OneEnv(PrivilegedAgents(path, [env]))
        from uaf_mini.evaluation.runner import PolicyRunner

        return PolicyRunner(path)

    identity = {"policy": target.name, "weights": hash_files(path)}
    return Takeover(policy=agent, from_episode=int(from_episode), identity=identity)


def add_cli(subparsers) -> None:
    """Register ``uaf dagger``."""
    from uaf_mini.utils.arguments import non_negative_int, positive_int

    p = subparsers.add_parser(
        "dagger",
        help="record a DAgger round: takes a policy begins and the re-planning operator finishes",
        description=__doc__.splitlines()[0],
    )
    p.add_argument("--task", required=True, choices=["cube_in_box"])
    p.add_argument("--checkpoint", required=True, type=Path, help="the policy's checkpoint (a run's final)")
    p.add_argument("--root", required=True, type=Path, help="dataset folder (new or empty)")
    p.add_argument("--episodes", type=positive_int, required=True, help="episodes in all")
    p.add_argument(
        "--takeover-from",
        type=non_negative_int,
        required=True,
        metavar="K",
        help="the first episode the policy begins; the ones before are ordinary takes",
    )
    p.add_argument("--scale", default=None, help="smoke, course or paper (default: UAF_SCALE or course)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--resume", action="store_true", help="continue an interrupted recording in --root")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cli)


def _cli(args: argparse.Namespace) -> int:
    from uaf_mini.dataset.metadata import load_episode_metadata, load_skipped_takes
    from uaf_mini.utils.manifest import command_line

    t = takeover(args.checkpoint, args.task, args.takeover_from, args.scale)
    root = record_dataset(
        args.task,
        args.root,
        episodes=args.episodes,
        scale=args.scale,
        seed=args.seed,
        resume=args.resume,
        progress=not args.no_progress,
        takeover=t,
        command=command_line(prog="uaf", argv=getattr(args, "argv", None)),
    )
    meta = load_episode_metadata(root)
    took = [m for m in meta if "takeover" in m]
    skipped = [r for r in load_skipped_takes(root) if "takeover" in r]
    print(
        f"{root}: {len(meta)} episodes, {len(took)} of them takeovers; {len(skipped)} takeover take(s) "
        "skipped (listed in meta/uaf_skipped_takes.jsonl)",
        file=sys.stderr,
    )
    return 0
